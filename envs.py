"""Goal-conditioned tasks for HCRL: JaxGCRL's suite, ported to MuJoCo MJX / brax.

Every task is a small class on one base, `GoalEnv`:
  obs = concat(state, goal), `state_dim` = len(state), `obs[goal_indices]` is the achieved goal,
  success = ||achieved - goal|| < goal_reach_thresh, reward = success (sparse).
A task only says how to draw a start and a goal (`_reset_physics`), how to read an observation
(`_obs`) and when the body is unhealthy (`_terminated`). Episodes, auto-reset and vmap live in
hcrl.py (the goal-env glue), so a task stays a pure function of (rng) and (state, action).

`reset` and `step` return the same `State` structure and dtypes, so a jitted step compiles once.
"""

# DEVIATIONS FROM JAXGCRL, locomotion tasks:
# - Reward is sparse (= success) for every task, as the base does. JaxGCRL's simple_*_maze and
#   humanoid_*_maze always use a dense reward (simple: -dist + 1 - 0.5*|a|^2; humanoid maze:
#   -dist + 5 - 0.1*|ctrl|^2); the others are sparse in practice (dense_reward never enabled).
# - Each task's default physics (`default_backend`, chosen by backend "auto") is JaxGCRL's: brax
#   spring for ant*, simple*, humanoid*, MJX for ant_push and cheetah. MJX and the other brax
#   pipelines are offered with JaxGCRL's per-backend timestep x frames and gear changes.
# - Every reset draws a fresh start and goal (JaxGCRL's auto-reset replays the first reset's
#   start/goal for the whole run in each env slot); the training glue calls reset per episode.
# - ant_ball: the ball's y offset uses the ball's own angle phi (JaxGCRL uses the target angle
#   theta: ENVS.md §8.3), so the ball lies on a unit circle around 0.2*target as intended.
# - ant_ball_u_maze / ant_ball_big_maze: goal_indices = (29, 30), the ball xy (JaxGCRL has the
#   off-by-one (28, 29): last ant joint velocity and ball x; ENVS.md §8.2).
# - ant_ball_*_maze: goal cell and ball cell are drawn with independent keys (JaxGCRL reuses one
#   key for both draws, correlating the two indices); registered under the working names
#   ant_ball_u_maze / ant_ball_big_maze (JaxGCRL's listed name `ant_ball_maze` cannot be built).
# - ant_push: the reset zeroes the velocity of all five trailing DoFs (movable x, y, z, target
#   x, y); JaxGCRL's qd[-4:] leaves the N(0, 0.1^2) velocity noise on movable x (ENVS.md §8.4).
# - humanoid_*_maze: goal_reach_thresh = 0.5 is set (JaxGCRL's HumanoidMaze lacks the attribute,
#   breaking HER; its success threshold is already 0.5).
# - cheetah: only backend 'mjx' is accepted (JaxGCRL silently ignores the backend argument and
#   always builds mjx); its dense-reward sign bug (ctrl_cost - dist) is moot with sparse reward.
# - Metrics are the base's (dist, success, success_easy); JaxGCRL's extra reward_* / x_position /
#   distance_from_origin / velocity metrics are not emitted.
# - Target bodies whose joint attributes ENVS.md does not give (humanoid, simple maze) get
#   armature/damping/stiffness 0 like the ant's target; the target is never pushed (no contact,
#   horizontal slides, zero start velocity), so this cannot change any trajectory.
# - Not a deviation but worth knowing: cheetah's goal is fixed at x = 5 on every reset (as
#   JaxGCRL), so it is the one task whose goal does not vary with the reset key.

# DEVIATIONS FROM JAXGCRL, manipulation tasks:
# - reward: sparse success for every task (the base). JaxGCRL's pusher_reacher (-|goal - tip|) and
#   pusher2 (-sum obj-goal dist + 0.1*(-sum a^2) + 0.5*(-mean obj-tip dist)) were always dense;
#   reacher/pusher had a never-enabled dense option (-dist / dist+0.1ctrl+0.5near); not ported.
# - pusher_easy/hard, pusher_reacher, pusher2: success from the POST-step state (JaxGCRL measured
#   the pre-step state, one step stale, ENVS.md §8.6).
# - goal_reach_thresh added where JaxGCRL lacked it (§8.11): pusher_reacher 0.1, pusher2 0.1
#   (per object), arm_grasp 1.0 on a normalised compound distance (see ArmGrasp).
# - reacher/pusher*: default backend generalized (JaxGCRL's); mjx/spring/positional are
#   accepted. On spring/positional we use JaxGCRL's/brax's 0.005x4 (reacher, gear 25) and
#   0.001x50 (pusher, gear 20), so dt stays 0.02 / 0.05 on every backend.
# - metrics are the base's {dist, success, success_easy}; JaxGCRL's reward_dist/ctrl/near and
#   success_hard are not emitted; reset metrics are computed from the reset state (JaxGCRL: zeros).
# - success_easy: JaxGCRL had none for reacher/pusher*; we use 2x the threshold (0.1 / 0.2).
#   arm_* keep JaxGCRL's 0.3; arm_grasp keeps its (0.15, 0.05) compound rule.
# - pusher2: the second goal's first coordinate gets its own random key (JaxGCRL reused g1's key,
#   so both goals shared it, §8.8); success = both objects within 0.1 (as JaxGCRL), expressed as
#   goal_distance = max of the two object-goal distances; success_easy = both within 0.2
#   (JaxGCRL: a 0/1/2 count); spring/positional work (JaxGCRL's branch used a nonexistent sys.dt).
# - pusher*: each goal body gets a z slide after its y, x slides (nq 12 / 17 instead of 11 / 15);
#   reset and step leave it at 0 (no gravity, no contact), so observations are unchanged; it
#   exists so `with_goal` can place a goal exactly (JaxGCRL's goal z was fixed).
# - pusher: the goal's z (0.048 below the object) is KEPT, success uses the 3-D CoM distance as in
#   JaxGCRL (effective xy threshold 0.0877); the "tip" is KEPT as the wrist-flex CoM (§8.7).
# - arm_*: MJCF written from the facts with primitive geoms only; JaxGCRL's 49 OBJ meshes were
#   visual-only (contype/conaffinity 0, no mass: every link has an explicit inertial), so they are
#   replaced by one non-colliding, massless visual capsule per link. Same joints, inertials,
#   actuators, equality, contact pairs, timestep 0.002 x 25, iterations 6 / ls 12, implicitfast,
#   impratio 10 (binpick). Bodies are written already in brax-fused order (cube, goal_marker,
#   link1..7, fingers; hand folded into link7), so plain MuJoCo and brax see the same model.
#   The hand fold uses brax's fusion arithmetic (6-decimal printing) and the action-to-target
#   constants are float32 as JaxGCRL's: from the same state and actions every arm task then
#   steps bit for bit like JaxGCRL 0.2.8 on CPU (benchmarks/arm_parity.py, BENCHMARKS.md).
# - arm_*: panda class defaults. JaxGCRL's brax fusion dropped `childclass="panda"` (§1.2, §8.9),
#   so what actually trained had joints 1-7 with armature 0, damping 0 and joints 1, 3, 5, 7
#   unlimited. We reproduce what ran (default); `panda_defaults=True` gives the intended
#   Menagerie-style armature 0.1, damping 5, range +-2.8973 on all seven joints.
# - arm_*: the servo gain/bias mismatch of actuators 3-7 (§8.18) is KEPT (what trained).
# - arm_*: obs "gripper force" = 0.1*mean(qfrc_actuator of the two finger DoFs). JaxGCRL's
#   push/binpick averaged qfrc_actuator[:-2] (7 arm servo forces and 12 zeros), a slicing bug;
#   arm_grasp already used the finger DoFs.
# - arm_*: the goal lives in the goal marker's qpos (JaxGCRL: info["goal"] plus a marker written
#   after pipeline_init, so x lagged at reset). We write it before pipeline_init and re-pin the
#   marker (qpos, zero qvel) after every step, so the observed goal is exact and x is consistent.
# - arm_*: "eef" stays the link7 origin (flange), as in JaxGCRL (§8.9); x/xd lag q by one substep
#   on MJX exactly as in JaxGCRL (§8.17).
# - arm_*: episode_length = 1000 (what JaxGCRL's runner trained with); the classes' recommended
#   values (100 reach/grasp, 150 push/binpick) are noted per class and not used.
# - arm_grasp: initial finger vector fixed: 0.04 goes into both finger slides and 0 into the
#   fingertip hinges (JaxGCRL put 0.04 into the left-fingertip hinge, §8.10); the width target is
#   goal[6] (JaxGCRL indexed goal[9], which JAX clamps to goal[6]: same value); the goal is
#   recomputed from the post-step cube after every step and stored in the physics state (the
#   marker's free joint: left target; two mocap bodies: right target, width; nq 25 and nv 23 as
#   JaxGCRL, since extra DoFs alone change MJX's float32 results), so the obs goal is current
#   (JaxGCRL's obs goal was one step stale) and `with_goal` can command any 7-D goal;
#   the fingertip midpoint is compared with the goal's midpoint of the two fingertip targets,
#   which equals the cube for the commanded goal (JaxGCRL: obs cube), so relabelled goals stay
#   consistent. Fingertips, marker geoms and cube start are JaxGCRL's panda_grasp.xml.
# - arm_*: actions are not clipped (as JaxGCRL); MuJoCo clamps each target to its ctrlrange.

from __future__ import annotations

import abc
import contextlib
import copy
import functools
import io
import os
import warnings
import xml.etree.ElementTree as ET
from typing import Callable, Dict, List, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

# mujoco.mjx prints "Failed to import warp" at import when the optional Warp GPU backend is
# absent; it is never used here, so those lines are dropped and anything else is passed on.
with contextlib.redirect_stdout(io.StringIO()) as _chatter:
    import mujoco
    from brax import actuator as brax_actuator
    from brax import math as brax_math
    from brax.envs.base import Env, PipelineEnv, State
    from brax.io import mjcf
for _line in _chatter.getvalue().splitlines():
    if not _line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
        print(_line)
# brax's loader warns on every model that its pipelines are unmaintained: true, and no news to
# a user who asked for them
warnings.filterwarnings("ignore", message="Brax System, piplines and environments are not actively")

BACKENDS = ("mjx", "spring", "positional", "generalized")
AUTO = "auto"  # a task's own default physics: the backend of JaxGCRL's published runs


class GoalEnv(Env):
    """Shared goal-env logic: observation layout, distance, success, sparse reward."""

    name: str = ""
    state_dim: int
    goal_indices: Tuple[int, ...]
    goal_reach_thresh: float
    success_easy_thresh: float
    episode_length: int = 1000  # JaxGCRL trains every task with 1000-step episodes
    goal_qpos: slice = slice(-2, None)  # where a target body on slide joints holds the goal
    goal_varies: bool = True  # False for a task whose goal is the same on every reset (cheetah)
    energy: str = "norm"  # the paper's per-family choice (Appendix D.1), used by --energy auto
    default_backend: str = "mjx"  # JaxGCRL's default physics for the task, used by --backend auto

    # --- what a task defines -------------------------------------------------------------
    @abc.abstractmethod
    def _reset_physics(self, rng: jax.Array):
        """Draw a fresh start and goal; return the physics state."""

    @abc.abstractmethod
    def _step_physics(self, ps, action: jax.Array):
        """Advance the physics by one agent step (all frames)."""

    @abc.abstractmethod
    def _obs(self, ps) -> jax.Array:
        """concat(state, goal) from the physics state."""

    def _terminated(self, ps) -> jax.Array:
        return jnp.zeros((), bool)

    # --- shared ------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        return self._state(self._reset_physics(rng))

    def step(self, state: State, action: jax.Array) -> State:
        return self._state(self._step_physics(state.pipeline_state, action))

    def with_goal(self, state: State, goal: jax.Array) -> State:
        """The same physical state with the commanded goal moved to `goal` (tests, demos)."""
        ps = state.pipeline_state
        return self._state(self.pipeline_init(ps.q.at[self.goal_qpos].set(goal), ps.qd))

    def achieved_goal(self, obs: jax.Array) -> jax.Array:
        return obs[..., jnp.asarray(self.goal_indices)]

    def goal_distance(self, obs: jax.Array) -> jax.Array:
        return jnp.linalg.norm(self.achieved_goal(obs) - obs[..., self.state_dim:], axis=-1)

    def _state(self, ps) -> State:
        obs = self._obs(ps).astype(jnp.float32)
        dist = self.goal_distance(obs)
        success = (dist < self.goal_reach_thresh).astype(jnp.float32)
        metrics = {
            "dist": dist,
            "success": success,
            "success_easy": (dist < self.success_easy_thresh).astype(jnp.float32),
        }
        done = self._terminated(ps).astype(jnp.float32)
        return State(ps, obs, success, done, metrics, {})

    @property
    def observation_size(self) -> int:
        return self.state_dim + len(self.goal_indices)


@contextlib.contextmanager
def _mujoco_warnings_dropped(prefix: str):
    """MuJoCo's warnings that start with `prefix` are dropped, any other is printed as MuJoCo
    prints it. (brax's half_cheetah.xml uses settotalmass, which MuJoCo 4 calls deprecated: a
    user can do nothing about it, and the model it compiles is the one JaxGCRL trained on.)"""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None if msg.startswith(prefix) else print(f"WARNING: {msg}"))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


class PhysicsGoalEnv(GoalEnv, PipelineEnv):
    """A GoalEnv whose physics is a brax pipeline (MJX by default) built from MJCF."""

    fuse_bodies: bool = True

    def __init__(self, xml: str, backend: str, n_frames: int, opt: Dict | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"--backend {backend!r}: choose one of {BACKENDS}")
        with _mujoco_warnings_dropped("compiler attribute 'settotalmass' is deprecated"):
            if self.fuse_bodies:  # brax's loader fuses joint-less bodies, as JaxGCRL's models are
                sys = mjcf.loads(xml)
            else:  # MJCF written already fused that keeps joint-less (mocap) bodies
                sys = mjcf.load_model(mujoco.MjModel.from_xml_string(xml))
        if opt:
            sys = sys.tree_replace(opt)
        PipelineEnv.__init__(self, sys, backend=backend, n_frames=n_frames)

    def _step_physics(self, ps, action):
        return self.pipeline_step(ps, action)

    @property
    def action_size(self) -> int:
        return self.sys.act_size()


def mjx_fast_opt(iterations: int, ls_iterations: int) -> Dict:
    """JaxGCRL's MJX solver settings: Newton, few iterations, Euler damping off (set by name:
    the flag's value changed between MuJoCo versions)."""
    return {
        "opt.solver": mujoco.mjtSolver.mjSOL_NEWTON,
        "opt.iterations": iterations,
        "opt.ls_iterations": ls_iterations,
        "opt.disableflags": int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP),
    }


# ---------------------------------------------------------------------------------------
# A point mass reaching a 2-D goal: analytic, no XML, learns in seconds on CPU.
# ---------------------------------------------------------------------------------------
class PointMass(GoalEnv):
    """x'' = a with velocity damping; state (x, y, vx, vy), goal (gx, gy) in [-1, 1]^2."""

    name = "point_mass"
    state_dim = 4
    goal_indices = (0, 1)
    goal_reach_thresh = 0.1
    success_easy_thresh = 0.3
    episode_length = 50
    energy = "norm"
    dt = 0.1
    backend = default_backend = "analytic"

    def __init__(self, backend: str = "analytic"):
        if backend not in ("analytic", "mjx"):
            raise ValueError(f"--backend {backend!r}: point_mass is analytic (no physics engine)")

    @property
    def action_size(self) -> int:
        return 2

    def _reset_physics(self, rng):
        k_pos, k_goal = jax.random.split(rng)
        pos = jax.random.uniform(k_pos, (2,), minval=-1.0, maxval=1.0)
        goal = jax.random.uniform(k_goal, (2,), minval=-1.0, maxval=1.0)
        return {"pos": pos, "vel": jnp.zeros(2), "goal": goal}

    def _step_physics(self, ps, action):
        vel = 0.7 * ps["vel"] + 0.3 * jnp.clip(action, -1.0, 1.0)  # damped, top speed 1
        pos = jnp.clip(ps["pos"] + self.dt * 4.0 * vel, -1.5, 1.5)
        return {"pos": pos, "vel": vel, "goal": ps["goal"]}

    def _obs(self, ps):
        return jnp.concatenate([ps["pos"], ps["vel"], ps["goal"]])

    def with_goal(self, state, goal):
        return self._state({**state.pipeline_state, "goal": goal})


# ---------------------------------------------------------------------------------------
# The ant family (JaxGCRL's ant.xml = brax's ant plus a `target` body carrying the goal).
# ---------------------------------------------------------------------------------------
ANT_INIT_QPOS = [0, 0, 0.55, 1, 0, 0, 0, 0, 1, 0, -1, 0, -1, 0, 1]
ANT_BACKEND_FRAMES = {  # (timestep, n_frames) as JaxGCRL: dt = 0.05 on every backend
    "mjx": (0.01, 5), "generalized": (0.01, 5), "spring": (0.005, 10), "positional": (0.005, 10)}


def brax_asset(name: str) -> str:
    import brax.envs

    return os.path.join(os.path.dirname(brax.envs.__file__), "assets", name)


def ant_xml(
    *,
    floor_size: float = 150.0,
    target_range: float = 20.0,
    collide_torso: bool = False,
    collide_aux: bool = False,
    bodies_before_target: Sequence[str] = (),
    world_geoms: Sequence[str] = (),
    extra_init_qpos: Sequence[float] = (),
    default_density: float | None = None,
    default_solimp: str | None = None,
    torso_contype: int | None = None,
) -> str:
    """JaxGCRL's ant MJCF family, built from brax's packaged ant.xml.

    bodies_before_target: MJCF `<body>` strings inserted before the target (ball, block);
    world_geoms: static `<geom>` strings (maze walls). The target is always the last body."""
    root = ET.parse(brax_asset("ant.xml")).getroot()
    worldbody = root.find("worldbody")
    init = root.find("custom/numeric[@name='init_qpos']")
    init.set("data", " ".join(str(v) for v in [*ANT_INIT_QPOS, *extra_init_qpos, 0, 0]))
    floor = worldbody.find("geom[@name='floor']")
    floor.set("size", f"{floor_size} {floor_size} 40")
    geom_default = root.find("default/geom")
    if default_density is not None:
        geom_default.set("density", str(default_density))
    if default_solimp is not None:
        geom_default.set("solimp", default_solimp)
    torso = worldbody.find("body[@name='torso']")
    if collide_torso:
        torso.find("geom[@name='torso_geom']").set("conaffinity", "1")
    if torso_contype is not None:
        torso.find("geom[@name='torso_geom']").set("contype", str(torso_contype))
    for geom in torso.iter("geom"):
        name = geom.get("name", "")
        if collide_aux and name.startswith("aux_"):
            geom.set("conaffinity", "1")
        if name.endswith("foot_geom") and (collide_torso or collide_aux):
            geom.set("conaffinity", "1")
    for g in world_geoms:
        worldbody.append(ET.fromstring(g))
    for b in bodies_before_target:
        worldbody.append(ET.fromstring(b))
    r = target_range
    worldbody.append(ET.fromstring(
        f'<body name="target" pos="0 0 0.01">'
        f'<joint name="target_x" type="slide" axis="1 0 0" range="-{r} {r}" armature="0" damping="0" stiffness="0"/>'
        f'<joint name="target_y" type="slide" axis="0 1 0" range="-{r} {r}" armature="0" damping="0" stiffness="0"/>'
        f'<geom name="target_geom" type="sphere" size="0.9" mass="1" contype="0" conaffinity="0" rgba="1 0 0 1"/>'
        f'</body>'))
    return ET.tostring(root, encoding="unicode")


def _use_gear(env, backend: str, backends: Sequence[str], gear) -> None:
    """JaxGCRL's stronger motors for brax's maximal-coordinate pipelines (ENVS.md §1.4)."""
    if backend in backends:
        g = jnp.broadcast_to(jnp.asarray(gear, jnp.float32), env.sys.actuator.gear.shape)
        env.sys = env.sys.replace(actuator=env.sys.actuator.replace(gear=g))


class AntBase(PhysicsGoalEnv):
    """Shared ant logic (JaxGCRL §3.1): reset noise, health termination, observation of the
    ant's own qpos[:15] and qvel[:14], then task-specific extras and the goal."""

    energy = "norm"
    default_backend = "spring"
    goal_reach_thresh = 0.5
    success_easy_thresh = 2.0
    healthy_z_range = (0.2, 1.0)
    reset_noise_scale = 0.1
    mjx_solver = (1, 4)  # Newton iterations, line-search iterations

    def __init__(self, xml: str, backend: str = "mjx"):
        if backend not in ANT_BACKEND_FRAMES:
            raise ValueError(f"--backend {backend!r}: choose one of {tuple(ANT_BACKEND_FRAMES)}")
        timestep, n_frames = ANT_BACKEND_FRAMES[backend]
        opt = {"opt.timestep": timestep}
        if backend == "mjx":
            opt.update(mjx_fast_opt(*self.mjx_solver))
        super().__init__(xml, backend, n_frames, opt)
        _use_gear(self, backend, ("positional",), 200.0)  # as JaxGCRL: positional gears 200

    def _noisy_init(self, rng):
        k_q, k_qd = jax.random.split(rng)
        s = self.reset_noise_scale
        q = self.sys.init_q + jax.random.uniform(k_q, (self.sys.q_size(),), minval=-s, maxval=s)
        qd = s * jax.random.normal(k_qd, (self.sys.qd_size(),))
        return q, qd

    def _terminated(self, ps):
        z = ps.x.pos[0, 2]
        lo, hi = self.healthy_z_range
        return (z < lo) | (z > hi)

    def _ant_obs(self, ps):
        return [ps.q[:15], ps.qd[:14]]


class Ant(AntBase):
    """`ant`: reach a goal on a circle of radius 10 around the start (JaxGCRL §3.2)."""

    name = "ant"
    state_dim = 29
    goal_indices = (0, 1)
    goal_distance_radius = 10.0

    def __init__(self, backend: str = "mjx"):
        super().__init__(ant_xml(), backend)

    def _reset_physics(self, rng):
        k_init, k_goal = jax.random.split(rng)
        q, qd = self._noisy_init(k_init)
        theta = jax.random.uniform(k_goal, (), maxval=2 * jnp.pi)
        goal = self.goal_distance_radius * jnp.array([jnp.cos(theta), jnp.sin(theta)])
        q = q.at[-2:].set(goal)
        qd = qd.at[-2:].set(0.0)
        return self.pipeline_init(q, qd)

    def _obs(self, ps):
        return jnp.concatenate([*self._ant_obs(ps), ps.x.pos[-1, :2]])


def _pick(rng: jax.Array, cells: jax.Array) -> jax.Array:
    """A uniformly drawn row of `cells` (the maze's start / goal / ball cells, world xy)."""
    return cells[jax.random.randint(rng, (), 0, cells.shape[0])]


def _circle(rng: jax.Array, radius) -> jax.Array:
    theta = jax.random.uniform(rng, (), maxval=2 * jnp.pi)
    return radius * jnp.array([jnp.cos(theta), jnp.sin(theta)])


# ---------------------------------------------------------------------------------------
# Mazes: one layout grid, one builder, shared by the ant, ant-ball, simple and humanoid mazes.
# Cell (i, j) (row i, column j) sits at world (x, y) = (i*s, j*s): rows map to x.
# '#' wall, '.' free, 'R' start, 'G' possible goal, 'B' possible ball cell.
# ---------------------------------------------------------------------------------------
MAZE_HEIGHT = 0.5  # wall height in cells: a wall spans z in [0, MAZE_HEIGHT * s]

MAZE_LAYOUTS: Dict[str, str] = {
    "u_maze": """
        # # # # #
        # R G G #
        # # # G #
        # G G G #
        # # # # #""",
    "u_maze_eval": """
        # # # # #
        # R . . #
        # # # . #
        # G G G #
        # # # # #""",
    "big_maze": """
        # # # # # # # #
        # R G # # G G #
        # G G # G G G #
        # # G G G # # #
        # G G # G G G #
        # G # G G # G #
        # G G G # G G #
        # # # # # # # #""",
    "big_maze_eval": """
        # # # # # # # #
        # R . # # G G #
        # . . # . G G #
        # # . . . # # #
        # . . # . . . #
        # . # G . # G #
        # . G G # G G #
        # # # # # # # #""",
    "hardest_maze": """
        # # # # # # # # # # # #
        # R G G G # G G G G G #
        # G # # G # G # G # G #
        # G G G G G G # G G G #
        # G # # # # G # # # G #
        # G G # G # G G G G G #
        # # G # G # G # G # # #
        # G G # G G G # G G G #
        # # # # # # # # # # # #""",
}

ANT_BALL_MAZE_LAYOUTS: Dict[str, str] = {
    "u_maze": """
        # # # # #
        # R G B #
        # # # G #
        # G G G #
        # # # # #""",
    "big_maze": """
        # # # # # # # #
        # R . # # G G #
        # . . # G G G #
        # # B G B # # #
        # G G # G G G #
        # G # G G # G #
        # G G G # G G #
        # # # # # # # #""",
}


class Maze:
    """A parsed layout at scale s: wall cells, and start / goal / ball cells in world xy."""

    def __init__(self, layout: str, scale: float):
        rows = [r.split() for r in layout.strip().splitlines()]
        if len({len(r) for r in rows}) != 1:
            raise ValueError("maze layout rows differ in length")
        self.scale = scale
        self.grid = rows
        cells = lambda code: np.array(
            [[i * scale, j * scale] for i, r in enumerate(rows) for j, c in enumerate(r) if c == code],
            np.float32).reshape(-1, 2)
        self.walls = cells("#")
        self.starts = jnp.asarray(cells("R"))
        self.goals = jnp.asarray(cells("G"))
        self.balls = jnp.asarray(cells("B"))
        if len(self.starts) == 0 or len(self.goals) == 0:
            raise ValueError("maze layout needs at least one R and one G cell")

    def wall_geoms(self) -> List[str]:
        """One static box per wall cell (contype 1, conaffinity 1: walls touch every collider)."""
        s, h = self.scale, MAZE_HEIGHT / 2 * self.scale
        return [
            f'<geom name="block_{int(round(x / s))}_{int(round(y / s))}" type="box" '
            f'pos="{x} {y} {h}" size="{s / 2} {s / 2} {h}" contype="1" conaffinity="1" '
            f'rgba="0.7 0.5 0.3 1"/>'
            for x, y in self.walls]


def _layout(table: Dict[str, str], name: str) -> str:
    if name not in table:
        raise ValueError(f"Unknown maze layout: {name!r}; known: {', '.join(sorted(table))}")
    return table[name]


# ---------------------------------------------------------------------------------------
# The ant family on AntBase (ENVS.md §3.1-3.7).
# ---------------------------------------------------------------------------------------
def _ball_body() -> str:
    """The 'ball' of ant_ball: two r=0.5 spheres (one massive but non-colliding, density 1; one
    colliding, density 0.1: 0.57596 kg in all) on x/y slides at a fixed height of 0.5; the
    slides keep the default armature 1."""
    slide = ('<joint name="obj_slide{a}" type="slide" axis="{v}" range="-100 100" damping="0"/>')
    return ('<body name="object" pos="0 0 0.5">'
            + slide.format(a="x", v="1 0 0") + slide.format(a="y", v="0 1 0")
            + '<geom name="object_mass" type="sphere" size="0.5" density="1" contype="0" '
              'conaffinity="0" rgba="0 0 0 0"/>'
              '<geom name="object_geom" type="sphere" size="0.5" density="0.1" contype="1" '
              'conaffinity="0" rgba="1 1 1 1"/>'
              '</body>')


class AntRandomStart(Ant):
    """`ant_random_start`: as `ant`, but the torso starts on a radius-10 circle around the goal."""

    name = "ant_random_start"

    def __init__(self, backend: str = "mjx"):
        super().__init__(backend)

    def _reset_physics(self, rng):
        k_init, k_goal, k_start = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        goal = _circle(k_goal, self.goal_distance_radius)
        start = goal + _circle(k_start, self.goal_distance_radius)
        q = q.at[:2].set(start).at[-2:].set(goal)
        qd = qd.at[-2:].set(0.0)
        return self.pipeline_init(q, qd)


class AntBall(AntBase):
    """`ant_ball` (Ant Soccer): push the ball onto a goal 5 m away (ENVS.md §3.3)."""

    name = "ant_ball"
    state_dim = 31
    goal_indices = (29, 30)  # ball xy
    goal_radius = 5.0

    def __init__(self, backend: str = "mjx", world_geoms: Sequence[str] = ()):
        xml = ant_xml(target_range=100.0, collide_torso=True, bodies_before_target=[_ball_body()],
                      extra_init_qpos=[0, 0], world_geoms=world_geoms)
        super().__init__(xml, backend)

    def _draw_ball_goal(self, rng) -> Tuple[jax.Array, jax.Array]:
        k_goal, k_ball = jax.random.split(rng)
        goal = _circle(k_goal, self.goal_radius)
        ball = 0.2 * goal + _circle(k_ball, 1.0)  # fixed: offset uses the ball's own angle
        return ball, goal

    def _reset_physics(self, rng):
        k_init, k_start, k_draw = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        q = self._place_start(k_start, q)
        ball, goal = self._draw_ball_goal(k_draw)
        q = q.at[-4:].set(jnp.concatenate([ball, goal]))
        qd = qd.at[-4:].set(0.0)
        return self.pipeline_init(q, qd)

    def _place_start(self, rng, q):
        return q

    def _obs(self, ps):
        return jnp.concatenate([*self._ant_obs(ps), ps.x.pos[-2, :2], ps.x.pos[-1, :2]])


class AntMaze(AntBase):
    """`ant_{u,big,hardest}_maze`: reach a goal cell of a maze of 4 m blocks (ENVS.md §3.5)."""

    state_dim = 29
    goal_indices = (0, 1)
    maze_scale = 4.0

    def __init__(self, layout: str = "u_maze", backend: str = "mjx"):
        self.maze = Maze(_layout(MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"ant_{layout}"
        xml = ant_xml(floor_size=300.0, target_range=100.0, collide_torso=True, collide_aux=True,
                      world_geoms=self.maze.wall_geoms())
        super().__init__(xml, backend)

    def _reset_physics(self, rng):
        k_init, k_start, k_goal = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        q = q.at[:2].set(_pick(k_start, self.maze.starts))  # no sub-cell noise, as JaxGCRL
        q = q.at[-2:].set(_pick(k_goal, self.maze.goals))
        qd = qd.at[-2:].set(0.0)
        return self.pipeline_init(q, qd)

    def _obs(self, ps):
        return jnp.concatenate([*self._ant_obs(ps), ps.x.pos[-1, :2]])


class AntBallMaze(AntBall):
    """`ant_ball_{u,big}_maze`: push the ball from a ball cell to a goal cell (ENVS.md §3.6)."""

    goal_indices = (29, 30)  # fixed: JaxGCRL has (28, 29)
    maze_scale = 4.0

    def __init__(self, layout: str = "big_maze", backend: str = "mjx"):
        self.maze = Maze(_layout(ANT_BALL_MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"ant_ball_{layout}"
        super().__init__(backend, world_geoms=self.maze.wall_geoms())

    def _draw_ball_goal(self, rng):
        k_goal, k_ball = jax.random.split(rng)
        return _pick(k_ball, self.maze.balls), _pick(k_goal, self.maze.goals)

    def _place_start(self, rng, q):
        return q.at[:2].set(_pick(rng, self.maze.starts))


# ant_push (ENVS.md §3.7): seven static walls around a light movable block.
ANT_PUSH_WALLS = (  # (centre, half-size)
    ((-4, 20, 2), (8, 8, 2)), ((8, 24, 2), (4, 4, 2)), ((20, 20, 2), (8, 8, 2)),
    ((-8, 4, 2), (4, 8, 2)), ((24, 8, 2), (4, 4, 2)), ((20, -4, 2), (8, 8, 2)),
    ((0, -8, 2), (12, 4, 2)))


def ant_push_xml() -> str:
    walls = [f'<geom name="wall_{k}" type="box" pos="{" ".join(map(str, c))}" '
             f'size="{" ".join(map(str, h))}" contype="0" conaffinity="1" rgba="0.7 0.5 0.3 1"/>'
             for k, (c, h) in enumerate(ANT_PUSH_WALLS)]
    slide = ('<joint name="movable_{a}" type="slide" axis="{v}" limited="false" armature="0" '
             'damping="0" margin="0.01"/>')
    movable = ('<body name="movable" pos="8 8 2">'
               + "".join(slide.format(a=a, v=v) for a, v in (("x", "1 0 0"), ("y", "0 1 0"),
                                                              ("z", "0 0 1")))
               + '<geom name="movable_geom" type="box" size="3.6 3.6 1.8" mass="0.0002" '
                 'contype="1" conaffinity="1" rgba="0.9 0.9 0.1 1"/></body>')
    xml = ant_xml(default_density=40.0, default_solimp="0.995 0.995 0.01", torso_contype=1,
                  world_geoms=walls, bodies_before_target=[movable], extra_init_qpos=[0, 0, 0])
    root = ET.fromstring(xml)
    init = root.find("custom/numeric[@name='init_qpos']")
    values = init.get("data").split()
    values[2] = "0.75"  # ant_push starts the torso at z = 0.75, not 0.55
    init.set("data", " ".join(values))
    return ET.tostring(root, encoding="unicode")


class AntPush(AntBase):
    """`ant_push`: push the block out of the way to reach a goal behind it (mjx only)."""

    name = "ant_push"
    state_dim = 31
    goal_indices = (0, 1)  # torso xy
    mjx_solver = (4, 8)
    default_backend = "mjx"

    def __init__(self, backend: str = "mjx"):
        if backend != "mjx":
            raise ValueError(f"--backend {backend!r}: ant_push runs only on --backend mjx "
                             f"(its 0.0002 kg block is stable only there, as in JaxGCRL)")
        super().__init__(ant_push_xml(), backend)

    def _reset_physics(self, rng):
        k_init, k_perm, k_off = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        qd = qd.at[-5:].set(0.0)  # fixed: movable x, y, z and target (JaxGCRL: qd[-4:])
        goal = jax.random.permutation(k_perm, jnp.array([16.0, 8.0]))
        goal = goal + jax.random.uniform(k_off, (2,), minval=0.0, maxval=2.0)
        q = q.at[-2:].set(goal)
        return self.pipeline_init(q, qd)

    def _obs(self, ps):
        return jnp.concatenate([*self._ant_obs(ps), ps.x.pos[-2, :2], ps.x.pos[-1, :2]])


# ---------------------------------------------------------------------------------------
# The simple maze: a floating r=0.25 ball on x/y slides (ENVS.md §3.8).
# ---------------------------------------------------------------------------------------
def _target_body(z: float, size: float, r: float, axes: str = "xy") -> str:
    joints = "".join(
        f'<joint name="target_{a}" type="slide" axis="{v}" range="-{r} {r}" armature="0" '
        f'damping="0" stiffness="0"/>'
        for a, v in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")) if a in axes)
    return (f'<body name="target" pos="0 0 {z}">{joints}'
            f'<geom name="target_geom" type="sphere" size="{size}" mass="1" contype="0" '
            f'conaffinity="0" rgba="1 0 0 1"/></body>')


def simple_maze_xml(world_geoms: Sequence[str]) -> str:
    """brax's ant.xml (same compiler, defaults and brax custom parameters) with the ant replaced
    by a ball on two actuated slides; no init_qpos, so qpos0 = 0."""
    root = ET.parse(brax_asset("ant.xml")).getroot()
    custom = root.find("custom")
    custom.remove(custom.find("numeric[@name='init_qpos']"))
    worldbody = root.find("worldbody")
    worldbody.remove(worldbody.find("body[@name='torso']"))
    worldbody.find("geom[@name='floor']").set("size", "100 100 40")
    worldbody.append(ET.fromstring(
        '<body name="torso" pos="0 0 0.75">'
        '<geom name="torso_geom" type="sphere" size="0.25" contype="1" conaffinity="1"/>'
        '<joint name="obj_slidex" type="slide" axis="1 0 0" range="-100 100" damping="0"/>'
        '<joint name="obj_slidey" type="slide" axis="0 1 0" range="-100 100" damping="0"/>'
        '</body>'))
    for g in world_geoms:
        worldbody.append(ET.fromstring(g))
    worldbody.append(ET.fromstring(_target_body(0.01, 0.9, 100)))
    act = root.find("actuator")
    for m in list(act):
        act.remove(m)
    for a in ("x", "y"):  # no ctrlrange: ctrl is unlimited, as in JaxGCRL
        act.append(ET.fromstring(f'<motor name="move_{a}" joint="obj_slide{a}" gear="5" '
                                 f'ctrllimited="false"/>'))
    return ET.tostring(root, encoding="unicode")


class SimpleMaze(AntMaze):
    """`simple_{u,big,hardest}_maze`: steer a point mass (x'' ~ force) to a goal cell. It shares
    the ant maze's reset and the ant's backends, solver settings, reset noise and (always
    satisfied) health rule."""

    state_dim = 4

    def __init__(self, layout: str = "u_maze", backend: str = "mjx"):
        self.maze = Maze(_layout(MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"simple_{layout}"
        AntBase.__init__(self, simple_maze_xml(self.maze.wall_geoms()), backend)

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:2], ps.qd[:2], ps.x.pos[-1, :2]])


# ---------------------------------------------------------------------------------------
# The humanoid (ENVS.md §3.9-3.10).
# ---------------------------------------------------------------------------------------
HUMANOID_BACKEND_FRAMES = {  # (timestep, n_frames): dt = 0.015 on every backend
    "mjx": (0.003, 5), "spring": (0.0015, 10), "positional": (0.0015, 10),
    "generalized": (0.003, 5)}
HUMANOID_SPRING_GEAR = [350.0] * 11 + [100.0] * 6
HUMANOID_TARGET_Z = 1.25  # about the standing torso height; the goal is (gx, gy, 1.25)


def humanoid_xml(*, floor_size: float = 150.0, target_range: float = 20.0,
                 world_geoms: Sequence[str] = ()) -> str:
    """brax's humanoid.xml with every body geom colliding with the floor (default contype 1;
    conaffinity stays 0, so no self-collision), a larger floor, walls, and a target body."""
    root = ET.parse(brax_asset("humanoid.xml")).getroot()
    root.find("default/geom").set("contype", "1")
    worldbody = root.find("worldbody")
    worldbody.find("geom[@name='floor']").set("size", f"{floor_size} {floor_size} 0.125")
    for g in world_geoms:
        worldbody.append(ET.fromstring(g))
    worldbody.append(ET.fromstring(_target_body(HUMANOID_TARGET_Z, 0.5, target_range)))
    return ET.tostring(root, encoding="unicode")


class Humanoid(PhysicsGoalEnv):
    """`humanoid`: bring the torso within 0.5 m (3-D) of (gx, gy, 1.25), goal 1-5 m away.

    Observation (271): qpos (26, with the target's slides), qvel (25), per-link inertia about
    the total CoM in world frame + mass (12 x 10), per-link mass-weighted CoM velocity and
    angular velocity (12 x 6), actuator joint forces clip(ctrl)*gear (25), then the goal
    (gx, gy, 1.25). As in JaxGCRL the state part contains the goal (target q, target link)."""

    name = "humanoid"
    state_dim = 268
    goal_indices = (0, 1, 2)  # torso xyz
    goal_reach_thresh = 0.5
    success_easy_thresh = 2.0
    energy = "norm"
    default_backend = "spring"
    healthy_z_range = (1.0, 2.0)
    goal_radius = (1.0, 5.0)
    mjx_solver = (1, 4)

    def __init__(self, backend: str = "mjx", xml: str | None = None):
        if backend not in HUMANOID_BACKEND_FRAMES:
            raise ValueError(
                f"--backend {backend!r}: choose one of {tuple(HUMANOID_BACKEND_FRAMES)}")
        timestep, n_frames = HUMANOID_BACKEND_FRAMES[backend]
        opt = {"opt.timestep": timestep}
        if backend == "mjx":
            opt.update(mjx_fast_opt(*self.mjx_solver))
        super().__init__(xml or humanoid_xml(), backend, n_frames, opt)
        _use_gear(self, backend, ("spring", "positional"), HUMANOID_SPRING_GEAR)
        start = self.sys.q_size() + self.sys.qd_size() + 16 * self.sys.num_links()  # = 243
        self._tau_slice = slice(start, start + self.sys.qd_size())

    # --- actions are in [-1, 1], rescaled to the actuator range (+-0.4) ---------------------
    def _ctrl(self, action):
        lo, hi = self.sys.actuator.ctrl_range[:, 0], self.sys.actuator.ctrl_range[:, 1]
        return (action + 1.0) * (hi - lo) * 0.5 + lo

    def step(self, state, action):
        ctrl = self._ctrl(action)
        ps = self.pipeline_step(state.pipeline_state, ctrl)
        return self._with_tau(self._state(ps), ps, ctrl)

    def reset(self, rng):
        ps = self._reset_physics(rng)
        return self._with_tau(self._state(ps), ps, jnp.zeros(self.sys.act_size()))

    def _with_tau(self, state, ps, ctrl):
        """The actuator-force block needs the ctrl, which brax's non-MJX pipeline states do
        not carry: `_obs` leaves it 0 and it is filled here (it is not part of the goal or
        achieved goal, so dist/success are unaffected)."""
        tau = brax_actuator.to_tau(self.sys, ctrl, ps.q, ps.qd).astype(jnp.float32)
        return state.replace(obs=state.obs.at[self._tau_slice].set(tau))

    # --- reset / observation / health ---------------------------------------------------------
    def _draw_goal(self, rng):
        k_r, k_theta = jax.random.split(rng)
        r = jax.random.uniform(k_r, (), minval=self.goal_radius[0], maxval=self.goal_radius[1])
        return _circle(k_theta, r)  # uniform in radius (favours near goals), as JaxGCRL

    def _place_start(self, rng, q):
        return q

    def _reset_physics(self, rng):
        k_start, k_goal = jax.random.split(rng)
        q = self.sys.init_q  # reset_noise_scale = 0: the humanoid starts standing, at rest
        q = self._place_start(k_start, q).at[-2:].set(self._draw_goal(k_goal))
        return self.pipeline_init(q, jnp.zeros(self.sys.qd_size()))

    def with_goal(self, state, goal):
        """The target moves in xy only; its height stays at HUMANOID_TARGET_Z."""
        ps = state.pipeline_state
        return self._state(self.pipeline_init(ps.q.at[-2:].set(goal[:2]), ps.qd))

    def _link_inertia(self):
        inertia = self.sys.link.inertia
        if self.backend in ("spring", "positional"):  # as JaxGCRL: spring-scaled inertia / mass
            diag = jax.vmap(jnp.diagonal)(inertia.i) ** (1 - self.sys.spring_inertia_scale)
            inertia = inertia.replace(i=jax.vmap(jnp.diag)(diag),
                                      mass=inertia.mass ** (1 - self.sys.spring_mass_scale))
        return inertia

    def _obs(self, ps):
        inertia = self._link_inertia()
        m = inertia.mass  # (12,)
        x_i = ps.x.vmap().do(inertia.transform)  # world pose of each link's inertia frame
        com = jnp.sum(m[:, None] * x_i.pos, axis=0) / jnp.sum(m)
        rot = jax.vmap(brax_math.quat_to_3x3)(x_i.rot)
        skew = jax.vmap(_skew)(x_i.pos - com)
        # parallel-axis theorem: R I R^T + m (h h^T), h = skew(p - com)
        cinert = (rot @ inertia.i @ jnp.swapaxes(rot, 1, 2)
                  + m[:, None, None] * (skew @ jnp.swapaxes(skew, 1, 2)))
        com_inertia = jnp.concatenate([cinert.reshape(-1, 9), m[:, None]], axis=1)
        v_com = ps.xd.vel + jnp.cross(ps.xd.ang, x_i.pos - ps.x.pos)
        com_velocity = jnp.concatenate([m[:, None] * v_com / jnp.sum(m), ps.xd.ang], axis=1)
        goal = jnp.concatenate([ps.x.pos[-1, :2], jnp.array([HUMANOID_TARGET_Z])])
        return jnp.concatenate([ps.q, ps.qd, com_inertia.ravel(), com_velocity.ravel(),
                                jnp.zeros(self.sys.qd_size()), goal])

    def _terminated(self, ps):
        z = ps.x.pos[0, 2]
        lo, hi = self.healthy_z_range
        return (z < lo) | (z > hi)



def _skew(v):
    return jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class HumanoidMaze(Humanoid):
    """`humanoid_{u,big,hardest}_maze`: the humanoid in a maze of 2 m x 1 m-tall blocks."""

    maze_scale = 2.0

    def __init__(self, layout: str = "u_maze", backend: str = "mjx"):
        self.maze = Maze(_layout(MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"humanoid_{layout}"
        xml = humanoid_xml(floor_size=100.0, target_range=100.0,
                           world_geoms=self.maze.wall_geoms())
        super().__init__(backend, xml=xml)

    def _draw_goal(self, rng):
        return _pick(rng, self.maze.goals)

    def _place_start(self, rng, q):
        return q.at[:2].set(_pick(rng, self.maze.starts))


# ---------------------------------------------------------------------------------------
# The half cheetah: run to x = 5 (ENVS.md §3.11). MJX only, like JaxGCRL in practice.
# ---------------------------------------------------------------------------------------
def cheetah_xml() -> str:
    """brax's half_cheetah.xml with a 150 m floor and a 1-DoF target body. settotalmass="14"
    then rescales every body, the target included (cheetah ~13.37 kg, target 0.631 kg)."""
    root = ET.parse(brax_asset("half_cheetah.xml")).getroot()
    worldbody = root.find("worldbody")
    worldbody.find("geom[@name='floor']").set("size", "150 150 40")
    damp = root.find("custom/numeric[@name='constraint_ang_damping']")
    damp.set("data", damp.get("data") + " 1")  # one entry per body (spring pipelines only)
    worldbody.append(ET.fromstring(_target_body(0.01, 0.9, 20, axes="x")))
    return ET.tostring(root, encoding="unicode")


class Cheetah(PhysicsGoalEnv):
    """`cheetah`: bring the torso's x (rootx) within 0.5 of a fixed goal x = 5."""

    name = "cheetah"
    state_dim = 18
    goal_indices = (0,)  # rootx
    goal_reach_thresh = 0.5
    success_easy_thresh = 2.0
    energy = "norm"
    goal_x = 5.0
    reset_noise_scale = 0.1
    goal_qpos = slice(-1, None)  # the target has one slide (x)
    goal_varies = False  # the goal is x = 5 on every reset, as JaxGCRL

    def __init__(self, backend: str = "mjx"):
        if backend != "mjx":
            raise ValueError(f"--backend {backend!r}: cheetah runs only on --backend mjx "
                             f"(JaxGCRL ignores the backend argument and always uses mjx)")
        # timestep 0.01 x 5 frames; the XML's solver settings (Newton, 4 iterations) are kept.
        super().__init__(cheetah_xml(), backend, n_frames=5)

    def _reset_physics(self, rng):
        k_q, k_qd = jax.random.split(rng)
        s = self.reset_noise_scale
        q = self.sys.init_q + jax.random.uniform(k_q, (self.sys.q_size(),), minval=-s, maxval=s)
        qd = s * jax.random.normal(k_qd, (self.sys.qd_size(),))
        q = q.at[-1].set(self.goal_x)
        qd = qd.at[-1].set(0.0)
        return self.pipeline_init(q, qd)

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:9], ps.qd[:9], ps.x.pos[-1, :1]])


def _check_backend(backend: str, allowed: Sequence[str], name: str) -> None:
    if backend not in allowed:
        raise ValueError(f"--backend {backend!r}: {name} supports {tuple(allowed)}")


def _link_com(env: PhysicsGoalEnv, ps, i: int) -> jax.Array:
    """World CoM of brax link i (= MuJoCo xipos[i+1]) on every backend."""
    off = env.sys.link.inertia.transform.pos[i]
    return ps.x.pos[i] + brax_math.rotate(off, ps.x.rot[i])


# ---------------------------------------------------------------------------------------
# Reacher (brax's reacher.xml: 2-link planar arm, no contacts)
# ---------------------------------------------------------------------------------------
REACHER_BACKEND_FRAMES = {  # (timestep, n_frames): dt = 0.02 on every backend
    "mjx": (0.01, 2), "generalized": (0.01, 2), "spring": (0.005, 4), "positional": (0.005, 4)}


class Reacher(PhysicsGoalEnv):
    """`reacher`: bring the fingertip to a target within radius 0.2 (ENVS.md §3.12)."""

    name = "reacher"
    state_dim = 10
    goal_indices = (4, 5, 6)  # tip xyz
    goal_reach_thresh = 0.05
    success_easy_thresh = 0.1
    episode_length = 1000
    energy = "norm"
    default_backend = "generalized"
    tip_offset = (0.11, 0.0, 0.0)  # fingertip (fused into body1) in body1's frame

    def __init__(self, backend: str = "mjx"):
        _check_backend(backend, BACKENDS, "reacher")
        timestep, n_frames = REACHER_BACKEND_FRAMES[backend]
        opt = {"opt.timestep": timestep}
        if backend in ("spring", "positional"):
            opt["actuator.gear"] = jnp.array([25.0, 25.0])
        with open(brax_asset("reacher.xml")) as f:
            xml = f.read()
        super().__init__(xml, backend, n_frames, opt)

    def _reset_physics(self, rng):
        k_q, k_qd, k_r, k_th = jax.random.split(rng, 4)
        q = self.sys.init_q + jax.random.uniform(k_q, (self.sys.q_size(),), minval=-0.1, maxval=0.1)
        qd = jax.random.uniform(k_qd, (self.sys.qd_size(),), minval=-0.005, maxval=0.005)
        r = jax.random.uniform(k_r, (), minval=0.0, maxval=0.2)  # uniform in radius, as JaxGCRL
        th = jax.random.uniform(k_th, (), minval=0.0, maxval=2 * jnp.pi)
        q = q.at[2:].set(r * jnp.array([jnp.cos(th), jnp.sin(th)]))
        qd = qd.at[2:].set(0.0)
        return self.pipeline_init(q, qd)

    def with_goal(self, state, goal):
        ps = state.pipeline_state  # the target slides hold the goal's x, y (z is 0.01, the arm's)
        return self._state(self.pipeline_init(ps.q.at[2:4].set(goal[:2]), ps.qd))

    def _obs(self, ps):
        theta = ps.q[:2]
        off = jnp.array(self.tip_offset)
        tip = ps.x.pos[1] + brax_math.rotate(off, ps.x.rot[1])
        # JaxGCRL's Transform(pos=off).do(xd[body1]): the offset is NOT rotated into the world.
        tip_vel = ps.xd.vel[1] + jnp.cross(ps.xd.ang[1], off)
        return jnp.concatenate([jnp.cos(theta), jnp.sin(theta), tip, tip_vel, ps.x.pos[2]])


# ---------------------------------------------------------------------------------------
# Pusher family (brax's 7-DoF "arm3d" pusher.xml)
# ---------------------------------------------------------------------------------------
PUSHER_BACKEND_FRAMES = {  # (timestep, n_frames): dt = 0.05 on every backend
    "mjx": (0.01, 5), "generalized": (0.01, 5), "spring": (0.001, 50), "positional": (0.001, 50)}
PUSHER_OBJECT_Z, PUSHER_GOAL_Z = -0.275, -0.323


def pusher_xml(n_objects: int = 1) -> str:
    """brax's pusher.xml; with n_objects=2, JaxGCRL's pusher2 layout: object1, goal1, object2,
    goal2, each body at (0, 0, z) with a y-slide then an x-slide (q = world y, world x)."""
    root = ET.parse(brax_asset("pusher.xml")).getroot()
    worldbody = root.find("worldbody")
    # a z slide on the (massless, non-colliding, gravity-free) goal, so `with_goal` can place it
    # anywhere; it stays at 0 in every reset and step, so observations are JaxGCRL's.
    worldbody.find("body[@name='goal']").append(ET.fromstring(
        '<joint name="goal_slidez" type="slide" pos="0 0 0" axis="0 0 1" range="-10.3213 10.3" damping="0.5"/>'))
    if n_objects == 1:
        return ET.tostring(root, encoding="unicode")
    # JaxGCRL's pusher2.xml predates brax's vel_damping -1 (brax's default is 0); only the spring
    # and positional pipelines read it (velocity scaled by exp(vel_damping * dt) per substep)
    custom = root.find("custom")
    for n in custom.findall("numeric[@name='vel_damping']"):
        custom.remove(n)
    obj, goal = worldbody.find("body[@name='object']"), worldbody.find("body[@name='goal']")
    worldbody.remove(obj)
    worldbody.remove(goal)
    for k in range(1, n_objects + 1):
        for proto, z, prefix in ((obj, PUSHER_OBJECT_Z, "obj"), (goal, PUSHER_GOAL_Z, "goal")):
            b = copy.deepcopy(proto)
            b.set("name", f"{proto.get('name')}{k}")
            b.set("pos", f"0 0 {z}")
            for g in b.iter("geom"):
                if g.get("name"):
                    g.set("name", f"{g.get('name')}{k}")
            for j in b.iter("joint"):
                j.set("name", j.get("name").replace(prefix, f"{prefix}{k}", 1))
            worldbody.append(b)
    return ET.tostring(root, encoding="unicode")


class PusherBase(PhysicsGoalEnv):
    """Shared pusher logic: per-backend dt, arm qvel noise, CoM readings, the 0.17 rule."""

    energy = "l2"
    default_backend = "generalized"
    goal_reach_thresh = 0.1
    success_easy_thresh = 0.2
    episode_length = 1000
    n_objects = 1

    def __init__(self, backend: str = "mjx"):
        _check_backend(backend, BACKENDS, self.name or type(self).__name__)
        timestep, n_frames = PUSHER_BACKEND_FRAMES[backend]
        opt = {"opt.timestep": timestep}
        if backend in ("spring", "positional"):
            opt["actuator.gear"] = jnp.full((7,), 20.0)
        super().__init__(pusher_xml(self.n_objects), backend, n_frames, opt)
        names = list(self.sys.link_names)
        self._tip = names.index("r_wrist_flex_link")  # tips_arm is fused into r_wrist_roll_link
        suffix = [""] if self.n_objects == 1 else [str(k) for k in range(1, self.n_objects + 1)]
        self._objects = [names.index(f"object{s}") for s in suffix]
        self._goals = [names.index(f"goal{s}") for s in suffix]
        m = self.sys.mj_model
        # (qpos address of the y slide, body pos) of object1, goal1[, object2, goal2]
        self._slides = []
        for s in suffix:
            for b in (f"object{s}", f"goal{s}"):
                bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)
                self._slides.append((int(m.jnt_qposadr[m.body_jntadr[bid]]), np.array(m.body_pos[bid])))

    def with_goal(self, state, goal):
        """Move the goal bodies' CoMs to `goal` (y, x, z slides: q = world - body pos)."""
        ps = state.pipeline_state
        q = ps.q
        for k, (adr, pos) in enumerate(self._slides[1::2]):
            g = goal[3 * k:3 * k + 3] - pos
            q = q.at[adr:adr + 3].set(jnp.stack([g[1], g[0], g[2]]))
        return self._state(self.pipeline_init(q, ps.qd))

    def _arm_qd_noise(self, rng):
        qd = jnp.zeros(self.sys.qd_size())
        return qd.at[:7].set(jax.random.uniform(rng, (7,), minval=-0.005, maxval=0.005))

    @staticmethod
    def _min_separation(c, g):
        """JaxGCRL/brax rule: push the object out to 0.17 from the goal, scaling c about 0."""
        norm = brax_math.safe_norm(c - g)
        return c * jnp.where(norm < 0.17, 0.17 / norm, 1.0)

    def _com(self, ps, i):
        return _link_com(self, ps, i)


class Pusher(PusherBase):
    """`pusher_easy` / `pusher_hard`: push the object's CoM to the goal (ENVS.md §3.13)."""

    state_dim = 20
    goal_indices = (10, 11, 12)  # object CoM xyz

    def __init__(self, kind: str = "easy", backend: str = "mjx"):
        if kind not in ("easy", "hard"):
            raise ValueError(f"pusher kind {kind!r}: easy or hard")
        self.kind = kind
        self.name = f"pusher_{kind}"
        super().__init__(backend)

    def _reset_physics(self, rng):
        k_c0, k_c1, k_g0, k_g1, k_qd = jax.random.split(rng, 5)
        u = jax.random.uniform
        c = jnp.array([u(k_c0, (), minval=-0.3, maxval=-1e-6), u(k_c1, (), minval=-0.2, maxval=0.2)])
        if self.kind == "easy":
            g = jnp.array([u(k_g0, (), minval=-0.3, maxval=-1e-6) - 0.25,
                           u(k_g1, (), minval=-0.2, maxval=0.2)])
        else:
            g = jnp.array([u(k_g0, (), minval=-0.65, maxval=0.35), u(k_g1, (), minval=-0.55, maxval=0.45)])
        c = self._min_separation(c, g)
        q = self.sys.init_q.at[7:11].set(jnp.concatenate([c, g]))  # (y-slide, x-slide) each
        return self.pipeline_init(q, self._arm_qd_noise(k_qd))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:7], self._com(ps, self._tip), self._com(ps, self._objects[0]),
                                ps.qd[:7], self._com(ps, self._goals[0])])


class PusherReacher(PusherBase):
    """`pusher_reacher` (JaxGCRL's debug task): bring the wrist to the goal; object parked away."""

    name = "pusher_reacher"
    state_dim = 17
    goal_indices = (14, 15, 16)  # wrist-flex CoM xyz

    def _reset_physics(self, rng):
        k_g0, k_g1, k_qd = jax.random.split(rng, 3)
        u = jax.random.uniform
        g = jnp.array([u(k_g0, (), minval=-0.3, maxval=-1e-6), u(k_g1, (), minval=-0.2, maxval=0.2)])
        c = self._min_separation(jnp.array([1.0, 1.0]), g)  # parked (the rule never fires here)
        q = self.sys.init_q.at[7:11].set(jnp.concatenate([c, g]))
        return self.pipeline_init(q, self._arm_qd_noise(k_qd))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:7], ps.qd[:7], self._com(ps, self._tip),
                                self._com(ps, self._goals[0])])


class Pusher2(PusherBase):
    """`pusher2`: two objects to two goals; success when both are within 0.1."""

    name = "pusher2"
    state_dim = 23
    goal_indices = tuple(range(10, 16))  # object1 CoM, object2 CoM
    n_objects = 2

    def _reset_physics(self, rng):
        ks = jax.random.split(rng, 9)
        u = jax.random.uniform
        c1 = jnp.array([u(ks[0], (), minval=-0.35, maxval=-0.05), u(ks[1], (), minval=0.25, maxval=0.45 - 1e-6)])
        c2 = jnp.array([u(ks[2], (), minval=-0.35, maxval=-0.05), u(ks[3], (), minval=0.45 + 1e-6, maxval=0.65)])
        g1 = jnp.array([u(ks[4], (), minval=-0.70, maxval=0.30), u(ks[5], (), minval=-0.15, maxval=0.375 - 1e-6)])
        g2 = jnp.array([u(ks[6], (), minval=-0.70, maxval=0.30), u(ks[7], (), minval=0.375 + 1e-6, maxval=0.9)])
        c1, c2 = self._min_separation(c1, g1), self._min_separation(c2, g2)
        q = self.sys.init_q
        for (adr, _), v in zip(self._slides, (c1, g1, c2, g2)):
            q = q.at[adr:adr + 2].set(v)
        return self.pipeline_init(q, self._arm_qd_noise(ks[8]))

    def _obs(self, ps):
        objs = [self._com(ps, i) for i in self._objects]
        goals = [self._com(ps, i) for i in self._goals]
        return jnp.concatenate([ps.q[:7], self._com(ps, self._tip), *objs, ps.qd[:7], *goals])

    def goal_distance(self, obs):
        """max over objects of the 3-D object-goal distance: < 0.1 iff both objects are placed."""
        a = self.achieved_goal(obs).reshape(obs.shape[:-1] + (2, 3))
        g = obs[..., self.state_dim:].reshape(obs.shape[:-1] + (2, 3))
        return jnp.max(jnp.linalg.norm(a - g, axis=-1), axis=-1)


# ---------------------------------------------------------------------------------------
# Franka Panda arm family (JaxGCRL manipulation/), primitive-geometry MJCF
# ---------------------------------------------------------------------------------------
# Menagerie panda kinematics and inertials: (name, pos, quat, mass, com, fullinertia, range).
# range None = unlimited in the model that JaxGCRL actually simulated (class defaults fused away).
PANDA_LINKS = (
    ("link1", "0 0 0.333", None, 4.970684, "0.003875 0.002081 -0.04762",
     "0.70337 0.70661 0.0091170 -0.00013900 0.0067720 0.019169", None),
    ("link2", None, "1 -1 0 0", 0.646926, "-0.003141 -0.02872 0.003495",
     "0.0079620 2.8110e-2 2.5995e-2 -3.925e-3 1.0254e-2 7.04e-4", "-1.7628 1.7628"),
    ("link3", "0 -0.316 0", "1 1 0 0", 3.228604, "2.7518e-2 3.9252e-2 -6.6502e-2",
     "3.7242e-2 3.6155e-2 1.083e-2 -4.761e-3 -1.1396e-2 -1.2805e-2", None),
    ("link4", "0.0825 0 0", "1 1 0 0", 3.587895, "-5.317e-2 1.04419e-1 2.7454e-2",
     "2.5853e-2 1.9552e-2 2.8323e-2 7.796e-3 -1.332e-3 8.641e-3", "-3.0718 -0.0698"),
    ("link5", "-0.0825 0.384 0", "1 -1 0 0", 1.225946, "-1.1953e-2 4.1065e-2 -3.8437e-2",
     "3.5549e-2 2.9474e-2 8.627e-3 -2.117e-3 -4.037e-3 2.29e-4", None),
    ("link6", None, "1 1 0 0", 1.666555, "6.0149e-2 -1.4117e-2 -1.0517e-2",
     "1.964e-3 4.354e-3 5.433e-3 1.09e-4 -1.158e-3 3.41e-4", "-0.0175 3.7525"),
    ("link7", "0.088 0 0", "1 1 0 0", 0.735522, "1.0517e-2 -4.252e-3 6.1597e-2",
     "1.2516e-2 1.0027e-2 4.815e-3 -4.28e-4 -1.196e-3 -7.41e-4", None),
)
# Visual-only capsules (no mass: explicit inertials; no contacts): from the link origin to the
# next joint, in the link frame. They stand in for the Menagerie visual meshes.
PANDA_VISUAL = {
    "link1": ("0 0 -0.19 0 0 0", 0.06), "link2": ("0 0 0 0 -0.316 0", 0.06),
    "link3": ("0 0 0 0.0825 0 0", 0.055), "link4": ("0 0 0 -0.0825 0.384 0", 0.055),
    "link5": ("0 0 -0.22 0 0 0", 0.05), "link6": ("0 0 0 0.088 0 0", 0.045),
    "link7": ("0 0 0 0 0 0.107", 0.04),
}
# Actuators 1-7: (gain kp, bias kp, kv, force limit, ctrlrange); JaxGCRL's env XMLs (§3.14).
PANDA_ACTUATORS = (
    (4500, 4500, 450, 87, "-2.8973 2.8973"), (4500, 4500, 450, 87, "-1.7628 1.7628"),
    (2000, 3500, 350, 87, "-2.8973 2.8973"), (2000, 3500, 350, 87, "-3.0718 -0.0698"),
    (1000, 2000, 200, 12, "-2.8973 2.8973"), (1000, 2000, 200, 12, "-0.0175 3.7525"),
    (1000, 2000, 200, 12, "-2.8973 2.8973"),
)
PANDA_HOME = (1.571, 0.742, 0.0, -1.571, 0.0, 3.054, 1.449)
# Action -> joint target: angle = mid + a * half (joints 3, 5, 7 fixed).
ARM_TARGET_MIN = np.array([0.3491, 0.0, 0.0, -3.0718, 0.0, 2.3562, 1.4487])
ARM_TARGET_MAX = np.array([2.7925, 1.48353, 0.0, -0.0698, 0.0, 3.7525, 1.4487])
HAND_POS = np.array([0.0, 0.0, 0.107])  # hand in the link7 frame (fused into link7)
HAND_QUAT = np.array([0.9238795, 0.0, 0.0, -0.3826834])


def _in_hand(pos, quat=(1, 0, 0, 0)) -> Tuple[str, str]:
    """Fold a pose given in the (fused-away) hand frame into the link7 frame the way brax's
    loader fuses a joint-less body: its numpy rotation and product of the quats as written (not
    normalised), printed with '%f' (6 decimals). MuJoCo's own exact fold differs by ~2e-7 in
    the finger and hand-capsule quats, and that split arm_binpick_easy's contact-rich
    trajectory from JaxGCRL's within 15 steps (benchmarks/arm_parity.py)."""
    p = HAND_POS + brax_math.rotate_np(np.asarray(pos, float), HAND_QUAT)
    q = brax_math.quat_mul_np(HAND_QUAT, np.asarray(quat, float))
    f = lambda v: " ".join("%f" % x for x in v)
    return f(p), f(q)


def _box(name, pos, size, rgba="0.6 0.6 0.6 1"):
    return (f'<geom name="{name}" type="box" pos="{pos}" size="{size}" rgba="{rgba}" '
            f'contype="0" conaffinity="0"/>')


def panda_xml(
    *,
    cube_pos: Sequence[float] | None,
    marker_pos: Sequence[float],
    marker_geoms: str,
    fingers: bool = True,
    fingertips: bool = False,
    world_geoms: Sequence[str] = (),
    pairs: Sequence[Tuple[str, str]] = (),
    impratio: float | None = None,
    panda_defaults: bool = False,
    ghost_bodies: Sequence[str] = (),
    marker_quat: str | None = None,
) -> str:
    """A JaxGCRL panda_*.xml rebuilt with primitive geoms, in brax-fused body order."""
    if panda_defaults:  # Menagerie class defaults, as the XML intended
        jdef = lambda rng: f'armature="0.1" damping="5" range="{rng or "-2.8973 2.8973"}"'
    else:  # what brax fusion left in JaxGCRL's simulated model
        jdef = lambda rng: 'armature="0" damping="0"' + (f' range="{rng}"' if rng else "")

    hand_pos, hand_quat = _in_hand((0, 0, 0.035), (1, 1, 0, 0))
    lf_pos, lf_quat = _in_hand((0, 0, 0.0584))
    rf_pos, rf_quat = _in_hand((0, 0, 0.0584), (0, 0, 0, 1))

    def finger(side, pos, quat, jname):
        tip = ""
        if fingertips:
            # JaxGCRL's panda_grasp.xml: a classless hinge (MuJoCo defaults: z axis, armature 0,
            # damping 0) and a red 5 mm box that gives the body its mass (1 g) and inertia
            tip = (f'<body name="{side}_fingertip" pos="0 0.005 0.07">'
                   f'<joint name="{side}_fingertip_joint" type="hinge" axis="0 0 1" range="-0.0001 0.0001" '
                   f'armature="0" damping="0"/>'
                   f'<geom name="{side}_fingertip_geom" type="box" size="0.005 0.005 0.005" rgba="1 0 0 1" '
                   f'contype="0" conaffinity="0"/></body>')
        return (f'<body name="{side}_finger" pos="{pos}" quat="{quat}">'
                f'<inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>'
                f'<joint name="{jname}" type="slide" axis="0 1 0" range="0 0.05" armature="0.1" damping="5"/>'
                f'<geom name="{side}_finger_geom" type="box" size="0.015 0.005 0.04" pos="0 0.0055 0.035" '
                f'friction="10 0.005 0.0001" rgba="0.25 0.25 0.25 1" contype="0" conaffinity="0"/>'
                f'{tip}</body>')

    hand = (f'<geom name="hand_geom" type="capsule" size="0.04 0.06" pos="{hand_pos}" quat="{hand_quat}" '
            f'rgba="1 1 1 1" contype="0" conaffinity="0"/>')
    if fingers:
        hand += finger("left", lf_pos, lf_quat, "finger_joint1")
        hand += finger("right", rf_pos, rf_quat, "finger_joint2")

    arm = hand
    for (name, pos, quat, mass, com, inertia, rng), idx in zip(reversed(PANDA_LINKS), range(7, 0, -1)):
        fromto, radius = PANDA_VISUAL[name]
        attrs = (f' pos="{pos}"' if pos else "") + (f' quat="{quat}"' if quat else "")
        arm = (f'<body name="{name}"{attrs}>'
               f'<inertial mass="{mass}" pos="{com}" fullinertia="{inertia}"/>'
               f'<joint name="joint{idx}" type="hinge" axis="0 0 1" {jdef(rng)}/>'
               f'<geom type="capsule" fromto="{fromto}" size="{radius}" rgba="1 1 1 1" group="2" '
               f'contype="0" conaffinity="0"/>'
               f'{arm}</body>')

    cube = ""
    if cube_pos is not None:
        cube = (f'<body name="cube" pos="{" ".join(map(str, cube_pos))}"><freejoint name="cube_joint"/>'
                f'<geom name="cube_geom" type="box" size="0.03 0.03 0.03" density="1000" rgba="0 0.4 0 1" '
                f'contype="0" conaffinity="0"/></body>')
    quat = f' quat="{marker_quat}"' if marker_quat else ""
    marker = (f'<body name="goal_marker" pos="{" ".join(map(str, marker_pos))}"{quat} gravcomp="1">'
              f'<freejoint name="goal_joint"/>{marker_geoms}</body>')
    world = "".join([
        '<light name="top" pos="0 0 2" mode="trackcom"/>',
        # link0 (fused into the world): visual only
        '<geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.07" rgba="1 1 1 1" group="2" '
        'contype="0" conaffinity="0"/>',
        '<geom name="table_geom" type="plane" pos="0 0.2 0" size="2.8 2.4 0.1" friction="0.2 0.005 0.0001" '
        'group="4" contype="0" conaffinity="0"/>',
        *world_geoms, cube, marker, arm, *ghost_bodies])

    act = "".join(
        f'<general name="actuator{i + 1}" joint="joint{i + 1}" dyntype="none" biastype="affine" '
        f'gainprm="{kp}" biasprm="0 -{bkp} -{kv}" forcerange="-{fr} {fr}" ctrlrange="{cr}"/>'
        for i, (kp, bkp, kv, fr, cr) in enumerate(PANDA_ACTUATORS))
    equality = ""
    if fingers:
        act += "".join(
            f'<general name="actuator{8 + k}" joint="finger_joint{1 + k}" dyntype="none" biastype="affine" '
            f'gainprm="0.09804 0 0" biasprm="0 -500 -50" forcerange="-500 500" ctrlrange="0 255"/>'
            for k in range(2))
        equality = ('<equality><joint joint1="finger_joint1" joint2="finger_joint2" '
                    'solimp="0.95 0.99 0.001" solref="0.005 1"/></equality>')
    contact = "".join(f'<pair geom1="{a}" geom2="{b}"/>' for a, b in pairs)
    imp = f' impratio="{impratio}"' if impratio else ""
    return (f'<mujoco model="panda"><compiler angle="radian" autolimits="true"/>'
            f'<option timestep="0.002" iterations="6" ls_iterations="12" integrator="implicitfast"{imp}/>'
            f'<worldbody>{world}</worldbody>{equality}<contact>{contact}</contact>'
            f'<actuator>{act}</actuator></mujoco>')


def _pad(name, x, y, half, rgba):
    return _box(name, f"{x} {y} 0.0005", f"{half} {half} 0.0005", rgba)


def _walled_bin(prefix, x, y, off, long_half, short_half, rgba):
    """Four walls at +-off around (x, y): two along x, two along y (half height 0.033)."""
    return [
        _box(f"{prefix}1", f"{x} {y - off} 0.033", f"{long_half} 0.005 0.033", rgba),
        _box(f"{prefix}2", f"{x} {y + off} 0.033", f"{long_half} 0.005 0.033", rgba),
        _box(f"{prefix}3", f"{x + off} {y} 0.033", f"0.005 {short_half} 0.033", rgba),
        _box(f"{prefix}4", f"{x - off} {y} 0.033", f"0.005 {short_half} 0.033", rgba),
    ]


HAND = ("hand_geom", "left_finger_geom", "right_finger_geom")
PUSH_PAIRS = (
    [("cube_geom", "table_geom")] + [("cube_geom", g) for g in HAND]
    + [("table_geom", g) for g in HAND] + [("left_finger_geom", "right_finger_geom")])
MARKER_BOX = ('<geom name="goal_marker_geom" type="box" size="0.03 0.03 0.03" rgba="0.3 1 0.3 1" '
              'contype="0" conaffinity="0"/>')


class ArmBase(PhysicsGoalEnv):
    """Shared Panda logic (ENVS.md §3.14): mjx only, 0.002 x 25, joint-angle action mapping,
    binary gripper, goal held in the (pinned, non-colliding) goal marker's qpos.

    CPU compile cost (2 loaded cores, jit(vmap(step)), process time): ant 18 s, arm without any
    pair 25 s, push's 8 pairs 39 s, binpick's 40 pairs 48 s. MJX batches pairs by geom-type
    combination, so binpick's extra 32 pairs (same box/capsule/plane types) cost little; every
    pair of the original is kept (dropping e.g. the box-box ones saves only ~4.5 s)."""

    energy = "dot"
    goal_reach_thresh = 0.1
    success_easy_thresh = 0.3
    episode_length = 1000  # JaxGCRL's runner; the classes "recommend" 100 (reach, grasp) / 150
    has_gripper = True
    cube_centre: Tuple[float, float] = (0.0, 0.0)
    cube_noise = 0.0
    goal_centre: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal_noise = 0.0
    marker_qpos = 7  # qpos address of the goal marker's free joint (0 when there is no cube)

    def __init__(self, xml: str, backend: str = "mjx"):
        if backend != "mjx":
            raise ValueError(f"--backend {backend!r}: {self.name} runs on mjx only (use --backend mjx)")
        opt = {"opt.timestep": 0.002, "opt.iterations": 6, "opt.ls_iterations": 12}
        super().__init__(xml, backend, 25, opt)
        names = list(self.sys.link_names)
        self._link7 = names.index("link7")
        self._arm_q = 7 + self.marker_qpos  # joint1..7 follow the marker's 7 qpos
        if self.has_gripper:
            self._fingers = (names.index("left_finger"), names.index("right_finger"))
        # in float32, as JaxGCRL computes them: the float64 values round 1 ulp away on joints 1
        # and 6, and that alone splits a contact-rich rollout (benchmarks/arm_parity.py)
        lo, hi = ARM_TARGET_MIN.astype(np.float32), ARM_TARGET_MAX.astype(np.float32)
        mid, half = (lo + hi) / np.float32(2), (hi - lo) / np.float32(2)
        self._target_mid, self._target_half = jnp.asarray(mid), jnp.asarray(half)

    @property
    def action_size(self) -> int:
        return 5 if self.has_gripper else 4

    # --- reset --------------------------------------------------------------------------
    def _home_q(self) -> jax.Array:
        """Arm (and finger) part of q at reset."""
        return jnp.array([*PANDA_HOME, 0.04, 0.04] if self.has_gripper else PANDA_HOME)

    def _sample_goal(self, rng, q) -> jax.Array:
        noise = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0) * self.goal_noise
        return jnp.asarray(self.goal_centre).at[:2].add(noise)

    def _reset_physics(self, rng):
        k_cube, k_goal = jax.random.split(rng)
        q = self.sys.init_q  # cube and marker at their body pos, identity quats
        if self.marker_qpos:  # there is a cube: xy = centre + noise * U(-1, 1)
            xy = jnp.asarray(self.cube_centre) + self.cube_noise * jax.random.uniform(
                k_cube, (2,), minval=-1.0, maxval=1.0)
            q = q.at[0:2].set(xy)
        q = q.at[self._arm_q:].set(self._home_q())
        goal = self._sample_goal(k_goal, q)
        return self.pipeline_init(self._place_goal(q, goal), jnp.zeros(self.sys.qd_size()))

    def _place_goal(self, q, goal):
        return q.at[self.marker_qpos:self.marker_qpos + 3].set(goal[:3])

    def with_goal(self, state, goal):
        ps = state.pipeline_state
        return self._state(self.pipeline_init(self._place_goal(ps.q, goal), ps.qd))

    # --- step ---------------------------------------------------------------------------
    def _ctrl(self, action):
        a = jnp.asarray(action)
        arm = jnp.array([a[0], a[1], 0.0, a[2], 0.0, a[3], 0.0])
        ctrl = self._target_mid + arm * self._target_half
        if self.has_gripper:  # a4 > 0: closed (ctrl 0); else open (ctrl 255)
            grip = jnp.where(a[4] > 0, 0.0, 255.0)
            ctrl = jnp.concatenate([ctrl, jnp.stack([grip, grip])])
        return ctrl

    def _step_physics(self, ps, action):
        new = self.pipeline_step(ps, self._ctrl(action))
        return self._pin_marker(new, ps.q[self.marker_qpos:self.marker_qpos + 7])

    def _pin_marker(self, ps, marker_q):
        m = self.marker_qpos
        v = 6 if m else 0  # qvel address: after the cube's 6 free-joint DoFs, if there is a cube
        q = ps.qpos.at[m:m + 7].set(marker_q)
        qd = ps.qvel.at[v:v + 6].set(0.0)
        return ps.replace(qpos=q, q=q, qvel=qd, qd=qd)

    # --- observation pieces -------------------------------------------------------------
    def _goal(self, ps):
        return ps.q[self.marker_qpos:self.marker_qpos + 3]

    def _eef(self, ps):  # link7 origin ("end effector" in JaxGCRL: the flange)
        return [ps.x.pos[self._link7], ps.xd.vel[self._link7]]

    def _gripper(self, ps):
        lf, rf = self._fingers
        width = jnp.linalg.norm(ps.x.pos[rf] - ps.x.pos[lf])[None]
        force = 0.1 * jnp.mean(ps.qfrc_actuator[self._finger_dofs], keepdims=True)
        return [width, force]


class ArmReach(ArmBase):
    """`arm_reach`: bring the link7 origin to a goal in a 0.4 m box (no cube, no fingers)."""

    name = "arm_reach"
    state_dim = 13
    goal_indices = (7, 8, 9)  # link7 origin xyz
    # JaxGCRL recommends episode_length 100 (unused by its runner)
    has_gripper = False
    marker_qpos = 0
    goal_centre = (0.0, 0.5, 0.3)
    goal_noise = 0.2

    def __init__(self, backend: str = "mjx", panda_defaults: bool = False):
        xml = panda_xml(
            cube_pos=None, marker_pos=(-0.3, 0.6, 0.07), fingers=False,
            marker_geoms='<geom name="goal_marker_geom" type="sphere" size="0.03" rgba="0.3 1 0.3 1" '
                         'contype="0" conaffinity="0"/>',
            world_geoms=[_pad("binA_floor", 0, 0.5, 0.2, "0 0.2 0.8 1")],
            pairs=[("table_geom", "hand_geom")], panda_defaults=panda_defaults)
        super().__init__(xml, backend)

    def _sample_goal(self, rng, q):
        return jnp.asarray(self.goal_centre) + self.goal_noise * jax.random.uniform(
            rng, (3,), minval=-1.0, maxval=1.0)

    def _obs(self, ps):
        return jnp.concatenate([ps.q[7:14], *self._eef(ps), self._goal(ps)])


class ArmCubeTask(ArmBase):
    """Shared cube-to-goal logic of push and binpick: obs (21) = cube, joints, eef pos/vel,
    finger width, gripper force | goal; success when the cube is within 0.1 of the goal."""

    state_dim = 18
    goal_indices = (0, 1, 2)  # cube xyz
    # JaxGCRL recommends episode_length 150 (unused by its runner)
    _finger_dofs = np.array([19, 20])  # finger_joint1/2 DoFs (cube 0-5, marker 6-11, arm 12-18)

    def _obs(self, ps):
        return jnp.concatenate([ps.q[0:3], ps.q[14:21], *self._eef(ps), *self._gripper(ps),
                                self._goal(ps)])


class ArmPush(ArmCubeTask):
    """`arm_push_easy` / `arm_push_hard`: push the cube from pad A to pad B."""

    def __init__(self, kind: str = "easy", backend: str = "mjx", panda_defaults: bool = False):
        if kind not in ("easy", "hard"):
            raise ValueError(f"arm_push kind {kind!r}: easy or hard")
        self.name = f"arm_push_{kind}"
        c, n = (0.1, 0.1) if kind == "easy" else (0.25, 0.25)
        y = 0.6 if kind == "easy" else 0.65
        self.cube_centre, self.cube_noise = (-c, y), n
        self.goal_centre, self.goal_noise = (c, y, 0.03), n
        marker = (-0.3, 0.6, 0.07) if kind == "easy" else (-0.25, 0.65, 0.07)
        xml = panda_xml(
            cube_pos=(-c, y, 0.07), marker_pos=marker, marker_geoms=MARKER_BOX,
            world_geoms=[_pad("binA_floor", -c, y, n, "0 0.2 0.8 1"), _pad("binB_floor", c, y, n, "0.8 0 0 1")],
            pairs=PUSH_PAIRS, panda_defaults=panda_defaults)
        super().__init__(xml, backend)


class ArmBinpick(ArmCubeTask):
    """`arm_binpick_easy` / `arm_binpick_hard`: lift the cube from walled bin A into bin B."""

    def __init__(self, kind: str = "easy", backend: str = "mjx", panda_defaults: bool = False):
        if kind not in ("easy", "hard"):
            raise ValueError(f"arm_binpick kind {kind!r}: easy or hard")
        self.name = f"arm_binpick_{kind}"
        if kind == "easy":
            cube_c, cube_n, goal_c, goal_n, bin_x = -0.15, 0.07, 0.17, 0.005, 0.17
            off, long_half, short_half, marker = 0.14, 0.145, 0.135, (-0.15, 0.6, 0.07)
        else:
            cube_c, cube_n, goal_c, goal_n, bin_x = -0.3, 0.15, 0.3, 0.15, 0.3
            off, long_half, short_half, marker = 0.19, 0.195, 0.185, (-0.3, 0.6, 0.07)
        self.cube_centre, self.cube_noise = (cube_c, 0.6), cube_n
        self.goal_centre, self.goal_noise = (goal_c, 0.6, 0.03), goal_n
        walls = (_walled_bin("binA", -bin_x, 0.6, off, long_half, short_half, "0 0.2 0.8 1")
                 + _walled_bin("binB", bin_x, 0.6, off, long_half, short_half, "0.8 0 0 1"))
        wall_names = [f"bin{b}{k}" for b in "AB" for k in range(1, 5)]
        pairs = ([("cube_geom", "table_geom")] + [("cube_geom", w) for w in wall_names]
                 + [("cube_geom", g) for g in HAND] + [("table_geom", g) for g in HAND]
                 + [(g, w) for g in ("left_finger_geom", "right_finger_geom", "hand_geom")
                    for w in wall_names]
                 + [("left_finger_geom", "right_finger_geom")])
        xml = panda_xml(
            cube_pos=(cube_c, 0.6, 0.07), marker_pos=marker, marker_geoms=MARKER_BOX,
            world_geoms=walls, pairs=pairs, impratio=10, panda_defaults=panda_defaults)
        super().__init__(xml, backend)


class ArmGrasp(ArmBase):
    """`arm_grasp`: close the fingertips on opposite sides of the cube.

    goal (7) = [left-tip target = cube + (0.0375, 0, 0), right-tip target = cube - (0.0375, 0, 0),
    width 0.075], recomputed from the cube after every step and held in the physics state
    (q[7:10] marker, mocap_pos[0] goal_right, mocap_pos[1, 0] goal_width). Success (JaxGCRL's compound rule): fingertip
    midpoint within 0.05 of the targets' midpoint (= the cube) AND |width - 0.075| < 0.02; easy
    (0.15, 0.05). `goal_distance` returns max(d_mid / 0.05, d_width / 0.02), so success is
    exactly goal_distance < goal_reach_thresh = 1.0. A relabelling reward must therefore use
    `env.goal_distance(obs) < env.goal_reach_thresh`, not a raw norm of (achieved - goal)
    (the same holds for pusher2, whose goal_distance is the max over the two objects)."""

    name = "arm_grasp"
    fuse_bodies = False  # keep the mocap goal bodies (the MJCF is written in fused form)
    state_dim = 24
    goal_indices = tuple(range(16, 23))  # left tip xyz, right tip xyz, tip distance
    goal_reach_thresh = 1.0  # on the normalised compound distance (see goal_distance)
    success_easy_thresh = 2.5  # unused: success_easy is JaxGCRL's (0.15, 0.05) rule, see _state
    # JaxGCRL recommends episode_length 100 (unused by its runner)
    cube_centre, cube_noise = (0.0, 0.6), 0.3
    tip_offset = 0.0375
    width_goal = 0.075
    success_tol = (0.05, 0.02)
    easy_tol = (0.15, 0.05)
    # q: cube 0-6, marker 7-13, joints 14-20, finger1 21, left tip 22, finger2 23, right tip 24
    _finger_dofs = np.array([19, 21])  # the two finger slides (not the fingertip hinges)

    def __init__(self, backend: str = "mjx", panda_defaults: bool = False):
        # JaxGCRL's marker: a box on the left target and one 0.07 away (+y in the marker frame,
        # turned 90 degrees about z: -x in the world, near the right target)
        marker = ('<geom name="left_finger_goal_geom" type="box" size="0.005 0.005 0.005" rgba="1 0.2 0.2 1" '
                  'contype="0" conaffinity="0"/>'
                  '<geom name="right_finger_goal_geom" type="box" pos="0 0.07 0" size="0.005 0.005 0.005" '
                  'rgba="1 0.2 0.2 1" contype="0" conaffinity="0"/>')
        # the rest of the goal in two mocap bodies (no DoFs: extra DoFs, even massless ones,
        # change the size of MJX's float32 linear algebra and with it JaxGCRL's trajectory)
        mocap = ('<body name="goal_right" mocap="true"><geom name="goal_right_geom" type="box" '
                 'size="0.005 0.005 0.005" rgba="1 0.2 0.2 0.5" contype="0" conaffinity="0"/></body>'
                 '<body name="goal_width" mocap="true" pos="0 0 -1"><geom type="sphere" size="0.005" '
                 'group="3" contype="0" conaffinity="0"/></body>')
        xml = panda_xml(
            cube_pos=(0.0, 0.6, 0.07), marker_pos=(0.0375, 0.6, 0.07), marker_geoms=marker, marker_quat="1 0 0 1",
            fingertips=True, world_geoms=[_pad("binA_floor", 0.0, 0.6, 0.3, "0 0.2 0.8 1")],
            pairs=PUSH_PAIRS, panda_defaults=panda_defaults, ghost_bodies=[mocap])
        super().__init__(xml, backend)
        names = list(self.sys.link_names)
        self._tips = (names.index("left_fingertip"), names.index("right_fingertip"))

    def _home_q(self):
        return jnp.array([*PANDA_HOME, 0.04, 0.0, 0.04, 0.0])

    def _grasp_goal(self, cube):
        off = jnp.array([self.tip_offset, 0.0, 0.0])
        return jnp.concatenate([cube + off, cube - off, jnp.array([self.width_goal])])

    def _sample_goal(self, rng, q):
        return self._grasp_goal(q[0:3])

    def _write_goal(self, ps, goal, marker_quat=None):
        """The 7-D goal: marker free joint position (left target, velocity zeroed), mocap 0
        (right target), mocap 1's x (width)."""
        q = ps.q.at[7:10].set(goal[0:3])
        if marker_quat is not None:
            q = q.at[10:14].set(marker_quat)
        qd = ps.qd.at[6:12].set(0.0)
        mocap = ps.mocap_pos.at[0].set(goal[3:6]).at[1, 0].set(goal[6])
        return ps.replace(qpos=q, q=q, qvel=qd, qd=qd, mocap_pos=mocap)

    def _reset_physics(self, rng):
        ps = super()._reset_physics(rng)  # places goal[0:3] (the marker) before pipeline_init
        return self._write_goal(ps, self._grasp_goal(ps.q[0:3]))

    def _step_physics(self, ps, action):
        new = self.pipeline_step(ps, self._ctrl(action))
        # JaxGCRL: the fingertip targets follow the cube (recomputed after every step)
        return self._write_goal(new, self._grasp_goal(new.q[0:3]), marker_quat=ps.q[10:14])

    def with_goal(self, state, goal):
        ps = state.pipeline_state
        ps = self.pipeline_init(self._place_goal(ps.q, goal), ps.qd.at[6:12].set(0.0))
        return self._state(self._write_goal(ps, goal))

    def _obs(self, ps):
        lt, rt = ps.x.pos[self._tips[0]], ps.x.pos[self._tips[1]]
        width = jnp.linalg.norm(rt - lt)[None]
        force = 0.1 * jnp.mean(ps.qfrc_actuator[self._finger_dofs], keepdims=True)
        goal = jnp.concatenate([ps.q[7:10], ps.mocap_pos[0], ps.mocap_pos[1, :1]])
        return jnp.concatenate([ps.q[0:3], ps.q[14:21], *self._eef(ps), lt, rt, width, force, goal])

    def _grasp_errors(self, obs):
        a, g = self.achieved_goal(obs), obs[..., self.state_dim:]
        mid = lambda v: (v[..., 0:3] + v[..., 3:6]) / 2
        return jnp.linalg.norm(mid(a) - mid(g), axis=-1), jnp.abs(a[..., 6] - g[..., 6])

    def goal_distance(self, obs):
        d_mid, d_w = self._grasp_errors(obs)
        return jnp.maximum(d_mid / self.success_tol[0], d_w / self.success_tol[1])

    def _state(self, ps):
        st = super()._state(ps)
        d_mid, d_w = self._grasp_errors(st.obs)
        easy = ((d_mid < self.easy_tol[0]) & (d_w < self.easy_tol[1])).astype(jnp.float32)
        return st.replace(metrics={**st.metrics, "success_easy": easy})


# ---------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------
REGISTRY: Dict[str, Callable[..., GoalEnv]] = {
    "point_mass": PointMass,
    "ant": Ant,
    "ant_random_start": AntRandomStart,
    "ant_ball": AntBall,
    "ant_push": AntPush,
    **{f"ant_{m}": functools.partial(AntMaze, m) for m in ("u_maze", "big_maze", "hardest_maze")},
    **{f"ant_ball_{m}": functools.partial(AntBallMaze, m) for m in ("u_maze", "big_maze")},
    **{f"simple_{m}": functools.partial(SimpleMaze, m)
       for m in ("u_maze", "big_maze", "hardest_maze")},
    "humanoid": Humanoid,
    **{f"humanoid_{m}": functools.partial(HumanoidMaze, m)
       for m in ("u_maze", "big_maze", "hardest_maze")},
    "cheetah": Cheetah,
    "reacher": Reacher,
    "pusher_easy": functools.partial(Pusher, "easy"),
    "pusher_hard": functools.partial(Pusher, "hard"),
    "pusher_reacher": PusherReacher,
    "pusher2": Pusher2,
    "arm_reach": ArmReach,
    "arm_grasp": ArmGrasp,
    "arm_push_easy": functools.partial(ArmPush, "easy"),
    "arm_push_hard": functools.partial(ArmPush, "hard"),
    "arm_binpick_easy": functools.partial(ArmBinpick, "easy"),
    "arm_binpick_hard": functools.partial(ArmBinpick, "hard"),
}


def default_backend(name: str) -> str:
    """The physics a task runs on under backend "auto": JaxGCRL's default for it."""
    factory = REGISTRY[name]
    return getattr(factory, "func", factory).default_backend


def make_env(name: str, backend: str = AUTO) -> GoalEnv:
    """Build a registered task; unknown names fail with the list of valid ones. backend "auto"
    is the task's `default_backend`."""
    if name not in REGISTRY:
        raise ValueError(f"--env {name!r} is unknown; valid names: {', '.join(sorted(REGISTRY))}")
    env = REGISTRY[name](backend=default_backend(name) if backend == AUTO else backend)
    env.name = name
    return env


# ---------------------------------------------------------------------------------------
# Rendering: frames of a rollout with MuJoCo's renderer (headless, through EGL or OSMesa)
# ---------------------------------------------------------------------------------------
def render(env: GoalEnv, states, width: int = 240, height: int = 180) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of a rollout of one env (`states` stacked over time).
    Raises RuntimeError when no OpenGL context can be made (set MUJOCO_GL=egl or osmesa)."""
    if isinstance(env, PointMass):
        return _render_point_mass(states.pipeline_state, width, height)
    model = env.sys.mj_model
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # no GL platform: the caller decides how loudly to skip
        raise RuntimeError(f"no OpenGL context for MuJoCo's renderer ({e}); set MUJOCO_GL=egl or osmesa") from e
    camera = mujoco.MjvCamera()
    camera.distance, camera.elevation, camera.azimuth = getattr(env, "render_distance", 5.0), -30.0, 90.0
    q, qd = np.asarray(states.pipeline_state.q), np.asarray(states.pipeline_state.qd)
    frames = []
    for t in range(q.shape[0]):
        data.qpos[:], data.qvel[:] = q[t], qd[t]
        if model.nmocap:  # goal bodies held in mocap (arm_grasp)
            data.mocap_pos[:] = np.asarray(states.pipeline_state.mocap_pos[t])
        mujoco.mj_forward(model, data)
        camera.lookat[:] = data.xpos[1]  # follow the first body (torso, arm base, ...)
        renderer.update_scene(data, camera)
        frames.append(renderer.render().copy())
    renderer.close()
    return np.stack(frames)


def _render_point_mass(ps, width, height) -> np.ndarray:
    pos, goal = np.asarray(ps["pos"]), np.asarray(ps["goal"])
    yy, xx = np.mgrid[0:height, 0:width]
    to_px = lambda p: ((p[..., 0] + 1.5) / 3.0 * width, (1.5 - p[..., 1]) / 3.0 * height)  # noqa: E731
    frames = np.full((len(pos), height, width, 3), 255, np.uint8)
    for t in range(len(pos)):
        for p, colour, r in ((goal[t], (40, 170, 60), 0.1), (pos[t], (40, 60, 200), 0.05)):
            cx, cy = to_px(p)
            frames[t][(xx - cx) ** 2 + (yy - cy) ** 2 <= (r / 3.0 * width) ** 2] = colour
    return frames


def save_png(frames: np.ndarray, path: str, max_frames: int = 8) -> None:
    """Write up to `max_frames` evenly spaced frames side by side as one PNG (no extra dependency)."""
    import struct
    import zlib

    idx = np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int)
    strip = np.concatenate(list(frames[idx]), axis=1)
    h, w, _ = strip.shape
    raw = b"".join(b"\x00" + strip[y].tobytes() for y in range(h))
    chunk = lambda tag, data: struct.pack(">I", len(data)) + tag + data + struct.pack(  # noqa: E731
        ">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)
