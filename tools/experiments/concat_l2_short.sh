# A call of 150-350 s (issue 3), written in the twenty-seventh session and first run in the
# thirty-eighth (an H100, BUDGET_S=459: 160 s): the base tree alone (baseline.tar in the root, a
# `git archive --prefix=base/ HEAD > baseline.tar`), built with all 16 jobs; then its CUDA
# tests (owed since 0567a35 and 314772f changed CUDA source), the L2 probe, the concat and
# cost_volume fused rows under --l2 paid and --l2 dirty, and every op's fused rows under
# --l2 paid, as far as the budget reaches.  The reserves are small: the tests get what the
# build leaves of the budget, less 60 s, up to 90 s; the L2 probe what is left, less 30 s,
# up to 60 s.
#   BUDGET_S=300 bash tools/experiments/concat_l2_short.sh      (on the device)
ROOT=$PWD BUDGET_S=${BUDGET_S:-300}; source tools/gpu_common.sh
echo "=== build $(date +%T)"
unpack_baseline && build /tmp/base 16 base || exit 1
echo "=== test $(date +%T)"
op_tests /tmp/base $(cap 60 90) pytest_base.log cuda
echo "=== l2 $(date +%T)"
PYTHONPATH=/tmp/base timeout $(cap 30 60) python tools/experiments/l2_state_probe.py 2>&1 | tee "$OUT/l2.log"
echo "=== bench $(date +%T)"
for l2 in paid dirty; do bench_fused /tmp/base base_$l2 $(cap 10 45) $l2 concat_volume,cost_volume; done
echo "=== bench all base $(date +%T)"
bench_fused /tmp/base base_all $(cap 5 100) paid
tar -cf "$OUT/results.tar" -C /tmp res
echo "=== done $(date +%T)"
