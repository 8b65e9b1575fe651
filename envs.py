"""Goal-conditioned tasks for HCRL: JaxGCRL's suite, ported to MuJoCo MJX / brax.

Every task is a small class on one base, `GoalEnv`:
  obs = concat(state, goal), `state_dim` = len(state), `obs[goal_indices]` is the achieved goal,
  success = ||achieved - goal|| < goal_reach_thresh, reward = success (sparse).
A task only says how to draw a start and a goal (`_reset_physics`), how to read an observation
(`_obs`) and when the body is unhealthy (`_terminated`). Episodes, auto-reset and vmap live in
hcrl.py (the goal-env glue), so a task stays a pure function of (rng) and (state, action).

`reset` and `step` return the same `State` structure and dtypes, so a jitted step compiles once.
"""

from __future__ import annotations

import abc
import os
import xml.etree.ElementTree as ET
from typing import Callable, Dict, Sequence, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, PipelineEnv, State
from brax.io import mjcf

BACKENDS = ("mjx", "spring", "positional", "generalized")


class GoalEnv(Env):
    """Shared goal-env logic: observation layout, distance, success, sparse reward."""

    name: str = ""
    state_dim: int
    goal_indices: Tuple[int, ...]
    goal_reach_thresh: float
    success_easy_thresh: float
    episode_length: int = 1000  # JaxGCRL trains every task with 1000-step episodes
    goal_qpos: slice = slice(-2, None)  # where a target body on slide joints holds the goal
    energy: str = "norm"  # the paper's per-family choice (Appendix D.1), used by --energy auto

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


class PhysicsGoalEnv(GoalEnv, PipelineEnv):
    """A GoalEnv whose physics is a brax pipeline (MJX by default) built from MJCF."""

    def __init__(self, xml: str, backend: str, n_frames: int, opt: Dict | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"--backend {backend!r}: choose one of {BACKENDS}")
        sys = mjcf.loads(xml)  # brax's loader fuses joint-less bodies, as JaxGCRL's models are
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
    backend = "analytic"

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
ANT_BACKEND_FRAMES = {  # (timestep, n_frames): dt = 0.05 on every backend
    "mjx": (0.01, 5), "spring": (0.005, 10), "positional": (0.005, 10), "generalized": (0.005, 10)}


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


class AntBase(PhysicsGoalEnv):
    """Shared ant logic (JaxGCRL §3.1): reset noise, health termination, observation of the
    ant's own qpos[:15] and qvel[:14], then task-specific extras and the goal."""

    energy = "norm"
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


# ---------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------
REGISTRY: Dict[str, Callable[..., GoalEnv]] = {
    "point_mass": PointMass,
    "ant": Ant,
}


def make_env(name: str, backend: str = "mjx") -> GoalEnv:
    """Build a registered task; unknown names fail with the list of valid ones."""
    if name not in REGISTRY:
        raise ValueError(f"--env {name!r} is unknown; valid names: {', '.join(sorted(REGISTRY))}")
    env = REGISTRY[name](backend=backend)
    env.name = name
    return env
