"""Why does the MJX ant terminate? Rollouts without resets, counting the episodes that leave the
healthy torso-height range (0.2, 1.0), split into falling (z < 0.2) and flying (z > 1.0).

    python benchmarks/ant_health.py --num-envs 32 --steps 200            # MJX, per solver setting
    python benchmarks/ant_health.py --engine c --num-envs 32 --steps 200  # MuJoCo's C engine:
        zero vs random actions, with and without the reset noise, JaxGCRL's and MuJoCo's own options
"""
import argparse
import os
import sys

import jax
import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--engine", choices=["mjx", "c"], default="mjx")
p.add_argument("--num-envs", type=int, default=64)
p.add_argument("--steps", type=int, default=300)
p.add_argument("--settings", nargs="+", default=["1,4", "4,8", "10,20"])
a = p.parse_args()


def report(label, z):
    """z: (steps, envs) torso height."""
    low, high = (z < 0.2).any(0), (z > 1.0).any(0)
    first = np.where((z < 0.2) | (z > 1.0), np.arange(z.shape[0])[:, None], z.shape[0]).min(0)
    print(f"{label}: unhealthy in {np.mean(low | high):.2f} of episodes (fell {low.mean():.2f}, flew "
          f"{high.mean():.2f}), median first exit step {np.median(first):.0f}, z range [{z.min():.2f}, "
          f"{z.max():.2f}]", flush=True)


if a.engine == "mjx":
    for setting in a.settings:
        it, ls = map(int, setting.split(","))
        env = envs.Ant()
        env.sys = env.sys.tree_replace({"opt.iterations": it, "opt.ls_iterations": ls})

        @jax.jit
        def roll(key):
            s = jax.vmap(env.reset)(jax.random.split(key, a.num_envs))
            acts = jax.random.uniform(jax.random.fold_in(key, 1), (a.steps, a.num_envs, 8), minval=-1, maxval=1)
            return jax.lax.scan(lambda s, u: (jax.vmap(env.step)(s, u),) * 2, s, acts)[1].pipeline_state.x.pos[:, :, 0, 2]

        report(f"MJX, iterations {it:>2} ls {ls:>2}, random actions", np.asarray(roll(jax.random.PRNGKey(0))))
else:
    xml, init = envs.ant_xml(), np.array([*envs.ANT_INIT_QPOS, 0.0, 0.0])
    fast = dict(solver=mujoco.mjtSolver.mjSOL_NEWTON, iterations=1, ls_iterations=4,
                disableflags=int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP))
    cases = [("JaxGCRL MJX options", fast, 0.01, 5), ("MuJoCo's own options (ant.xml)", {}, 0.01, 5),
             ("ant.xml options, timestep 0.005 x 10", {}, 0.005, 10)]
    for label, opt, timestep, frames in cases:
        for actions in ("zero", "random"):
            for noise in (0.1, 0.0):
                m = mujoco.MjModel.from_xml_string(xml)
                m.opt.timestep = timestep
                for k, v in opt.items():
                    setattr(m.opt, k, v)
                rng, z = np.random.default_rng(0), np.zeros((a.steps, a.num_envs))
                for e in range(a.num_envs):
                    d = mujoco.MjData(m)  # JaxGCRL's reset noise: U(-s, s) on qpos, s * N(0, 1) on qvel
                    d.qpos[:] = init + rng.uniform(-noise, noise, m.nq)
                    d.qvel[:] = noise * rng.normal(size=m.nv)
                    d.qpos[-2:], d.qvel[-2:] = 0.0, 0.0  # the target slides
                    for t in range(a.steps):
                        d.ctrl[:] = rng.uniform(-1, 1, m.nu) if actions == "random" else 0.0
                        for _ in range(frames):
                            mujoco.mj_step(m, d)
                        z[t, e] = d.qpos[2]
                report(f"C MuJoCo, {label}, {actions} actions, reset noise {noise}", z)
