"""Why does the MJX ant terminate? Random-action rollouts per solver setting: the fraction of
episodes that leave the healthy z range, split into falling (z < 0.2) and flying (z > 1.0).

    python benchmarks/ant_health.py --num-envs 64 --steps 300
"""
import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--num-envs", type=int, default=64)
p.add_argument("--steps", type=int, default=300)
p.add_argument("--settings", nargs="+", default=["1,4", "4,8", "10,20"])
a = p.parse_args()

for setting in a.settings:
    it, ls = map(int, setting.split(","))
    env = envs.Ant()
    env.sys = env.sys.tree_replace({"opt.iterations": it, "opt.ls_iterations": ls})

    @jax.jit
    def roll(key):
        s = jax.vmap(env.reset)(jax.random.split(key, a.num_envs))
        acts = jax.random.uniform(jax.random.fold_in(key, 1), (a.steps, a.num_envs, 8), minval=-1, maxval=1)
        return jax.lax.scan(lambda s, u: (jax.vmap(env.step)(s, u),) * 2, s, acts)[1].pipeline_state.x.pos[:, :, 0, 2]

    z = np.asarray(roll(jax.random.PRNGKey(0)))  # (steps, envs) torso height, no resets
    low, high = (z < 0.2).any(0), (z > 1.0).any(0)
    first = np.where((z < 0.2) | (z > 1.0), np.arange(a.steps)[:, None], a.steps).min(0)
    print(f"iterations {it:>2} ls {ls:>2}: unhealthy in {np.mean(low | high):.2f} of episodes "
          f"(fell {low.mean():.2f}, flew {high.mean():.2f}), median first exit step {np.median(first):.0f}, "
          f"z range [{z.min():.2f}, {z.max():.2f}], mean z {z.mean():.2f}", flush=True)
