"""The run around hcrl.py's trainer: its files and signals.

Step accounting (run_plan); saved models; checkpoints (one .npz with a JSON manifest) and what a
resume checks before it goes on; the memory check before anything is allocated; versions;
logging (CSV, TensorBoard, wandb) and in-epoch progress lines; stopping on signals or a time
budget; exit codes. Nothing here knows HCRL: hcrl.py's main drives it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
import re
import signal
import subprocess
import sys
import threading
import time
import zipfile
from typing import Any, Dict, NamedTuple, Optional, Tuple

import flax
import jax
import numpy as np
import optax


def run_plan(args, steps_per_epoch: Optional[int] = None) -> Dict[str, int]:
    """Exact step accounting: prefill, then num_evals epochs of equal length; >= total_env_steps.
    A resumed run passes its own epoch length, so the epochs it has done keep theirs."""
    per_unroll = args.num_envs * args.unroll_length
    prefill_unrolls = math.ceil(args.min_replay_size / args.unroll_length)
    remaining = max(args.total_env_steps - prefill_unrolls * per_unroll, 0)
    if steps_per_epoch is None:
        steps_per_epoch = max(1, math.ceil(remaining / (args.num_evals * per_unroll)))
    total = (prefill_unrolls + args.num_evals * steps_per_epoch) * per_unroll
    return {"prefill_unrolls": prefill_unrolls, "steps_per_epoch": steps_per_epoch,
            "env_steps_per_epoch": steps_per_epoch * per_unroll,
            "prefill_env_steps": prefill_unrolls * per_unroll, "total_env_steps": total}



def save_params(path: str, params) -> None:
    with open(path + ".tmp", "wb") as f:
        f.write(flax.serialization.to_bytes(params))
    os.replace(path + ".tmp", path)  # a crash mid-write never leaves a broken checkpoint


def load_params(path: str, template):
    """Parameters saved by --save-model, checked against the networks of this run's flags."""
    with open(path, "rb") as f:
        raw = f.read()
    expected = "the model.msgpack or model_seed{N}.msgpack that --save-model writes"
    try:
        tree = flax.serialization.msgpack_restore(raw)
    except Exception as e:
        raise ValueError(f"--load-model {path!r} is not a saved model ({type(e).__name__}); expected {expected}") from e
    want = flax.serialization.to_state_dict(template)
    flat = lambda t: {jax.tree_util.keystr(p): np.shape(x) for p, x in jax.tree_util.tree_leaves_with_path(t)}  # noqa: E731
    got, need = (flat(t) if isinstance(t, dict) else {} for t in (tree, want))
    if got != need:
        diff = sorted(set(got.items()) ^ set(need.items()))[:3]
        raise ValueError(f"--load-model {path!r} does not hold parameters of these flags' networks "
                         f"(--algo, dims); expected {expected} of a matching run; first differences: {diff}")
    return flax.serialization.from_state_dict(template, tree)




# =========================================================================================
# CHECKPOINTS: everything the next epoch depends on, in one file, so a resumed run is the
# unbroken one bit for bit
# =========================================================================================
# A checkpoint is one .npz: the TrainState's leaves in tree order (every network, Adam state,
# log-alpha, target network, the replay with its ring position and episode ids, the env states,
# the training key) and a JSON manifest: the run's flags, its plan, the epochs done, the
# logger's position and the summary so far. Evaluation keys need no saving: they are
# fold_in(k_eval, epoch + 1) of the seed's key. Plain numpy rather than orbax-checkpoint: as
# fast here, and nothing to install where runs happen (README, "Checkpoints and resume").
CHECKPOINT_FORMAT = 1  # what a checkpoint holds and how; a reader refuses any other
CHECKPOINT_NAME = re.compile(r"step_\d{12}\.npz")  # step_{env steps}: newest last in name order
# The flags a resumed run may change, none of which changes a number the run computes; any
# other flag that differs from the run's is refused
RESUME_FLAGS = ("resume", "logdir", "total_env_steps", "stop_after_seconds", "checkpoint_every",
                "keep_checkpoints", "progress_every", "save_model", "capture_video", "track",
                "wandb_project_name", "wandb_entity")


def cli_flag(name: str) -> str:
    return "--" + name.replace("_", "-")


class Checkpoint(NamedTuple):
    path: str
    manifest: Dict[str, Any]
    leaves: Optional[list]  # numpy arrays in tree order; None when only the manifest was read


def leaf_specs(tree) -> list:
    """[path, shape, dtype] of every leaf: what a checkpoint is checked against before loading."""
    return [[jax.tree_util.keystr(p), list(x.shape), str(x.dtype)]
            for p, x in jax.tree_util.tree_leaves_with_path(tree)]


def checkpoint_paths(folder: str) -> list:
    names = sorted(n for n in os.listdir(folder) if CHECKPOINT_NAME.fullmatch(n)) if os.path.isdir(folder) else []
    return [os.path.join(folder, n) for n in names]


def newest_checkpoint(run_dir: str) -> str:
    if not os.path.isdir(run_dir):
        raise ValueError(f"--resume {run_dir}: no such run folder")
    paths = checkpoint_paths(os.path.join(run_dir, "checkpoints"))
    if not paths:
        raise ValueError(f"--resume {run_dir}: no checkpoint in {os.path.join(run_dir, 'checkpoints')} "
                         f"(one is written at every evaluation, --checkpoint-every, and when a run pauses or is interrupted)")
    return paths[-1]


def write_checkpoint(path: str, leaves: list, manifest_json: str) -> None:
    """Written to a temporary file, synced, then renamed over `path`: a crash leaves the old file
    or the new one, never half of one."""
    arrays = {f"leaf{i:05d}": x for i, x in enumerate(leaves)}
    with open(path + ".tmp", "wb") as f:
        np.savez(f, manifest=np.frombuffer(manifest_json.encode(), np.uint8), **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(path + ".tmp", path)


def read_checkpoint(path: str, arrays: bool = True) -> Checkpoint:
    """The manifest (and the arrays) of a checkpoint; a missing, truncated or foreign file, or one
    of another format, is a one-line error naming it."""
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"--resume: {path} is not a readable checkpoint ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''}); truncated, or not written by hcrl.py") from e
    if not isinstance(z, np.lib.npyio.NpzFile) or "manifest" not in z.files:
        raise ValueError(f"--resume: {path} is not an hcrl.py checkpoint (no manifest)")
    with z:
        try:
            manifest = json.loads(z["manifest"].tobytes())
            if not isinstance(manifest, dict) or manifest.get("format") != CHECKPOINT_FORMAT:
                raise ValueError(f"--resume: {path} is checkpoint format {manifest.get('format')}; "
                                 f"this hcrl.py reads format {CHECKPOINT_FORMAT}")
            leaves = [z[f"leaf{i:05d}"] for i in range(len(manifest["leaves"]))] if arrays else None
        except (KeyError, OSError, EOFError, zipfile.BadZipFile, json.JSONDecodeError, AttributeError) as e:
            raise ValueError(f"--resume: {path} is damaged ({type(e).__name__}: {e})") from e
    return Checkpoint(path, manifest, leaves)


def resumed_flags(args, ck: Checkpoint) :
    """A resumed run keeps its flags; only RESUME_FLAGS come from the command line, and any
    other flag that differs from the run's is an error naming it (parse_args fills the flags
    left out with the run's own)."""
    for name, value in ck.manifest["flags"].items():
        if name not in RESUME_FLAGS and getattr(args, name, None) != value:
            raise ValueError(f"{cli_flag(name)} {getattr(args, name, None)} conflicts with the run's "
                             f"{cli_flag(name)} {value} ({ck.path}): a resumed run keeps its flags; only "
                             f"{', '.join(cli_flag(n) for n in RESUME_FLAGS[2:])} may change")
    return args


def resumed_plan(args, ck: Checkpoint) -> Tuple[Any, Dict[str, int]]:
    """The resumed run's epochs keep their length; a new --total-env-steps sets how many there are."""
    m, old = ck.manifest, ck.manifest["summary"]["plan"]
    if args.total_env_steps != m["flags"]["total_env_steps"]:
        left = max(args.total_env_steps - old["prefill_env_steps"], 0)
        args = dataclasses.replace(args, num_evals=max(1, math.ceil(left / old["env_steps_per_epoch"])))
    if m["epochs_done"] >= args.num_evals:
        raise ValueError(f"--total-env-steps {args.total_env_steps}: the run in {args.resume} has taken "
                         f"{m['env_steps']:,} env steps ({m['epochs_done']} of its epochs of {old['env_steps_per_epoch']:,}); "
                         f"pass a larger --total-env-steps to extend it")
    return args, run_plan(args, old["steps_per_epoch"])


def check_run_files(ck: Checkpoint, run_dir: str) -> None:
    """The folder's progress.csv must hold what the checkpoint logged: a CSV cut short or of
    another run is refused before anything is written."""
    at = ck.manifest["logger"]
    if not at["csv_fields"]:
        return
    path = os.path.join(run_dir, "progress.csv")
    size = os.path.getsize(path) if os.path.isfile(path) else 0
    with open(path, newline="") if size else open(os.devnull) as f:
        header = next(csv.reader([f.readline()]), [])
    if size < at["csv_bytes"] or header != at["csv_fields"]:
        raise ValueError(f"--resume: {path} ({size:,} bytes) is not the log that {ck.path} continues "
                         f"({at['csv_bytes']:,} bytes with columns {', '.join(at['csv_fields'][:3])}, ...)")


def checked_state(ck: Checkpoint, template):
    """The checkpoint's TrainState (on the host), checked leaf by leaf against what the run's
    flags build."""
    want, got = leaf_specs(template), ck.manifest["leaves"]
    if want != got:
        diff = next(((w, g) for w, g in zip(want, got) if w != g), (f"{len(want)} leaves", f"{len(got)}"))
        raise ValueError(f"--resume: {ck.path} holds a state that this hcrl.py does not build from the run's "
                         f"flags (first difference: {diff[0]} here, {diff[1]} in the file): another version wrote it")
    for (path, shape, dtype), x in zip(got, ck.leaves):
        if [list(x.shape), str(x.dtype)] != [shape, dtype]:
            raise ValueError(f"--resume: {ck.path} is damaged: {path} is {x.dtype}{list(x.shape)}, "
                             f"its manifest says {dtype}{shape}")
    return jax.tree.unflatten(jax.tree.structure(template), ck.leaves)


class Checkpoints:
    """A run's checkpoints/ folder. The host copy is taken at once (the next epoch reuses the
    donated device state); a worker thread writes it while that epoch runs; the newest `keep`
    stay."""

    def __init__(self, folder: str, keep: int):
        self.folder, self.keep, self.thread, self.error, self.write_s = folder, keep, None, None, 0.0
        for name in os.listdir(folder) if os.path.isdir(folder) else []:  # a write cut by a kill leaves its temporary file
            if name.endswith(".npz.tmp"):
                os.remove(os.path.join(folder, name))

    def save(self, ts, manifest: Dict[str, Any]) -> str:
        self.wait()
        os.makedirs(self.folder, exist_ok=True)
        host = [np.array(x) for x in jax.tree.leaves(ts)]  # copies, not views of donated buffers
        text = json.dumps({**manifest, "format": CHECKPOINT_FORMAT, "leaves": leaf_specs(ts)}, default=float)
        path = os.path.join(self.folder, f"step_{manifest['env_steps']:012d}.npz")
        self.thread = threading.Thread(target=self.write, args=(path, host, text))
        self.thread.start()
        return path

    def write(self, path: str, leaves: list, text: str) -> None:
        try:
            t0 = time.time()
            write_checkpoint(path, leaves, text)
            for old in checkpoint_paths(self.folder)[:-self.keep]:
                os.remove(old)
            self.write_s = time.time() - t0
        except BaseException as e:  # raised in the main thread by wait()
            self.error = e

    def wait(self) -> None:
        if self.thread is not None:
            self.thread.join()
            self.thread = None
        if self.error is not None:
            raise self.error


# =========================================================================================
# MEMORY GUARD: the state's bytes against the device's free memory, before allocating any
# =========================================================================================
def state_bytes(template, specs, args) -> Tuple[int, int]:
    """(replay buffer, everything else) bytes of the TrainState on one device: the envs and
    their replay are split over --num-devices, the rest is on every device."""
    def per_device(spec, sub):
        total = sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(sub))
        return total // args.num_devices if any(axis is not None for axis in spec) else total
    sizes = jax.tree.map(per_device, specs, template, is_leaf=lambda s: isinstance(s, jax.sharding.PartitionSpec))
    buffer = sum(jax.tree.leaves(sizes.buffer))
    return buffer, sum(jax.tree.leaves(sizes)) - buffer


def free_memory(device) -> Optional[int]:
    """Free bytes on the device: the allocator's limit less what it holds; a CPU device has the
    host's available memory (shared by every CPU device). None when neither is known."""
    stats = device.memory_stats()
    if stats and "bytes_limit" in stats:
        return stats["bytes_limit"] - stats.get("bytes_in_use", 0)
    try:
        with open("/proc/meminfo") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration):
        return None


def fmt_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000:
            return f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:,.1f} TB"


def check_memory(template, specs, args) -> None:
    """Stop a run whose state cannot fit, with the estimate and the flags that set it."""
    buffer, rest = state_bytes(template, specs, args)
    device = jax.devices()[0]
    free = free_memory(device)
    need = (buffer + rest) * (args.num_devices if device.platform == "cpu" else 1)
    if free is not None and need > free:
        raise ValueError(
            f"--max-replay-size {args.max_replay_size} x --num-envs {args.num_envs} x --num-seeds {args.num_seeds}: "
            f"the replay buffer needs {fmt_bytes(buffer)} and the networks, Adam and env states {fmt_bytes(rest)} "
            f"per device ({args.num_devices} device(s)), more than the {fmt_bytes(free)} free on "
            f"{device.device_kind}; lower --max-replay-size, --num-envs or --num-seeds, or add --num-devices")


def versions() -> Dict[str, Any]:
    import brax
    import mujoco

    out = {"python": platform.python_version(), "jax": jax.__version__, "flax": flax.__version__,
           "optax": optax.__version__, "brax": brax.__version__, "mujoco": mujoco.__version__,
           "device": str(jax.devices()[0].device_kind)}
    return {**out, **git_state(os.path.dirname(os.path.abspath(__file__)))}


def git_state(folder: str) -> Dict[str, Any]:
    """The commit checked out at `folder`, and whether tracked files differ from it: a commit
    alone would misname a run of uncommitted changes."""
    def git(*cmd):
        r = subprocess.run(["git", *cmd], capture_output=True, text=True, cwd=folder)
        return r.stdout.strip() if r.returncode == 0 else None
    try:
        commit, status = git("rev-parse", "HEAD"), git("status", "--porcelain", "--untracked-files=no")
    except OSError:
        commit = status = None
    if commit is None or len(commit) != 40 or status is None:
        return {"git_commit": "unknown", "git_dirty": "unknown"}
    return {"git_commit": commit, "git_dirty": bool(status)}


# The headline figure: success with sampled actions, the evaluator behind the paper's curves, so
# ours can be set beside them. The deterministic figure is logged beside it from the same starts
# and goals (README, "Evaluation").
HEADLINE = "sampled_success_rate"


def fmt_success(res: Dict[str, np.ndarray]) -> str:
    """Both evaluations' success rates, mean (± std over seeds when there are several)."""
    def one(v):
        return f"{v.mean():.3f}" + (f"±{v.std():.3f}" if v.size > 1 else "")
    return f"success sampled {one(res[HEADLINE])} / deterministic {one(res['deterministic_success_rate'])}"


def fmt_time(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    return f"{m // 60}h{m % 60:02d}m" if m >= 60 else f"{m}m{s:02d}s"


class Logger:
    """CSV rows (one per seed and evaluation), TensorBoard scalars and optional wandb. A resumed
    run goes on in the same folder from its checkpoint's position `at`: the CSV is cut back to
    it and TensorBoard hides the run's events past it (purge_step), so the epochs after the
    checkpoint, run again, leave no row twice and none missing."""

    def __init__(self, args, run_dir: str, at: Optional[Dict[str, Any]] = None):
        from tensorboardX import SummaryWriter

        self.csv_path = os.path.join(run_dir, "progress.csv")
        self.csv_file, self.writer_csv, self.step = None, None, (at or {}).get("tb_step", 0)
        if at and at["csv_fields"]:
            with open(self.csv_path, "r+b") as f:
                f.truncate(at["csv_bytes"])
            self.csv_file = open(self.csv_path, "a", newline="")
            self.writer_csv = csv.DictWriter(self.csv_file, fieldnames=at["csv_fields"])
        self.tb = SummaryWriter(run_dir, purge_step=self.step + 1 if at else None)
        if not at:
            self.tb.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(
                f"|{k}|{v}|" for k, v in vars(args).items()))
        self.wandb = None
        if args.track:
            import wandb

            wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, config=vars(args),
                       name=os.path.basename(run_dir), dir=run_dir,
                       id=(at or {}).get("wandb_id"), resume="allow" if at else None)
            self.wandb = wandb

    def log(self, env_steps: int, rows: list, scalars: Dict[str, float]) -> None:
        if self.csv_file is None:
            self.csv_file = open(self.csv_path, "w", newline="")
            self.writer_csv = csv.DictWriter(self.csv_file, fieldnames=list(rows[0]))
            self.writer_csv.writeheader()
        self.writer_csv.writerows(rows)
        self.csv_file.flush()
        for k, v in scalars.items():
            self.tb.add_scalar(k, v, env_steps)
        self.tb.flush()
        self.step = env_steps
        if self.wandb:
            self.wandb.log(scalars, step=env_steps)

    def position(self) -> Dict[str, Any]:
        """Where the log stands: a checkpoint records it, and a resume goes on from there."""
        return {"csv_bytes": os.path.getsize(self.csv_path) if self.csv_file else 0,
                "csv_fields": list(self.writer_csv.fieldnames) if self.writer_csv else None,
                "tb_step": self.step, "wandb_id": self.wandb.run.id if self.wandb else None}

    def close(self):
        if self.csv_file:
            self.csv_file.close()
        self.tb.close()
        if self.wandb:
            self.wandb.finish()


PROGRESS_SECONDS = 10.0  # at most one in-epoch line this often: a person can follow it, a log stays short


class Progress:
    """Lines from inside an epoch (--progress-every), printed by the training steps' host
    callback: training step, env steps, env steps/s and ETA. vmap and shard_map call it once per
    seed and device for each step, so a step is printed once."""

    def __init__(self, args, plan: Dict[str, int]):
        self.args, self.plan, self.lock = args, plan, threading.Lock()
        self.start(0, 0)

    def start(self, epoch: int, env_steps: int) -> None:
        with self.lock:
            self.epoch, self.env_steps, self.t0, self.shown = epoch, env_steps, time.time(), -1
            self.last = self.t0

    def __call__(self, step, _after) -> None:
        step, now = int(step), time.time()
        with self.lock:
            if step <= self.shown or now - self.last < PROGRESS_SECONDS:
                return
            self.shown, self.last = step, now
        args, plan = self.args, self.plan
        done = (step + 1) * args.num_envs * args.unroll_length  # this epoch's env steps per seed
        rate = done / (now - self.t0)
        at = self.env_steps + done
        print(f"  epoch {self.epoch + 1}/{args.num_evals}: training step {step + 1}/{plan['steps_per_epoch']} | "
              f"{at:,}/{plan['total_env_steps']:,} env steps | {rate * args.num_seeds:,.0f} sps | "
              f"epoch ETA {fmt_time((plan['env_steps_per_epoch'] - done) / rate)} | "
              f"run ETA {fmt_time((plan['total_env_steps'] - at) / rate)}", flush=True)


class Stop:
    """Why the loop over epochs ends early. SIGINT/SIGTERM: the epoch in flight finishes, is
    evaluated and checkpointed, and the run exits (status interrupted); a second signal leaves at
    once. --stop-after-seconds: the run pauses before an epoch that would end past its budget."""

    def __init__(self, seconds: Optional[float], start: float):
        self.seconds, self.start, self.signal, self.old = seconds, start, None, {}

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():  # only it may handle signals
            self.old = {s: signal.signal(s, self.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore(self) -> None:
        for s, handler in self.old.items():
            signal.signal(s, handler)

    def on_signal(self, signum, frame):
        if self.signal is not None:
            raise KeyboardInterrupt  # the second: leave now, the newest checkpoint stands
        self.signal = signal.Signals(signum).name
        print(f"{self.signal}: finishing the epoch in flight, then a checkpoint; again to exit at once",
              file=sys.stderr, flush=True)

    def reason(self, next_epoch_s: Optional[float]) -> Optional[str]:
        """Before an epoch: "interrupted", "paused" (it and its checkpoint would end after the
        budget; their time is the last epoch's, unknown before a fresh run's first) or None."""
        if self.signal is not None:
            return "interrupted"
        if self.seconds is not None and time.time() - self.start + (next_epoch_s or 0.0) > self.seconds:
            return "paused"
        return None


def interruptible(f, *args):
    """f(*args) in a worker thread, waited for in short joins: a signal handler runs only between
    the main thread's bytecodes, so one blocking call (an epoch, or a compile: minutes on a slow
    device) would hold a second Ctrl-C until it returned."""
    out: Dict[str, Any] = {}

    def run():
        try:
            out["value"] = f(*args)
        except BaseException as e:  # raised again in the main thread
            out["error"] = e

    worker = threading.Thread(target=run, daemon=True)  # daemon: leaving at once does not wait for it
    worker.start()
    while worker.is_alive():
        worker.join(0.05)
    if "error" in out:
        raise out["error"]
    return out["value"]



class RunLog:
    """What a run writes as it goes: summary.json, the CSV/TensorBoard/wandb log and checkpoints,
    with the counters they hold. One segment per process: a resumed run adds one, and the run's
    totals add them up. manifest: the checkpoint a resumed run goes on from, or None."""

    def __init__(self, args, flags, run_dir: str, plan, seeds, updates_per_step: int, manifest=None):
        self.args, self.flags, self.run_dir, self.seeds = args, flags, run_dir, seeds
        self.logger = Logger(args, run_dir, manifest and manifest["logger"])
        self.seg: Dict[str, Any] = {"status": "running", "from_env_steps": 0, "env_steps": 0, "compile_s": 0.0,
                                    "prefill_s": 0.0, "train_s": 0.0, "wall_s": 0.0, "steady_env_steps": 0,
                                    "versions": versions()}
        if manifest is None:
            summary = {"config": vars(args), "plan": plan, "versions": self.seg["versions"], "headline": HEADLINE,
                       "updates_per_training_step": updates_per_step, "seeds": seeds.tolist(),
                       "status": "running", "evals": [], "segments": []}
        else:
            summary = manifest["summary"]
            last = summary["segments"][-1]
            if last["status"] == "running":  # it was killed (or crashed) after this checkpoint
                last["status"] = "killed"
            changed = [f"{k} {last['versions'].get(k)} -> {v}" for k, v in self.seg["versions"].items()
                       if not k.startswith("git") and last["versions"].get(k) != v]
            if changed:
                print(f"note: {run_dir} goes on with {', '.join(changed)}: from here on it is not bit-identical "
                      f"to an unbroken run", file=sys.stderr, flush=True)
            for k in ("final", "paused", "interrupted"):
                summary.pop(k, None)
            summary.update(config=vars(args), plan=plan, versions=self.seg["versions"], status="running")
        summary["segments"].append(self.seg)
        self.summary, self.path, self.start = summary, os.path.join(run_dir, "summary.json"), time.time()
        self.wall_before = sum(s["wall_s"] for s in summary["segments"][:-1])
        self.done = manifest["epochs_done"] if manifest else 0  # epochs trained and evaluated
        self.env_steps = self.seg["from_env_steps"] = manifest["env_steps"] if manifest else 0
        self.epoch_s = manifest["epoch_s"] if manifest else None  # the last epoch's time, with its eval and checkpoint
        self.checkpoints = Checkpoints(os.path.join(run_dir, "checkpoints"), args.keep_checkpoints)

    def record(self, res, extra_scalars, train_metrics) -> None:
        """One evaluation: a CSV row per seed, the scalars (means, stds, per seed), the summary's evals."""
        rows = []
        for i, seed in enumerate(self.seeds):
            rows.append({"env_steps": self.env_steps, "seed": int(seed),
                         **{m: float(v[i]) for m, v in res.items()},
                         **{m: float(v[i]) for m, v in train_metrics.items()},
                         "sps": extra_scalars.get("charts/SPS", float("nan")),
                         "elapsed_s": self.wall_before + time.time() - self.start})
        scalars = {f"eval/{m}": float(v.mean()) for m, v in res.items()}
        scalars.update({f"eval/{m}_std": float(v.std()) for m, v in res.items()})
        if self.args.num_seeds > 1:
            scalars.update({f"eval/{m}_seed{s}": float(v[i]) for m, v in res.items() for i, s in enumerate(self.seeds)})
        scalars.update({f"losses/{m}": float(v.mean()) for m, v in train_metrics.items()})
        scalars.update(extra_scalars)
        self.logger.log(self.env_steps, rows, scalars)
        self.summary["evals"].append({"env_steps": self.env_steps, **{m: v.tolist() for m, v in res.items()}})

    def final(self, res) -> None:
        self.summary["final"] = {m: {"per_seed": v.tolist(), "mean": float(v.mean()), "std": float(v.std())}
                                 for m, v in res.items()}

    def update_totals(self) -> None:
        """The whole run's counters: every segment's times, this one's up to now."""
        summary, segs = self.summary, self.summary["segments"]
        self.seg.update(wall_s=time.time() - self.start, env_steps=self.env_steps)
        summary.update({k: sum(s[k] for s in segs) for k in ("compile_s", "prefill_s", "train_s", "wall_s")})
        steady = sum(s["steady_env_steps"] for s in segs)
        summary.update(env_steps=self.env_steps, steady_sps=steady / summary["train_s"] if summary["train_s"] else None,
                       end_to_end_sps=self.env_steps * self.args.num_seeds / summary["wall_s"])

    def write_summary(self) -> None:
        self.update_totals()
        with open(self.path + ".tmp", "w") as f:
            json.dump(self.summary, f, indent=1, default=float)
        os.replace(self.path + ".tmp", self.path)

    def save_checkpoint(self, ts) -> None:
        self.update_totals()
        self.summary["checkpoint"] = {"path": os.path.join("checkpoints", f"step_{self.env_steps:012d}.npz"),
                                      "env_steps": self.env_steps, "epochs_done": self.done}
        self.checkpoints.save(ts, {"flags": vars(self.flags), "epochs_done": self.done, "env_steps": self.env_steps,
                                   "epoch_s": self.epoch_s, "logger": self.logger.position(), "summary": self.summary})

    def close(self) -> None:
        self.summary["run_dir"] = self.run_dir
        self.write_summary()
        self.logger.close()


PAUSED_EXIT = 75  # EX_TEMPFAIL of sysexits.h, "try again later": here, with --resume


def exit_code(summary: Dict[str, Any]) -> int:
    """0 done (or eval_only); 75 paused; 128 + the signal's number when interrupted (130 for
    SIGINT, 143 for SIGTERM: what a shell reports for a command the signal killed). Bad flags,
    bad checkpoints and NaN exit with 2, a crash with Python's 1."""
    if summary["status"] == "paused":
        return PAUSED_EXIT
    if summary["status"] == "interrupted":
        return 128 + signal.Signals[summary["interrupted"]["signal"]].value
    return 0
