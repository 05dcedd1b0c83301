#!/usr/bin/env bash
# This session's device calls (archived with the results). Usage: bash gpu_next.sh STAGES LIMIT
# STAGES: comma list of paper (the preset, resumed; skipped once finished), probe (graph modes'
# memory at 16,384 envs), big (whole-episode bench at the batch the probe says fits). Every command
# is bounded by what is left of LIMIT seconds; a stage that cannot fit is skipped.
S=$(date +%s); LIM=${2:-570}
bash .wheels/install.sh > $OUT/install_$S.log 2>&1; echo install_rc=$? t=$(( $(date +%s) - S ))
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
filt() { grep -v -e "iterations limit" -e warn_overflow -e "^Module"; }
left() { echo $((LIM - ($(date +%s) - S))); }
mkdir -p /tmp/issue5
for stage in ${1//,/ }; do
  L=$(left); echo "== $stage: ${L}s left"
  case $stage in
    paper)
      grep -q finished /tmp/paper/stages.md 2>/dev/null && { echo "paper: already finished"; continue; }
      [ $L -gt 90 ] || continue
      JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache timeout $((L - 5)) python3 train.py --preset paper --out /tmp/paper \
        --impl warp --scene implicit_2ms_warp_fused --time-limit $((L - 30)) --quiet 2>&1 | filt > $OUT/paper_$S.log
      echo "paper rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -25 $OUT/paper_$S.log | cut -c1-300
      cat /tmp/paper/stages.md 2>/dev/null
      (cd /tmp/paper && find . -type f -size -2M | tar czf $OUT/paper.tgz -T -) ;;
    probe)
      [ $L -gt 150 ] || { echo "probe: too little time"; continue; }
      LIMIT=$((L - 10)) OUT=$OUT bash benchmarks/gpu_issue5.sh graph_mode 16384 ${MODES:-warp,none}
      # The largest batch (a multiple of 4,096, at most 65,536) each mode's used memory per world
      # allows in 95 % of the card, and the mode that allows the most: /tmp/issue5/big.
      python3 - <<'EOF'
import json, glob, subprocess
total = int(subprocess.check_output(["nvidia-smi", "--query-gpu=memory.total", "--format=csv,noheader,nounits"]).split()[0])
best = None
for line in open("/tmp/issue5/graph_mode.jsonl"):
    r = json.loads(line); m = r["graph_mode"]
    peak = max(int(x) for x in open(f"/tmp/issue5/smi_{r['envs']}_{m}.txt").read().split())
    n = min(65536, int(0.95 * total / (peak / r["envs"])) // 4096 * 4096)
    print(m, "peak MiB", peak, "MiB/world", round(peak / r["envs"], 4), "fits", n, "sim-s/s", round(r["simulated_s_per_wall_s"], 1),
          "graphs", r.get("warp_graphs"), "jax peak", r.get("jax_peak_bytes"), "warp pool", r.get("warp_pool_peak_bytes"))
    if best is None or n > best[1]: best = (m, n)
open("/tmp/issue5/big", "w").write(f"{best[0]} {best[1]}\n"); print("big:", best)
EOF
      cp /tmp/issue5/graph_mode.jsonl /tmp/issue5/smi_* $OUT/ 2>/dev/null ;;
    big)
      read -r mode n < /tmp/issue5/big || { echo "big: no probe"; continue; }
      [ $L -gt 300 ] || { echo "big: too little time"; continue; }
      XLA_PYTHON_CLIENT_PREALLOCATE=false timeout $((L - 5)) python3 -m mjx_dlo bench --impl warp --scene implicit_2ms \
        --bending-solver warp_fused --tolerance 1e-4 --envs ${ENVS:-$n} --graph-mode ${GMODE:-$mode} \
        --out $OUT/big.jsonl 2>&1 | filt > $OUT/big_$S.log
      echo "big rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -3 $OUT/big_$S.log | cut -c1-1200 ;;
  esac
done
echo "done t=$(( $(date +%s) - S ))"
