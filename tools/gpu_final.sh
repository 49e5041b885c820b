#!/usr/bin/env bash
# The device session of record: build this tree (and, with VARIANT=1, in parallel a variant
# with $VARIANT_FLAGS), run the CUDA tests, then bench_ops.py: the three core ops with the
# reference loop and torch.compile(reference) at every GPU shape (COMPILE_FIRST_ONLY=all:
# at the first shape only), then cost_volume and the fused head; then (VARIANT=1) the
# variant's fused gwc_volume timings.  SKIP_TESTS=1 leaves the tests out (a run that only
# times).  bench_ops writes its rows as they are measured, so a run cut short at its time
# budget (BUDGET_S) returns what it measured.
set -uo pipefail
OUT=${OUT:-$PWD/gpu_out}; mkdir -p "$OUT"
export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-9.0} PYTHONUNBUFFERED=1 CUDA_HOME=${CUDA_HOME:-/usr/local/cuda}
ROOT=$PWD START=$SECONDS
VARIANT_FLAGS=${VARIANT_FLAGS:--DGWC_FWD_BLOCKS_PER_SM=3}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
echo "=== build $(date +%T)"
VARIANT=${VARIANT:-0}
if [ "$VARIANT" = 1 ]; then
  rm -rf /tmp/variant && mkdir -p /tmp/variant
  tar --exclude=./.git -cf - . | tar -xf - -C /tmp/variant
  (cd /tmp/variant && MAX_JOBS=5 NVCC_APPEND_FLAGS="$VARIANT_FLAGS" timeout 400 python setup.py build_ext --inplace > /tmp/build_variant.log 2>&1) &
fi
MAX_JOBS=$([ "$VARIANT" = 1 ] && echo 11 || echo 16) timeout 400 python setup.py build_ext --inplace > /tmp/build.log 2>&1 || { grep -E "error" /tmp/build.log | head -30; exit 1; }
wait
if [ "${SKIP_TESTS:-0}" != 1 ]; then
  echo "=== test $(date +%T)"
  PYTHONPATH=$ROOT timeout 200 python -m pytest -q tests/test_ops.py tests/test_cost_volume.py tests/test_fused_head.py \
    -p no:cacheprovider 2>&1 | tee "$OUT/pytest_ops_cuda.log" | tail -3
  PYTHONPATH=$ROOT timeout 120 python -m pytest -q tests/test_model.py -k cuda -p no:cacheprovider 2>&1 | tail -2
fi
echo "=== bench $(date +%T)"
# The three core ops first (with the reference loop and torch.compile(reference)), then
# cost_volume and the fused head (without compile unless HEAD_COMPILE=1), each into its own
# folder of $OUT.
left=$(( ${BUDGET_S:-570} - (SECONDS - START) - (VARIANT == 1 ? 40 : 5) - 60 ))
left=$(( left < 10 ? 10 : left ))  # (timeout 0 would mean no limit)
first=(); [ -n "${COMPILE_FIRST_ONLY:-}" ] && first=(--compile-first-shape-only "$COMPILE_FIRST_ONLY")
PYTHONPATH=$ROOT timeout $left python bench/bench_ops.py --device cuda --reps 20 \
  --ops gwc_volume,concat_volume,soft_argmin "${first[@]}" --out "$OUT/core" > "$OUT/bench_core.log" 2>&1
grep "^|" "$OUT/bench_core.log" || grep -E "fused" "$OUT/bench_core.log" | tail -40
left=$(( ${BUDGET_S:-570} - (SECONDS - START) - (VARIANT == 1 ? 40 : 5) ))
left=$(( left < 10 ? 10 : left ))
head=(--no-compile); [ "${HEAD_COMPILE:-0}" = 1 ] && head=(--compile-first-shape-only)
PYTHONPATH=$ROOT timeout $left python bench/bench_ops.py --device cuda --reps 20 \
  --ops cost_volume,upsample_soft_argmin "${head[@]}" --out "$OUT/head" > "$OUT/bench_head.log" 2>&1
grep "^|" "$OUT/bench_head.log" || grep -E "fused" "$OUT/bench_head.log" | tail -20
if [ "$VARIANT" = 1 ]; then
  echo "=== variant $(date +%T)"
  (cd /tmp/variant && PYTHONPATH=/tmp/variant timeout 35 python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
   --no-reference --reps 20 --ops gwc_volume --out /tmp/res_variant > "$OUT/bench_variant.log" 2>&1)
  grep fused "$OUT/bench_variant.log" | grep -v "^|"
fi
echo "=== done $(date +%T)"
