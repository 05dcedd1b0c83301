#!/usr/bin/env bash
# The fifty-first session's device calls (archived with the results; `big`'s WARP_CACHE_PATH was
# added after them). Usage, from the repository root: bash gpu_now.sh STAGES LIMIT
# STAGES: comma list of
#   big    goal 1's whole-episode bench at ENVS (default 65,536) for each time step in DTS [ms]
#          (default "2.083333333333333": 48 physics steps a control interval; "2" is every earlier
#          figure's), each in its own process, nvidia-smi sampled every second;
#   ratio  one bench process timing both time steps (2 ms, then 48 steps an interval) at ENVS
#          (default 16,384) over the episodes' first SECS (default 4) simulated seconds;
#   check  benchmarks/results/issue5_h200_2026-12-24c/gpu_fixcheck.py (the preset's RL stage built
#          and compiled beside the generation's steps, `--prepare-during-generation`).
# Every command is bounded by what is left of LIMIT seconds; a stage that cannot fit is skipped.
S=$(date +%s); LIM=${2:-570}
bash .wheels/install.sh > $OUT/install_$S.log 2>&1; echo install_rc=$? t=$(( $(date +%s) - S ))
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
filt() { grep -v -e "iterations limit" -e warn_overflow -e "^Module"; }
left() { echo $((LIM - ($(date +%s) - S))); }
for stage in ${1//,/ }; do
  L=$(left); echo "== $stage: ${L}s left"
  case $stage in
    big)
      for dt in ${DTS:-2.083333333333333}; do g=dt$dt
        L=$(left); [ $L -gt ${BIG_MIN:-290} ] || { echo "big $g: too little time"; continue; }
        (while sleep 1; do nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits; done > $OUT/smi_$g.txt) &
        SMI=$!
        # its own Warp kernel cache, so that a preset run after it on the machine starts bare
        WARP_CACHE_PATH=/tmp/warp_bench timeout $((L - 5)) python3 -m mjx_dlo bench --impl warp --scene implicit_2ms \
          --bending-solver warp_fused --tolerance 1e-4 --envs ${ENVS:-65536} --graph-mode warp --timestep $dt --out $OUT/big_$g.jsonl 2>&1 | filt > $OUT/big_$g.log
        echo "big $g rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; kill $SMI; tail -3 $OUT/big_$g.log | cut -c1-1500
        echo "smi peak MiB: $(sort -n $OUT/smi_$g.txt | tail -1)"
      done ;;
    ratio)
      [ $L -gt 100 ] || { echo "ratio: too little time"; continue; }
      timeout $((L - 5)) python3 -m mjx_dlo bench --impl warp --scene implicit_2ms --bending-solver warp_fused \
        --tolerance 1e-4 --envs ${ENVS:-16384} --graph-mode warp --timestep 2,2.083333333333333 --seconds ${SECS:-4} \
        --out $OUT/ratio.jsonl 2>&1 | filt > $OUT/ratio.log
      echo "ratio rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"
      python3 -c "import json,sys; [print(r['timestep'], round(r['simulated_s_per_wall_s'],1), round(r['wall_s'],1), r['finite'], r.get('warp_graphs')) for r in map(json.loads, open(sys.argv[1]))]" $OUT/ratio.jsonl
      tail -2 $OUT/ratio.log | cut -c1-300 ;;
    check)
      [ $L -gt 100 ] || { echo "check: too little time"; continue; }
      timeout $((L - 5)) python3 benchmarks/results/issue5_h200_2026-12-24c/gpu_fixcheck.py 2>&1 | filt > $OUT/check.log
      echo "check rc=${PIPESTATUS[0]} t=$(( $(date +%s) - S ))"; tail -15 $OUT/check.log | cut -c1-600 ;;
  esac
done
echo "done t=$(( $(date +%s) - S ))"
