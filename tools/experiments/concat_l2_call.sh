# An experiment (issue 3), one device call, written in the twenty-sixth session and not yet
# run (no GPU could be started).  Two trees of the concat backward: `base` (the commit in
# baseline.tar, a `git archive --prefix=base/ HEAD > baseline.tar` in the root) and `pipe`
# (base with concat_bwd_pipe.patch: software-pipelined stages), timed by this tree's
# bench_ops.py.  In turn: every CUDA test of base (owed since 0567a35 and 314772f changed
# CUDA source); what the L2 flush's dirty lines cost (l2_state_probe.py, on base); the
# concat and cost_volume fused rows of both with --l2 paid and of base with --l2 dirty; the
# backward alone and torch's sum over D (scaling_probe.py catb) on both; the concat and
# cost CUDA tests of pipe; every op's fused rows on base (--l2 paid); Nsight Compute of the
# concat kernels (base: backward and forward, bf16 C12; pipe: backward).  This tree is not
# built: only its scripts run.  Each step's timeout is the less of its cap and what the
# budget leaves beyond the reserve of the steps after it.  With a build of about 120 s,
# the tests get their 100 s only from a budget of 520 s on (at 330 s they would get 10 s),
# and the later steps get less than their caps even at the default 570 s.  With less
# device time than a 550 s call needs, run concat_l2_short.sh instead.
#   bash tools/experiments/concat_l2_call.sh      (on the device)
ROOT=$PWD BUDGET_S=${BUDGET_S:-570}; source tools/gpu_common.sh
echo "=== build $(date +%T)"
unpack_baseline
rm -rf /tmp/pipe && cp -r /tmp/base /tmp/pipe && (cd /tmp/pipe && { git apply "$ROOT/tools/experiments/concat_bwd_pipe.patch" || patch -p1 -s < "$ROOT/tools/experiments/concat_bwd_pipe.patch"; }) || echo "PIPE PATCH FAILED"
build /tmp/base 8 base & build /tmp/pipe 8 pipe &
wait
echo "=== test base $(date +%T)"
op_tests /tmp/base $(cap 300 100) pytest_base.log cuda
echo "=== l2 $(date +%T)"
PYTHONPATH=/tmp/base timeout $(cap 250 60) python tools/experiments/l2_state_probe.py 2>&1 | tee "$OUT/l2.log"
echo "=== bench $(date +%T)"
for run in base:paid pipe:paid base:dirty; do
  IFS=: read -r name l2 <<< "$run"
  ls /tmp/$name/gwc_ops/_C*.so > /dev/null 2>&1 && bench_fused /tmp/$name ${name}_$l2 $(cap 200 60) $l2 concat_volume,cost_volume
done
echo "=== probe $(date +%T)"
for dir in /tmp/base /tmp/pipe; do
  echo "### $(basename $dir)"
  PYTHONPATH=$dir timeout $(cap 170 30) python tools/experiments/scaling_probe.py catb 2>&1
done | tee "$OUT/probe.log"
echo "=== test $(date +%T)"
(cd /tmp/pipe && PYTHONPATH=/tmp/pipe timeout $(cap 130 45) python -m pytest -q tests/test_cost_volume.py tests/test_ops.py \
  -p no:cacheprovider --maxfail=30 -k "cuda and (concat or cost)" 2>&1 | tee "$OUT/pytest_pipe.log" | tail -3)
echo "=== bench all base $(date +%T)"
bench_fused /tmp/base base_all $(cap 60 100) paid
echo "=== ncu $(date +%T)"
{ RUNS="bwd:bfloat16:12 fwd:bfloat16:12" timeout $(left 30) bash tools/experiments/concat_bwd_ncu.sh /tmp/base
  RUNS=bwd:bfloat16:12 timeout $(left 5) bash tools/experiments/concat_bwd_ncu.sh /tmp/pipe; } 2>&1 | tee "$OUT/ncu.log"
tar -cf "$OUT/results.tar" -C /tmp res
echo "=== done $(date +%T)"
