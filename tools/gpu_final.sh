#!/usr/bin/env bash
# The device session of record: build this tree (and, with VARIANT=1, in parallel a variant
# with $VARIANT_FLAGS), run the CUDA tests, then bench_ops.py with the reference loop and
# torch.compile(reference) at every GPU shape for the three core ops (cost_volume and the
# fused head compile at the first shape only: their references compile for minutes), then
# (VARIANT=1) the variant's fused gwc_volume timings.  bench_ops writes its rows to $OUT as they are
# measured, so a run cut short at the device's 10-minute limit returns what it measured.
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
echo "=== test $(date +%T)"
PYTHONPATH=$ROOT timeout 200 python -m pytest -q tests/test_ops.py tests/test_cost_volume.py tests/test_fused_head.py \
  -p no:cacheprovider 2>&1 | tee "$OUT/pytest_ops_cuda.log" | tail -3
PYTHONPATH=$ROOT timeout 120 python -m pytest -q tests/test_model.py -k cuda -p no:cacheprovider 2>&1 | tail -2
echo "=== bench $(date +%T)"
left=$(( ${BUDGET_S:-570} - (SECONDS - START) - (VARIANT == 1 ? 40 : 5) ))
PYTHONPATH=$ROOT timeout $left python bench/bench_ops.py --device cuda --reps 20 \
  --compile-first-shape-only cost_volume,upsample_soft_argmin --out "$OUT" > "$OUT/bench_ops.log" 2>&1
grep "^|" "$OUT/bench_ops.log" || grep -E "fused" "$OUT/bench_ops.log" | tail -40
if [ "$VARIANT" = 1 ]; then
  echo "=== variant $(date +%T)"
  (cd /tmp/variant && PYTHONPATH=/tmp/variant timeout 35 python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
   --no-reference --reps 20 --ops gwc_volume --out /tmp/res_variant > "$OUT/bench_variant.log" 2>&1)
  grep fused "$OUT/bench_variant.log" | grep -v "^|"
fi
echo "=== done $(date +%T)"
