"""A maze's env step with MJX's broadphase at `Maze.pair_limit` (envs.py's default) against the
full model (every wall pair, JaxGCRL's): contacts per physics step, compile time and the env-only
ceiling (benchmarks/throughput.py: the training rollout with its auto-reset, random actions),
and how far a rollout of the two drifts apart beside the drift of the full model against itself
at another batch size (the physics' own float-rounding floor). BENCHMARKS.md §20.

    python benchmarks/maze_broadphase.py --tasks ant_u_maze,ant_big_maze --num-envs 256 --out maze_broadphase.jsonl

One JSON line per task, backend and model (printed, and appended to --out).
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import jax  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
import hcrl  # noqa: E402
import throughput  # noqa: E402


def drift(env_a, env_b, steps: int, n: int = 16, n_b: int = 16):
    """Max |obs difference| after each step of `steps` under the same pseudo-random actions, env_a
    run at n envs and env_b at n_b (the first n compared)."""
    keys = jax.random.split(jax.random.PRNGKey(1), n_b)
    actions = jax.random.uniform(jax.random.PRNGKey(2), (steps, n_b, env_a.action_size), minval=-1, maxval=1)

    def roll(env, k):
        def one(st, a):
            st = jax.vmap(env.step)(st, a)
            return st, st.obs[:n]
        return jax.lax.scan(one, jax.vmap(env.reset)(keys[:k]), actions[:, :k])[1]

    a, b = jax.jit(lambda: roll(env_a, n))(), jax.jit(lambda: roll(env_b, n_b))()
    return np.abs(np.asarray(a) - np.asarray(b)).max(axis=(1, 2))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default="ant_u_maze,ant_big_maze")
    p.add_argument("--backend", default="auto")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256])
    p.add_argument("--repeats", type=int, default=5, help="timed unrolls (median)")
    p.add_argument("--drift-steps", type=int, default=100, help="0: no drift rollouts")
    p.add_argument("--out", default="")
    a = p.parse_args()
    marks = [m for m in (1, 10, 50, 100, 200, 500) if m <= a.drift_steps]
    for task in a.tasks.split(","):
        models = {"broadphase": envs.make_env(task, a.backend), "all_walls": envs.make_env(task, a.backend, maze_broadphase=False)}
        floor = drift(models["all_walls"], models["all_walls"], a.drift_steps, n_b=19) if a.drift_steps else None
        cull = drift(models["broadphase"], models["all_walls"], a.drift_steps) if a.drift_steps else None
        for model, env in models.items():
            for n in a.num_envs:
                info, roll, es = throughput.prepare_ceiling(task, env.backend, n, env=env)
                row = {**throughput.measure_ceiling(info, roll, es, repeats=a.repeats), "model": model,
                       "ncon": int(envs.mjx.make_data(env.sys)._impl.ncon),
                       "versions": hcrl.versions(), "date": time.strftime("%Y-%m-%d")}
                if model == "broadphase" and floor is not None:
                    row["obs_drift_vs_all_walls"] = {m: float(cull[m - 1]) for m in marks}
                    row["obs_drift_all_walls_16_vs_19_envs"] = {m: float(floor[m - 1]) for m in marks}
                line = json.dumps(row)
                print(line, flush=True)
                if a.out:
                    with open(a.out, "a") as f:
                        f.write(line + "\n")


if __name__ == "__main__":
    main()
