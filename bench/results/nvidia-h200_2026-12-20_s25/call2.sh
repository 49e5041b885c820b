# Session 25, call 2: the gwc forward over flat pixel runs (this tree) against 0a4c03a
# (baseline.tar): CUDA tests, fused gwc_volume/cost_volume rows of both trees in turn,
# twice, then the scaling probe on this tree.
ROOT=$PWD BUDGET_S=${BUDGET_S:-570}; source tools/gpu_common.sh
echo "=== build $(date +%T)"
unpack_baseline && build /tmp/base 6 base &
build "$ROOT" 10 main || exit 1
wait
echo "=== test $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 200) python -m pytest -q tests/test_cost_volume.py tests/test_fused_head.py tests/test_ops.py \
  -p no:cacheprovider --maxfail=30 -k cuda 2>&1 | tee "$OUT/pytest_cuda.log" | tail -4
echo "=== bench $(date +%T)"
mkdir -p /tmp/res
for k in 1 2; do
  for t in main:$ROOT base:/tmp/base; do
    IFS=: read -r name dir <<< "$t"
    ls "$dir"/gwc_ops/_C*.so > /dev/null 2>&1 || continue
    (cd "$dir" && PYTHONPATH=$dir timeout $(( $(left 40) < 60 ? $(left 40) : 60 )) python "$ROOT/bench/bench_ops.py" --device cuda \
       --no-compile --no-reference --reps 30 --ops gwc_volume,cost_volume --out /tmp/res/${name}_$k > /tmp/b.log 2>&1)
    { echo "### $name $k"; cat /tmp/b.log; } >> "$OUT/bench.log"
    echo "$name $k"; fused_rows /tmp/b.log | grep -E "fwd " 
  done
done
echo "=== probe $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 5) python tools/experiments/scaling_probe.py 2>&1 | tee "$OUT/probe.log" | grep -v CATB
tar -cf "$OUT/results.tar" -C /tmp res
echo "=== done $(date +%T)"
