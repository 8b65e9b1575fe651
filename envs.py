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
# - MJX is the default backend (JaxGCRL defaults to spring for ant*, simple*, humanoid*), so the
#   contact dynamics differ from JaxGCRL's default runs; spring/positional/generalized are still
#   offered with JaxGCRL's per-backend timestep x frames and gear changes.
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

from __future__ import annotations

import abc
import functools
import os
import xml.etree.ElementTree as ET
from typing import Callable, Dict, List, Sequence, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax import actuator as brax_actuator
from brax import math as brax_math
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
    goal_varies: bool = True  # False for a task whose goal is the same on every reset (cheetah)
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


class SimpleMaze(AntBase):
    """`simple_{u,big,hardest}_maze`: steer a point mass (x'' ~ force) to a goal cell. It shares
    the ant's backends, solver settings, reset noise and (always satisfied) health rule."""

    state_dim = 4
    goal_indices = (0, 1)
    maze_scale = 4.0

    def __init__(self, layout: str = "u_maze", backend: str = "mjx"):
        self.maze = Maze(_layout(MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"simple_{layout}"
        super().__init__(simple_maze_xml(self.maze.wall_geoms()), backend)

    def _reset_physics(self, rng):
        k_init, k_start, k_goal = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        q = q.at[:2].set(_pick(k_start, self.maze.starts))
        q = q.at[-2:].set(_pick(k_goal, self.maze.goals))
        qd = qd.at[-2:].set(0.0)
        return self.pipeline_init(q, qd)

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
}


def make_env(name: str, backend: str = "mjx") -> GoalEnv:
    """Build a registered task; unknown names fail with the list of valid ones."""
    if name not in REGISTRY:
        raise ValueError(f"--env {name!r} is unknown; valid names: {', '.join(sorted(REGISTRY))}")
    env = REGISTRY[name](backend=backend)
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
