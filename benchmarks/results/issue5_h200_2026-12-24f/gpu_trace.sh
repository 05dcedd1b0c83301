#!/usr/bin/env bash
# Issue 5's trace helper as the fifty-sixth session ran it: the fifty-fifth's
# (`../issue5_h200_2026-12-24e/gpu_trace.sh`) with FALLBACK_FLAGS (when set, a trace that
# segfaults, rc 139, with over 200 s left runs once more with these flags; the first try's log
# is kept as profile_crashed.log) and the install's log kept in /tmp (its last 2 lines printed),
# so that with two logs the files still fit the 8 the device returns. The session's call was
#   ENVS=256 TRACE_FLAGS="--graph-trace --profiler-first" FALLBACK_FLAGS="--profiler-first" \
#     bash gpu_trace.sh trace 615
# where --profiler-first (an empty profiler session before anything was compiled) was a
# profile_step.py option of this session's working tree only: it did not prevent the segfault,
# so it was not kept. Usage, copied to the repository root:
#   bash gpu_trace.sh STAGES LIMIT     STAGES: comma list of
#   trace     item 3: the training step's jax.profiler trace at ENVS (default 256) envs in the
#             48-step scene (benchmarks/profile_step.py --stages time,trace --iterations 1
#             $TRACE_FLAGS; --graph-trace segfaulted inside the traced iteration on one H200,
#             fifty-fifth and fifty-sixth sessions);
#   split     the trace stage's trace in /tmp/trace split again (`--stages split`), for a call
#             cut off while it parsed: made at once, on the same warm machine;
#   accuracy  the 48-step scene's accuracy in MuJoCo Warp on this GPU (warp_accuracy.py run,
#             the scene exactly and its Thomas-sweep twin; `compare` runs on the CPU).
# The chunks join again here: cat xplane.pb.gz.?? | gunzip > HOST.xplane.pb, put under
# OUT/trace/plugins/profile/RUN/ beside profile.json and step.hlo.txt.gz, then --stages split.
S=$(date +%s); LIM=${2:-580}
bash .wheels/install.sh > /tmp/install.log 2>&1; echo install_rc=$? t=$(( $(date +%s) - S )); tail -2 /tmp/install.log
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 PYTHONFAULTHANDLER=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
# --line-buffered: a call cut off at its limit keeps every line printed before it
filt() { grep --line-buffered -v -e "iterations limit" -e warn_overflow -e "^Module"; }
left() { echo $((LIM - ($(date +%s) - S))); }
# the report as it grows, for a call the device ends before this script's own timeouts do
( while sleep 5; do cp /tmp/trace/profile.json $OUT/ 2>/dev/null; done ) > /dev/null 2>&1 &
COPIER=$!
for stage in ${1//,/ }; do
  L=$(left); echo "== $stage: ${L}s left"
  case $stage in
    trace)
      timeout $((L - ${RESERVE:-25})) python3 benchmarks/profile_step.py --envs ${ENVS:-256} --impl warp \
        --scene implicit_2.08ms_warp_fused_tol1e-4 --stages time,trace --iterations 1 ${TRACE_FLAGS:-} --out /tmp/trace \
        > >(filt > $OUT/summary.md) 2> >(filt > $OUT/profile.log)
      rc=$?; echo "trace rc=$rc t=$(( $(date +%s) - S ))"; sleep 1  # the filters' last lines
      # a crash (139) with time left: once more with FALLBACK_FLAGS, the first try's log kept
      if [ $rc = 139 ] && [ -n "${FALLBACK_FLAGS+x}" ] && [ $(left) -gt 200 ]; then
        mv $OUT/profile.log $OUT/profile_crashed.log; rm -rf /tmp/trace; echo "== fallback: ${FALLBACK_FLAGS}"
        timeout $(( $(left) - ${RESERVE:-25})) python3 benchmarks/profile_step.py --envs ${ENVS:-256} --impl warp \
          --scene implicit_2.08ms_warp_fused_tol1e-4 --stages time,trace --iterations 1 ${FALLBACK_FLAGS} --out /tmp/trace \
          > >(filt > $OUT/summary.md) 2> >(filt > $OUT/profile.log)
        echo "fallback rc=$? t=$(( $(date +%s) - S ))"; sleep 1; fi
      cp /tmp/trace/profile.json $OUT/ 2>/dev/null; find /tmp/trace -type f -printf "%s %p\n" | sort -n | tail -6
      # the raw trace, gzipped, in at most 3 chunks of 15 MB: with the 5 other files, the 8 the device returns
      for f in $(find /tmp/trace -name "*.xplane.pb"); do gzip -1 -c $f > /tmp/xplane.pb.gz; done
      cp /tmp/trace/step.hlo.txt.gz $OUT/ 2>/dev/null  # the split's other input
      if [ -f /tmp/xplane.pb.gz ] && [ $(stat -c %s /tmp/xplane.pb.gz) -le 45000000 ]; then
        split -b 15000000 -d /tmp/xplane.pb.gz $OUT/xplane.pb.gz.; fi; ls -l /tmp/xplane.pb.gz $OUT
      tail -6 $OUT/profile.log | cut -c1-400; cat $OUT/summary.md ;;
    split)
      timeout $((L - 10)) python3 benchmarks/profile_step.py --envs ${ENVS:-256} --stages split --out /tmp/trace \
        > >(filt > $OUT/summary_split.md) 2> >(filt > $OUT/split.log)
      echo "split rc=$? t=$(( $(date +%s) - S ))"; sleep 1; cp /tmp/trace/profile.json $OUT/ 2>/dev/null
      cat $OUT/split.log $OUT/summary_split.md ;;
    accuracy)
      [ $L -gt 60 ] || { echo "accuracy: too little time"; continue; }
      timeout $((L - 5)) python3 benchmarks/warp_accuracy.py run $OUT/accuracy \
        --settings implicit_48steps_finger8_tol1e-4_fused,implicit_48steps_finger8_tol1e-4 2>&1 | filt > $OUT/accuracy.log
      echo "accuracy rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -3 $OUT/accuracy.log | cut -c1-500 ;;
  esac
done
kill $COPIER 2>/dev/null; cp /tmp/trace/profile.json $OUT/ 2>/dev/null
echo "done t=$(( $(date +%s) - S ))"
