#!/usr/bin/env bash
# One device call that does what a kernel change needs, most important first, each step
# bounded so that a call cut short at its budget (BUDGET_S) still returns the earlier ones:
# build this tree, and the baseline too where baseline.tar (a `git archive --prefix=base/`
# of an earlier commit) lies in the root; the CUDA tests; bench_ops.py on this tree's fused
# ops at every GPU shape; the baseline's fused ops; the reference loop and torch.compile of
# it (float32, Scene Flow); tools/profile_steps.py.  Results: logs and the bench JSONs under
# $OUT.  For a short budget: TEST_K (a pytest -k expression), TEST_CAP (seconds for the
# tests, default 220), OPS and SHAPES (bench_ops.py lists).
set -uo pipefail
OUT=${OUT:-$PWD/gpu_out}; mkdir -p "$OUT"
export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-9.0} PYTHONUNBUFFERED=1 CUDA_HOME=${CUDA_HOME:-/usr/local/cuda}
ROOT=$PWD START=$SECONDS BUDGET=${BUDGET_S:-570} CAP=${TEST_CAP:-220}
OPS=${OPS:-gwc_volume,concat_volume,soft_argmin,cost_volume} SHAPES=${SHAPES:+--shapes $SHAPES}
left() { local l=$(( BUDGET - (SECONDS - START) - ${1:-0} )); echo $(( l < 10 ? 10 : l )); }
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv,noheader | tee "$OUT/gpu.txt"
echo "=== build $(date +%T)"
if [ -f baseline.tar ]; then
  rm -rf /tmp/base && tar -xf baseline.tar -C /tmp
  (cd /tmp/base && MAX_JOBS=4 timeout 400 python setup.py build_ext --inplace > /tmp/build_base.log 2>&1 \
    || echo "BUILD FAILED base") &
fi
MAX_JOBS=12 timeout 400 python setup.py build_ext --inplace > /tmp/build.log 2>&1 \
  || { grep -E "error" /tmp/build.log | head -30; exit 1; }
echo "=== test $(date +%T)"
t=$(left 40)
PYTHONPATH=$ROOT timeout $(( t < CAP ? t : CAP )) python -m pytest -q tests/test_ops.py tests/test_cost_volume.py tests/test_fused_head.py \
  -p no:cacheprovider --maxfail=30 ${TEST_K:+-k "$TEST_K"} 2>&1 | tee "$OUT/pytest_ops_cuda.log" | tail -4
echo "=== bench $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 150) python bench/bench_ops.py --device cuda --no-compile --no-reference --reps 30 \
  --ops $OPS $SHAPES --out "$OUT/main" > "$OUT/bench_main.log" 2>&1
grep -E " fused " "$OUT/bench_main.log" | awk '{print $1, $6, $7, $8, $9, $10, $12}'
wait  # the baseline's build
if ls /tmp/base/gwc_ops/_C*.so > /dev/null 2>&1; then
  echo "=== baseline $(date +%T)"
  (cd /tmp/base && PYTHONPATH=/tmp/base timeout $(left 110) python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
     --no-reference --reps 30 --ops $OPS $SHAPES --out /tmp/res_base > "$OUT/bench_base.log" 2>&1)
  grep -E " fused " "$OUT/bench_base.log" | awk '{print $1, $6, $7, $8, $9, $10, $12}'
fi
echo "=== reference and compile $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 30) python bench/bench_ops.py --device cuda --reps 20 --dtypes float32 \
  --shapes sceneflow --ops gwc_volume,concat_volume,soft_argmin --out "$OUT/compile" > "$OUT/bench_compile.log" 2>&1
grep -E " (fused|reference|compile)" "$OUT/bench_compile.log" | awk '{print $1, $6, $7, $8, $9, $10, $12}'
echo "=== profile $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 3) python tools/profile_steps.py > "$OUT/profile.txt" 2>&1
grep -E "us, fwd|^fill" "$OUT/profile.txt"
rm -f "$OUT"/main/*.csv "$OUT"/compile/*.csv  # the JSON has the same rows (8 files come back)
echo "=== done $(date +%T)"
