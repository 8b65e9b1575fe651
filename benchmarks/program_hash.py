"""Hash of the lowered (StableHLO) programs that one training run compiles, per configuration.

Two trees whose hashes match compile the same programs, so they run at the same speed on any
card; that is how a change meant to leave the one-device path alone is checked (BENCHMARKS.md §6):

    python benchmarks/program_hash.py                  # this tree
    python benchmarks/program_hash.py --src runs/old   # another copy of hcrl.py and envs.py
"""
import argparse
import hashlib
import os
import sys

p = argparse.ArgumentParser()
p.add_argument("--src", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
p.add_argument("--configs", nargs="+", default=["hcrl:point_mass", "crl:point_mass", "sac_her:point_mass",
                                                 "td3:point_mass", "hcrl:ant"])
a = p.parse_args()
sys.path.insert(0, os.path.abspath(a.src))
import jax  # noqa: E402

import envs  # noqa: E402
import hcrl  # noqa: E402


def digest(lowered):
    return hashlib.md5(lowered.as_text(debug_info=False).encode()).hexdigest()[:12]


print(f"{'algo:env':<20}{'init':>14}{'epoch':>14}{'evaluate':>14}   ({hcrl.__file__})")
for cfg in a.configs:
    algo, name = cfg.split(":")
    env = envs.make_env(name)
    args = hcrl.validate(hcrl.Args(env=name, algo=algo, num_envs=4, num_eval_envs=4, batch_size=4, episode_length=9,
                                   unroll_length=4, min_replay_size=8, max_replay_size=40, hidden_dim=16), env)
    train = hcrl.make_train(args, env)
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    ts = jax.eval_shape(hcrl.over_seeds(train.init, 1), keys)
    init = jax.jit(hcrl.over_seeds(train.init, 1)).lower(keys)
    epoch = jax.jit(hcrl.over_seeds(lambda ts: train.train_epoch(ts, 2), 1)).lower(ts)
    ev = jax.jit(hcrl.over_seeds(train.evaluate, 1)).lower(ts.params["actor"], keys)
    print(f"{cfg:<20}{digest(init):>14}{digest(epoch):>14}{digest(ev):>14}")
