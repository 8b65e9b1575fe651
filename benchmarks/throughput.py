"""Throughput of the trainer beside the ceiling of the environment itself.

    python benchmarks/throughput.py --env ant --num-envs 256 1024 --train-steps 3000000 --out bench.json

(a) env-only ceiling: the training rollout (same glue, auto-reset included) with random actions,
    no learning, timed after a warm-up call on the same state type;
(b) steady training env steps/s after compile, (c) compile time, (d) end-to-end time with
    evaluations, (e) peak device memory: from a real `hcrl.main` run at the paper config.
Also: --breakdown (collect / sample / updates of one training step, kernels per update),
--updates-only VARIANTS (the update scan per variant of Args fields), --seeds-step N...
(one training step per seed count), --trace (the breakdown's update scan under the profiler:
the GPU's kernels per update and the time they keep it busy, `kernel_time`), and the worker
mode of benchmarks/sweep_envs.sh.
"""

import argparse
import ast
import collections
import dataclasses
import fcntl
import json
import os
import re
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs  # noqa: E402
import hcrl  # noqa: E402


def training_options(task, physics):
    """The compiler options a default hcrl.py run of this task on this physics gives its programs
    on this backend, so that the env-only ceiling compiles as the training it bounds does (on a GPU: the
    command buffers' concurrent schedule and loops as graphs where --concurrent-kernels and
    --graph-loops auto put them; under XLA's defaults an ant ceiling ran slower than the
    training's own collect)."""
    return hcrl.compiler_options(hcrl.with_gpu_defaults(hcrl.Args(env=task, backend=physics)))


def prepare_ceiling(env_name, backend, num_envs, unroll_length=62, episode_length=1000, env=None, options=None):
    """Compile the env-only rollout: the training rollout itself (hcrl.env_step with its
    auto-reset) under uniform random actions, `unroll_length` steps per call. `env`: an already
    built task (e.g. with other make_env options) instead of make_env(env_name, backend).
    options: XLA compiler options of the rollout (None: XLA's defaults and XLA_FLAGS)."""
    env = env if env is not None else envs.make_env(env_name, backend=backend)

    def rollout(es, key):
        def one(carry, _):
            es, key = carry
            key, k_a, k_r = jax.random.split(key, 3)
            a = jax.random.uniform(k_a, (num_envs, env.action_size), minval=-1, maxval=1)
            es, _ = hcrl.env_step(env, episode_length, es, a, k_r)
            return (es, key), None
        return jax.lax.scan(one, (es, key), None, unroll_length)[0]

    t0 = time.time()
    es = jax.jit(hcrl.env_reset, static_argnums=(0, 2))(env, jax.random.PRNGKey(0), num_envs)
    # reset and step return the same State structure and dtypes, so one executable serves both
    # (a compiled object refuses other types instead of silently compiling again)
    roll = jax.jit(rollout).lower(es, jax.random.PRNGKey(1)).compile(**({"compiler_options": options} if options else {}))
    info = {"env": env_name, "backend": env.backend, "num_envs": num_envs, "unroll_length": unroll_length,
            "compile_s": time.time() - t0, "compiler_options": options or {}}
    return info, roll, es


def measure_ceiling(info, roll, es, repeats=10):
    """Median time per rollout call after a warm-up call, so no call in the timed region compiles."""
    es, key = jax.block_until_ready(roll(es, jax.random.PRNGKey(1)))
    times = []
    for _ in range(repeats):
        t0 = time.time()
        es, key = jax.block_until_ready(roll(es, key))
        times.append(time.time() - t0)
    med = float(np.median(times))
    return {**info, "median_s_per_unroll": med, "env_steps_per_s": info["num_envs"] * info["unroll_length"] / med,
            "spread": [float(min(times)), float(max(times))]}


def wait_for_turn(sync_dir, n_workers):
    """Sweep workers compile in parallel, then wait here until all n_workers have compiled, and
    then time one at a time under a file lock: the GPU (and the host thread that launches its
    kernels) measures one task at a time while the other workers sit idle."""
    open(os.path.join(sync_dir, f"compiled_{os.getpid()}"), "w").close()
    while len([f for f in os.listdir(sync_dir) if f.startswith("compiled_")]) < n_workers:
        time.sleep(1)
    lock = open(os.path.join(sync_dir, "gpu.lock"), "w")
    fcntl.flock(lock, fcntl.LOCK_EX)
    return lock


def timed(f, *xs, repeats=5):
    jax.block_until_ready(f(*xs))  # compile and warm up
    times = []
    for _ in range(repeats):
        t0 = time.time()
        jax.block_until_ready(f(*xs))
        times.append(time.time() - t0)
    return float(np.median(times))


def trainer(env_name, algo, num_envs, extra):
    """The task, its validated Args (as the CLI would resolve them) and the trainer."""
    env = envs.make_env(env_name, backend=extra["backend"])
    args = hcrl.validate(dataclasses.replace(hcrl.Args(env=env_name, algo=algo, num_envs=num_envs), **extra), env)
    args = dataclasses.replace(args, energy=env.energy if args.energy == "auto" else args.energy)
    return env, args, hcrl.make_train(args, env)


def over(f, num_seeds=1):
    """f jitted over the seeds as hcrl.main batches them (vmap); one seed: plain jit, the
    programs that the earlier figures of BENCHMARKS.md timed."""
    return jax.jit(hcrl.over_seeds(f, num_seeds)) if num_seeds > 1 else jax.jit(f)


def seed_keys(i, num_seeds=1):
    """Key i for each seed (one seed: the key itself, as the earlier figures used it)."""
    return jax.random.split(jax.random.PRNGKey(i), num_seeds) if num_seeds > 1 else jax.random.PRNGKey(i)


def update_scan(tr, unroll, drop_metrics=False):
    """The update loop of one training step, as `training_step` runs it (`tr.update_loop`; on
    commits before it, the scan of every update with the mean of each metric as an output).
    drop_metrics: return only (params, opt), so XLA removes the metrics as dead code, which is
    how every figure before this option timed the loop (BENCHMARKS.md §7h)."""
    def f(p, o, b, k):
        if hasattr(tr, "update_loop"):
            carry, metrics = tr.update_loop((p, o), (b, k))
        else:
            carry, metrics = jax.lax.scan(tr.update, (p, o), (b, k), unroll=unroll)
            metrics = jax.tree.map(jnp.mean, metrics)
        return carry if drop_metrics else (carry, metrics)
    return f


def one_step(tr, drop_metrics=False):
    """One training step (an epoch of one), with its metrics kept unless drop_metrics."""
    return lambda ts: tr.train_epoch(ts, 1)[0] if drop_metrics else tr.train_epoch(ts, 1)


def replay_and_minibatches(env, args, tr, num_seeds=1, prefill_unrolls=17):
    """A state after prefill_unrolls prefill unrolls (17: past min_replay_size), one training
    step's minibatches drawn from it as the trainer draws them, and their actor keys (each per
    seed). Fewer unrolls time the same programs (no kernel's work depends on how full the buffer
    is) and start sooner where an env step is slow (an arm's 17 unrolls: about 95 s on an H100)."""
    n = tr.updates_per_step * args.batch_size
    # the algorithm's own sampler (the TD baselines draw transitions, not trajectories' futures);
    # trees from before the algorithms' records had the contrastive one only
    draw = (hcrl.ALGORITHMS[args.algo](args, env, hcrl.devices(args)).sample if hasattr(hcrl, "ALGORITHMS") else
            lambda buf, k, n: hcrl.sample_batch(buf, k, n, args.discounting, env.state_dim, env.achieved_goal))

    def minibatches(buf, k):
        return jax.tree.map(lambda x: x.reshape((tr.updates_per_step, args.batch_size) + x.shape[1:]), draw(buf, k, n))

    ts = over(lambda k: tr.prefill(tr.init(k), prefill_unrolls), num_seeds)(seed_keys(0, num_seeds))
    sample = over(minibatches, num_seeds)
    keys = over(lambda k: jax.random.split(k, tr.updates_per_step), num_seeds)(seed_keys(2, num_seeds))
    return ts, sample, sample(ts.buffer, seed_keys(1, num_seeds)), keys


def breakdown(env_name, algo, num_envs, extra, num_seeds=1, drop_metrics=False, trace=False, options=None,
              prefill_unrolls=17):
    """Where one training step's time goes: collecting the unroll, sampling every minibatch,
    and the scan of updates (all stages), each jitted and timed on its own after a warm-up.
    With num_seeds > 1 each part runs over the seeds as hcrl.main batches them (vmap).
    options: XLA compiler options for every part (e.g. the command buffers' scheduling); the
    update scan is then also compiled without them, in the same process, and the two timed and
    their outputs compared bit for bit (same_as_default)."""
    env, args, tr = trainer(env_name, algo, num_envs, {**extra, "num_seeds": num_seeds})
    ts, sample, b, keys = replay_and_minibatches(env, args, tr, num_seeds, prefill_unrolls)
    unroll = getattr(args, "update_unroll", 1)  # the field is newer than some commits we compare with
    compile_s = {}

    def compiled(name, f, *xs, with_options=True):
        """f compiled for xs, its compile time kept under name (the parts' share of an epoch's;
        the sampler is left out: replay_and_minibatches has compiled it already)."""
        t0 = time.time()
        c = f.lower(*xs).compile(**({"compiler_options": options} if options and with_options else {}))
        compile_s[name] = time.time() - t0
        return c

    k_sample = seed_keys(3, num_seeds)
    collect = compiled("collect", over(lambda ts: tr.prefill(ts, 1), num_seeds), ts)
    updates = compiled("updates", over(update_scan(tr, unroll, drop_metrics), num_seeds), ts.params, ts.opt, b, keys)
    step = compiled("training_step", over(one_step(tr, drop_metrics), num_seeds), ts)
    out = {"env": env_name, "algo": algo, "num_envs": num_envs, "num_seeds": num_seeds, "drop_metrics": drop_metrics,
           "updates_per_step": tr.updates_per_step, "env_steps_per_step": num_seeds * num_envs * args.unroll_length,
           "collect_s": timed(collect, ts),
           "sample_s": timed(sample, ts.buffer, k_sample),
           "updates_s": timed(updates, ts.params, ts.opt, b, keys),
           "training_step_s": timed(step, ts), "compile_s": compile_s}
    out["per_update_us"] = 1e6 * out["updates_s"] / tr.updates_per_step
    if options:
        plain = compiled("updates_default", over(update_scan(tr, unroll, drop_metrics), num_seeds),
                         ts.params, ts.opt, b, keys, with_options=False)
        out["options"] = options
        out["per_update_us_default"] = 1e6 * timed(plain, ts.params, ts.opt, b, keys) / tr.updates_per_step
        out.update(same_outputs(updates(ts.params, ts.opt, b, keys), plain(ts.params, ts.opt, b, keys)))
    hlo = updates.as_text()
    ops = loop_body_ops(hlo)
    out["kernels_per_update"] = sum(ops.values()) / unroll  # the loop body holds `unroll` updates
    out["gemm_precision"] = gemm_precision(hlo)
    out["loop_body_ops"] = ops
    out["implied_sps"] = out["env_steps_per_step"] / out["training_step_s"]  # over all seeds
    if trace:
        out["trace"] = kernel_time(traced_kernels(updates, ts.params, ts.opt, b, keys), tr.updates_per_step)
        per_step = kernel_time(traced_kernels(collect, ts), args.unroll_length, per="env_step")
        out["trace_collect"] = {k: v for k, v in per_step.items() if k != "top_kernels"}
    return out


def same_outputs(a, b):
    """Two programs' outputs for the same inputs: bit-identical, and the largest difference."""
    xs, ys = (jax.tree.leaves(jax.device_get(t)) for t in (a, b))
    same = len(xs) == len(ys) and all(np.array_equal(x, y) for x, y in zip(xs, ys))
    diff = max((float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)), initial=0.0))
                for x, y in zip(xs, ys)), default=0.0)
    return {"same_as_default": bool(same), "max_abs_diff_vs_default": diff}


def busy_ns(intervals):
    """Length of the union of (start, duration) intervals: the time at least one kernel ran
    (kernels of several streams may overlap; counting each would overstate the busy time)."""
    total, end = 0.0, -float("inf")
    for start, dur in sorted(intervals):
        if start + dur > end:
            total += start + dur - max(start, end)
            end = start + dur
    return total


def kernel_time(events, n_updates, top=12, per="update"):
    """What an update scan's kernels did, from the profiler's GPU events (name, start_ns,
    duration_ns) of one call: kernels and busy time per update, busy over the call's span (near
    1: the kernels' own work bounds the update; well below: the gaps between them, launch
    latency, do), and the kernels that took most time. per names the unit that n_updates
    counts in the keys (a collect's: "env_step")."""
    if not events:
        return {}
    span = max(s + d for _, s, d in events) - min(s for _, s, _ in events)
    busy = busy_ns([(s, d) for _, s, d in events])
    by_name = collections.defaultdict(lambda: [0, 0.0])
    for name, _, d in events:
        by_name[name][0] += 1
        by_name[name][1] += d
    heavy = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
    return {f"kernels_per_{per}": len(events) / n_updates, f"busy_us_per_{per}": busy / n_updates / 1e3,
            f"span_us_per_{per}": span / n_updates / 1e3, "busy_fraction": busy / span if span else 1.0,
            "mean_kernel_us": sum(d for _, _, d in events) / len(events) / 1e3,
            "top_kernels": [{"name": n[:80], f"count_per_{per}": c / n_updates, f"us_per_{per}": t / n_updates / 1e3}
                            for n, (c, t) in heavy]}


def traced_kernels(f, *xs):
    """The GPU kernels of one call of f, compiled and already called (so the trace holds no
    compile or first-call work): (name, start_ns, duration_ns) of the events on the device planes'
    stream lines (the "XLA Ops"/"XLA Modules" lines repeat them as spans, so they are left out);
    empty on a CPU."""
    import glob
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            jax.block_until_ready(f(*xs))
        paths = glob.glob(os.path.join(d, "**", "*.xplane.pb"), recursive=True)
        data = jax.profiler.ProfileData.from_file(paths[0])
    return [(e.name, e.start_ns, e.duration_ns) for plane in data.planes if plane.name.startswith("/device:GPU")
            for line in plane.lines if line.name.startswith("Stream") for e in line.events]


def gemm_precision(hlo_text):
    """How the compiled program's matrix products are asked to run: counts of their operand
    precisions and (where XLA names one) dot algorithms, as the optimised HLO writes them."""
    found = collections.Counter(re.findall(r'operand_precision":\[([^\]]*)\]', hlo_text))
    # the backend config's proto name (ALG_DOT_...) or the HLO attribute (algorithm=dot_...)
    found.update("algorithm " + a for a in re.findall(r'algorithm[":= ]+"?((?:ALG_|dot_)\w+)', hlo_text))
    found.update("precision " + p for p in re.findall(r"operand_precision=\{([^}]*)\}", hlo_text))
    return dict(found)


TRIVIAL_OPS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}


def loop_body_ops(hlo_text):
    """Op counts of the largest while-loop body of an optimised HLO module (the update scan):
    on a GPU each op left after fusion (fusion, custom-call gemm, copy, ...) is one kernel."""
    comps, cur = {}, None
    for line in hlo_text.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head:
            cur = comps.setdefault(head.group(1), [])
        elif line.startswith("}"):
            cur = None
        elif cur is not None:
            cur.append(line)
    bodies = [m for lines in comps.values() for line in lines for m in re.findall(r"body=%?([\w.\-]+)", line)]
    if not bodies:
        return {}
    ops = collections.Counter()
    for line in comps[max(bodies, key=lambda b: len(comps.get(b, [])))]:
        m = re.search(r"= \S+ ([a-z\-]+)\(", line) or re.search(r"= \([^=]*\) ([a-z\-]+)\(", line)
        if m and m.group(1) not in TRIVIAL_OPS:
            ops[m.group(1)] += 1
    return dict(ops)


def updates_only(env_name, algo, num_envs, extra, variants, drop_metrics=False):
    """Only the scan of one training step's minibatch updates, for each variant of the update
    (e.g. update_unroll=4) on the same replay: one prefill, so one env compile for all of them."""
    env, base, tr = trainer(env_name, algo, num_envs, extra)
    ts, _, b, keys = replay_and_minibatches(env, base, tr)
    for variant in variants:
        args = dataclasses.replace(base, **variant)
        trv = hcrl.make_train(args, env)
        opt = jax.jit(lambda k: trv.init(k).opt)(jax.random.PRNGKey(0))  # the variant's own (e.g. flat_adam)
        unroll = getattr(args, "update_unroll", 1)
        updates = jax.jit(update_scan(trv, unroll, drop_metrics))
        s = timed(updates, ts.params, opt, b, keys)
        ops = loop_body_ops(updates.lower(ts.params, opt, b, keys).compile().as_text())
        yield {"env": env_name, "algo": algo, "num_envs": num_envs, "variant": variant,
               "drop_metrics": drop_metrics, "updates_s": s,
               "per_update_us": 1e6 * s / tr.updates_per_step,
               "kernels_per_update": sum(ops.values()) / unroll, "loop_body_ops": ops}


def seeds_step(env_name, algo, num_envs, extra, num_seeds, drop_metrics=False):
    """One training step of num_seeds seeds, batched as hcrl.main batches them: aggregate env steps/s."""
    env, args, tr = trainer(env_name, algo, num_envs, {**extra, "num_seeds": num_seeds})
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    ts = jax.jit(hcrl.over_seeds(lambda k: tr.prefill(tr.init(k), 17), num_seeds))(keys)
    step_s = timed(jax.jit(hcrl.over_seeds(one_step(tr, drop_metrics), num_seeds)), ts, repeats=3)
    return {"env": env_name, "algo": algo, "num_envs": num_envs, "num_seeds": num_seeds,
            "drop_metrics": drop_metrics, "training_step_s": step_s,
            "aggregate_sps": num_seeds * num_envs * args.unroll_length / step_s}


def peak_memory_gb():
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use", float("nan")) / 2**30


def train(env_name, algo, num_envs, total_env_steps, num_evals, num_seeds, extra):
    args = hcrl.Args(env=env_name, algo=algo, num_envs=num_envs, total_env_steps=total_env_steps,
                     num_evals=num_evals, num_seeds=num_seeds, logdir="/tmp/bench_runs")
    args = dataclasses.replace(args, **extra)
    s = hcrl.main(args)
    return {"env": env_name, "algo": algo, "num_envs": num_envs, "num_seeds": num_seeds,
            "env_steps": s["env_steps"], "steady_sps": s["steady_sps"], "compile_s": s["compile_s"],
            "prefill_s": s["prefill_s"], "wall_s": s["wall_s"], "end_to_end_sps": s["end_to_end_sps"],
            "final_success": s["final"][hcrl.HEADLINE], "peak_mem_gb": peak_memory_gb(),
            "evals": s["evals"], "config": {k: s["config"][k] for k in ("energy", "batch_size", "unroll_length",
                                                                         "episode_length", "max_replay_size")}}


def parse_kv(kv):
    """'name=value' with a Python literal value where it parses (4, 0.5, True), else the string."""
    k, v = kv.split("=", 1)
    try:
        return k, ast.literal_eval(v)
    except (ValueError, SyntaxError):
        return k, v


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="ant", help="a task, a comma-separated list, or 'all'")
    p.add_argument("--backend", default="auto")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256])
    p.add_argument("--algos", nargs="+", default=["hcrl"])
    p.add_argument("--train-steps", type=int, default=0, help="0: env-only ceiling")
    p.add_argument("--breakdown", action="store_true", help="time collect / sample / updates apart")
    p.add_argument("--skip-ceiling", action="store_true")
    p.add_argument("--num-evals", type=int, default=10)
    p.add_argument("--num-seeds", type=int, default=1)
    p.add_argument("--set", nargs="*", default=[], help="extra Args fields, name=value (python literal)")
    p.add_argument("--compiler-option", nargs="*", default=[], metavar="NAME=VALUE",
                   help="--breakdown: XLA options for every part, e.g. "
                        "xla_gpu_command_buffer_scheduling_mode=CONCURRENT; the update scan is also "
                        "timed without them in the same process, and the outputs compared")
    p.add_argument("--repeats", type=int, default=10, help="timed calls per env-only figure")
    p.add_argument("--prefill-unrolls", type=int, default=17,
                   help="--breakdown: unrolls collected before the minibatches are drawn (17: past min_replay_size)")
    p.add_argument("--ceiling-xla-defaults", action="store_true",
                   help="compile the env-only rollout under XLA's defaults (as before 2026-12-24), not "
                        "with the options a default hcrl.py run gives its programs")
    p.add_argument("--seeds-step", type=int, nargs="*", default=[],
                   help="time one training step per seed count, seeds batched as hcrl.main batches them")
    p.add_argument("--updates-only", nargs="*", default=None, metavar="K=V[,K=V]",
                   help="time only the update scan, once per variant of Args fields ('' = as --set)")
    p.add_argument("--trace", action="store_true",
                   help="--breakdown: also profile one update scan (GPU kernels per update, busy time)")
    p.add_argument("--drop-metrics", action="store_true",
                   help="time --breakdown/--updates-only/--seeds-step without the training metrics, "
                        "as the figures before this option did (XLA drops unused outputs)")
    p.add_argument("--sync-dir", default="", help="sweep worker: compile, wait for --workers, time under a lock")
    p.add_argument("--workers", type=int, default=1, help="sweep workers sharing --sync-dir")
    p.add_argument("--out", default="bench.json")
    a = p.parse_args()
    names = sorted(envs.REGISTRY) if a.env == "all" else a.env.split(",")
    extra = {"backend": a.backend, **dict(parse_kv(kv) for kv in a.set)}  # --backend: ceiling and trainer
    result = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "date": time.strftime("%Y-%m-%d"),
              "versions": hcrl.versions(), "ceiling": [], "train": [], "breakdown": [],
              "xla_flags": os.environ.get("XLA_FLAGS", ""),
              "matmul_precision": str(jax.config.jax_default_matmul_precision)}

    def add(kind, row, show=None):
        """Keep a figure, print it and write the JSON at once: a time-out keeps every figure so far."""
        result.setdefault(kind, []).append(row)
        print(json.dumps(show or row), flush=True)
        with open(a.out, "w") as f:
            json.dump(result, f, indent=1)

    def ceiling(name, n):
        """The compiled env-only rollout of one task at n envs, with a training run's options
        on its physics (or XLA's defaults)."""
        env = envs.make_env(name, backend=a.backend)
        options = None if a.ceiling_xla_defaults else training_options(name, env.backend)
        return prepare_ceiling(name, env.backend, n, env=env, options=options)

    if a.sync_dir:  # a sweep worker: compile everything first, time when it is this worker's turn
        prepared = [ceiling(name, n) for name in names for n in a.num_envs]
        lock = wait_for_turn(a.sync_dir, a.workers)
        for p in prepared:
            add("ceiling", measure_ceiling(*p, repeats=a.repeats))
        lock.close()
    else:
        for name in names if not a.skip_ceiling else []:  # several tasks: --env ant,ant_ball
            for n in a.num_envs:
                add("ceiling", measure_ceiling(*ceiling(name, n), repeats=a.repeats))
    runs = [(algo, n) for algo in a.algos for n in a.num_envs]
    for algo, n in runs if a.breakdown else []:
        add("breakdown", breakdown(a.env, algo, n, extra, a.num_seeds, a.drop_metrics, a.trace,
                                   dict(kv.split("=", 1) for kv in a.compiler_option), a.prefill_unrolls))
    variants = [dict(parse_kv(kv) for kv in v.split(",") if kv) for v in a.updates_only or [""]]
    for algo, n in runs if a.updates_only is not None else []:
        for row in updates_only(a.env, algo, n, extra, variants, a.drop_metrics):
            add("updates", row)
    for num_seeds in a.seeds_step:
        for algo, n in runs:
            add("seeds", seeds_step(a.env, algo, n, extra, num_seeds, a.drop_metrics))
    for algo, n in runs if a.train_steps else []:
        r = train(a.env, algo, n, a.train_steps, a.num_evals, a.num_seeds, extra)
        add("train", r, {k: v for k, v in r.items() if k != "evals"})
    print(f"\n{'what':<28}{'num_envs':>9}{'env steps/s':>14}{'compile s':>11}{'wall s':>9}{'success':>9}")
    for c in result["ceiling"]:
        print(f"{'env-only ' + c['env']:<28}{c['num_envs']:>9}{c['env_steps_per_s']:>14,.0f}{c['compile_s']:>11.1f}")
    for r in result["breakdown"]:
        print(f"breakdown {r['algo']} {r['env']} x{r['num_envs']} x{r['num_seeds']} seeds: collect {r['collect_s'] * 1e3:.0f} ms, sample "
              f"{r['sample_s'] * 1e3:.0f} ms, {r['updates_per_step']} updates {r['updates_s'] * 1e3:.0f} ms "
              f"({r['per_update_us']:.0f} us each, {r['kernels_per_update']:.0f} kernels), whole step {r['training_step_s'] * 1e3:.0f} ms "
              f"= {r['implied_sps']:,.0f} env steps/s; compile (s) "
              + ", ".join(f"{k} {v:.1f}" for k, v in r["compile_s"].items()))
        if r.get("options"):
            print(f"  with {r['options']}: {r['per_update_us']:.0f} us per update against {r['per_update_us_default']:.0f} "
                  f"without, same outputs: {r['same_as_default']} (max |diff| {r['max_abs_diff_vs_default']:.3g})")
        if r.get("trace"):
            t = r["trace"]
            print(f"  traced: {t['kernels_per_update']:.0f} kernels, busy {t['busy_us_per_update']:.0f} of "
                  f"{t['span_us_per_update']:.0f} us per update ({t['busy_fraction']:.0%}), mean kernel "
                  f"{t['mean_kernel_us']:.2f} us; heaviest: {t['top_kernels'][0]['name']}")
    for r in result["train"]:
        print(f"{r['algo'] + ' x' + str(r['num_seeds']) + ' ' + r['env']:<28}{r['num_envs']:>9}{r['steady_sps']:>14,.0f}"
              f"{r['compile_s']:>11.1f}{r['wall_s']:>9.0f}{r['final_success']['mean']:>9.3f}  mem {r['peak_mem_gb']:.2f} GB")


if __name__ == "__main__":
    main()
