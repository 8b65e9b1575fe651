"""Do our Panda arm ports simulate JaxGCRL 0.2.8's own envs? CPU, MJX backend, float32.

Both envs start from the same physics state (JaxGCRL's reset for the seed, its q/qd written into
ours), the same goal and the same fixed pseudo-random action sequence; per step the script prints
the max abs differences of qpos, qvel, obs and success. `--models` also diffs the compiled MuJoCo
models field by field (bodies, joints/DoFs, named geoms, contact pairs, actuators, equality, the
options brax's System carries). JaxGCRL is not a dependency of this project: unpack its wheel
once and point --jaxgcrl at it.

    pip download --no-deps jaxgcrl==0.2.8 -d /tmp/jaxgcrl && (cd /tmp/jaxgcrl && unzip -q *.whl)
    JAX_PLATFORMS=cpu python benchmarks/arm_parity.py --jaxgcrl /tmp/jaxgcrl --tasks arm_binpick_easy,arm_grasp --models

Their package __init__ imports agents that need brax.v1 (gone from brax 0.14), so only
`jaxgcrl.envs.manipulation` is imported (the top package is stubbed); their XML paths are
relative to jaxgcrl/ (ENVS.md §3.14), so the constructor runs with that working directory.

Index maps (q, qd; obs): every task shares JaxGCRL's q/qd layout (arm_grasp holds the rest of its
goal in mocap bodies); arm_grasp's obs goal is compared with JaxGCRL's updated info["goal"] (its
obs shows the goal of the step before, ENVS.md §3.14). Our obs deliberately differs in one
entry on push/binpick (obs[17], the "gripper force", see README.md's "Differences from
JaxGCRL"), which is reported separately and left out of the obs column.

Run it without `--xla_cpu_use_fusion_emitters=false` in XLA_FLAGS (the setting hcrl.py compiles
its own CPU programs with): under it the two envs' programs round apart by about 1e-7 after 10
steps, which binpick's contacts grow to order 1 (BENCHMARKS.md §12).
"""
import argparse
import os
import sys
import types

import jax
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

p = argparse.ArgumentParser()
p.add_argument("--jaxgcrl", default="/tmp/jaxgcrl", help="folder holding the unpacked wheel's jaxgcrl/")
p.add_argument("--tasks", default="arm_reach,arm_push_easy,arm_binpick_easy,arm_grasp")
p.add_argument("--steps", type=int, default=60)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--models", action="store_true", help="also diff the compiled models")
p.add_argument("--every", type=int, default=5, help="print every n-th step (and the worst)")
a = p.parse_args()

jax.config.update("jax_platforms", "cpu")
import mujoco  # noqa: E402

import envs  # noqa: E402

pkg = types.ModuleType("jaxgcrl")  # skip jaxgcrl/__init__.py (agents, brax.v1)
pkg.__path__ = [os.path.join(a.jaxgcrl, "jaxgcrl")]
sys.modules["jaxgcrl"] = pkg
from jaxgcrl.envs.manipulation import (  # noqa: E402
    arm_binpick_easy, arm_binpick_hard, arm_grasp, arm_push_easy, arm_push_hard, arm_reach)

THEIRS = {"arm_reach": arm_reach.ArmReach, "arm_push_easy": arm_push_easy.ArmPushEasy,
          "arm_push_hard": arm_push_hard.ArmPushHard, "arm_binpick_easy": arm_binpick_easy.ArmBinpickEasy,
          "arm_binpick_hard": arm_binpick_hard.ArmBinpickHard, "arm_grasp": arm_grasp.ArmGrasp}


def build_theirs(name):
    cwd = os.getcwd()
    os.chdir(os.path.join(a.jaxgcrl, "jaxgcrl"))
    try:
        return THEIRS[name](backend="mjx")
    finally:
        os.chdir(cwd)


# ----------------------------------------------------------------------------------------------
# model diff
# ----------------------------------------------------------------------------------------------
OBJ = mujoco.mjtObj


def _name(m, t, i):
    return mujoco.mj_id2name(m, t, int(i))


def _differs(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    return x.shape != y.shape or not np.allclose(x, y, rtol=1e-9, atol=1e-12)


def model_diff(ours, theirs):
    A, B = ours.sys.mj_model, theirs.sys.mj_model
    out = []
    say = out.append
    for k in "nq nv nu nbody njnt npair nexclude neq".split():
        if getattr(A, k) != getattr(B, k):
            say(f"  {k}: ours {getattr(A, k)}, theirs {getattr(B, k)}")
    for k in ("timestep", "iterations", "ls_iterations", "solver", "integrator", "cone", "impratio",
              "tolerance", "ls_tolerance", "gravity", "disableflags", "enableflags", "jacobian"):
        va, vb = getattr(ours.sys.opt, k), getattr(theirs.sys.opt, k)
        if _differs(va, vb):
            say(f"  sys.opt.{k}: ours {va}, theirs {vb}")
    for k in ("meaninertia",):
        va, vb = getattr(A.stat, k), getattr(B.stat, k)
        if _differs(va, vb):
            say(f"  stat.{k} (scales the solver's tolerance): ours {va:.6g}, theirs {vb:.6g}")
    for i in range(1, B.nbody):
        n = _name(B, OBJ.mjOBJ_BODY, i)
        j = mujoco.mj_name2id(A, OBJ.mjOBJ_BODY, n)
        if j < 0:
            say(f"  body {n}: missing in ours")
            continue
        for f in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat",
                  "body_gravcomp", "body_jntnum", "body_dofnum"):
            if _differs(getattr(A, f)[j], getattr(B, f)[i]):
                say(f"  body {n} {f}: ours {getattr(A, f)[j]}, theirs {getattr(B, f)[i]}")
        if _name(A, OBJ.mjOBJ_BODY, A.body_parentid[j]) != _name(B, OBJ.mjOBJ_BODY, B.body_parentid[i]):
            say(f"  body {n}: parent differs")
    for j in range(1, A.nbody):
        n = _name(A, OBJ.mjOBJ_BODY, j)
        if mujoco.mj_name2id(B, OBJ.mjOBJ_BODY, n) < 0:
            say(f"  body {n}: only in ours (mass {A.body_mass[j]:.3g}, {A.body_dofnum[j]} DoFs)")
    for i in range(B.njnt):
        n = _name(B, OBJ.mjOBJ_JOINT, i)
        j = mujoco.mj_name2id(A, OBJ.mjOBJ_JOINT, n) if n else -1
        if j < 0:  # unnamed free joints: match by body
            bn = _name(B, OBJ.mjOBJ_BODY, B.jnt_bodyid[i])
            jb = mujoco.mj_name2id(A, OBJ.mjOBJ_BODY, bn)
            j = int(A.body_jntadr[jb]) if jb >= 0 and A.body_jntnum[jb] else -1
            n = f"<{bn} joint>"
        if j < 0:
            say(f"  joint {n}: missing in ours")
            continue
        for f in ("jnt_type", "jnt_axis", "jnt_pos", "jnt_range", "jnt_limited", "jnt_stiffness",
                  "jnt_solref", "jnt_solimp", "jnt_margin", "jnt_qposadr", "jnt_dofadr"):
            if _differs(getattr(A, f)[j], getattr(B, f)[i]):
                say(f"  joint {n} {f}: ours {getattr(A, f)[j]}, theirs {getattr(B, f)[i]}")
        da, db = A.jnt_dofadr[j], B.jnt_dofadr[i]
        for f in ("dof_armature", "dof_damping", "dof_frictionloss", "dof_solref", "dof_solimp"):
            if _differs(getattr(A, f)[da], getattr(B, f)[db]):
                say(f"  joint {n} {f}: ours {getattr(A, f)[da]}, theirs {getattr(B, f)[db]}")
    for i in range(B.ngeom):
        n = _name(B, OBJ.mjOBJ_GEOM, i)
        if not n:
            continue
        j = mujoco.mj_name2id(A, OBJ.mjOBJ_GEOM, n)
        if j < 0:
            say(f"  geom {n}: missing in ours (type {B.geom_type[i]}, contype/conaffinity "
                f"{B.geom_contype[i]}/{B.geom_conaffinity[i]})")
            continue
        for f in ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_friction", "geom_condim",
                  "geom_solref", "geom_solimp", "geom_solmix", "geom_margin", "geom_gap",
                  "geom_contype", "geom_conaffinity", "geom_priority"):
            if _differs(getattr(A, f)[j], getattr(B, f)[i]):
                say(f"  geom {n} {f}: ours {getattr(A, f)[j]}, theirs {getattr(B, f)[i]}")
        if _name(A, OBJ.mjOBJ_BODY, A.geom_bodyid[j]) != _name(B, OBJ.mjOBJ_BODY, B.geom_bodyid[i]):
            say(f"  geom {n}: on another body")
    for m, who in ((A, "ours"), (B, "theirs")):
        live = [i for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
        if live:
            say(f"  {who}: geoms with contype/conaffinity set: {live}")

    def pairs(m):
        return {tuple(_name(m, OBJ.mjOBJ_GEOM, g) for g in (m.pair_geom1[k], m.pair_geom2[k])): k
                for k in range(m.npair)}
    pa, pb = pairs(A), pairs(B)
    if list(pa) != list(pb):
        say(f"  pairs differ (or their order): only ours {sorted(set(pa) - set(pb))}, "
            f"only theirs {sorted(set(pb) - set(pa))}")
    for key, kb in pb.items():
        if key in pa:
            for f in ("pair_dim", "pair_friction", "pair_solref", "pair_solreffriction", "pair_solimp",
                      "pair_margin", "pair_gap"):
                if _differs(getattr(A, f)[pa[key]], getattr(B, f)[kb]):
                    say(f"  pair {key} {f}: ours {getattr(A, f)[pa[key]]}, theirs {getattr(B, f)[kb]}")
    for f in ("actuator_gainprm", "actuator_biasprm", "actuator_ctrlrange", "actuator_forcerange",
              "actuator_ctrllimited", "actuator_forcelimited", "actuator_gear", "actuator_dyntype",
              "actuator_gaintype", "actuator_biastype"):
        if _differs(getattr(A, f), getattr(B, f)):
            say(f"  {f} differs")
    for f in ("eq_type", "eq_data", "eq_solref", "eq_solimp", "eq_active0"):
        if _differs(getattr(A, f), getattr(B, f)):
            say(f"  {f}: ours {getattr(A, f)}, theirs {getattr(B, f)}")
    return out


# ----------------------------------------------------------------------------------------------
# trajectories
# ----------------------------------------------------------------------------------------------
def rollout(name):
    ours = envs.REGISTRY[name]()
    theirs = build_theirs(name)
    if a.models:
        lines = model_diff(ours, theirs)
        print(f"{name}: model diff ({len(lines)} lines)" + ("" if lines else ": none"))
        print("\n".join(lines))
    nq_t, nv_t = theirs.sys.q_size(), theirs.sys.qd_size()
    ts = theirs.reset(jax.random.PRNGKey(a.seed))
    q0, qd0, goal = ts.pipeline_state.qpos, ts.pipeline_state.qd, ts.info["goal"]
    if name == "arm_grasp":  # theirs puts 0.04 into the left fingertip hinge (ENVS §3.14): not a state
        q0 = q0.at[21:25].set(np.array([0.04, 0.0, 0.04, 0.0]))  # either port means; use ours
    # our q: theirs, then (grasp) the 4 ghost goal DoFs; the goal sits in the marker/ghost qpos
    q_ours = np.zeros(ours.sys.q_size())
    q_ours[:nq_t] = q0
    q_ours = ours._place_goal(jax.numpy.asarray(q_ours), goal)
    qd_ours = np.zeros(ours.sys.qd_size())
    qd_ours[:nv_t] = qd0
    ts = ts.replace(pipeline_state=theirs.pipeline_init(q0, qd0))
    ts = ts.replace(obs=theirs._get_obs(ts.pipeline_state, goal, 0.0))
    ps_ours = ours.pipeline_init(q_ours, jax.numpy.asarray(qd_ours))
    if ours.sys.mj_model.nmocap:  # arm_grasp holds the rest of its goal in mocap bodies
        ps_ours = ours._write_goal(ps_ours, goal)
    os_ = ours._state(ps_ours)
    acts = jax.random.uniform(jax.random.PRNGKey(1000 + a.seed), (a.steps, theirs.action_size),
                              minval=-1.0, maxval=1.0)
    step_t, step_o = jax.jit(theirs.step), jax.jit(ours.step)
    skip = [17] if name.startswith(("arm_push", "arm_binpick")) else []
    keep = np.array([i for i in range(ts.obs.shape[-1]) if i not in skip])
    rows = []
    print(f"{name}: step  max|dq|     max|dqd|    max|dobs|   success(ours/theirs)")
    for t in range(a.steps):
        ts, os_ = step_t(ts, acts[t]), step_o(os_, acts[t])
        pt, po = ts.pipeline_state, os_.pipeline_state
        # the goal marker is pinned in ours and free (gravcomp) in theirs: compare the physics
        dq = np.abs(np.asarray(po.qpos[:nq_t]) - np.asarray(pt.qpos))
        dqd = np.abs(np.asarray(po.qvel[:nv_t]) - np.asarray(pt.qvel))
        obs_t = np.asarray(ts.obs)
        if name == "arm_grasp":  # theirs observes the goal of the step before (ENVS §3.14); ours the current one
            obs_t = np.concatenate([obs_t[:theirs.state_dim], np.asarray(ts.info["goal"])])
        dobs = np.abs(np.asarray(os_.obs) - obs_t)
        row = (dq.max(), dqd.max(), dobs[keep].max(), float(os_.metrics["success"]),
               float(ts.metrics["success"]), dobs[skip].max() if skip else 0.0,
               dq.argmax(), dqd.argmax(), keep[dobs[keep].argmax()])
        rows.append(row)
        if t % a.every == a.every - 1 or t == 0:
            print(f"{name}: {t + 1:4d}  {row[0]:.3e}  {row[1]:.3e}  {row[2]:.3e}   {row[3]:.0f}/{row[4]:.0f}"
                  f"      (at q[{row[6]}], qd[{row[7]}], obs[{row[8]}])")
    r = np.array(rows)
    first = next((t + 1 for t in range(len(r)) if r[t, 0] > 1e-4), None)
    print(f"{name}: over {a.steps} steps max|dq| {r[:, 0].max():.2e}, max|dqd| {r[:, 1].max():.2e}, "
          f"max|dobs| {r[:, 2].max():.2e}, success differs at {int((r[:, 3] != r[:, 4]).sum())} steps, "
          f"first step with |dq| > 1e-4: {first}"
          + (f"; obs[17] (gripper force, a deliberate deviation) up to {r[:, 5].max():.2e}" if skip else ""),
          flush=True)


for task in a.tasks.split(","):
    rollout(task)
