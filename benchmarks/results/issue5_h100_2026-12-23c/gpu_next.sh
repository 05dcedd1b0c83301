#!/usr/bin/env bash
# This session's device calls (archived with the results). Usage: bash gpu_next.sh STAGES LIMIT
# STAGES: comma list of
#   parts  the training step's PPO and estimator learning timed alone at 12,000 envs
#          (benchmarks/profile_step.py --stages parts) per VARIANTS (default "plain flat graphs":
#          as is, ActiveConfig.flat_optimiser, XLA's while loops and conditionals in CUDA graphs),
#          each in its own process, with its own Warp kernel cache (the preset's stays bare);
#   paper  the preset, resumed (skipped once finished);
#   whole  the whole preset as ONE process that outlives the call (setsid: the device README says
#          such a process "runs on until the machine goes back"): the first call starts it, every
#          call waits for it until LIMIT is near, and the call that sees it end prints its wall time
#          (process start to exit, imports and all). DUMMY=S runs `sleep S` instead (a test of the
#          mechanism). Goal 1's bench is the forty-second session's helper's `big` stage.
# Every command is bounded by what is left of LIMIT seconds; a stage that cannot fit is skipped.
S=$(date +%s); LIM=${2:-570}
bash .wheels/install.sh > $OUT/install_$S.log 2>&1; echo install_rc=$? t=$(( $(date +%s) - S ))
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
GRAPH_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
SCENE=${SCENE:-implicit_2ms_warp_fused_tol1e-4}
filt() { grep -v -e "iterations limit" -e warn_overflow -e "^Module"; }
left() { echo $((LIM - ($(date +%s) - S))); }
for stage in ${1//,/ }; do
  L=$(left); echo "== $stage: ${L}s left"
  case $stage in
    parts)
      for v in ${VARIANTS:-plain flat graphs}; do
        L=$(left); [ $L -gt 60 ] || { echo "parts $v: too little time"; continue; }
        flags=""; extra=""
        [ $v = graphs ] && flags=$GRAPH_FLAGS
        [ $v = flat ] && extra=--flat-optimiser
        env ${flags:+XLA_FLAGS=$flags} WARP_CACHE_PATH=/tmp/warp_parts timeout $((L - 5)) python3 benchmarks/profile_step.py \
          --envs ${ENVS:-12000} --impl warp --scene $SCENE --stages parts --parts ppo,estimator $extra \
          --out $OUT/parts_$v 2>&1 | filt > $OUT/parts_$v.log
        echo "parts $v rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"
        grep -e "^part " -e "rror" $OUT/parts_$v.log | cut -c1-400
      done ;;
    paper)
      grep -q finished /tmp/paper/stages.md 2>/dev/null && { echo "paper: already finished"; continue; }
      [ $L -gt 90 ] || continue
      JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache timeout $((L - 5)) python3 train.py --preset paper --out /tmp/paper \
        --impl warp --scene $SCENE --time-limit $((L - 30)) --quiet 2>&1 | filt > $OUT/paper_$S.log
      rc=${PIPESTATUS[0]}
      echo "paper rc=$rc t=$(( $(date +%s) - S ))"; tail -25 $OUT/paper_$S.log | cut -c1-300
      cat /tmp/paper/stages.md 2>/dev/null
      (cd /tmp/paper && find . -type f -size -2M | tar czf $OUT/paper.tgz -T -) ;;
    whole)
      if [ ! -f /tmp/whole.start ]; then
        cmd="python3 train.py --preset paper --out /tmp/whole --impl warp --scene $SCENE --quiet"
        [ -n "${DUMMY:-}" ] && cmd="sleep $DUMMY"
        date +%s > /tmp/whole.start
        setsid nohup bash -c "$cmd > /tmp/whole.log 2>&1; echo \$? > /tmp/whole.rc; date +%s > /tmp/whole.end" \
          < /dev/null > /dev/null 2>&1 &
        echo "whole: started: $cmd"
      fi
      while [ ! -f /tmp/whole.end ] && [ $(left) -gt 15 ]; do sleep 2; done
      st=$(cat /tmp/whole.start)
      if [ -f /tmp/whole.end ]; then
        echo "whole: ended rc=$(cat /tmp/whole.rc), wall $(( $(cat /tmp/whole.end) - st )) s"
      else
        echo "whole: still running after $(( $(date +%s) - st )) s"
      fi
      filt < /tmp/whole.log > $OUT/whole.log; tail -3 $OUT/whole.log | cut -c1-300
      cat /tmp/whole/stages.md 2>/dev/null
      [ -d /tmp/whole ] && (cd /tmp/whole && find . -type f -size -2M | tar czf $OUT/whole.tgz -T -) ;;
  esac
done
echo "done t=$(( $(date +%s) - S ))"
