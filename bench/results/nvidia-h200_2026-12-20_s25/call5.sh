# Session 25, call 5: the tree to land (the flat gwc forward; shifted_whole in the 2-byte
# concat backward only): CUDA tests, every op's fused rows, the scaling probe.
ROOT=$PWD BUDGET_S=${BUDGET_S:-300}; source tools/gpu_common.sh
echo "=== build $(date +%T)"; build "$ROOT" 16 main || exit 1
echo "=== test $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 90) python -m pytest -q tests/test_cost_volume.py tests/test_fused_head.py tests/test_ops.py \
  -p no:cacheprovider --maxfail=30 -k cuda 2>&1 | tee "$OUT/pytest_cuda.log" | tail -2
echo "=== bench $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 25) python bench/bench_ops.py --device cuda --no-compile --no-reference --reps 30 \
  --ops gwc_volume,concat_volume,soft_argmin,cost_volume --out "$OUT/main" > "$OUT/bench.log" 2>&1
fused_rows "$OUT/bench.log" | grep -E "concat"
echo "=== probe $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 3) python tools/experiments/scaling_probe.py 2>&1 | tee "$OUT/probe.log" | grep CATB
echo "=== done $(date +%T)"
