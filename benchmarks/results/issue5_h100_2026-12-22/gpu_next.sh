#!/usr/bin/env bash
# This session's device calls (not committed). Usage: bash gpu_next.sh bench|paper|lr LIMIT
S=$(date +%s); LIM=${2:-570}
bash .wheels/install.sh > $OUT/install.log 2>&1; echo install_rc=$?
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
filt() { grep -v -e "iterations limit" -e warn_overflow -e "^Module"; }
left() { echo $((LIM - ($(date +%s) - S))); }
if [ "$1" = bench ]; then
  for run in 49152:0.5 49152:grow 32768:0.5; do
    n=${run%:*}; f=${run#*:}
    if [ $f = grow ]; then export XLA_PYTHON_CLIENT_PREALLOCATE=false; unset XLA_PYTHON_CLIENT_MEM_FRACTION
    else export XLA_PYTHON_CLIENT_MEM_FRACTION=$f; unset XLA_PYTHON_CLIENT_PREALLOCATE; fi
    timeout $(( $(left) < 420 ? $(left) - 10 : 410 )) python3 -m mjx_dlo bench --impl warp --scene implicit_2ms \
      --bending-solver warp_fused --tolerance 1e-4 --envs $n --out $OUT/bench_${n}_$f.jsonl 2>&1 | filt > $OUT/bench_${n}_$f.log
    r=${PIPESTATUS[0]}; echo "bench $n frac $f rc=$r t=$(( $(date +%s) - S ))"; tail -4 $OUT/bench_${n}_$f.log | cut -c1-300
    [ $r = 0 ] && break
    [ $(left) -lt 300 ] && break
  done
fi
if [ "$1" = lr ]; then
  mkdir -p /tmp/paper/modes/data
  for m in ${MODES:-1}; do
    [ -d /tmp/paper/modes/data/mode$m ] || { python3 -m mjx_dlo generate --mode $m --episodes 10000 --impl warp \
      --scene implicit_2ms_warp_fused --envs 10240 --out /tmp/paper/modes/data/mode$m 2>&1 | filt | tail -2 | cut -c1-300;
      echo "generate $m rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; }
    timeout $(( $(left) - 20 )) python3 benchmarks/cnn_lr_drop.py /tmp/paper/modes/data $OUT/lr_drop.jsonl \
      --modes $m --seeds 0,1,2 2>&1 | filt > $OUT/lr_$m.log
    echo "lr $m rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -6 $OUT/lr_$m.log | cut -c1-400
  done
fi
unset XLA_PYTHON_CLIENT_MEM_FRACTION XLA_PYTHON_CLIENT_PREALLOCATE
L=$(left); echo "paper gets ${L}s"
if [ $L -gt 60 ]; then
  timeout $((L + 20)) python3 train.py --preset paper --out /tmp/paper --impl warp --scene implicit_2ms_warp_fused \
    --time-limit $((L - 15)) --quiet 2>&1 | filt > $OUT/paper_$S.log
  echo "paper rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -25 $OUT/paper_$S.log | cut -c1-300
  cat /tmp/paper/stages.md 2>/dev/null
  (cd /tmp/paper && find . -type f -size -2M | tar czf $OUT/paper.tgz -T -)
fi
