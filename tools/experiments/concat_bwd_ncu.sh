#!/usr/bin/env bash
# An experiment (issue 3): Nsight Compute metrics of one launch of the concat_volume CUDA
# backward (`_concat_volume_backward`, H128 W240 D48) in bf16 at C = 12 and 24 and in fp32 at
# C = 12, and of the forward in bf16 at C = 12, for each built tree given (default: this
# one).  What it is for: the bf16 backward at C = 12 ran at 51% of its floor on an H200
# (2026-12-20) and gained neither from more threads nor from flat runs, the bf16 forward at
# 61-68%; these say whether DRAM, the L1 (requests and sectors per request), occupancy or
# the warps' stalls hold them.  Lines "NCU tree pass dtype C: metric=value".
#   [RUNS="bwd:bfloat16:12 ..."] bash tools/experiments/concat_bwd_ncu.sh [TREE_DIR ...]
# (on the device, trees built; RUNS: pass:dtype:C of the launches, default the four above)
source "$(dirname "$0")/ncu_lib.sh"
[ -n "$NCU_BIN" ] || { echo "no ncu"; exit 0; }
M=gpu__time_duration.sum,dram__bytes_read.sum,dram__bytes_write.sum
M+=,dram__throughput.avg.pct_of_peak_sustained_elapsed,sm__warps_active.avg.pct_of_peak_sustained_active
M+=,smsp__inst_executed.sum,smsp__issue_active.avg.pct_of_peak_sustained_elapsed,launch__registers_per_thread
M+=,l1tex__t_requests_pipe_lsu_mem_global_op_ld.sum,l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum
M+=,l1tex__throughput.avg.pct_of_peak_sustained_elapsed,lts__t_sector_hit_rate.pct
M+=,lts__t_sectors_srcunit_tex_op_read.sum,sm__throughput.avg.pct_of_peak_sustained_elapsed
M+=,$(ncu_stalls long_scoreboard lg_throttle mio_throttle short_scoreboard wait not_selected selected \
  no_instruction drain)
cat > /tmp/catb_ncu.py <<'PY'
import sys
import torch
import gwc_ops  # noqa: F401  (registers torch.ops.gwc_ops)
which, dtype, c = sys.argv[1], getattr(torch, sys.argv[2]), int(sys.argv[3])
if which == "bwd":
    grad = torch.randn(1, 2 * c, 48, 128, 240, device="cuda", dtype=dtype)
    torch.ops.gwc_ops._concat_volume_backward(grad)
else:
    left, right = torch.randn(2, 1, c, 128, 240, device="cuda", dtype=dtype)
    torch.ops.gwc_ops.concat_volume(left, right, 48)
torch.cuda.synchronize()
PY
for dir in "${@:-$PWD}"; do
  ls "$dir"/gwc_ops/_C*.so > /dev/null 2>&1 || { echo "NCU $dir: not built"; continue; }
  for run in ${RUNS:-bwd:bfloat16:12 bwd:bfloat16:24 bwd:float32:12 fwd:bfloat16:12}; do
    IFS=: read -r which dtype c <<< "$run"
    kernel=concat_backward; [ "$which" = fwd ] && kernel=concat_forward
    ncu_run "$dir" 60 $kernel "$M" /tmp/catb_ncu.csv /tmp/catb_ncu.py "$which" "$dtype" "$c" \
      && ncu_print "$(basename "$dir") $which $dtype C$c" /tmp/catb_ncu.csv "$M" || tail -3 /tmp/catb_ncu.csv.err
  done
done
