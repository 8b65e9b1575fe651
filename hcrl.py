"""Hierarchical Contrastive RL (HCRL), one file.

HCRL learns a goal-conditioned critic in two contrastive stages: stage 1 contrasts a state-action
representation psi1(s, a) with future states psi2(s'), stage 2 maps that representation through
phi1 and contrasts it with goals phi2(g); the actor climbs f(phi1(psi1(s, a)), phi2(g)).
Paper: "Hierarchical Contrastive Reinforcement Learning: learn representations more suitable for
RL environments" (2025). Environments: JaxGCRL (Bortkiewicz et al., ICLR 2025), see envs.py.

    python hcrl.py --env ant --energy norm

Read top to bottom: configuration; the paper's path (networks, energies and InfoNCE, Eq. 8,
Eq. 9, Eq. 13 and the temperature, Algorithm 1's update); the trainer around it (devices, env
glue, replay, epochs, evaluation); the TD baselines (--algo sac, sac_her, td3, td3_her) in one
block that a reader of HCRL can skip; the run's files and signals (checkpoints, logs, progress
lines, pausing, the memory check), which know nothing of HCRL; the run (main).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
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
from dataclasses import dataclass
from typing import Any, Callable, Dict, Literal, NamedTuple, Optional, Tuple

import flax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import tyro

import envs as envs_lib

EnvName = Literal[tuple(sorted(envs_lib.REGISTRY))]  # --help and shell completion list the tasks


# =========================================================================================
# CONFIGURATION: Args, each algorithm's defaults, validate (every flag resolved once)
# =========================================================================================
@dataclass
class Args:
    exp_name: str = "hcrl"
    """name of this experiment (part of the run name)"""
    seed: int = 1
    """seed of the experiment; with --num-seeds N, seeds seed .. seed+N-1"""
    track: bool = False
    """log to Weights & Biases (imported only when asked)"""
    wandb_project_name: str = "hcrl"
    """the wandb project name"""
    wandb_entity: Optional[str] = None
    """the wandb entity (team)"""
    capture_video: bool = False
    """after every evaluation, save an image strip of one deterministic episode to `videos/`"""
    save_model: bool = False
    """save the parameters to `{logdir}/{run_name}/model.msgpack` after every evaluation"""
    load_model: Optional[str] = None
    """path of a saved model.msgpack to start from (or to evaluate, with --eval-only)"""
    eval_only: bool = False
    """evaluate the --load-model parameters and exit without training"""
    logdir: str = "runs"
    """where run folders (CSV, TensorBoard, JSON summary, checkpoints) go"""
    resume: Optional[str] = None
    """continue the run in this run folder from its newest checkpoint, in the same files; the run's
    flags are kept (a different one is an error naming it), a larger --total-env-steps extends it"""
    checkpoint_every: int = 1
    """write a full checkpoint (networks, Adam states, replay, env states, keys, counters) to
    `checkpoints/` after every N-th evaluation and at the end; 0 = only when a run pauses or is
    interrupted (SIGINT/SIGTERM)"""
    keep_checkpoints: int = 1
    """how many of the newest checkpoints stay in `checkpoints/`"""
    stop_after_seconds: Optional[float] = None
    """pause before an epoch that would end later than this many seconds after the start: write a
    checkpoint, set summary.json's status to paused and exit with code 75; --resume continues"""
    progress_every: int = 1
    """in-epoch progress lines (env steps, env steps/s, ETA; at most one per 10 s): a host
    callback after every N-th training step (each step runs all its minibatch updates first);
    0 = none, and the epoch compiles without the callback"""

    # Environment
    env: EnvName = "ant"
    """the task (envs.py holds each one's observation, goal and success rule)"""
    backend: Literal["auto", "mjx", "spring", "positional", "generalized"] = "auto"
    """physics pipeline; auto = the physics the paper's runs used for the task (brax spring for
    the ant, simple-maze and humanoid families, generalized for reacher and the pushers, MJX for
    ant_push, cheetah and the arms). MuJoCo's own physics (mjx) is offered too; on it the ant
    falls out of its health range early and learns nothing in 10M steps (README)"""
    substeps: Optional[int] = None
    """physics steps per agent step; default: the task's own (the arms: 25 of 0.002 s). Another
    number keeps the agent's dt and splits it evenly: faster at fewer, but a different physics
    (envs.split_agent_step)"""
    num_envs: int = 256
    """parallel training environments"""
    episode_length: Optional[int] = None
    """steps per episode; default: the task's own (1000 for every task, Table 1)"""
    num_eval_envs: int = 256
    """evaluation episodes per evaluation (one per env); each start and goal is played twice,
    with sampled actions (sampled_*, the headline: the paper's evaluator) and with the
    deterministic tanh(mean) (deterministic_*)"""

    # Algorithm
    algo: Literal["hcrl", "crl", "sac", "sac_her", "td3", "td3_her"] = "hcrl"
    """hcrl (two stages, Eqs. 8-9), crl (one stage, Eqs. 6-7), or the TD baselines sac, td3 on the
    sparse reward, with (_her) or without hindsight relabelling"""
    energy: Literal["norm", "l2", "dot", "cos", "auto"] = "auto"
    """energy f(x, y): norm -||x-y||_2 (what the paper calls "L1"), l2 -||x-y||^2,
    dot, cos; auto = the paper's per-family choice (App. D.1: ant norm, pusher l2, arm dot), for
    crl as for hcrl"""
    contrastive_loss: Literal["infonce", "infonce_bwd", "infonce_sym", "sigmoid"] = "infonce"
    """contrastive loss over the logits matrix (Eq. 8/9 use infonce)"""
    ablation: Literal["none", "state_goal", "stop_grad"] = "none"
    """Sec. 5.4: state_goal (aba-1) stage 2 uses psi2(s); stop_grad (aba-2) no stage-2 gradient into psi1"""
    goal_sampling: Literal["future", "fixed"] = "future"
    """future: hindsight goals from the same trajectory; fixed: Sec. 4.2 commanded-goal variant"""
    intermediate_dim: int = 128
    """dimension of psi1/psi2 (the stage-1 space); the paper's Fig. 5 sweeps it"""
    repr_dim: int = 64
    """dimension of phi1/phi2 (the goal space); with --algo crl, of psi and phi"""
    hidden_dim: int = 256
    """width of every MLP"""
    n_hidden: int = 2
    """hidden layers of every MLP"""
    layer_norm: bool = False
    """LayerNorm after each hidden layer of the encoders and sac/td3 Q networks (not the actor)"""
    logsumexp_penalty: float = 0.1
    """c in c * mean_i (logsumexp_j L_ij)^2, added to every contrastive loss"""
    total_env_steps: int = 10_000_000
    """at least this many env steps are taken (prefill included); the exact count is reported"""
    num_evals: int = 20
    """evaluations (and training epochs) over the run"""
    batch_size: int = 256
    """minibatch size; also the number of in-batch negatives"""
    unroll_length: Optional[int] = None
    """env steps per env between update phases; None = 62 (hcrl, crl: Table 1), 50 (sac, td3)"""
    discounting: Optional[float] = None
    """gamma of the future-offset distribution P(k) ~ gamma^k (and the TD discount of sac/td3);
    None = 0.99 (hcrl, crl: Table 1), 0.9 (sac, td3)"""
    max_replay_size: int = 10_000
    """replay capacity in steps per env (a ring per env)"""
    min_replay_size: int = 1_000
    """steps per env collected before training"""
    actor_lr: Optional[float] = None
    """None = 3e-4 (hcrl, crl: Table 1; td3), 1e-4 (sac)"""
    critic_lr: Optional[float] = None
    """None = as --actor-lr"""
    alpha_lr: float = 3e-4
    """temperature (hcrl, crl, sac)"""
    num_seeds: int = 1
    """independent seeds trained at once with vmap; results per seed and as mean/std"""
    update_unroll: Optional[int] = None
    """minibatch updates per iteration of the compiled update loop (speed only, same maths);
    None = 4 for crl (faster there), 1 otherwise (no gain for HCRL)"""
    flat_adam: bool = True
    """each Adam works on its parameters raveled into one vector (optax.flatten): fewer, larger
    kernels per update, faster updates; the same maths up to float rounding (speed only)"""
    energy_matmul: bool = False
    """compute each logits matrix through one matrix product x y^T (and the rows' norms) instead of
    the (B, B, D) array of differences (speed only; dot and cos: float rounding; norm and l2 round
    differently where two representations nearly coincide)"""
    matmul_precision: Literal["default", "float32", "bf16"] = "default"
    """the networks' matrix products: default = JAX's default level (TF32 on the tensor cores of
    recent NVIDIA GPUs), float32 = full float32, bf16 = inputs rounded to bfloat16 and summed in
    float32 (speed only; rounds differently, so it needs a learning check before any default).
    The physics and --energy-matmul's logits keep their own. A CPU computes float32 under each"""
    concurrent_kernels: Literal["auto", "on", "off"] = "auto"
    """GPU: XLA's command buffers (CUDA graphs) run independent kernels side by side
    (xla_gpu_command_buffer_scheduling_mode CONCURRENT) instead of one after another (LHS, XLA's
    default, which off keeps). The same kernels, so the same numbers (speed only: an HCRL update
    26% faster on an H100, its outputs bit for bit LHS's). auto = off for the pushers on brax's
    generalized pipeline, whose env step it slows more than it speeds the updates (a pusher's HCRL
    training step 6% slower on an H100), on for the rest (reacher's step on generalized 1.53x
    faster with both options on an H200). No effect on a CPU"""
    graph_loops: Literal["auto", "on", "off"] = "auto"
    """GPU: while loops and conditionals (the update scan, the collect's unroll, a solver's
    iterations) run inside the command buffers too, instead of the host launching each trip's
    graph (off keeps XLA's default command types). The same kernels, so the same numbers (speed
    only). auto = off for MJX, whose solver loops until a tolerance is met, and for the pushers on
    generalized (as --concurrent-kernels), on for the rest: on an H200 a CRL training step of ant
    on spring took 13% less time with them, a 1M-step HCRL run on MJX trained 4% slower. No
    effect on a CPU"""
    metrics_every_update: bool = False
    """log each training step's metrics as the mean over all its updates, not as its last
    update's (computing them in every update makes each update slower)"""
    num_devices: int = 1
    """data parallel over this many devices (jax.devices()): each holds num_envs / N envs and
    their replay, takes batch_size / N rows of every minibatch, and gradients are averaged"""
    global_negatives: bool = False
    """with --num-devices > 1: the contrastive batch is the global one (representations are
    gathered across devices), so a run gives one device's result; off: negatives per device"""

    # Baselines (sac, td3: unset = the default of the chosen --algo)
    tau: Optional[float] = None
    """Polyak rate of the target networks (sac, td3); None = 0.005"""
    policy_delay: Optional[int] = None
    """td3: critic updates per actor and target update; None = 2 (the TD3 paper)"""
    exploration_noise: Optional[float] = None
    """td3: std of the Gaussian action noise when collecting; None = 0.4"""
    smoothing_noise: Optional[float] = None
    """td3: std of the target-policy smoothing noise; None = 0.2 (the TD3 paper)"""
    noise_clip: Optional[float] = None
    """td3: both noises are clipped to +-noise_clip; None = 0.5 (the TD3 paper)"""
    her_ratio: Optional[float] = None
    """sac_her, td3_her: fraction of sampled transitions relabelled with a future achieved goal
    of their episode; None = 0.5"""


# Each algorithm's defaults, given in validate to the flags left unset (sources: README, Algorithms)
ALGO_DEFAULTS = {
    "hcrl": dict(unroll_length=62, discounting=0.99, actor_lr=3e-4, critic_lr=3e-4, update_unroll=1),  # Table 1
    "sac": dict(unroll_length=50, discounting=0.9, actor_lr=1e-4, critic_lr=1e-4, tau=0.005, update_unroll=1),
    "td3": dict(unroll_length=50, discounting=0.9, actor_lr=3e-4, critic_lr=3e-4, tau=0.005, policy_delay=2,
                exploration_noise=0.4, smoothing_noise=0.2, noise_clip=0.5, update_unroll=1),
}
ALGO_DEFAULTS["crl"] = dict(ALGO_DEFAULTS["hcrl"], update_unroll=4)  # speed only
ALGO_DEFAULTS["sac_her"] = dict(ALGO_DEFAULTS["sac"], her_ratio=0.5)
ALGO_DEFAULTS["td3_her"] = dict(ALGO_DEFAULTS["td3"], her_ratio=0.5)
BASELINES = ("sac", "sac_her", "td3", "td3_her")
CONTRASTIVE_FLAGS = ("ablation", "goal_sampling", "energy", "contrastive_loss", "logsumexp_penalty",
                     "intermediate_dim", "repr_dim", "energy_matmul")


def validate(args: Args, env: envs_lib.GoalEnv) -> Args:
    """Check flag combinations right after parsing (every message names the flag), fill each
    algorithm's defaults and resolve every "auto": the rest of the file reads resolved flags."""
    args = dataclasses.replace(args, episode_length=args.episode_length or env.episode_length)
    errors = algo_flag_errors(args)
    args = dataclasses.replace(args, **{k: v for k, v in ALGO_DEFAULTS[args.algo].items() if getattr(args, k) is None})
    errors += baseline_errors(args) + shape_errors(args) + run_errors(args) + task_errors(args, env)
    if errors:
        raise ValueError("invalid arguments:\n  " + "\n  ".join(errors))
    # "auto" resolved once, here: the physics the env was built with, the GPU options measured
    # fastest for this task on it, the family's energy
    args = with_gpu_defaults(dataclasses.replace(args, backend=env.backend))
    if args.energy == "auto" and args.algo not in BASELINES:
        args = dataclasses.replace(args, energy=env.energy)
    return args


def algo_flag_errors(args: Args) -> list:
    """Flags the chosen --algo never reads, given anyway."""
    errors, defaults = [], ALGO_DEFAULTS[args.algo]
    for name in ("tau", "policy_delay", "exploration_noise", "smoothing_noise", "noise_clip", "her_ratio"):
        if getattr(args, name) is not None and name not in defaults:
            errors.append(f"{cli_flag(name)} {getattr(args, name)} is not used by --algo {args.algo}")
    if args.algo in BASELINES:
        unread = {n: "a contrastive (hcrl/crl) flag" for n in CONTRASTIVE_FLAGS}
        if "policy_delay" in defaults:  # td3 has no entropy temperature
            unread["alpha_lr"] = "an entropy-temperature flag"
        for name, what in unread.items():
            if getattr(args, name) != Args.__dataclass_fields__[name].default:
                errors.append(f"{cli_flag(name)} {getattr(args, name)} is {what}; --algo {args.algo} does not use it")
    if args.algo == "crl" and args.ablation != "none":
        errors.append(f"--ablation {args.ablation} is an HCRL ablation; --algo crl has one stage")
    if args.algo == "crl" and args.goal_sampling != "future":
        errors.append("--goal-sampling fixed is defined for HCRL's stage 2; --algo crl uses future")
    if args.goal_sampling == "fixed" and args.contrastive_loss == "infonce_bwd":
        errors.append("--contrastive-loss infonce_bwd normalises over goals for each (s, a): the earlier (s, a) "
                      "that --goal-sampling fixed adds as negatives would never reach it; use infonce (each "
                      "goal's softmax over its (s, a) candidates), infonce_sym or sigmoid")
    if args.goal_sampling == "fixed" and args.ablation == "state_goal":
        errors.append("--goal-sampling fixed pairs goals with later (s, a); --ablation state_goal has no action")
    return errors


def task_errors(args: Args, env: envs_lib.GoalEnv) -> list:
    """Flags the chosen task cannot honour."""
    if args.goal_sampling == "fixed" and env.goal_moves:
        return [f"--goal-sampling fixed pairs an episode's commanded goal with its later (s, a), which needs a "
                f"goal that stays put; {env.name}'s commanded goal moves within an episode (use future)"]
    return []


def baseline_errors(args: Args) -> list:
    """The ranges of the TD baselines' own flags, once their defaults are filled."""
    own, errors = ALGO_DEFAULTS[args.algo], []
    if "tau" in own and not 0.0 < args.tau <= 1.0:
        errors.append(f"--tau {args.tau} must be in (0, 1]")
    if "her_ratio" in own and not 0.0 <= args.her_ratio <= 1.0:
        errors.append(f"--her-ratio {args.her_ratio} must be in [0, 1]")
    if "policy_delay" in own and args.policy_delay < 1:
        errors.append(f"--policy-delay {args.policy_delay} must be at least 1")
    for name in ("exploration_noise", "smoothing_noise", "noise_clip"):
        if name in own and getattr(args, name) < 0:
            errors.append(f"{cli_flag(name)} {getattr(args, name)} must be >= 0")
    return errors


def shape_errors(args: Args) -> list:
    """Sizes, the replay's and the minibatches' arithmetic, the devices they are split over."""
    ep_len, errors = args.episode_length, []
    for name in ("num_envs", "num_eval_envs", "batch_size", "unroll_length", "num_evals", "num_seeds",
                 "total_env_steps", "intermediate_dim", "repr_dim", "hidden_dim", "max_replay_size",
                 "update_unroll", "num_devices"):
        if getattr(args, name) <= 0:
            errors.append(f"{cli_flag(name)} {getattr(args, name)} must be positive")
    if ep_len < 2:
        errors.append(f"--episode-length {ep_len} must be at least 2 (a state needs a future)")
    elif (args.num_envs * (ep_len - 1)) % args.batch_size:
        errors.append(f"--batch-size {args.batch_size} must divide num_envs * (episode_length - 1)"
                      f" = {args.num_envs} * {ep_len - 1}")
    if args.min_replay_size < 2:
        errors.append(f"--min-replay-size {args.min_replay_size} must be at least 2")
    if args.max_replay_size < max(args.min_replay_size, args.unroll_length) + args.unroll_length:
        errors.append(f"--max-replay-size {args.max_replay_size} must exceed min-replay-size "
                      f"and unroll-length by at least one unroll ({args.unroll_length})")
    if not 0.0 < args.discounting < 1.0:
        errors.append(f"--discounting {args.discounting} must be in (0, 1)")
    if args.logsumexp_penalty < 0:
        errors.append(f"--logsumexp-penalty {args.logsumexp_penalty} must be >= 0")
    if args.num_devices > len(jax.devices()):
        errors.append(f"--num-devices {args.num_devices}: only {len(jax.devices())} device(s) visible "
                      f"({jax.devices()[0].platform})")
    for name in ("num_envs", "batch_size", "num_eval_envs"):
        if args.num_devices > 0 and getattr(args, name) % args.num_devices:
            errors.append(f"{cli_flag(name)} {getattr(args, name)} must be divisible by "
                          f"--num-devices {args.num_devices}")
    if args.global_negatives and (args.num_devices == 1 or args.algo in BASELINES):
        errors.append("--global-negatives gathers contrastive negatives across devices: it needs "
                      "--num-devices > 1 and --algo hcrl or crl")
    return errors


def run_errors(args: Args) -> list:
    """Checkpoints, progress lines, the time budget, the model to load."""
    errors = []
    for name in ("checkpoint_every", "progress_every"):
        if getattr(args, name) < 0:
            errors.append(f"{cli_flag(name)} {getattr(args, name)} must be >= 0")
    if args.keep_checkpoints < 1:
        errors.append(f"--keep-checkpoints {args.keep_checkpoints} must be at least 1 (the newest)")
    if args.stop_after_seconds is not None and not args.stop_after_seconds > 0:
        errors.append(f"--stop-after-seconds {args.stop_after_seconds} must be positive")
    if args.eval_only and not args.load_model:
        errors.append("--eval-only needs --load-model PATH")
    if args.load_model and not os.path.isfile(args.load_model):
        errors.append(f"--load-model {args.load_model!r}: no such file")
    return errors


# =========================================================================================
# NETWORKS: psi1, psi2, phi1, phi2 and the actor pi (paper symbols)
# =========================================================================================
INIT = nn.initializers.variance_scaling(1 / 3, "fan_in", "uniform")  # U(+-1/sqrt(fan_in))
# --matmul-precision: what each layer's product asks XLA for. JAX's level names are not
# arithmetics ("bfloat16" is its DEFAULT level, which is TF32 on an H100), so bf16 products are
# asked for by their dot algorithm.
MATMUL_PRECISION = {"default": None, "float32": jax.lax.Precision.HIGHEST,
                    "bf16": jax.lax.DotAlgorithmPreset.BF16_BF16_F32}


class MLP(nn.Module):
    out_dim: int
    hidden_dim: int = 256
    n_hidden: int = 2
    layer_norm: bool = False
    precision: Any = None  # MATMUL_PRECISION's

    @nn.compact
    def __call__(self, x):
        for _ in range(self.n_hidden):
            x = nn.Dense(self.hidden_dim, kernel_init=INIT, precision=self.precision)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.swish(x)
        return nn.Dense(self.out_dim, kernel_init=INIT, precision=self.precision)(x)


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class Actor(nn.Module):
    """pi(a | s, g): tanh-Gaussian; log-std squashed into (-5, 2)."""

    action_dim: int
    hidden_dim: int = 256
    n_hidden: int = 2
    precision: Any = None

    @nn.compact
    def __call__(self, obs):
        h = MLP(2 * self.action_dim, self.hidden_dim, self.n_hidden, precision=self.precision)(obs)
        mean, raw = jnp.split(h, 2, axis=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw) + 1)
        return mean, log_std


def sample_action(mean, log_std, key, normal=jax.random.normal):
    """Reparameterised a = tanh(mean + std * eps) and log pi(a) with the tanh correction.
    normal(key, shape) draws eps (on several devices: this device's rows of one global draw)."""
    eps = normal(key, mean.shape)
    u = mean + jnp.exp(log_std) * eps
    a = jnp.tanh(u)
    log_prob = -0.5 * eps**2 - log_std - 0.5 * jnp.log(2 * jnp.pi) - jnp.log(1 - a**2 + 1e-6)
    return a, log_prob.sum(-1)


class Nets(NamedTuple):
    psi1: MLP  # (s, a) -> R^intermediate   (CRL: psi(s, a) -> R^repr)
    psi2: MLP  # s' -> R^intermediate
    phi1: MLP  # R^intermediate -> R^repr
    phi2: MLP  # g -> R^repr                (CRL: phi(g))
    actor: Actor
    q: Optional[MLP] = None  # the TD baselines' Q(o, a) -> R, one module for both twins q1, q2


def make_nets(args: Args, action_dim: int) -> Nets:
    precision = MATMUL_PRECISION[args.matmul_precision]
    enc = dict(hidden_dim=args.hidden_dim, n_hidden=args.n_hidden, layer_norm=args.layer_norm, precision=precision)
    first = args.intermediate_dim if args.algo == "hcrl" else args.repr_dim  # CRL's psi maps to the goal space
    return Nets(MLP(first, **enc), MLP(args.intermediate_dim, **enc), MLP(args.repr_dim, **enc),
                MLP(args.repr_dim, **enc), Actor(action_dim, args.hidden_dim, args.n_hidden, precision),
                MLP(1, **enc) if args.algo in BASELINES else None)


def sa(s, a):
    return jnp.concatenate([s, a], axis=-1)


# =========================================================================================
# ENERGIES AND INFONCE: f(x, y), the logits matrix, the contrastive losses, the penalty
# =========================================================================================
def pair_energy(kind: str, x, y):
    """f(x, y) over the last axis, broadcasting the rest."""
    if kind == "norm":  # -||x - y||_2
        return -jnp.sqrt(jnp.sum((x - y) ** 2, -1) + 1e-6)
    if kind == "l2":  # -||x - y||^2
        return -jnp.sum((x - y) ** 2, -1)
    if kind == "dot":  # x . y
        return jnp.sum(x * y, -1)
    if kind == "cos":  # x . y / (||x|| ||y||), each vector by its own norm
        nx = jnp.linalg.norm(x, axis=-1)
        ny = jnp.linalg.norm(y, axis=-1)
        return jnp.sum(x * y, -1) / (nx * ny + 1e-6)
    raise ValueError(f"--energy {kind!r}: choose norm, l2, dot or cos")


def energy(kind: str, x, y, matmul: bool = False):
    """Logits L_ij = f(x_i, y_j) of shape (len(x), len(y)); positives on the diagonal.
    matmul (--energy-matmul, speed only): the same matrix through one product x y^T."""
    if matmul:
        return matmul_energy(kind, x, y)
    return pair_energy(kind, x[:, None, :], y[None, :, :])


def matmul_energy(kind: str, x, y):
    """energy() from x y^T and the rows' squared norms, ||x - y||^2 = ||x||^2 + ||y||^2 - 2 x.y,
    instead of the (len(x), len(y), D) array of differences, which the forward and backward pass
    each read in full. dot and cos are the same sums in another order. For norm and l2 the
    expansion cancels where x_i is close to y_j, rounding by about float epsilon times
    ||x||^2 + ||y||^2 (even below zero: clamped); the positives on the diagonal, the pairs meant
    to be close, keep their exact distances."""
    xy = jnp.matmul(x, y.T, precision=jax.lax.Precision.HIGHEST)  # full float32: TF32 would lose the norms' digits
    if kind == "dot":
        return xy
    if kind == "cos":
        return xy / (jnp.linalg.norm(x, axis=-1)[:, None] * jnp.linalg.norm(y, axis=-1)[None, :] + 1e-6)
    sq = jnp.maximum(jnp.sum(x**2, -1)[:, None] + jnp.sum(y**2, -1)[None, :] - 2 * xy, 0.0)
    n = min(len(x), len(y))
    diagonal = jnp.pad(jnp.sum((x[:n] - y[:n]) ** 2, -1), (0, len(x) - n))
    sq = jnp.where(jnp.eye(len(x), len(y), dtype=bool), diagonal[:, None], sq)
    if kind == "l2":
        return -sq
    if kind == "norm":
        return -jnp.sqrt(sq + 1e-6)
    raise ValueError(f"--energy {kind!r}: choose norm, l2, dot or cos")


def contrastive_loss(kind: str, logits):
    """Mean contrastive loss of a (B, M) logits matrix, M >= B: row i is an anchor whose positive
    is column i; every other column is a negative, and columns >= B are negatives only (the
    earlier (s, a) of --goal-sampling fixed)."""
    b = logits.shape[0]
    diag = jnp.diagonal(logits)
    if kind == "infonce":  # -(1/B) sum_i [L_ii - lse_j L_ij]: softmax over each row   (Eq. 8/9)
        return -jnp.mean(diag - jax.nn.logsumexp(logits, axis=1))
    if kind == "infonce_bwd":  # -(1/B) sum_j [L_jj - lse_i L_ij]: softmax over each positive's column
        return -jnp.mean(diag - jax.nn.logsumexp(logits[:, :b], axis=0))
    if kind == "infonce_sym":  # the sum of both
        return contrastive_loss("infonce", logits) + contrastive_loss("infonce_bwd", logits)
    if kind == "sigmoid":  # BCE of sigmoid(L) against the identity (the paper's pseudo-code)
        labels = jnp.eye(*logits.shape)
        return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, labels))
    raise ValueError(f"--contrastive-loss {kind!r}")


def logsumexp_penalty(logits):
    """mean_i (lse_j L_ij)^2: keeps the logits from drifting (c = --logsumexp-penalty)."""
    return jnp.mean(jax.nn.logsumexp(logits, axis=1) ** 2)


def critic_objective(loss_kind: str, penalty: float, logits):
    """A stage's whole objective: its contrastive loss plus c times the logsumexp penalty."""
    return contrastive_loss(loss_kind, logits) + penalty * logsumexp_penalty(logits)


def contrastive_metrics(logits):
    b = logits.shape[0]
    diag = jnp.diagonal(logits)
    return {
        "categorical_accuracy": jnp.mean(jnp.argmax(logits, axis=1) == jnp.arange(b)),
        "logits_pos": jnp.mean(diag),
        "logits_neg": (jnp.sum(logits) - jnp.sum(diag)) / (logits.size - b),
    }


def own_rows(x, parts: int = 1):
    """The rows a contrastive loss compares when nothing is gathered: the batch itself."""
    return x


class Contrast(NamedTuple):
    """What the contrastive losses read, resolved from the flags once (contrast_of)."""

    energy: str = "norm"  # f: norm, l2, dot or cos
    loss: str = "infonce"  # contrastive_loss's kind
    penalty: float = 0.1  # c of the logsumexp penalty
    ablation: str = "none"  # Sec. 5.4: none, state_goal (aba-1), stop_grad (aba-2)
    fixed_goals: bool = False  # --goal-sampling fixed (Sec. 4.2)
    two_stage: bool = True  # HCRL; False: CRL's one stage, whose actor scores f(psi(s, a), phi(g))
    # rows -> the rows each anchor is contrasted with: the batch, or with --global-negatives every
    # device's batch (x stacked from `parts` blocks is gathered block by block, keeping their order)
    negatives: Callable = own_rows
    matmul: bool = False  # --energy-matmul: each logits matrix through one product (speed only)


def stage_objective(c: Contrast, x, y):
    """Logits L_ij = f(x_i, y_j) over the contrasted rows; the objective and its metrics."""
    logits = energy(c.energy, c.negatives(x), c.negatives(y), c.matmul)
    return critic_objective(c.loss, c.penalty, logits), contrastive_metrics(logits)


# =========================================================================================
# HCRL: stage 1 (Eq. 8), stage 2 (Eq. 9), the actor (Eq. 13) and the temperature
# =========================================================================================
class Batch(NamedTuple):
    """One minibatch (sample_batch draws it): pairs from one trajectory, negatives in-batch."""

    s: jax.Array  # s_t (state part)
    a: jax.Array  # a_t, the behaviour action
    s_future: jax.Array  # s_{t'}, t' > t in the same episode, P(t' = t + k) ~ gamma^k
    a_future: jax.Array  # a_{t'} (--goal-sampling fixed: the later (s, a))
    g: jax.Array  # hindsight goal: achieved goal of s_{t'}
    g_cmd: jax.Array  # the goal the episode was commanded with


def stage1_loss(critic, nets: Nets, c: Contrast, b: Batch):
    """Eq. (8): L1 = InfoNCE over L_ij = f(psi1(s_i, a_i), psi2(s'_j)) plus the logsumexp
    penalty: (s, a) against the future states of its trajectory. Reaches psi1 and psi2 only."""
    x = nets.psi1.apply(critic["psi1"], sa(b.s, b.a))
    y = nets.psi2.apply(critic["psi2"], b.s_future)
    return stage_objective(c, x, y)


def stage2_loss(critic, nets: Nets, c: Contrast, b: Batch):
    """Eq. (9): L2 = InfoNCE over L_ij = f(phi1(psi1(s_i, a_i)), phi2(g_j)) plus the penalty:
    the stage-1 representation against goals. The gradient reaches psi1 as well as phi1 and
    phi2 (Sec. 4.2, Prop. 2). Variants: --ablation state_goal (aba-1) puts psi2(s_i) for
    psi1(s_i, a_i); stop_grad (aba-2) stops the gradient into psi1; --goal-sampling fixed is
    fixed_goal_stage2_loss."""
    if c.fixed_goals:
        return fixed_goal_stage2_loss(critic, nets, c, b)
    if c.ablation == "state_goal":  # aba-1: the current state, no action
        z = nets.psi2.apply(critic["psi2"], b.s)
    else:
        z = nets.psi1.apply(critic["psi1"], sa(b.s, b.a))
    if c.ablation == "stop_grad":
        z = jax.lax.stop_gradient(z)
    x = nets.phi1.apply(critic["phi1"], z)
    y = nets.phi2.apply(critic["phi2"], b.g)
    return stage_objective(c, x, y)


def fixed_goal_stage2_loss(critic, nets: Nets, c: Contrast, b: Batch):
    """Eq. (9) for tasks whose goal does not change along a trajectory (Sec. 4.2, last paragraph,
    as we read it): the commanded goal is the positive of a LATER (s, a) of its trajectory, and
    the EARLIER (s, a) of the same trajectory and every other trajectory's (s, a) are negatives.
    So each goal is the anchor and its softmax runs over its (s, a) candidates: the logits are
    goals x [later; earlier], the transpose of f(phi1(psi1([later; earlier])), phi2(g_cmd))."""
    z = nets.psi1.apply(critic["psi1"], jnp.concatenate([sa(b.s_future, b.a_future), sa(b.s, b.a)]))
    if c.ablation == "stop_grad":
        z = jax.lax.stop_gradient(z)
    x = nets.phi1.apply(critic["phi1"], z)
    y = nets.phi2.apply(critic["phi2"], b.g_cmd)
    logits = energy(c.energy, c.negatives(x, 2), c.negatives(y), c.matmul)  # [later; earlier] x goals
    logits = logits.T  # rows: goals (the anchors); columns: their (s, a) candidates
    return critic_objective(c.loss, c.penalty, logits), contrastive_metrics(logits)


def crl_loss(critic, nets: Nets, c: Contrast, b: Batch):
    """CRL, Eqs. (6-7): one stage, InfoNCE over L_ij = f(psi(s_i, a_i), phi(g_j))."""
    x = nets.psi1.apply(critic["psi1"], sa(b.s, b.a))
    y = nets.phi2.apply(critic["phi2"], b.g)
    return stage_objective(c, x, y)


def score(critic, nets: Nets, c: Contrast, s, a, g):
    """What the actor climbs, per pair: f(phi1(psi1(s, a)), phi2(g)) (CRL: f(psi(s, a), phi(g)))."""
    x = nets.psi1.apply(critic["psi1"], sa(s, a))
    if c.two_stage:
        x = nets.phi1.apply(critic["phi1"], x)
    return pair_energy(c.energy, x, nets.phi2.apply(critic["phi2"], g))


def actor_loss(actor_params, critic, log_alpha, nets: Nets, c: Contrast, s, g, key, normal=jax.random.normal):
    """Eq. (13): mean_i [alpha log pi(a'_i|s_i, g_i) - f(phi1(psi1(s_i, a'_i)), phi2(g_i))],
    a'_i ~ pi(.|s_i, g_i) reparameterised; the critic is a constant here, so only the actor moves."""
    mean, log_std = nets.actor.apply(actor_params, jnp.concatenate([s, g], -1))
    a, log_prob = sample_action(mean, log_std, key, normal)
    q = score(jax.lax.stop_gradient(critic), nets, c, s, a, g)
    loss = jnp.mean(jnp.exp(log_alpha) * log_prob - q)
    return loss, log_prob


def alpha_loss(log_alpha, log_prob, target_entropy):
    """SAC's temperature: raise alpha when the entropy -log pi is below the target (-0.5 action_dim)."""
    return jnp.exp(log_alpha) * jnp.mean(jax.lax.stop_gradient(-log_prob - target_entropy))


# =========================================================================================
# ALGORITHM 1: the critic's stages, then the actor and the temperature, per minibatch
# =========================================================================================
class Stage(NamedTuple):
    """One step of the critic, with its own Adam over exactly the encoders its loss reaches: an
    encoder it does not reach has zero gradient and a zero Adam step, so leaving it out changes
    nothing but the kernel count (test: the gradients themselves)."""

    name: str  # its Adam state's key in TrainState.opt
    loss: Callable  # (critic, nets, Contrast, Batch) -> (loss, metrics)
    moves: Tuple[str, ...]  # the encoders its gradient reaches
    loss_metric: str  # the loss's name in the logs
    prefix: str  # of its other metrics' names


def critic_stages(c: Contrast) -> Tuple[Stage, ...]:
    """HCRL: stage 1 (Eq. 8) then stage 2 (Eq. 9). CRL: its one stage."""
    if not c.two_stage:
        return (Stage("stage1", crl_loss, ("psi1", "phi2"), "critic_loss", ""),)
    first = {"state_goal": ("psi2",), "stop_grad": ()}.get(c.ablation, ("psi1",))
    return (Stage("stage1", stage1_loss, ("psi1", "psi2"), "stage1_loss", "stage1_"),
            Stage("stage2", stage2_loss, first + ("phi1", "phi2"), "stage2_loss", "stage2_"))


class Adam(NamedTuple):
    """An Adam whose step first averages the gradients over the devices (identity on one)."""

    tx: optax.GradientTransformation
    sync: Callable = lambda grads: grads

    def init(self, params):
        return self.tx.init(params)

    def step(self, params, grads, state):
        """One descent step: (params moved by Adam(mean of grads), Adam's new state)."""
        upd, state = self.tx.update(self.sync(grads), state)
        return optax.apply_updates(params, upd), state


def update(carry, batch_and_key, *, stages, nets: Nets, c: Contrast, adam, target_entropy, normal):
    """Algorithm 1 on one minibatch: each critic stage in order (HCRL: Eq. 8, then Eq. 9 on the
    critic that stage 1 left), then the actor (Eq. 13) on the updated critic, then alpha.
    carry: (params, opt); returns ((params, opt), metrics)."""
    (params, opt), (b, key) = carry, batch_and_key
    opt, critic, metrics = dict(opt), params["critic"], {}
    for stage in stages:
        moved = {n: critic[n] for n in stage.moves}  # the rest of the critic is a constant here
        (loss, m), grads = jax.value_and_grad(
            lambda moved: stage.loss({**critic, **moved}, nets, c, b), has_aux=True)(moved)
        moved, opt[stage.name] = adam["critic"].step(moved, grads, opt[stage.name])
        critic = {**critic, **moved}
        metrics.update({stage.loss_metric: loss, **{stage.prefix + k: v for k, v in m.items()}})

    # ACTOR AND ALPHA, on the critic its stages just moved; the goal the stages paired (s, a) with
    g = b.g_cmd if c.fixed_goals else b.g
    (a_loss, log_prob), grads = jax.value_and_grad(actor_loss, has_aux=True)(
        params["actor"], critic, params["log_alpha"], nets, c, b.s, g, key, normal)
    actor, opt["actor"] = adam["actor"].step(params["actor"], grads, opt["actor"])
    al_loss, grads = jax.value_and_grad(alpha_loss)(params["log_alpha"], log_prob, target_entropy)
    log_alpha, opt["alpha"] = adam["alpha"].step(params["log_alpha"], grads, opt["alpha"])
    metrics.update({"actor_loss": a_loss, "alpha_loss": al_loss, "entropy": -jnp.mean(log_prob),
                    "alpha": jnp.exp(log_alpha)})
    return ({"critic": critic, "actor": actor, "log_alpha": log_alpha}, opt), metrics


# =========================================================================================
# DEVICES AND SEEDS: data parallel over a 1-D mesh, vmap over seeds (one of each: identities)
# =========================================================================================
AXIS = "devices"  # the mesh axis that envs, replay and minibatch rows are split over
SEEDS = "seeds"  # the vmap axis of --num-seeds (over_seeds)


class Devices(NamedTuple):
    """One device's share of a data-parallel run. Randomness is always drawn for the whole
    (every env, every row) from the replicated key and then sliced, so N devices compute what
    one device computes: --global-negatives makes the losses match too (test: one vs two)."""

    n: int = 1
    global_negatives: bool = False
    seeds: bool = False  # under over_seeds' vmap of several seeds

    def index(self):
        return jax.lax.axis_index(AXIS) if self.n > 1 else 0

    def rows(self, x, axis: int = 0):
        """This device's block of an array that every device holds whole."""
        if self.n == 1:
            return x
        k = x.shape[axis] // self.n
        return jax.lax.dynamic_slice_in_dim(x, self.index() * k, k, axis)

    def split(self, key, n_local: int):
        """Keys of this device's n_local items out of n_local * n (env resets, eval episodes)."""
        return self.rows(jax.random.split(key, n_local * self.n))

    def normal(self, key, shape):
        """This device's rows of one normal draw of shape (n * shape[0], ...)."""
        return self.rows(jax.random.normal(key, (shape[0] * self.n,) + tuple(shape[1:])))

    def gather(self, x, axis: int = 0):
        """Every device's blocks of x, in device order along `axis`."""
        return jax.lax.all_gather(x, AXIS, axis=axis, tiled=True) if self.n > 1 else x

    def mean(self, tree):
        return jax.lax.pmean(tree, AXIS) if self.n > 1 else tree

    def negatives(self, x, parts: int = 1):
        """Contrast.negatives: with --global-negatives every device's rows, so the logits (and
        the loss) are the one-device ones; x stacked from `parts` blocks is gathered block by block."""
        if not self.global_negatives:
            return x
        return jnp.concatenate([self.gather(h) for h in jnp.split(x, parts)])

    def take(self, x, row, env_idx):
        """x[row, env_idx] for GLOBAL env indices, where x holds this device's envs only: each
        device fills the rows it owns, and a psum assembles them (a minibatch is small)."""
        if self.n == 1:
            return x[row, env_idx]
        n_local = x.shape[1]
        local = env_idx - self.index() * n_local
        own = ((local >= 0) & (local < n_local)).reshape(local.shape + (1,) * (x.ndim - 2))
        v = jnp.where(own, x[row, jnp.clip(local, 0, n_local - 1)], 0)
        return jax.lax.psum(v.astype(jnp.int32), AXIS) > 0 if x.dtype == bool else jax.lax.psum(v, AXIS)


SINGLE = Devices()


def devices(args: Args) -> Devices:
    return Devices(args.num_devices, args.global_negatives, args.num_seeds > 1)


def over_seeds(f, num_seeds: int):
    """f over a leading seed axis: vmap (named SEEDS, which env_step's reset decision reduces
    over) for several seeds; a single seed runs unbatched, the axis dropped and restored."""
    if num_seeds > 1:
        return jax.vmap(f, axis_name=SEEDS)
    return lambda *xs: jax.tree.map(lambda y: y[None], f(*jax.tree.map(lambda x: x[0], xs)))


def mesh(num_devices: int):
    return jax.sharding.Mesh(np.array(jax.devices()[:num_devices]), (AXIS,))


def over_devices(f, num_devices: int, in_specs, out_specs):
    """f as one program per device (shard_map over the first num_devices devices, the specs
    saying which arguments are split over them). One device: f itself, so a one-GPU run
    compiles exactly what it would without this function."""
    if num_devices == 1:
        return f
    # check_vma off: gradients stay per device (like pmap) and are averaged explicitly
    return jax.shard_map(f, mesh=mesh(num_devices), in_specs=in_specs, out_specs=out_specs, check_vma=False)


def on_devices(f, tree, specs, num_devices: int):
    """f(leaf, sharding) over a tree (a TrainState, the eval keys), each leaf with the sharding a
    fresh run's leaf has: on the first device, or split over num_devices as specs say."""
    if num_devices == 1:
        one = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        return jax.tree.map(lambda x: f(x, one), tree)
    m = mesh(num_devices)
    return jax.tree.map(lambda spec, sub: jax.tree.map(lambda x: f(x, jax.sharding.NamedSharding(m, spec)), sub),
                        specs, tree, is_leaf=lambda s: isinstance(s, jax.sharding.PartitionSpec))


def place(tree, specs, num_devices: int):
    """A host tree put on the devices as a fresh one is (split as specs say)."""
    return on_devices(jax.device_put, tree, specs, num_devices)


def shapes(tree, specs, num_devices: int):
    """The shapes, dtypes and shardings a tree will have once placed: what a program compiles
    from before the arrays exist (jax.eval_shape's tree, the eval keys)."""
    return on_devices(lambda x, sharding: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding),
                      tree, specs, num_devices)


# =========================================================================================
# ENVS: the goal-env glue (vmap, episode counter, auto-reset with a fresh start and goal)
# =========================================================================================
class EnvState(NamedTuple):
    inner: Any  # the task's brax State, batched over envs
    t: jax.Array  # step within the episode
    ep: jax.Array  # episode id per env: replay keeps episodes apart with it


class Transition(NamedTuple):
    obs: jax.Array  # o_t = concat(s_t, g)
    action: jax.Array
    ep: jax.Array
    next_obs: jax.Array  # o_{t+1} before any auto-reset
    terminated: jax.Array  # the task ended the episode (e.g. the ant fell)
    truncated: jax.Array  # time limit, not a failure


def env_reset(env, key, num_envs, dev: Devices = SINGLE) -> EnvState:
    """num_envs: this device's envs."""
    inner = jax.vmap(env.reset)(dev.split(key, num_envs))
    zeros = jnp.zeros(num_envs, jnp.int32)
    return EnvState(inner, zeros, zeros)


def env_step(env, episode_length, es: EnvState, action, key, dev: Devices = SINGLE):
    """One vmapped step; finished envs restart with a new start and a new goal."""
    nxt = jax.vmap(env.step)(es.inner, action)
    t = es.t + 1
    terminated = nxt.done > 0
    truncated = (t >= episode_length) & ~terminated
    done = terminated | truncated
    tr = Transition(es.inner.obs, action, es.ep, nxt.obs, terminated, truncated)

    def reset_done(nxt):
        fresh = jax.vmap(env.reset)(dev.split(key, done.shape[0]))
        pick = lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)
        return jax.tree.map(pick, fresh, nxt)

    # skip the reset when no env ended. Under the seeds' vmap a per-seed predicate would turn the
    # cond into a select that resets at every step; one decision for all seeds keeps the branch
    any_done = done.any()
    if dev.seeds:
        any_done = jax.lax.pmax(any_done.astype(jnp.int32), SEEDS) > 0
    inner = jax.lax.cond(any_done, reset_done, lambda n: n, nxt)
    es = EnvState(inner, jnp.where(done, 0, t), es.ep + done.astype(jnp.int32))
    return es, tr


# =========================================================================================
# REPLAY BUFFER: a ring of per-env timelines; future states drawn directly (truncated geometric)
# =========================================================================================
class Buffer(NamedTuple):
    data: Dict[str, jax.Array]  # each (capacity, num_envs, ...); across devices: this device's
    # envs, except "ep" (episode ids), which every device keeps for all envs so it can sample
    ptr: jax.Array  # next row to write
    size: jax.Array  # rows written, <= capacity


def buffer_init(capacity: int, template: Dict[str, jax.Array]) -> Buffer:
    data = {k: jnp.zeros((capacity,) + v.shape, v.dtype) for k, v in template.items()}
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def buffer_insert(buf: Buffer, rows: Dict[str, jax.Array]) -> Buffer:
    """Write (U, num_envs, ...) rows at ptr; the oldest rows are overwritten, nothing shifts."""
    cap = next(iter(buf.data.values())).shape[0]
    n = next(iter(rows.values())).shape[0]
    idx = (buf.ptr + jnp.arange(n)) % cap
    data = {k: buf.data[k].at[idx].set(rows[k]) for k in buf.data}
    return Buffer(data, (buf.ptr + n) % cap, jnp.minimum(buf.size + n, cap))


def buffer_row(buf: Buffer, i):
    """Physical row of logical index i (0 = oldest row still stored)."""
    cap = buf.data["ep"].shape[0]
    return (buf.ptr - buf.size + i) % cap


def truncated_geometric(key, gamma, k_max):
    """k in {1..k_max} with P(k) ~ gamma^k, by inverting the CDF (k_max >= 1)."""
    u = jax.random.uniform(key, k_max.shape)
    tail = 1.0 - gamma ** k_max.astype(jnp.float32)
    k = 1 + jnp.floor(jnp.log1p(-u * tail) / jnp.log(gamma)).astype(jnp.int32)
    return jnp.clip(k, 1, k_max)


def sample_future_indices(buf: Buffer, key, batch_size: int, gamma: float):
    """(env, t, t'): t uniform over stored steps that have a later step in their episode,
    t' = t + k with k ~ truncated geometric up to the episode's last stored step."""
    ep = buf.data["ep"]
    cap, num_envs = ep.shape
    k_env, k_t, k_off = jax.random.split(key, 3)
    env_idx = jax.random.randint(k_env, (batch_size,), 0, num_envs)

    def draw(key):
        return jax.random.randint(key, (batch_size,), 0, buf.size - 1)  # logical t, never the newest

    def has_future(t):
        return ep[buffer_row(buf, t), env_idx] == ep[buffer_row(buf, t + 1), env_idx]

    def redraw(carry):  # rejection keeps t uniform over valid steps (episode ends are rare)
        t, key, n = carry
        key, sub = jax.random.split(key)
        t = jnp.where(has_future(t), t, draw(sub))
        return t, key, n + 1

    k_t, sub = jax.random.split(k_t)
    t, _, _ = jax.lax.while_loop(
        lambda c: (~has_future(c[0])).any() & (c[2] < 100), redraw, (draw(sub), k_t, 0))

    # last logical index of t's episode: ep is nondecreasing along logical time, so bisect
    ep_t = ep[buffer_row(buf, t), env_idx]

    def bisect(_, lohi):
        lo, hi = lohi
        mid = (lo + hi + 1) // 2
        same = ep[buffer_row(buf, mid), env_idx] == ep_t
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid - 1)

    lo, _ = jax.lax.fori_loop(0, int(math.ceil(math.log2(cap))) + 1, bisect,
                              (t + 1, jnp.full_like(t, buf.size - 1)), unroll=True)
    k = truncated_geometric(k_off, gamma, lo - t)
    return env_idx, buffer_row(buf, t), buffer_row(buf, t + k)


def sample_batch(buf: Buffer, key, batch_size: int, gamma: float, state_dim: int, achieved_goal,
                 dev: Devices = SINGLE) -> Batch:
    """The whole batch on every device (indices from the replicated key and the replicated
    episode ids; rows fetched from whichever device holds their env). achieved_goal: the task's
    goal map (obs -> goal), so a hindsight goal lies in the goal space even where a goal is not
    a slice of the state (a region's code)."""
    env_idx, row, row_f = sample_future_indices(buf, key, batch_size, gamma)
    take = lambda name, r: dev.take(buf.data[name], r, env_idx)  # noqa: E731
    obs, obs_f = take("obs", row), take("obs", row_f)
    return Batch(
        s=obs[:, :state_dim], a=take("action", row),
        s_future=obs_f[:, :state_dim], a_future=take("action", row_f),
        g=achieved_goal(obs_f), g_cmd=obs[:, state_dim:])


# =========================================================================================
# TRAINER: an algorithm's record, and the epoch around it (collect, sample, update, evaluate)
# =========================================================================================
class Algorithm(NamedTuple):
    """What an algorithm contributes to the trainer; the env glue, the replay, the epochs and
    the evaluation around it are shared (ALGORITHMS, after the baselines, names them)."""

    nets: Nets
    init: Callable  # five keys (psi1, psi2, phi1, phi2, actor) -> (params, opt)
    sample: Callable  # (buffer, key, rows) -> one batch of that many rows
    update: Callable  # ((params, opt), (batch, key)) -> ((params, opt), metrics): one minibatch
    act: Callable  # (actor_params, obs, key) -> action: the behaviour policy (collect, sampled eval)
    replay: Tuple[str, ...] = ()  # Transition fields the replay keeps beyond obs, action and ep


def contrast_of(args: Args, dev: Optional[Devices] = None) -> Contrast:
    dev = devices(args) if dev is None else dev
    return Contrast(args.energy, args.contrastive_loss, args.logsumexp_penalty, args.ablation,
                    args.goal_sampling == "fixed", args.algo == "hcrl", dev.negatives, args.energy_matmul)


def adams(args: Args, dev: Devices) -> Dict[str, Adam]:
    """--flat-adam: each Adam works on its parameters raveled into one vector (fewer kernels)."""
    tx = (lambda lr: optax.flatten(optax.adam(lr))) if args.flat_adam else optax.adam
    return {"critic": Adam(tx(args.critic_lr), dev.mean), "actor": Adam(tx(args.actor_lr), dev.mean),
            "alpha": Adam(tx(args.alpha_lr), dev.mean)}


def contrastive_init(keys, *, env, nets: Nets, stages, adam, intermediate_dim: int):
    """The critic is the encoders its stages move (HCRL: psi1, psi2, phi1, phi2; CRL: psi1 and
    phi2, its psi and phi); the actor; log alpha = 0; an Adam state per stage, actor and alpha."""
    k_psi1, k_psi2, k_phi1, k_phi2, k_actor = keys
    goal_dim = env.goal_dim
    inputs = {"psi1": (k_psi1, env.state_dim + env.action_size), "psi2": (k_psi2, env.state_dim),
              "phi1": (k_phi1, intermediate_dim), "phi2": (k_phi2, goal_dim)}
    moved = {n for stage in stages for n in stage.moves}
    critic = {n: getattr(nets, n).init(k, jnp.zeros((1, dim))) for n, (k, dim) in inputs.items() if n in moved}
    params = {"critic": critic, "actor": nets.actor.init(k_actor, jnp.zeros((1, env.state_dim + goal_dim))),
              "log_alpha": jnp.zeros(())}
    opt = {**{stage.name: adam["critic"].init({n: critic[n] for n in stage.moves}) for stage in stages},
           "actor": adam["actor"].init(params["actor"]), "alpha": adam["alpha"].init(params["log_alpha"])}
    return params, opt


def contrastive(args: Args, env: envs_lib.GoalEnv, dev: Devices) -> Algorithm:
    """HCRL (two stages) or CRL (one): the path above, with future states and hindsight goals."""
    c, nets, adam = contrast_of(args, dev), make_nets(args, env.action_size), adams(args, dev)
    stages = critic_stages(c)
    return Algorithm(
        nets=nets,
        init=functools.partial(contrastive_init, env=env, nets=nets, stages=stages, adam=adam,
                               intermediate_dim=args.intermediate_dim),
        sample=lambda buf, key, n: sample_batch(buf, key, n, args.discounting, env.state_dim, env.achieved_goal, dev),
        update=functools.partial(update, stages=stages, nets=nets, c=c, adam=adam,
                                 target_entropy=-0.5 * env.action_size, normal=dev.normal),
        act=lambda actor, obs, key: sample_action(*nets.actor.apply(actor, obs), key, dev.normal)[0])


class TrainState(NamedTuple):
    params: Dict[str, Any]  # actor, critic {psi1, psi2, phi1, phi2}, log_alpha
    opt: Dict[str, Any]  # one Adam per stage, so each stage moves only what its loss reaches
    buffer: Buffer
    env: EnvState
    key: jax.Array


class Train(NamedTuple):
    """The pure functions of a run; state is always passed explicitly."""

    init: Any  # key -> TrainState
    prefill: Any  # (TrainState, num_unrolls) -> TrainState
    update: Any  # ((params, opt), (batch, key)) -> ((params, opt), metrics): one minibatch (Algorithm 1)
    update_loop: Any  # ((params, opt), (batches, keys)) -> ((params, opt), metrics): a step's updates
    train_epoch: Any  # (TrainState, num_steps) -> (TrainState, metrics per training step)
    evaluate: Any  # (actor_params, key) -> eval metrics
    nets: Nets
    updates_per_step: int
    specs: Any  # a TrainState of PartitionSpecs: what is split over devices (after the seed axis)


def make_train(args: Args, env: envs_lib.GoalEnv) -> Train:
    """The run's functions around args.algo's record: a training step collects one unroll per
    env, then draws every minibatch of the step at once (one sampler launch) and scans the
    algorithm's update over them."""
    dev = devices(args)
    algo = ALGORITHMS[args.algo](args, env, dev)
    updates_per_step = args.num_envs * (args.episode_length - 1) // args.batch_size
    collect = make_collect(args, env, algo, dev)
    update_loop = make_update_loop(args, algo.update)

    def prefill(ts: TrainState, num_unrolls: int) -> TrainState:
        return jax.lax.scan(lambda ts, _: (collect(ts)[0], None), ts, None, num_unrolls)[0]

    no_goal = no_goal_fraction(args, env)

    def training_step(ts: TrainState, _):
        ts, _ = collect(ts)
        key, k_batch, k_update = jax.random.split(ts.key, 3)
        b = algo.sample(ts.buffer, k_batch, updates_per_step * args.batch_size)
        b = jax.tree.map(lambda x: dev.rows(x.reshape((updates_per_step, args.batch_size) + x.shape[1:]), 1), b)
        (params, opt), metrics = update_loop((ts.params, ts.opt), (b, jax.random.split(k_update, updates_per_step)))
        if no_goal is not None:
            metrics = {**metrics, "hindsight_no_goal": no_goal(b)}
        return ts._replace(params=params, opt=opt, key=key), dev.mean(metrics)

    def train_epoch(ts: TrainState, num_steps: int, report=None):
        """One jitted epoch: num_steps x (collect an unroll, then updates_per_step updates).
        Metrics come back per training step, so a NaN can be traced to its step. report(i, x):
        a host callback after every --progress-every-th training step i (progress lines); None
        compiles none, so the epoch is the same program as without progress."""
        if report is None:
            return jax.lax.scan(training_step, ts, None, num_steps)

        def step_and_report(ts, i):
            ts, metrics = training_step(ts, None)
            # the step's actor loss as an operand: the callback runs once the step's updates are done
            jax.lax.cond((i + 1) % args.progress_every == 0,
                         lambda: jax.debug.callback(report, i, metrics["actor_loss"]), lambda: None)
            return ts, metrics

        return jax.lax.scan(step_and_report, ts, jnp.arange(num_steps))

    return Train(make_init(args, env, algo, dev), prefill, algo.update, update_loop, train_epoch,
                 make_evaluate(args, env, algo, dev), algo.nets, updates_per_step, state_specs(algo))


def no_goal_fraction(args: Args, env):
    """For a region task (Sec. 1's argument), a function of a training step's batch: the fraction
    of its hindsight goals that name no region (the zero goal). A minibatch whose positives all
    hold the zero goal gives CRL's critic identical columns, so no signal, while HCRL's stage 1
    still contrasts future states. None for a point-goal task, for --goal-sampling fixed (stage
    2's positives are the commanded goals) and for SAC and TD3 without HER or at --her-ratio 0
    (no hindsight goals); under HER only the relabelled rows count (TDBatch: g sits in obs). With
    --num-devices, the mean of each device's rows."""
    if not isinstance(env, envs_lib.RegionGoals) or args.goal_sampling == "fixed":
        return None
    if args.algo in BASELINES:
        if not args.her_ratio:
            return None
        goals = lambda b: (b.obs[..., env.state_dim:], b.relabelled)  # noqa: E731
    else:
        goals = lambda b: (b.g, jnp.ones(b.g.shape[:-1], bool))  # noqa: E731

    def fraction(b):
        g, counted = goals(b)
        none = (env.region_of(g) < 0) & counted
        return jnp.sum(none) / jnp.maximum(jnp.sum(counted), 1)

    return fraction


def make_init(args: Args, env, algo: Algorithm, dev: Devices):
    local_envs = args.num_envs // dev.n

    def init(key) -> TrainState:
        *k_nets, k_env, key = jax.random.split(key, 7)
        params, opt = algo.init(k_nets)
        env_state = env_reset(env, k_env, local_envs, dev)
        obs = env_state.inner.obs[0]
        row = {"obs": obs, "action": jnp.zeros(env.action_size), "ep": env_state.ep[0], "next_obs": obs,
               "terminated": jnp.zeros((), bool)}
        # per row: this device's envs, but the episode ids of every env (the sampler needs them)
        template = {k: jnp.broadcast_to(row[k], (args.num_envs if k == "ep" else local_envs,) + row[k].shape)
                    for k in sorted(("obs", "action", "ep") + algo.replay)}
        return TrainState(params, opt, buffer_init(args.max_replay_size, template), env_state, key)

    return init


def state_specs(algo: Algorithm) -> TrainState:
    """Where each part of a TrainState lives (behind the seed axis): envs and their replay are
    split over the devices' axis, the rest (parameters, episode ids, keys) is on every device."""
    split, whole = jax.sharding.PartitionSpec(None, AXIS), jax.sharding.PartitionSpec()
    replay = {k: jax.sharding.PartitionSpec(None, None, AXIS) for k in ("obs", "action") + algo.replay}
    return TrainState(whole, whole, Buffer({**replay, "ep": whole}, whole, whole), split, whole)


def make_collect(args: Args, env, algo: Algorithm, dev: Devices):
    def collect(ts: TrainState, _=None):
        """One unroll of every env with the behaviour policy, written into the replay."""
        def one_step(carry, _):
            env_state, key = carry
            key, k_act, k_reset = jax.random.split(key, 3)
            action = algo.act(ts.params["actor"], env_state.inner.obs, k_act)
            env_state, tr = env_step(env, args.episode_length, env_state, action, k_reset, dev)
            return (env_state, key), tr

        key, k_roll = jax.random.split(ts.key)
        (env_state, _), trs = jax.lax.scan(one_step, (ts.env, k_roll), None, args.unroll_length)
        rows = {"obs": trs.obs, "action": trs.action, "ep": dev.gather(trs.ep, axis=1),
                **{k: getattr(trs, k) for k in algo.replay}}
        return ts._replace(buffer=buffer_insert(ts.buffer, rows), env=env_state, key=key), trs

    return collect


def make_update_loop(args: Args, update_fn):
    def update_loop(carry, batches_and_keys):
        """A training step's minibatch updates, in order (a scan). Its metrics are those of the
        last update: XLA drops the others' as dead code, which saves their kernels in every
        update. --metrics-every-update returns the mean over all updates."""
        if args.metrics_every_update:
            carry, metrics = jax.lax.scan(update_fn, carry, batches_and_keys, unroll=args.update_unroll)
            return carry, jax.tree.map(jnp.mean, metrics)
        head, last = (jax.tree.map(lambda x: x[sl], batches_and_keys) for sl in (slice(None, -1), -1))
        carry, _ = jax.lax.scan(lambda c, x: (update_fn(c, x)[0], None), carry, head, unroll=args.update_unroll)
        return update_fn(carry, last)

    return update_loop


def make_evaluate(args: Args, env, algo: Algorithm, dev: Devices):
    n = args.num_eval_envs // dev.n  # this device's eval envs

    def evaluate(actor_params, key):
        """One episode per eval env, each start and goal played twice (a paired comparison):
        with sampled actions, as the paper's curves were measured, and with the deterministic
        tanh(mean), the policy one would deploy. The two copies step side by side in one scan
        (envs 0..n-1 sampled, n..2n-1 deterministic): half the sequential steps of two scans."""
        first = jax.vmap(env.reset)(dev.split(key, n))
        zeros = jnp.zeros(2 * n)

        def one_step(carry, k):
            inner, active, reached, near, length, final_dist = carry
            sampled = algo.act(actor_params, inner.obs[:n], k)
            deterministic = jnp.tanh(algo.nets.actor.apply(actor_params, inner.obs[n:])[0])
            nxt = jax.vmap(env.step)(inner, jnp.concatenate([sampled, deterministic]))
            success = nxt.metrics["success"] * active  # nothing counts after an episode's end
            length = length + active
            final_dist = jnp.where(active > 0, nxt.metrics["dist"], final_dist)
            active = active * (1 - nxt.done)
            return (nxt, active, jnp.maximum(reached, success), near + success, length, final_dist), None

        carry = (jax.tree.map(lambda x: jnp.concatenate([x, x]), first), jnp.ones(2 * n), zeros, zeros, zeros, zeros)
        keys = jax.random.split(jax.random.fold_in(key, 1), args.episode_length)
        (_, _, reached, near, length, final_dist), _ = jax.lax.scan(one_step, carry, keys)
        per_episode = {"success_rate": reached, "time_near_goal": near, "final_dist": final_dist,
                       "episode_length": length}
        halves = {"sampled": slice(None, n), "deterministic": slice(n, None)}
        out = dev.mean({f"{way}_{m}": v[half].mean() for m, v in per_episode.items() for way, half in halves.items()})
        if isinstance(env, envs_lib.RegionGoals):  # which regions the policy reaches, not only how often
            out.update(success_by_region(env, first.obs, reached, halves, dev))
        return out

    return evaluate


def success_by_region(env, obs, reached, halves: Dict[str, slice], dev: Devices) -> Dict[str, jax.Array]:
    """A region task's evaluation per commanded region k: its share of the episodes and, for each
    way of acting (halves of `reached`), their success rate; both over every device's episodes,
    so the rate is theirs all (nan for a region no episode commands)."""
    region = jax.nn.one_hot(env.region_of(obs[:, env.state_dim:]), env.num_regions)  # (n, K)
    share, hits = dev.mean((region.mean(0), {way: (reached[h][:, None] * region).mean(0) for way, h in halves.items()}))
    out = {f"commanded_share_region{k}": share[k] for k in range(env.num_regions)}
    out.update({f"{way}_success_region{k}": hit[k] / share[k] for way, hit in hits.items() for k in range(env.num_regions)})
    return out


# =========================================================================================
# BASELINES: SAC and TD3 on the sparse reward, with or without HER (--algo sac, sac_her, td3,
# td3_her). They share the env glue, replay, actor network and evaluation; nothing of HCRL
# above depends on this block, so a reader of HCRL can skip to RUN.
# =========================================================================================
class TDBatch(NamedTuple):
    obs: jax.Array  # concat(s_t, g): g the commanded goal or, relabelled, a future achieved goal
    action: jax.Array
    reward: jax.Array  # success(s_{t+1}, g): the task's success rule on the next state
    next_obs: jax.Array  # concat(s_{t+1}, g), s_{t+1} before any auto-reset
    terminated: jax.Array  # 1.0: no bootstrap; a time-limit truncation still bootstraps
    relabelled: jax.Array  # bool: g came from HER


def sample_td_batch(buf: Buffer, key, batch_size: int, gamma: float, state_dim: int, achieved_goal,
                    success, her_ratio: float, dev: Devices = SINGLE) -> TDBatch:
    """Transitions uniform over every stored step (episode ends included). With HER, a her_ratio
    fraction is drawn instead by HCRL's sampler (sample_future_indices: a t with a later stored
    step in its episode, t' = t + k, k truncated geometric) and takes g = achieved_goal(o_{t'}),
    the task's goal map. The reward is the task's success(concat(s_{t+1}, g)): its own rule on
    the achieved goal against g, which for a region goal is "in that region", not a norm."""
    k_env, k_t, k_her, k_mask = jax.random.split(key, 4)
    env_idx = jax.random.randint(k_env, (batch_size,), 0, buf.data["ep"].shape[1])
    row = buffer_row(buf, jax.random.randint(k_t, (batch_size,), 0, buf.size))
    row_f, relabel = row, jnp.zeros(batch_size, bool)
    if her_ratio > 0:
        env_h, row_h, row_f = sample_future_indices(buf, k_her, batch_size, gamma)
        relabel = jax.random.uniform(k_mask, (batch_size,)) < her_ratio
        env_idx, row = jnp.where(relabel, env_h, env_idx), jnp.where(relabel, row_h, row)
    take = lambda name, r: dev.take(buf.data[name], r, env_idx)  # noqa: E731
    obs = take("obs", row)
    g = jnp.where(relabel[:, None], achieved_goal(take("obs", row_f)), obs[:, state_dim:])
    s_next = take("next_obs", row)[:, :state_dim]
    next_obs = jnp.concatenate([s_next, g], -1)
    # the task's own success rule (for arm_grasp, pusher2 and the region tasks it is not a plain norm)
    reward = success(next_obs)
    return TDBatch(obs=jnp.concatenate([obs[:, :state_dim], g], -1), action=take("action", row),
                   reward=reward, next_obs=next_obs,
                   terminated=take("terminated", row).astype(jnp.float32), relabelled=relabel)


def td_target(reward, terminated, gamma, next_value):
    """y = r + gamma (1 - terminated) V(s'): terminated stops the bootstrap, truncated does not."""
    return reward + gamma * (1.0 - terminated) * next_value


def twin_q(critic, nets: Nets, obs, a):
    x = sa(obs, a)
    return nets.q.apply(critic["q1"], x)[..., 0], nets.q.apply(critic["q2"], x)[..., 0]


def sac_target(params, nets: Nets, b: TDBatch, gamma, key, normal=jax.random.normal):
    """V(s') = min_k Qbar_k(s', a') - alpha log pi(a'|s'), a' ~ pi(.|s') (target critics, online actor)."""
    mean, log_std = nets.actor.apply(params["actor"], b.next_obs)
    a_next, log_prob = sample_action(mean, log_std, key, normal)
    q1, q2 = twin_q(params["target"]["critic"], nets, b.next_obs, a_next)
    v = jnp.minimum(q1, q2) - jnp.exp(params["log_alpha"]) * log_prob
    return jax.lax.stop_gradient(td_target(b.reward, b.terminated, gamma, v))


def td3_target(params, nets: Nets, b: TDBatch, gamma, key, smoothing, clip, normal=jax.random.normal):
    """V(s') = min_k Qbar_k(s', a'), a' = clip(mubar(s') + clip(smoothing N, +-clip), +-1)."""
    mean, _ = nets.actor.apply(params["target"]["actor"], b.next_obs)
    noise = jnp.clip(smoothing * normal(key, mean.shape), -clip, clip)
    a_next = jnp.clip(jnp.tanh(mean) + noise, -1.0, 1.0)
    q1, q2 = twin_q(params["target"]["critic"], nets, b.next_obs, a_next)
    return jax.lax.stop_gradient(td_target(b.reward, b.terminated, gamma, jnp.minimum(q1, q2)))


def q_loss(critic, nets: Nets, b: TDBatch, y):
    """0.5 sum_k mean_i (Q_k(o_i, a_i) - y_i)^2; no truncation mask (a truncated step has its real s')."""
    q1, q2 = twin_q(critic, nets, b.obs, b.action)
    return 0.5 * (jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)), jnp.mean(q1)


def sac_actor_loss(actor_params, critic, log_alpha, nets: Nets, obs, key, normal=jax.random.normal):
    """mean_i [alpha log pi(a_i|o_i) - min_k Q_k(o_i, a_i)], a_i ~ pi reparameterised."""
    mean, log_std = nets.actor.apply(actor_params, obs)
    a, log_prob = sample_action(mean, log_std, key, normal)
    q1, q2 = twin_q(jax.lax.stop_gradient(critic), nets, obs, a)
    return jnp.mean(jnp.exp(log_alpha) * log_prob - jnp.minimum(q1, q2)), log_prob


def td3_actor_loss(actor_params, critic, nets: Nets, obs):
    """-mean_i Q_1(o_i, mu(o_i)), mu = tanh(mean): the deterministic policy."""
    mean, _ = nets.actor.apply(actor_params, obs)
    q1, _ = twin_q(jax.lax.stop_gradient(critic), nets, obs, jnp.tanh(mean))
    return -jnp.mean(q1)


def soft_update(target, online, tau):
    """Polyak: target <- (1 - tau) target + tau online (critics, and the TD3 actor)."""
    return jax.tree.map(lambda t, o: (1 - tau) * t + tau * o, target, online)


def td3_explore(mean, key, noise, clip, normal=jax.random.normal):
    """a = clip(tanh(mean) + clip(noise N, +-clip), +-1): the action taken is the one stored."""
    eps = jnp.clip(noise * normal(key, mean.shape), -clip, clip)
    return jnp.clip(jnp.tanh(mean) + eps, -1.0, 1.0)


def td_init(keys, *, env, nets: Nets, adam, sac: bool):
    """Twin Q(o, a) and their target copies, the actor; SAC: log alpha = 0; TD3: a target actor
    and the update count that paces the delayed actor updates."""
    k_q, _, _, _, k_actor = keys
    obs_dim = env.state_dim + env.goal_dim
    actor = nets.actor.init(k_actor, jnp.zeros((1, obs_dim)))
    opt = {"actor": adam["actor"].init(actor)}
    if sac:
        opt["alpha"] = adam["alpha"].init(jnp.zeros(()))
    k_q1, k_q2 = jax.random.split(k_q)
    x = jnp.zeros((1, obs_dim + env.action_size))
    critic = {"q1": nets.q.init(k_q1, x), "q2": nets.q.init(k_q2, x)}
    params = {"critic": critic, "actor": actor, "target": {"critic": critic}}
    opt["critic"] = adam["critic"].init(critic)
    if sac:
        params["log_alpha"] = jnp.zeros(())
    else:
        params["target"]["actor"] = actor
        opt["step"] = jnp.zeros((), jnp.int32)
    return params, opt


def sac_update(carry, batch_and_key, *, nets: Nets, adam, gamma, tau, target_entropy, normal):
    """One minibatch of SAC: the critics on y = r + gamma (1 - terminated) V(s'), the actor and
    alpha (HCRL's order), then the target critics."""
    (params, opt), (b, key) = carry, batch_and_key
    opt = dict(opt)
    k_target, k_actor = jax.random.split(key)
    y = sac_target(params, nets, b, gamma, k_target, normal)
    (c_loss, q_mean), grads = jax.value_and_grad(q_loss, has_aux=True)(params["critic"], nets, b, y)
    critic, opt["critic"] = adam["critic"].step(params["critic"], grads, opt["critic"])
    metrics = {"critic_loss": c_loss, "q": q_mean, "reward": jnp.mean(b.reward)}
    (a_loss, log_prob), grads = jax.value_and_grad(sac_actor_loss, has_aux=True)(
        params["actor"], critic, params["log_alpha"], nets, b.obs, k_actor, normal)
    actor, opt["actor"] = adam["actor"].step(params["actor"], grads, opt["actor"])
    al_loss, grads = jax.value_and_grad(alpha_loss)(params["log_alpha"], log_prob, target_entropy)
    log_alpha, opt["alpha"] = adam["alpha"].step(params["log_alpha"], grads, opt["alpha"])
    target = {"critic": soft_update(params["target"]["critic"], critic, tau)}
    metrics.update({"actor_loss": a_loss, "alpha_loss": al_loss, "entropy": -jnp.mean(log_prob),
                    "alpha": jnp.exp(log_alpha)})
    return ({"critic": critic, "actor": actor, "log_alpha": log_alpha, "target": target}, opt), metrics


def td3_update(carry, batch_and_key, *, nets: Nets, adam, gamma, tau, policy_delay, smoothing, clip, normal):
    """One minibatch of TD3: the critics; every policy_delay-th update also the actor, then
    both targets (a select, not a cond: it vmaps over seeds)."""
    (params, opt), (b, key) = carry, batch_and_key
    opt = dict(opt)
    k_target, _ = jax.random.split(key)
    y = td3_target(params, nets, b, gamma, k_target, smoothing, clip, normal)
    (c_loss, q_mean), grads = jax.value_and_grad(q_loss, has_aux=True)(params["critic"], nets, b, y)
    critic, opt["critic"] = adam["critic"].step(params["critic"], grads, opt["critic"])
    metrics = {"critic_loss": c_loss, "q": q_mean, "reward": jnp.mean(b.reward)}
    a_loss, grads = jax.value_and_grad(td3_actor_loss)(params["actor"], critic, nets, b.obs)
    actor, opt_actor = adam["actor"].step(params["actor"], grads, opt["actor"])
    target = {"critic": soft_update(params["target"]["critic"], critic, tau),
              "actor": soft_update(params["target"]["actor"], actor, tau)}
    opt["step"] = opt["step"] + 1
    delayed = opt["step"] % policy_delay == 0
    actor, opt["actor"], target = jax.tree.map(
        lambda new, old: jnp.where(delayed, new, old),
        (actor, opt_actor, target), (params["actor"], opt["actor"], params["target"]))
    metrics["actor_loss"] = a_loss
    return ({"critic": critic, "actor": actor, "target": target}, opt), metrics


def td_sampler(args: Args, env, dev: Devices):
    """Transitions with the sparse reward; HER relabels --her-ratio of them (0 without _her)."""
    return lambda buf, key, n: sample_td_batch(buf, key, n, args.discounting, env.state_dim, env.achieved_goal,
                                               env.success, args.her_ratio or 0.0, dev)


def sac(args: Args, env: envs_lib.GoalEnv, dev: Devices) -> Algorithm:
    nets, adam = make_nets(args, env.action_size), adams(args, dev)
    return Algorithm(
        nets=nets, init=functools.partial(td_init, env=env, nets=nets, adam=adam, sac=True),
        sample=td_sampler(args, env, dev),
        update=functools.partial(sac_update, nets=nets, adam=adam, gamma=args.discounting, tau=args.tau,
                                 target_entropy=-0.5 * env.action_size, normal=dev.normal),
        act=lambda actor, obs, key: sample_action(*nets.actor.apply(actor, obs), key, dev.normal)[0],
        replay=("next_obs", "terminated"))  # the TD target needs s_{t+1} and termination


def td3(args: Args, env: envs_lib.GoalEnv, dev: Devices) -> Algorithm:
    nets, adam = make_nets(args, env.action_size), adams(args, dev)
    return Algorithm(
        nets=nets, init=functools.partial(td_init, env=env, nets=nets, adam=adam, sac=False),
        sample=td_sampler(args, env, dev),
        update=functools.partial(td3_update, nets=nets, adam=adam, gamma=args.discounting, tau=args.tau,
                                 policy_delay=args.policy_delay, smoothing=args.smoothing_noise,
                                 clip=args.noise_clip, normal=dev.normal),
        act=lambda actor, obs, key: td3_explore(nets.actor.apply(actor, obs)[0], key, args.exploration_noise,
                                                args.noise_clip, dev.normal),
        replay=("next_obs", "terminated"))


# Every --algo's record builder (args, env, devices) -> Algorithm
ALGORITHMS = {"hcrl": contrastive, "crl": contrastive, "sac": sac, "sac_her": sac, "td3": td3, "td3_her": td3}


# =========================================================================================
# THE RUN'S FILES AND SIGNALS: step accounting (run_plan); saved models; checkpoints (one .npz
# with a JSON manifest) and what a resume checks; the memory check before anything is
# allocated; versions; logging (CSV, TensorBoard, wandb) and in-epoch progress lines; stopping
# on signals or a time budget; exit codes. Nothing here knows HCRL: main drives it.
# =========================================================================================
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
    for name, value in saved_flags(ck.manifest["flags"]).items():
        if name not in RESUME_FLAGS and name not in REMOVED_FLAGS and getattr(args, name, None) != value:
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


def git_state(folder: str, sources=("hcrl.py", "envs.py")) -> Dict[str, Any]:
    """The commit checked out at `folder`, and whether tracked files differ from it: a commit
    alone would misname a run of uncommitted changes. "unknown" outside a checkout, and where
    the run's sources are not files of the checkout around them (a copy in an ignored folder of
    another checkout), whose commit says nothing of them."""
    def git(*cmd):
        r = subprocess.run(["git", *cmd], capture_output=True, text=True, cwd=folder)
        return r.stdout.strip() if r.returncode == 0 else None
    try:
        commit, status = git("rev-parse", "HEAD"), git("status", "--porcelain", "--untracked-files=no")
        tracked = git("ls-files", "--error-unmatch", *sources)
    except OSError:
        commit = status = tracked = None
    if commit is None or len(commit) != 40 or status is None or tracked is None:
        return {"git_commit": "unknown", "git_dirty": "unknown"}
    return {"git_commit": commit, "git_dirty": bool(status)}


# The headline figure: success with sampled actions, the evaluator behind the paper's curves, so
# ours can be set beside them. The deterministic figure is logged beside it from the same starts
# and goals (README, "Evaluation").
HEADLINE = "sampled_success_rate"


def physics_split(env) -> str:
    """" (25 x 0.002 s)": the physics steps of one agent step (--substeps), where the task has them."""
    n = getattr(env, "_n_frames", None)
    return "" if n is None else f" ({n} x {float(env.sys.opt.timestep):.4g} s)"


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
        self.csv_dropped = False  # columns a resumed run's file does not have (log)
        if at and at["csv_fields"]:
            with open(self.csv_path, "r+b") as f:
                f.truncate(at["csv_bytes"])
            self.csv_file = open(self.csv_path, "a", newline="")
            # an hcrl.py that logs more than the run began with: its file keeps its columns (log)
            self.writer_csv = csv.DictWriter(self.csv_file, fieldnames=at["csv_fields"], extrasaction="ignore")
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
        new = [k for k in rows[0] if k not in self.writer_csv.fieldnames]
        if new and not self.csv_dropped:
            print(f"progress.csv keeps the columns this run began with; not written there (TensorBoard "
                  f"and summary.json have them): {', '.join(new)}", flush=True)
            self.csv_dropped = True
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


def in_background(f, *args):
    """Start f(*args) on a daemon thread (daemon: leaving at once does not wait for it); returns
    wait(), which joins it in short steps, so that a signal handler, which runs only between the
    main thread's bytecodes, is not held by one blocking call (an epoch, or a compile: minutes on a
    slow device), and returns f's value or raises its error in the caller's thread."""
    out: Dict[str, Any] = {}

    def run():
        try:
            out["value"] = f(*args)
        except BaseException as e:  # raised again by wait()
            out["error"] = e

    worker = threading.Thread(target=run, daemon=True)
    worker.start()

    def wait():
        while worker.is_alive():
            worker.join(0.05)
        if "error" in out:
            raise out["error"]
        return out["value"]

    return wait


def interruptible(f, *args):
    """f(*args), waited for so that a second Ctrl-C still stops the process at once."""
    return in_background(f, *args)()


class RunLog:
    """What a run writes as it goes: summary.json, the CSV/TensorBoard/wandb log and checkpoints,
    with the counters they hold. One segment per process: a resumed run adds one, and the run's
    totals add them up. manifest: the checkpoint a resumed run goes on from, or None."""

    def __init__(self, args, flags, run_dir: str, plan, seeds, updates_per_step: int, started: float, manifest=None):
        self.args, self.flags, self.run_dir, self.seeds = args, flags, run_dir, seeds
        self.logger = Logger(args, run_dir, manifest and manifest["logger"])
        # the run's clock starts where main's work does (started), so wall_s holds the env, the
        # tracing, the init and the compiles that began before this log: startup_s of it
        self.seg: Dict[str, Any] = {"status": "running", "from_env_steps": 0, "env_steps": 0, "compile_s": 0.0,
                                    "prefill_s": 0.0, "train_s": 0.0, "wall_s": 0.0, "steady_env_steps": 0,
                                    "startup_s": time.time() - started, "versions": versions()}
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
        self.summary, self.path, self.start = summary, os.path.join(run_dir, "summary.json"), started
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

    def training_starts(self) -> None:
        """start_s: from main's start to the first training epoch, so every compile, the init and
        the prefill: what a user waits for before anything trains."""
        self.seg["start_s"] = time.time() - self.start

    def update_totals(self) -> None:
        """The whole run's counters: every segment's times, this one's up to now."""
        summary, segs = self.summary, self.summary["segments"]
        self.seg.update(wall_s=time.time() - self.start, env_steps=self.env_steps)
        summary.update({k: sum(s[k] for s in segs) for k in ("compile_s", "prefill_s", "train_s", "wall_s")})
        # segments written before these counters lack them
        summary.update({k: sum(s.get(k, 0.0) for s in segs) for k in ("startup_s", "start_s")})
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


# =========================================================================================
# RUN: seeding, the jitted functions, the loop over evaluations (files and signals: the section above)
# =========================================================================================
# XLA's CPU fusion emitters (its CPU default) made one loop fusion of 82 MB of LLVM IR from MJX's
# kinematics in an arm's reset under --num-seeds 2: its prefill had not compiled after an hour on
# 2 cores, and compiles in 28 s with the older emitters, under which one arm seed also trains
# 70x faster. Only float rounding changes; a GPU compile never reads them.
# Later XLAs deleted the older emitters and refuse the option by name (jax 0.11.2 does; 0.11.0
# still takes it), so a run asks for them only where its XLA has them.
OLDER_CPU_EMITTERS = {"xla_cpu_use_fusion_emitters": False}


# An update is a chain of about 170 small kernels that each take a floor of ~1.6 us on an H200;
# XLA's default schedule of a command buffer makes each wait for the one before, even where it
# needs nothing of it (psi1 beside psi2, a layer's weight gradient beside its input's).
# CONCURRENT keeps only the true dependencies in the CUDA graph: on an H100 an HCRL update took
# 202 us instead of 274, with the same outputs to the bit.
CONCURRENT_KERNELS = {"xla_gpu_command_buffer_scheduling_mode": "CONCURRENT"}
# XLA's default command types (the first six) leave loops and conditionals out of the graphs, so
# the host launches the graph of every trip: 999 a training step for the update scan, and more for
# the collect. With WHILE and CONDITIONAL a whole loop is one graph (CUDA's conditional nodes): on
# an H200 a CRL update took 82 us instead of 92 and its collect 39 ms instead of 45, the updates'
# outputs the same to the bit. The option takes the whole list, so the defaults are named too.
GRAPH_LOOPS = {"xla_gpu_enable_command_buffer":
               "FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,DYNAMIC_SLICE_FUSION,WHILE,CONDITIONAL"}


# Where each option, measured in a whole training step, costs more than it saves: by physics, and
# by task where one task of a physics was measured the other way.
# MJX's solver loops until a tolerance is met, so inside a graph each trip is a conditional node
# that the GPU decides: an MJX ant training step took 4% longer so on an H200, though the update
# scan in the same program gains from it. brax's generalized pipeline steps a pusher 1.3-1.5x
# slower under either option, timed alone (the same kernels, launched slower; the profile does not
# say why), and on an H100 a pusher's HCRL training step took 997 ms with both and 940 ms with
# neither: the collect 831 against 685 ms outweighs the updates' 196 against 270 us each. reacher,
# generalized too, goes the other way: on an H200 its step took 853 ms with both and 1309 ms with
# neither, the collect itself faster with them (698 against 1114 ms). On the arms (MJX) the
# concurrent schedule made the step 1.16x faster; spring gains from both.
GPU_OPTIONS = ("concurrent_kernels", "graph_loops")
GPU_OPTIONS_OFF_BY_DEFAULT = {"mjx": ("graph_loops",), "generalized": ("concurrent_kernels", "graph_loops"),
                              ("reacher", "generalized"): ()}


def with_gpu_defaults(args: Args) -> Args:
    """args with --concurrent-kernels and --graph-loops auto resolved for args.env on args.backend's
    physics: off where GPU_OPTIONS_OFF_BY_DEFAULT names them for that task, else for that physics."""
    off = GPU_OPTIONS_OFF_BY_DEFAULT.get((args.env, args.backend), GPU_OPTIONS_OFF_BY_DEFAULT.get(args.backend, ()))
    return dataclasses.replace(args, **{flag: "off" if flag in off else "on"
                                        for flag in GPU_OPTIONS if getattr(args, flag) == "auto"})


def gpu_compiler_options(args: Args) -> Optional[Dict[str, Any]]:
    """The command buffers' options that --concurrent-kernels and --graph-loops ask for, or None."""
    for flag in GPU_OPTIONS:
        if getattr(args, flag) == "auto":
            raise ValueError(f"{cli_flag(flag)} auto depends on the task and its physics: validate(args, env) resolves it")
    return {**(CONCURRENT_KERNELS if args.concurrent_kernels == "on" else {}),
            **(GRAPH_LOOPS if args.graph_loops == "on" else {})} or None


@functools.cache
def cpu_compiler_options() -> Optional[Dict[str, Any]]:
    """OLDER_CPU_EMITTERS where this XLA's compiler knows the option, else None (its only
    emitters): a trivial program compiled with it tells which. Asked only on a CPU backend."""
    try:
        jax.jit(lambda x: x, compiler_options=OLDER_CPU_EMITTERS).lower(0.0).compile()
    except jax.errors.JaxRuntimeError as e:
        if "No such compile option" not in str(e):
            raise
        return None
    return OLDER_CPU_EMITTERS


def compiler_options(args: Args) -> Optional[Dict[str, Any]]:
    """What every program of a run is compiled with: the older emitters on a CPU, the command
    buffers' options elsewhere."""
    return cpu_compiler_options() if jax.default_backend() == "cpu" else gpu_compiler_options(args)


def jitted(train: Train, args: Args, plan: Dict[str, int], report=None):
    """init, prefill, one epoch and evaluate, each jitted over the seeds (vmap) inside one
    program per device (shard_map); the state is donated from call to call. report: the
    epoch's progress callback (train_epoch), or None."""
    whole = jax.sharding.PartitionSpec()
    options = compiler_options(args)

    def parallel(f, in_specs, out_specs, **jit_kw):
        return jax.jit(over_devices(over_seeds(f, args.num_seeds), args.num_devices, in_specs, out_specs),
                       compiler_options=options, **jit_kw)

    return (parallel(train.init, (whole,), train.specs),
            parallel(lambda ts: train.prefill(ts, plan["prefill_unrolls"]), (train.specs,), train.specs,
                     donate_argnums=0),
            parallel(lambda ts: train.train_epoch(ts, plan["steps_per_epoch"], report), (train.specs,),
                     (train.specs, whole), donate_argnums=0),
            parallel(train.evaluate, (whole, whole), whole))


def restore_state(ck: Checkpoint, template, train: Train, args: Args) -> TrainState:
    """The checkpoint's TrainState, checked against what the run's flags build, on the devices."""
    return place(checked_state(ck, template), train.specs, args.num_devices)


def record_video(env, nets: Nets, actor_params, key, length: int, path: str) -> bool:
    """One deterministic episode of one env, rendered to a PNG strip; False (with a message)
    when this machine has no OpenGL for MuJoCo's renderer."""
    def one_step(state, _):
        mean, _ = nets.actor.apply(actor_params, state.obs)
        return env.step(state, jnp.tanh(mean)), state

    _, states = jax.jit(lambda k: jax.lax.scan(one_step, env.reset(k), None, length))(key)
    try:
        envs_lib.save_png(envs_lib.render(env, jax.device_get(states)), path)
    except RuntimeError as e:
        print(f"--capture-video: skipped, {e}", file=sys.stderr, flush=True)
        return False
    return True


class Run(NamedTuple):
    """A run set up: flags resolved, functions jitted, state on the devices, its log opened."""

    args: Args
    env: Any
    plan: Dict[str, int]
    train: Train
    fns: Tuple[Any, ...]  # jitted (init, prefill, epoch, evaluate)
    k_eval: jax.Array  # per seed: evaluation e uses fold_in(k_eval, e)
    progress: Optional[Progress]
    log: RunLog
    compiling: Tuple[Callable, Callable]  # wait() for (the epoch, the evaluation) compiled, each with its seconds


def main(args: Args) -> Dict[str, Any]:
    """One run, or with --resume the rest of one (args as parse_args gives them: the flags a
    resume leaves out hold the run's own). Returns the summary that summary.json holds."""
    run, ts, resumed = start(args)
    stop = Stop(run.args.stop_after_seconds, run.log.start)
    stop.install()
    try:
        if run.args.eval_only:
            res = evaluate_seeds(run.compiling[1]()[0], run, ts, 0)
            run.log.record(res, {}, {})
            run.log.final(res)
            run.log.summary["status"] = "eval_only"
            print(f"eval of {run.args.load_model}: {fmt_success(res)}", flush=True)
            return run.log.summary
        return train_epochs(run, ts, resumed, stop)
    except KeyboardInterrupt:  # a second signal: the newest checkpoint is where a resume starts
        run.log.seg["status"] = run.log.summary["status"] = "interrupted"
        run.log.summary["interrupted"] = {"env_steps": run.log.env_steps, "signal": stop.signal, "at_once": True}
        raise
    finally:
        run.log.close()
        stop.restore()


def start(args: Args) -> Tuple[Run, TrainState, bool]:
    """Flags resolved, seeds keyed, functions jitted, memory checked; then (every file and flag
    checked first, so a bad one leaves the run folder as it was) the folder and the state."""
    t_start = time.time()
    ck = read_checkpoint(newest_checkpoint(args.resume)) if args.resume else None
    if ck is not None:
        args = resumed_flags(args, ck)
    env = envs_lib.make_env(args.env, backend=args.backend, substeps=args.substeps)
    flags = args  # as given, before validate fills and resolves them: what a resume compares with
    args = validate(args, env)
    plan = run_plan(args)
    if ck is not None:
        args, plan = resumed_plan(args, ck)
        flags = dataclasses.replace(flags, num_evals=args.num_evals)
    train = make_train(args, env)
    seeds = np.arange(args.seed, args.seed + args.num_seeds)
    # Seeding: one key per seed, split by name so no stream is reused.
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))
    k_train, k_eval = jax.vmap(lambda k: jax.random.split(k, 2))(keys).transpose(1, 0, 2)
    whole = jax.sharding.PartitionSpec()
    k_eval = place(k_eval, whole, args.num_devices)  # where the actor is: evaluate's devices
    progress = Progress(args, plan) if args.progress_every else None
    fns = jitted(train, args, plan, progress)
    template = jax.eval_shape(fns[0], k_train)
    check_memory(template, train.specs, args)  # before anything is allocated

    loaded = None
    if args.load_model and ck is None:
        loaded = load_params(args.load_model, jax.eval_shape(train.init, jax.random.PRNGKey(0)).params)
    if ck is None:
        run_dir = os.path.join(args.logdir, f"{args.env}__{args.exp_name}__{args.algo}__{args.seed}__{int(time.time())}")
        what = f"run {os.path.basename(run_dir)}"
    else:
        run_dir = args.resume
        check_run_files(ck, run_dir)
        ts = restore_state(ck, template, train, args)
        ck = ck._replace(leaves=None)  # the host copy is not needed once the state is on the devices
        what = f"resume {run_dir} at {ck.manifest['env_steps']:,} env steps (epoch {ck.manifest['epochs_done']})"
    # every file and flag checked: the epoch and the evaluation compile from here on, beside the init
    compiling = compile_beside(fns, shapes(template, train.specs, args.num_devices),
                               shapes(k_eval, whole, args.num_devices), args)
    os.makedirs(run_dir, exist_ok=True)
    print(f"{what}: {plan['total_env_steps']:,} env steps "
          f"({plan['prefill_env_steps']:,} prefill + {args.num_evals} epochs x {plan['env_steps_per_epoch']:,}), "
          f"{args.num_seeds} seed(s), {args.backend} physics{physics_split(env)}, energy {args.energy}, "
          f"{args.num_devices} x {jax.devices()[0].device_kind}", flush=True)
    if ck is None:
        ts = fns[0](k_train)
        if loaded is not None:
            ts = ts._replace(params=jax.tree.map(lambda x: jnp.broadcast_to(x, (args.num_seeds,) + x.shape), loaded))
    log = RunLog(args, flags, run_dir, plan, seeds, train.updates_per_step, t_start, ck and ck.manifest)
    return Run(args, env, plan, train, fns, k_eval, progress, log, compiling), ts, ck is not None


def compile_beside(fns, state, keys, args: Args) -> Tuple[Callable, Callable]:
    """The epoch and the evaluation compiled on their own threads from the state's and the eval
    keys' shapes, while the init and the prefill compile and run: XLA compiles without holding
    the GIL and no compile needs another's result, so the start costs about the longest of them,
    not their sum. Compiled explicitly, so compile time and steady speed are measured
    apart. (JAX's context-manager settings, e.g. jax.default_matmul_precision, hold per thread:
    set them globally instead.) Returns wait() for each: (program, seconds)."""
    epoch = (lambda: (None, 0.0)) if args.eval_only else in_background(compile_timed, fns[2], state)
    return epoch, in_background(compile_timed, fns[3], state.params["actor"], keys)


def evaluate_seeds(evaluate, run: Run, ts: TrainState, index: int) -> Dict[str, np.ndarray]:
    """The compiled evaluation (compile_beside's) on each seed's index-th evaluation key."""
    k = jax.vmap(lambda k: jax.random.fold_in(k, index))(run.k_eval)
    r = interruptible(lambda: jax.device_get(evaluate(ts.params["actor"], k)))
    return {m: np.asarray(v) for m, v in r.items()}


def compile_timed(fn, *shapes) -> Tuple[Any, float]:
    """fn compiled for arguments of these shapes and shardings, and the seconds it took."""
    t0 = time.time()
    return fn.lower(*shapes).compile(), time.time() - t0


def train_epochs(run: Run, ts: TrainState, resumed: bool, stop: Stop) -> Dict[str, Any]:
    """The prefill (a fresh run) while the epoch and the evaluation compile (compile_beside), then
    per epoch: train, stop on NaN, evaluate, log, keep models and checkpoints; until the last
    epoch, a signal or the time budget."""
    args, plan, log, seg = run.args, run.plan, run.log, run.log.seg
    if not resumed:
        t0 = time.time()
        ts = interruptible(lambda: jax.block_until_ready(run.fns[1](ts)))
        log.env_steps = plan["prefill_env_steps"]
        seg["prefill_s"] = time.time() - t0
        print(f"prefill: {log.env_steps:,} env steps per seed in {seg['prefill_s']:.1f}s (compile included)", flush=True)
    (compiled, seg["compile_s"]), (evaluate, evaluate_s) = run.compiling[0](), run.compiling[1]()
    print(f"compiled the training epoch in {seg['compile_s']:.1f}s and the evaluation in {evaluate_s:.1f}s"
          + ("" if resumed else ", beside the init and the prefill"), flush=True)
    first_epoch, loop_start, reason, res = log.done, time.time(), None, None
    log.training_starts()
    for epoch in range(log.done, args.num_evals):
        reason = stop.reason(None if log.epoch_s is None else log.epoch_s + log.checkpoints.write_s)
        if reason:
            break
        t0 = time.time()
        if run.progress:
            run.progress.start(epoch, log.env_steps)
        ts, metrics = compiled(ts)  # dispatched: the host waits below, in reach of signals
        metrics = interruptible(jax.device_get, metrics)
        seg["train_s"] += time.time() - t0
        seg["steady_env_steps"] += plan["env_steps_per_epoch"] * args.num_seeds  # compile timed apart: all steady
        log.env_steps += plan["env_steps_per_epoch"]
        stop_on_nan(run, metrics, epoch)
        res = evaluate_seeds(evaluate, run, ts, epoch + 1)
        sps = seg["steady_env_steps"] / seg["train_s"]
        elapsed = log.wall_before + time.time() - log.start
        eta = (args.num_evals - epoch - 1) * (time.time() - loop_start) / (epoch + 1 - first_epoch)
        train_means = {m: np.asarray(v).mean(axis=-1) for m, v in metrics.items()}  # (seeds,)
        log.record(res, {"charts/SPS": sps, "charts/env_steps": log.env_steps}, train_means)
        print(f"[{args.env} {args.algo}] step {log.env_steps:,}/{plan['total_env_steps']:,} | "
              f"{sps:,.0f} sps | {fmt_success(res)} | near {res['sampled_time_near_goal'].mean():.1f} | "
              f"dist {res['sampled_final_dist'].mean():.2f} | elapsed {fmt_time(elapsed)} | ETA {fmt_time(eta)}",
              flush=True)
        if args.save_model:
            save_params(os.path.join(log.run_dir, "model.msgpack"), jax.tree.map(lambda x: x[0], ts.params))
        if args.capture_video:  # the first seed's policy
            os.makedirs(os.path.join(log.run_dir, "videos"), exist_ok=True)
            record_video(run.env, run.train.nets, jax.tree.map(lambda x: x[0], ts.params["actor"]),
                         jax.random.fold_in(run.k_eval[0], 10_000 + epoch), args.episode_length,
                         os.path.join(log.run_dir, "videos", f"step_{log.env_steps}.png"))
        log.done = epoch + 1
        if args.checkpoint_every and log.done % args.checkpoint_every == 0 and log.done < args.num_evals:
            log.save_checkpoint(ts)
        log.write_summary()
        log.epoch_s = time.time() - t0
    return finish(run, ts, reason, res, first_epoch, stop)


def stop_on_nan(run: Run, metrics, epoch: int) -> None:
    """A NaN in a training metric ends the run, saying at which env step; what was logged stays."""
    bad = [m for m, v in metrics.items() if not np.all(np.isfinite(v))]
    if bad:
        args, plan = run.args, run.plan
        v = np.asarray(metrics[bad[0]]).reshape(args.num_seeds, -1)  # (seeds, steps)
        first = int(np.argmax((~np.isfinite(v)).any(axis=0)))
        at = run.log.env_steps - plan["env_steps_per_epoch"] + (first + 1) * args.num_envs * args.unroll_length
        run.log.summary.update(status="nan", nan={"metric": bad[0], "all": bad, "env_steps": at})
        raise FloatingPointError(f"NaN in losses/{bad[0]} at env step {at:,} (epoch {epoch}); "
                                 f"logged results kept in {run.log.run_dir}")


def finish(run: Run, ts: TrainState, reason: Optional[str], res, first_epoch: int, stop: Stop) -> Dict[str, Any]:
    """The end of this process's part: done, paused or interrupted, with the last checkpoint."""
    args, log, summary = run.args, run.log, run.log.summary
    log.seg["status"] = summary["status"] = reason or "done"
    if reason == "paused":
        summary["paused"] = {"env_steps": log.env_steps, "stop_after_seconds": args.stop_after_seconds,
                             "next_epoch_s": log.epoch_s}
    elif reason == "interrupted":
        summary["interrupted"] = {"env_steps": log.env_steps, "signal": stop.signal}
    else:
        log.final(res)
    if reason or args.checkpoint_every:  # a stop always leaves one; the end one lets a run be extended
        log.save_checkpoint(ts)
    log.checkpoints.wait()
    log.update_totals()
    if reason:
        print(f"{reason} at {log.env_steps:,}/{run.plan['total_env_steps']:,} env steps ({log.done}/{args.num_evals} "
              f"epochs): checkpoint written; continue with: python hcrl.py --resume {log.run_dir}", flush=True)
        if reason == "paused" and log.done == first_epoch:  # a driver that resumes with this budget would loop
            print(f"note: no epoch fitted in --stop-after-seconds {args.stop_after_seconds:g} (start-up and "
                  f"compile {time.time() - log.start:.0f}s" + (f", an epoch {log.epoch_s:.0f}s" if log.epoch_s else "")
                  + "); a larger budget is needed to make progress", file=sys.stderr, flush=True)
        return summary
    if args.save_model:
        for i, seed in enumerate(log.seeds):
            save_params(os.path.join(log.run_dir, f"model_seed{seed}.msgpack"), jax.tree.map(lambda x: x[i], ts.params))
    print(f"done: {log.env_steps:,} env steps per seed in {fmt_time(summary['wall_s'])} "
          f"(compile {summary['compile_s']:.1f}s), steady {summary['steady_sps'] or float('nan'):,.0f} sps, "
          f"{fmt_success(res)}; {log.run_dir}", flush=True)
    return summary


# Flags that a later hcrl.py removed, each with the value under which a run saved with it means
# what it meant then: such a run still resumes; with another value it cannot.
# 2026-12-24: --pallas-mlp's fused MLPs were 3.2x slower on an H100; --seed-chains' per-seed
# chains of kernels made a 5-seed update 2.7x slower on an H200
REMOVED_FLAGS = {"pallas_mlp": False, "seed_chains": False}
# older runs' saved values in today's names: the GPU options were bools before auto, so a saved
# true or false means on or off
RENAMED_VALUES = dict.fromkeys(GPU_OPTIONS, {True: "on", False: "off"})


def saved_flags(flags: Dict[str, Any]) -> Dict[str, Any]:
    """A run's saved flags in today's names of their values."""
    return {k: RENAMED_VALUES[k].get(v, v) if k in RENAMED_VALUES else v for k, v in flags.items()}


def args_of_run(flags: Dict[str, Any]) -> Args:
    """Args from a run's saved flags (a checkpoint's manifest, summary.json's config)."""
    known = {f.name for f in dataclasses.fields(Args)}
    flags = saved_flags(flags)
    bad = [f"{cli_flag(k)} {v}" for k, v in flags.items() if k not in known and (k, v) not in REMOVED_FLAGS.items()]
    if bad:
        raise ValueError(f"the run was saved with flags this hcrl.py does not have: {', '.join(bad)}")
    return Args(**{k: v for k, v in flags.items() if k in known})


def parse_args(argv=None) -> Args:
    """The command line. With --resume, the flags left out take the run's values (a second
    parse over the run's flags), so main tells a flag given differently from one left out;
    --stop-after-seconds is this command's budget, never the run's."""
    args = tyro.cli(Args, args=argv)
    if args.resume:
        run = read_checkpoint(newest_checkpoint(args.resume), arrays=False).manifest["flags"]
        args = tyro.cli(Args, args=argv, default=dataclasses.replace(args_of_run(run), resume=args.resume,
                                                                     stop_after_seconds=None))
    return args


if __name__ == "__main__":
    try:
        sys.exit(exit_code(main(parse_args())))
    except (ValueError, FloatingPointError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:  # a second SIGINT/SIGTERM: summary.json is written; wait for nothing
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
