#!/usr/bin/env bash
# This session's last device call: install, then the preset from a bare machine for what is left
# of LIMIT seconds (compare-modes always runs to its end; the active stage pauses at the limit).
S=$(date +%s); LIM=${1:-280}
bash .wheels/install.sh > $OUT/install.log 2>&1; echo install_rc=$? t=$(( $(date +%s) - S ))
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
L=$((LIM - ($(date +%s) - S)))
stamp() { python3 -u -c "import sys,time; t=time.time()
for l in sys.stdin: print(f'{time.time()-t:7.1f} {l.rstrip()}', flush=True)"; }
JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache XLA_PYTHON_CLIENT_PREALLOCATE=false timeout $((L - 5)) python3 train.py \
  --preset paper --out /tmp/paper --impl warp --scene implicit_2ms_warp_fused_tol1e-4 --time-limit $((L - 40)) 2>&1 \
  | tr '\r' '\n' | grep -v -e "iterations limit" -e warn_overflow -e "^Module" | stamp > $OUT/paper.log
echo "paper rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"
grep -v "episodes.*%" $OUT/paper.log | tail -30 | cut -c1-300
cat /tmp/paper/modes/timings.json 2>/dev/null; echo; cat /tmp/paper/stages.md 2>/dev/null
(cd /tmp/paper && find . -type f -size -2M | tar czf $OUT/paper.tgz -T -)
echo "done t=$(( $(date +%s) - S ))"
