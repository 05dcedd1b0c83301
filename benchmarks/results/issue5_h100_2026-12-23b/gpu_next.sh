#!/usr/bin/env bash
# This session's device calls (archived with the results). Usage: bash gpu_next.sh STAGES LIMIT
# STAGES: comma list of paper (the preset, resumed; skipped once finished), modes (the preset's
# first stage alone) and big (the
# whole-episode bench at ENVS, default 81,920). Every command is bounded by what is left of
# LIMIT seconds; a stage that cannot fit is skipped.
S=$(date +%s); LIM=${2:-570}
bash .wheels/install.sh > $OUT/install_$S.log 2>&1; echo install_rc=$? t=$(( $(date +%s) - S ))
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
filt() { grep -v -e "iterations limit" -e warn_overflow -e "^Module"; }
left() { echo $((LIM - ($(date +%s) - S))); }
for stage in ${1//,/ }; do
  L=$(left); echo "== $stage: ${L}s left"
  case $stage in
    paper)
      grep -q finished /tmp/paper/stages.md 2>/dev/null && { echo "paper: already finished"; continue; }
      [ $L -gt 90 ] || continue
      JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache timeout $((L - 5)) python3 train.py --preset paper --out /tmp/paper \
        --impl warp --scene ${SCENE:-implicit_2ms_warp_fused_tol1e-4} --time-limit $((L - 30)) --quiet 2>&1 | filt > $OUT/paper_$S.log
      echo "paper rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -25 $OUT/paper_$S.log | cut -c1-300
      cat /tmp/paper/stages.md 2>/dev/null
      (cd /tmp/paper && find . -type f -size -2M | tar czf $OUT/paper.tgz -T -) ;;
    modes)
      # the preset's first stage alone (--time-limit 1: compare-modes runs to its end, RL pauses at once)
      JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache timeout $((L - 5)) python3 train.py --preset paper --out /tmp/modes \
        --impl warp --scene ${SCENE:-implicit_2ms_warp_fused_tol1e-4} --time-limit 1 --quiet 2>&1 | filt > $OUT/modes_$S.log
      echo "modes rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -25 $OUT/modes_$S.log | cut -c1-300
      cat /tmp/modes/stages.md 2>/dev/null
      (cd /tmp/modes && find . -type f -size -2M | tar czf $OUT/modes.tgz -T -) ;;
    big)
      [ $L -gt 300 ] || { echo "big: too little time"; continue; }
      (while sleep 1; do nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits; done > $OUT/smi_big.txt) &
      SMI=$!
      XLA_PYTHON_CLIENT_PREALLOCATE=false timeout $((L - 5)) python3 -m mjx_dlo bench --impl warp --scene implicit_2ms \
        --bending-solver warp_fused --tolerance 1e-4 --envs ${ENVS:-81920} --graph-mode warp \
        --out $OUT/big.jsonl 2>&1 | filt > $OUT/big_$S.log
      echo "big rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; kill $SMI; tail -3 $OUT/big_$S.log | cut -c1-1500
      echo "smi peak MiB: $(sort -n $OUT/smi_big.txt | tail -1)" ;;
  esac
done
echo "done t=$(( $(date +%s) - S ))"
