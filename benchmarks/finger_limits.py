"""Do the arm's finger boxes touch? They cannot while the finger slides keep within their limits
(test_arm_fingers_cannot_touch_within_their_limits), but MuJoCo's joint limits are soft. This
runs arm_push_easy under env_profile's bang-bang actions (full-force strokes, the gripper driven
shut and open) and reports the finger pair's deepest MJX contact distance, the finger slides at
that step, and MuJoCo's exact distance of the two boxes at that configuration (BENCHMARKS.md §14g).

    JAX_PLATFORMS=cpu python benchmarks/finger_limits.py --num-envs 4 --steps 100
"""
import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import envs  # noqa: E402
import env_profile  # noqa: E402
import mujoco  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="arm_push_easy")
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--steps", type=int, default=100)
    a = p.parse_args()
    env = envs.make_env(a.task)
    m = env.sys.mj_model
    g1, g2 = (m.geom(f"{side}_finger_geom").id for side in ("left", "right"))
    keys = jax.random.split(jax.random.PRNGKey(0), a.num_envs)
    actions = env_profile.probe_actions("bangbang", a.steps, a.num_envs, env.action_size)

    def rollout(keys, actions):
        def one(s, act):
            s = jax.vmap(env.step)(s, act)
            c = s.pipeline_state._impl.contact  # the last substep's collision
            return s, (s.pipeline_state.q, c.dist, c.geom1[0], c.geom2[0])
        return jax.lax.scan(one, jax.vmap(env.reset)(keys), actions)[1]

    q, dist, c1, c2 = map(np.asarray, jax.jit(rollout)(keys, actions))
    slot = np.array([{int(x), int(y)} == {g1, g2} for x, y in zip(c1[0], c2[0])])
    d = dist[..., slot].min(axis=-1)  # (steps, envs)
    t, e = np.unravel_index(np.argmin(d), d.shape)
    slides = [m.joint(f"finger_joint{k}").qposadr[0] for k in (1, 2)]
    data = mujoco.MjData(m)
    data.qpos[:] = q[t, e]
    mujoco.mj_kinematics(m, data)
    exact = mujoco.mj_geomDistance(m, data, g1, g2, 1.0, np.zeros(6))
    lower = [float(m.jnt_range[m.joint(f"finger_joint{k}").id][0]) for k in (1, 2)]
    print(f"{a.task}, {a.num_envs} envs x {a.steps} bang-bang steps: finger pair's deepest MJX contact distance "
          f"{d.min():.5f} m at step {t + 1}, env {e}; finger slides there {q[t, e, slides].round(5).tolist()} "
          f"(lower limits {lower}); MuJoCo's exact box distance there {exact:.5f} m; steps with the pair "
          f"overlapping: {int((d < 0).sum())} of {d.size}; slides' lowest {q[..., slides].min(axis=(0, 1)).round(5).tolist()}")


if __name__ == "__main__":
    main()
