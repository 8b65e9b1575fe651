"""Collect-only speed of N seeds batched as hcrl.main batches them (over_seeds): two unrolls
per call, the mean of 3 calls after a warm-up. --src loads hcrl.py from another tree, so two
versions can be compared on one machine (BENCHMARKS.md §3d):

    python benchmarks/seeds_rollout.py --env reacher --num-seeds 3 --num-envs 64
    python benchmarks/seeds_rollout.py --env reacher --num-seeds 3 --num-envs 64 --src runs/old
"""
import argparse
import dataclasses
import os
import sys
import time

p = argparse.ArgumentParser()
p.add_argument("--src", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
p.add_argument("--env", default="reacher")
p.add_argument("--num-seeds", type=int, default=3)
p.add_argument("--num-envs", type=int, default=64)
a = p.parse_args()
sys.path.insert(0, os.path.abspath(a.src))
import jax  # noqa: E402

import envs  # noqa: E402
import hcrl  # noqa: E402

env = envs.make_env(a.env)
args = hcrl.validate(hcrl.Args(env=a.env, num_envs=a.num_envs, batch_size=a.num_envs, num_seeds=a.num_seeds), env)
tr = hcrl.make_train(dataclasses.replace(args, energy=env.energy), env)
ts = jax.jit(hcrl.over_seeds(tr.init, a.num_seeds))(jax.random.split(jax.random.PRNGKey(0), a.num_seeds))
collect = jax.jit(hcrl.over_seeds(lambda ts: tr.prefill(ts, 2), a.num_seeds))
ts = jax.block_until_ready(collect(ts))  # compile and warm up
t0 = time.time()
for _ in range(3):
    ts = jax.block_until_ready(collect(ts))
dt = (time.time() - t0) / 3
steps = a.num_seeds * a.num_envs * 2 * args.unroll_length
print(f"{a.env} x{a.num_seeds} seeds x{a.num_envs} envs ({hcrl.__file__}): {dt * 1e3:.0f} ms per 2 unrolls = "
      f"{steps / dt:,.0f} env steps/s ({jax.devices()[0].device_kind})")
