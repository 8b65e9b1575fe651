"""Goal-conditioned tasks for HCRL on MuJoCo MJX and brax: JaxGCRL's suite (Bortkiewicz et al.,
ICLR 2025), rebuilt. README.md ("Differences from JaxGCRL") lists where a task departs from it.

Every task is a short class on one base, `GoalEnv`:
  obs = concat(state, goal), `state_dim` = len(state), `goal_dim` = len(goal); the goal map
  `achieved_goal(obs)` sends the state to the goal it achieves (for most tasks the state's slice
  at `goal_indices`; for the region tasks the code of the region holding the torso), and
  `success(obs)` is the task's rule on it (for most tasks goal_distance(obs) < goal_reach_thresh,
  the norm of achieved - goal unless the task says otherwise); reward = success (sparse),
  done = 1 when the body falls (`healthy_z_range`). The trainer reads goals only through
  `goal_dim`, `achieved_goal` and `success`, so a goal need not be a point of the state.
A task draws a start and a goal (`_reset_physics`) and reads its observation (`_obs`); the class
docstring gives the observation layout, goal, success rule and episode length. Episodes,
auto-reset and vmap live in hcrl.py, so a task is a pure function of (rng) and (state, action).
`reset` and `step` return the same `State` structure and dtypes, so a jitted step compiles once.

Top to bottom: the base classes and `Physics` (how one backend runs a family); the point mass;
the maze layouts (and rooms); the families (ant, humanoid, cheetah, reacher, pusher, Franka arm),
each with its MJCF builder, its physics table and its tasks, the ant's followed by the tasks
whose goal is a region (`RegionGoals`: the ant's, and the point mass's for CPU-sized
experiments); the registry (`make_env`); rendering.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import dataclasses
import functools
import io
import os
import warnings
import xml.etree.ElementTree as ET
from typing import Callable, Dict, List, NamedTuple, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

# mujoco.mjx prints "Failed to import warp" at import when the optional Warp GPU backend is
# absent; it is never used here, so those lines are dropped and anything else is passed on.
with contextlib.redirect_stdout(io.StringIO()) as _chatter:
    import mujoco
    from brax import actuator as brax_actuator
    from brax import base as brax_base
    from brax import math as brax_math
    from brax.envs.base import Env, PipelineEnv, State
    from brax.io import mjcf
    from brax.mjx import base as brax_mjx_base
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver as mjx_collision  # its pairs and rules (Maze.pair_limit)
for _line in _chatter.getvalue().splitlines():
    if not _line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
        print(_line)
# brax's loader warns on every model that its pipelines are unmaintained: true, and no news to
# a user who asked for them
warnings.filterwarnings("ignore", message="Brax System, piplines and environments are not actively")

BACKENDS = ("mjx", "spring", "positional", "generalized")
AUTO = "auto"  # a task's own default physics, `default_backend`


def check_backend(task: str, backend: str, allowed: Sequence[str]) -> None:
    """Every task refuses a backend it does not offer with this one message."""
    if backend not in allowed:
        raise ValueError(f"--backend {backend!r}: {task} offers {', '.join(allowed)} "
                         f"(or auto, its default)")


@dataclasses.dataclass(frozen=True)
class Physics:
    """How one backend runs a task family. timestep * n_frames (the agent's dt) is the same on
    every backend of a family: brax's spring and positional pipelines stay stable only with
    smaller timesteps, and some families use other motor gears there, as brax's own tasks do."""

    timestep: float | None  # None: the MJCF's own
    n_frames: int
    opt: Dict = dataclasses.field(default_factory=dict)  # more `sys` settings, e.g. the solver
    gear: float | Tuple[float, ...] | None = None  # replaces every actuator's gear

    def settings(self) -> Dict:
        return {**({"opt.timestep": self.timestep} if self.timestep else {}), **self.opt}


def mjx_fast_opt(iterations: int, ls_iterations: int) -> Dict:
    """MJX's Newton solver cut to a few iterations, Euler damping off: fast enough for thousands
    of parallel bodies. The flag is set by name because its value differs between versions."""
    return {
        "opt.solver": mujoco.mjtSolver.mjSOL_NEWTON,
        "opt.iterations": iterations,
        "opt.ls_iterations": ls_iterations,
        "opt.disableflags": int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP),
    }


def mjx_reset_state(sys, q: jax.Array, qd: jax.Array):
    """The MJX physics state at (q, qd) that a reset needs, without the contacts, constraint
    rows and accelerations of the mjx.forward that brax's init runs.

    MJX's step begins with forward(), which derives every such quantity afresh from the
    integration state (qpos, qvel, act, ctrl, mocap, applied forces, qacc_warmstart, time)
    before it reads any; only the integrator writes qacc_warmstart. So what a reset leaves out
    is never read: the trajectory from it is bit-identical to brax's init (tested), while the
    reset's program loses collision detection, the constraint assembly and the solve, about as
    large a program as one substep (a quarter of an MJX ant env step's program with its
    auto-reset, a fifth of an arm's). What the observations read is
    computed: the bodies' frames (x), their velocities (xd) and the actuator forces (an arm's
    gripper force); contacts, constraint rows and qacc of the reset state itself are
    make_data's zeros."""
    d = mjx.make_data(sys).replace(qpos=q, qvel=qd)
    for stage in (mjx.kinematics, mjx.com_pos, mjx.tendon, mjx.transmission):
        d = stage(sys, d)
    d = d.tree_replace({"_impl.actuator_velocity": d._impl.actuator_moment @ d.qvel})
    d = mjx.fwd_actuation(sys, mjx.com_vel(sys, d))
    # brax's view of the same data: link frames and CoM-frame velocities moved to the links
    cvel = brax_base.Motion(vel=d.cvel[1:, 3:], ang=d.cvel[1:, :3])
    to_link = brax_base.Transform.create(pos=d.xpos[1:] - d.subtree_com[sys.body_rootid[1:]])
    c = d._impl.contact
    body = jnp.asarray(sys.geom_bodyid) - 1  # brax numbers links from 0, MuJoCo's world is body 0
    contact = brax_base.Contact(link_idx=(body[c.geom1], body[c.geom2]),
                                elasticity=jnp.zeros(c.pos.shape[0]), **c.__dict__)
    return brax_mjx_base.State(q=d.qpos, qd=d.qvel, x=brax_base.Transform(pos=d.xpos[1:], rot=d.xquat[1:]),
                               xd=to_link.vmap().do(cvel), contact=contact, **d.__dict__)


class GoalEnv(Env):
    """The goal-env contract of every task: observation layout, goal map, distance, success,
    reward."""

    name: str = ""
    state_dim: int
    goal_indices: Tuple[int, ...]  # the state coordinates the goal map reads (most tasks: the goal)
    goal_reach_thresh: float
    success_easy_thresh: float
    episode_length: int = 1000
    goal_qpos: slice = slice(-2, None)  # where a target body on slide joints holds the goal
    goal_varies: bool = True  # False for a task whose goal is the same on every reset (cheetah)
    goal_moves: bool = False  # True for a task whose commanded goal changes within an episode
    healthy_z_range: Tuple[float, float] | None = None  # torso heights outside it end the episode
    energy: str = "norm"  # the paper's per-family choice (Appendix D.1), used by --energy auto
    default_backend: str = "mjx"  # the physics of --backend auto
    physics: Dict[str, Physics | None]  # the backends the task offers, and how each runs it
    # contact pairs (geom names) that cannot touch while the joints keep within their limits;
    # make_env(..., prune_contacts=True) builds the model without them
    never_touching: Tuple[Tuple[str, str], ...] = ()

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

    # --- shared ------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        return self._state(self._reset_physics(rng))

    def step(self, state: State, action: jax.Array) -> State:
        return self._state(self._step_physics(state.pipeline_state, action))

    def with_goal(self, state: State, goal: jax.Array) -> State:
        """The same physical state with the commanded goal moved to `goal` (tests, demos)."""
        ps = state.pipeline_state
        return self._state(self.pipeline_init(ps.q.at[self.goal_qpos].set(goal), ps.qd))

    @property
    def goal_dim(self) -> int:
        """Size of the goal space: obs = concat(state, goal), goal in R^goal_dim."""
        return len(self.goal_indices)

    def achieved_goal(self, obs: jax.Array) -> jax.Array:
        """The goal map: the goal in R^goal_dim that the state part of obs achieves (leading axes
        kept). Most tasks: the state at goal_indices."""
        return obs[..., jnp.asarray(self.goal_indices)]

    def goal_distance(self, obs: jax.Array) -> jax.Array:
        return jnp.linalg.norm(self.achieved_goal(obs) - obs[..., self.state_dim:], axis=-1)

    def success(self, obs: jax.Array, dist: jax.Array | None = None) -> jax.Array:
        """1.0 where the state part of obs achieves its goal part, else 0.0: the task's success
        rule, which the sparse reward, evaluation and HER's relabelled reward all apply. Most
        tasks: goal_distance(obs) < goal_reach_thresh; `dist` is that distance where the caller
        has it already (a state's metrics), so it is not computed twice."""
        dist = self.goal_distance(obs) if dist is None else dist
        return (dist < self.goal_reach_thresh).astype(jnp.float32)

    def _terminated(self, ps) -> jax.Array:
        if self.healthy_z_range is None:
            return jnp.zeros((), bool)
        z = ps.x.pos[0, 2]  # link 0 is the torso
        lo, hi = self.healthy_z_range
        return (z < lo) | (z > hi)

    def _state(self, ps) -> State:
        obs = self._obs(ps).astype(jnp.float32)
        dist = self.goal_distance(obs)
        success = self.success(obs, dist)
        metrics = {
            "dist": dist,
            "success": success,
            "success_easy": (dist < self.success_easy_thresh).astype(jnp.float32),
        }
        done = self._terminated(ps).astype(jnp.float32)
        return State(ps, obs, success, done, metrics, {})

    @property
    def observation_size(self) -> int:
        return self.state_dim + self.goal_dim


@contextlib.contextmanager
def _mujoco_warnings_dropped(prefix: str):
    """MuJoCo's warnings that start with `prefix` are dropped, any other is printed as MuJoCo
    prints it. (brax's half_cheetah.xml uses settotalmass, which MuJoCo 4 calls deprecated: a
    user can do nothing about it, and the model it compiles is the task's.)"""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None if msg.startswith(prefix) else print(f"WARNING: {msg}"))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


class PhysicsGoalEnv(GoalEnv, PipelineEnv):
    """A GoalEnv on a brax pipeline built from MJCF, run as its family's `physics[backend]`."""

    reset_noise_scale: float = 0.1
    fuse_bodies: bool = True  # False: MJCF written already fused that keeps joint-less (mocap) bodies

    def __init__(self, xml: str, backend: str, culled_walls: Maze | None = None):
        """culled_walls: a maze whose far walls MJX's broadphase skips (`Maze.broadphase`)."""
        check_backend(self.name or type(self).__name__, backend, tuple(self.physics))
        physics = self.physics[backend]
        if culled_walls is not None:
            xml = culled_walls.broadphase(xml)
        with _mujoco_warnings_dropped("compiler attribute 'settotalmass' is deprecated"):
            if self.fuse_bodies:  # brax's loader fuses every joint-less body into its parent
                sys = mjcf.loads(xml)
            else:
                sys = mjcf.load_model(mujoco.MjModel.from_xml_string(xml))
        if physics.settings():
            sys = sys.tree_replace(physics.settings())
        if physics.gear is not None:
            gear = jnp.broadcast_to(jnp.asarray(physics.gear, jnp.float32), sys.actuator.gear.shape)
            sys = sys.replace(actuator=sys.actuator.replace(gear=gear))
        PipelineEnv.__init__(self, sys, backend=backend, n_frames=physics.n_frames)

    def pipeline_init(self, q, qd, act=None, ctrl=None):
        """The physics state at (q, qd); on MJX the lighter one of `mjx_reset_state`."""
        if self.backend != "mjx":
            return super().pipeline_init(q, qd, act, ctrl)
        if act is not None or ctrl is not None:  # no task passes them; untested here, so refused
            raise ValueError(f"{self.name}: an MJX reset starts from make_data's act and ctrl")
        return mjx_reset_state(self.sys, q, qd)

    def _step_physics(self, ps, action):
        return self.pipeline_step(ps, action)

    @property
    def action_size(self) -> int:
        return self.sys.act_size()

    def _noisy_init(self, rng):
        """init_q + U(-s, s) on every coordinate and qd ~ N(0, s^2), s = reset_noise_scale."""
        k_q, k_qd = jax.random.split(rng)
        s = self.reset_noise_scale
        q = self.sys.init_q + jax.random.uniform(k_q, (self.sys.q_size(),), minval=-s, maxval=s)
        qd = s * jax.random.normal(k_qd, (self.sys.qd_size(),))
        return q, qd

    def _com(self, ps, i: int) -> jax.Array:
        """World CoM of brax link i (= MuJoCo xipos[i+1]) on every backend."""
        off = self.sys.link.inertia.transform.pos[i]
        return ps.x.pos[i] + brax_math.rotate(off, ps.x.rot[i])


def brax_asset(name: str) -> str:
    import brax.envs

    return os.path.join(os.path.dirname(brax.envs.__file__), "assets", name)


def _target_body(z: float, size: float, r: float, axes: str = "xy") -> str:
    """The body that carries the goal: a non-colliding sphere on slides (one per axis), never
    pushed, so its joints need no armature, damping or stiffness."""
    joints = "".join(
        f'<joint name="target_{a}" type="slide" axis="{v}" range="-{r} {r}" armature="0" '
        f'damping="0" stiffness="0"/>'
        for a, v in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")) if a in axes)
    return (f'<body name="target" pos="0 0 {z}">{joints}'
            f'<geom name="target_geom" type="sphere" size="{size}" mass="1" contype="0" '
            f'conaffinity="0" rgba="1 0 0 1"/></body>')


def _circle(rng: jax.Array, radius) -> jax.Array:
    """A point drawn uniformly on the circle of `radius` around the origin."""
    theta = jax.random.uniform(rng, (), maxval=2 * jnp.pi)
    return radius * jnp.array([jnp.cos(theta), jnp.sin(theta)])


def _pick(rng: jax.Array, cells: jax.Array) -> jax.Array:
    """A uniformly drawn row of `cells` (the maze's start / goal / ball cells, world xy)."""
    return cells[jax.random.randint(rng, (), 0, cells.shape[0])]


# ---------------------------------------------------------------------------------------
# A point mass reaching a 2-D goal: analytic, no XML, learns in seconds on CPU.
# ---------------------------------------------------------------------------------------
class PointMass(GoalEnv):
    """`point_mass`: x'' = a with velocity damping in the plane; actions (2) in [-1, 1].

    Observation (6): [0:2] position, [2:4] velocity, [4:6] goal. Start and goal are drawn in
    [-1, 1]^2. Goal: the position (obs[0:2]). Success: ||position - goal|| < 0.1 (easy: 0.3).
    Episode: 50 steps. No physics engine: `--backend` mjx is accepted and means the same."""

    name = "point_mass"
    state_dim = 4
    goal_indices = (0, 1)
    goal_reach_thresh = 0.1
    success_easy_thresh = 0.3
    episode_length = 50
    energy = "norm"
    dt = 0.1
    bound = 1.5  # the walls of the arena: |x|, |y| <= bound
    backend = default_backend = "analytic"
    physics = {"analytic": None, "mjx": None}  # no engine: either name means the step below

    def __init__(self, backend: str = "analytic"):
        check_backend(self.name, backend, tuple(self.physics))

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
        pos = jnp.clip(ps["pos"] + self.dt * 4.0 * vel, -self.bound, self.bound)
        return {"pos": pos, "vel": vel, "goal": ps["goal"]}

    def _obs(self, ps):
        return jnp.concatenate([ps["pos"], ps["vel"], ps["goal"]])

    def with_goal(self, state, goal):
        return self._state({**state.pipeline_state, "goal": goal})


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


# The rooms of a maze, for goals that are rooms rather than points (ant_u_maze_room): the same
# grid as MAZE_LAYOUTS, each free cell marked with its room's letter ('.': in no room).
# u_maze: the start cell in no room; a, the rest of the top corridor; b, the bend; c, the far
# end of the bottom corridor (the hardest goal of ant_u_maze).
MAZE_ROOMS: Dict[str, str] = {
    "u_maze": """
        # # # # #
        # . a a #
        # # # b #
        # c c b #
        # # # # #""",
}


class Maze:
    """A parsed layout at scale s: wall cells, and start / goal / ball cells in world xy."""

    def __init__(self, layout: str, scale: float):
        rows = [r.split() for r in layout.strip().splitlines()]
        if len({len(r) for r in rows}) != 1:
            raise ValueError("maze layout rows differ in length")
        self.scale = scale
        cells = lambda code: np.array(
            [[i * scale, j * scale] for i, r in enumerate(rows) for j, c in enumerate(r) if c == code],
            np.float32).reshape(-1, 2)
        self.walls = cells("#")
        self.starts = jnp.asarray(cells("R"))
        self.goals = jnp.asarray(cells("G"))
        self.balls = jnp.asarray(cells("B"))
        if len(self.starts) == 0 or len(self.goals) == 0:
            raise ValueError("maze layout needs at least one R and one G cell")

    def wall_names(self) -> List[str]:
        return [f"block_{int(round(x / self.scale))}_{int(round(y / self.scale))}" for x, y in self.walls]

    def wall_geoms(self) -> List[str]:
        """One static box per wall cell (contype 1, conaffinity 1: walls touch every collider)."""
        s, h = self.scale, MAZE_HEIGHT / 2 * self.scale
        return [
            f'<geom name="{name}" type="box" pos="{x} {y} {h}" size="{s / 2} {s / 2} {h}" '
            f'contype="1" conaffinity="1" rgba="0.7 0.5 0.3 1"/>'
            for name, (x, y) in zip(self.wall_names(), self.walls)]

    def pair_limit(self, model: mujoco.MjModel) -> int:
        """The fewest pairs per collision function that MJX's broadphase can keep (its numeric
        `max_geom_pairs`: the K pairs whose bounding spheres are nearest) and still keep every
        pair that can touch, so that the contacts in effect stay the same.

        A pair can touch only while its bounding spheres, grown by the geoms' margins, overlap.
        The walls' centres lie on the lattice s * Z^2, so a geom of bounding radius r meets the
        grown sphere of at most (floor(2 rho / s) + 1)^2 walls at once, rho = r + the walls'
        radius + twice the largest margin (4 for every geom of the ant: rho 3.36 against s = 4). Pairs
        between moving geoms are all counted, since they may touch anywhere. K is the largest
        such count over the collision functions MJX culls (its broadphase skips planes and
        height fields). MJX also computes the contacts of every kept pair, touching or not, so
        culling the far walls removes work only: the contacts left, and the motion, are the
        same to float rounding (the sums over contacts run in another order)."""
        walls = {model.geom(name).id for name in self.wall_names()}
        # MJX ranks pairs by the gap of their bare spheres; a pair ranked before one that can touch
        # has a gap under the largest margin sum, so every geom's reach is grown by that sum
        reach = max(model.geom_rbound[g] for g in walls) + 2 * float(np.max(model.geom_margin))

        def meets(g: int) -> int:  # walls whose grown bounding sphere a geom can overlap at once
            return (int(2 * (model.geom_rbound[g] + reach) // self.scale) + 1) ** 2

        limit = 0
        for key, pairs in mjx_collision._geom_groups(model).items():
            if set(key.types) & mjx_collision._GEOM_NO_BROADPHASE:  # MJX's own test: planes, height fields
                continue
            movers: Dict[int, int] = {}  # geom paired with walls -> how many walls
            free = 0  # pairs of two moving geoms
            for g1, g2, _ in pairs:
                if g1 in walls or g2 in walls:
                    g = g2 if g1 in walls else g1
                    movers[g] = movers.get(g, 0) + 1
                else:
                    free += 1
            limit = max(limit, free + sum(min(n, meets(g)) for g, n in movers.items()))
        return limit

    def broadphase(self, xml: str) -> str:
        """The model with MJX's broadphase on at `pair_limit`: each moving geom's pairs with the
        walls it cannot reach are skipped, which is most of a maze's contacts (ant_u_maze 264 to
        90, ant_big_maze 524 to 90), on every backend, since brax's pipelines collide through
        mjx.collision. MJX 3.x reads the numeric's value at its object id rather than its address,
        so it goes first among the numerics, where the two agree; checked here."""
        with _mujoco_warnings_dropped("compiler attribute 'settotalmass' is deprecated"):
            limit = self.pair_limit(mujoco.MjModel.from_xml_string(xml))
            root = ET.fromstring(xml)
            if root.find("custom") is None:
                root.append(ET.Element("custom"))
            root.find("custom").insert(0, ET.Element("numeric", name="max_geom_pairs", data=str(limit)))
            xml = ET.tostring(root, encoding="unicode")
            read = mjx_collision._numeric(mujoco.MjModel.from_xml_string(xml), "max_geom_pairs")
        if read != limit:
            raise RuntimeError(f"MJX reads max_geom_pairs as {read}, not {limit}: its numeric lookup changed")
        return xml


def _layout(table: Dict[str, str], name: str) -> str:
    if name not in table:
        raise ValueError(f"Unknown maze layout: {name!r}; known: {', '.join(sorted(table))}")
    return table[name]


# ---------------------------------------------------------------------------------------
# The ant family: brax's ant (8 hinge joints, actions (8) in [-1, 1]) with a `target` body
# carrying the goal, the ball, the block, maze walls; and the simple maze's point mass.
# ---------------------------------------------------------------------------------------
ANT_INIT_QPOS = [0, 0, 0.55, 1, 0, 0, 0, 0, 1, 0, -1, 0, -1, 0, 1]  # torso z 0.55, legs bent
ANT_PHYSICS = {
    "mjx": Physics(0.01, 5, mjx_fast_opt(1, 4)),
    "generalized": Physics(0.01, 5),
    "spring": Physics(0.005, 10),
    "positional": Physics(0.005, 10, gear=200.0),
}
ANT_PUSH_PHYSICS = {"mjx": Physics(0.01, 5, mjx_fast_opt(4, 8))}  # its 0.2 g block needs 4 iterations


def ant_xml(
    *,
    floor_size: float = 150.0,
    target_range: float = 20.0,
    collide_torso: bool = False,
    collide_aux: bool = False,
    bodies_before_target: Sequence[str] = (),
    world_geoms: Sequence[str] = (),
    extra_init_qpos: Sequence[float] = (),
    torso_z: float = 0.55,
    default_density: float | None = None,
    default_solimp: str | None = None,
    torso_contype: int | None = None,
) -> str:
    """brax's packaged ant.xml with a larger floor, collision switches and a target body.

    bodies_before_target: MJCF `<body>` strings inserted before the target (ball, block);
    world_geoms: static `<geom>` strings (maze walls). The target is always the last body."""
    root = ET.parse(brax_asset("ant.xml")).getroot()
    worldbody = root.find("worldbody")
    init = [*ANT_INIT_QPOS[:2], torso_z, *ANT_INIT_QPOS[3:], *extra_init_qpos, 0, 0]
    root.find("custom/numeric[@name='init_qpos']").set("data", " ".join(str(v) for v in init))
    worldbody.find("geom[@name='floor']").set("size", f"{floor_size} {floor_size} 40")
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
    for element in [*world_geoms, *bodies_before_target, _target_body(0.01, 0.9, target_range)]:
        worldbody.append(ET.fromstring(element))
    return ET.tostring(root, encoding="unicode")


def _ball_body() -> str:
    """The ball of ant_ball: two r=0.5 spheres (one massive but non-colliding, density 1; one
    colliding, density 0.1: 0.57596 kg in all) on x/y slides at a fixed height of 0.5, so it
    slides like a puck; the slides keep the default armature 1."""
    slide = '<joint name="obj_slide{a}" type="slide" axis="{v}" range="-100 100" damping="0"/>'
    return ('<body name="object" pos="0 0 0.5">'
            + slide.format(a="x", v="1 0 0") + slide.format(a="y", v="0 1 0")
            + '<geom name="object_mass" type="sphere" size="0.5" density="1" contype="0" '
              'conaffinity="0" rgba="0 0 0 0"/>'
              '<geom name="object_geom" type="sphere" size="0.5" density="0.1" contype="1" '
              'conaffinity="0" rgba="1 1 1 1"/>'
              '</body>')


ANT_PUSH_WALLS = (  # (centre, half-size) of the seven static walls around the block
    ((-4, 20, 2), (8, 8, 2)), ((8, 24, 2), (4, 4, 2)), ((20, 20, 2), (8, 8, 2)),
    ((-8, 4, 2), (4, 8, 2)), ((24, 8, 2), (4, 4, 2)), ((20, -4, 2), (8, 8, 2)),
    ((0, -8, 2), (12, 4, 2)))


def ant_push_xml() -> str:
    """The ant among seven walls, a light block (0.2 g, on x/y/z slides) in front of the goal."""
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
    return ant_xml(default_density=40.0, default_solimp="0.995 0.995 0.01", torso_contype=1,
                   world_geoms=walls, bodies_before_target=[movable], extra_init_qpos=[0, 0, 0],
                   torso_z=0.75)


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
    for a in ("x", "y"):  # no ctrlrange: the force is the action times the gear, unclipped
        act.append(ET.fromstring(f'<motor name="move_{a}" joint="obj_slide{a}" gear="5" '
                                 f'ctrllimited="false"/>'))
    return ET.tostring(root, encoding="unicode")


class AntBase(PhysicsGoalEnv):
    """What the ant tasks share: physics, reset noise, the health rule, the ant's observation."""

    physics = ANT_PHYSICS
    energy = "norm"
    default_backend = "spring"
    goal_reach_thresh = 0.5
    success_easy_thresh = 2.0
    healthy_z_range = (0.2, 1.0)
    tracked = (-1,)  # the links whose xy follows the ant's qpos and qvel: ball or block, target

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:15], ps.qd[:14], *(ps.x.pos[i, :2] for i in self.tracked)])

    def _reset_with(self, q, qd, tail):
        """The physics state with the trailing DoFs (ball, goal) placed at `tail`, at rest."""
        n = tail.shape[0]
        return self.pipeline_init(q.at[-n:].set(tail), qd.at[-n:].set(0.0))


class Ant(AntBase):
    """`ant`: walk the torso to a goal 10 m away.

    Observation (31): [0:15] ant qpos (torso xyz, torso quaternion wxyz, 8 joint angles),
    [15:29] ant qvel (torso linear velocity in the world frame, angular velocity in the body
    frame, 8 joint velocities), [29:31] goal xy.
    Goal: torso xy (obs[0:2]), drawn on the circle of radius 10 around the start (the origin).
    Success: ||torso xy - goal|| < 0.5 (easy: 2). Episode: 1000 steps, ended early when the
    torso's height leaves [0.2, 1.0]."""

    name = "ant"
    state_dim = 29
    goal_indices = (0, 1)
    goal_distance_radius = 10.0

    def __init__(self, backend: str = "mjx"):
        super().__init__(ant_xml(), backend)

    def _reset_physics(self, rng):
        k_init, k_goal = jax.random.split(rng)
        q, qd = self._noisy_init(k_init)
        return self._reset_with(q, qd, _circle(k_goal, self.goal_distance_radius))


class AntRandomStart(Ant):
    """`ant_random_start`: as `ant`, with the goal on the circle of radius 10 around the origin
    and the start on the circle of radius 10 around the goal. Observation (31), goal, success
    and episode as `ant`."""

    name = "ant_random_start"

    def _reset_physics(self, rng):
        k_init, k_goal, k_start = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        goal = _circle(k_goal, self.goal_distance_radius)
        start = goal + _circle(k_start, self.goal_distance_radius)
        return self._reset_with(q.at[:2].set(start), qd, goal)


class AntBall(AntBase):
    """`ant_ball` (ant soccer): push the ball onto a goal 5 m away.

    Observation (33): [0:29] as `ant`, [29:31] ball xy, [31:33] goal xy.
    Goal: ball xy (obs[29:31]), drawn on the circle of radius 5; the ball starts on the unit
    circle around 0.2 * goal. Success: ||ball - goal|| < 0.5 (easy: 2). Episode: 1000 steps,
    ended early when the torso's height leaves [0.2, 1.0]."""

    name = "ant_ball"
    state_dim = 31
    goal_indices = (29, 30)  # ball xy
    tracked = (-2, -1)
    goal_radius = 5.0

    def __init__(self, backend: str = "mjx", world_geoms: Sequence[str] = (), culled_walls: Maze | None = None):
        xml = ant_xml(target_range=100.0, collide_torso=True, bodies_before_target=[_ball_body()],
                      extra_init_qpos=[0, 0], world_geoms=world_geoms)
        super().__init__(xml, backend, culled_walls)

    def _draw_ball_goal(self, rng) -> Tuple[jax.Array, jax.Array]:
        k_goal, k_ball = jax.random.split(rng)
        goal = _circle(k_goal, self.goal_radius)
        return 0.2 * goal + _circle(k_ball, 1.0), goal

    def _place_start(self, rng, q):
        return q

    def _reset_physics(self, rng):
        k_init, k_start, k_draw = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        q = self._place_start(k_start, q)
        ball, goal = self._draw_ball_goal(k_draw)
        return self._reset_with(q, qd, jnp.concatenate([ball, goal]))


class AntMaze(AntBase):
    """`ant_u_maze`, `ant_big_maze`, `ant_hardest_maze`: walk to a goal cell of a maze of 4 m
    blocks (2 m tall; `MAZE_LAYOUTS`).

    Observation (31): as `ant`. Goal: torso xy (obs[0:2]); the start is the maze's R cell and
    the goal the centre of a G cell, both drawn uniformly. Success: ||torso xy - goal|| < 0.5
    (easy: 2). Episode: 1000 steps, ended early when the torso's height leaves [0.2, 1.0]."""

    state_dim = 29
    goal_indices = (0, 1)
    maze_scale = 4.0
    prefix, suffix = "ant", ""

    def __init__(self, layout: str = "u_maze", backend: str = "mjx", broadphase: bool = True):
        self.maze = Maze(_layout(MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"{self.prefix}_{layout}{self.suffix}"
        super().__init__(self._xml(), backend, self.maze if broadphase else None)

    def _xml(self) -> str:
        return ant_xml(floor_size=300.0, target_range=100.0, collide_torso=True, collide_aux=True,
                       world_geoms=self.maze.wall_geoms())

    def _reset_physics(self, rng):
        k_init, k_start, k_goal = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        q = q.at[:2].set(_pick(k_start, self.maze.starts))  # the cell's centre, no offset
        return self._reset_with(q, qd, _pick(k_goal, self.maze.goals))


class SimpleMaze(AntMaze):
    """`simple_u_maze`, `simple_big_maze`, `simple_hardest_maze`: steer a ball (r = 0.25, on
    x/y slides, force = 5 * action, unclipped) to a goal cell of the ant's mazes.

    Observation (6): [0:2] ball xy, [2:4] ball velocity, [4:6] goal xy. Goal: ball xy
    (obs[0:2]); start and goal cells as `ant_u_maze`. Success: ||ball - goal|| < 0.5 (easy: 2).
    Episode: 1000 steps. It shares the ant's physics, reset noise and health rule (the ball
    rolls at height 0.75, inside [0.2, 1.0], so it never ends an episode)."""

    state_dim = 4
    prefix = "simple"

    def _xml(self) -> str:
        return simple_maze_xml(self.maze.wall_geoms())

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:2], ps.qd[:2], ps.x.pos[-1, :2]])


class AntBallMaze(AntBall):
    """`ant_ball_u_maze`, `ant_ball_big_maze`: push the ball from a ball cell (B) to a goal
    cell (G) of a maze of 4 m blocks (`ANT_BALL_MAZE_LAYOUTS`).

    Observation (33): as `ant_ball`. Goal: ball xy (obs[29:31]); the ant starts at R, ball and
    goal cells are drawn with independent keys. Success: ||ball - goal|| < 0.5 (easy: 2).
    Episode: 1000 steps, ended early when the torso's height leaves [0.2, 1.0]."""

    maze_scale = 4.0

    def __init__(self, layout: str = "big_maze", backend: str = "mjx", broadphase: bool = True):
        self.maze = Maze(_layout(ANT_BALL_MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"ant_ball_{layout}"
        super().__init__(backend, world_geoms=self.maze.wall_geoms(), culled_walls=self.maze if broadphase else None)

    def _draw_ball_goal(self, rng):
        k_goal, k_ball = jax.random.split(rng)
        return _pick(k_ball, self.maze.balls), _pick(k_goal, self.maze.goals)

    def _place_start(self, rng, q):
        return q.at[:2].set(_pick(rng, self.maze.starts))


class AntPush(AntBase):
    """`ant_push`: push a light block aside to reach the goal behind it (MJX only: the 0.2 g
    block is unstable on brax's other pipelines).

    Observation (33): [0:29] as `ant` (the torso starts at height 0.75), [29:31] block xy,
    [31:33] goal xy. Goal: torso xy (obs[0:2]), at (16, 8) or (8, 16) plus U(0, 2)^2. Success:
    ||torso xy - goal|| < 0.5 (easy: 2). Episode: 1000 steps, ended early when the torso's
    height leaves [0.2, 1.0]."""

    name = "ant_push"
    state_dim = 31
    goal_indices = (0, 1)  # torso xy
    tracked = (-2, -1)
    physics = ANT_PUSH_PHYSICS
    default_backend = "mjx"

    def __init__(self, backend: str = "mjx"):
        super().__init__(ant_push_xml(), backend)

    def _reset_physics(self, rng):
        k_init, k_perm, k_off = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        qd = qd.at[-5:].set(0.0)  # block (x, y, z) and target start at rest
        goal = jax.random.permutation(k_perm, jnp.array([16.0, 8.0]))
        goal = goal + jax.random.uniform(k_off, (2,), minval=0.0, maxval=2.0)
        q = q.at[-2:].set(goal)
        return self.pipeline_init(q, qd)


# ---------------------------------------------------------------------------------------
# Goals that are not states: the ant (or a point mass) walks into a region (a disc, a maze
# room); a goal is the region's code, and the goal map sends a state to the code of the region
# holding the torso.
# ---------------------------------------------------------------------------------------
class RegionGoals(GoalEnv):
    """Goals that are regions of the plane, read at the state's xy (`goal_indices`), each named
    by its row of `codes` (K regions x goal_dim: one-hot, or any table of distinct unit vectors).

    Goal map: the code of the region holding xy, or the zero vector where no region holds it.
    The zero vector rather than a (K+1)-th class: goal_dim stays K, the commanded goals stay the
    K codes, and "in no region" is orthogonal to every code and names no region, so nothing
    succeeds on a zero goal and a zero achieved goal reaches no goal. A vector v names the
    region argmax_k codes_k . v (its nearest code, the codes being unit vectors) when
    |v|^2 > 1/2, and none otherwise (`region_of`).
    Success: the region the achieved goal names is the one the commanded goal names (a state
    outside every region never succeeds). `goal_distance`: the distance from xy to the
    commanded region, 0 inside it (or on its rim), inf when the goal names no region.
    The commanded region is held by the target body: reset puts it at the region's anchor (a
    point inside the region), `with_goal` at the anchor of the region a goal names, or at
    `nowhere` (inside no region) for the zero goal; `_commanded_goal` reads it back."""

    codes: np.ndarray  # (K, goal_dim)
    anchors: np.ndarray  # (K, 2): where the target sits for each region, inside it
    nowhere: Tuple[float, float]  # where the target sits for the zero goal, inside no region
    goal_reach_thresh = 0.0  # no distance threshold: success is the region rule (success)

    @property
    def goal_dim(self) -> int:
        return self.codes.shape[1]

    @property
    def num_regions(self) -> int:
        return self.codes.shape[0]

    @abc.abstractmethod
    def region_mask(self, xy: jax.Array) -> jax.Array:
        """(..., K) bool: which region holds xy (at most one)."""

    @abc.abstractmethod
    def region_distance(self, xy: jax.Array) -> jax.Array:
        """(..., K): the distance from xy to each region, 0 inside."""

    def region_code(self, xy: jax.Array) -> jax.Array:
        """The code of the region holding xy, the zero vector where none does."""
        return self.region_mask(xy).astype(jnp.float32) @ jnp.asarray(self.codes)

    def region_of(self, g: jax.Array) -> jax.Array:
        """The region a goal-space vector names (int, -1 for none): its nearest code when
        |g|^2 > 1/2."""
        k = jnp.argmax(g @ jnp.asarray(self.codes).T, axis=-1)
        return jnp.where(jnp.sum(g**2, axis=-1) > 0.5, k, -1)

    def achieved_goal(self, obs):
        return self.region_code(obs[..., jnp.asarray(self.goal_indices)])

    def success(self, obs, dist=None):
        """Inside the commanded region, through the goal map (`dist` is not read)."""
        k_goal = self.region_of(obs[..., self.state_dim:])
        k_achieved = self.region_of(self.achieved_goal(obs))
        return ((k_goal >= 0) & (k_achieved == k_goal)).astype(jnp.float32)

    def goal_distance(self, obs):
        k = self.region_of(obs[..., self.state_dim:])
        d = self.region_distance(obs[..., jnp.asarray(self.goal_indices)])
        d_k = jnp.take_along_axis(d, jnp.maximum(k, 0)[..., None], axis=-1)[..., 0]
        return jnp.where(k >= 0, d_k, jnp.inf)

    def _draw_target(self, rng: jax.Array) -> jax.Array:
        """The anchor of a region drawn uniformly: the target's xy at reset."""
        return jnp.asarray(self.anchors)[jax.random.randint(rng, (), 0, self.num_regions)]

    def _target(self, ps) -> jax.Array:
        """The target's xy: a body on two slide joints (the ant tasks)."""
        return ps.q[self.goal_qpos]

    def _with_target(self, ps, xy):
        return self.pipeline_init(ps.q.at[self.goal_qpos].set(xy), ps.qd)

    def _commanded_goal(self, ps) -> jax.Array:
        return self.region_code(self._target(ps))

    def with_goal(self, state, goal):
        k = self.region_of(goal)
        target = jnp.where(k >= 0, jnp.asarray(self.anchors)[jnp.maximum(k, 0)], jnp.asarray(self.nowhere))
        return self._state(self._with_target(state.pipeline_state, target))


def ring(radius: float, k: int = 8) -> np.ndarray:
    """(k, 2) float32: k points evenly spaced on a circle about the origin, the first on +x."""
    angle = 2 * np.pi * np.arange(k) / k
    return (radius * np.stack([np.cos(angle), np.sin(angle)], -1)).astype(np.float32)


class DiscRegions(RegionGoals):
    """K = 8 regions that are discs of radius `region_radius` centred on the circle of radius
    `ring_radius` about the origin (`ring`), the targets at their centres; one-hot codes unless a
    task names others; the zero goal's target at the origin, inside no disc."""

    ring_radius: float
    region_radius: float
    codes = np.eye(8, dtype=np.float32)
    nowhere = (0.0, 0.0)

    @property
    def anchors(self) -> np.ndarray:
        return ring(self.ring_radius, len(self.codes))

    def region_mask(self, xy):
        return jnp.linalg.norm(xy[..., None, :] - jnp.asarray(self.anchors), axis=-1) < self.region_radius

    def region_distance(self, xy):
        d = jnp.linalg.norm(xy[..., None, :] - jnp.asarray(self.anchors), axis=-1)
        return jnp.maximum(d - self.region_radius, 0.0)


# Eight unit vectors of R^8 drawn once (np.random.default_rng(0).normal, each row normalised)
# and written out, so that no library version can change a trained model's goals; the largest
# cosine between two of them is 0.81
REGION_EMBED_CODES = np.array([
    (+0.067501, -0.070923, +0.343823, +0.056318, -0.287584, +0.194129, +0.700077, +0.508458),
    (-0.222220, -0.399585, -0.196813, +0.013050, -0.734181, -0.069088, -0.393424, -0.231230),
    (-0.268714, -0.156165, +0.203232, +0.514715, -0.063461, +0.674657, -0.328423, +0.173549),
    (+0.479610, +0.049907, -0.394689, -0.489301, -0.242985, +0.116891, -0.535959, -0.111042),
    (-0.081902, +0.278200, +0.110416, +0.182797, -0.336316, -0.066671, +0.403261, +0.768191),
    (-0.357033, +0.429303, +0.381650, +0.221556, +0.074992, -0.089019, +0.413451, +0.555871),
    (+0.606982, +0.443067, +0.120404, -0.407090, -0.001501, +0.221171, -0.434057, +0.133119),
    (+0.158671, +0.256923, -0.437081, -0.244247, -0.161097, -0.431797, +0.642035, -0.183050),
])
REGION_EMBED_CODES = (REGION_EMBED_CODES / np.linalg.norm(REGION_EMBED_CODES, axis=1, keepdims=True)).astype(np.float32)


class AntRegion(DiscRegions, Ant):
    """`ant_region`: walk the torso into one of 8 discs 10 m away; the goal names a disc, it is
    not a point of the state.

    Observation (37): [0:29] as `ant`, [29:37] goal: the commanded disc, one-hot.
    Regions: K = 8 discs of radius 2 centred at 10 (cos 2 pi k / 8, sin 2 pi k / 8), k = 0..7,
    around the start (the origin); the commanded disc is drawn uniformly at reset, the target
    marker sits at its centre. Radius 2 is the ant tasks' "easy" success radius (JaxGCRL's); it
    leaves 3.65 m between neighbouring discs (centres 7.65 m apart), so no point is in two, and
    the start 8 m from every rim. Goal map: the one-hot of the disc holding the torso xy
    (obs[0:2]), the zero vector outside every disc (RegionGoals says why zero).
    Success: ||torso xy - centre of the commanded disc|| < 2. dist: max(||torso xy - centre|| -
    2, 0) (easy: dist < 2). Episode: 1000 steps, ended early when the torso's height leaves
    [0.2, 1.0]."""

    name = "ant_region"
    ring_radius, region_radius = 10.0, 2.0  # nowhere, the origin, is the start: 8 m from every disc

    def _reset_physics(self, rng):
        k_init, k_goal = jax.random.split(rng)
        q, qd = self._noisy_init(k_init)
        return self._reset_with(q, qd, self._draw_target(k_goal))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:15], ps.qd[:14], self._commanded_goal(ps)])


class AntRegionEmbed(AntRegion):
    """`ant_region_embed`: `ant_region` with each disc named by a fixed random unit vector of
    R^8 (`REGION_EMBED_CODES`) instead of its one-hot: nothing in the trainer depends on a
    goal being a coordinate or a one-hot.

    Observation (37): [0:29] as `ant`, [29:37] goal: the commanded disc's code. Regions, start,
    episode as `ant_region`. Goal map: the code of the disc holding the torso xy, the zero
    vector outside every disc. Success: the torso inside the commanded disc (the disc whose code
    is nearest the goal). dist as `ant_region`."""

    name = "ant_region_embed"
    codes = REGION_EMBED_CODES


class PointMassRegion(DiscRegions, PointMass):
    """`point_mass_region`: `ant_region` in miniature, for experiments a CPU can afford: steer the
    point into one of 8 discs; the goal names a disc.

    Observation (12): [0:2] position, [2:4] velocity, [4:12] goal: the commanded disc, one-hot.
    Dynamics: `point_mass`'s, in an arena of |x|, |y| <= 4. Start: uniform in [-0.5, 0.5]^2, at
    rest. Regions: K = 8 discs of radius 0.75 centred at 3 (cos 2 pi k / 8, sin 2 pi k / 8), 0.8
    apart at their nearest, the start at least 1.5 from every rim; the commanded disc is drawn
    uniformly at reset. Uniform random actions (the first policy's) put 36% of episodes in some
    disc at some step and 7% of their steps (20,000 simulated episodes; the tests check it on
    this env), so most hindsight goals are "none" at first, as on ant_region, but not all.
    Goal map: the one-hot of the disc holding the position, zero outside every disc. Success:
    ||position - centre of the commanded disc|| < 0.75; dist: max(||position - centre|| - 0.75, 0)
    (easy: dist < 0.3). Episode: 50 steps."""

    name = "point_mass_region"
    bound = 4.0
    ring_radius, region_radius = 3.0, 0.75  # nowhere, the origin, is the middle of the start square

    def _reset_physics(self, rng):
        k_pos, k_goal = jax.random.split(rng)
        pos = jax.random.uniform(k_pos, (2,), minval=-0.5, maxval=0.5)
        return {"pos": pos, "vel": jnp.zeros(2), "goal": self._draw_target(k_goal)}

    def _target(self, ps):
        return ps["goal"]

    def _with_target(self, ps, xy):
        return {**ps, "goal": xy}

    def _obs(self, ps):
        return jnp.concatenate([ps["pos"], ps["vel"], self._commanded_goal(ps)])


class PointMassRegionFar(PointMassRegion):
    """`point_mass_region_far`: `point_mass_region` with discs that chance almost never reaches.

    As `point_mass_region`, but an arena of |x|, |y| <= 5 and discs of radius 0.5 centred at 4
    (cos 2 pi k / 8, sin 2 pi k / 8), 2.06 apart at their nearest, the start at least 2.8 from
    every rim: uniform random actions put 4% of episodes in some disc at some step and 0.5% of
    their steps (the same simulation), so nearly every hindsight goal is "none". Success:
    ||position - centre|| < 0.5."""

    name = "point_mass_region_far"
    bound = 5.0
    ring_radius, region_radius = 4.0, 0.5


class MazeRooms:
    """A `MAZE_ROOMS` layout at scale s: each free cell's room (-1: none), rooms numbered in
    the order of their letters. A cell (i, j) holds the points with round(x / s) = i and
    round(y / s) = j (halves rounded up), so the cells tile the plane and no point is in two."""

    def __init__(self, layout: str, maze: Maze):
        rows = [r.split() for r in layout.strip().splitlines()]
        letters = sorted({c for r in rows for c in r} - {"#", "."})
        self.scale = maze.scale
        self.grid = np.array([[letters.index(c) if c in letters else -1 for c in r] for r in rows], np.int32)
        walls = np.array([[i * maze.scale, j * maze.scale] for i, r in enumerate(rows)
                          for j, c in enumerate(r) if c == "#"], np.float32)
        if walls.shape != maze.walls.shape or not np.array_equal(walls, maze.walls):
            raise ValueError("a MAZE_ROOMS layout must have its maze's walls")
        cells = [(i, j) for i in range(self.grid.shape[0]) for j in range(self.grid.shape[1]) if self.grid[i, j] >= 0]
        self.cell_xy = np.array(cells, np.float32) * maze.scale  # every room cell's centre
        self.cell_room = np.array([self.grid[i, j] for i, j in cells], np.int32)
        self.num_rooms = len(letters)
        # each room's first cell in row-major order: its target position
        self.anchors = np.stack([self.cell_xy[np.argmax(self.cell_room == k)] for k in range(self.num_rooms)])


class AntMazeRoom(RegionGoals, AntMaze):
    """`ant_u_maze_room`: walk the torso into a room of `ant_u_maze` (`MAZE_ROOMS`); the goal
    names a room, it is not a point of the state.

    Observation (32): [0:29] as `ant`, [29:32] goal: the commanded room, one-hot (3 rooms:
    a, the rest of the top corridor after the start cell; b, the bend; c, the far end of the
    bottom corridor; two 4 m cells each). The start cell is in no room; the ant starts there as
    in `ant_u_maze`, and the commanded room is drawn uniformly at reset (the target marker sits
    at the centre of its first cell). Goal map: the one-hot of the room whose cell holds the
    torso xy (obs[0:2]), the zero vector elsewhere (the start cell, the walls, outside the
    maze). Success: the torso in a cell of the commanded room. dist: the straight-line distance
    from the torso to the nearest cell of that room (through walls), 0 inside (easy: dist < 2).
    Episode: 1000 steps, ended early when the torso's height leaves [0.2, 1.0]."""

    suffix = "_room"
    nowhere = (0.0, 0.0)  # the centre of the corner wall cell (0, 0)

    def __init__(self, layout: str = "u_maze", backend: str = "mjx", broadphase: bool = True):
        super().__init__(layout, backend, broadphase)
        self.rooms = MazeRooms(_layout(MAZE_ROOMS, layout), self.maze)
        self.codes = np.eye(self.rooms.num_rooms, dtype=np.float32)
        self.anchors = self.rooms.anchors

    def region_mask(self, xy):
        cell = jnp.floor(xy / self.rooms.scale + 0.5).astype(jnp.int32)  # round, halves up
        rows, cols = self.rooms.grid.shape
        inside = (cell[..., 0] >= 0) & (cell[..., 0] < rows) & (cell[..., 1] >= 0) & (cell[..., 1] < cols)
        room = jnp.asarray(self.rooms.grid)[jnp.clip(cell[..., 0], 0, rows - 1), jnp.clip(cell[..., 1], 0, cols - 1)]
        room = jnp.where(inside, room, -1)
        return room[..., None] == jnp.arange(self.num_regions)

    def region_distance(self, xy):
        # to each room cell (a square of side s), then the nearest cell of each room
        gap = jnp.maximum(jnp.abs(xy[..., None, :] - jnp.asarray(self.rooms.cell_xy)) - self.rooms.scale / 2, 0.0)
        d = jnp.linalg.norm(gap, axis=-1)  # (..., cells)
        member = jnp.asarray(self.rooms.cell_room)[None, :] == jnp.arange(self.num_regions)[:, None]  # (K, cells)
        return jnp.min(jnp.where(member, d[..., None, :], jnp.inf), axis=-1)

    def _reset_physics(self, rng):
        k_init, k_start, k_goal = jax.random.split(rng, 3)
        q, qd = self._noisy_init(k_init)
        q = q.at[:2].set(_pick(k_start, self.maze.starts))  # the cell's centre, as ant_u_maze
        return self._reset_with(q, qd, self._draw_target(k_goal))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:15], ps.qd[:14], self._commanded_goal(ps)])


# ---------------------------------------------------------------------------------------
# The humanoid: brax's humanoid (17 actuated joints, actions (17) in [-1, 1]) and a target.
# ---------------------------------------------------------------------------------------
HUMANOID_SPRING_GEAR = (350.0,) * 11 + (100.0,) * 6
HUMANOID_PHYSICS = {
    "mjx": Physics(0.003, 5, mjx_fast_opt(1, 4)),
    "spring": Physics(0.0015, 10, gear=HUMANOID_SPRING_GEAR),
    "positional": Physics(0.0015, 10, gear=HUMANOID_SPRING_GEAR),
    "generalized": Physics(0.003, 5),
}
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


def _skew(v):
    return jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class Humanoid(PhysicsGoalEnv):
    """`humanoid`: bring the torso within 0.5 m (3-D) of (gx, gy, 1.25), 1-5 m away.

    Observation (271): [0:26] qpos (24 of the body, then the target's 2 slides), [26:51] qvel
    (23 + 2), [51:171] per link (12, the target's last) its inertia about the total CoM in the
    world frame (9) and its mass, [171:243] per link its mass-weighted CoM velocity (3) and
    angular velocity (3), [243:268] joint forces of the actuators clip(ctrl) * gear (25),
    [268:271] goal (gx, gy, 1.25). The state part holds the target too (its slides and link).
    Goal: torso xyz (obs[0:3]); gx, gy at an angle drawn uniformly and a radius drawn uniformly
    in [1, 5] (so near goals are denser); the body starts standing, at rest. Success: ||torso -
    goal|| < 0.5 (easy: 2). Episode: 1000 steps, ended early when the torso's height leaves
    [1, 2]. Actions in [-1, 1] are rescaled to the actuators' ctrlrange."""

    name = "humanoid"
    state_dim = 268
    goal_indices = (0, 1, 2)  # torso xyz
    goal_reach_thresh = 0.5
    success_easy_thresh = 2.0
    energy = "norm"
    default_backend = "spring"
    physics = HUMANOID_PHYSICS
    healthy_z_range = (1.0, 2.0)
    goal_radius = (1.0, 5.0)

    def __init__(self, backend: str = "mjx", xml: str | None = None, culled_walls: Maze | None = None):
        super().__init__(xml or humanoid_xml(), backend, culled_walls)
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

    # --- reset / observation ------------------------------------------------------------------
    def _draw_goal(self, rng):
        k_r, k_theta = jax.random.split(rng)
        r = jax.random.uniform(k_r, (), minval=self.goal_radius[0], maxval=self.goal_radius[1])
        return _circle(k_theta, r)

    def _place_start(self, rng, q):
        return q

    def _reset_physics(self, rng):
        k_start, k_goal = jax.random.split(rng)
        q = self.sys.init_q  # no reset noise: the humanoid starts standing, at rest
        q = self._place_start(k_start, q).at[-2:].set(self._draw_goal(k_goal))
        return self.pipeline_init(q, jnp.zeros(self.sys.qd_size()))

    def with_goal(self, state, goal):
        """The target moves in xy only; its height stays at HUMANOID_TARGET_Z."""
        ps = state.pipeline_state
        return self._state(self.pipeline_init(ps.q.at[-2:].set(goal[:2]), ps.qd))

    def _link_inertia(self):
        """The links' inertia and mass as the pipeline simulates them: brax's spring and
        positional pipelines scale both by `spring_inertia_scale` / `spring_mass_scale`."""
        inertia = self.sys.link.inertia
        if self.backend in ("spring", "positional"):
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


class HumanoidMaze(Humanoid):
    """`humanoid_u_maze`, `humanoid_big_maze`, `humanoid_hardest_maze`: the humanoid in the
    ant's layouts at half the scale (2 m blocks, 1 m tall).

    Observation (271): as `humanoid`. Goal: torso xyz (obs[0:3]), (gx, gy) the centre of a G
    cell drawn uniformly, at height 1.25; the body starts standing at R. Success: ||torso -
    goal|| < 0.5 (easy: 2). Episode: 1000 steps, ended early when the torso's height leaves
    [1, 2]."""

    maze_scale = 2.0

    def __init__(self, layout: str = "u_maze", backend: str = "mjx", broadphase: bool = True):
        self.maze = Maze(_layout(MAZE_LAYOUTS, layout), self.maze_scale)
        self.name = f"humanoid_{layout}"
        xml = humanoid_xml(floor_size=100.0, target_range=100.0,
                           world_geoms=self.maze.wall_geoms())
        super().__init__(backend, xml=xml, culled_walls=self.maze if broadphase else None)

    def _draw_goal(self, rng):
        return _pick(rng, self.maze.goals)

    def _place_start(self, rng, q):
        return q.at[:2].set(_pick(rng, self.maze.starts))


# ---------------------------------------------------------------------------------------
# The half cheetah: brax's half_cheetah (6 actuated joints, actions (6) in [-1, 1]).
# ---------------------------------------------------------------------------------------
# The MJCF's timestep 0.01 and solver (Newton, 4 iterations), with its line search cut from
# MuJoCo's default 50 steps to 8: under vmap every solver iteration runs all of them, converged
# or not (the 42 cut were 74% of the step's kernels), while in the cheetah states seen the steps
# past the 3rd change nothing, so the trajectories are JaxGCRL's to float32 rounding (16 envs x
# 1000 steps of full-force strokes: bit for bit, or one 1-ulp difference late in the episode).
CHEETAH_PHYSICS = {"mjx": Physics(None, 5, {"opt.ls_iterations": 8})}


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
    """`cheetah`: run the torso to x = 5 (MJX only).

    Observation (19): [0:9] qpos (rootx, rootz, rooty, 6 joint angles), [9:18] qvel, [18] goal
    x. Goal: rootx (obs[0]), fixed at 5 on every reset. Success: |rootx - 5| < 0.5 (easy: 2).
    Episode: 1000 steps."""

    name = "cheetah"
    state_dim = 18
    goal_indices = (0,)  # rootx
    goal_reach_thresh = 0.5
    success_easy_thresh = 2.0
    energy = "norm"
    physics = CHEETAH_PHYSICS
    goal_x = 5.0
    goal_qpos = slice(-1, None)  # the target has one slide (x)
    goal_varies = False

    def __init__(self, backend: str = "mjx"):
        super().__init__(cheetah_xml(), backend)

    def _reset_physics(self, rng):
        q, qd = self._noisy_init(rng)
        return self.pipeline_init(q.at[-1].set(self.goal_x), qd.at[-1].set(0.0))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:9], ps.qd[:9], ps.x.pos[-1, :1]])


# ---------------------------------------------------------------------------------------
# Reacher: brax's reacher.xml, a 2-link planar arm (actions (2) in [-1, 1]), no contacts.
# ---------------------------------------------------------------------------------------
REACHER_PHYSICS = {
    "mjx": Physics(0.01, 2),
    "generalized": Physics(0.01, 2),
    "spring": Physics(0.005, 4, gear=25.0),
    "positional": Physics(0.005, 4, gear=25.0),
}


class Reacher(PhysicsGoalEnv):
    """`reacher`: bring the fingertip to a target within radius 0.2 of the arm's base.

    Observation (13): [0:2] cos and [2:4] sin of the two joint angles, [4:7] fingertip xyz,
    [7:10] fingertip velocity, [10:13] target xyz. Goal: fingertip xyz (obs[4:7]); the target's
    xy is drawn at a uniform angle and a radius uniform in [0, 0.2]. Success: ||tip - target||
    < 0.05 (easy: 0.1). Episode: 1000 steps."""

    name = "reacher"
    state_dim = 10
    goal_indices = (4, 5, 6)  # tip xyz
    goal_reach_thresh = 0.05
    success_easy_thresh = 0.1
    energy = "norm"
    default_backend = "generalized"
    physics = REACHER_PHYSICS
    tip_offset = (0.11, 0.0, 0.0)  # fingertip (fused into body1) in body1's frame

    def __init__(self, backend: str = "mjx"):
        with open(brax_asset("reacher.xml")) as f:
            super().__init__(f.read(), backend)

    def _reset_physics(self, rng):
        k_q, k_qd, k_r, k_th = jax.random.split(rng, 4)
        q = self.sys.init_q + jax.random.uniform(k_q, (self.sys.q_size(),), minval=-0.1, maxval=0.1)
        qd = jax.random.uniform(k_qd, (self.sys.qd_size(),), minval=-0.005, maxval=0.005)
        r = jax.random.uniform(k_r, (), minval=0.0, maxval=0.2)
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
        # the tip's velocity treats the offset as if body1's frame were the world's (unrotated)
        tip_vel = ps.xd.vel[1] + jnp.cross(ps.xd.ang[1], off)
        return jnp.concatenate([jnp.cos(theta), jnp.sin(theta), tip, tip_vel, ps.x.pos[2]])


# ---------------------------------------------------------------------------------------
# The pusher family: brax's 7-DoF "arm3d" pusher.xml (actions (7) in [-1, 1]), no gravity.
# ---------------------------------------------------------------------------------------
PUSHER_PHYSICS = {
    "mjx": Physics(0.01, 5),
    "generalized": Physics(0.01, 5),
    "spring": Physics(0.001, 50, gear=20.0),
    "positional": Physics(0.001, 50, gear=20.0),
}
PUSHER_OBJECT_Z, PUSHER_GOAL_Z = -0.275, -0.323
# Start ranges (lo, hi) of the object's and the goal's (x, y); the easy goal's x is shifted
# by -0.25 after it is drawn, so it lies beyond the object, in front of the arm.
PUSHER_LEVELS = {
    "easy": {"object": ((-0.3, -1e-6), (-0.2, 0.2)), "goal": ((-0.3, -1e-6), (-0.2, 0.2)),
             "goal_x_shift": 0.25},
    "hard": {"object": ((-0.3, -1e-6), (-0.2, 0.2)), "goal": ((-0.65, 0.35), (-0.55, 0.45)),
             "goal_x_shift": 0.0},
}


def pusher_xml(n_objects: int = 1) -> str:
    """brax's pusher.xml; with n_objects=2: object1, goal1, object2, goal2, each body at
    (0, 0, z) with a y-slide then an x-slide (q = world y, world x)."""
    root = ET.parse(brax_asset("pusher.xml")).getroot()
    worldbody = root.find("worldbody")
    # a z slide on the (massless, non-colliding, gravity-free) goal, so `with_goal` can place it
    # anywhere; it stays at 0 in every reset and step.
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
    """What the pusher tasks share: physics, arm velocity noise at reset, CoM readings, the
    rule that keeps an object at least 0.17 from its goal at reset.

    The "tip" is the wrist-flex link's CoM; the goal body sits 0.048 below the object, so the
    3-D success distance < 0.1 needs the object within about 0.088 of the goal in xy."""

    energy = "l2"
    default_backend = "generalized"
    physics = PUSHER_PHYSICS
    goal_reach_thresh = 0.1
    success_easy_thresh = 0.2
    n_objects = 1

    def __init__(self, backend: str = "mjx"):
        super().__init__(pusher_xml(self.n_objects), backend)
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
        """An object closer than 0.17 to its goal is moved out to 0.17, scaling c about 0."""
        norm = brax_math.safe_norm(c - g)
        return c * jnp.where(norm < 0.17, 0.17 / norm, 1.0)


def _uniform_xy(k_x, k_y, ranges) -> jax.Array:
    (x_lo, x_hi), (y_lo, y_hi) = ranges
    u = jax.random.uniform
    return jnp.array([u(k_x, (), minval=x_lo, maxval=x_hi), u(k_y, (), minval=y_lo, maxval=y_hi)])


class Pusher(PusherBase):
    """`pusher_easy`, `pusher_hard`: push the object's CoM to the goal (`PUSHER_LEVELS`).

    Observation (23): [0:7] arm joint angles, [7:10] tip xyz, [10:13] object CoM, [13:20] arm
    joint velocities, [20:23] goal CoM. Goal: object CoM (obs[10:13]). Success: ||object -
    goal|| < 0.1 after the step (easy: 0.2). Episode: 1000 steps."""

    state_dim = 20
    goal_indices = (10, 11, 12)  # object CoM xyz

    def __init__(self, kind: str = "easy", backend: str = "mjx"):
        if kind not in PUSHER_LEVELS:
            raise ValueError(f"pusher kind {kind!r}: one of {', '.join(PUSHER_LEVELS)}")
        self.kind = kind
        self.name = f"pusher_{kind}"
        super().__init__(backend)

    def _reset_physics(self, rng):
        k_c0, k_c1, k_g0, k_g1, k_qd = jax.random.split(rng, 5)
        level = PUSHER_LEVELS[self.kind]
        c = _uniform_xy(k_c0, k_c1, level["object"])
        g = _uniform_xy(k_g0, k_g1, level["goal"]).at[0].add(-level["goal_x_shift"])
        c = self._min_separation(c, g)
        q = self.sys.init_q.at[7:11].set(jnp.concatenate([c, g]))  # (y-slide, x-slide) each
        return self.pipeline_init(q, self._arm_qd_noise(k_qd))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:7], self._com(ps, self._tip), self._com(ps, self._objects[0]),
                                ps.qd[:7], self._com(ps, self._goals[0])])


class PusherReacher(PusherBase):
    """`pusher_reacher`: bring the tip (the wrist-flex CoM) to the goal; the object is parked
    away from it.

    Observation (20): [0:7] arm joint angles, [7:14] arm joint velocities, [14:17] tip xyz,
    [17:20] goal CoM. Goal: tip xyz (obs[14:17]), drawn as `pusher_easy`'s object. Success:
    ||tip - goal|| < 0.1 (easy: 0.2). Episode: 1000 steps."""

    name = "pusher_reacher"
    state_dim = 17
    goal_indices = (14, 15, 16)  # wrist-flex CoM xyz

    def _reset_physics(self, rng):
        k_g0, k_g1, k_qd = jax.random.split(rng, 3)
        g = _uniform_xy(k_g0, k_g1, PUSHER_LEVELS["easy"]["object"])
        c = self._min_separation(jnp.array([1.0, 1.0]), g)  # parked (the rule never fires here)
        q = self.sys.init_q.at[7:11].set(jnp.concatenate([c, g]))
        return self.pipeline_init(q, self._arm_qd_noise(k_qd))

    def _obs(self, ps):
        return jnp.concatenate([ps.q[:7], ps.qd[:7], self._com(ps, self._tip),
                                self._com(ps, self._goals[0])])


PUSHER2_RANGES = (  # object1, object2, goal1, goal2: (x, y) ranges of their starts
    ((-0.35, -0.05), (0.25, 0.45 - 1e-6)), ((-0.35, -0.05), (0.45 + 1e-6, 0.65)),
    ((-0.70, 0.30), (-0.15, 0.375 - 1e-6)), ((-0.70, 0.30), (0.375 + 1e-6, 0.9)))


class Pusher2(PusherBase):
    """`pusher2`: push two objects to two goals.

    Observation (29): [0:7] arm joint angles, [7:10] tip xyz, [10:13] object1 CoM, [13:16]
    object2 CoM, [16:23] arm joint velocities, [23:26] goal1 CoM, [26:29] goal2 CoM. Goal: both
    objects' CoMs (obs[10:16]). Success: both objects within 0.1 of their goals, i.e.
    `goal_distance` (the larger of the two distances) < 0.1 (easy: 0.2). Episode: 1000 steps."""

    name = "pusher2"
    state_dim = 23
    goal_indices = tuple(range(10, 16))  # object1 CoM, object2 CoM
    n_objects = 2

    def _reset_physics(self, rng):
        ks = jax.random.split(rng, 9)
        c1, c2, g1, g2 = (_uniform_xy(ks[2 * i], ks[2 * i + 1], r) for i, r in enumerate(PUSHER2_RANGES))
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
# The Franka Panda arm family: MJCF from primitive geoms, bodies in brax-fused order (cube,
# goal marker, link1..7 with the hand folded into link7, fingers), MJX only.
# ---------------------------------------------------------------------------------------
ARM_PHYSICS = {"mjx": Physics(0.002, 25, {"opt.iterations": 6, "opt.ls_iterations": 12})}
# The push tasks' line search cut from JaxGCRL's 12 steps to 6: under vmap every solver iteration
# runs all of them (456 of its 523 kernels at 12), while in the push states seen the steps past
# the 6th change nothing: rollouts under uniform, full-force and closed-loop pushing actions (up
# to 100 steps of 4 envs, the cube struck) give the same numbers bit for bit, as does JaxGCRL's own
# env (a bound of 3 does not), and an env step on an H200 takes 54 instead of 81 ms. Not for
# binpick, whose contacts with the bin's walls need more.
ARM_PUSH_PHYSICS = {"mjx": dataclasses.replace(ARM_PHYSICS["mjx"],
                                               opt={**ARM_PHYSICS["mjx"].opt, "opt.ls_iterations": 6})}
# Panda kinematics and inertials: (name, pos, quat, mass, com, fullinertia, range); range None
# leaves the joint unlimited, as the task's simulated model has it (README.md says why).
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
# next joint, in the link frame, for rendering.
PANDA_VISUAL = {
    "link1": ("0 0 -0.19 0 0 0", 0.06), "link2": ("0 0 0 0 -0.316 0", 0.06),
    "link3": ("0 0 0 0.0825 0 0", 0.055), "link4": ("0 0 0 -0.0825 0.384 0", 0.055),
    "link5": ("0 0 -0.22 0 0 0", 0.05), "link6": ("0 0 0 0.088 0 0", 0.045),
    "link7": ("0 0 0 0 0 0.107", 0.04),
}
# Actuators 1-7, position servos: (gain kp, bias kp, kv, force limit, ctrlrange). The gain and
# bias of 3-7 differ, so a joint settles short of its commanded angle.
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


def _panda_finger(side: str, pos: str, quat: str, joint: str, fingertip: bool) -> str:
    tip = ""
    if fingertip:  # panda_grasp.xml's: a classless z hinge held within +-1e-4, a 5 mm box of 1 g
        tip = (f'<body name="{side}_fingertip" pos="0 0.005 0.07">'
               f'<joint name="{side}_fingertip_joint" type="hinge" axis="0 0 1" range="-0.0001 0.0001" '
               f'armature="0" damping="0"/>'
               f'<geom name="{side}_fingertip_geom" type="box" size="0.005 0.005 0.005" rgba="1 0 0 1" '
               f'contype="0" conaffinity="0"/></body>')
    return (f'<body name="{side}_finger" pos="{pos}" quat="{quat}">'
            f'<inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>'
            f'<joint name="{joint}" type="slide" axis="0 1 0" range="0 0.05" armature="0.1" damping="5"/>'
            f'<geom name="{side}_finger_geom" type="box" size="0.015 0.005 0.04" pos="0 0.0055 0.035" '
            f'friction="10 0.005 0.0001" rgba="0.25 0.25 0.25 1" contype="0" conaffinity="0"/>'
            f'{tip}</body>')


def _panda_arm(fingers: bool, fingertips: bool, panda_defaults: bool) -> str:
    """link1 ... link7 nested, the hand's capsule and fingers inside link7."""
    if panda_defaults:  # the Panda's class defaults: armature, damping, every joint limited
        jdef = lambda rng: f'armature="0.1" damping="5" range="{rng or "-2.8973 2.8973"}"'
    else:  # the simulated model: no armature or damping, joints 1, 3, 5, 7 unlimited
        jdef = lambda rng: 'armature="0" damping="0"' + (f' range="{rng}"' if rng else "")
    hand_pos, hand_quat = _in_hand((0, 0, 0.035), (1, 1, 0, 0))
    arm = (f'<geom name="hand_geom" type="capsule" size="0.04 0.06" pos="{hand_pos}" quat="{hand_quat}" '
           f'rgba="1 1 1 1" contype="0" conaffinity="0"/>')
    if fingers:
        arm += _panda_finger("left", *_in_hand((0, 0, 0.0584)), "finger_joint1", fingertips)
        arm += _panda_finger("right", *_in_hand((0, 0, 0.0584), (0, 0, 0, 1)), "finger_joint2", fingertips)
    for (name, pos, quat, mass, com, inertia, rng), idx in zip(reversed(PANDA_LINKS), range(7, 0, -1)):
        fromto, radius = PANDA_VISUAL[name]
        attrs = (f' pos="{pos}"' if pos else "") + (f' quat="{quat}"' if quat else "")
        arm = (f'<body name="{name}"{attrs}>'
               f'<inertial mass="{mass}" pos="{com}" fullinertia="{inertia}"/>'
               f'<joint name="joint{idx}" type="hinge" axis="0 0 1" {jdef(rng)}/>'
               f'<geom type="capsule" fromto="{fromto}" size="{radius}" rgba="1 1 1 1" group="2" '
               f'contype="0" conaffinity="0"/>'
               f'{arm}</body>')
    return arm


def _panda_actuators(fingers: bool) -> Tuple[str, str]:
    """The servos of joints 1-7 (and of the two finger slides, coupled by an equality)."""
    act = "".join(
        f'<general name="actuator{i + 1}" joint="joint{i + 1}" dyntype="none" biastype="affine" '
        f'gainprm="{kp}" biasprm="0 -{bkp} -{kv}" forcerange="-{fr} {fr}" ctrlrange="{cr}"/>'
        for i, (kp, bkp, kv, fr, cr) in enumerate(PANDA_ACTUATORS))
    if not fingers:
        return act, ""
    act += "".join(
        f'<general name="actuator{8 + k}" joint="finger_joint{1 + k}" dyntype="none" biastype="affine" '
        f'gainprm="0.09804 0 0" biasprm="0 -500 -50" forcerange="-500 500" ctrlrange="0 255"/>'
        for k in range(2))
    equality = ('<equality><joint joint1="finger_joint1" joint2="finger_joint2" '
                'solimp="0.95 0.99 0.001" solref="0.005 1"/></equality>')
    return act, equality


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
    """A Panda task's MJCF: table, pads or bins, the cube, the goal marker, the arm."""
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
        *world_geoms, cube, marker, _panda_arm(fingers, fingertips, panda_defaults), *ghost_bodies])
    act, equality = _panda_actuators(fingers)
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
    """What the Panda tasks share: physics, the joint-angle action map, the binary gripper, the
    goal held in the goal marker's qpos (pinned there, non-colliding, after every step).

    Actions: a[0:4] set the targets of joints 1, 2, 4 and 6 (mid + a * half of their range;
    joints 3, 5 and 7 hold still), a[4] > 0 closes the gripper. Not clipped: MuJoCo clamps each
    target to its ctrlrange. The "end effector" (eef) is link7's origin, the flange."""

    physics = ARM_PHYSICS
    energy = "dot"
    goal_reach_thresh = 0.1
    success_easy_thresh = 0.3
    has_gripper = True
    cube_centre: Tuple[float, float] = (0.0, 0.0)
    cube_noise = 0.0
    goal_centre: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal_noise = 0.0
    marker_qpos = 7  # qpos address of the goal marker's free joint (0 when there is no cube)
    # The finger boxes' inner faces are 2 * slide + 1 mm apart, and each slide's lower limit is
    # 0 (the equality holds the two slides together): only a limit violation of over 0.5 mm on
    # both fingers at once would close the gap. Full-force closing on nothing does that (MuJoCo's
    # limits are soft): slides at -1.9 and -2.5 mm, boxes 3.4 mm deep, in 2 of 400 env steps of
    # bang-bang actions, so pruning the pair changes those states' motion.
    never_touching = (("left_finger_geom", "right_finger_geom"),)

    def __init__(self, xml: str, backend: str = "mjx"):
        super().__init__(xml, backend)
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

    @classmethod
    def _contact_pairs(cls, pairs, prune: bool) -> List[Tuple[str, str]]:
        """`pairs` without the `never_touching` ones when `prune`."""
        if not prune:
            return list(pairs)
        drop = {frozenset(p) for p in cls.never_touching}
        missing = drop - {frozenset(p) for p in pairs}
        if missing:
            raise ValueError(f"{cls.__name__}: never_touching pairs {sorted(map(sorted, missing))} are not in its model")
        return [p for p in pairs if frozenset(p) not in drop]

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

    def _eef(self, ps):
        return [ps.x.pos[self._link7], ps.xd.vel[self._link7]]

    def _gripper(self, ps):
        lf, rf = self._fingers
        width = jnp.linalg.norm(ps.x.pos[rf] - ps.x.pos[lf])[None]
        force = 0.1 * jnp.mean(ps.qfrc_actuator[self._finger_dofs], keepdims=True)
        return [width, force]


class ArmReach(ArmBase):
    """`arm_reach`: bring the end effector to a goal in a 0.4 m box (no cube, no fingers).

    Observation (16): [0:7] joint angles, [7:10] eef xyz, [10:13] eef velocity, [13:16] goal.
    Goal: eef xyz (obs[7:10]), (0, 0.5, 0.3) + U(-0.2, 0.2)^3. Success: ||eef - goal|| < 0.1
    (easy: 0.3). Episode: 1000 steps. Actions (4): a[0:4] as `ArmBase`, no gripper."""

    name = "arm_reach"
    state_dim = 13
    goal_indices = (7, 8, 9)  # link7 origin xyz
    has_gripper = False
    never_touching = ()  # no fingers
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
    """What push and binpick share: obs (21) = [0:3] cube xyz, [3:10] joint angles, [10:13] eef
    xyz, [13:16] eef velocity, [16] finger distance, [17] gripper force (0.1 * the mean force
    of the two finger servos), [18:21] goal. Goal: cube xyz (obs[0:3]). Success: ||cube -
    goal|| < 0.1 (easy: 0.3). Episode: 1000 steps."""

    state_dim = 18
    goal_indices = (0, 1, 2)  # cube xyz
    _finger_dofs = np.array([19, 20])  # finger_joint1/2 DoFs (cube 0-5, marker 6-11, arm 12-18)

    def _obs(self, ps):
        return jnp.concatenate([ps.q[0:3], ps.q[14:21], *self._eef(ps), *self._gripper(ps),
                                self._goal(ps)])


class PushLevel(NamedTuple):
    x: float  # pad A (the cube's) is centred at (-x, y), pad B (the goal's) at (x, y)
    y: float
    half: float  # the pads' half-size, and the noise of the cube's and the goal's start
    marker: Tuple[float, float, float]  # where the goal marker's body is built


ARM_PUSH_LEVELS = {"easy": PushLevel(0.1, 0.6, 0.1, (-0.3, 0.6, 0.07)),
                   "hard": PushLevel(0.25, 0.65, 0.25, (-0.25, 0.65, 0.07))}


class ArmPush(ArmCubeTask):
    """`arm_push_easy`, `arm_push_hard`: push the cube from pad A to pad B (`ARM_PUSH_LEVELS`).

    Observation (21), goal, success and episode as `ArmCubeTask`; the cube starts at pad A's
    centre + U(-half, half)^2, the goal at pad B's, 0.03 high. Physics: `ARM_PUSH_PHYSICS`."""

    physics = ARM_PUSH_PHYSICS

    def __init__(self, kind: str = "easy", backend: str = "mjx", panda_defaults: bool = False,
                 prune_contacts: bool = False):
        if kind not in ARM_PUSH_LEVELS:
            raise ValueError(f"arm_push kind {kind!r}: one of {', '.join(ARM_PUSH_LEVELS)}")
        self.name = f"arm_push_{kind}"
        c, y, n, marker = ARM_PUSH_LEVELS[kind]
        self.cube_centre, self.cube_noise = (-c, y), n
        self.goal_centre, self.goal_noise = (c, y, 0.03), n
        xml = panda_xml(
            cube_pos=(-c, y, 0.07), marker_pos=marker, marker_geoms=MARKER_BOX,
            world_geoms=[_pad("binA_floor", -c, y, n, "0 0.2 0.8 1"), _pad("binB_floor", c, y, n, "0.8 0 0 1")],
            pairs=self._contact_pairs(PUSH_PAIRS, prune_contacts), panda_defaults=panda_defaults)
        super().__init__(xml, backend)


class BinpickLevel(NamedTuple):
    cube_x: float  # the cube starts at (cube_x, 0.6) + U(-cube_noise, cube_noise)^2
    cube_noise: float
    goal_x: float  # the goal is (goal_x, 0.6, 0.03) + U(-goal_noise, goal_noise) in x and y
    goal_noise: float
    bin_x: float  # bin A is centred at (-bin_x, 0.6), bin B at (bin_x, 0.6)
    wall_off: float  # each bin's walls stand at +-wall_off around its centre
    long_half: float
    short_half: float
    marker: Tuple[float, float, float]


ARM_BINPICK_LEVELS = {
    "easy": BinpickLevel(-0.15, 0.07, 0.17, 0.005, 0.17, 0.14, 0.145, 0.135, (-0.15, 0.6, 0.07)),
    "hard": BinpickLevel(-0.3, 0.15, 0.3, 0.15, 0.3, 0.19, 0.195, 0.185, (-0.3, 0.6, 0.07)),
}


class ArmBinpick(ArmCubeTask):
    """`arm_binpick_easy`, `arm_binpick_hard`: lift the cube from walled bin A into bin B
    (`ARM_BINPICK_LEVELS`; the contacts use impratio 10).

    Observation (21), goal, success and episode as `ArmCubeTask`."""

    def __init__(self, kind: str = "easy", backend: str = "mjx", panda_defaults: bool = False,
                 prune_contacts: bool = False):
        if kind not in ARM_BINPICK_LEVELS:
            raise ValueError(f"arm_binpick kind {kind!r}: one of {', '.join(ARM_BINPICK_LEVELS)}")
        self.name = f"arm_binpick_{kind}"
        lv = ARM_BINPICK_LEVELS[kind]
        self.cube_centre, self.cube_noise = (lv.cube_x, 0.6), lv.cube_noise
        self.goal_centre, self.goal_noise = (lv.goal_x, 0.6, 0.03), lv.goal_noise
        walls = (_walled_bin("binA", -lv.bin_x, 0.6, lv.wall_off, lv.long_half, lv.short_half, "0 0.2 0.8 1")
                 + _walled_bin("binB", lv.bin_x, 0.6, lv.wall_off, lv.long_half, lv.short_half, "0.8 0 0 1"))
        wall_names = [f"bin{b}{k}" for b in "AB" for k in range(1, 5)]
        pairs = ([("cube_geom", "table_geom")] + [("cube_geom", w) for w in wall_names]
                 + [("cube_geom", g) for g in HAND] + [("table_geom", g) for g in HAND]
                 + [(g, w) for g in ("left_finger_geom", "right_finger_geom", "hand_geom")
                    for w in wall_names]
                 + [("left_finger_geom", "right_finger_geom")])
        xml = panda_xml(
            cube_pos=(lv.cube_x, 0.6, 0.07), marker_pos=lv.marker, marker_geoms=MARKER_BOX,
            world_geoms=walls, pairs=self._contact_pairs(pairs, prune_contacts), impratio=10,
            panda_defaults=panda_defaults)
        super().__init__(xml, backend)


class ArmGrasp(ArmBase):
    """`arm_grasp`: close the fingertips on opposite sides of the cube.

    Observation (31): [0:3] cube xyz, [3:10] joint angles, [10:13] eef xyz, [13:16] eef
    velocity, [16:19] left fingertip xyz, [19:22] right fingertip xyz, [22] fingertip distance,
    [23] gripper force, [24:31] goal = (left-tip target = cube + (0.0375, 0, 0), right-tip
    target = cube - (0.0375, 0, 0), distance 0.075). Goal: obs[16:23]; the cube starts at
    (0, 0.6) + U(-0.3, 0.3)^2 and the goal follows it after every step. Success: the
    fingertips' midpoint within 0.05 of the targets' midpoint (the cube) and the fingertip
    distance within 0.02 of the goal's (easy: 0.15 and 0.05); `goal_distance` = max(d_mid /
    0.05, d_width / 0.02), so success is goal_distance < goal_reach_thresh = 1. A relabelling
    reward must therefore use `goal_distance`, not a norm of (achieved - goal) (as for
    pusher2). Episode: 1000 steps.

    The goal is held in the physics state without DoFs of its own (q 25, qd 23, as JaxGCRL's):
    the marker's free joint (left target, q[7:10]), and two non-colliding mocap bodies,
    goal_right (right target, mocap_pos[0]) and goal_width (distance, mocap_pos[1, 0]). The
    MJCF is written already fused and loaded without brax's fusion (`fuse_bodies`), which would
    fold the joint-less mocap bodies into the world."""

    name = "arm_grasp"
    fuse_bodies = False  # keep the mocap goal bodies (the MJCF is written in fused form)
    goal_moves = True  # the targets follow the cube after every step
    state_dim = 24
    goal_indices = tuple(range(16, 23))  # left tip xyz, right tip xyz, tip distance
    goal_reach_thresh = 1.0  # on the normalised compound distance (see goal_distance)
    success_easy_thresh = 2.5  # unused: success_easy is the (0.15, 0.05) rule, see _state
    cube_centre, cube_noise = (0.0, 0.6), 0.3
    tip_offset = 0.0375
    width_goal = 0.075
    success_tol = (0.05, 0.02)
    easy_tol = (0.15, 0.05)
    # q: cube 0-6, marker 7-13, joints 14-20, finger1 21, left tip 22, finger2 23, right tip 24
    _finger_dofs = np.array([19, 21])  # the two finger slides (not the fingertip hinges)

    def __init__(self, backend: str = "mjx", panda_defaults: bool = False, prune_contacts: bool = False):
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
            pairs=self._contact_pairs(PUSH_PAIRS, prune_contacts), panda_defaults=panda_defaults,
            ghost_bodies=[mocap])
        super().__init__(xml, backend)
        names = list(self.sys.link_names)
        self._tips = (names.index("left_fingertip"), names.index("right_fingertip"))

    def _home_q(self):
        # both finger slides open at 0.04, the fingertip hinges at 0
        return jnp.array([*PANDA_HOME, 0.04, 0.0, 0.04, 0.0])

    def _grasp_goal(self, cube):
        off = jnp.array([self.tip_offset, 0.0, 0.0])
        return jnp.concatenate([cube + off, cube - off, jnp.array([self.width_goal])])

    def _sample_goal(self, rng, q):
        return self._grasp_goal(q[0:3])

    def _write_goal(self, ps, goal, marker_quat=None):
        """The 7-D goal into the marker's free joint (left target, its velocity zeroed; its
        orientation set when `marker_quat` is given), mocap 0 (right target) and mocap 1's x
        (distance)."""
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
        # the fingertip targets follow the cube, so the observed goal is the current one; the
        # marker keeps its orientation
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
    "point_mass_region": PointMassRegion,
    "point_mass_region_far": PointMassRegionFar,
    "ant": Ant,
    "ant_random_start": AntRandomStart,
    "ant_ball": AntBall,
    "ant_push": AntPush,
    "ant_region": AntRegion,
    "ant_region_embed": AntRegionEmbed,
    "ant_u_maze_room": functools.partial(AntMazeRoom, "u_maze"),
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


def _task_class(name: str) -> type:
    factory = REGISTRY[name]
    return getattr(factory, "func", factory)


def default_backend(name: str) -> str:
    """The physics a task runs on under backend "auto"."""
    return _task_class(name).default_backend


def backends(name: str) -> Tuple[str, ...]:
    """The backends a task offers."""
    return tuple(_task_class(name).physics)


def never_touching(name: str) -> Tuple[Tuple[str, str], ...]:
    """The contact pairs a task's model holds that cannot touch (`GoalEnv.never_touching`)."""
    return _task_class(name).never_touching


def has_maze(name: str) -> bool:
    """Whether a task's walls are a maze's (`Maze`), which `make_env` culls by default."""
    return hasattr(_task_class(name), "maze_scale")


def make_env(name: str, backend: str = AUTO, prune_contacts: bool = False,
             substeps: int | None = None, maze_broadphase: bool = True) -> GoalEnv:
    """Build a registered task; unknown names fail with the list of valid ones. backend "auto"
    is the task's `default_backend`. prune_contacts: build the model without the task's
    `never_touching` pairs: fewer contacts for the collision and the solver, and the same motion
    while the joints keep within their limits (which full-force actions can push them past),
    to float32 rounding (fewer constraint rows change the length of MJX's sums, so the
    trajectory is not bit-identical); a task without such pairs refuses it. substeps:
    `split_agent_step` (None: the task's own split). maze_broadphase: a maze task's far walls
    skipped by MJX's broadphase (`Maze.broadphase`: the same contacts, the same motion to float
    rounding); False builds every wall pair, as JaxGCRL's model does."""
    if name not in REGISTRY:
        raise ValueError(f"--env {name!r} is unknown; valid names: {', '.join(sorted(REGISTRY))}")
    options = {}
    if prune_contacts:
        if not never_touching(name):
            offered = sorted(n for n in REGISTRY if never_touching(n))
            raise ValueError(f"prune_contacts: {name} has no contact pair that can never touch "
                             f"(tasks with such pairs: {', '.join(offered)})")
        options["prune_contacts"] = True
    if not maze_broadphase:
        if not has_maze(name):
            raise ValueError(f"maze_broadphase=False: {name} has no maze walls to cull")
        options["broadphase"] = False
    env = REGISTRY[name](backend=default_backend(name) if backend == AUTO else backend, **options)
    env.name = name
    return env if substeps is None else split_agent_step(env, substeps)


def split_agent_step(env: GoalEnv, substeps: int) -> GoalEnv:
    """The same agent step (dt = timestep x n_frames, so the same actions per second of motion and
    the same episode in seconds) integrated in `substeps` physics steps of dt / substeps.

    This changes the physics: fewer, longer steps integrate the same equations less accurately
    and let contacts penetrate deeper (MuJoCo advises a timestep of at most half a contact's
    time constant, 0.02 s by default), so a split other than the task's own is a speed lever whose
    trajectories and learning must be measured before use. An env step's
    physics time is nearly all substeps, so its cost scales about as `substeps / n_frames`."""
    if not isinstance(env, PipelineEnv):
        raise ValueError(f"--substeps: {env.name} is analytic (no physics substeps to split)")
    if substeps < 1:
        raise ValueError(f"--substeps {substeps}: at least 1 physics step per agent step")
    if substeps == env._n_frames:
        return env
    # a float stays a float, an array keeps its dtype
    env.sys = env.sys.tree_replace({"opt.timestep": env.sys.opt.timestep * env._n_frames / substeps})
    env._n_frames = substeps  # what PipelineEnv.pipeline_step scans over
    return env
# ---------------------------------------------------------------------------------------
# Rendering: frames of a rollout with MuJoCo's renderer (headless, through EGL or OSMesa)
# ---------------------------------------------------------------------------------------
def render(env: GoalEnv, states, width: int = 240, height: int = 180) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of a rollout of one env (`states` stacked over time).
    Raises RuntimeError when no OpenGL context can be made (set MUJOCO_GL=egl or osmesa)."""
    if isinstance(env, PointMass):
        return _render_point_mass(states.pipeline_state, width, height, env.bound,
                                  getattr(env, "region_radius", env.goal_reach_thresh))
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


def _render_point_mass(ps, width, height, bound, goal_radius) -> np.ndarray:
    """The arena seen from above: the goal (a disc of the success radius) and the point."""
    pos, goal = np.asarray(ps["pos"]), np.asarray(ps["goal"])
    yy, xx = np.mgrid[0:height, 0:width]
    side = 2 * bound
    to_px = lambda p: ((p[..., 0] + bound) / side * width, (bound - p[..., 1]) / side * height)  # noqa: E731
    frames = np.full((len(pos), height, width, 3), 255, np.uint8)
    for t in range(len(pos)):
        for p, colour, r in ((goal[t], (40, 170, 60), goal_radius), (pos[t], (40, 60, 200), bound / 30)):
            cx, cy = to_px(p)
            frames[t][(xx - cx) ** 2 + (yy - cy) ** 2 <= (r / side * width) ** 2] = colour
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
