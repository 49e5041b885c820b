# A call of up to 570 s (issue 3), written and run in the thirty-ninth session (an H100:
# 382 s, then 551 and 74 s with SKIP=1): this tree (HEAD) alone, built with all 16 jobs;
# its CUDA tests (the run owed since 50fd21b changed the concat backward's
# shift_words<0>); every op's fused rows under --l2 paid; then the reference loop and
# torch.compile(reference) under --l2 paid, one bench_ops.py process per WORDS word
# (SHAPE:DTYPES:OPS, default the three core ops at Scene Flow in float32, then in
# bfloat16), each given what the budget leaves less 10 s, and merged into one JSON.
#   BUDGET_S=560 bash tools/experiments/head_compile.sh                   (on the device)
#   WORDS="train:float32:gwc_volume,concat_volume,soft_argmin" SKIP=1 ... (a warm second call:
#                                                   the tests and fused rows left out)
ROOT=$PWD BUDGET_S=${BUDGET_S:-560}; source tools/gpu_common.sh
core=gwc_volume,concat_volume,soft_argmin
echo "=== build $(date +%T)"
build "$ROOT" 16 head || exit 1
if [ "${SKIP:-0}" != 1 ]; then
  echo "=== test $(date +%T)"
  op_tests "$ROOT" $(cap 60 120) pytest_cuda.log cuda
  echo "=== bench $(date +%T)"
  bench_fused "$ROOT" head_paid $(cap 30 110) paid
fi
echo "=== reference and compile $(date +%T)"
compile_words 10 paid ${WORDS:-sceneflow:float32:$core sceneflow:bfloat16:$core}
[ "${SKIP:-0}" != 1 ] && tar -cf "$OUT/results.tar" -C /tmp/res head_paid
echo "=== done $(date +%T)"
