"""What an MJX reset costs the training epoch's program: brax's init (a full mjx.forward: contacts,
constraint rows, the solve) against `envs.mjx_reset_state` (the kinematics, velocities and
actuator forces a reset's observation reads), BENCHMARKS.md §19.

Per task, algorithm and init it compiles, as hcrl.py does (`hcrl.jitted`, its compiler options,
the paper config of Table 1 unless flags say otherwise): the vmapped reset, one auto-resetting env
step (`hcrl.env_step`) and the training epoch, and prints their compile seconds and the compiled
programs' instruction counts, one JSON line each (and to --out); `--parts resetting_step` also
times an env step after which every env resets (the auto-reset's cost when it runs).

    python benchmarks/reset_program.py --tasks ant,arm_push_easy --algos crl
    python benchmarks/reset_program.py --tasks ant --algos hcrl,crl --out benchmarks/results/reset_program_gpu.jsonl
    python benchmarks/reset_program.py --tasks ant --parts resetting_step
"""
import argparse
import json
import os
import sys
import time

p = argparse.ArgumentParser()
p.add_argument("--tasks", default="ant")
p.add_argument("--algos", default="crl")
p.add_argument("--inits", default="brax,ours", help="brax: brax's init; ours: envs.mjx_reset_state")
p.add_argument("--parts", default="reset,env_step,epoch",
               help="reset, env_step, epoch (compiled), resetting_step (timed: every env resets every step)")
p.add_argument("--num-envs", type=int, default=256)
p.add_argument("--out", default=None, help="also append the lines to this JSONL file")
a = p.parse_args()
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
import hcrl  # noqa: E402
from throughput import training_options  # noqa: E402


def instructions(compiled) -> int:
    return sum(1 for line in compiled.as_text().splitlines() if " = " in line)


def timed_compile(lowered):
    t0 = time.time()
    compiled = lowered.compile()
    return round(time.time() - t0, 2), instructions(compiled)


def emit(line):
    """A result line to stdout and, with --out, to the JSONL file."""
    print(json.dumps(line), flush=True)
    if a.out:
        with open(a.out, "a") as fh:
            fh.write(json.dumps(line) + "\n")


for task in a.tasks.split(","):
    # what a default MJX run of the task compiles its programs with here (the command buffers' options on a GPU)
    options = training_options(task, "mjx")
    for init in a.inits.split(","):
        env = envs.make_env(task, backend="mjx")
        if init == "brax":  # an instance attribute shadows PhysicsGoalEnv.pipeline_init
            env.pipeline_init = lambda q, qd, env=env: envs.PipelineEnv.pipeline_init(env, q, qd)
        elif init != "ours":
            raise ValueError(f"--inits: {init!r} is neither brax nor ours")
        key = jax.random.PRNGKey(0)
        row = {"task": task, "init": init, "num_envs": a.num_envs, "platform": jax.default_backend(),
               "device": jax.devices()[0].device_kind, "jax": jax.__version__,
               "compiler_options": options or {}}
        parts = a.parts.split(",")
        if "reset" in parts:
            f = jax.jit(lambda k: jax.vmap(env.reset)(jax.random.split(k, a.num_envs)), compiler_options=options)
            row["reset_compile_s"], row["reset_instructions"] = timed_compile(f.lower(key))
        if "env_step" in parts:
            es = jax.eval_shape(lambda k: hcrl.env_reset(env, k, a.num_envs), key)
            act = jax.ShapeDtypeStruct((a.num_envs, env.action_size), jnp.float32)
            f = jax.jit(lambda es, act, k: hcrl.env_step(env, env.episode_length, es, act, k), compiler_options=options)
            row["env_step_compile_s"], row["env_step_instructions"] = timed_compile(f.lower(es, act, key))
        if "resetting_step" in parts:
            # episodes of one step (every env resets after every step) against endless ones (none)
            for label, length in (("resetting_step_ms", 1), ("plain_step_ms", 10 ** 9)):
                es = jax.jit(lambda k: hcrl.env_reset(env, k, a.num_envs))(key)
                act = jnp.zeros((a.num_envs, env.action_size))
                f = jax.jit(lambda es, k: hcrl.env_step(env, length, es, act, k)[0], compiler_options=options)
                f = f.lower(es, key).compile()
                times = []
                for i in range(31):
                    t0 = time.time()
                    es = jax.block_until_ready(f(es, jax.random.fold_in(key, i)))
                    times.append(time.time() - t0)
                row[label] = round(1e3 * float(np.median(times[1:])), 2)  # 30 calls after a warm-up
        if "epoch" not in parts:
            emit(row)
        for algo in a.algos.split(",") if "epoch" in parts else ():
            args = hcrl.validate(hcrl.Args(env=task, backend="mjx", algo=algo, num_envs=a.num_envs), env)
            plan = hcrl.run_plan(args)
            fns = hcrl.jitted(hcrl.make_train(args, env), args, plan)
            keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(1))
            ts = jax.eval_shape(fns[0], keys)
            s, n = timed_compile(fns[2].lower(ts))
            emit(dict(row, algo=algo, epoch_compile_s=s, epoch_instructions=n))
