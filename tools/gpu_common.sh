# Sourced by the tools/gpu_*.sh device scripts, which all begin the same way.  Sets OUT (the
# folder whose files come back from the device, at most 8 of them), ROOT, the build
# environment and BUDGET (BUDGET_S: the seconds the call may use, default 570), writes the
# GPU's name to $OUT/gpu.txt, and defines:
#   left [RESERVE]                 seconds of the budget left, less RESERVE, never under 10
#                                  (a `timeout 0` would mean no limit)
#   cap RESERVE MAX                the less of `left RESERVE` and MAX: a step's timeout
#   build DIR JOBS NAME [FLAGS]    the extension built in place in DIR, nvcc given FLAGS;
#                                  log /tmp/build_NAME.log; fails with its first errors
#   built DIR                      true where the extension is built in DIR
#   unpack TAR DIR                 TAR (a `git archive --prefix=DIR/` of another commit), if it
#                                  lies in the root, unpacked to /tmp/DIR
#   unpack_baseline                unpack baseline.tar base: the earlier commit to compare with
#   fused_rows LOG [WHICH]         the rows of a bench_ops.py log whose impl matches WHICH
#                                  (default: fused), cut to shape, op, dtype, impl, pass,
#                                  ms and % of floor
#   bench_fused DIR NAME SECONDS L2 [OPS]
#                                  bench_ops.py (no compile, no reference, 30 reps, --l2 L2,
#                                  OPS a comma list, default all) on the tree built in DIR,
#                                  under a timeout of SECONDS: results in /tmp/res/NAME, the
#                                  log appended to $OUT/bench.log under "### NAME", and
#                                  NAME and the fused rows printed
#   compile_words RESERVE L2 WORD...
#                                  bench_ops.py of this tree with the reference loop and
#                                  torch.compile(reference) (20 reps, --l2 L2), one process per
#                                  SHAPES:DTYPES:OPS word (bench_ops.py lists), each under a
#                                  timeout of `left RESERVE`: each word's rows printed, the
#                                  logs appended to $OUT/bench_compile.log and the rows merged
#                                  into $OUT/compile/ (this call's words only: a warm machine
#                                  keeps /tmp between calls)
#   op_tests DIR SECONDS LOG [K]   the op, cost-volume and fused-head tests (pytest -k K if
#                                  given) of the tree built in DIR, under a timeout of
#                                  SECONDS, at most 30 failures: the log in $OUT/LOG, its
#                                  last lines printed
#   model_tests DIR SECONDS LOG    the CUDA tests of test_model and test_checkpoint of the
#                                  tree built in DIR, under a timeout of SECONDS: the log in
#                                  $OUT/LOG, its last lines printed
set -uo pipefail
OUT=${OUT:-$PWD/gpu_out}; mkdir -p "$OUT"
export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-9.0} PYTHONUNBUFFERED=1 CUDA_HOME=${CUDA_HOME:-/usr/local/cuda}
ROOT=$PWD START=$SECONDS BUDGET=${BUDGET_S:-570}
left() { local l=$(( BUDGET - (SECONDS - START) - ${1:-0} )); echo $(( l < 10 ? 10 : l )); }
cap() { local l; l=$(left "$1"); echo $(( l < $2 ? l : $2 )); }
build() {
  (cd "$1" && MAX_JOBS=$2 NVCC_APPEND_FLAGS="${4:-}" timeout 400 python setup.py build_ext --inplace \
     > "/tmp/build_$3.log" 2>&1) && echo "built $3" \
    || { echo "BUILD FAILED $3"; grep -E "error" "/tmp/build_$3.log" | head -20; return 1; }
}
built() { ls "$1"/gwc_ops/_C*.so > /dev/null 2>&1; }
unpack() { [ -f "$ROOT/$1" ] && rm -rf "/tmp/$2" && tar -xf "$ROOT/$1" -C /tmp; }
unpack_baseline() { unpack baseline.tar base; }
fused_rows() {
  grep -E " (${2:-fused}) " "$1" | grep -v "^|" | awk '{print $1, $6, $7, $8, $9, $10, $12}'
}
bench_fused() {
  mkdir -p /tmp/res
  (cd "$1" && PYTHONPATH=$1 timeout "$3" python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
     --no-reference --reps 30 --l2 "$4" ${5:+--ops "$5"} --out "/tmp/res/$2" > "/tmp/bench_$2.log" 2>&1)
  { echo "### $2"; cat "/tmp/bench_$2.log"; } >> "$OUT/bench.log"
  echo "$2"; fused_rows "/tmp/bench_$2.log"
}
compile_words() {
  local reserve=$1 l2=$2 i=0 w shapes dtypes ops log; shift 2
  rm -rf /tmp/res/compile_*
  for w; do
    IFS=: read -r shapes dtypes ops <<< "$w"
    i=$(( i + 1 )) log=/tmp/res/compile_$i.log
    mkdir -p /tmp/res && echo "--- $w $(date +%T)"
    PYTHONPATH=$ROOT timeout "$(left "$reserve")" python "$ROOT/bench/bench_ops.py" --device cuda --reps 20 \
      --l2 "$l2" --dtypes "$dtypes" --shapes "$shapes" --ops "$ops" --out "/tmp/res/compile_$i" > "$log" 2>&1
    cat "$log" >> "$OUT/bench_compile.log"
    fused_rows "$log" 'fused|reference|compile\(reference\)'
  done
  ls /tmp/res/compile_*/ops_*.json > /dev/null 2>&1 && python "$ROOT/tools/merge_results.py" "$OUT/compile" /tmp/res/compile_*/ops_*.json
}
op_tests() {
  (cd "$1" && PYTHONPATH=$1 timeout "$2" python -m pytest -q tests/test_cost_volume.py tests/test_upsample_soft_argmin.py \
     tests/test_gwc_volume.py tests/test_concat_volume.py tests/test_soft_argmin.py tests/test_registration.py tests/test_determinism.py -p no:cacheprovider --maxfail=30 ${4:+-k "$4"} 2>&1 | tee "$OUT/$3" | tail -4)
}
model_tests() {
  (cd "$1" && PYTHONPATH=$1 timeout "$2" python -m pytest -q tests/test_model.py tests/test_checkpoint.py -k cuda \
     -p no:cacheprovider 2>&1 | tee "$OUT/$3" | tail -2)
}
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv,noheader | tee "$OUT/gpu.txt"
