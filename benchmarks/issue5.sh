#!/bin/bash
# The device calls of the performance issue (BENCHMARKS.md §7), one stage per call:
#   STAGE=speed  the update A/B of --flat-adam (its result decided the variant used after it and,
#                since, the default), one training step at 256/1024/4096 envs for hcrl and crl,
#                5 seeds, spring's env-only ceiling (ran 2026-12-13, before the defaults changed)
#   STAGE=seeds  with today's defaults: one training step of 1 and of 5 seeds (hcrl)
#   STAGE=scaling_crl  crl's training step at 256/1024/4096 envs (its default update_unroll is now 4)
#   STAGE=e2e    a 10M-step HCRL run end to end with 10 evaluations (no compile cache: honest compile)
#   STAGE=breakdown5  where the time of a 5-seed HCRL training step goes (collect / sample / updates)
#   STAGE=metrics  the training metrics' cost: the update scan with the last update's metrics (the default)
#                and with every update's (--metrics-every-update), and one training step, hcrl and crl
#   STAGE=learn  the learning check: ALGOS (default "crl hcrl"), SEEDS (default 3) seeds, 10M env steps, brax
#                spring ant, NUM_ENVS (default 256) envs per seed, each algo under its own limit
#                (LIMIT_CRL, LIMIT_HCRL seconds); EXTRA adds Args fields, e.g. EXTRA=eval_sampled=True
# STAGE may list several stages, run in order: STAGE="learn seeds".
# FLAT=True|False sets --flat-adam in the e2e and learn stages (default: the default, True).
set -u
OUT=${OUT:-perf5}; mkdir -p "$OUT"
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader
T="python3 benchmarks/throughput.py --env ant --skip-ceiling"
for stage in ${STAGE:-speed}; do
echo "STAGE $stage $(date +%T)"
case $stage in
speed)
  export JAX_COMPILATION_CACHE_DIR=/tmp/jcache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
  timeout 200 $T --algos hcrl crl --updates-only "flat_adam=False,update_unroll=1" flat_adam=True \
    flat_adam=True,update_unroll=4 --out "$OUT/updates.json" 2>&1 | grep '^{'
  # the rule, fixed before the call: flat Adam becomes the default if it makes an HCRL update >= 2% faster
  FLAT=$(python3 -c "import json; u = {(r['algo'], json.dumps(r['variant'])): r['per_update_us'] for r in json.load(open('$OUT/updates.json'))['updates']}; print(u[('hcrl', '{\"flat_adam\": true}')] < 0.98 * u[('hcrl', '{\"flat_adam\": false, \"update_unroll\": 1}')])" || echo False)
  echo "DECISION flat_adam=$FLAT"
  timeout 330 $T --algos hcrl crl --num-envs 256 1024 4096 --seeds-step 1 --set flat_adam=$FLAT update_unroll=1 \
    --out "$OUT/scaling.json" 2>&1 | grep '^{'
  timeout 90 $T --algos hcrl --seeds-step 5 --set flat_adam=$FLAT --out "$OUT/seeds5.json" 2>&1 | grep '^{'
  timeout 60 python3 benchmarks/throughput.py --env ant --backend spring --num-envs 256 --out "$OUT/spring_ceiling.json" 2>&1 | grep '^{'
  ;;
seeds)
  export JAX_COMPILATION_CACHE_DIR=/tmp/jcache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
  timeout ${LIMIT_SEEDS:-250} $T --algos hcrl --seeds-step 1 5 --out "$OUT/seeds.json" 2>&1 | grep '^{'
  ;;
scaling_crl)
  export JAX_COMPILATION_CACHE_DIR=/tmp/jcache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
  timeout ${LIMIT_SCALING:-200} $T --algos crl --num-envs 256 1024 4096 --seeds-step 1 --out "$OUT/scaling_crl.json" 2>&1 | grep '^{'
  ;;
breakdown5)
  export JAX_COMPILATION_CACHE_DIR=/tmp/jcache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
  timeout ${LIMIT_BREAKDOWN:-200} $T --algos hcrl --breakdown --num-seeds 5 --out "$OUT/breakdown5.json" 2>&1 | grep '^{\|^breakdown'
  ;;
metrics)  # today's default (the last update's metrics) against --metrics-every-update (how the trainer ran
  # before it): the update scan of each, and the default's training step, for hcrl and crl
  export JAX_COMPILATION_CACHE_DIR=/tmp/jcache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
  timeout ${LIMIT_METRICS:-220} $T --algos hcrl crl --updates-only "" metrics_every_update=True --seeds-step 1 \
    --out "$OUT/metrics.json" 2>&1 | grep '^{'
  ;;
e2e)
  timeout ${LIMIT_E2E:-400} $T --algos hcrl --train-steps 10000000 --num-evals 10 --set flat_adam=${FLAT:-True} \
    --out "$OUT/e2e.json" 2>&1 | grep -v Warning
  ;;
learn)
  for algo in ${ALGOS:-crl hcrl}; do  # each under its own limit, so the call ends inside its 600 s
    limit=$([ $algo = crl ] && echo ${LIMIT_CRL:-220} || echo ${LIMIT_HCRL:-340})
    timeout $limit $T --algos $algo --num-envs ${NUM_ENVS:-256} --train-steps 10000000 --num-evals 10 --num-seeds ${SEEDS:-3} \
      --set backend=spring flat_adam=${FLAT:-True} logdir=$OUT/runs ${EXTRA:-} --out "$OUT/learn_$algo.json" 2>&1 | grep -v Warning
  done
  ;;
esac
done
