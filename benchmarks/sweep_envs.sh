#!/bin/bash
# Env-only ceiling of every registered task (BENCHMARKS.md §1c). Compiling dominates, so one
# worker process per task compiles its rollouts in parallel with the others; when all have
# compiled, they time one after another under a file lock, so one measurement at a time uses
# the GPU and no worker is compiling meanwhile.
#   OUT=sweep bash benchmarks/sweep_envs.sh            (every task, 256 and 1024 envs)
#   TASKS="ant cheetah" SIZES="256" REPEATS=2 bash benchmarks/sweep_envs.sh   (REPEATS: timed unrolls, default 5)
# Writes $OUT/ceiling.json (all tasks) and $OUT/workers.log. After BUDGET seconds (default 540)
# the workers are stopped and whatever was timed by then is still written.
set -u
BUDGET=${BUDGET:-540}
OUT=${OUT:-sweep}
SIZES=${SIZES:-256 1024}
TASKS=${TASKS:-$(python3 -c "import envs; print(' '.join(sorted(envs.REGISTRY)))" 2>/dev/null | tail -n 1)}
N=$(echo $TASKS | wc -w)
SYNC=$(mktemp -d)
mkdir -p "$OUT"
t0=$(date +%s)
# every worker must run at once (-P N): each waits for all the others before timing
printf '%s\n' $TASKS | XLA_PYTHON_CLIENT_PREALLOCATE=false timeout "$BUDGET" xargs -P "$N" -I{} sh -c \
  "python3 benchmarks/throughput.py --env {} --num-envs $SIZES --repeats ${REPEATS:-5} --sync-dir $SYNC --workers $N --out $SYNC/{}.json > $SYNC/{}.log 2>&1 || { echo 'worker failed: {}'; touch $SYNC/compiled_failed_{}; }"
cat "$SYNC"/*.log > "$OUT/workers.log"
python3 - "$SYNC" "$OUT/ceiling.json" <<'PY'
import glob, json, sys
runs = []
for f in sorted(glob.glob(sys.argv[1] + "/*.json")):
    try:
        runs.append(json.load(open(f)))
    except ValueError:  # a worker stopped at the budget in the middle of writing
        print("unreadable:", f)
out = {k: runs[0][k] for k in ("device", "jax", "date", "versions")} if runs else {}
out["ceiling"] = [c for r in runs for c in r["ceiling"]]
json.dump(out, open(sys.argv[2], "w"), indent=1)
for c in out["ceiling"]:
    print(f"{c['env']:<24}{c['num_envs']:>6}{c['env_steps_per_s']:>14,.0f}  compile {c['compile_s']:.0f} s")
PY
echo "sweep: $(( $(date +%s) - t0 )) s"
