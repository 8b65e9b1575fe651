"""Save and restore time and bytes of a full checkpoint at the paper config: hcrl.py's own format
(one .npz of the TrainState's leaves and a JSON manifest, written atomically) against
orbax-checkpoint's StandardCheckpointer, on the same TrainState (BENCHMARKS.md §8).

    python benchmarks/checkpoint_io.py                    # ant, 256 envs, replay 10000, one seed
    python benchmarks/checkpoint_io.py --dir /some/disk   # where the files go (default: a temp dir)

The state has the shapes of `python hcrl.py --env ant` (replay, env states, networks, Adams)
filled with random numbers, as a full replay is; orbax is imported only here.
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import jax  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
import hcrl  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--env", default="ant")
p.add_argument("--repeats", type=int, default=5)
p.add_argument("--dir", default=None)
a = p.parse_args()


def filled_state(train, args):
    """A TrainState of the run's shapes on the device, random numbers in every float leaf."""
    keys = jax.random.split(jax.random.PRNGKey(0), args.num_seeds)
    shapes = jax.eval_shape(hcrl.over_seeds(train.init, args.num_seeds), keys)
    rng = np.random.default_rng(0)

    def fill(x):
        if np.issubdtype(x.dtype, np.floating):
            return rng.standard_normal(x.shape, dtype=np.float32).astype(x.dtype)
        return rng.integers(0, 100, x.shape).astype(x.dtype)
    return jax.device_put(jax.tree.map(fill, shapes))


def folder_size(path):
    out = subprocess.run(["du", "-sb", path], capture_output=True, text=True).stdout
    return int(out.split()[0])


def timed(f):
    t0 = time.time()
    out = f()
    return time.time() - t0, out


def ours(ts, train, args, root):
    folder = os.path.join(root, "ours")
    ckpts = hcrl.Checkpoints(folder, keep=1)
    t0 = time.time()
    ckpts.save(ts, {"env_steps": 0})  # returns once the host copy is taken; a thread writes it
    t_block = time.time() - t0
    ckpts.wait()
    t_save = time.time() - t0
    path = os.path.join(folder, "step_000000000000.npz")
    template = jax.eval_shape(lambda: ts)

    def restore():
        return jax.block_until_ready(hcrl.restore_state(hcrl.read_checkpoint(path), template, train, args))
    t_restore, back = timed(restore)
    same = all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(ts), jax.tree.leaves(back)))
    size = folder_size(folder)
    shutil.rmtree(folder)
    return t_block, t_save, t_restore, size, same


def orbax(ts, root):
    import orbax.checkpoint as ocp

    path = os.path.join(root, "orbax")
    ckptr = ocp.StandardCheckpointer()

    t0 = time.time()
    ckptr.save(path, ts)  # asynchronous too: returns once the arrays are copied to the host
    t_block = time.time() - t0
    ckptr.wait_until_finished()
    t_save = time.time() - t0
    target = jax.tree.map(ocp.utils.to_shape_dtype_struct, ts)
    t_restore, back = timed(lambda: jax.block_until_ready(ckptr.restore(path, target)))
    same = all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(ts), jax.tree.leaves(back)))
    size = folder_size(path)
    shutil.rmtree(path)
    return t_block, t_save, t_restore, size, same


env = envs.make_env(a.env)
args = hcrl.validate(hcrl.Args(env=a.env), env)
train = hcrl.make_train(args, env)
ts = jax.block_until_ready(filled_state(train, args))
state_mb = sum(x.nbytes for x in jax.tree.leaves(ts)) / 1e6
root = tempfile.mkdtemp(dir=a.dir)
results = {}
try:
    for name, run in (("npz", lambda: ours(ts, train, args, root)), ("orbax", lambda: orbax(ts, root))):
        runs = [run() for _ in range(a.repeats)]
        results[name] = {"save_blocks_s": statistics.median(r[0] for r in runs),
                         "save_s": statistics.median(r[1] for r in runs),
                         "restore_s": statistics.median(r[2] for r in runs),
                         "bytes": runs[0][3], "identical": all(r[4] for r in runs),
                         "all_s": [[round(x, 3) for x in r[:3]] for r in runs]}
finally:
    shutil.rmtree(root)
import orbax.checkpoint as ocp  # noqa: E402

print(json.dumps({"env": a.env, "num_envs": args.num_envs, "max_replay_size": args.max_replay_size,
                  "leaves": len(jax.tree.leaves(ts)), "state_MB": round(state_mb, 1),
                  "device": jax.devices()[0].device_kind, "cores": os.cpu_count(), "numpy": np.__version__,
                  "orbax": ocp.__version__, "jax": jax.__version__, **results}, indent=1))
