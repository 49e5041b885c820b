# Session 25, call 1: the concat backward's D split (concat_bwd_split.patch applied), tests
# at each split, the scaling probe, and bench_ops concat rows at each split.
ROOT=$PWD BUDGET_S=570; source tools/gpu_common.sh
echo "=== build $(date +%T)"; build "$ROOT" 16 main || exit 1
echo "=== tests $(date +%T)"
for s in 1 2 4; do
  GWC_CONCAT_BWD_SPLIT=$s PYTHONPATH=$ROOT timeout 70 python -m pytest -q tests/test_ops.py tests/test_cost_volume.py \
    -p no:cacheprovider -k "cuda and (concat or cost_volume or deterministic)" 2>&1 | tee "$OUT/pytest_split$s.log" | tail -1
done
echo "=== probe $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 200) python tools/experiments/scaling_probe.py 2>&1 | tee "$OUT/probe.log"
echo "=== concat bench $(date +%T)"
for s in 1 2 4; do
  GWC_CONCAT_BWD_SPLIT=$s PYTHONPATH=$ROOT timeout $(( $(left 10) < 60 ? $(left 10) : 60 )) python bench/bench_ops.py --device cuda \
    --no-compile --no-reference --reps 30 --ops concat_volume --out "$OUT/cat_s$s" > "$OUT/bench_cat_s$s.log" 2>&1
  echo "split $s"; fused_rows "$OUT/bench_cat_s$s.log"
done
echo "=== done $(date +%T)"
