#!/usr/bin/env bash
# A call of about 400 s (issue 3) for a change to the gwc_volume kernels, made to this
# tree.  This tree and the baseline (baseline.tar in the root: a `git archive
# --prefix=base/` of the commit before) built side by side; their outputs and gradients
# compared bit for bit (tools/experiments/gwc_ab.py: the changes keep every summation
# order); this tree's CUDA tests (ops, cost volume, fused head, then model and
# checkpoint); the gwc_volume and cost_volume fused rows of both trees, in turn, under
# --l2 paid; every op's rows of this tree; and, with the time left, Nsight Compute of the
# gwc kernels of both trees at Scene Flow's shape (fp32 and bf16; the raw CSVs go into
# results.tar).  EXTRA_PATCH=FILE adds a third tree, this one with FILE applied
# (/tmp/extra), built, compared, timed and profiled beside the other two.  It landed the
# bf16 kernels of the forty-third session (bench/results/nvidia-h200_2026-12-22_s43/).
#   BUDGET_S=540 bash tools/experiments/gwc_land.sh      (on the device; SKIP_TESTS=1: no tests)
ROOT=$PWD BUDGET_S=${BUDGET_S:-540}; source tools/gpu_common.sh
# Each step's timeout leaves the least time the later steps need (a short BUDGET_S drops
# the model tests, every op's rows and the profiles first).
echo "=== build $(date +%T)"
if [ -n "${EXTRA_PATCH:-}" ]; then  # copied before this tree's build writes into it
  rm -rf /tmp/extra && mkdir /tmp/extra
  tar -C "$ROOT" --exclude=./build --exclude=./.git --exclude=./baseline.tar --exclude=./gpu_out \
    -cf - . | tar -C /tmp/extra -xf - && (cd /tmp/extra && patch -p1 -s < "$ROOT/$EXTRA_PATCH") \
    || { echo "EXTRA TREE FAILED"; rm -rf /tmp/extra; }
fi
build "$ROOT" 8 head &
unpack_baseline && build /tmp/base 4 base &
[ -d /tmp/extra ] && build /tmp/extra 4 extra &
wait
built "$ROOT" || exit 1
echo "=== bitwise $(date +%T)"
AB=$ROOT/tools/experiments/gwc_ab.py
(PYTHONPATH=$ROOT timeout $(cap 190 60) python "$AB" --save /tmp/ab_head.pt) 2>&1 | tail -3
[ -d /tmp/base ] && (cd /tmp/base && PYTHONPATH=/tmp/base timeout $(cap 165 60) python "$AB" --save /tmp/ab_base.pt) 2>&1 | tail -3
python "$AB" --compare /tmp/ab_base.pt /tmp/ab_head.pt 2>&1 | tee "$OUT/bitwise.log" | tail -15
if built /tmp/extra; then
  (cd /tmp/extra && PYTHONPATH=/tmp/extra timeout $(cap 150 60) python "$AB" --save /tmp/ab_extra.pt) 2>&1 | tail -3
  { echo "--- extra"; python "$AB" --compare /tmp/ab_base.pt /tmp/ab_extra.pt; } 2>&1 | tee -a "$OUT/bitwise.log" | tail -15
fi
echo "=== test $(date +%T)"; [ "${SKIP_TESTS:-0}" = 1 ] || {
op_tests "$ROOT" $(cap 95 150) pytest_cuda.log cuda
model_tests "$ROOT" $(cap 100 90) pytest_model_cuda.log; }
echo "=== bench $(date +%T)"
bench_fused "$ROOT" head_paid $(cap 100 50) paid gwc_volume,cost_volume
[ -d /tmp/base ] && bench_fused /tmp/base base_paid $(cap 50 50) paid gwc_volume,cost_volume
built /tmp/extra && bench_fused /tmp/extra extra_paid $(cap 5 50) paid gwc_volume,cost_volume
echo "=== bench all $(date +%T)"
bench_fused "$ROOT" head_all $(cap 5 110) paid
tar -cf "$OUT/results.tar" -C /tmp/res $(cd /tmp/res && ls -d head_* base_* extra_* 2>/dev/null)
echo "=== ncu $(date +%T)"
source "$ROOT/tools/experiments/ncu_lib.sh"
M=gpu__time_duration.sum,smsp__inst_executed.sum,smsp__issue_active.avg.pct_of_peak_sustained_active
M+=,sm__warps_active.avg.pct_of_peak_sustained_active,launch__registers_per_thread
M+=,$(ncu_stalls long_scoreboard barrier short_scoreboard not_selected wait)
M+=,dram__throughput.avg.pct_of_peak_sustained_elapsed,l1tex__throughput.avg.pct_of_peak_sustained_active
cat > /tmp/ncu_gwc.py <<'PY'
import torch
import gwc_ops
for dtype in (torch.float32, torch.bfloat16):
    left, right = (torch.randn(1, 320, 128, 240, device="cuda", dtype=dtype, requires_grad=True) for _ in range(2))
    out = gwc_ops.gwc_volume(left, right, 48, 40)
    out.backward(torch.randn_like(out))
torch.cuda.synchronize()
PY
for t in head:$ROOT base:/tmp/base extra:/tmp/extra; do
  IFS=: read -r name dir <<< "$t"
  built "$dir" || continue
  [ -n "$NCU_BIN" ] && [ "$(left 15)" -gt 25 ] || break
  ncu_run "$dir" $(cap 15 60) gwc_ "$M" /tmp/ncu_$name.csv /tmp/ncu_gwc.py \
    && ncu_print "$name" /tmp/ncu_$name.csv "$M" | tee -a "$OUT/ncu.log" || tail -3 /tmp/ncu_$name.csv.err
done
(cd /tmp && tar -rf "$OUT/results.tar" $(ls ncu_*.csv 2>/dev/null))
echo "=== done $(date +%T)"
