#!/bin/bash
# The queue of device calls for the open issues, one or more stages per call (STAGE="a b").
# Every run writes under $OUT/runs and its progress.csv / summary.json are copied flat into $OUT
# as soon as it ends (or is cut by its limit), so a lost machine loses one run, not the call.
#   STAGE=headline  the README's command, `python hcrl.py --env ant --energy norm`, with 3 seeds
#                   (the paper config: 256 envs, 10M env steps, brax spring under --backend auto)
#   STAGE=crl       the same with --algo crl (the one-stage baseline beside it)
# LIMIT (seconds per run, default 560) bounds each run inside the call's 600 s.
set -u
OUT=${OUT:-out}; mkdir -p "$OUT/runs"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader
run() {  # run NAME ARGS...: one training run, its files copied to $OUT/NAME_{progress.csv,summary.json}
  local name=$1; shift
  echo "RUN $name $(date +%T): python3 hcrl.py $*"
  timeout ${LIMIT:-560} python3 hcrl.py --logdir "$OUT/runs/$name" "$@" 2>&1 | tee "$OUT/${name}.log" | grep -v "^$"
  local dir; dir=$(ls -d "$OUT/runs/$name"/*/ 2>/dev/null | head -1)
  [ -n "$dir" ] && cp "$dir/progress.csv" "$OUT/${name}_progress.csv" 2>/dev/null
  [ -n "$dir" ] && cp "$dir/summary.json" "$OUT/${name}_summary.json" 2>/dev/null
  rm -rf "$OUT/runs/$name"
}
for stage in ${STAGE:-headline}; do
case $stage in
headline) run headline_hcrl_ant_3seeds --env ant --energy norm --num-seeds 3 ;;
crl) run headline_crl_ant_3seeds --env ant --energy norm --num-seeds 3 --algo crl ;;
*) echo "unknown stage $stage"; exit 2 ;;
esac
done
rm -rf "$OUT/runs"
