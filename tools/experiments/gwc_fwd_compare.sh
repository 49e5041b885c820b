#!/usr/bin/env bash
# An experiment (issue 3): the gwc_volume fp32 forward of three built trees timed in turn,
# twice, by bench_ops.py, then each profiled once by Nsight Compute at the Scene Flow shape
# (DRAM bytes, instructions issued, stall reasons).  The trees: this one ($ROOT), the
# baseline (/tmp/base) and the extra tree (/tmp/extra, 44d04e2 with
# gwc_forward_variants.patch, run as its variant 2: the ninth session's streaming stores).
# Run by tools/gpu_session.sh as the extra tree's command, with ROOT exported:
#   ROOT=$PWD EXTRA_S=120 EXTRA_RUN='bash "$ROOT/tools/experiments/gwc_fwd_compare.sh" "$1"' \
#     bash tools/gpu_session.sh
T=${1:-110}; S=$SECONDS
B="python $ROOT/bench/bench_ops.py --device cuda --no-compile --no-reference --reps 30 --ops gwc_volume --dtypes float32"
trees=("main:$ROOT:" "base:/tmp/base:" "v2:/tmp/extra:2")
for k in 1 2; do
  for t in "${trees[@]}"; do
    IFS=: read -r name dir var <<< "$t"
    ls "$dir"/gwc_ops/_C*.so > /dev/null 2>&1 || continue
    # The timings get 55% of the T seconds, the profiles the rest.
    t=$(( T * 55 / 100 - (SECONDS - S) )); [ $t -gt 40 ] && t=40; [ $t -lt 10 ] && break 2
    (cd "$dir" && GWC_FWD_VARIANT=$var PYTHONPATH=$dir timeout $t $B --out /tmp/cmp_${name}_$k > /dev/null 2>&1)
    python - /tmp/cmp_${name}_$k/ops_*.json "$name $k" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
bw = d["meta"]["copy_bandwidth_GBps"]
for r in d["rows"]:
    print(f"TIME {sys.argv[2]} {r['shape'].split()[0]:9s} {r['pass']:7s} {r['time_ms'] * 1e3:7.1f} us "
          f"{r['pct_of_floor']:5.1f}% (copy {bw:.0f} GB/s)")
PY
  done
done
source "$(dirname "$0")/ncu_lib.sh"
[ -n "$NCU_BIN" ] || { echo "no ncu"; exit 0; }
M=gpu__time_duration.sum,dram__bytes_read.sum,dram__bytes_write.sum,dram__throughput.avg.pct_of_peak_sustained_elapsed,sm__warps_active.avg.pct_of_peak_sustained_active,smsp__inst_executed.sum,sm__throughput.avg.pct_of_peak_sustained_elapsed,smsp__issue_active.avg.pct_of_peak_sustained_elapsed,launch__registers_per_thread,lts__t_sector_hit_rate.pct
M+=,$(ncu_stalls long_scoreboard lg_throttle barrier mio_throttle short_scoreboard wait not_selected selected \
  math_pipe_throttle no_instruction branch_resolving drain)
cat > /tmp/fwd_ncu.py <<'PY'
import torch
import gwc_ops
l, r = (torch.randn(1, 320, 128, 240, device="cuda") for _ in range(2))
gwc_ops.gwc_volume(l, r, 48, 40)
torch.cuda.synchronize()
PY
for t in "${trees[@]}"; do
  IFS=: read -r name dir var <<< "$t"
  left=$(( T - (SECONDS - S) - 3 )); [ $left -lt 10 ] && break
  ls "$dir"/gwc_ops/_C*.so > /dev/null 2>&1 || continue
  GWC_FWD_VARIANT=$var ncu_run "$dir" $left gwc_forward "$M" /tmp/ncu_$name.csv /tmp/fwd_ncu.py \
    && ncu_print "$name" /tmp/ncu_$name.csv || tail -3 /tmp/ncu_$name.csv.err
done
