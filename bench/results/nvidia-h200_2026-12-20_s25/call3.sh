# Session 25, call 3: the concat backward over flat runs of a plane (this tree) against
# debda4e (baseline.tar): CUDA tests; this tree's fused rows of every op; the concat and
# cost_volume fused rows of both trees in turn, twice; the scaling probe on this tree.
ROOT=$PWD BUDGET_S=${BUDGET_S:-570}; source tools/gpu_common.sh
echo "=== build $(date +%T)"
unpack_baseline && build /tmp/base 6 base &
build "$ROOT" 10 main || exit 1
wait
echo "=== test $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 250) python -m pytest -q tests/test_cost_volume.py tests/test_fused_head.py tests/test_ops.py \
  -p no:cacheprovider --maxfail=30 -k cuda 2>&1 | tee "$OUT/pytest_cuda.log" | tail -4
echo "=== bench $(date +%T)"
rm -rf /tmp/res; mkdir -p /tmp/res
for run in main:1:gwc_volume,concat_volume,soft_argmin,cost_volume base:1:concat_volume,cost_volume \
           main:2:concat_volume,cost_volume base:2:concat_volume,cost_volume; do
  IFS=: read -r name k ops <<< "$run"
  dir=$ROOT; [ $name = base ] && dir=/tmp/base
  ls "$dir"/gwc_ops/_C*.so > /dev/null 2>&1 || continue
  (cd "$dir" && PYTHONPATH=$dir timeout $(( $(left 30) < 90 ? $(left 30) : 90 )) python "$ROOT/bench/bench_ops.py" --device cuda \
     --no-compile --no-reference --reps 30 --ops $ops --out /tmp/res/${name}_$k > /tmp/b.log 2>&1)
  { echo "### $name $k"; cat /tmp/b.log; } >> "$OUT/bench.log"
  echo "$name $k"; fused_rows /tmp/b.log | grep -E "concat|cost"
done
echo "=== probe $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 5) python tools/experiments/scaling_probe.py 2>&1 | tee "$OUT/probe.log"
tar -cf "$OUT/results.tar" -C /tmp res
echo "=== done $(date +%T)"
