#!/bin/bash
# One device call: the update scan of the last commit (runs/old, copied from git HEAD) against
# the working tree and its update_unroll variants, then one vmapped training step at 1 and 5 seeds.
set -u
OUT=${OUT:-perf}; mkdir -p "$OUT"
nvidia-smi --query-gpu=name --format=csv,noheader
python3 runs/old/benchmarks/throughput.py --env ant --num-envs 256 --algos hcrl crl --updates-only "" \
  --skip-ceiling --out "$OUT/updates_old.json" 2>&1 | grep '^{'
python3 benchmarks/throughput.py --env ant --num-envs 256 --algos hcrl crl \
  --updates-only "" "update_unroll=2" "update_unroll=4" "update_unroll=8" --skip-ceiling --out "$OUT/updates_new.json" 2>&1 | grep '^{'
python3 benchmarks/throughput.py --env ant --num-envs 256 --algos hcrl --seeds-step 1 5 --skip-ceiling \
  --out "$OUT/seeds.json" 2>&1 | grep '^{'
