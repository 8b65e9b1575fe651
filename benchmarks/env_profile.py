"""Where an env step's time goes: the physics it runs, the program XLA makes of it, its speed.

    python benchmarks/env_profile.py pusher_easy arm_push_easy --backend auto,mjx --num-envs 256 --out profile.json
    python benchmarks/env_profile.py arm_push_easy --check-same --num-envs 8

One JSON line per task, backend and variant (printed, and appended to --out):
- physics: substeps per env step (n_frames), timestep; model sizes; the contact pairs MJX's
  collision driver builds (grouped by collision function, with the contacts each emits), and for
  each pair whether it was seen touching: in configurations drawn over the joint ranges around
  the task's reset states, or in the rollout. A task's declared `never_touching` pairs are
  checked against both: a touch in the drawn configurations (within the joint limits) is an
  error; one in the rollout, whose joints can pass their soft limits, is reported.
- solver: its settings, and over a rollout of --steps env steps from fixed reset keys under
  fixed pseudo-random actions (--actions: uniform, or bangbang full-force strokes; or push, closed-loop
  actions that strike the object with a pusher's tip or an arm's fingers, for contact-rich states), the
  iterations it used per substep (MJX: its solver loop's trips, counted; brax generalized: the
  iterations its projected-gradient solve needs, rerun beside the step) and the contacts active
  per substep.
- program: while loops (with their trip counts), conditionals, fusions and custom calls of the
  optimised HLO of one vmapped env step and of the timed rollout, and what one env step
  executes: kernels (ops left after fusion), host launches (kernels outside command buffers,
  and one per command buffer run) and host round trips (on a GPU each trip of a loop whose
  trip count is data-dependent, and each conditional, copies its predicate to the host and
  waits for it).
- time: the env-only ceiling of benchmarks/throughput.py (the training rollout with its
  auto-reset, random actions, after a warm-up call), per env step and env steps/s.

Variants (--variants, a comma list; TASK@VARIANT for one task only) run in fresh processes,
since XLA reads XLA_FLAGS once at start:
  default; cmdbuf (command buffers also for while loops and conditionals, so a loop nest can
  run as one CUDA graph; XLA drops these two below CUDA 12.3); cmdbuf_min1 (the same, and
  graphs of any length); concurrent (a command buffer's independent kernels run side by side:
  XLA's CONCURRENT schedule, not its default LHS, which runs them one after another);
  cmdbuf_concurrent (both); all_walls (a maze with every wall pair, `make_env(..., maze_broadphase=False)`,
  the program of JaxGCRL's model); prune (the task's `never_touching` contact pairs dropped,
  `envs.make_env(..., prune_contacts=True)`); set:K=V;K=V (sys fields replaced, e.g.
  set:opt.iterations=4;opt.ls_iterations=8: the physics stays the same only while no env
  needs more); substeps:N (the agent step in N physics steps of the same total, hcrl.py's
  --substeps: another physics, whose deviation and deepest contact penetration the row gives).
  A variant that cannot apply (GPU flags on a CPU, a solver field the backend does
  not read, nothing to prune) is skipped with the reason in its line.
Each variant's rollout is compared with the default's: the max |difference| of every observation
and of the final physics state. --check-same runs only that (20 steps, or --steps) and skips timing;
--time-only skips it and the HLO readings and only times each variant (the compiles that fit a GPU
call's minutes: each reading is a compile of its own).
Workers compile in parallel (--parallel), then take turns to time (a file lock), so one timing
at a time uses the device; --budget stops them and keeps every finished stage.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Tuple

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

SUPPORTED_BACKENDS = ("mjx", "generalized")
CHECK_STEPS = 20


# ---------------------------------------------------------------------------------------
# Variants
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    xla_flags: str = ""
    gpu_only: bool = False
    prune_contacts: bool = False
    maze_broadphase: bool = True  # False: every wall pair of a maze, as JaxGCRL's model
    settings: Tuple[Tuple[str, object], ...] = ()  # sys fields replaced (changes the physics)
    substeps: int = 0  # envs.split_agent_step (changes the physics); 0: the task's own


# "+TYPE" adds a command type to XLA's default list (FUSION, CUBLAS, CUBLASLT, CUSTOM_CALL,
# CUDNN, DYNAMIC_SLICE_FUSION in jax 0.10-0.11's XLA), which leaves WHILE and CONDITIONAL out.
CMDBUF_LOOPS = "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
CONCURRENT = "--xla_gpu_command_buffer_scheduling_mode=CONCURRENT"
VARIANTS = {
    "default": Variant("default"),
    "cmdbuf": Variant("cmdbuf", CMDBUF_LOOPS, gpu_only=True),
    # XLA makes a graph only of 5 or more consecutive commands by default (xla_gpu_graph_min_graph_size)
    "cmdbuf_min1": Variant("cmdbuf_min1", CMDBUF_LOOPS + " --xla_gpu_graph_min_graph_size=1", gpu_only=True),
    # XLA's default schedule (LHS) makes each command of a buffer wait for the one before;
    # CONCURRENT keeps only the true dependencies (the same kernels: the same numbers)
    "concurrent": Variant("concurrent", CONCURRENT, gpu_only=True),
    "cmdbuf_concurrent": Variant("cmdbuf_concurrent", CMDBUF_LOOPS + " " + CONCURRENT, gpu_only=True),
    "prune": Variant("prune", prune_contacts=True),
    "all_walls": Variant("all_walls", maze_broadphase=False),
}


def parse_variant(name: str) -> Variant:
    if name in VARIANTS:
        return VARIANTS[name]
    if name.startswith("set:"):
        settings = []
        for kv in filter(None, name[4:].split(";")):
            if "=" not in kv:
                raise ValueError(f"--variants {name!r}: each setting is FIELD=VALUE, got {kv!r}")
            k, v = kv.split("=", 1)
            try:
                settings.append((k, float(v) if any(c in v for c in ".eE") else int(v)))
            except ValueError:
                raise ValueError(f"--variants {name!r}: {k} needs a number, got {v!r}") from None
        return Variant(name, settings=tuple(settings))
    if name.startswith("substeps:"):
        if not name[9:].isdigit() or int(name[9:]) < 1:
            raise ValueError(f"--variants {name!r}: substeps:N needs a whole number N >= 1")
        return Variant(name, substeps=int(name[9:]))
    raise ValueError(f"--variants {name!r}: one of {', '.join(VARIANTS)}, set:FIELD=VALUE;... or substeps:N")


# ---------------------------------------------------------------------------------------
# The optimised HLO: loops, conditionals, kernels, host round trips
# ---------------------------------------------------------------------------------------
# Ops that launch nothing on a GPU (views, tuples, constants folded into their users) and the
# control ops counted structurally below.
NO_KERNEL = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all",
             "opt-barrier", "partition-id", "replica-id", "while", "conditional", "call"}


def _opcode(rhs: str) -> str:
    """The opcode of an HLO instruction's right-hand side `TYPE opcode(...)`, where TYPE may be
    a tuple `( ... )` with nested parentheses and comments."""
    i = 0
    if rhs.startswith("("):
        depth = 0
        for i, ch in enumerate(rhs):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                break
        i += 1
    rest = rhs[i:].lstrip()
    if not rhs.startswith("("):
        rest = rest.split(" ", 1)[1] if " " in rest else rest
    m = re.match(r"([a-z][a-z0-9\-]*)\(", rest)
    return m.group(1) if m else ""


def parse_hlo(text: str) -> Tuple[Dict[str, List[Tuple[str, str]]], str]:
    """{computation: [(opcode, line)]} of an HLO module's text, and the entry's name."""
    comps, cur, entry = {}, None, ""
    for line in text.splitlines():
        head = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head:
            cur = comps.setdefault(head.group(2), [])
            if head.group(1):
                entry = head.group(2)
        elif line.startswith("}"):
            cur = None
        elif cur is not None and " = " in line:
            cur.append((_opcode(line.split(" = ", 1)[1]), line))
    if not entry:
        raise ValueError("no ENTRY computation in this HLO text")
    return comps, entry


def _attr(line: str, key: str) -> str | None:
    m = re.search(rf"\b{key}=%?([\w.\-]+)", line)
    return m.group(1) if m else None


def _branches(line: str) -> List[str]:
    m = re.search(r"branch_computations=\{([^}]*)\}", line)
    if m:
        return [b.strip().lstrip("%") for b in m.group(1).split(",")]
    return [b for b in (_attr(line, "true_computation"), _attr(line, "false_computation")) if b]


def _trip_count(line: str) -> int | None:
    m = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', line)
    return int(m.group(1)) if m else None


def _where(line: str) -> str:
    """The tail of the op's jax name stack: which source loop it is."""
    m = re.search(r'op_name="([^"]*)"', line)
    return m.group(1)[-90:] if m else ""


def hlo_structure(text: str, dynamic_trips: float | None) -> Dict:
    """Counts of the module's text, and what one call executes: kernels (ops left after
    fusion), host round trips, and host launches: each kernel outside a command buffer, and one
    per command buffer run (XLA on a GPU makes a command buffer, one CUDA graph, of each run of
    5 or more consecutive commands, inside loop bodies too; its default command types leave
    while loops and conditionals out, so the host runs each loop iteration).

    A loop with a known trip count runs its body that many times and never its condition
    (XLA's GPU while thunk skips it); a data-dependent loop runs `dynamic_trips` bodies (the
    rollout's mean of the batch's solver iterations: MJX's solver is the only such loop in
    these tasks) and one more condition, and each condition's result goes to the host. A
    conditional also sends its branch to the host; it counts its cheapest branch (in the timed
    rollout it is the auto-reset, taken once per episode)."""
    comps, entry = parse_hlo(text)
    counts = collections.Counter(op for lines in comps.values() for op, _ in lines)
    loops = []

    def run(comp: str, depth: int, in_graph: bool) -> Tuple[float, float, float]:
        """(kernels, host round trips, host launches) of one execution of `comp`; in_graph: it
        runs inside a command buffer, where the device runs its loops and the host launches
        nothing."""
        kernels = syncs = launches = 0.0
        for op, line in comps[comp]:
            if op == "while":
                body, cond, n = _attr(line, "body"), _attr(line, "condition"), _trip_count(line)
                row = {"depth": depth, "trip_count": n if n is not None else "data-dependent",
                       "in_command_buffer": in_graph, "where": _where(line)}
                loops.append(row)
                kb, sb, lb = run(body, depth + 1, in_graph)
                kc, sc, lc = run(cond, depth + 1, in_graph)
                row.update(body_kernels=kb, cond_kernels=kc)
                if n is not None:
                    kernels, syncs, launches = kernels + n * kb, syncs + n * sb, launches + n * lb
                else:
                    if dynamic_trips is None:
                        raise ValueError("a data-dependent loop needs dynamic_trips")
                    t = dynamic_trips
                    kernels += t * kb + (t + 1) * kc
                    syncs += t * sb + (t + 1) * (sc + (not in_graph))
                    launches += t * lb + (t + 1) * lc
            elif op == "conditional":
                branches = [run(b, depth + 1, in_graph) for b in _branches(line)]
                if not branches:
                    raise ValueError(f"a conditional without branches I can read: {line[:200]}")
                kb, sb, lb = min(branches)
                kernels, syncs, launches = kernels + kb, syncs + sb + (not in_graph), launches + lb
            elif op == "call":
                callee = _attr(line, "to_apply")
                graph = callee.startswith("command_buffer")
                kb, sb, lb = run(callee, depth, in_graph or graph)
                kernels, syncs = kernels + kb, syncs + sb
                launches += lb + (graph and not in_graph)  # one graph launch
            elif op not in NO_KERNEL:
                kernels += 1
                launches += not in_graph
        return kernels, syncs, launches

    kernels, syncs, launches = run(entry, 0, False)
    return {"while": counts["while"], "conditional": counts["conditional"], "fusion": counts["fusion"],
            "custom_call": counts["custom-call"],
            "custom_call_targets": dict(collections.Counter(re.findall(r'custom_call_target="([^"]+)"', text))),
            "command_buffers": sum(1 for name in comps if name.startswith("command_buffer")),
            "loops": loops, "kernels_per_call": kernels, "host_round_trips_per_call": syncs,
            "host_launches_per_call": launches}


# ---------------------------------------------------------------------------------------
# The model: sizes and contact pairs
# ---------------------------------------------------------------------------------------
def _geom_name(m, g: int) -> str:
    return m.geom(g).name or f"geom{g}"


def contact_model(env) -> Dict:
    """The contact pairs MJX's collision driver builds, grouped as it calls them."""
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver

    m = env.sys.mj_model
    groups = []
    for key, pairs in collision_driver._geom_groups(m).items():
        t1, t2 = (mujoco_type_name(t) for t in key.types)
        func = collision_driver._COLLISION_FUNC[tuple(key.types)]
        groups.append({"function": f"{t1}-{t2}", "condim": int(key.condim), "contacts_per_pair": func.ncon,
                       "pairs": [f"{_geom_name(m, a)}/{_geom_name(m, b)}" for a, b, _ in pairs]})
    d = mjx.make_data(env.sys)._impl
    filters = pair_filters(m)
    kept = filters.get("kept", 0) + filters.get("explicit pair", 0)
    if kept != sum(len(g["pairs"]) for g in groups):
        raise RuntimeError(f"{env.name}: the filter rules keep {kept} pairs, MJX's driver "
                           f"{sum(len(g['pairs']) for g in groups)}: {filters}")
    return {"geom_pairs_total": m.ngeom * (m.ngeom - 1) // 2, "pair_filters": filters, "explicit_pairs": int(m.npair),
            "excludes": int(m.nexclude), "candidate_pairs": sum(len(g["pairs"]) for g in groups),
            "groups": groups, "contact_slots": int(d.ncon),
            "constraint_rows": {"total": int(d.nefc), "equality": int(d.ne), "friction": int(d.nf),
                                "limit": int(d.nl), "contact": int(d.nefc - d.ne - d.nf - d.nl)}}


def pair_filters(m) -> Dict[str, int]:
    """Why each geom pair outside the explicit <pair>s is left out, by the first of MuJoCo's
    collision-filter rules that drops it (the rules MJX's collision driver applies)."""
    import mujoco
    explicit = {frozenset((int(a), int(b))) for a, b in zip(m.pair_geom1, m.pair_geom2)}
    weld, parent = m.body_weldid, m.body_parentid
    excluded = {frozenset((int(s >> 16), int(s & 0xFFFF))) for s in m.exclude_signature}
    filterparent = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    plane, hfield = int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_HFIELD)
    counts = collections.Counter()
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            if frozenset((g1, g2)) in explicit:
                counts["explicit pair"] += 1
                continue
            b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
            w1, w2 = weld[b1], weld[b2]
            types = {int(m.geom_type[g1]), int(m.geom_type[g2])}
            if not (m.geom_contype[g1] | m.geom_conaffinity[g1]) or not (m.geom_contype[g2] | m.geom_conaffinity[g2]):
                why = "a geom that collides with nothing"
            elif w1 == w2:
                why = "same rigid body (both on the world, or welded)"
            elif filterparent and w1 and w2 and (w1 == weld[parent[w2]] or w2 == weld[parent[w1]]):
                why = "parent and child"
            elif frozenset((int(min(b1, b2)), int(max(b1, b2)))) in excluded:
                why = "excluded"
            elif not (m.geom_contype[g1] & m.geom_conaffinity[g2] or m.geom_contype[g2] & m.geom_conaffinity[g1]):
                why = "contype/conaffinity bits do not meet"
            elif types in ({plane}, {plane, hfield}):
                why = "plane against plane or height field"
            else:
                why = "kept"
            counts[why] += 1
    return dict(counts)


def mujoco_type_name(t) -> str:
    import mujoco
    return mujoco.mjtGeom(int(t)).name.replace("mjGEOM_", "").lower()


def pair_margin(m, g1: int, g2: int) -> float:
    """The distance below which MuJoCo makes the pair's contact active."""
    for i in range(m.npair):
        if {int(m.pair_geom1[i]), int(m.pair_geom2[i])} == {g1, g2}:
            return float(m.pair_margin[i])
    return float(m.geom_margin[g1] + m.geom_margin[g2])


def reach_witnesses(env, reset_q: np.ndarray, samples: int, seed: int = 0) -> Dict[Tuple[int, int], float]:
    """Smallest distance of each candidate pair over configurations drawn around the task's
    reset states: every joint with a finite range narrower than 2*pi is drawn in it (a quarter of
    the draws at each end, where limits put bodies closest), unlimited hinges over (-pi, pi];
    free bodies and long slides (the pusher's object) keep their reset coordinates. A distance
    below the pair's margin is a witness that the pair can touch; none is not a proof of the
    contrary."""
    import mujoco
    from mujoco.mjx._src import collision_driver

    m = env.sys.mj_model
    d = mujoco.MjData(m)
    pairs = [(int(a), int(b)) for a, b, _ in collision_driver.geom_pairs(m)]
    rng = np.random.default_rng(seed)
    drawn = []
    hinge, slide = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
    for j in range(m.njnt):
        kind = int(m.jnt_type[j])
        if kind not in (hinge, slide):
            continue
        lo, hi = m.jnt_range[j]
        if m.jnt_limited[j] and hi - lo < 2 * np.pi:
            drawn.append((int(m.jnt_qposadr[j]), float(lo), float(hi), True))
        elif not m.jnt_limited[j] and kind == hinge:
            drawn.append((int(m.jnt_qposadr[j]), -np.pi, np.pi, False))
    best = {p: np.inf for p in pairs}
    fromto = np.zeros(6)
    for s in range(samples):
        q = np.array(reset_q[s % len(reset_q)], dtype=np.float64)
        for adr, lo, hi, limited in drawn:
            u = rng.uniform()
            q[adr] = lo if (limited and u < 0.25) else hi if (limited and u < 0.5) else rng.uniform(lo, hi)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        for p in pairs:
            best[p] = min(best[p], mujoco.mj_geomDistance(m, d, p[0], p[1], 10.0, fromto))
    return best


# ---------------------------------------------------------------------------------------
# The probe rollout: per-substep solver iterations and contacts
# ---------------------------------------------------------------------------------------
def _require_pipeline_env(env):
    for a in ("_pipeline", "_n_frames", "_debug"):
        if not hasattr(env, a):
            raise RuntimeError(f"brax's PipelineEnv has no {a!r} in this version; the probe "
                               "replays its pipeline_step (a scan of _pipeline.step over _n_frames)")


def _generalized_solve(env, ps, act):
    """The iterations brax generalized's projected-gradient solve needs for this substep, and
    the constraint force it gives: the same problem (A x + b = 0, x >= 0, with A = J M^-1 J^T +
    diag, b = J M^-1 qf_smooth - aref) and the same jaxopt solver and limits as
    brax.generalized.constraint.force. The force is returned so the caller can check it
    against the step's own."""
    import jax.numpy as jnp
    import jaxopt
    from brax import actuator
    from brax.generalized import dynamics

    sys_ = env.sys
    tau = actuator.to_tau(sys_, act, ps.q, ps.qd)
    qf_smooth = dynamics.forward(sys_, ps, tau)
    jac = ps.con_jac
    if jac.shape[0] == 0:
        return jnp.zeros((), jnp.int32), jnp.zeros(sys_.qd_size())
    a = jac @ ps.mass_mx_inv @ jac.T + jnp.diag(ps.con_diag)
    b = jac @ ps.mass_mx_inv @ qf_smooth - ps.con_aref
    pg = jaxopt.ProjectedGradient(lambda x: jnp.sum(0.5 * (a @ x + b) ** 2), jaxopt.projection.projection_non_negative,
                                  maxiter=sys_.solver_iterations, implicit_diff=False, maxls=sys_.solver_maxls)
    res = pg.run(jnp.zeros_like(b))
    return res.state.iter_num, jac.T @ res.params


@contextlib.contextmanager
def counted_while_loops(trips: List, line_search: List):
    """While tracing inside this block, every jax.lax.while_loop also counts its iterations and
    appends the count (a value of the same trace) to `trips`. The counter rides in the carry
    beside the loop's own state and no value of the loop reads it, so the loop computes what it
    computes without it. Under vmap an env's count stops when its own condition turns false.
    (MJX's solver keeps its iteration count in its loop state and does not return it.)

    Each loop also appends to `line_search` the most line-search steps any of its trips took:
    MJX's line search is a scan of opt.ls_iterations steps, each a cond that does nothing once
    the search is done, and its context counts the steps taken (`ls_iter`), which the solver
    drops; the scan is wrapped to read that count, again without changing what it computes."""
    import jax
    import jax.numpy as jnp
    from mujoco.mjx._src import solver as mjx_solver

    plain, plain_scan = jax.lax.while_loop, mjx_solver._while_loop_scan
    searched = []  # ls_iter of each line search traced in the loop body being traced

    def scan(cond_fun, body_fun, init_val, max_iter):
        out = plain_scan(cond_fun, body_fun, init_val, max_iter)
        searched.append(out.ls_iter)
        return out

    def while_loop(cond_fun, body_fun, init_val):
        def body(c):
            val, n, most = c
            searched.clear()
            val = body_fun(val)
            for k in searched:
                most = jnp.maximum(most, k)
            return val, n + 1, most

        zero = jnp.zeros((), jnp.int32)
        out, n, most = plain(lambda c: cond_fun(c[0]), body, (init_val, zero, zero))
        trips.append(n)
        line_search.append(most)
        return out

    jax.lax.while_loop, mjx_solver._while_loop_scan = while_loop, scan
    try:
        yield trips
    finally:
        jax.lax.while_loop, mjx_solver._while_loop_scan = plain, plain_scan


def _substep_stats(env, ps, nxt, act, trips, line_search):
    """Solver iterations (MJX: and the most line-search steps of one iteration) and contacts of
    one substep (ps -> nxt), for one env."""
    import jax.numpy as jnp
    from brax import contact as brax_contact

    if env.backend == "mjx":
        # MJX's step holds one data-dependent loop, the constraint solver's; with iterations=1 it
        # calls the solver's body once, without a loop
        if len(trips) > 1:
            raise RuntimeError(f"{env.name}: {len(trips)} data-dependent loops in one MJX step, expected the solver's alone")
        iters = trips[0] if trips else jnp.ones((), jnp.int32)
        searched = line_search[0] if line_search else -jnp.ones((), jnp.int32)  # -1: not counted
        c = nxt._impl.contact
        active = c.dist < c.includemargin  # MJX makes a contact's constraint active below its margin
        return {"solver_iterations": iters, "line_search_steps": searched, "active": active, "dist": c.dist,
                "geom1": c.geom1, "geom2": c.geom2, "force_error": jnp.zeros(())}
    # brax generalized masks each contact row with dist < 0 (no margin); the contacts of
    # nxt.x enter the next substep's solve
    iters, qf = _generalized_solve(env, ps, act)
    c = brax_contact.get(env.sys, nxt.x)
    if c is None:  # a model without contact pairs (reacher) has no rows, as MJX gives such a model
        dist, geom1, geom2 = jnp.zeros((0,)), jnp.zeros((0,), jnp.int32), jnp.zeros((0,), jnp.int32)
    else:
        dist, geom1, geom2 = c.dist, c.geom1, c.geom2
    return {"solver_iterations": iters, "line_search_steps": -jnp.ones((), jnp.int32),  # maxls, fixed
            "active": dist < 0, "dist": dist, "geom1": geom1, "geom2": geom2,
            "force_error": jnp.max(jnp.abs(qf - nxt.qf_constraint))}


def traced_step(env, state, action):
    """env.step with per-substep statistics: the task's own step, with its physics advance
    (PipelineEnv.pipeline_step, a scan of the pipeline's step over n_frames) replaced for this
    call by the same scan that also returns each substep's statistics."""
    import jax

    _require_pipeline_env(env)
    sink = []

    def pipeline_step(ps, act):
        def substep(ps, _):
            # MJX's solver loop is counted; brax generalized's loops have fixed trip counts
            line_search = []
            with counted_while_loops([], line_search) if env.backend == "mjx" else contextlib.nullcontext([]) as trips:
                nxt = env._pipeline.step(env.sys, ps, act, env._debug)
            return nxt, _substep_stats(env, ps, nxt, act, trips, line_search)
        ps, stats = jax.lax.scan(substep, ps, None, env._n_frames)
        sink.append(stats)  # a value of this same trace, returned below
        return ps

    env.pipeline_step = pipeline_step
    try:
        new = env.step(state, action)
    finally:
        del env.pipeline_step
    if len(sink) != 1:
        raise RuntimeError(f"{env.name}: step advanced the physics {len(sink)} times, expected once")
    return new, sink[0]


def probe_actions(kind: str, steps: int, num_envs: int, action_size: int, seed: int = 0):
    """Fixed actions (steps, N, action_size): "uniform", U(-1, 1) drawn anew every step; or
    "bangbang", every actuator at -1 or +1, switching with its own period of 4-40 steps and its
    own phase: sustained full-force strokes, the harder motion a trained policy makes (gaits,
    impacts) that uniform noise, averaging out over steps, does not reach; or "push", the noise
    that `push_action` adds to its closed-loop actions."""
    import jax
    import jax.numpy as jnp

    k = jax.random.PRNGKey(seed + 1)
    if kind == "uniform":
        return jax.random.uniform(k, (steps, num_envs, action_size), minval=-1.0, maxval=1.0)
    if kind == "bangbang":
        k_p, k_f = jax.random.split(k)
        period = jax.random.uniform(k_p, (num_envs, action_size), minval=4.0, maxval=40.0)
        phase = jax.random.uniform(k_f, (num_envs, action_size), maxval=2 * jnp.pi)
        t = jnp.arange(steps, dtype=jnp.float32)[:, None, None]
        return jnp.where(jnp.sin(2 * jnp.pi * t / period + phase) >= 0, 1.0, -1.0)
    if kind == "push":  # the closed-loop part is push_action; this is its noise
        return jax.random.uniform(k, (steps, num_envs, action_size), minval=-PUSH_NOISE, maxval=PUSH_NOISE)
    raise ValueError(f"--actions {kind!r}: uniform, bangbang or push")


# "push": joint torques that pull the pusher's tip onto the object's CoM (Jacobian transpose,
# velocity damped, clipped to the action range) plus uniform noise. The tip cannot reach the
# CoM without the wrist's capsules striking the object, so the rollout is the contact-rich
# motion a trained pushing policy makes and fixed actions never reach (none touch the object).
PUSH_GAIN, PUSH_DAMPING, PUSH_NOISE = 20.0, 0.5, 0.3


def push_action(env, state, noise):
    """One env's "push" action (see PUSH_GAIN) for a pusher task (`_tip`, `_objects`), or for an
    arm task with a cube (`arm_push_action`)."""
    import jax
    import jax.numpy as jnp

    if hasattr(env, "_fingers") and getattr(env, "marker_qpos", 0):
        return arm_push_action(env, state, noise)
    if not (hasattr(env, "_tip") and hasattr(env, "_objects")):
        raise ValueError(f"--actions push: {env.name} is neither a pusher task (tip and object) "
                         "nor an arm task with a cube")
    ps = state.pipeline_state
    n = env.action_size  # the pushers' 7 motors drive the arm's joints, q[:7]

    def tip(q_arm):
        return env._com(env.pipeline_init(ps.q.at[:n].set(q_arm), ps.qd), env._tip)

    error = env._com(ps, env._objects[0]) - tip(ps.q[:n])
    jac = jax.jacfwd(tip)(ps.q[:n])  # (3, n): the tip's motion per arm joint
    return jnp.clip(PUSH_GAIN * jac.T @ error - PUSH_DAMPING * ps.qd[:n] + noise, -1.0, 1.0)


# "push" on an arm (joint-angle targets, not torques): the fingers' midpoint (their bodies'
# origins, which sit above the fingertips) is led to a point just behind the cube on the line
# from the goal through it, ARM_PUSH_LIFT above the cube's centre, then on towards the goal, through
# joint targets that step along the Jacobian transpose of that midpoint over the four driven
# joints, the gripper shut. Hand and fingers then strike the cube and the table, the contacts a
# pushing policy makes and fixed actions seldom do.
ARM_PUSH_GAIN, ARM_PUSH_BEHIND, ARM_PUSH_NEAR, ARM_PUSH_LIFT = 4.0, 0.05, 0.04, 0.03
ARM_DRIVEN = (0, 1, 3, 5)  # the arm joints a[0:4] drive (joints 1, 2, 4, 6)


def arm_push_action(env, state, noise):
    """One env's "push" action (see ARM_PUSH_GAIN) for an arm task with a cube."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    ps = state.pipeline_state
    driven = jnp.asarray(ARM_DRIVEN)
    bodies = jnp.asarray(env._fingers) + 1  # brax's links skip MuJoCo's world body

    def fingers(q_driven):
        q = ps.qpos.at[env._arm_q + driven].set(q_driven)
        return mjx.kinematics(env.sys, ps.replace(qpos=q)).xpos[bodies].mean(axis=0)

    q_driven = ps.q[env._arm_q + driven]
    at = fingers(q_driven)
    cube, goal = ps.q[0:3], ps.q[env.marker_qpos:env.marker_qpos + 3]
    way = (goal - cube).at[2].set(0.0)
    way = way / (jnp.linalg.norm(way) + 1e-6)
    lift = jnp.array([0.0, 0.0, ARM_PUSH_LIFT])
    behind = cube - ARM_PUSH_BEHIND * way + lift
    target = jnp.where(jnp.linalg.norm(at - behind) < ARM_PUSH_NEAR, goal.at[2].set(cube[2]) + lift, behind)
    step = ARM_PUSH_GAIN * jax.jacfwd(fingers)(q_driven).T @ (target - at)
    a = (q_driven + step - env._target_mid[driven]) / env._target_half[driven]
    return jnp.clip(jnp.concatenate([a, jnp.ones(1)]) + noise, -1.0, 1.0)


def probe_program(env, num_envs: int, steps: int, seed: int = 0, actions_kind: str = "uniform"):
    """A jitted rollout of `steps` env steps from fixed reset keys under fixed actions
    (`probe_actions`; "push" adds them to `push_action`'s closed-loop actions): (observations (steps, N, obs), per-substep stats, reset q (N, nq), final
    physics state)."""
    import jax

    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    actions = probe_actions(actions_kind, steps, num_envs, env.action_size, seed)

    def rollout(keys, actions):
        state = jax.vmap(env.reset)(keys)
        q0 = state.pipeline_state.q

        def one(state, a):
            if actions_kind == "push":  # closed loop: a is the noise added to the state's torques
                a = jax.vmap(lambda st, noise: push_action(env, st, noise))(state, a)
            new, s = jax.vmap(lambda st, ac: traced_step(env, st, ac))(state, a)  # s: (N, n_frames, ...)
            # per env and substep: iterations and active contacts; per contact slot: reduced over envs
            out = {"solver_iterations": s["solver_iterations"], "line_search_steps": s["line_search_steps"],
                   "active": s["active"].sum(axis=-1),
                   "dist_min": s["dist"].min(axis=0), "active_slots": s["active"].sum(axis=0),
                   "geom1": s["geom1"][0, 0], "geom2": s["geom2"][0, 0], "force_error": s["force_error"].max()}
            return new, (new.obs, out)

        state, (obs, stats) = jax.lax.scan(one, state, actions)
        return obs, stats, q0, state.pipeline_state

    return jax.jit(rollout), keys, actions


# ---------------------------------------------------------------------------------------
# Worker: one task, backend and variant in this process
# ---------------------------------------------------------------------------------------
def build_env(task: str, backend: str, variant: Variant):
    import envs
    env = envs.make_env(task, backend=backend, prune_contacts=variant.prune_contacts,
                        substeps=variant.substeps or None, maze_broadphase=variant.maze_broadphase)
    if variant.settings:
        env.sys = env.sys.tree_replace(dict(variant.settings))  # what PipelineEnv steps
    return env


def solver_settings(env) -> Dict:
    import mujoco
    opt = env.sys.opt
    if env.backend == "mjx":
        return {"solver": mujoco.mjtSolver(int(opt.solver)).name, "iterations": int(opt.iterations),
                "ls_iterations": int(opt.ls_iterations), "cone": mujoco.mjtCone(int(opt.cone)).name,
                "tolerance": float(opt.tolerance), "ls_tolerance": float(opt.ls_tolerance),
                "integrator": mujoco.mjtIntegrator(int(opt.integrator)).name,
                "disableflags": int(opt.disableflags)}
    import jaxopt
    return {"solver": "jaxopt.ProjectedGradient (brax generalized)", "iterations": int(env.sys.solver_iterations),
            "ls_iterations": int(env.sys.solver_maxls), "cone": "pyramidal, 4 rows per contact",
            "tolerance": jaxopt.ProjectedGradient(fun=lambda x: x, projection=None).tol,
            "matrix_inv_iterations": int(env.sys.matrix_inv_iterations)}


def _summary(x: np.ndarray) -> Dict:
    return {"mean": float(x.mean()), "min": float(x.min()), "max": float(x.max())}


def worker(spec: Dict) -> None:
    import jax
    import throughput

    variant = parse_variant(spec["variant"])
    task, backend, n, steps = spec["task"], spec["backend"], spec["num_envs"], spec["steps"]
    env = build_env(task, backend, variant)
    sys_ = env.sys
    m = sys_.mj_model
    row = {"task": task, "backend": env.backend, "variant": variant.name, "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "platform": jax.default_backend(), "device": jax.devices()[0].device_kind, "jax": jax.__version__,
           # the CUDA runtime and driver: XLA drops WHILE and CONDITIONAL command buffers below 12.3
           "platform_version": jax.devices()[0].client.platform_version,
           "num_envs": n, "steps": steps, "probe_actions": spec["actions"],
           "physics": {"timestep": float(sys_.opt.timestep), "n_frames": int(env._n_frames),
                       "dt": float(sys_.opt.timestep) * int(env._n_frames)},
           "model": {"nq": int(m.nq), "nv": int(m.nv), "nbody": int(m.nbody), "ngeom": int(m.ngeom), "nu": int(m.nu)},
           "contacts": contact_model(env), "solver": solver_settings(env)}

    if spec["time_only"]:
        info, roll, es = throughput.prepare_ceiling(task, backend, n, unroll_length=steps, env=env)
        return time_rollout(spec, row, info, roll, es, steps)

    # PROBE ROLLOUT: solver iterations, contacts, and the arrays the variants are compared on
    t0 = time.time()
    run, keys, actions = probe_program(env, n, steps, actions_kind=spec["actions"])
    obs, stats, q0, final = jax.block_until_ready(run(keys, actions))
    row["probe_s"] = time.time() - t0  # compile and run
    stats = jax.tree.map(np.asarray, stats)
    it = stats["solver_iterations"]  # (steps, N, n_frames)
    row["solver_used"] = {
        "per_substep": _summary(it),
        # the batched loop runs until the slowest env of the batch converges
        "batch_max_per_substep": _summary(it.max(axis=1)),
        "hit_limit_fraction": float((it >= row["solver"]["iterations"]).mean()),
        "histogram": {int(k): int(v) for k, v in zip(*np.unique(it, return_counts=True))}}
    ls = stats["line_search_steps"]  # (steps, N, n_frames): the most of any solver iteration; -1: not counted
    if (ls >= 0).all():
        # each env's line search stops when done, but under vmap every step of the scan runs
        row["line_search_used"] = {
            "per_substep": _summary(ls), "batch_max_per_substep": _summary(ls.max(axis=1)),
            "hit_limit_fraction": float((ls >= row["solver"]["ls_iterations"]).mean()),
            "histogram": {int(k): int(v) for k, v in zip(*np.unique(ls, return_counts=True))}}
    if backend == "generalized":
        row["solver_used"]["note"] = ("iterations the solve needs to reach its tolerance; the compiled loop runs "
                                      "its fixed maximum whatever they are (a scan whose steps are selects under vmap)")
        row["solver_used"]["probe_force_max_error"] = float(stats["force_error"].max())
    act_ = stats["active"]  # (steps, N, n_frames)
    row["contacts_active"] = {"per_substep_per_env": _summary(act_), "substeps_with_any": float((act_ > 0).mean()),
                              # what longer substeps let contacts do (negative distance: overlap)
                              "deepest_penetration": max(0.0, -float(stats["dist_min"].min(initial=np.inf)))}
    row["contacts"]["pairs"] = pair_report(env, stats, np.asarray(q0), spec["reach_samples"])
    leaves = {f"state{jax.tree_util.keystr(path)}": np.asarray(x)
              for path, x in jax.tree_util.tree_leaves_with_path(final)}
    np.savez(spec["arrays"], obs=np.asarray(obs), **leaves)
    write_row(spec, row, "probe")
    if spec["check_only"]:
        return

    # STRUCTURE OF ONE VMAPPED ENV STEP
    dyn = row["solver_used"]["batch_max_per_substep"]["mean"]
    state = jax.jit(jax.vmap(env.reset))(keys)
    t0 = time.time()
    step_text = jax.jit(jax.vmap(env.step)).lower(state, actions[0]).compile().as_text()
    row["step_compile_s"] = time.time() - t0
    row["step_hlo"] = hlo_structure(step_text, dyn)
    write_row(spec, row, "step structure")

    # ENV-ONLY CEILING: the training rollout, timed after a warm-up, one worker at a time
    info, roll, es = throughput.prepare_ceiling(task, backend, n, unroll_length=steps, env=env)
    rollout = hlo_structure(roll.as_text(), dyn)
    for k in ("kernels_per_call", "host_round_trips_per_call", "host_launches_per_call"):
        rollout[k.replace("_call", "_env_step")] = rollout.pop(k) / steps
    row["rollout_hlo"] = rollout
    write_row(spec, row, "rollout structure")
    time_rollout(spec, row, info, roll, es, steps)


def time_rollout(spec, row, info, roll, es, steps):
    """The training rollout's env steps per second, after a warm-up, one worker at a time; with
    the rollout's HLO reading in the row, what a kernel and a host launch would cost."""
    import throughput

    lock = throughput.wait_for_turn(spec["sync_dir"], spec["workers"]) if spec["sync_dir"] else None
    try:
        c = throughput.measure_ceiling(info, roll, es, repeats=spec["repeats"])
    finally:
        if lock:
            lock.close()
    per_step = c["median_s_per_unroll"] / steps
    row["time"] = {"compile_s": c["compile_s"], "s_per_env_step": per_step,
                   "env_steps_per_s": c["env_steps_per_s"], "unroll_spread_s": c["spread"]}
    if "rollout_hlo" in row:  # what each would cost if the step were nothing but them
        h = row["rollout_hlo"]
        row["time"]["us_per_kernel"] = 1e6 * per_step / max(h["kernels_per_env_step"], 1)
        row["time"]["us_per_host_launch"] = 1e6 * per_step / max(h["host_launches_per_env_step"], 1)
    write_row(spec, row, "time only" if spec["time_only"] else "all")


def pair_report(env, stats, q0, samples) -> List[Dict]:
    """Each candidate pair: its margin, the smallest distance in the drawn configurations and in
    the rollout, how often it was active, and whether the task declares it never touching."""
    m = env.sys.mj_model
    reach = reach_witnesses(env, q0, samples) if samples else {}
    g1, g2 = stats["geom1"][0], stats["geom2"][0]  # contact slots' geoms (fixed)
    dist_min = stats["dist_min"].min(axis=(0, 1))  # per slot, over steps and substeps
    active = stats["active_slots"].sum(axis=(0, 1))  # per slot: (step, substep, env) triples active
    total = stats["solver_iterations"].size  # steps * N * n_frames
    declared = {frozenset(p) for p in getattr(env, "never_touching", ())}
    rows = []
    for a, b in sorted({(int(x), int(y)) for x, y in zip(g1, g2)}):
        slots = (g1 == a) & (g2 == b)
        name = (_geom_name(m, a), _geom_name(m, b))
        margin = pair_margin(m, a, b)
        r = {"pair": "/".join(name), "margin": margin, "contacts": int(slots.sum()),
             "rollout_min_dist": float(dist_min[slots].min()),
             "rollout_active_slot_fraction": float(active[slots].sum() / (total * slots.sum())),
             "drawn_min_dist": float(reach.get((a, b), reach.get((b, a), np.nan)))}
        r["touch_witnessed"] = bool(r["rollout_min_dist"] < margin or r["drawn_min_dist"] < margin)
        r["declared_never_touching"] = frozenset(name) in declared
        # the declaration holds within the joint limits, which the drawn configurations keep; the
        # rollout's joints can pass them (MuJoCo's limits are soft constraints), and a touch there
        # means pruning the pair changes the motion, which the row says
        if r["declared_never_touching"] and r["drawn_min_dist"] < margin:
            raise RuntimeError(f"{env.name}: {r['pair']} is declared never touching, yet touched within its limits: {r}")
        if r["declared_never_touching"] and r["rollout_min_dist"] < margin:
            r["touched_past_limits"] = True
            print(f"{env.name}: {r['pair']}, declared never touching within the joint limits, touched in the "
                  f"rollout (distance {r['rollout_min_dist']:.4f}): pruning it changes this motion", flush=True)
        rows.append(r)
    return rows


def write_row(spec, row, done: str):
    """The row so far (a worker stopped at the budget still reports its finished stages)."""
    with open(spec["result"] + ".tmp", "w") as f:
        json.dump({**row, "done": done}, f)
    os.replace(spec["result"] + ".tmp", spec["result"])


# ---------------------------------------------------------------------------------------
# Driver: jobs in fresh processes, comparisons, the JSON lines
# ---------------------------------------------------------------------------------------
def compare(default_npz: str, variant_npz: str) -> Dict:
    """Max |difference| of the observations and of every final physics leaf of equal shape
    (a pruned model has fewer contacts, so its contact leaves are listed as not compared)."""
    a, b = np.load(default_npz), np.load(variant_npz)
    per_step = np.abs(a["obs"].astype(np.float64) - b["obs"]).max(axis=(1, 2))  # (steps,)
    obs = float(per_step.max())
    worst, worst_leaf, skipped = 0.0, "", []
    for k in a.files:
        if not k.startswith("state") or not np.issubdtype(a[k].dtype, np.number):
            continue
        if k not in b.files or a[k].shape != b[k].shape:
            skipped.append(k[5:])
            continue
        d = float(np.max(np.abs(a[k].astype(np.float64) - b[k]))) if a[k].size else 0.0
        if d > worst:
            worst, worst_leaf = d, k[5:]
    marks = [k for k in (1, 2, 5, 10, 20, 50, 100) if k <= len(per_step)]
    return {"obs_max_abs_diff": obs, "obs_max_abs_diff_after": {k: float(per_step[k - 1]) for k in marks},
            "state_max_abs_diff": worst, "state_worst_leaf": worst_leaf,
            "bit_identical": obs == 0.0 and worst == 0.0, "state_leaves_not_compared": skipped}


def platform() -> str:
    import jax
    return jax.default_backend()


# The solver fields each pipeline reads: a variant setting another pipeline's would change nothing.
SOLVER_FIELDS = {"mjx": ("opt.iterations", "opt.ls_iterations", "opt.tolerance", "opt.ls_tolerance", "opt.solver"),
                 "generalized": ("solver_iterations", "solver_maxls", "matrix_inv_iterations")}


def skip_reason(task: str, backend: str, variant: Variant, plat: str) -> str | None:
    import envs
    if variant.gpu_only and plat != "gpu":
        return f"GPU-only XLA flags ({variant.xla_flags}): XLA on {plat} ignores them"
    if variant.prune_contacts and not envs.never_touching(task):
        return f"{task} declares no contact pair that can never touch: nothing to prune"
    if not variant.maze_broadphase and not envs.has_maze(task):
        return f"{task} has no maze walls: its model is the same"
    other = [k for k, _ in variant.settings for b, fields in SOLVER_FIELDS.items() if b != backend and k in fields]
    if other:
        return f"{backend} does not read {', '.join(other)} (it reads {', '.join(SOLVER_FIELDS[backend])})"
    return None


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("tasks", nargs="*", help="registered tasks (envs.REGISTRY)")
    p.add_argument("--backend", default="auto", help="mjx, generalized or auto (the task's default); a comma list runs each")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=None,
                   help=f"env steps of the probe rollout and of each timed unroll (default 62; {CHECK_STEPS} with --check-same)")
    p.add_argument("--variants", default="default,cmdbuf,cmdbuf_min1,prune",
                   help=f"comma list of {', '.join(VARIANTS)}, set:FIELD=VALUE;...; TASK@VARIANT: for that task only")
    p.add_argument("--check-same", action="store_true",
                   help="only the probe rollout of each variant, compared with the default's")
    p.add_argument("--time-only", action="store_true",
                   help="only each variant's timed rollout: no probe rollout, no HLO readings, no comparison")
    p.add_argument("--actions", default="uniform", choices=("uniform", "bangbang", "push"),
                   help="the probe rollout's actions (probe_actions; push: push_action); the timed unrolls draw uniform ones")
    p.add_argument("--repeats", type=int, default=5, help="timed unrolls (median)")
    p.add_argument("--reach-samples", type=int, default=2000, help="configurations drawn per model for the pair distances")
    p.add_argument("--parallel", type=int, default=0, help="workers compiling at once (0: all on a GPU, 1 elsewhere)")
    p.add_argument("--budget", type=int, default=0,
                   help="seconds; then the workers still running are stopped and the rows so far reported")
    p.add_argument("--out", default="", help="append the JSON lines to this file")
    p.add_argument("--worker", default="", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        return worker(json.loads(a.worker))

    if not a.tasks:
        p.error("name at least one task")
    if a.time_only and a.check_same:
        p.error("--time-only and --check-same exclude each other: one times, the other only compares")
    import envs
    variants = []  # (the one task it is for, or None; the variant)
    for v in filter(None, a.variants.split(",")):
        only, _, name = v.rpartition("@")
        if only and only not in a.tasks:
            raise SystemExit(f"--variants {v!r}: {only} is not among the tasks profiled ({', '.join(a.tasks)})")
        variants.append((only or None, parse_variant(name)))
    if "default" not in [v.name for _, v in variants]:
        variants.insert(0, (None, VARIANTS["default"]))  # every comparison is against it
    plat = platform()
    steps = a.steps or (CHECK_STEPS if a.check_same else 62)
    jobs, rows = [], []
    for task in a.tasks:
        if task not in envs.REGISTRY:
            raise SystemExit(f"unknown task {task!r}; valid: {', '.join(sorted(envs.REGISTRY))}")
        backends = [envs.default_backend(task) if b == "auto" else b for b in a.backend.split(",")]
        for backend in dict.fromkeys(backends):  # auto,mjx on an MJX task: once
            if backend not in SUPPORTED_BACKENDS:
                raise SystemExit(f"--backend {backend} ({task}): the profile reads {' and '.join(SUPPORTED_BACKENDS)} "
                                 f"pipelines only")
            if backend not in envs.backends(task):
                raise SystemExit(f"--backend {backend}: {task} offers {', '.join(envs.backends(task))}")
            for only, v in variants:
                if only not in (None, task):
                    continue
                why = skip_reason(task, backend, v, plat)
                if why:
                    rows.append({"task": task, "backend": backend, "variant": v.name, "skipped": why})
                    print(f"skip {task} {backend} {v.name}: {why}", flush=True)
                else:
                    jobs.append((task, backend, v))
    work = tempfile.mkdtemp(prefix="env_profile_")
    t_start, out_of_time = time.time(), False
    parallel = a.parallel or (len(jobs) if plat == "gpu" else 1)
    results, failed = {}, False
    for start in range(0, len(jobs), parallel):
        if out_of_time:
            rows += [{"task": t, "backend": b, "variant": v.name, "failed": "not started: budget spent"}
                     for t, b, v in jobs[start:]]
            break
        batch = jobs[start:start + parallel]
        sync = tempfile.mkdtemp(dir=work) if len(batch) > 1 else ""
        running = []
        for i, (task, backend, v) in enumerate(batch):
            tag = f"{task}.{backend}.{v.name.replace(':', '_').replace(';', '_')}"
            spec = {"task": task, "backend": backend, "variant": v.name, "num_envs": a.num_envs, "steps": steps,
                    "repeats": a.repeats, "reach_samples": a.reach_samples, "check_only": a.check_same, "time_only": a.time_only, "actions": a.actions,
                    "sync_dir": sync, "workers": len(batch),
                    "result": os.path.join(work, tag + ".json"), "arrays": os.path.join(work, tag + ".npz")}
            env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false",
                       XLA_FLAGS=" ".join(filter(None, [os.environ.get("XLA_FLAGS", ""), v.xla_flags])))
            log = os.path.join(work, tag + ".log")
            with open(log, "w") as f:
                proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec)],
                                        env=env, stdout=f, stderr=subprocess.STDOUT)
            running.append((spec, proc, log))
            print(f"started {task} {backend} {v.name}: log {log}", flush=True)
        while running:
            time.sleep(1)
            if a.budget and time.time() - t_start > a.budget:
                for spec, proc, log in running:
                    proc.kill()
                    proc.wait()
                    print(f"budget of {a.budget} s spent: stopped {spec['task']} {spec['backend']} {spec['variant']}")
                    if os.path.exists(spec["result"]):  # its finished stages
                        results[(spec["task"], spec["backend"], spec["variant"])] = spec
                    else:
                        rows.append({"task": spec["task"], "backend": spec["backend"], "variant": spec["variant"],
                                     "failed": f"stopped at the budget of {a.budget} s"})
                running, failed, out_of_time = [], True, True
            for job in [j for j in running if j[1].poll() is not None]:
                running.remove(job)
                spec, proc, log = job
                key = (spec["task"], spec["backend"], spec["variant"])
                if proc.returncode == 0 and os.path.exists(spec["result"]):
                    results[key] = spec
                    continue
                failed = True
                if sync:  # counted as compiled, so the workers waiting for it go on
                    open(os.path.join(sync, f"compiled_failed_{proc.pid}"), "w").close()
                tail = open(log).read()[-3000:]
                print(f"worker {' '.join(key)} failed (rc {proc.returncode}):\n{tail}", flush=True)
                rows.append({"task": key[0], "backend": key[1], "variant": key[2], "failed": tail[-600:]})
    for (task, backend, name), spec in results.items():
        row = json.load(open(spec["result"]))
        base = results.get((task, backend, "default"))
        if name != "default" and base and not a.time_only:  # --time-only: no probe arrays
            row["same_as_default"] = compare(base["arrays"], spec["arrays"])
        rows.append(row)
    for row in rows:
        line = json.dumps(row)
        print(line, flush=True)
        if a.out:
            with open(a.out, "a") as f:
                f.write(line + "\n")
    print_table(rows)
    if failed:
        raise SystemExit("some workers failed (above)")


def print_table(rows):
    print(f"\n{'task':<15}{'backend':<12}{'variant':<30}{'substeps':>9}{'iters/sub':>10}{'ls max':>7}{'contacts':>9}"
          f"{'kernels':>9}{'launches':>9}{'trips':>7}{'ms/step':>9}{'steps/s':>9}{'max|dobs|':>11}")
    nan = float("nan")
    for r in rows:
        head = f"{r['task']:<15}{r['backend']:<12}{r['variant'][:29]:<30}"
        if "skipped" in r or "failed" in r:
            why = r["skipped"] if "skipped" in r else "FAILED: " + r["failed"].strip().splitlines()[-1]
            print(head + why[:100])
            continue
        t, h = r.get("time", {}), r.get("rollout_hlo", {})
        same = r.get("same_as_default", {}).get("obs_max_abs_diff", nan)
        ls_max = r.get("line_search_used", {}).get("per_substep", {}).get("max", nan)  # of any env, iteration
        iters = r.get("solver_used", {}).get("batch_max_per_substep", {}).get("mean", nan)  # no probe: --time-only
        contacts = r.get("contacts_active", {}).get("per_substep_per_env", {}).get("mean", nan)
        print(head + f"{r['physics']['n_frames']:>9}{iters:>10.2f}{ls_max:>7.0f}"
              f"{contacts:>9.2f}{h.get('kernels_per_env_step', nan):>9,.0f}"
              f"{h.get('host_launches_per_env_step', nan):>9,.0f}{h.get('host_round_trips_per_env_step', nan):>7.1f}"
              f"{1e3 * t.get('s_per_env_step', nan):>9.2f}{t.get('env_steps_per_s', nan):>9,.0f}{same:>11.2g}")


if __name__ == "__main__":
    main()
