#!/bin/bash
# Env-only ceiling of every registered task (BENCHMARKS.md §1c). Compiling dominates, so the
# rollouts are compiled first by parallel processes into a persistent cache; then one process
# times the tasks one after another, so only one measurement uses the GPU at a time.
#   OUT=sweep bash benchmarks/sweep_envs.sh            (every task, 256 and 1024 envs)
#   TASKS="ant cheetah" SIZES="256" bash benchmarks/sweep_envs.sh
# Writes $OUT/compile.json and compile.log (the parallel phase) and $OUT/ceiling.json.
set -u
OUT=${OUT:-sweep}
CACHE=${CACHE:-/tmp/hcrl_sweep_cache}
P=${P:-16}
SIZES=${SIZES:-256 1024}
TASKS=${TASKS:-$(python3 -c "import envs; print(' '.join(sorted(envs.REGISTRY)))" 2>/dev/null | tail -n 1)}
WORK=$(mktemp -d)
mkdir -p "$OUT"
t0=$(date +%s)
printf '%s\n' $TASKS | XLA_PYTHON_CLIENT_PREALLOCATE=false xargs -P "$P" -I{} sh -c \
  "python3 benchmarks/throughput.py --env {} --num-envs $SIZES --compile-only --cache $CACHE --out $WORK/{}.json > $WORK/{}.log 2>&1 || echo 'compile failed: {}'"
echo "parallel compile: $(( $(date +%s) - t0 )) s"
cat "$WORK"/*.log > "$OUT/compile.log"
python3 - "$WORK" "$OUT/compile.json" <<'PY'
import glob, json, sys
rows = [c for f in sorted(glob.glob(sys.argv[1] + "/*.json")) for c in json.load(open(f))["ceiling"]]
json.dump(rows, open(sys.argv[2], "w"), indent=1)
PY
python3 benchmarks/throughput.py --env "$(echo $TASKS | tr ' ' ,)" --num-envs $SIZES --repeats 5 \
  --cache "$CACHE" --out "$OUT/ceiling.json"
echo "sweep: $(( $(date +%s) - t0 )) s"
