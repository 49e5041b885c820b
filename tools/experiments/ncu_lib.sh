# Sourced by the scripts that run Nsight Compute (gwc_land.sh, gwc_fwd_compare.sh,
# concat_bwd_ncu.sh, tools/gpu_compare.sh).  Sets NCU_BIN (empty where no ncu is installed)
# and defines:
#   ncu_stalls REASON...   the warps-stalled-per-issue metric of each reason, comma-joined
#   ncu_run DIR SECONDS KERNEL METRICS CSV SCRIPT [ARG...]
#                          `python SCRIPT ARG...` run in DIR (DIR on PYTHONPATH) under ncu and
#                          a timeout of SECONDS: clocks left as they are, the kernels whose
#                          names match the regex KERNEL, METRICS (comma-joined), the raw
#                          page as CSV in the file CSV, ncu's stderr in CSV.err; fails where
#                          ncu or the script does
#   ncu_print LABEL CSV [METRICS]
#                          a line "NCU LABEL: metric=value; ..." per kernel profiled in CSV,
#                          the rows of an `ncu --csv --page raw` run (stall metrics as st_R);
#                          only the comma-joined METRICS where given (the raw page also has
#                          every device attribute and each metric's .min/.max/.avg)
NCU_BIN=$(command -v ncu || ls /opt/nvidia/nsight-compute/*/ncu 2>/dev/null | head -1)
ncu_stalls() {
  local r out=
  for r; do out+=,smsp__average_warps_issue_stalled_${r}_per_issue_active.ratio; done
  echo "${out#,}"
}
ncu_run() {
  local dir=$1 seconds=$2 kernel=$3 metrics=$4 csv=$5; shift 5
  (cd "$dir" && PYTHONPATH=$dir timeout "$seconds" "$NCU_BIN" --clock-control none -k "regex:$kernel" \
     --metrics "$metrics" --csv --page raw python "$@" > "$csv" 2> "$csv.err")
}
ncu_print() {
  python - "$1" "$2" "${3:-}" <<'PY'
import csv, sys
label, path, wanted = sys.argv[1:]
wanted = set(wanted.split(",")) - {""}
# ncu writes its ==PROF== progress lines to stdout ahead of the CSV header.
rows = [r for r in csv.reader(open(path)) if r and not r[0].startswith("==")]
if len(rows) < 3:
    print(f"NCU {label}: no rows"); sys.exit()
head = rows[0]
for row in rows[2:]:
    d = dict(zip(head, row))
    print(f"NCU {label}: " + "; ".join(
        f"{k.replace('smsp__average_warps_issue_stalled_', 'st_').replace('_per_issue_active.ratio', '')}={d[k]}"
        for k in head if "__" in k and (not wanted or k in wanted)))
PY
}
