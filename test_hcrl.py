"""Property tests for hcrl.py and envs.py. Tiny configs; CPU; `pytest -n 2` in CI.

Identities are checked against naive Python references on random inputs (hypothesis);
gradients that must vanish are checked to be exactly zero, those that must flow to be non-zero.
"""

import copy
import csv
import dataclasses
import collections
import functools
import importlib
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import types
from typing import NamedTuple

# two CPU devices, for the data-parallel tests (set before jax starts; one-device code uses devices()[0])
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
# The suite compiles hundreds of tiny programs and runs each for milliseconds, so LLVM's
# optimisation of the machine code is time spent for nothing: it is off (the numbers do not depend
# on it; no fast-math either way). The env probes too, under the older CPU emitters below
# (PROBE_OPTIONS). The learning tests run long enough to need it, and ask for XLA's default level
# again (XLA_DEFAULT_LEVEL).
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] += " --xla_backend_optimization_level=0"
XLA_DEFAULT_LEVEL = {"xla_backend_optimization_level": 3}
# The older CPU fusion emitters for every program of the suite, as hcrl.jitted asks for its own
# programs on a CPU (hcrl.cpu_compiler_options): so a test that compares a run with a direct call
# compares programs built alike, and the suite's compiles take less time.
# Only where this XLA has them: a flag it does not know in XLA_FLAGS aborts the process that
# reads it, so a child process asks first.
OLDER_EMITTERS_FLAG = "--xla_cpu_use_fusion_emitters=false"


@functools.cache
def xla_knows(flag: str) -> bool:
    env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-c", "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"],
                          env=env, capture_output=True).returncode == 0


if "xla_cpu_use_fusion_emitters" not in os.environ["XLA_FLAGS"] and xla_knows(OLDER_EMITTERS_FLAG):
    os.environ["XLA_FLAGS"] += " " + OLDER_EMITTERS_FLAG
# the env probes at the suite's level 0 where it has the older emitters; the
# fusion emitters' MJX code was timed at XLA's default level only
PROBE_OPTIONS = None if OLDER_EMITTERS_FLAG in os.environ["XLA_FLAGS"] else XLA_DEFAULT_LEVEL

import flax  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
import pytest  # noqa: E402
import tyro  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import envs  # noqa: E402
import hcrl  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
LOSSES = ["infonce", "infonce_bwd", "infonce_sym", "sigmoid"]
ENERGIES = ["norm", "l2", "dot", "cos"]
TINY = ["--env", "point_mass", "--num-envs", "4", "--episode-length", "10", "--batch-size", "12",
        "--unroll-length", "5", "--min-replay-size", "10", "--max-replay-size", "40",
        "--num-eval-envs", "4", "--hidden-dim", "16", "--intermediate-dim", "8", "--repr-dim", "4",
        "--total-env-steps", "400", "--num-evals", "2",
        "--progress-every", "0"]  # the progress callback keeps an epoch out of the compile cache
TINY_TD = [a for i, a in enumerate(TINY)  # the baselines refuse the contrastive dims
           if not {a, TINY[i - 1]} & {"--intermediate-dim", "--repr-dim"}]


def tiny_for(argv) -> list:
    """TINY, or TINY_TD where argv names a baseline (they refuse HCRL's dims)."""
    return TINY_TD if any(a in hcrl.BASELINES for a in argv) else TINY


def benchmark(name: str):
    """A script of benchmarks/ as a module, for tests of its pure parts."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "benchmarks"))
    return importlib.import_module(name)


fast = settings(max_examples=25, deadline=None)


def parse(argv):
    return tyro.cli(hcrl.Args, args=argv)


# ---------------------------------------------------------------------------------------
# Energies and contrastive losses
# ---------------------------------------------------------------------------------------
def np_lse(v):
    return np.log(np.sum(np.exp(v - v.max()))) + v.max()


def naive_loss(kind, L):
    """Row-by-row / column-by-column reference in float64 for a (B, M) matrix: row i is an
    anchor, column i its positive, columns >= B extra negatives."""
    L = np.asarray(L, np.float64)
    b, m = L.shape
    fwd = -np.mean([L[i, i] - np_lse(L[i, :]) for i in range(b)])
    bwd = -np.mean([L[j, j] - np_lse(L[:, j]) for j in range(b)])
    if kind == "infonce":
        return fwd
    if kind == "infonce_bwd":
        return bwd
    if kind == "infonce_sym":
        return fwd + bwd
    sig = 1 / (1 + np.exp(-L))
    total = 0.0
    for i in range(b):
        for j in range(m):
            y = 1.0 if i == j else 0.0
            total += -(y * np.log(sig[i, j]) + (1 - y) * np.log(1 - sig[i, j]))
    return total / (b * m)


def naive_penalty(L):
    return np.mean([np_lse(row) ** 2 for row in np.asarray(L, np.float64)])


def naive_energy(kind, x, y):
    """f(x_i, y_j) pair by pair in float64, from the definitions (SPEC.md)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    out = np.empty((len(x), len(y)))
    for i, xi in enumerate(x):
        for j, yj in enumerate(y):
            d = xi - yj
            out[i, j] = {"norm": lambda: -math.sqrt(d @ d + 1e-6), "l2": lambda: -(d @ d), "dot": lambda: xi @ yj,
                         "cos": lambda: xi @ yj / (np.linalg.norm(xi) * np.linalg.norm(yj) + 1e-6)}[kind]()
    return out


# few distinct shapes: every new shape recompiles the eager ops, values vary freely
logit_mats = st.tuples(st.sampled_from([2, 7]), st.sampled_from([0, 3]), st.integers(0, 2**31 - 1)).map(
    lambda t: np.random.default_rng(t[2]).normal(0, 3, (t[0], t[0] + t[1])).astype(np.float32))


@pytest.mark.parametrize("kind", LOSSES)
@fast
@given(L=logit_mats)
def test_contrastive_loss_matches_naive_loop(kind, L):
    np.testing.assert_allclose(hcrl.contrastive_loss(kind, jnp.asarray(L)), naive_loss(kind, L), rtol=1e-4, atol=1e-4)


@fast
@given(L=logit_mats, c=st.lists(st.floats(-50, 50), min_size=13, max_size=13))
def test_forward_infonce_invariant_to_row_constants(L, c):
    shifted = L + np.asarray(c, np.float32)[: L.shape[0], None]
    np.testing.assert_allclose(hcrl.contrastive_loss("infonce", shifted), hcrl.contrastive_loss("infonce", L), atol=1e-3)


@fast
@given(b=st.sampled_from([2, 3, 64]))
def test_infonce_near_zero_when_strongly_diagonal(b):
    L = 50.0 * jnp.eye(b)
    for kind in ["infonce", "infonce_bwd", "infonce_sym"]:
        assert 0 <= float(hcrl.contrastive_loss(kind, L)) < 1e-6 * b
    # and large when the diagonal is strongly wrong: above the log(B) of uniform logits
    assert float(hcrl.contrastive_loss("infonce", -L)) > math.log(b)


@fast
@given(L=logit_mats, c=st.floats(0.0, 2.0))
def test_critic_objective_is_the_loss_plus_c_times_the_penalty(L, c):
    """mean_i (lse_j L_ij)^2, added with its coefficient to every contrastive loss."""
    np.testing.assert_allclose(hcrl.logsumexp_penalty(jnp.asarray(L)), naive_penalty(L), rtol=1e-5)
    for kind in LOSSES:
        np.testing.assert_allclose(hcrl.critic_objective(kind, c, jnp.asarray(L)),
                                   naive_loss(kind, L) + c * naive_penalty(L), rtol=1e-4, atol=1e-4)


vec_pairs = st.tuples(st.sampled_from([1, 6]), st.sampled_from([1, 5]), st.sampled_from([1, 16]),
                      st.integers(0, 2**31 - 1)).map(
    lambda t: tuple(np.random.default_rng(t[3]).normal(0, 2, (n, t[2])).astype(np.float32) for n in t[:2]))


@fast
@given(xy=vec_pairs)
def test_energy_matches_its_definition_pair_by_pair(xy):
    """L_ij = f(x_i, y_j) against the float64 definitions, values and signs: norm = -||x-y||_2
    (the paper's "L1" is JaxGCRL's L2 distance), l2 = -||x-y||^2, dot, cos with per-vector norms."""
    x, y = xy
    for k in ENERGIES:
        logits = np.asarray(hcrl.energy(k, x, y))
        assert logits.shape == (len(x), len(y))
        np.testing.assert_allclose(logits, naive_energy(k, x, y), rtol=1e-4, atol=1e-4, err_msg=k)
        np.testing.assert_allclose(np.asarray(hcrl.pair_energy(k, x[:1], y[:1]))[0], logits[0, 0], rtol=1e-5, atol=1e-6)
    assert np.all(np.asarray(hcrl.energy("norm", x, y)) < 0) and np.all(np.asarray(hcrl.energy("l2", x, y)) <= 0)
    # the same vector scores higher for dot when it is longer, and is its own best match for cos
    np.testing.assert_array_less(np.asarray(hcrl.pair_energy("dot", x, x)), np.asarray(hcrl.pair_energy("dot", x, 2 * x)) + 1e-6)


@fast
@given(xy=vec_pairs)
def test_norm_energy_is_max_on_identical_inputs(xy):
    x, _ = xy
    np.testing.assert_allclose(np.diagonal(np.asarray(hcrl.energy("norm", x, x))), -1e-3, rtol=1e-3)
    np.testing.assert_allclose(np.diagonal(np.asarray(hcrl.energy("l2", x, x))), 0.0, atol=1e-6)


@settings(max_examples=10, deadline=None)
@given(xy=vec_pairs, scale=st.sampled_from([0.1, 1.0, 10.0]))
def test_matmul_energy_is_the_energy_and_its_gradient(xy, scale):
    """--energy-matmul's logits through x y^T equal energy()'s (B, M, D) differences, and so do
    their gradients, for every energy. y holds copies of x's first row, on the diagonal (a
    positive, whose distance is computed exactly) and off it (where the expansion ||x||^2 +
    ||y||^2 - 2 x.y cancels, and without its clamp could go below zero: a NaN in norm's square
    root). Tolerance: float32 cancellation, about 1e-7 (||x||^2 + ||y||^2), which norm's square
    root turns into up to its square root; the diagonal to float rounding."""
    x, y = (scale * v for v in xy)
    y = np.concatenate([x[:1], y, x[:1]])
    tol = 3 * np.sqrt(1e-7 * 2 * (x**2).sum(-1).max() + 1e-12)
    w = np.random.default_rng(len(x)).normal(size=(len(x), len(y))).astype(np.float32)
    w[0, 0] = w[0, -1] = 0.0  # the coincident pairs' weights: there norm's slope is 0/0 in either form
    for k in ENERGIES:
        plain, fast_ = (np.asarray(hcrl.energy(k, x, y, m)) for m in (False, True))
        assert np.all(np.isfinite(fast_)), k
        np.testing.assert_allclose(fast_, plain, rtol=1e-4, atol=max(tol, 1e-5) if k == "norm" else 1e-4 * scale**2, err_msg=k)
        np.testing.assert_allclose(np.diagonal(fast_), np.diagonal(plain), rtol=1e-5, atol=1e-6, err_msg=k)
        grads = [jax.grad(lambda x, y: jnp.sum(w * hcrl.energy(k, x, y, m)), (0, 1))(x, y) for m in (False, True)]
        for g_plain, g_fast in zip(*grads):
            np.testing.assert_allclose(g_fast, g_plain, rtol=2e-3, atol=2e-3 * max(scale, 1.0), err_msg=k)
    # long vectors a hair apart, off the diagonal: the expansion rounds some distances below zero
    near = 30 * np.random.default_rng(0).normal(size=(64, 16)).astype(np.float32)
    apart = np.roll(near + np.float32(1e-6), 1, axis=0)
    assert np.all(np.isfinite(np.asarray(hcrl.energy("norm", near, apart, True))))
    assert np.all(np.asarray(hcrl.energy("l2", near, apart, True)) <= 0)
    # the same on the diagonal, the positives: there the distances stay exact
    for k in ("norm", "l2"):
        np.testing.assert_allclose(np.diagonal(np.asarray(hcrl.energy(k, near, near + np.float32(1e-2), True))),
                                   np.asarray(hcrl.pair_energy(k, near, near + np.float32(1e-2))), rtol=1e-5)


def test_energy_matmul_reaches_every_contrastive_stage(monkeypatch):
    """--energy-matmul is read by each stage's logits (HCRL's two, --goal-sampling fixed's, CRL's
    one) and by none without the flag: a spy on matmul_energy counts its calls."""
    calls = []
    spy = lambda kind, x, y, real=hcrl.matmul_energy: calls.append(kind) or real(kind, x, y)
    monkeypatch.setattr(hcrl, "matmul_energy", spy)
    for argv, stages in (((), 2), (("--goal-sampling", "fixed"), 2), (("--algo", "crl"), 1)):
        for flag, expected in (((), 0), (("--energy-matmul",), stages)):
            args, train, ts, b = nets_and_batch(argv + flag)
            c = hcrl.contrast_of(args)
            del calls[:]
            for stage in hcrl.critic_stages(c):
                stage.loss(ts.params["critic"], train.nets, c, b)
            assert len(calls) == expected, (argv, flag)


def _product_precisions(text):
    """Each stablehlo.dot_general of a lowered program: its precision level and whether it names
    the bf16 dot algorithm."""
    dots = [line for line in text.splitlines() if "stablehlo.dot_general" in line]
    return collections.Counter((re.search(r"precision = \[(\w+),", d).group(1), "lhs_precision_type = bf16" in d)
                               for d in dots)


@pytest.mark.parametrize("precision, expected", [("default", ("DEFAULT", False)), ("float32", ("HIGHEST", False)),
                                                 ("bf16", ("DEFAULT", True))])
def test_matmul_precision_reaches_every_network_product(precision, expected):
    """--matmul-precision is asked for by every product of every network, forward and backward:
    all of an HCRL and a CRL update's products (both stages, the actor, their gradients), and
    each network of a baseline's set (its Q and actor), and by no other level."""
    for algo in ("hcrl", "crl"):
        args, train, ts, b = nets_and_batch(("--algo", algo, "--matmul-precision", precision))
        text = jax.jit(train.update).lower((ts.params, ts.opt), (b, jax.random.PRNGKey(0))).as_text()
        found = _product_precisions(text)
        assert set(found) == {expected} and found[expected] >= 6 * 3, (algo, found)  # 3 layers a net, fwd + bwd
    args = hcrl.validate(parse([*TINY_TD, "--algo", "sac", "--matmul-precision", precision]), envs.make_env("point_mass"))
    for name, net in hcrl.make_nets(args, 2)._asdict().items():
        if net is None:
            continue
        x = jnp.zeros((3, 5))
        p = net.init(jax.random.PRNGKey(0), x)
        assert _product_precisions(jax.jit(net.apply).lower(p, x).as_text()) == {expected: args.n_hidden + 1}, name


# ---------------------------------------------------------------------------------------
# Gradient flow: stage 2 into psi1, the ablations, actor and stage 1 isolation
# ---------------------------------------------------------------------------------------
def nets_and_batch(argv=()):
    """Validated TINY args with argv, the point mass's train functions, an initial state and a
    random batch; memoised (all of it is immutable), since building and initialising is slow."""
    return _nets_and_batch(tuple(argv))


@functools.lru_cache(maxsize=None)
def _nets_and_batch(argv):
    env = envs.make_env("point_mass")
    args = hcrl.validate(parse([*TINY, *argv]), env)  # energy auto: point_mass's norm
    train = hcrl.make_train(args, env)
    ts = train.init(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 6)
    b = hcrl.Batch(s=jax.random.normal(k[0], (12, 4)), a=jax.random.uniform(k[1], (12, 2), minval=-1),
                   s_future=jax.random.normal(k[2], (12, 4)), a_future=jax.random.uniform(k[3], (12, 2), minval=-1),
                   g=jax.random.normal(k[4], (12, 2)), g_cmd=jax.random.normal(k[5], (12, 2)))
    return args, train, ts, b


@pytest.mark.parametrize("algo", ["hcrl", "crl"])
def test_intermediate_and_repr_dims_size_the_encoders(algo):
    """--intermediate-dim is the width of psi1(s, a) and psi2(s') and of phi1's input (Fig. 5's
    lever), --repr-dim that of phi1 and phi2(g); CRL's one pair, psi(s, a) and phi(g), meets in
    --repr-dim. Read from each network's first and last kernel (in, out) at sizes that differ from
    every other width (point_mass: s 4, a 2, g 2; hidden 16)."""
    args, _, ts, _ = nets_and_batch(("--algo", algo, "--intermediate-dim", "5", "--repr-dim", "3"))
    widths = {name: (p["params"]["Dense_0"]["kernel"].shape[0], p["params"][f"Dense_{args.n_hidden}"]["kernel"].shape[1])
              for name, p in ts.params["critic"].items()}
    expected = {"hcrl": {"psi1": (6, 5), "psi2": (4, 5), "phi1": (5, 3), "phi2": (2, 3)},
                "crl": {"psi1": (6, 3), "phi2": (2, 3)}}[algo]
    assert widths == expected


def np_mlp(p, x):
    """Numpy forward of hcrl.MLP (no LayerNorm): Dense, swish, ..., Dense."""
    p = p["params"] if "params" in p else p
    layers = [p[f"Dense_{i}"] for i in range(len(p))]
    for layer in layers[:-1]:
        x = x @ np.asarray(layer["kernel"]) + np.asarray(layer["bias"])
        x = x / (1 + np.exp(-x))
    return x @ np.asarray(layers[-1]["kernel"]) + np.asarray(layers[-1]["bias"])


def np_actor(p, obs):
    mean, raw = np.split(np_mlp(p["params"]["MLP_0"], obs), 2, axis=-1)
    return mean, hcrl.LOG_STD_MIN + 0.5 * (hcrl.LOG_STD_MAX - hcrl.LOG_STD_MIN) * (np.tanh(raw) + 1)


def np_params(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


def reference_logits(variant, critic, b):
    """The logits matrix of each stage, from its equation, in float64 numpy (SPEC.md):
    stage1 f(psi1(s, a), psi2(s')); stage2 f(phi1(psi1(s, a)), phi2(g)), aba-1 with psi2(s)
    in place of psi1(s, a); fixed: the commanded goals against [later; earlier] (s, a), one row
    per goal; crl f(psi(s, a), phi(g))."""
    c, b = np_params(critic), np_params(b)
    sa = lambda s, a: np.concatenate([s, a], -1)  # noqa: E731
    x = {"stage1": lambda: np_mlp(c["psi1"], sa(b.s, b.a)),
         "crl": lambda: np_mlp(c["psi1"], sa(b.s, b.a)),
         "stage2": lambda: np_mlp(c["phi1"], np_mlp(c["psi1"], sa(b.s, b.a))),
         "state_goal": lambda: np_mlp(c["phi1"], np_mlp(c["psi2"], b.s)),
         "fixed": lambda: np_mlp(c["phi1"], np_mlp(c["psi1"], np.concatenate([sa(b.s_future, b.a_future), sa(b.s, b.a)])))}
    y = {"stage1": lambda: np_mlp(c["psi2"], b.s_future), "fixed": lambda: np_mlp(c["phi2"], b.g_cmd)}
    y = y.get(variant, lambda: np_mlp(c["phi2"], b.g))()
    return x[variant](), y


# (variant, loss function, flags): every critic objective of hcrl.py
STAGES = [("stage1", hcrl.stage1_loss, []), ("stage2", hcrl.stage2_loss, []),
          ("stage2", hcrl.stage2_loss, ["--ablation", "stop_grad"]),
          ("state_goal", hcrl.stage2_loss, ["--ablation", "state_goal"]),
          ("fixed", hcrl.stage2_loss, ["--goal-sampling", "fixed"]), ("crl", hcrl.crl_loss, ["--algo", "crl"])]


@pytest.mark.parametrize("variant,loss_fn,flags", STAGES, ids=lambda v: " ".join(v) if isinstance(v, list) else None)
@pytest.mark.parametrize("loss", LOSSES)
def test_each_stage_objective_is_its_equation(variant, loss_fn, flags, loss):
    """Eq. (8), Eq. (9) (and its ablations, the fixed-goal variant) and CRL's Eqs. (6-7), with
    every energy: the loss and its logsumexp penalty (coefficient 0.37) over the logits of the
    right encoders, inputs and goals, against the float64 reference."""
    if variant == "fixed" and loss == "infonce_bwd":
        pytest.skip("refused by validate (test_bad_input_names_the_flag)")
    args, train, ts, b = nets_and_batch(flags)  # the networks do not depend on the loss or energy
    for energy in ENERGIES:
        args = dataclasses.replace(args, contrastive_loss=loss, energy=energy, logsumexp_penalty=0.37)
        got, _ = loss_fn(ts.params["critic"], train.nets, hcrl.contrast_of(args), b)
        x, y = reference_logits(variant, ts.params["critic"], b)
        L = naive_energy(energy, x, y)
        L = L.T if variant == "fixed" else L
        np.testing.assert_allclose(float(got), naive_loss(loss, L) + 0.37 * naive_penalty(L), rtol=2e-4, atol=2e-4,
                                   err_msg=f"{variant} {loss} {energy}")


def test_fixed_goal_sampling_makes_the_earlier_rows_real_negatives():
    """Sec. 4.2, fixed goals: the earlier (s, a) of each trajectory enter every allowed loss, and
    with one commanded goal for the whole batch stage 2 still trains psi1 and phi1 (a softmax
    over goals would see B equal columns and give no gradient at all)."""
    for loss in ("infonce", "infonce_sym", "sigmoid"):
        args, train, ts, b = nets_and_batch(["--goal-sampling", "fixed", "--contrastive-loss", loss])
        critic, f = ts.params["critic"], lambda c, b: hcrl.stage2_loss(c, train.nets, hcrl.contrast_of(args), b)[0]  # noqa: E731
        other = b._replace(s=b.s[::-1] + 1.0, a=-b.a)  # only the earlier (s, a) change
        assert abs(float(f(critic, b)) - float(f(critic, other))) > 1e-5, loss  # float32 noise: ~1e-7
        same_goal = b._replace(g_cmd=jnp.broadcast_to(b.g_cmd[:1], b.g_cmd.shape))
        g = grad_norms(hcrl.stage2_loss, critic, train.nets, args, same_goal)
        assert g["psi1"] > 1e-3 and g["phi1"] > 1e-2, (loss, g)


def test_stop_grad_cuts_exactly_psi1s_stage2_gradient():
    """aba-2: the same stage-2 loss and the same gradients into phi1 and phi2 as HCRL; none into psi1."""
    out = {}
    for ablation in ("none", "stop_grad"):
        args, train, ts, b = nets_and_batch(["--ablation", ablation])
        c = hcrl.contrast_of(args)
        out[ablation] = jax.value_and_grad(lambda critic: hcrl.stage2_loss(critic, train.nets, c, b)[0])(ts.params["critic"])
    (v0, g0), (v1, g1) = out["none"], out["stop_grad"]
    assert float(v0) == float(v1)
    for name in ("phi1", "phi2"):
        for a, b in zip(jax.tree.leaves(g0[name]), jax.tree.leaves(g1[name])):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-8)
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(g1["psi1"]))
    assert any(float(jnp.abs(x).max()) > 0.0 for x in jax.tree.leaves(g0["psi1"]))


def grad_norms(loss_fn, critic, nets, args, b):
    grads = jax.grad(lambda c: loss_fn(c, nets, hcrl.contrast_of(args), b)[0])(critic)
    return {name: float(sum(jnp.abs(x).sum() for x in jax.tree.leaves(g))) for name, g in grads.items()}


@pytest.mark.parametrize("ablation,reached,untouched", [
    ("none", {"psi1", "phi1", "phi2"}, {"psi2"}),
    ("stop_grad", {"phi1", "phi2"}, {"psi1", "psi2"}),
    ("state_goal", {"psi2", "phi1", "phi2"}, {"psi1"}),
])
def test_stage2_gradient_flow(ablation, reached, untouched):
    args, train, ts, b = nets_and_batch(["--ablation", ablation])
    g = grad_norms(hcrl.stage2_loss, ts.params["critic"], train.nets, args, b)
    assert all(g[n] > 0 for n in reached), g
    assert all(g[n] == 0.0 for n in untouched), g


@pytest.mark.parametrize("argv", [[], ["--ablation", "stop_grad"], ["--ablation", "state_goal"],
                                  ["--goal-sampling", "fixed"], ["--algo", "crl"]])
def test_each_stage_optimiser_covers_exactly_the_encoders_its_loss_reaches(argv):
    """Each Stage's `moves` decides which encoders its Adam updates: it must equal the set
    with a non-zero gradient, or a stage would silently skip (or waste work on) an encoder.
    Adam's moments cover exactly those encoders: per array, or raveled (--flat-adam)."""
    args, train, ts, b = nets_and_batch(argv)
    per_array = hcrl.make_train(dataclasses.replace(args, flat_adam=False), envs.make_env("point_mass"))
    opt_per_array = per_array.init(jax.random.PRNGKey(0)).opt
    losses = {"stage1": hcrl.crl_loss} if args.algo == "crl" else {"stage1": hcrl.stage1_loss, "stage2": hcrl.stage2_loss}
    stages = hcrl.critic_stages(hcrl.contrast_of(args))
    assert set(opt_per_array) - {"actor", "alpha"} == {s.name for s in stages}
    for s in stages:
        stage = s.name
        assert s.loss is losses[stage], stage
        g = grad_norms(losses[stage], ts.params["critic"], train.nets, args, b)
        reach = set(s.moves)
        assert {n for n, v in g.items() if v > 0} == reach, (stage, g)
        assert set(opt_per_array[stage][0].mu) == reach
        size = sum(x.size for n in reach for x in jax.tree.leaves(ts.params["critic"][n]))
        assert args.flat_adam and ts.opt[stage][0].mu.shape == (size,)  # the default: one raveled vector


def test_stage1_touches_only_psi():
    args, train, ts, b = nets_and_batch()
    g = grad_norms(hcrl.stage1_loss, ts.params["critic"], train.nets, args, b)
    assert g["psi1"] > 0 and g["psi2"] > 0 and g["phi1"] == 0.0 and g["phi2"] == 0.0


def test_actor_loss_has_no_critic_gradient_and_moves_the_actor():
    args, train, ts, b = nets_and_batch()
    p = ts.params
    f = lambda actor, critic: hcrl.actor_loss(actor, critic, p["log_alpha"], train.nets, hcrl.contrast_of(args), b.s, b.g,  # noqa: E731
                                              jax.random.PRNGKey(3))[0]
    g_actor, g_critic = jax.grad(f, argnums=(0, 1))(p["actor"], p["critic"])
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(g_critic))
    assert sum(float(jnp.abs(x).sum()) for x in jax.tree.leaves(g_actor)) > 0


def np_policy_sample(actor, obs, key):
    """a = tanh(mean + std eps) with hcrl's eps draw, and log pi(a) with the tanh correction."""
    mean, log_std = np_actor(np_params(actor), np.asarray(obs, np.float64))
    eps = np.asarray(jax.random.normal(key, mean.shape), np.float64)
    a = np.tanh(mean + np.exp(log_std) * eps)
    return a, (-0.5 * eps**2 - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - a**2 + 1e-6)).sum(-1)


def np_score(algo, energy, critic, s, a, g):
    """f(phi1(psi1(s, a)), phi2(g)) per pair (crl: f(psi(s, a), phi(g))), float64."""
    c = np_params(critic)
    x = np_mlp(c["psi1"], np.concatenate([np.asarray(s, np.float64), a], -1))
    x = np_mlp(c["phi1"], x) if algo == "hcrl" else x
    y = np_mlp(c["phi2"], np.asarray(g, np.float64))
    return np.array([naive_energy(energy, x[i:i + 1], y[i:i + 1])[0, 0] for i in range(len(x))])


@pytest.mark.parametrize("algo", ["hcrl", "crl"])
def test_actor_loss_is_eq13_and_climbs_the_score(algo):
    """Eq. (13): mean_i [alpha log pi(a'_i|s_i, g_i) - f(phi1(psi1(s_i, a'_i)), phi2(g_i))] against
    the float64 reference, every energy; and a small step down its gradient raises the score."""
    args, train, ts, b = nets_and_batch(["--algo", algo])
    for energy in ENERGIES:
        args = dataclasses.replace(args, energy=energy)
        actor, critic, key = ts.params["actor"], ts.params["critic"], jax.random.PRNGKey(3)
        c = hcrl.contrast_of(args)
        loss, log_prob = hcrl.actor_loss(actor, critic, jnp.asarray(0.3), train.nets, c, b.s, b.g, key)
        obs = jnp.concatenate([b.s, b.g], -1)
        a, ref_log_prob = np_policy_sample(actor, obs, key)
        ref = np.mean(np.exp(0.3) * ref_log_prob - np_score(algo, energy, critic, b.s, a, b.g))
        np.testing.assert_allclose(float(loss), ref, rtol=1e-4, atol=1e-4, err_msg=energy)
        np.testing.assert_allclose(np.asarray(log_prob), ref_log_prob, rtol=1e-4, atol=1e-4)
        # alpha ~ 0: a step of length 1e-3 along -grad moves the same noise's actions up the score
        grad = jax.grad(lambda p: hcrl.actor_loss(p, critic, jnp.asarray(-30.0), train.nets, c, b.s, b.g, key)[0])(actor)
        norm = math.sqrt(sum(float(jnp.sum(x ** 2)) for x in jax.tree.leaves(grad)))
        stepped = jax.tree.map(lambda p, d: p - 1e-3 * d / norm, actor, grad)
        before, after = (np_score(algo, energy, critic, b.s, np_policy_sample(p, obs, key)[0], b.g).mean()
                         for p in (actor, stepped))
        assert after > before, (energy, before, after)


@fast
@given(log_alpha=st.floats(-3, 3), shift=st.floats(-4, 4))
def test_alpha_loss_raises_alpha_when_entropy_is_below_target(log_alpha, shift):
    """alpha_loss = alpha * mean(-log pi - target): its gradient in log_alpha is negative (alpha
    rises under descent) exactly when the entropy estimate -log pi is below the target."""
    log_prob = jnp.asarray(np.random.default_rng(0).normal(size=16), jnp.float32) + shift
    target = -1.0
    loss, grad = jax.value_and_grad(hcrl.alpha_loss)(jnp.asarray(log_alpha), log_prob, target)
    gap = float(np.mean(-np.asarray(log_prob, np.float64) - target))
    np.testing.assert_allclose(float(loss), math.exp(log_alpha) * gap, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(float(grad), math.exp(log_alpha) * gap, rtol=1e-4, atol=1e-5)
    lp2 = jnp.asarray(np.random.default_rng(1).normal(size=16), jnp.float32)  # log pi is a constant here
    assert float(jax.grad(hcrl.alpha_loss, argnums=1)(jnp.asarray(log_alpha), lp2, target).max()) == 0.0


def reference_update(args, nets, params, opt, b, key, stale=None):
    """Algorithm 1 on one minibatch, from the pure losses and optax.adam: stage 1, then stage 2 on
    the critic that stage 1 left, then the actor (and alpha) on the critic after both stages.
    stale = "stage2" or "actor": that step reads the critic from before the update instead."""
    adam = {"critic": optax.adam(args.critic_lr), "actor": optax.adam(args.actor_lr), "alpha": optax.adam(args.alpha_lr)}
    losses = {"stage1": hcrl.crl_loss} if args.algo == "crl" else {"stage1": hcrl.stage1_loss, "stage2": hcrl.stage2_loss}
    opt, critic, c = dict(opt), params["critic"], hcrl.contrast_of(args)
    for s in hcrl.critic_stages(c):
        stage, names = s.name, s.moves
        grad = jax.grad(lambda cr: losses[stage](cr, nets, c, b)[0])(params["critic"] if stale == stage else critic)
        upd, opt[stage] = adam["critic"].update({n: grad[n] for n in names}, opt[stage])
        critic = {**critic, **optax.apply_updates({n: critic[n] for n in names}, upd)}
    goal = b.g_cmd if args.goal_sampling == "fixed" else b.g
    (_, log_prob), grad = jax.value_and_grad(hcrl.actor_loss, has_aux=True)(
        params["actor"], params["critic"] if stale == "actor" else critic, params["log_alpha"], nets, c, b.s, goal, key)
    upd, opt["actor"] = adam["actor"].update(grad, opt["actor"])
    grad = jax.grad(hcrl.alpha_loss)(params["log_alpha"], log_prob, -0.5 * b.a.shape[-1])
    upd_alpha, opt["alpha"] = adam["alpha"].update(grad, opt["alpha"])
    return {"critic": critic, "actor": optax.apply_updates(params["actor"], upd),
            "log_alpha": optax.apply_updates(params["log_alpha"], upd_alpha)}


@pytest.mark.parametrize("flags", [[], ["--goal-sampling", "fixed"], ["--algo", "crl"]])
def test_update_follows_algorithm_1s_order(flags):
    """One update = stage 1, stage 2 on the psi1 that stage 1 just moved, then the actor on the
    updated critic with the goal of its mode (hindsight g; fixed: the commanded g_cmd), then
    alpha. Learning rates of 0.05 and warm Adam moments make each wrong order visibly wrong."""
    args, train, ts, b = nets_and_batch([*flags, "--no-flat-adam", "--critic-lr", "0.05", "--actor-lr", "0.05",
                                         "--alpha-lr", "0.05"])
    update = jax.jit(train.update)
    carry = (ts.params, ts.opt)
    for i in range(2):  # warm moments, on other minibatches
        carry, _ = update(carry, (jax.tree.map(lambda x: x * (1.5 + i), b), jax.random.PRNGKey(10 + i)))
    key = jax.random.PRNGKey(4)
    (params, _), _ = update(carry, (b, key))
    ref = reference_update(args, train.nets, *carry, b, key)
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(ref)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
    for stale in ["actor"] + (["stage2"] if args.algo == "hcrl" else []):
        wrong = reference_update(args, train.nets, *carry, b, key, stale=stale)
        diff = max(float(jnp.abs(x - y).max()) for x, y in zip(jax.tree.leaves(ref), jax.tree.leaves(wrong)))
        assert diff > 1e-3, stale  # the test can tell the orders apart


@pytest.mark.parametrize("flags", [[], ["--goal-sampling", "fixed"]])
def test_only_hindsight_sampling_lets_the_update_see_which_goal_was_achieved(flags):
    """Under --goal-sampling fixed no loss reads the hindsight goal b.g (what s_{t'} achieved):
    stage 1 pairs (s, a) with future states, stage 2 and the actor the commanded goal. So the
    update cannot tell a trajectory that reached its goal from one that did not (REPRODUCTION.md's
    abstract-goal verdict rests on this); under future sampling b.g moves every part but the
    stage-1 state encoder psi2, which never sees a goal."""
    _, train, ts, b = nets_and_batch(flags)
    update = jax.jit(train.update)
    key = jax.random.PRNGKey(3)
    (params, _), _ = update((ts.params, ts.opt), (b, key))
    (moved, _), _ = update((ts.params, ts.opt), (b._replace(g=b.g[::-1] + 1.0), key))
    diffs = {name: max(float(jnp.abs(x - y).max()) for x, y in zip(jax.tree.leaves(p), jax.tree.leaves(q)))
             for name, p, q in [*((n, params["critic"][n], moved["critic"][n]) for n in params["critic"]),
                                ("actor", params["actor"], moved["actor"])]}
    if flags:
        assert all(d == 0 for d in diffs.values()), diffs
    else:
        assert diffs.pop("psi2") == 0 and all(d > 1e-6 for d in diffs.values()), diffs


def filled_buffer(train, ts, unrolls=3):
    return train.prefill(ts, unrolls)


@pytest.mark.parametrize("every", [False, True])
def test_update_loop_runs_the_updates_in_order_and_keeps_the_last_ones_metrics(every):
    """A training step's update loop ends where updating on each minibatch in turn ends. Its
    metrics are the last update's, or with --metrics-every-update the mean over the updates."""
    _, train, ts, b = nets_and_batch(["--metrics-every-update"] if every else [])
    n = 3
    bs = jax.tree.map(lambda x: jnp.stack([x * (1 + 0.5 * i) for i in range(n)]), b)  # distinct minibatches
    keys = jax.random.split(jax.random.PRNGKey(2), n)
    (params, opt), metrics = jax.jit(train.update_loop)((ts.params, ts.opt), (bs, keys))
    carry, each = (ts.params, ts.opt), []
    for i in range(n):
        carry, m = jax.jit(train.update)(carry, jax.tree.map(lambda x: x[i], (bs, keys)))
        each.append(m)
    for x, y in zip(jax.tree.leaves((params, opt)), jax.tree.leaves(carry)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    assert set(metrics) == set(each[-1])
    for k in metrics:
        want = np.mean([float(m[k]) for m in each]) if every else float(each[-1][k])
        np.testing.assert_allclose(float(metrics[k]), want, rtol=1e-5, atol=1e-6, err_msg=k)
    if every:  # the updates differ, so the mean is not the last update's
        assert any(float(metrics[k]) != float(each[-1][k]) for k in metrics)


@pytest.mark.parametrize("algo_args", [[], ["--algo", "crl"]])
def test_full_update_moves_what_each_stage_reaches(algo_args):
    """One update (both stages, actor, alpha) on real replay: stage 2 has its own Adam moments,
    so psi2 moves only through stage 1; under stop_grad psi1 moves only through stage 1 too."""
    args, train, ts, _ = nets_and_batch(algo_args)
    ts = filled_buffer(train, ts)
    b = hcrl.sample_batch(ts.buffer, jax.random.PRNGKey(4), 12, 0.99, 4,
                          envs.make_env("point_mass").achieved_goal)
    (params, _), metrics = train.update((ts.params, ts.opt), (b, jax.random.PRNGKey(5)))
    assert all(np.isfinite(float(v)) for v in metrics.values())
    changed = lambda a, b: any(bool(jnp.any(x != y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # noqa: E731
    for name in params["critic"]:
        assert changed(params["critic"][name], ts.params["critic"][name]), name
    assert changed(params["actor"], ts.params["actor"])
    assert float(params["log_alpha"]) != float(ts.params["log_alpha"])


@pytest.mark.parametrize("algo_args", [[], ["--algo", "crl"]])
def test_flat_adam_takes_the_same_steps(algo_args):
    """--flat-adam (the default) ravels each Adam's parameters into one vector: a speed change
    only, so three updates (every stage, actor, alpha) land where per-array Adams take them,
    up to float rounding."""
    args, _, ts, b = nets_and_batch(algo_args)
    runs = []
    for flat_adam in (False, True):
        tr = hcrl.make_train(dataclasses.replace(args, flat_adam=flat_adam), envs.make_env("point_mass"))
        carry = (ts.params, tr.init(jax.random.PRNGKey(0)).opt)
        for i in range(3):
            carry, _ = jax.jit(tr.update)(carry, (b, jax.random.PRNGKey(i)))
        runs.append(carry[0])
    assert_same_steps(*runs, ts.params)


@pytest.mark.parametrize("algo_args", [[], ["--algo", "crl"]])
def test_update_unroll_changes_no_number(algo_args):
    """--update-unroll (crl's default is 4) only unrolls the compiled update loop: five
    minibatch updates land on the same parameters for unroll 1 and 4 (5 = 4 + a remainder)."""
    args, train, ts, b = nets_and_batch(algo_args)
    bs, keys = jax.tree.map(lambda x: jnp.stack([x] * 5), b), jax.random.split(jax.random.PRNGKey(3), 5)
    runs = [jax.jit(lambda c, u=u: jax.lax.scan(train.update, c, (bs, keys), unroll=u)[0])((ts.params, ts.opt))[0]
            for u in (1, 4)]
    assert_same_steps(*runs, ts.params)
    assert hcrl.validate(parse([*TINY, *algo_args]), envs.make_env("point_mass")).update_unroll == (
        4 if algo_args else 1)


def assert_same_steps(params_a, params_b, start):
    """Two speed variants of the same updates: equal up to float rounding, and moved from start."""
    assert jax.tree.structure(params_a) == jax.tree.structure(params_b)
    for x, y in zip(jax.tree.leaves(params_a), jax.tree.leaves(params_b)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    assert any(bool(jnp.any(x != x0)) for x, x0 in zip(jax.tree.leaves(params_b), jax.tree.leaves(start)))


# ---------------------------------------------------------------------------------------
# Replay buffer and the future sampler
# ---------------------------------------------------------------------------------------
def random_episodes(rng, steps, num_envs, lo, hi):
    """Episode ids (steps, num_envs): each env's timeline cut into episodes of lo..hi-1 steps."""
    ep = np.zeros((steps, num_envs), np.int32)
    for e in range(num_envs):
        t, i = 0, 0
        while t < steps:
            n = int(rng.integers(lo, hi))
            ep[t:t + n, e], t, i = i, t + n, i + 1
    return ep


def filled_replay(cap, rows, chunk):
    """A ring of capacity `cap` holding `rows` (name -> (steps, num_envs, ...)), inserted `chunk`
    steps at a time (a chunk that does not divide cap makes the ring wrap mid-insert)."""
    buf = hcrl.buffer_init(cap, {k: jnp.asarray(v[0]) for k, v in rows.items()})
    for start in range(0, len(rows["ep"]), chunk):
        buf = hcrl.buffer_insert(buf, {k: jnp.asarray(v[start:start + chunk]) for k, v in rows.items()})
    return buf


def synthetic_buffer(cap, num_envs, steps, seed=0, max_ep=30):
    """Insert `steps` rows per env with random episode lengths; obs[..., 0] = global time."""
    ep = random_episodes(np.random.default_rng(seed), steps, num_envs, 1, max_ep)
    obs = np.broadcast_to(np.arange(steps, dtype=np.float32)[:, None, None], (steps, num_envs, 3)).copy()
    rows = {"obs": obs, "action": np.zeros((steps, num_envs, 1), np.float32), "ep": ep}
    return filled_replay(cap, rows, 7), ep, obs  # uneven chunks: the ring wraps mid-insert


@settings(max_examples=10, deadline=None)
@given(cap=st.sampled_from([20, 63]), extra=st.integers(0, 100), seed=st.integers(0, 1000))
def test_ring_buffer_keeps_the_newest_rows_in_order(cap, extra, seed):
    steps = cap + extra
    buf, ep, obs = synthetic_buffer(cap, 3, steps, seed)
    assert int(buf.size) == min(cap, steps)
    logical = np.asarray(hcrl.buffer_row(buf, jnp.arange(int(buf.size))))
    np.testing.assert_array_equal(np.asarray(buf.data["obs"])[logical, :, 0][:, 0], obs[steps - int(buf.size):, 0, 0])


@settings(max_examples=10, deadline=None)
@given(cap=st.sampled_from([30, 97]), extra=st.integers(0, 200), seed=st.integers(0, 1000))
def test_future_sampler_stays_in_episode_and_in_the_future(cap, extra, seed):
    buf, ep, obs = synthetic_buffer(cap, 4, cap + extra, seed)
    env_idx, row, row_f = jax.jit(hcrl.sample_future_indices, static_argnums=(2, 3))(
        buf, jax.random.PRNGKey(seed), 512, 0.9)
    time_t = np.asarray(buf.data["obs"])[np.asarray(row), np.asarray(env_idx), 0]
    time_f = np.asarray(buf.data["obs"])[np.asarray(row_f), np.asarray(env_idx), 0]
    ep_buf = np.asarray(buf.data["ep"])
    assert np.all(time_f > time_t)
    np.testing.assert_array_equal(ep_buf[np.asarray(row), np.asarray(env_idx)], ep_buf[np.asarray(row_f), np.asarray(env_idx)])


def test_sample_batch_wires_states_actions_and_goals():
    """Batch fields from their definitions: s, a at t; s_future, a_future at t' > t of the same
    episode; g = the achieved goal of s_{t'} (the goal map given: here its state at (2, 0),
    reordered on purpose); g_cmd = the goal part of o_t. State (time, episode, 1000 + time), commanded goal
    (-episode, -time - 0.5) and action (time, -time) say which row each field came from."""
    steps, num_envs = 80, 3
    ep = random_episodes(np.random.default_rng(0), steps, num_envs, 2, 12)
    time = np.broadcast_to(np.arange(steps, dtype=np.float32)[:, None], ep.shape)
    rows = {"obs": np.stack([time, ep, 1000 + time, -ep, -time - 0.5], -1).astype(np.float32),
            "action": np.stack([time, -time], -1), "ep": ep}
    buf = filled_replay(50, rows, 9)
    goal_map = lambda o: o[..., jnp.asarray((2, 0))]  # noqa: E731
    b = jax.tree.map(np.asarray, hcrl.sample_batch(buf, jax.random.PRNGKey(0), 512, 0.9, 3, goal_map))
    assert np.all(b.s_future[:, 0] > b.s[:, 0]) and np.all(b.s_future[:, 1] == b.s[:, 1])
    assert b.s.shape == b.s_future.shape == (512, 3)
    np.testing.assert_array_equal(b.a, np.stack([b.s[:, 0], -b.s[:, 0]], -1))
    np.testing.assert_array_equal(b.a_future, np.stack([b.s_future[:, 0], -b.s_future[:, 0]], -1))
    np.testing.assert_array_equal(b.g, b.s_future[:, [2, 0]])
    np.testing.assert_array_equal(b.g_cmd, np.stack([-b.s[:, 1], -b.s[:, 0] - 0.5], -1))


@pytest.mark.parametrize("gamma,k_max", [(0.9, 5), (0.95, 40), (0.99, 1000), (0.99, 1)])
def test_truncated_geometric_matches_its_pmf(gamma, k_max):
    """Total-variation distance between 200k draws and gamma^k / Z on {1..k_max} below 0.01
    (the sampling error of a TV estimate at this size is about 0.003 for 40 bins)."""
    n = 200_000
    k = np.asarray(hcrl.truncated_geometric(jax.random.PRNGKey(0), gamma, jnp.full(n, k_max)))
    assert k.min() >= 1 and k.max() <= k_max
    pmf = gamma ** np.arange(1, k_max + 1)
    pmf /= pmf.sum()
    emp = np.bincount(k, minlength=k_max + 1)[1:] / n
    assert 0.5 * np.abs(emp - pmf).sum() < 0.01 + 0.5 * math.sqrt(k_max / n)


def test_sampled_offsets_follow_gamma_k():
    """One long episode per env: offsets t' - t are geometric(gamma) truncated at the episode end;
    compare the histogram of offsets 1..30 with the exact mixture over sampled t (TV < 0.02)."""
    cap, gamma = 400, 0.9
    template = {"obs": jnp.zeros((2, 1)), "action": jnp.zeros((2, 1)), "ep": jnp.zeros(2, jnp.int32)}
    buf = hcrl.buffer_insert(hcrl.buffer_init(cap, template), {
        "obs": jnp.arange(cap, dtype=jnp.float32)[:, None, None] * jnp.ones((1, 2, 1)),
        "action": jnp.zeros((cap, 2, 1)), "ep": jnp.zeros((cap, 2), jnp.int32)})
    sample = jax.jit(hcrl.sample_future_indices, static_argnums=(2, 3))
    offsets, starts = [], []
    for i in range(40):
        env_idx, row, row_f = sample(buf, jax.random.PRNGKey(i), 4096, gamma)
        offsets.append(np.asarray(row_f) - np.asarray(row))
        starts.append(np.asarray(row))
    offsets, starts = np.concatenate(offsets), np.concatenate(starts)
    k = np.arange(1, cap)
    expected = np.zeros(cap)
    for t in np.unique(starts):  # exact distribution given t, weighted by how often t was drawn
        k_max = cap - 1 - t
        p = gamma ** k[:k_max]
        expected[1:k_max + 1] += (starts == t).sum() * p / p.sum()
    expected /= expected.sum()
    emp = np.bincount(offsets, minlength=cap)[:cap] / len(offsets)
    assert 0.5 * np.abs(emp - expected).sum() < 0.02
    # and the untruncated bulk follows gamma^k: P(k+1)/P(k) ~ gamma for small k
    ratios = emp[2:10] / emp[1:9]
    np.testing.assert_allclose(ratios, gamma, atol=0.05)


# ---------------------------------------------------------------------------------------
# Env invariants, for every registered task (one compiled probe per task)
# ---------------------------------------------------------------------------------------


def env_probe(name):
    """The task and one jitted probe of it. Not kept after its test: each compiled MJX program
    holds 1,200-1,700 memory maps of JIT code, and one process keeping every task's would pass
    the kernel's limit of 65,530 (vm.max_map_count) and crash."""
    env = envs.make_env(name)
    n, steps = 8, 8  # 8 resets (goal variety), 2 of them rolled out 8 steps

    def f(key):
        k_reset, k_act = jax.random.split(key)
        # reset and with_goal one state at a time (lax.map): their unbatched programs compile in
        # about three quarters of the vmapped ones' time; the rollout stays vmapped, as training runs it
        s0 = jax.lax.map(env.reset, jax.random.split(k_reset, n))
        acts = jax.random.uniform(k_act, (steps, 2, env.action_size), minval=-1, maxval=1)

        def one(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.obs

        _, obs = jax.lax.scan(one, jax.tree.map(lambda x: x[:2], s0), acts)  # 2 envs roll out
        if isinstance(env, envs.RegionGoals):
            # a region task starts outside every region (achieved goal zero): the torso is moved
            # into its commanded region, 0.3 off the anchor, so that it has a goal to reach; the
            # far goal names the next region
            region = env.region_of(s0.obs[:, env.state_dim:])
            xy = jnp.asarray(env.anchors)[region] + 0.3
            if isinstance(env, envs.PointMass):  # its state is a dict
                moved = lambda ps, xy: {**ps, "pos": xy}  # noqa: E731
            else:
                moved = lambda ps, xy: env.pipeline_init(ps.q.at[:2].set(xy), ps.qd)  # noqa: E731
            s0 = jax.lax.map(lambda s_xy: env._state(moved(s_xy[0].pipeline_state, s_xy[1])), (s0, xy))
            ach = env.achieved_goal(s0.obs)
            far = jnp.asarray(env.codes)[(env.region_of(ach) + 1) % env.num_regions]
        else:
            ach = env.achieved_goal(s0.obs)
            far = ach + 10 * env.goal_reach_thresh + 1.0
        both = jax.tree.map(lambda x: jnp.concatenate([x, x]), s0)  # one map over both: one compile
        goals = jnp.concatenate([ach, far])
        moved = jax.lax.map(lambda state_goal: env.with_goal(*state_goal), (both, goals))
        on, off = (jax.tree.map(lambda x: x[sl], moved) for sl in (slice(0, n), slice(n, 2 * n)))
        return s0, obs, on, off

    return env, jax.jit(f).lower(jax.random.PRNGKey(0)).compile(compiler_options=PROBE_OPTIONS)


# The default suite probes one or more tasks of every family; the heavier members of the arm,
# pusher and humanoid-maze families (70-150 s of CPU compile each), the largest ant maze and
# ant-ball maze (u_maze and big_maze stay), and ant_region_embed and ant_u_maze_room (the physics
# of ant_region and ant_u_maze with other goal codes, which the region tests check without physics)
# run with HCRL_ALL_ENVS=1.
HEAVY = {"arm_push_easy", "arm_push_hard", "arm_binpick_easy", "arm_binpick_hard", "arm_grasp", "pusher_hard",
         "pusher_reacher", "pusher2", "humanoid_u_maze", "humanoid_big_maze", "humanoid_hardest_maze",
         "ant_hardest_maze", "ant_ball_big_maze", "ant_region_embed", "ant_u_maze_room"}


@pytest.mark.parametrize("name", sorted(envs.REGISTRY))
def test_env_invariants(name):
    if name in HEAVY and not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy task: set HCRL_ALL_ENVS=1 to probe every registered task")
    env, f = env_probe(name)
    s0, obs, on, off = f(jax.random.PRNGKey(0))
    assert env.observation_size == env.state_dim + env.goal_dim
    assert s0.obs.shape == (8, env.observation_size) and obs.shape[-1] == env.observation_size
    assert max(env.goal_indices) < env.state_dim  # the goal map reads the state only
    assert env.achieved_goal(s0.obs).shape == (8, env.goal_dim)
    assert np.all(np.isfinite(np.asarray(obs))) and np.all(np.isfinite(np.asarray(s0.obs)))
    goals = np.asarray(s0.obs[:, env.state_dim:])
    if env.goal_varies:
        assert np.abs(goals - goals[0]).max() > 1e-3, "the goal must vary across resets"
    assert np.all(np.asarray(on.metrics["success"]) == 1.0)
    assert np.all(np.asarray(off.metrics["success"]) == 0.0)
    again = f(jax.random.PRNGKey(0))
    for a, b in zip(jax.tree.leaves((s0, obs)), jax.tree.leaves(again[:2])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # reset and step return the same structure, shapes and dtypes (else a jitted step compiles
    # twice): the probe's lax.scan carries reset's state through step, and scan refuses a carry
    # whose type changes, so reaching this line proves it without tracing either again


MJX_TASKS = ("ant", "ant_u_maze", "ant_push", "ant_region", "humanoid", "cheetah", "reacher", "simple_u_maze",
             "pusher_easy", "pusher_hard", "pusher_reacher", "pusher2", "arm_reach", "arm_push_easy",
             "arm_push_hard", "arm_binpick_easy", "arm_binpick_hard", "arm_grasp")


@pytest.mark.parametrize("name", MJX_TASKS)
def test_mjx_reset_state_steps_as_braxs_init(name):
    """An MJX reset without forward()'s contacts, constraints and accelerations
    (envs.mjx_reset_state) is brax's init wherever it is read: the same observation, metrics and
    done, the same q, qd, x, xd and actuator forces, and after one step every leaf of the state
    bit for bit; and its program is smaller. MJX ant in the default suite; with HCRL_ALL_ENVS=1
    one task of each other family that offers MJX and every pusher and arm (70-150 s of compile
    each for the arms)."""
    if name != "ant" and not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (an MJX task's reset and step): set HCRL_ALL_ENVS=1")
    env = envs.make_env(name, backend="mjx")
    braxs = lambda q, qd: envs.PipelineEnv.pipeline_init(env, q, qd)

    def reset_with(init, key):
        env.pipeline_init = init  # an instance attribute shadows the class's method while traced
        try:
            return env.reset(key)
        finally:
            del env.pipeline_init

    with pytest.raises(ValueError, match="act and ctrl"):  # refused, not silently dropped
        env.pipeline_init(env.sys.init_q, jnp.zeros(env.sys.qd_size()), ctrl=jnp.ones(env.action_size))
    light_eqns = len(jax.make_jaxpr(env.reset)(jax.random.PRNGKey(0)).eqns)
    brax_eqns = len(jax.make_jaxpr(lambda k: reset_with(braxs, k))(jax.random.PRNGKey(0)).eqns)
    assert light_eqns < brax_eqns

    def f(key):
        k_reset, k_act = jax.random.split(key)
        keys = jax.random.split(k_reset, 2)
        ours = jax.lax.map(env.reset, keys)
        theirs = jax.lax.map(lambda k: reset_with(braxs, k), keys)
        both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), ours, theirs)  # one step program
        a = jax.random.uniform(k_act, (2, env.action_size), minval=-1, maxval=1)
        return ours, theirs, jax.vmap(env.step)(both, jnp.concatenate([a, a]))

    ours, theirs, stepped = jax.jit(f).lower(jax.random.PRNGKey(1)).compile(compiler_options=PROBE_OPTIONS)(
        jax.random.PRNGKey(1))
    assert jax.tree.structure(ours) == jax.tree.structure(theirs)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(theirs)):
        assert (a.shape, a.dtype) == (b.shape, b.dtype)
    read = lambda s: (s.obs, s.metrics, s.done, s.pipeline_state.q, s.pipeline_state.qd, s.pipeline_state.x,
                      s.pipeline_state.xd, s.pipeline_state.qfrc_actuator)
    for a, b in zip(jax.tree.leaves(read(ours)), jax.tree.leaves(read(theirs))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for leaf in jax.tree.leaves(stepped):
        np.testing.assert_array_equal(np.asarray(leaf[:2]), np.asarray(leaf[2:]))


@pytest.mark.parametrize("name", ["ant_u_maze", "ant_ball_u_maze", "simple_big_maze", "humanoid_u_maze"])
def test_maze_broadphase_keeps_every_contact_that_touches(name):
    """MJX's broadphase at `Maze.pair_limit` (on by default in a maze) culls only pairs that do
    not touch: on configurations drawn near the walls and corners of every free cell (pressed
    into them, the body at any orientation and joint angles), the contacts in effect (dist < 0,
    what spring, positional and MJX's solver act on) are those of the full model, pair for pair.
    The full model is make_env(maze_broadphase=False); a task without a maze refuses that flag.
    ant_u_maze in the default suite; the ball, simple and humanoid mazes with HCRL_ALL_ENVS=1."""
    if name != "ant_u_maze" and not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (two contact programs of a maze): set HCRL_ALL_ENVS=1")
    from brax import contact, kinematics
    with pytest.raises(ValueError, match="no maze walls"):
        envs.make_env("ant", maze_broadphase=False)
    culled, full = envs.make_env(name), envs.make_env(name, maze_broadphase=False)
    assert envs.mjx.make_data(culled.sys)._impl.ncon < envs.mjx.make_data(full.sys)._impl.ncon
    maze, sys = culled.maze, full.sys
    free_cells = jnp.concatenate([maze.starts, maze.goals, maze.balls])
    free_joint = int(sys.jnt_type[0]) == 0  # the ant and the humanoid; the simple maze's ball slides

    def configuration(key):
        k_cell, k_off, k_q, k_z, k_rot = jax.random.split(key, 5)
        q = sys.init_q + jax.random.uniform(k_q, sys.init_q.shape, minval=-0.6, maxval=0.6)
        xy = free_cells[jax.random.randint(k_cell, (), 0, len(free_cells))]
        xy = xy + jax.random.uniform(k_off, (2,), minval=-0.6, maxval=0.6) * maze.scale  # 0.1 s past the edges
        q = q.at[:2].set(xy)
        if free_joint:
            quat = jax.random.normal(k_rot, (4,))
            q = q.at[2].set(jax.random.uniform(k_z, (), minval=0.1, maxval=1.2)).at[3:7].set(quat / jnp.linalg.norm(quat))
        return kinematics.forward(sys, q, jnp.zeros(sys.qd_size()))[0]

    xs = jax.vmap(configuration)(jax.random.split(jax.random.PRNGKey(0), 512))
    both = jax.jit(jax.vmap(lambda x: (contact.get(culled.sys, x), contact.get(full.sys, x))))
    cc, cf = jax.tree.map(np.asarray, both(xs))
    walls = {culled.sys.mj_model.geom(n).id for n in maze.wall_names()}
    wall_contacts, corners = 0, 0
    for i in range(len(xs.pos)):
        touching = lambda c: sorted((int(c.geom1[i, j]), int(c.geom2[i, j]), float(c.dist[i, j]))
                                    for j in np.flatnonzero(c.dist[i] < 0))
        a, b = touching(cc), touching(cf)
        assert [p[:2] for p in a] == [p[:2] for p in b], f"configuration {i}"
        np.testing.assert_allclose([p[2] for p in a], [p[2] for p in b], rtol=1e-5, atol=1e-6)
        touched = {g for g1, g2, _ in b for g in (g1, g2) if g in walls}
        wall_contacts += sum(1 for g1, g2, _ in b if {g1, g2} & walls)
        corners += len(touched) >= 2
    # the draw reaches what the bound is about: many wall contacts, bodies against two walls at once
    assert wall_contacts > len(xs.pos) / 4 and corners > len(xs.pos) / 100, (wall_contacts, corners)


def loose_boxes_in_a_maze():
    """A model for which every term of Maze.pair_limit counts and none has slack: walls with a
    2 x 2 block (so a geom's grown sphere can meet four at once, the lattice bound) and two loose
    boxes on free joints, which meet the walls and each other in one collision function."""
    maze = envs.Maze("# # # #\n# # # #\n# R G #\n# # # #", 4.0)
    boxes = "".join(f'<body pos="{x} 4 1"><freejoint/><geom type="box" size="0.1 0.15 0.1" margin="0.05"/></body>'
                    for x in (4, 5.5))
    xml = (f'<mujoco><worldbody><geom type="plane" size="40 40 0.1"/>{"".join(maze.wall_geoms())}{boxes}'
           '</worldbody></mujoco>')
    return mujoco.MjModel.from_xml_string(xml), maze


@pytest.mark.parametrize("name", sorted(n for n in envs.REGISTRY if envs.has_maze(n)) + ["loose_boxes"])
def test_maze_pair_limit_holds_every_wall_a_geom_can_reach(name):
    """Maze.pair_limit against a count by brute force, for every maze and a maze with loose boxes
    (pairs of two moving geoms beside wall pairs in one collision function). MJX's broadphase
    keeps, per collision function, the K pairs whose bare bounding spheres have the smallest gap;
    a pair can touch only while that gap is under its two margins, so every pair ranked before it
    has a gap under twice the largest margin, M. K must therefore hold, at any one moment, every
    pair of two moving geoms and, for each moving geom g, every wall whose centre lies within
    r_g + r_wall + M of g's centre. Counted here by placing g's centre on a fine grid over the
    whole maze (horizontal distance only, which can only count more walls): the most walls at
    any one point, at most g's own wall pairs, summed over g, plus the free pairs, is at most K."""
    model, maze = loose_boxes_in_a_maze() if name == "loose_boxes" else (built(name).sys.mj_model, built(name).maze)
    walls = np.array([model.geom(n).id for n in maze.wall_names()])
    wall_xy = model.geom_pos[walls, :2]
    margins = 2 * float(np.max(model.geom_margin))  # M
    lo, hi = wall_xy.min(0) - maze.scale, wall_xy.max(0) + maze.scale
    grid = np.stack(np.meshgrid(*(np.arange(a, b, maze.scale / 50) for a, b in zip(lo, hi)), indexing="ij"), -1).reshape(-1, 2)
    near = np.linalg.norm(grid[:, None, :] - wall_xy[None, :, :], axis=-1)  # (points, walls)
    limit = maze.pair_limit(model)
    most, free_beside_walls = 0, False
    for key, pairs in envs.mjx_collision._geom_groups(model).items():
        if set(key.types) & envs.mjx_collision._GEOM_NO_BROADPHASE:
            continue
        free, movers = 0, {}
        for g1, g2, _ in pairs:
            if g1 in walls or g2 in walls:
                g, w = (g2, g1) if g1 in walls else (g1, g2)
                movers.setdefault(g, []).append(int(np.flatnonzero(walls == w)[0]))
            else:
                free += 1
        need = free
        for g, own in movers.items():
            reach = model.geom_rbound[g] + model.geom_rbound[walls[own]] + margins
            need += int(np.max(np.sum(near[:, own] < reach, axis=1)))
        assert need <= limit, (key.types, need, limit)
        most, free_beside_walls = max(most, need), free_beside_walls or (free > 0 and len(movers) > 0)
    assert most > 0  # the walls meet some moving geom
    assert free_beside_walls == (name == "loose_boxes")  # only the loose boxes test the free term
    if name == "loose_boxes":
        assert most == limit  # the bound is tight here: one pair fewer would drop one that can touch


def test_unknown_env_lists_valid_names():
    with pytest.raises(ValueError, match="point_mass"):
        envs.make_env("no_such_env")


def test_arm_hand_fold_is_brax_fusion():
    """The hand is folded into link7 with brax's own fusion arithmetic (6-decimal printing): MuJoCo's
    exact fold is ~2e-7 off in the finger quats, which split arm_binpick_easy from JaxGCRL's run."""
    from brax.io import mjcf
    import xml.etree.ElementTree as ET
    q = " ".join(map(str, envs.HAND_QUAT))
    xml = (f'<mujoco><worldbody><body name="l7"><joint/><body name="hand" pos="0 0 0.107" quat="{q}">'
           '<geom name="g" size="0.04 0.06" type="capsule" pos="0 0 0.035" quat="1 1 0 0"/>'
           '<body name="lf" pos="0 0 0.0584"><joint/></body>'
           '<body name="rf" pos="0 0 0.0584" quat="0 0 0 1"><joint/></body></body></body></worldbody></mujoco>')
    fused = ET.fromstring(mjcf.fuse_bodies(xml))
    for name, args in (("g", ((0, 0, 0.035), (1, 1, 0, 0))), ("lf", ((0, 0, 0.0584),)),
                       ("rf", ((0, 0, 0.0584), (0, 0, 0, 1)))):
        el = fused.find(f".//*[@name='{name}']")
        assert envs._in_hand(*args) == (el.get("pos"), el.get("quat"))


def test_arm_action_targets_are_float32_like_jaxgcrls():
    """JaxGCRL maps actions to joint targets in float32; float64 constants round 1 ulp away."""
    env = envs.ArmReach()
    lo, hi = envs.ARM_TARGET_MIN.astype(np.float32), envs.ARM_TARGET_MAX.astype(np.float32)
    np.testing.assert_array_equal(np.asarray(env._target_mid), (lo + hi) / np.float32(2))
    np.testing.assert_array_equal(np.asarray(env._target_half), (hi - lo) / np.float32(2))
    assert np.asarray(env._target_mid)[0] != np.float32((envs.ARM_TARGET_MIN[0] + envs.ARM_TARGET_MAX[0]) / 2)


def test_arm_grasp_model_is_jaxgcrls():
    """Fingertips as panda_grasp.xml (classless hinge: no armature or damping; a 5 mm box of 1 g),
    and no DoF beyond JaxGCRL's 25 q / 23 qd: the goal's rest lives in two mocap bodies (extra
    DoFs, even massless, change MJX's float32 arithmetic and so the trajectory)."""
    env = envs.ArmGrasp()
    m = env.sys.mj_model
    assert (m.nq, m.nv, m.nmocap) == (25, 23, 2)
    for side in ("left", "right"):
        j = m.joint(f"{side}_fingertip_joint")
        assert m.dof_armature[j.dofadr[0]] == 0 and m.dof_damping[j.dofadr[0]] == 0
        np.testing.assert_allclose(j.range, [-1e-4, 1e-4])
        b = m.body(f"{side}_fingertip")
        np.testing.assert_allclose(b.mass, [0.001])
        np.testing.assert_allclose(b.inertia, [0.001 * 2e-4 / 12] * 3)
    if not os.environ.get("HCRL_ALL_ENVS"):
        return  # the goal round trip below compiles reset and with_goal (heavy, as env_probe's tasks)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    cube = np.asarray(s.obs[0:3])
    np.testing.assert_allclose(s.obs[24:], np.r_[cube + [0.0375, 0, 0], cube - [0.0375, 0, 0], 0.075], atol=1e-6)
    goal = jnp.arange(7, dtype=jnp.float32) / 10
    np.testing.assert_allclose(jax.jit(env.with_goal)(s, goal).obs[24:], goal, atol=1e-6)


def test_pusher2_has_jaxgcrls_vel_damping():
    """JaxGCRL's pusher2.xml has no vel_damping (0); brax's pusher.xml now says -1 (spring and
    positional read it). pusher_easy/hard keep brax's file as it is."""
    from brax.io import mjcf
    assert mjcf.loads(envs.pusher_xml(2)).vel_damping == 0.0
    assert mjcf.loads(envs.pusher_xml(1)).vel_damping == mjcf.load(envs.brax_asset("pusher.xml")).vel_damping


def _pair_names(env):
    m = env.sys.mj_model
    return {frozenset((m.geom(int(a)).name, m.geom(int(b)).name)) for a, b in zip(m.pair_geom1, m.pair_geom2)}


def test_prune_contacts_drops_only_the_never_touching_pairs():
    """prune_contacts removes exactly the task's never_touching pairs and nothing else of the
    model; a task without such pairs refuses it instead of building the same model."""
    full, pruned = envs.make_env("arm_push_easy"), envs.make_env("arm_push_easy", prune_contacts=True)
    assert _pair_names(full) - _pair_names(pruned) == {frozenset(("left_finger_geom", "right_finger_geom"))}
    assert _pair_names(pruned) < _pair_names(full)
    a, b = full.sys.mj_model, pruned.sys.mj_model
    for field in ("nq", "nv", "nbody", "ngeom", "nu", "body_mass", "geom_size", "geom_pos", "jnt_range"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    for name in ("arm_binpick_easy", "arm_grasp"):
        assert len(_pair_names(envs.make_env(name))) - len(_pair_names(envs.make_env(name, prune_contacts=True))) == 1
    for name in ("pusher_easy", "arm_reach", "ant"):
        with pytest.raises(ValueError, match="no contact pair that can never touch"):
            envs.make_env(name, prune_contacts=True)


def test_split_agent_step_keeps_the_agent_step_and_the_rest_of_the_model():
    """--substeps N on every task: the same agent dt in N physics steps of dt / N, every other
    field of the model as the task's own, and the task's own N the task itself; an analytic task
    and N < 1 are refused, each naming the flag."""
    rng = np.random.default_rng(0)
    for name in sorted(envs.REGISTRY):
        own = envs.make_env(name)
        if not hasattr(own, "_n_frames"):
            with pytest.raises(ValueError, match=f"--substeps: {name} is analytic"):
                envs.make_env(name, substeps=2)
            continue
        n = int(rng.choice([k for k in range(1, 51) if k != own._n_frames]))
        split = envs.split_agent_step(copy.copy(own), n)  # rebinds the copy's sys, not own's
        dt, split_dt, timestep = (float(x) for x in (own.dt, split.dt, split.sys.opt.timestep))
        assert split._n_frames == n and split_dt == pytest.approx(dt, rel=1e-6), name  # float32 timesteps
        assert timestep == pytest.approx(dt / n, rel=1e-6), name
        a, b = (jax.tree_util.tree_flatten_with_path(e.sys)[0] for e in (own, split))
        assert [p for p, _ in a] == [p for p, _ in b]
        for (path, x), (_, y) in zip(a, b):
            if jax.tree_util.keystr(path) != ".opt.timestep":
                np.testing.assert_array_equal(x, y, err_msg=f"{name}{jax.tree_util.keystr(path)}")
        same = envs.split_agent_step(copy.copy(own), own._n_frames)
        assert (same._n_frames, same.sys.opt.timestep) == (own._n_frames, own.sys.opt.timestep)
    via = envs.make_env("reacher", substeps=7)  # what --substeps builds
    assert via._n_frames == 7 and float(via.dt) == pytest.approx(float(envs.make_env("reacher").dt), rel=1e-6)
    with pytest.raises(ValueError, match="--substeps 0: at least 1"):
        envs.make_env("reacher", substeps=0)
    with pytest.raises(ValueError, match="--substeps: point_mass is analytic"):  # before any folder is made
        hcrl.main(parse([*TINY, "--substeps", "2", "--logdir", "/nonexistent/substeps"]))


def _scan_lengths(jaxpr) -> list:
    """The length of every scan in a jaxpr, nested ones included."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan":
            out.append(eqn.params["length"])
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    out += _scan_lengths(inner)
    return out


def test_split_agent_step_is_what_the_env_step_integrates():
    """The env step advances the physics by its pipeline's step scanned over the split's N (the
    brax contract split_agent_step relies on: PipelineEnv.pipeline_step reads _n_frames), traced
    only, no compile."""
    for n in (3, 7):
        env = envs.make_env("reacher", substeps=n)
        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        lengths = _scan_lengths(jax.make_jaxpr(env.step)(state, jnp.zeros(env.action_size)).jaxpr)
        assert lengths.count(n) == 1 and 2 not in lengths, lengths  # 2: reacher's own split


def test_arm_fingers_cannot_touch_within_their_limits():
    """The claim behind the arm's never_touching pair: the finger boxes are 2 * slide + 1 mm
    apart in any arm pose, so at the slides' lower limit 0 they still do not touch."""
    env = envs.make_env("arm_push_easy")
    m = env.sys.mj_model
    d = mujoco.MjData(m)
    g1, g2 = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_finger_geom") for s in ("left", "right"))
    fingers = [m.joint(f"finger_joint{k}") for k in (1, 2)]
    assert all(j.range[0] == 0.0 for j in fingers)
    rng = np.random.default_rng(0)
    for slide in (0.0, 0.01, 0.04):
        d.qpos[:] = m.qpos0
        d.qpos[14:21] = rng.uniform(-3, 3, 7)  # the arm's joints: the gap lives in the hand frame
        for j in fingers:
            d.qpos[j.qposadr[0]] = slide
        mujoco.mj_kinematics(m, d)
        assert mujoco.mj_geomDistance(m, d, g1, g2, 1.0, np.zeros(6)) == pytest.approx(2 * slide + 1e-3, abs=1e-9)


def _fixed_action_rollout(env, steps=20, n=2, actions="uniform"):
    """obs of every step, the final physics state and every step's contact distances, from
    fixed reset keys under fixed actions (env_profile's probe_actions: uniform or bangbang),
    compiled at XLA's default level (tens of MJX steps)."""
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    actions = benchmark("env_profile").probe_actions(actions, steps, n, env.action_size)

    def f(keys, actions):
        def one(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.pipeline_state._impl.contact.dist)
        s, (obs, dist) = jax.lax.scan(one, jax.vmap(env.reset)(keys), actions)
        return obs, s.pipeline_state, dist
    return jax.jit(f).lower(keys, actions).compile(compiler_options=XLA_DEFAULT_LEVEL)(keys, actions)


def test_prune_contacts_keeps_arm_push_easy_rollout():
    """20 steps of arm_push_easy with and without its never-touching finger pair, same keys and
    actions: the pair is never active in the full model, and the trajectories agree to float32
    rounding. They are not bit-identical: 4 fewer contact slots (16 constraint rows) change the
    length of MJX's float32 sums (the 2026-12-16 check: 7e-6 in obs after 20 steps)."""
    if not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (two arm compiles): set HCRL_ALL_ENVS=1")
    full, pruned = envs.make_env("arm_push_easy"), envs.make_env("arm_push_easy", prune_contacts=True)
    obs_a, ps_a, dist_a = _fixed_action_rollout(full)
    obs_b, ps_b, dist_b = _fixed_action_rollout(pruned)
    m = full.sys.mj_model
    fingers = {m.geom("left_finger_geom").id, m.geom("right_finger_geom").id}
    c = ps_a._impl.contact
    slots = np.array([{int(a), int(b)} == fingers for a, b in zip(np.asarray(c.geom1)[0], np.asarray(c.geom2)[0])])
    assert slots.sum() == 4 and dist_a.shape[-1] - dist_b.shape[-1] == 4
    assert np.asarray(dist_a)[..., slots].min() > 0.0  # never active (its margin is 0)
    diff = np.abs(np.asarray(obs_a) - np.asarray(obs_b)).max(axis=(1, 2))  # per step
    print("max |obs difference| per step:", diff)
    assert diff.max() < 1e-4
    for leaf in ("qpos", "qvel"):
        np.testing.assert_allclose(getattr(ps_a, leaf), getattr(ps_b, leaf), atol=1e-4)


def test_cheetah_line_search_bound_keeps_jaxgcrls_trajectory():
    """cheetah's line search is cut from MuJoCo's 50 steps to 8 (CHEETAH_PHYSICS) because the steps
    past the 3rd change nothing in the states seen: 100 steps of full-force strokes (and contacts)
    under both give the same numbers, bit for bit, while a bound below the need (1) changes them."""
    if not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (three cheetah compiles): set HCRL_ALL_ENVS=1")
    ours = envs.make_env("cheetah")
    assert ours.sys.opt.ls_iterations == 8 and ours.sys.mj_model.opt.ls_iterations == 50  # the MJCF's
    theirs = envs.make_env("cheetah")
    theirs.sys = theirs.sys.tree_replace({"opt.ls_iterations": 50})
    short = envs.make_env("cheetah")
    short.sys = short.sys.tree_replace({"opt.ls_iterations": 1})
    obs_a, ps_a, dist_a = _fixed_action_rollout(ours, steps=100, n=4, actions="bangbang")
    obs_b, ps_b, _ = _fixed_action_rollout(theirs, steps=100, n=4, actions="bangbang")
    assert (np.asarray(dist_a) < 0).any()  # the feet touched the floor
    np.testing.assert_array_equal(obs_a, obs_b)
    for leaf in ("qpos", "qvel", "qacc"):
        np.testing.assert_array_equal(getattr(ps_a, leaf), getattr(ps_b, leaf))
    assert np.abs(np.asarray(_fixed_action_rollout(short, steps=100, n=4, actions="bangbang")[0]) - obs_b).max() > 0


def test_arm_push_line_search_bound_keeps_jaxgcrls_trajectory():
    """arm_push's line search is cut from JaxGCRL's 12 steps to 6 (ARM_PUSH_PHYSICS) because the
    steps past the 6th change nothing in the push states seen: 100 steps of full-force strokes,
    with the hand or a finger striking the cube, give the same numbers under both, bit for bit,
    while a bound below the need (3) changes them. Binpick keeps 12 (ARM_PHYSICS)."""
    if not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (three arm compiles): set HCRL_ALL_ENVS=1")
    assert envs.make_env("arm_binpick_easy").sys.opt.ls_iterations == 12
    ours = envs.make_env("arm_push_hard")
    assert ours.sys.opt.ls_iterations == 6 and ours.sys.mj_model.opt.ls_iterations == 12  # the MJCF's
    theirs, short = envs.make_env("arm_push_hard"), envs.make_env("arm_push_hard")
    theirs.sys = theirs.sys.tree_replace({"opt.ls_iterations": 12})
    short.sys = short.sys.tree_replace({"opt.ls_iterations": 3})
    obs_a, ps_a, dist_a = _fixed_action_rollout(ours, steps=100, n=4, actions="bangbang")
    obs_b, ps_b, _ = _fixed_action_rollout(theirs, steps=100, n=4, actions="bangbang")
    c, m = ps_a._impl.contact, ours.sys.mj_model
    cube = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "cube_geom")
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table_geom")
    g1, g2 = np.asarray(c.geom1)[0], np.asarray(c.geom2)[0]
    struck = ((g1 == cube) | (g2 == cube)) & (g1 != table) & (g2 != table)  # the hand's and fingers' slots
    assert struck.any() and (np.asarray(dist_a)[..., struck] < 0).any()  # the cube was struck
    np.testing.assert_array_equal(obs_a, obs_b)
    for leaf in ("qpos", "qvel", "qacc"):
        np.testing.assert_array_equal(getattr(ps_a, leaf), getattr(ps_b, leaf))
    assert np.abs(np.asarray(_fixed_action_rollout(short, steps=100, n=4, actions="bangbang")[0]) - obs_b).max() > 0


def test_env_profile_reads_loops_from_hlo():
    """benchmarks/env_profile.py's reading of an optimised HLO: a known-trip loop runs its body
    n times and never its condition; a data-dependent loop runs the given trips, one condition
    more, and sends each condition's result to the host; a conditional counts one round trip."""
    env_profile = benchmark("env_profile")

    def f(x):
        def body(c, _):
            y = jax.lax.while_loop(lambda v: v[0] < v[1].sum(), lambda v: (v[0] + 1, v[1] * 1.5 + 1), (0, c))[1]
            return jnp.sin(y) * 2 + c, None
        x = jax.lax.scan(body, x, None, length=7)[0]
        return jax.lax.cond(x.sum() > 0, lambda v: jnp.cos(v) + 1, lambda v: v, x)

    text = jax.jit(f).lower(jnp.ones(3)).compile().as_text()
    one, two = env_profile.hlo_structure(text, 1.0), env_profile.hlo_structure(text, 2.0)
    assert (one["while"], one["conditional"]) == (2, 1)
    outer, inner = sorted(one["loops"], key=lambda r: r["depth"])
    assert outer["trip_count"] == 7 and inner["trip_count"] == "data-dependent"
    # one more trip of the inner loop: 7 more bodies and conditions, 7 more round trips
    assert two["kernels_per_call"] - one["kernels_per_call"] == 7 * (inner["body_kernels"] + inner["cond_kernels"])
    assert one["host_round_trips_per_call"] == 7 * (1.0 + 1) + 1
    assert two["host_round_trips_per_call"] == 7 * (2.0 + 1) + 1
    assert one["host_launches_per_call"] == one["kernels_per_call"]  # no command buffers on a CPU


def test_gemm_precision_reads_what_each_product_asks_for():
    """throughput.py's reading of an optimised HLO's matrix products: each product counted once
    under what it asks for, a precision level or a dot algorithm, and nothing for the default,
    whatever JAX's name for it ("bfloat16" is its DEFAULT level, not a bf16 product)."""
    tp = benchmark("throughput")

    def text(*precisions):
        def f(a, b):
            return sum(jnp.dot(a, b * (i + 1), precision=p) for i, p in enumerate(precisions))
        return jax.jit(f).lower(jnp.ones((4, 4)), jnp.ones((4, 4))).compile().as_text()

    assert tp.gemm_precision(text(None, "bfloat16")) == {}
    assert tp.gemm_precision(text("highest", "highest", "BF16_BF16_F32")) == {
        "precision highest,highest": 2, "algorithm dot_bf16_bf16_f32": 1}
    assert tp.gemm_precision(text("tensorfloat32", None)) == {"precision high,high": 1}


@pytest.mark.parametrize("algo", ["sac", "crl"])
def test_throughput_breakdown_times_each_algorithms_own_minibatches(algo):
    """throughput.py's breakdown draws a training step's minibatches with the algorithm's own
    sampler (a TD baseline's transitions, a contrastive method's futures), shaped (updates,
    batch), and the update loop it times takes them and moves the parameters."""
    tp = benchmark("throughput")
    tiny = {"backend": "auto", "episode_length": 10, "batch_size": 12, "unroll_length": 5, "min_replay_size": 10,
            "max_replay_size": 40, "num_eval_envs": 4, "hidden_dim": 16}
    env, args, tr = tp.trainer("point_mass", algo, 4, tiny)
    ts, _, b, keys = tp.replay_and_minibatches(env, args, tr, 1, 3)
    own = hcrl.ALGORITHMS[algo](args, env, hcrl.devices(args)).sample(ts.buffer, jax.random.PRNGKey(1), 2)
    assert type(b) is type(own) and len(b) == len(own)
    for x, y in zip(b, own):
        assert x.shape == (tr.updates_per_step, args.batch_size) + y.shape[1:]
    (params, _), metrics = jax.jit(tp.update_scan(tr, 1))(ts.params, ts.opt, b, keys)
    assert all(np.isfinite(np.asarray(v)).all() for v in jax.tree.leaves(metrics))
    moved = jax.tree.leaves(jax.tree.map(lambda p, q: bool(jnp.any(p != q)), params["actor"], ts.params["actor"]))
    assert any(moved)


@fast
@given(ivs=st.lists(st.tuples(st.integers(0, 1000), st.integers(0, 300)), min_size=1, max_size=12))
def test_kernel_time_counts_busy_time_once(ivs):
    """throughput.py's profile summary: the busy time is the union of the kernels' intervals, so it
    lies between the longest kernel and their sum and equals the sum where kernels run back to
    back; kernels per update are the events over the updates, and every event is in its name's count."""
    tp = benchmark("throughput")
    busy = tp.busy_ns(ivs)
    assert max(d for _, d in ivs) <= busy <= sum(d for _, d in ivs)
    chained = [(sum(d for _, d in ivs[:i]), d) for i, (_, d) in enumerate(ivs)]  # back to back
    assert tp.busy_ns(chained) == sum(d for _, d in ivs)
    events = [(f"k{i % 3}", s, d) for i, (s, d) in enumerate(ivs)]
    t = tp.kernel_time(events, 4)
    span = max(s + d for s, d in ivs) - min(s for s, _ in ivs)
    assert t["kernels_per_update"] == len(ivs) / 4 and t["busy_us_per_update"] * 4e3 == pytest.approx(busy)
    assert t["busy_fraction"] == (pytest.approx(busy / span) if span else 1.0)
    assert sum(k["count_per_update"] for k in t["top_kernels"]) * 4 == len(ivs)


@fast
@given(xs=st.lists(st.floats(-1e3, 1e3, width=32), min_size=1, max_size=6), i=st.integers(0, 5),
       d=st.floats(1e-3, 1.0))
def test_same_outputs_is_bit_identity_and_the_largest_difference(xs, i, d):
    """throughput.py's check of a compiler option against the default program: a tree against
    itself is the same with difference 0; with one element of one leaf moved, it is not, and the
    difference is that move (to float32 rounding), wherever the element sits."""
    tp = benchmark("throughput")
    x = np.asarray(xs, np.float32)
    tree = {"a": x, "b": (np.arange(3.0), x * 2)}
    assert tp.same_outputs(tree, jax.tree.map(np.copy, tree)) == {"same_as_default": True, "max_abs_diff_vs_default": 0.0}
    y = x.copy()
    y[i % len(x)] += d
    moved = tp.same_outputs(tree, {"a": x, "b": (np.arange(3.0), y * 2)})
    assert not moved["same_as_default"]
    assert moved["max_abs_diff_vs_default"] == pytest.approx(2 * abs(np.float64(y[i % len(x)]) - x[i % len(x)]), rel=1e-6)


@pytest.mark.parametrize("backend", ["mjx", "generalized"])
def test_env_profile_probe_steps_as_the_task(backend):
    """The profile's probe (the task's step with its substeps replayed to read the solver: MJX's
    loop and line-search trips counted beside its state, brax generalized's solve rerun) gives
    the task's own trajectory to float32 rounding (the statistics computed in the same program
    change how XLA fuses the step's last ops: 2.8e-8 on MJX, 0 on generalized on 2026-12-24),
    and the rerun solve gives the step's constraint force. Variants are compared probe to probe."""
    if not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (two pusher compiles): set HCRL_ALL_ENVS=1")
    env_profile = benchmark("env_profile")
    env = envs.make_env("pusher_easy", backend=backend)
    run, keys, actions = env_profile.probe_program(env, 2, 4)
    compiled = lambda f: f.lower(keys, actions).compile(compiler_options=XLA_DEFAULT_LEVEL)
    obs, stats, _, final = compiled(run)(keys, actions)
    iters = np.asarray(stats["solver_iterations"])
    limit = env.sys.opt.iterations if backend == "mjx" else env.sys.solver_iterations
    assert iters.shape == (4, 2, env._n_frames) and 0 <= iters.min() and iters.max() <= limit
    assert float(np.asarray(stats["force_error"]).max()) < 1e-4
    plain = compiled(jax.jit(lambda k, a: jax.lax.scan(lambda s, x: (jax.vmap(env.step)(s, x),) * 2,
                                                       jax.vmap(env.reset)(k), a)[1].obs))(keys, actions)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(plain), rtol=0, atol=1e-6)


def test_env_profile_push_actions_bring_the_tip_to_the_object():
    """The profile's "push" probe (closed loop, for contact-rich pusher states): from 8 reset
    states, noise-free, its actions lie in [-1, 1], and the tip's distance to the object falls
    at every one of 8 steps, by at least 0.03 in all; a task without tip and object refuses it."""
    if not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (a pusher compile with a Jacobian inside the rollout): set HCRL_ALL_ENVS=1")
    push_action = benchmark("env_profile").push_action
    env = envs.make_env("pusher_easy", backend="generalized")
    quiet = jnp.zeros(env.action_size)

    def rollout(keys):
        def one(s, _):
            a = jax.vmap(lambda st: push_action(env, st, quiet))(s)
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, a)
        s = jax.vmap(env.reset)(keys)
        return s.obs, jax.lax.scan(one, s, None, length=8)[1]
    obs0, (obs, actions) = jax.jit(rollout)(jax.random.split(jax.random.PRNGKey(3), 8))
    obs = np.concatenate([np.asarray(obs0)[None], np.asarray(obs)])
    gap = np.linalg.norm(obs[..., 7:10] - obs[..., 10:13], axis=-1)  # tip to object CoM, (9, 8)
    assert np.abs(np.asarray(actions)).max() <= 1.0
    assert np.diff(gap, axis=0).max() < 0 and (gap[0] - gap[-1]).min() > 0.03, gap
    with pytest.raises(ValueError, match="neither a pusher task"):
        push_action(envs.make_env("reacher"), None, quiet)


def test_env_profile_push_actions_strike_the_arms_cube():
    """The "push" probe on an arm (joint targets along the fingers' Jacobian): noise-free from 4
    reset states, its actions lie in [-1, 1] with the gripper shut, the fingers close in on the
    cube in every env, and within 40 steps they slide the cube across the table in at least one."""
    if not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("heavy (an arm compile with a Jacobian inside the rollout): set HCRL_ALL_ENVS=1")
    push_action = benchmark("env_profile").push_action
    env = envs.make_env("arm_push_easy")
    quiet = jnp.zeros(env.action_size)

    def cube_and_fingers(s):
        return s.pipeline_state.q[:, 0:3], s.pipeline_state.x.pos[:, jnp.asarray(env._fingers)].mean(axis=1)

    def rollout(keys):
        def one(s, _):
            a = jax.vmap(lambda st: push_action(env, st, quiet))(s)
            s = jax.vmap(env.step)(s, a)
            return s, (*cube_and_fingers(s), a)
        s = jax.vmap(env.reset)(keys)
        return cube_and_fingers(s), jax.lax.scan(one, s, None, length=40)[1]
    (cube0, fingers0), (cube, fingers, actions) = jax.jit(rollout)(jax.random.split(jax.random.PRNGKey(0), 4))
    actions = np.asarray(actions)
    assert np.abs(actions).max() <= 1.0 and (actions[..., 4] > 0).all()
    gap0 = np.linalg.norm(np.asarray(fingers0) - np.asarray(cube0), axis=-1)
    gap = np.linalg.norm(np.asarray(fingers) - np.asarray(cube), axis=-1).min(axis=0)
    assert (gap < gap0 - 0.05).all(), (gap0, gap)
    cube = np.asarray(cube)[..., :2]  # in the plane: the cube settles onto the table in the first steps
    assert np.linalg.norm(cube[-1] - cube[4], axis=-1).max() > 0.01


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**16), shape=st.sampled_from([(41, 1, 1), (60, 2, 7), (120, 4, 9)]))
def test_env_profile_bangbang_actions_are_full_strokes_that_switch(seed, shape):
    """The profile's "bangbang" probe actions: every entry is -1 or +1; each actuator holds its
    sign for 2 to 20 steps at a time (half its period of 4-40 steps); the "uniform" ones lie in
    [-1, 1]; the draw depends on the seed alone."""
    probe_actions = benchmark("env_profile").probe_actions
    steps, n, size = shape  # few shapes: each new one compiles the draws again
    a = np.asarray(probe_actions("bangbang", steps, n, size, seed))
    assert a.shape == (steps, n, size) and set(np.unique(a)) <= {-1.0, 1.0}
    for series in a.reshape(steps, -1).T:
        at = np.flatnonzero(np.diff(series)) + 1  # the steps where the sign changes
        runs = np.diff(np.r_[0, at, steps])
        assert len(at) >= 2 and runs.max() <= 20 and runs[1:-1].min(initial=2) >= 2, runs
    u = np.asarray(probe_actions("uniform", steps, n, size, seed))
    assert u.shape == a.shape and np.abs(u).max() <= 1.0
    np.testing.assert_array_equal(a, probe_actions("bangbang", steps, n, size, seed))
    with pytest.raises(ValueError, match="--actions 'random'"):
        probe_actions("random", steps, n, size, seed)


@settings(max_examples=200, deadline=None)
@given(est=st.floats(1.0, 20_000.0))
def test_reproduce_calls_needed_is_the_fewest_that_hold_a_group(est):
    """A group of estimate est takes n calls of GROUP_TARGET_S, each after the first paying a
    restart: n calls hold it, n - 1 do not."""
    R = benchmark("reproduce")
    n = R.calls_needed(est)
    room = lambda k: k * R.GROUP_TARGET_S - (k - 1) * R.RESTART_S
    assert est <= room(n) and (n == 1 or est > room(n - 1))


@settings(max_examples=60, deadline=None)
@given(a=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=5), b=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=5),
       shift=st.floats(-1.0, 1.0))
def test_reproduce_permutation_p_is_a_two_sided_exact_test(a, b, shift):
    """The comparison tables' p: symmetric in its two rows, unchanged by a shift of every value,
    at most 1 and never below the two extreme deals' share (1 where the two rows hold the same
    values, that share where every seed of one row lies above every seed of the other); and the
    share of deals at least as far from zero, counted here one deal at a time."""
    R = benchmark("reproduce")
    a, b = np.round(np.asarray(a), 3), np.round(np.asarray(b), 3)  # ties stay ties under the shift
    p = R.permutation_p(a, b)
    deals = math.comb(len(a) + len(b), len(a))
    assert p == pytest.approx(R.permutation_p(b, a)) == pytest.approx(R.permutation_p(a + shift, b + shift))
    assert (2 if len(a) == len(b) else 1) / deals - 1e-12 <= p <= 1.0
    pooled = np.concatenate([a, b])
    far = sum(abs(pooled[list(i)].mean() - np.delete(pooled, list(i)).mean()) >= abs(a.mean() - b.mean()) - 1e-9
              for i in itertools.combinations(range(len(pooled)), len(a)))
    assert p == pytest.approx(far / deals)
    assert R.permutation_p(a, a.copy()) == 1.0
    high = np.arange(5) + 10.0
    assert R.permutation_p(high, np.arange(5.0)) == pytest.approx(2 / 252)


@settings(max_examples=30, deadline=None)
@given(epoch=st.integers(300_000, 800_000), ref_epoch=st.integers(300_000, 800_000),
       target=st.integers(1_000_000, 9_000_000), data=st.data())
def test_reproduce_comparison_reads_each_row_at_its_own_nearest_evaluation(epoch, ref_epoch, target, data):
    """Against the reference, a line is read at its own evaluation nearest the mark, and the
    reference at its own, even where the two rows' epochs hold different env-step counts (the TD
    baselines' against HCRL's); the cell is the difference of those means with their p, or "–"
    where either row has no evaluation within an epoch of the mark."""
    R = benchmark("reproduce")
    seeds = st.lists(st.floats(0.0, 1.0), min_size=2, max_size=5)

    def rows(ep, reach):  # evaluations every epoch up to `reach` epochs, each seed's value drawn
        out, at_target = [], None
        for k in range(1, reach + 1):
            vals = np.round(np.asarray(data.draw(seeds)), 3)
            if at_target is None or abs(k * ep - target) < abs(at_target[0] - target):
                at_target = (k * ep, vals)
            out += [{"env_steps": k * ep, "seed": i + 1, "sampled_success_rate": v} for i, v in enumerate(vals)]
        return out, at_target

    reach = target // min(epoch, ref_epoch) + 2
    (line, (_, a)), (ref, (_, b)) = rows(epoch, reach), rows(ref_epoch, reach)
    got = R.versus_cell(line, epoch, ref, ref_epoch, "sampled_success_rate", target)
    assert got == f"{a.mean() - b.mean():+.2f} (p {R.permutation_p(a, b):.3f})"
    short = [r for r in ref if r["env_steps"] < target - ref_epoch]  # the reference stops before the mark
    assert R.versus_cell(line, epoch, short, ref_epoch, "sampled_success_rate", target) == "–"


def test_reproduce_groups_fit_their_calls():
    """Every paper row's groups at --calls 1, 2, 3 take at most that many calls, one more seed would
    not (unless the row has no more), more calls never make groups smaller, and `run` starts a group
    only where this call and the calls after it hold it. ant_u_maze__hcrl: 3+2 seeds in one call
    each, all 5 over two calls."""
    R = benchmark("reproduce")
    table = R.TABLES["paper"]()
    for row in table.rows:
        sizes = [R.group_size(row, None, c) for c in (1, 2, 3)]
        assert sizes == sorted(sizes), (row.id, sizes)
        for c, k in zip((1, 2, 3), sizes):
            if R.estimate_s(row, 1) is None or R.calls_needed(R.estimate_s(row, 1)) > c:
                continue  # one seed is more than c calls: one seed per group, --multi-call
            assert R.calls_needed(R.estimate_s(row, k)) <= c, (row.id, c, k)
            assert k == row.seeds or R.calls_needed(R.estimate_s(row, k + 1)) > c, (row.id, c, k)
    maze = table.by_id("ant_u_maze__hcrl")
    assert R.split_seeds(range(1, 6), R.group_size(maze)) == [(1, 3), (4, 5)]
    assert R.group_size(maze, None, 2) == 5 and R.group_size(maze, 2, 3) == 2  # --group-size wins
    whole, work = R.Group(maze, 1, 5), R.Path(os.devnull)
    est = R.estimate_s(maze, 5)
    assert R.calls_needed(est) == 2 and R.group_cost_s(maze, 5) == est + R.RESTART_S
    assert "more than 1" in R.fits(whole, work, 540.0, False, 1) and R.fits(whole, work, 540.0, True, 1) is None
    later = R.GROUP_TARGET_S - R.RESTART_S  # what the second call gives the group
    assert R.fits(whole, work, est + R.STARTUP_S - later + 1.0, False, 2) is None
    assert "left in this call" in R.fits(whole, work, est + R.STARTUP_S - later - 1.0, False, 2)


def test_reproduce_timed_tasks_cost_less_per_seed_in_bigger_groups():
    """On the tasks whose training steps were timed, a group's estimate grows with its seeds
    (strictly where one seed and five were timed; where only five were, fewer seeds are taken at
    five seeds' step), by less than a group of one each time (the timed steps' shared part is
    paid once), and at the timed seeds HCRL's training is the timed steps' and its 20 evaluations
    of 1000 env steps step twice the group's envs at the collect's pace.
    Every row of the manipulation and simple tasks has an estimate."""
    R = benchmark("reproduce")
    table = R.TABLES["paper"]()
    assert all(R.estimate_s(r, 1) is not None for r in table.rows if r.task in R.PUSH_ARM + R.SIMPLE)
    rows = [r for r in table.rows if r.task in R.TIMED_STEPS_S and R.estimate_s(r, 1) is not None]
    assert {r.task for r in rows} == set(R.TIMED_STEPS_S) and {"hcrl", "crl", "sac"} <= {r.algo for r in rows}
    for row in rows:
        est = [R.estimate_s(row, k) for k in range(1, row.seeds + 1)]
        one = est[0] - R.FIXED_S[row.algo]
        both = 1 in R.TIMED_STEPS_S[row.task]
        for k in range(1, len(est)):
            assert (est[k - 1] < est[k] if both else est[k - 1] == est[k]) and est[k] < est[k - 1] + one, (row.id, est)
    for row in (r for r in rows if r.algo == "hcrl"):
        for k in R.TIMED_STEPS_S[row.task]:
            collect, step = R.TIMED_STEPS_S[row.task][k]
            steps = 10_110_464 / (256 * 62)
            pair = R.timed_step_s(row.task, 2 * k)[0]  # both evaluations side by side: 2k seeds' envs
            want = R.FIXED_S["hcrl"] + steps * step + 20 * 1000 / 62 * pair
            assert R.estimate_s(row, k) == pytest.approx(want * row.total / R.DEFAULT_TOTAL), (row.id, k)


def test_reproduce_sizes_the_td_baselines_from_their_timed_steps_on_ant():
    """SAC's and TD3's updates cost per env step what their training steps timed on ant say against
    HCRL's (the update part of a step over its unroll, at one seed and at five), HER rows as their
    base algorithm's; so a TD group on ant is estimated cheaper than HCRL's of as many seeds, and
    never below the timed training steps of its 10.11M env steps alone. Against the five-seed
    groups that ran on ant, the estimate errs long, by less than a quarter."""
    R = benchmark("reproduce")
    table = R.TABLES["paper"]()
    ref_unroll, ref = R.ANT_STEPS_S["hcrl"]
    assert set(R.TD_ALGOS.values()) == set(R.ANT_STEPS_S) - {"hcrl"}
    assert all(hcrl.ALGO_DEFAULTS[a]["unroll_length"] == u for a, (u, _) in R.ANT_STEPS_S.items())
    for algo, base in R.TD_ALGOS.items():
        assert base == algo.removesuffix("_her") and R.UPDATE_S[algo] == R.UPDATE_S[base], algo
        unroll, timed = R.ANT_STEPS_S[base]
        row, hcrl_row = table.by_id(f"ant__{algo}"), table.by_id("ant__hcrl")
        for k in (1, 5):
            x = ((timed[k][1] - timed[k][0]) / unroll) / ((ref[k][1] - ref[k][0]) / ref_unroll)
            assert R.UPDATE_S[algo] / R.UPDATE_S["hcrl"] == pytest.approx(x, rel=0.05), (algo, k)
            assert R.TRAIN_ENV_STEPS / (256 * unroll) * timed[k][1] <= R.estimate_s(row, k) < R.estimate_s(hcrl_row, k)
        ran = json.loads((R.RESULTS / f"ant__{algo}" / "seeds_1-5" / "summary.json").read_text())["wall_s"]
        assert ran <= R.estimate_s(row, 5) < 1.25 * ran, (algo, ran)


def test_reproduce_sizes_crl_on_timed_tasks_from_its_groups_that_ran():
    """On a task whose HCRL step was timed, CRL's training step is that step times what CRL's five-
    seed group there spent a step (train_s over the 637 steps of 10.11M env steps) against it; a task
    without such a group takes the larger ratio. The estimates with their restarts then err long
    against the groups' wall time, by less than a quarter."""
    R = benchmark("reproduce")
    table = R.TABLES["paper"]()
    steps = R.TRAIN_ENV_STEPS / R.ENV_STEPS_PER_STEP
    for task, x in R.CRL_STEP_X.items():
        ran = json.loads((R.RESULTS / f"{task}__crl" / "seeds_1-5" / "summary.json").read_text())
        assert ran["config"]["num_seeds"] == 5 and ran["env_steps"] == R.TRAIN_ENV_STEPS, task
        assert x == pytest.approx(ran["train_s"] / steps / R.TIMED_STEPS_S[task][5][1], rel=0.01), task
        assert ran["wall_s"] <= R.group_cost_s(table.by_id(f"{task}__crl"), 5) < 1.25 * ran["wall_s"], task
    for task in set(R.TIMED_STEPS_S) - set(R.CRL_STEP_X):
        row = table.by_id(f"{task}__crl")
        step = R.timed_step_s(task, 5)[1] * max(R.CRL_STEP_X.values())
        evaluations = R.EVAL_STEPS / R.UNROLL * R.timed_step_s(task, 10)[0]
        assert R.estimate_s(row, 5) == pytest.approx(R.FIXED_S["crl"] + steps * step + evaluations), task


def test_reproduce_takes_a_group_held_on_this_machine_first(tmp_path):
    """A group whose checkpoint WORK holds goes before every other, whatever its row's place in the
    table; a group whose run left no checkpoint (died before its first) keeps its place, and the
    others keep their order."""
    R = benchmark("reproduce")
    rows = R.TABLES["paper"]().rows
    groups = [R.Group(r, 1, 3) for r in rows[:4]]

    def run_of(g, checkpoint):
        run = tmp_path / g.row.id / g.name / "run"
        (run / "checkpoints").mkdir(parents=True)
        (run / "summary.json").write_text("{}")
        if checkpoint:
            (run / "checkpoints" / "step_000000001.npz").write_bytes(b"")

    assert R.held_first(groups, tmp_path) == groups
    run_of(groups[2], checkpoint=False)
    assert R.held_first(groups, tmp_path) == groups
    run_of(groups[3], checkpoint=True)
    assert R.held_first(groups, tmp_path) == [groups[3]] + groups[:3]


def test_reproduce_new_group_runs_the_rows_flags_checkpointing_every_fifth_evaluation(tmp_path):
    """A group that starts runs hcrl.py on its row's flags, its seeds and folder, pausing in time,
    with a checkpoint at every CHECKPOINT_EVERY-th evaluation (and so at the end) rather than every
    one: hcrl.py's parser reads the command back as that."""
    R = benchmark("reproduce")
    row = R.TABLES["paper"]().by_id("ant_u_maze__hcrl")
    cmd, why = R.next_command(R.Group(row, 4, 5), tmp_path / "work", tmp_path / "results", 500.0, None, False)
    assert why == "starts" and cmd[1].endswith("hcrl.py")
    args = hcrl.parse_args(cmd[2:])
    assert (args.env, args.algo, args.seed, args.num_seeds) == ("ant_u_maze", "hcrl", 4, 2)
    assert args.checkpoint_every == R.CHECKPOINT_EVERY > 1
    assert 0 < args.stop_after_seconds < 500.0 and args.progress_every == 0
    assert args.logdir == str(tmp_path / "work" / row.id / "seeds_4-5")


def test_every_mutant_still_applies_and_changes_its_file():
    """benchmarks/mutants.py's mutants each find their text exactly once in today's hcrl.py or
    envs.py and change it: a mutant whose text has moved on would be reported "not applied", and
    one that changes nothing would be reported as a hole in the suite. The mutants' runs leave
    this test out (FAST): on a mutated copy it fails first and would be named as the catch."""
    M = benchmark("mutants")
    here = os.path.dirname(os.path.abspath(__file__))
    src = {f: open(os.path.join(here, f)).read() for f in ("hcrl.py", "envs.py")}
    assert set(M.MUTANTS) == set(M.HCRL_MUTANTS) | set(M.ENVS_MUTANTS)
    for name, (_, old, new, file) in M.MUTANTS.items():
        assert src[file].count(old) == 1 and old != new, name
    # this test fails on every mutated copy, so the mutants' runs must leave it out
    assert "every_mutant_still_applies" in M.FAST.split("not (", 1)[1]


def test_render_ant_frames():
    """MuJoCo's headless renderer draws the task (skipped where this machine has no OpenGL)."""
    env = envs.make_env("ant")
    # 3 reset states as 3 frames; reset alone compiles in a sixth of the time of env_probe's step
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 3))
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        frames = envs.render(env, s0, width=64, height=48)
    except RuntimeError as e:
        pytest.skip(str(e))
    assert frames.shape == (3, 48, 64, 3) and frames.dtype == np.uint8
    assert frames.std() > 10  # not a blank image


def test_capture_video_writes_a_png(tmp_path):
    summary, _, _ = run_cli(tmp_path, "--capture-video")
    pngs = sorted(os.listdir(os.path.join(summary["run_dir"], "videos")))
    assert len(pngs) == 2 and all(open(os.path.join(summary["run_dir"], "videos", p), "rb").read(8) == b"\x89PNG\r\n\x1a\n" for p in pngs)


@pytest.mark.parametrize("algo", ["hcrl", "td3"])
def test_evaluation_plays_each_start_and_goal_both_ways(algo):
    """Every evaluation reports sampled actions (the headline: the paper's evaluator) and the
    deterministic tanh(mean), from the same starts and goals. A policy whose std is at its floor
    acts (almost) deterministically, so the two agree on the same episodes; a wide one differs."""
    _, train, ts = nets_and_batch()[:3] if algo == "hcrl" else td_setup("td3")[1:]
    evaluate = jax.jit(train.evaluate)
    res = jax.device_get(evaluate(ts.params["actor"], jax.random.PRNGKey(5)))
    metrics = ("success_rate", "time_near_goal", "final_dist", "episode_length")
    assert set(res) == {f"{p}_{m}" for p in ("sampled", "deterministic") for m in metrics}
    assert hcrl.HEADLINE == "sampled_success_rate" and 0.0 <= res[hcrl.HEADLINE] <= 1.0
    assert res["sampled_final_dist"] != res["deterministic_final_dist"]  # other actions: other end points
    again = jax.device_get(evaluate(ts.params["actor"], jax.random.PRNGKey(5)))
    assert again == res
    if algo == "hcrl":  # log_std at its floor (-5) through a large negative bias of the raw head
        actor = jax.tree_util.tree_map_with_path(
            lambda p, x: x.at[2:].set(-1e3) if "Dense_2" in jax.tree_util.keystr(p) and x.ndim == 1 else x,
            ts.params["actor"])
        narrow = jax.device_get(evaluate(actor, jax.random.PRNGKey(5)))
        np.testing.assert_allclose(narrow["sampled_final_dist"], narrow["deterministic_final_dist"], rtol=0.05)


class ScriptedState(NamedTuple):
    obs: jax.Array
    done: jax.Array
    metrics: dict
    t: jax.Array
    reach: jax.Array
    end: jax.Array


class ScriptedEnv:
    """Episodes whose outcome is known in closed form: episode i ends after end_i steps and is
    near its goal on steps reach_i and reach_i + 1 only (both drawn from 1..length, so some
    episodes end before they reach it); dist is the step count plus the action's first entry."""

    def __init__(self, length):
        self.length = length

    def reset(self, key):
        reach, end = jax.random.randint(key, (2,), 1, self.length + 1)
        zero = jnp.zeros(())
        return ScriptedState(jnp.zeros(3), zero, {"success": zero, "dist": zero}, jnp.zeros((), jnp.int32), reach, end)

    def step(self, st, action):
        t = st.t + 1
        near = ((t == st.reach) | (t == st.reach + 1)).astype(jnp.float32)
        return st._replace(t=t, done=(t >= st.end).astype(jnp.float32),
                           metrics={"success": near, "dist": t + action[0]})


def test_evaluation_metrics_are_per_episode_and_stop_at_its_end():
    """success_rate: the fraction of episodes near the goal at any step before their end (not
    at the last step, not after the end: SPEC.md); time_near_goal: the steps near it before the
    end; final_dist: dist at the end; episode_length: steps to the end, both ways of acting, each
    reported under its own name (the stub samples 1 and its tanh(mean) is 0, which dist shows)."""
    length, n = 10, 256
    env = ScriptedEnv(length)
    args = types.SimpleNamespace(num_eval_envs=n, episode_length=length)
    zeros = lambda obs: jnp.zeros((obs.shape[0], 2))  # noqa: E731
    algo = types.SimpleNamespace(nets=types.SimpleNamespace(actor=types.SimpleNamespace(
        apply=lambda p, obs: (zeros(obs), zeros(obs)))), act=lambda p, obs, k: zeros(obs) + 1)
    key = jax.random.PRNGKey(3)
    res = jax.device_get(jax.jit(hcrl.make_evaluate(args, env, algo, hcrl.SINGLE))(None, key))
    first = jax.vmap(env.reset)(hcrl.SINGLE.split(key, n))
    reach, end = np.asarray(first.reach), np.asarray(first.end)
    assert (reach > end).any() and (reach + 1 == end).any() and (reach < end - 1).any()
    near_steps = (reach <= end).astype(int) + (reach + 1 <= end)
    for way, action in (("sampled", 1.0), ("deterministic", 0.0)):
        want = {"success_rate": (reach <= end).mean(), "time_near_goal": near_steps.mean(),
                "final_dist": end.mean() + action, "episode_length": end.mean()}
        for m, v in want.items():
            np.testing.assert_allclose(res[f"{way}_{m}"], v, rtol=1e-6, err_msg=f"{way}_{m}")


def test_auto_reset_draws_new_goals():
    """Inside a rollout, every episode restarts with a fresh goal (JaxGCRL #53 kept the first)."""
    env = envs.make_env("point_mass")
    es = hcrl.env_reset(env, jax.random.PRNGKey(0), 8)
    goals = [np.asarray(es.inner.obs[:, 4:])]
    step = jax.jit(lambda es, a, k: hcrl.env_step(env, 5, es, a, k))
    for i in range(15):
        es, tr = step(es, jnp.zeros((8, 2)), jax.random.PRNGKey(i + 1))
        if i % 5 == 4:
            assert np.all(np.asarray(tr.truncated)) and np.all(np.asarray(es.t) == 0)
            goals.append(np.asarray(es.inner.obs[:, 4:]))
    assert np.all(np.asarray(es.ep) == 3)
    for a, b in zip(goals, goals[1:]):
        assert np.all(np.abs(a - b).max(axis=1) > 1e-6)


# ---------------------------------------------------------------------------------------
# Tiny end-to-end runs through the CLI
# ---------------------------------------------------------------------------------------
def run_cli(tmp_path, *extra):
    summary = hcrl.main(parse([*tiny_for(extra), "--logdir", str(tmp_path), *extra]))
    rows = list(csv.DictReader(open(os.path.join(summary["run_dir"], "progress.csv"))))
    on_disk = json.load(open(os.path.join(summary["run_dir"], "summary.json")))
    return summary, rows, on_disk


def test_git_state_names_the_commit_and_uncommitted_changes(tmp_path):
    """A run records its commit, and whether tracked files differed from it; outside a
    checkout, or from a copy of the sources that the checkout around it does not track (an
    ignored folder), both are "unknown", never a guess."""
    unknown = {"git_commit": "unknown", "git_dirty": "unknown"}
    assert hcrl.git_state(str(tmp_path)) == unknown
    git = lambda *cmd: subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *cmd],  # noqa: E731
                                      cwd=tmp_path, check=True, capture_output=True)
    git("init", "-q")
    for f in ("hcrl.py", "envs.py", ".gitignore"):
        (tmp_path / f).write_text("copies/\n" if f == ".gitignore" else "a = 1\n")
    git("add", "hcrl.py", "envs.py", ".gitignore")
    git("commit", "-q", "-m", "c")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    (tmp_path / "untracked.txt").write_text("x")  # untracked files do not make a run dirty
    assert hcrl.git_state(str(tmp_path)) == {"git_commit": head, "git_dirty": False}
    (tmp_path / "copies").mkdir()
    for f in ("hcrl.py", "envs.py"):
        shutil.copy(tmp_path / f, tmp_path / "copies" / f)
    assert hcrl.git_state(str(tmp_path / "copies")) == unknown
    (tmp_path / "envs.py").write_text("a = 2\n")
    assert hcrl.git_state(str(tmp_path)) == {"git_commit": head, "git_dirty": True}


@pytest.mark.parametrize("extra", [
    [], ["--ablation", "stop_grad"], ["--ablation", "state_goal"], ["--goal-sampling", "fixed"],
    ["--algo", "crl"], ["--contrastive-loss", "sigmoid", "--energy", "dot"],
    ["--algo", "sac"], ["--algo", "sac_her"], ["--algo", "td3"], ["--algo", "td3_her"],
])
def test_end_to_end_outputs(tmp_path, extra):
    summary, rows, on_disk = run_cli(tmp_path, *extra)
    plan = summary["plan"]
    assert summary["env_steps"] == plan["total_env_steps"] >= 400
    assert on_disk["status"] == "done" and on_disk["env_steps"] == summary["env_steps"]
    assert len(rows) == 2 and int(rows[-1]["env_steps"]) == summary["env_steps"]
    for key in ["sampled_success_rate", "deterministic_success_rate", "sampled_time_near_goal",
                "deterministic_final_dist", "sps"]:
        assert np.isfinite(float(rows[-1][key]))
        assert key == "sps" or on_disk["final"][key]["per_seed"]
    assert 0.0 <= float(rows[-1]["sampled_success_rate"]) <= 1.0
    assert on_disk["headline"] == "sampled_success_rate"
    assert on_disk["config"]["backend"] == "analytic" and on_disk["config"]["energy"] in ENERGIES + ["auto"]
    assert on_disk["compile_s"] > 0 and on_disk["steady_sps"] > 0 and on_disk["versions"]["jax"] == jax.__version__
    # the run's clock starts with main's work: the env, the tracing and the init (startup_s, tens of
    # ms even for a point mass whose programs are cached) are on it, and so is every part timed after
    seg = on_disk["segments"][0]
    assert seg["startup_s"] > 0.01 and seg["startup_s"] + seg["prefill_s"] + seg["train_s"] <= seg["wall_s"], seg
    assert seg["compile_s"] <= seg["wall_s"] and on_disk["startup_s"] == seg["startup_s"]
    # start_s: from there to the first epoch, so the init, the prefill and every compile it waited on
    assert max(seg["startup_s"] + seg["prefill_s"], seg["compile_s"]) <= seg["start_s"] <= seg["wall_s"] - seg["train_s"]
    assert on_disk["start_s"] == seg["start_s"]


@settings(max_examples=5, deadline=None)
@given(before=st.floats(0.5, 1e4))
def test_the_runs_clock_starts_where_main_began(tmp_path_factory, before):
    """RunLog keeps the time main began as the run's clock (what the stop budget, elapsed_s and
    wall_s count from), and startup_s is the time from there to the log's opening: the env, the
    tracing, the init and the compiles begun beside it are on the clock; start_s, from there to
    the first training epoch, too."""
    args, *_ = nets_and_batch()
    started = time.time() - before
    log = hcrl.RunLog(args, args, str(tmp_path_factory.mktemp("log")), hcrl.run_plan(args), np.arange(1, 2), 1, started)
    try:
        assert log.start == started and log.seg["startup_s"] == pytest.approx(before, abs=1.0)
        log.update_totals()
        assert log.summary["startup_s"] == log.seg["startup_s"] <= log.seg["wall_s"]
        log.training_starts()  # start_s counts from main's start too, not from the log's opening
        log.update_totals()
        assert log.seg["start_s"] == pytest.approx(before, abs=1.0) and log.seg["start_s"] >= log.seg["startup_s"]
        assert log.summary["start_s"] == log.seg["start_s"]
    finally:
        log.logger.close()


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
@pytest.mark.parametrize("concurrent,loops", [("auto", "auto"), ("off", "on"), ("on", "off"), ("off", "off")])
def test_run_programs_compile_with_the_cpu_options_on_a_cpu_only(monkeypatch, backend, concurrent, loops):
    """init, prefill, the epoch and evaluate each get cpu_compiler_options() (the older fusion
    emitters: an arm's prefill at 2 seeds compiles in seconds, not over an hour) when the backend
    is the CPU; off a CPU each of them gets the command buffers' concurrent schedule and their
    loops as graphs, both defaults on the point mass's physics (and XLA takes both options by name
    and value), each dropped by its flag, and no options at all with both off; throughput.py's
    env-only ceiling gets what a default run's programs get. Traced only: jax.jit is replaced by
    a recorder."""
    args, train, _, _ = nets_and_batch(("--num-seeds", "2", "--concurrent-kernels", concurrent, "--graph-loops", loops))
    on = lambda flag: "on" if flag == "auto" else flag  # noqa: E731
    assert args.backend == "analytic" and (args.concurrent_kernels, args.graph_loops) == (on(concurrent), on(loops))
    concurrent, loops = concurrent != "off", loops != "off"
    gpu = {**(hcrl.CONCURRENT_KERNELS if concurrent else {}), **(hcrl.GRAPH_LOOPS if loops else {})}
    want = hcrl.cpu_compiler_options() if backend == "cpu" else (gpu or None)
    if loops:  # a loop nest joins a graph only with both loop kinds, beside the usual kernels
        assert {"WHILE", "CONDITIONAL", "FUSION", "CUBLAS"} <= set(gpu["xla_gpu_enable_command_buffer"].split(","))
    jax.jit(lambda x: x + 1, compiler_options=gpu).lower(1.0).compile()  # known options, valid values
    seen = []
    monkeypatch.setattr(hcrl.jax, "default_backend", lambda: backend)
    monkeypatch.setattr(hcrl.jax, "jit", lambda f, **kw: seen.append(kw.get("compiler_options", "absent")) or f)
    assert len(hcrl.jitted(train, args, hcrl.run_plan(args))) == len(seen) == 4
    assert seen == [want] * 4
    if concurrent and loops:  # the env-only ceiling compiles as a default run's programs do
        assert benchmark("throughput").training_options(args.env, args.backend) == want


@pytest.mark.parametrize("task,physics", [*(("ant", p) for p in envs.BACKENDS), ("reacher", "generalized"),
                                          ("pusher_easy", "generalized"), ("reacher", "mjx")])
def test_gpu_options_auto_are_off_exactly_where_they_slowed_that_task(monkeypatch, task, physics):
    """validate() resolves --graph-loops and --concurrent-kernels auto by the env's physics, as
    measured in training steps, unless a task of that physics was measured the other way: loops
    off for MJX (its solver's while loop stops on a tolerance, so each trip would be a conditional
    node in the graph) and for generalized, the concurrent schedule off for generalized only (a
    pusher's env step 1.3x slower under either option, the pushers' step 6% slower with both),
    both on for spring and positional, and for reacher on generalized (its step 1.53x faster with
    both); reacher on MJX follows MJX. The env-only ceiling of that task and physics compiles as
    such a run does; on and off are kept whatever the physics, and compiler options are never asked
    of an unresolved auto (a GPU's options would then depend on whoever resolved it). The rule reads
    only the task's name and physics, so the env is built as ant and named as the task (a pusher's
    or reacher's build is slow on a CPU)."""
    env = envs.make_env("ant", backend=physics)
    env.name = task
    argv = [*TINY, "--env", task, "--backend", physics]
    auto = hcrl.validate(parse(argv), env)
    on_anyway = (task, physics) == ("reacher", "generalized")
    assert auto.backend == physics and auto.env == task
    assert auto.graph_loops == ("off" if physics in ("mjx", "generalized") and not on_anyway else "on")
    assert auto.concurrent_kernels == ("off" if physics == "generalized" and not on_anyway else "on")
    assert hcrl.with_gpu_defaults(hcrl.Args(env=task, backend=physics)) == hcrl.Args(
        env=task, backend=physics, graph_loops=auto.graph_loops, concurrent_kernels=auto.concurrent_kernels)
    monkeypatch.setattr(hcrl.jax, "default_backend", lambda: "gpu")
    assert benchmark("throughput").training_options(task, physics) == hcrl.compiler_options(auto)
    for flag, option in [("graph_loops", hcrl.GRAPH_LOOPS), ("concurrent_kernels", hcrl.CONCURRENT_KERNELS)]:
        for chosen in ("on", "off"):
            args = hcrl.validate(parse([*argv, hcrl.cli_flag(flag), chosen]), env)
            assert getattr(args, flag) == chosen
            assert (option.items() <= (hcrl.gpu_compiler_options(args) or {}).items()) == (chosen == "on")
        with pytest.raises(ValueError, match=f"{hcrl.cli_flag(flag)} auto"):
            hcrl.gpu_compiler_options(dataclasses.replace(auto, **{flag: "auto"}))


def test_cpu_options_are_the_older_emitters_exactly_where_xla_has_them(monkeypatch):
    """cpu_compiler_options() is OLDER_CPU_EMITTERS where XLA compiles with them, and None where
    it refuses the option by name (jax 0.11.2 deleted those emitters: a run there must not fail);
    any other compile error is raised. The suite's XLA_FLAGS follow the same answer."""
    known = xla_knows(OLDER_EMITTERS_FLAG)
    real = hcrl.OLDER_CPU_EMITTERS
    cases = [(real, real if known else None), ({"xla_cpu_no_such_option_here": False}, None),
             ({"xla_backend_optimization_level": "high"}, jax.errors.JaxRuntimeError)]  # not an int
    try:
        for options, want in cases:
            monkeypatch.setattr(hcrl, "OLDER_CPU_EMITTERS", options)
            hcrl.cpu_compiler_options.cache_clear()
            if want is jax.errors.JaxRuntimeError:
                with pytest.raises(want, match="xla_backend_optimization_level"):
                    hcrl.cpu_compiler_options()
            else:
                assert hcrl.cpu_compiler_options() == want
    finally:
        hcrl.cpu_compiler_options.cache_clear()
    assert (OLDER_EMITTERS_FLAG in os.environ["XLA_FLAGS"]) == known


def test_two_seeds_in_one_process(tmp_path):
    summary, rows, _ = run_cli(tmp_path, "--num-seeds", "2", "--seed", "7")
    assert {int(r["seed"]) for r in rows} == {7, 8} and len(rows) == 4
    assert len(summary["final"][hcrl.HEADLINE]["per_seed"]) == 2
    a, b = [r for r in rows if r["env_steps"] == rows[-1]["env_steps"]]
    assert a["actor_loss"] != b["actor_loss"]  # independent seeds, not copies
    # one seed alone runs unbatched (over_seeds); it must train as the same seed does in a batch
    _, alone, _ = run_cli(tmp_path / "alone", "--seed", "7")
    batched = [r for r in rows if int(r["seed"]) == 7]
    assert len(alone) == len(batched) == 2 and "stage2_loss" in alone[0]
    for x, y in zip(alone, batched):
        for k in ("critic_loss", "stage1_loss", "stage2_loss", "actor_loss", "final_dist"):
            if k in x:
                np.testing.assert_allclose(float(x[k]), float(y[k]), rtol=1e-3, atol=1e-4, err_msg=k)


def test_same_seed_same_parameters_and_save_load_round_trip(tmp_path):
    s1, _, _ = run_cli(tmp_path / "a", "--save-model")
    s2, _, _ = run_cli(tmp_path / "b", "--save-model")
    p1 = open(os.path.join(s1["run_dir"], "model_seed1.msgpack"), "rb").read()
    p2 = open(os.path.join(s2["run_dir"], "model_seed1.msgpack"), "rb").read()
    assert p1 == p2
    path = os.path.join(s1["run_dir"], "model_seed1.msgpack")
    env = envs.make_env("point_mass")
    args = hcrl.validate(parse(TINY), env)
    template = hcrl.make_train(args, env).init(jax.random.PRNGKey(0)).params
    loaded = hcrl.load_params(path, template)
    raw = flax.serialization.msgpack_restore(p1)
    assert jax.tree.structure(loaded) == jax.tree.structure(raw)
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(raw)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not all(np.array_equal(np.asarray(a), np.asarray(b))  # training moved the parameters
                   for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(template)))
    ev, rows, _ = run_cli(tmp_path / "c", "--load-model", path, "--eval-only")
    assert ev["status"] == "eval_only" and len(rows) == 1


@pytest.mark.parametrize("argv,flag", [
    (["--batch-size", "7"], "--batch-size"),
    (["--algo", "crl", "--ablation", "stop_grad"], "--ablation"),
    (["--load-model", "/no/such/file"], "--load-model"),
    (["--eval-only"], "--eval-only"),
    (["--discounting", "1.0"], "--discounting"),
    (["--max-replay-size", "12"], "--max-replay-size"),
    (["--algo", "sac"], "--intermediate-dim 8 is a contrastive"),  # TINY sets it
    (["--algo", "sac", "--ablation", "stop_grad"], "--ablation"),
    (["--algo", "td3_her", "--goal-sampling", "fixed"], "--goal-sampling"),
    (["--algo", "sac_her", "--energy", "dot"], "--energy"),
    (["--algo", "td3", "--her-ratio", "0.5"], "--her-ratio"),
    (["--algo", "sac", "--policy-delay", "3"], "--policy-delay"),
    (["--goal-sampling", "fixed", "--contrastive-loss", "infonce_bwd"], "--contrastive-loss infonce_bwd"),
    (["--tau", "0.1"], "--tau"),
    (["--algo", "sac_her", "--her-ratio", "1.5"], "--her-ratio"),
    (["--num-devices", "3"], "--num-devices 3: only 2 device"),
    (["--num-devices", "2", "--num-envs", "5", "--batch-size", "9"], "--num-envs 5 must be divisible by --num-devices"),
    (["--num-devices", "2", "--batch-size", "9"], "--batch-size 9 must be divisible by --num-devices"),
    (["--global-negatives"], "--global-negatives"),
    (["--algo", "sac", "--num-devices", "2", "--global-negatives"], "--global-negatives"),
])
def test_bad_input_names_the_flag(tmp_path, argv, flag):
    with pytest.raises(ValueError, match=flag):
        hcrl.main(parse([*TINY, "--logdir", str(tmp_path), *argv]))


def test_goal_sampling_fixed_is_refused_where_the_commanded_goal_moves():
    """Sec. 4.2's fixed sampling pairs an episode's commanded goal with its later (s, a): a task
    whose goal moves within an episode (arm_grasp's targets follow the cube) refuses it, the
    others accept it."""
    argv = ["--goal-sampling", "fixed"]
    with pytest.raises(ValueError, match="--goal-sampling fixed .* arm_grasp's commanded goal moves"):
        hcrl.validate(parse([*TINY, "--env", "arm_grasp", *argv]), envs.make_env("arm_grasp"))
    assert hcrl.validate(parse([*TINY, *argv]), envs.make_env("point_mass")).goal_sampling == "fixed"


# ---------------------------------------------------------------------------------------
# Data parallel over devices (two CPU devices here)
# ---------------------------------------------------------------------------------------
def on_two_devices(f, in_specs, out_specs):
    return jax.jit(hcrl.over_devices(f, 2, in_specs, out_specs))


@given(st.integers(1, 6), st.integers(0, 10_000))
@fast
def test_take_fetches_global_env_indices_from_their_device(n_local, seed):
    rng = np.random.default_rng(seed)
    x = {"f": rng.normal(size=(7, 2 * n_local, 3)).astype(np.float32), "b": rng.random((7, 2 * n_local)) < 0.5}
    row, env_idx = rng.integers(0, 7, 20), rng.integers(0, 2 * n_local, 20)
    split, whole = jax.sharding.PartitionSpec(None, hcrl.AXIS), jax.sharding.PartitionSpec()
    take = on_two_devices(lambda x: jax.tree.map(lambda v: hcrl.Devices(2).take(v, row, env_idx), x),
                          (split,), whole)
    for k, v in take(x).items():
        np.testing.assert_array_equal(np.asarray(v), x[k][row, env_idx])


@pytest.mark.parametrize("loss_fn", [hcrl.stage1_loss, hcrl.stage2_loss])
def test_global_negatives_give_the_one_device_loss_and_gradient(loss_fn):
    args, train, ts, b = nets_and_batch()
    nets, critic = train.nets, ts.params["critic"]
    rows, whole = jax.sharding.PartitionSpec(hcrl.AXIS), jax.sharding.PartitionSpec()
    ref_loss, ref_grad = jax.value_and_grad(lambda c: loss_fn(c, nets, hcrl.contrast_of(args), b)[0])(critic)
    for gn in (True, False):
        a2 = dataclasses.replace(args, num_devices=2, global_negatives=gn)

        def per_device(c, b):
            loss, grad = jax.value_and_grad(lambda c: loss_fn(c, nets, hcrl.contrast_of(a2), b)[0])(c)
            return jax.lax.pmean(loss, hcrl.AXIS), jax.lax.pmean(grad, hcrl.AXIS)

        loss, grad = on_two_devices(per_device, (whole, rows), whole)(critic, b)
        if gn:  # the whole batch's logits: the one-device loss and gradient
            np.testing.assert_allclose(loss, ref_loss, rtol=1e-5)
            for g, r in zip(jax.tree.leaves(grad), jax.tree.leaves(ref_grad)):
                np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-6)
        else:  # each half its own negatives: the mean of the two halves' losses
            half = len(b.s) // 2
            halves = [loss_fn(critic, nets, hcrl.contrast_of(args), jax.tree.map(lambda x: x[i * half:(i + 1) * half], b))[0]
                      for i in (0, 1)]
            np.testing.assert_allclose(loss, np.mean(halves), rtol=1e-5)
            assert abs(float(loss) - float(ref_loss)) > 1e-4  # fewer negatives: another loss


def saved_params(summary):
    with open(os.path.join(summary["run_dir"], f"model_seed{summary['seeds'][0]}.msgpack"), "rb") as f:
        return jax.tree.leaves(flax.serialization.msgpack_restore(f.read()))


@pytest.mark.parametrize("extra", [[], ["--algo", "crl"], ["--goal-sampling", "fixed"],
                                   ["--num-seeds", "2"], ["--algo", "td3_her"]])
def test_two_devices_train_as_one(tmp_path, extra):
    """The same seed on two devices (with --global-negatives for the contrastive algos) gives
    the one-device run: same env streams, same batches, same updates, up to float summation
    order (tolerance 1e-4 relative on every parameter after the run)."""
    one, rows1, _ = run_cli(tmp_path / "one", "--save-model", *extra)
    flag = [] if any(a in hcrl.BASELINES for a in extra) else ["--global-negatives"]
    two, rows2, on_disk = run_cli(tmp_path / "two", "--save-model", "--num-devices", "2", *flag, *extra)
    assert on_disk["status"] == "done" and on_disk["config"]["num_devices"] == 2
    for a, b in zip(saved_params(one), saved_params(two)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    for r1, r2 in zip(rows1, rows2):
        for k in ("final_dist", "actor_loss", "stage2_loss", "critic_loss"):
            if k in r1:
                np.testing.assert_allclose(float(r1[k]), float(r2[k]), rtol=1e-4, atol=1e-5, err_msg=k)
    if not extra:  # without the flag each device contrasts its own rows only: another run
        local, _, _ = run_cli(tmp_path / "local", "--save-model", "--num-devices", "2")
        diff = max(np.abs(a - b).max() for a, b in zip(saved_params(one), saved_params(local)))
        assert np.isfinite(diff) and diff > 1e-3


def test_nan_stops_the_run_and_keeps_the_summary(tmp_path):
    with pytest.raises(FloatingPointError, match="NaN in losses/"):
        hcrl.main(parse([*TINY, "--logdir", str(tmp_path), "--critic-lr", "nan"]))
    (run_dir,) = os.listdir(tmp_path)
    summary = json.load(open(tmp_path / run_dir / "summary.json"))
    assert summary["status"] == "nan" and summary["nan"]["env_steps"] > 0


def test_unknown_task_and_help_list_the_task_names(capsys):
    """--env is a choice: --help (and shell completion) lists every task; a wrong name is refused
    with the list."""
    for argv in (["--help"], ["--env", "no_such_task"]):
        with pytest.raises(SystemExit):
            parse(argv)
        out = capsys.readouterr()
        assert all(name in out.out + out.err for name in envs.REGISTRY), argv


def test_load_model_refuses_a_file_that_is_not_this_runs_model(tmp_path):
    """A file that is no saved model, or one of other networks, is an error naming the file and
    what was expected; no run folder is made."""
    junk = tmp_path / "junk.msgpack"
    junk.write_bytes(b"not a model")
    crl_model = tmp_path / "crl.msgpack"
    env = envs.make_env("point_mass")
    crl = hcrl.make_train(hcrl.validate(parse([*TINY, "--algo", "crl"]), env), env)
    crl_model.write_bytes(flax.serialization.to_bytes(crl.init(jax.random.PRNGKey(0)).params))
    for path, why in ((junk, "is not a saved model"), (crl_model, "does not hold parameters of these flags")):
        with pytest.raises(ValueError, match=f"--load-model '{path}' {why}.*--save-model writes"):
            hcrl.main(parse([*TINY, "--logdir", str(tmp_path / "runs"), "--load-model", str(path), "--eval-only"]))
    assert not (tmp_path / "runs").exists()


# JaxGCRL's default backend of every family (README.md, Environments): what --backend auto runs
JAXGCRL_BACKEND = {"ant": "spring", "simple": "spring", "humanoid": "spring", "reacher": "generalized",
                   "pusher": "generalized", "cheetah": "mjx", "arm": "mjx", "point": "analytic"}


def test_backend_auto_is_the_physics_of_jaxgcrls_runs():
    for name in envs.REGISTRY:
        want = "mjx" if name == "ant_push" else JAXGCRL_BACKEND[name.split("_")[0].rstrip("2")]
        assert envs.default_backend(name) == want, name
    args = hcrl.validate(parse(TINY), envs.make_env("point_mass"))
    assert args.backend == "analytic"  # resolved once, and recorded as run (summary.json's config)


def test_every_task_refuses_a_backend_it_lacks_in_one_wording_that_names_the_flag_and_the_choices():
    for name in envs.REGISTRY:
        offered = envs.backends(name)
        assert envs.default_backend(name) in offered, name
        for backend in sorted({"analytic", *envs.BACKENDS} - set(offered)):
            with pytest.raises(ValueError) as refused:
                envs.make_env(name, backend)
            msg = str(refused.value)
            assert msg == f"--backend {backend!r}: {name} offers {', '.join(offered)} (or auto, its default)", msg


def test_importing_prints_nothing_a_user_cannot_use():
    """MuJoCo's "Failed to import warp" lines, brax's maintenance warning and MuJoCo's deprecation
    of the settotalmass that brax's cheetah model uses are dropped."""
    out = subprocess.run([sys.executable, "-c", "import hcrl, envs; envs.make_env('ant'); envs.make_env('cheetah')"],
                         capture_output=True, text=True, cwd=HERE)
    assert out.returncode == 0 and out.stdout == "" and "warp" not in out.stderr and "Warning" not in out.stderr, out


def test_cli_entry_point_reports_errors(tmp_path):
    out = subprocess.run([sys.executable, os.path.join(HERE, "hcrl.py"), *TINY, "--logdir", str(tmp_path),
                          "--batch-size", "5"], capture_output=True, text=True, cwd=HERE)
    assert out.returncode == 2 and "--batch-size 5 must divide" in out.stderr


@pytest.fixture
def optimised(monkeypatch):
    """hcrl's programs compiled at XLA's default backend level, which a user's run gets, instead
    of the suite's 0: a learning test runs its programs for tens of thousands of steps, where
    unoptimised code costs more than the optimisation (SAC+HER's run: 167 s at level 0, 75 s at
    3). Only the machine code changes: same HLO, no fast-math either way."""
    options = hcrl.cpu_compiler_options()
    monkeypatch.setattr(hcrl, "cpu_compiler_options", lambda: {**(options or {}), **XLA_DEFAULT_LEVEL})


def test_point_mass_learns(tmp_path, optimised):
    """HCRL reaches a clear success rate on the analytic point mass in ~50k env steps."""
    summary = hcrl.main(parse(["--env", "point_mass", "--num-envs", "16", "--batch-size", "49",
                               "--total-env-steps", "50000", "--num-evals", "4", "--num-eval-envs", "64",
                               "--logdir", str(tmp_path)]))
    assert summary["final"][hcrl.HEADLINE]["mean"] >= 0.6, summary["final"]


# ---------------------------------------------------------------------------------------
# Checkpoints, resume, interruption
# ---------------------------------------------------------------------------------------
# TINY's 400 env steps are 2 epochs of 9 training steps, and 760 are 4 epochs of the same 9, so
# two epochs, a stop and a resume to 760 must give the four straight epochs bit for bit
FOUR = ["--total-env-steps", "760", "--num-evals", "4"]
RESUMABLE = {"hcrl": [], "crl": ["--algo", "crl"], "td3": ["--algo", "td3"], "two_seeds": ["--num-seeds", "2"],
             "two_devices": ["--num-devices", "2", "--global-negatives"]}


def resumable_run(logdir, *argv):
    """hcrl.main through parse_args, as the CLI runs it (a resume's left-out flags are the
    run's): the summary and the CSV rows."""
    if "--resume" not in argv:
        argv = (*tiny_for(argv), "--logdir", str(logdir), *argv)
    summary = hcrl.main(hcrl.parse_args(list(argv)))
    path = os.path.join(summary["run_dir"], "progress.csv")
    return summary, list(csv.DictReader(open(path))) if os.path.exists(path) else []


def assert_same_run(a, b, rtol=0.0):
    """Bit for bit (rtol 0): every leaf of the final checkpoint (parameters, Adam states,
    log-alpha, targets, the replay with its ring position and episode ids, env states, key) and
    every CSV value but the timings, each (env step, seed) row once. rtol > 0: the same up to float
    rounding, for two runs of programs that XLA may fuse differently; integers still exactly."""
    close = functools.partial(np.testing.assert_allclose, rtol=rtol, atol=rtol * 1e-2)  # rtol 0: equal
    leaves = [hcrl.read_checkpoint(hcrl.newest_checkpoint(s["run_dir"])).leaves for s, _ in (a, b)]
    assert len(leaves[0]) == len(leaves[1])
    for x, y in zip(*leaves):
        (close if np.issubdtype(np.asarray(x).dtype, np.floating) else np.testing.assert_array_equal)(x, y)
    untimed = [[{k: v for k, v in r.items() if k not in ("sps", "elapsed_s")} for r in rows] for _, rows in (a, b)]
    assert [list(r) for r in untimed[0]] == [list(r) for r in untimed[1]]
    close(*(np.array([[float(v) for v in r.values()] for r in rows]) for rows in untimed))
    assert len(untimed[0]) == len({(r["env_steps"], r["seed"]) for r in untimed[0]})
    assert [sorted(e) for e in a[0]["evals"]] == [sorted(e) for e in b[0]["evals"]]
    close(*(np.concatenate([np.ravel(np.asarray(e[k], float)) for e in s["evals"] for k in sorted(e)]) for s, _ in (a, b)))


def folder_bytes(folder):
    return {os.path.relpath(os.path.join(d, n), folder): open(os.path.join(d, n), "rb").read()
            for d, _, names in os.walk(folder) for n in names}


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """Each config's four epochs in one go, run once for every comparison that needs it."""
    runs = {}

    def get(name):
        if name not in runs:
            runs[name] = resumable_run(tmp_path_factory.mktemp(name), *RESUMABLE[name], *FOUR)
        return runs[name]
    return get


@pytest.mark.parametrize("name", RESUMABLE)
def test_stop_and_resume_gives_the_straight_run_bit_for_bit(straight, tmp_path, name):
    """Two epochs, a stop, and a resume with a larger --total-env-steps for two more: the four
    straight epochs' state and rows exactly, and one summary of the whole run."""
    first, _ = resumable_run(tmp_path, *RESUMABLE[name])
    assert first["status"] == "done" and first["env_steps"] == 400
    resumed = resumable_run(None, "--resume", first["run_dir"], "--total-env-steps", "760")
    assert_same_run(straight(name), resumed)
    s = json.load(open(os.path.join(first["run_dir"], "summary.json")))
    assert s["status"] == "done" and s["env_steps"] == 760 and s["config"]["num_evals"] == 4
    assert [e["env_steps"] for e in s["evals"]] == [220, 400, 580, 760]
    assert [(g["from_env_steps"], g["env_steps"], g["status"]) for g in s["segments"]] == [
        (0, 400, "done"), (400, 760, "done")]
    for k in ("compile_s", "train_s", "wall_s", "startup_s"):
        assert s[k] == pytest.approx(sum(g[k] for g in s["segments"])) and s["segments"][1][k] > 0
    # each process's clock began with main: its start-up (a resume's restore too) and compile on it
    assert all(g["startup_s"] > 0.01 and g["compile_s"] <= g["wall_s"] for g in s["segments"]), s["segments"]
    assert s["final"][hcrl.HEADLINE]["per_seed"] == s["evals"][-1][hcrl.HEADLINE]


def test_a_run_killed_after_its_checkpoint_resumes_without_duplicate_rows(straight, tmp_path):
    """--checkpoint-every 2 --keep-checkpoints 2 keeps the epoch-2 checkpoint beside the last one.
    Without the last, as if the run had been killed after logging epoch 4, a resume runs epochs 3
    and 4 again: the CSV is cut back to the checkpoint's rows, and the run is the straight one."""
    run, _ = resumable_run(tmp_path, *FOUR, "--checkpoint-every", "2", "--keep-checkpoints", "2")
    folder = os.path.join(run["run_dir"], "checkpoints")
    names = ["step_000000000400.npz", "step_000000000760.npz"]
    assert sorted(os.listdir(folder)) == names
    os.remove(os.path.join(folder, names[1]))
    resumed = resumable_run(None, "--resume", run["run_dir"])
    assert_same_run(straight("hcrl"), resumed)
    assert [g["status"] for g in resumed[0]["segments"]] == ["killed", "done"] and len(resumed[0]["evals"]) == 4
    assert sorted(os.listdir(folder)) == names


def test_stop_after_seconds_pauses_and_the_run_resumes_exactly(straight, tmp_path, capsys, monkeypatch):
    """A budget already spent pauses before the first epoch: a checkpoint, status paused, exit
    code 75. The resume runs the rest with in-epoch progress lines (after every 3rd training
    step), which change no number beyond float rounding: the epoch with the callback is another
    program, which XLA's CPU fusion emitters of cpu_compiler_options() may round differently."""
    paused, rows = resumable_run(tmp_path, *FOUR, "--stop-after-seconds", "0.001")
    on_disk = json.load(open(os.path.join(paused["run_dir"], "summary.json")))
    assert on_disk["status"] == "paused" and on_disk["env_steps"] == 40 and not rows
    assert hcrl.exit_code(on_disk) == hcrl.PAUSED_EXIT == 75 and on_disk["checkpoint"]["env_steps"] == 40
    monkeypatch.setattr(hcrl, "PROGRESS_SECONDS", 0.0)
    capsys.readouterr()
    resumed = resumable_run(None, "--resume", paused["run_dir"], "--progress-every", "3")
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("  epoch")]
    assert len(lines) == 4 * 3 and lines[0].startswith("  epoch 1/4: training step 3/9 | 100/760 env steps | ")
    assert resumed[0]["status"] == "done" and hcrl.exit_code(resumed[0]) == 0
    assert_same_run(straight("hcrl"), resumed, rtol=1e-5)
    # the budget decides before each epoch from the last epoch's time
    stop = hcrl.Stop(10.0, time.time() - 9.0)
    assert stop.reason(2.0) == "paused" and stop.reason(0.5) is None and hcrl.Stop(None, 0.0).reason(1e9) is None


def cli_until(tmp_path, prefix, signals, sizes=FOUR):
    """hcrl.py in a subprocess (the compile cache of this suite), sent `signals` SIGINTs 0.2 s
    apart once a line starting with `prefix` is out: (return code, stdout, run folder)."""
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir,
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5")
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "hcrl.py"), *TINY, *sizes, "--logdir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=HERE, env=env)
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if line.startswith(prefix):
            for i in range(signals):
                time.sleep(0.2 if i else 0)
                proc.send_signal(signal.SIGINT)
            break
    out = "".join(seen) + proc.communicate(timeout=120)[0]
    (run,) = os.listdir(tmp_path)
    return proc.returncode, out, str(tmp_path / run)


def test_sigint_finishes_the_epoch_checkpoints_and_the_run_resumes_exactly(straight, tmp_path):
    code, out, run_dir = cli_until(tmp_path, "[point_mass hcrl] step 220/760", 1)
    assert code == 130, out
    s = json.load(open(os.path.join(run_dir, "summary.json")))
    assert s["status"] == "interrupted" and s["interrupted"]["signal"] == "SIGINT", out
    assert 220 <= s["env_steps"] < 760 and s["checkpoint"]["env_steps"] == s["env_steps"]
    assert_same_run(straight("hcrl"), resumable_run(None, "--resume", run_dir))


def test_background_calls_run_at_once_and_raise_in_the_caller():
    """The epoch's and the evaluation's compiles run beside the prefill (in_background): two
    calls overlap (the first waits on an event only the second sets), and an error comes back
    from wait() as itself."""
    started = threading.Event()
    first = hcrl.in_background(lambda: started.wait(10) and "first")
    second = hcrl.in_background(lambda: started.set() or "second")
    assert (first(), second()) == ("first", "second")
    failing = hcrl.in_background(lambda: int("not a number"))
    with pytest.raises(ValueError, match="not a number"):
        failing()


def test_a_second_sigint_exits_at_once(tmp_path):
    """Two Ctrl-C once the prefill is done, while the epoch compiles (it began beside the init)
    or its first run goes on (epochs of 50,000 env steps here, seconds each): the run leaves
    without waiting for either, before its first evaluation, exit code 130, summary.json saying
    interrupted."""
    code, out, run_dir = cli_until(tmp_path, "prefill:", 2, ["--total-env-steps", "200000", "--num-evals", "4"])
    assert code == 130 and "[point_mass hcrl] step" not in out, out
    s = json.load(open(os.path.join(run_dir, "summary.json")))
    assert s["status"] == "interrupted" and s["interrupted"]["at_once"]


def test_a_bad_checkpoint_is_refused_by_name_and_the_folder_is_left_as_it_was(straight, tmp_path):
    good, crl = (straight(name)[0]["run_dir"] for name in ("hcrl", "crl"))

    def rewrite(path, edit):  # the checkpoint again, its manifest (and leaves) edited
        ck = hcrl.read_checkpoint(path)
        edit(ck.manifest, ck.leaves)
        hcrl.write_checkpoint(path, ck.leaves, json.dumps(ck.manifest))

    def smaller_first_leaf(manifest, leaves):  # as a version whose networks differ would write
        leaves[0] = leaves[0][..., :1]
        manifest["leaves"][0][1] = list(leaves[0].shape)

    cases = {
        "missing": (os.remove, "no checkpoint in .*checkpoints"),
        "truncated": (lambda p: open(p, "r+b").truncate(os.path.getsize(p) // 2),
                      "{path} is not a readable checkpoint .*truncated"),
        "foreign": (lambda p: np.savez(open(p, "wb"), x=np.zeros(3)), "{path} is not an hcrl.py checkpoint"),
        "format": (lambda p: rewrite(p, lambda m, _: m.update(format=0)),
                   "{path} is checkpoint format 0; this hcrl.py reads format 1"),
        "version": (lambda p: rewrite(p, smaller_first_leaf), "{path} holds a state that this hcrl.py does not build"),
        "another run": (lambda p: shutil.copy(hcrl.newest_checkpoint(crl), p), "progress.csv .* is not the log that {path}"),
    }
    for name, (damage, why) in cases.items():
        folder = str(tmp_path / name.replace(" ", "_"))
        shutil.copytree(good, folder)
        path = hcrl.newest_checkpoint(folder)
        damage(path)
        before = folder_bytes(folder)
        with pytest.raises(ValueError, match=why.format(path=re.escape(path))) as e:
            hcrl.main(hcrl.parse_args(["--resume", folder, "--total-env-steps", "1000"]))
        assert "\n" not in str(e.value) and folder_bytes(folder) == before, name


def test_resume_keeps_the_runs_flags_and_names_a_conflicting_one(straight):
    """A flag given at resume that differs from the run's is an error naming it; one given with
    the run's value is none (here the run is complete, so the plan refuses it instead)."""
    run_dir = straight("hcrl")[0]["run_dir"]
    before = folder_bytes(run_dir)
    for argv, why in [(["--num-envs", "8"], "--num-envs 8 conflicts with the run's --num-envs 4 "),
                      (["--algo", "crl"], "--algo crl conflicts with the run's --algo hcrl "),
                      (["--energy", "dot"], "--energy dot conflicts"),
                      (["--num-envs", "4"], "--total-env-steps 760: the run in .* has taken 760 env steps"),
                      ([], "pass a larger --total-env-steps to extend it")]:
        with pytest.raises(ValueError, match=why):
            hcrl.main(hcrl.parse_args(["--resume", run_dir, *argv]))
    assert folder_bytes(run_dir) == before


def saved_by_an_older_hcrl(straight, tmp_path):
    """A copy of a complete straight run, its checkpoint's manifest, and saved_with(**flags): the
    checkpoint rewritten as if the run had been saved with those flag values, returning the argv
    that resumes it."""
    run_dir = shutil.copytree(straight("hcrl")[0]["run_dir"], tmp_path / "run")
    path = hcrl.newest_checkpoint(str(run_dir))
    ck = hcrl.read_checkpoint(path)

    def saved_with(**extra):
        manifest = dict(ck.manifest, flags={**ck.manifest["flags"], **extra})
        hcrl.write_checkpoint(path, ck.leaves, json.dumps(manifest))
        return ["--resume", str(run_dir)]
    return run_dir, ck.manifest, saved_with


def test_a_run_saved_with_a_removed_flag_resumes_only_at_its_harmless_value(straight, tmp_path):
    """A checkpoint written before a flag was removed (hcrl.REMOVED_FLAGS) resumes where it holds
    the value that means what the run means now (the plan then refuses this complete run, so the
    flags passed), and is refused, naming the flag, where it holds another value; a flag that was
    never known is refused too. summary.json's config is read the same way."""
    run_dir, _, saved_with = saved_by_an_older_hcrl(straight, tmp_path)
    removed = {"pallas_mlp": False, "seed_chains": False}
    assert hcrl.REMOVED_FLAGS == removed
    with pytest.raises(ValueError, match="pass a larger --total-env-steps to extend it"):
        hcrl.main(hcrl.parse_args(saved_with(**removed)))
    for extra, named in [({"pallas_mlp": True}, "--pallas-mlp True"), ({"seed_chains": True}, "--seed-chains True"),
                         ({"fused_encoders": 1}, "--fused-encoders 1")]:
        with pytest.raises(ValueError, match=f"does not have: {named}$"):
            hcrl.parse_args(saved_with(**{**removed, **extra}))
    config = json.load(open(run_dir / "summary.json"))["config"]
    assert hcrl.args_of_run({**config, **removed}) == hcrl.args_of_run(config) == hcrl.Args(**config)


@pytest.mark.parametrize("flag", ["graph_loops", "concurrent_kernels"])
def test_a_run_saved_with_a_gpu_option_as_a_bool_resumes_as_on_or_off(straight, tmp_path, flag):
    """--graph-loops and --concurrent-kernels were bools before auto: a checkpoint saved with true
    or false resumes as on or off (the flags pass, so the plan refuses this complete run), and
    conflicts, naming the flag, with the other value given on the command line; summary.json's
    config is read the same way."""
    _, manifest, saved_with = saved_by_an_older_hcrl(straight, tmp_path)
    assert manifest["flags"][flag] == "auto"  # saved as given, resolved by each start
    cli = hcrl.cli_flag(flag)
    for saved, name, other in [(True, "on", "off"), (False, "off", "on")]:
        resume = saved_with(**{flag: saved})
        assert getattr(hcrl.parse_args(resume), flag) == name
        with pytest.raises(ValueError, match="pass a larger --total-env-steps to extend it"):
            hcrl.main(hcrl.parse_args(resume))
        with pytest.raises(ValueError, match=f"{cli} {other} conflicts with the run's {cli} {name}"):
            hcrl.main(hcrl.parse_args([*resume, cli, other]))
        assert hcrl.args_of_run({flag: saved}) == hcrl.Args(**{flag: name})


def test_a_resumed_log_that_gains_a_metric_keeps_its_file_s_columns(tmp_path, capsys):
    """A run resumed by an hcrl.py that logs a metric more (e.g. a region task's success per
    region): progress.csv goes on under the header it began with, rows complete and none lost
    or duplicated, and the dropped column is named once (TensorBoard and summary.json keep it)."""
    args = parse(TINY)
    first = hcrl.Logger(args, str(tmp_path))
    first.log(1, [{"env_steps": 1, "seed": 1, "a": 0.5}], {})
    at = first.position()
    first.log(2, [{"env_steps": 2, "seed": 1, "a": 0.7}], {})  # past the checkpoint: cut on resume
    first.close()
    again = hcrl.Logger(args, str(tmp_path), at)
    for step in (2, 3):
        again.log(step, [{"env_steps": step, "seed": 1, "a": 0.1 * step, "b": 1.0}], {})
    again.close()
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert [r["env_steps"] for r in rows] == ["1", "2", "3"] and set(rows[0]) == {"env_steps", "seed", "a"}
    assert [float(r["a"]) for r in rows] == pytest.approx([0.5, 0.2, 0.3])
    assert capsys.readouterr().out.count("not written there") == 1


@pytest.mark.parametrize("argv,need", [(["--max-replay-size", "10000000000"], "the replay buffer needs 1.4 TB"),
                                       (["--num-envs", "400000000"], "the replay buffer needs 576.0 GB")])
def test_memory_guard_refuses_a_state_larger_than_the_free_memory(tmp_path, argv, need):
    """Before anything is allocated: the estimate (rows x envs x (obs, action, episode id)
    floats) and the flags that set it; no run folder is made."""
    with pytest.raises(ValueError, match=rf"--max-replay-size \d+ x --num-envs \d+ x --num-seeds 1: {need} "):
        hcrl.main(parse([*TINY, "--logdir", str(tmp_path), *argv]))
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("argv,flag", [(["--checkpoint-every", "-1"], "--checkpoint-every -1 must be >= 0"),
                                       (["--keep-checkpoints", "0"], "--keep-checkpoints 0 must be at least 1"),
                                       (["--stop-after-seconds", "0"], "--stop-after-seconds 0.0 must be positive"),
                                       (["--progress-every", "-2"], "--progress-every -2 must be >= 0")])
def test_bad_checkpoint_and_progress_flags_name_the_flag(tmp_path, argv, flag):
    with pytest.raises(ValueError, match=flag):
        hcrl.main(parse([*TINY, "--logdir", str(tmp_path), *argv]))


# ---------------------------------------------------------------------------------------
# BASELINE sac/td3: TD targets, HER relabelling, target networks, learning
# ---------------------------------------------------------------------------------------


def np_min_q(critic, obs, a):
    x = np.concatenate([obs, a], -1)
    return np.minimum(np_mlp(critic["q1"], x)[:, 0], np_mlp(critic["q2"], x)[:, 0])


def td_setup(algo, extra=()):
    env = envs.make_env("point_mass")
    args = hcrl.validate(parse([*TINY_TD, "--algo", algo, *extra]), env)
    train = hcrl.make_train(args, env)
    return env, args, train, train.init(jax.random.PRNGKey(0))


def perturbed(tree, seed):
    leaves, treedef = jax.tree.flatten(tree)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    return jax.tree.unflatten(treedef, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_td_target_matches_numpy(algo):
    """y = r + gamma (1 - terminated) V(s') against a numpy forward pass. Rows: 0 terminated (no
    bootstrap), 1 truncated (a time limit: bootstraps like an ordinary step), 2-5 ordinary.
    Target critics (and TD3's target actor) are moved off the online ones, so using the wrong
    network would show."""
    env, args, train, ts = td_setup(algo)
    params = dict(ts.params, target=perturbed(ts.params["target"], 1))
    if algo == "sac":
        params["log_alpha"] = jnp.asarray(0.4)
    rng = np.random.default_rng(0)
    n = 6
    terminated = np.array([1, 0, 0, 0, 1, 0], np.float32)
    truncated = np.array([0, 1, 0, 0, 0, 1], np.float32)  # kept apart from terminated: not read
    b = hcrl.TDBatch(obs=jnp.asarray(rng.normal(size=(n, 6)), jnp.float32), action=jnp.zeros((n, 2)),
                     reward=jnp.asarray([1, 0, 1, 0, 0, 1], jnp.float32),
                     next_obs=jnp.asarray(rng.normal(size=(n, 6)), jnp.float32),
                     terminated=jnp.asarray(terminated), relabelled=jnp.zeros(n, bool))
    key = jax.random.PRNGKey(7)
    nxt, r = np.asarray(b.next_obs, np.float64), np.asarray(b.reward)
    if algo == "sac":
        y = hcrl.sac_target(params, train.nets, b, args.discounting, key)
        a, log_prob = np_policy_sample(params["actor"], nxt, key)  # the online actor
        v = np_min_q(params["target"]["critic"], nxt, a) - np.exp(0.4) * log_prob
    else:  # a smoothing scale at which the noise's clip binds (JaxGCRL's 0.2 seldom does on 12 draws)
        y = hcrl.td3_target(params, train.nets, b, args.discounting, key, 1.0, 0.5)
        mean, _ = np_actor(params["target"]["actor"], nxt)
        eps = np.asarray(jax.random.normal(key, mean.shape))
        assert (np.abs(eps) > 0.5).any() and (np.abs(eps) < 0.5).any()
        v = np_min_q(params["target"]["critic"], nxt, np.clip(np.tanh(mean) + np.clip(eps, -0.5, 0.5), -1, 1))
    ref = r + 0.9 * (1 - terminated) * v
    np.testing.assert_allclose(np.asarray(y), ref, rtol=1e-4, atol=1e-4)
    assert np.asarray(y)[0] == 1.0 and np.asarray(y)[4] == 0.0  # terminated: the reward alone
    done = np.maximum(terminated, truncated)  # JaxGCRL TD3 treats a time limit as terminal: differs
    assert np.abs(r + 0.9 * (1 - done) * v - np.asarray(y))[[1, 5]].min() > 1e-3


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_baseline_losses_match_numpy_and_move_only_their_own_networks(algo):
    """The critics' loss 0.5 sum_k mean_i (Q_k(o_i, a_i) - y_i)^2 with both twins in it and its
    gradient in both; SAC's actor loss mean_i [alpha log pi(a_i|o_i) - min_k Q_k(o_i, a_i)] and
    TD3's -mean_i Q_1(o_i, tanh(mean(o_i))), each against float64 numpy, with no gradient into
    the critics; TD3's exploration clip(tanh(mean) + clip(sigma N, +-c), +-1) where both clips bind."""
    env, args, train, ts = td_setup(algo)
    params = dict(ts.params, critic=perturbed(ts.params["critic"], 4))
    rng = np.random.default_rng(1)
    n = 16
    obs64, act64 = rng.normal(size=(n, 6)), rng.uniform(-1, 1, size=(n, 2))
    obs, act = jnp.asarray(obs64, jnp.float32), jnp.asarray(act64, jnp.float32)
    y = jnp.asarray(rng.normal(size=n), jnp.float32)
    zeros = jnp.zeros(n)
    b = hcrl.TDBatch(obs=obs, action=act, reward=zeros, next_obs=obs, terminated=zeros, relabelled=zeros > 0)
    c = np_params(params["critic"])
    q = [np_mlp(c[k], np.concatenate([obs64, act64], -1))[:, 0] for k in ("q1", "q2")]
    loss, q_mean = hcrl.q_loss(params["critic"], train.nets, b, y)
    want = 0.5 * (np.mean((q[0] - np.asarray(y)) ** 2) + np.mean((q[1] - np.asarray(y)) ** 2))
    np.testing.assert_allclose([float(loss), float(q_mean)], [want, q[0].mean()], rtol=1e-4, atol=1e-5)
    grads = jax.grad(lambda critic: hcrl.q_loss(critic, train.nets, b, y)[0])(params["critic"])
    assert all(sum(float(jnp.abs(x).sum()) for x in jax.tree.leaves(grads[k])) > 0 for k in ("q1", "q2"))

    key = jax.random.PRNGKey(5)
    if algo == "sac":
        f = lambda actor, critic: hcrl.sac_actor_loss(actor, critic, jnp.asarray(0.3), train.nets, obs, key)[0]  # noqa: E731
        a_pi, log_prob = np_policy_sample(params["actor"], obs64, key)
        want = np.mean(np.exp(0.3) * log_prob - np_min_q(c, obs64, a_pi))
    else:
        f = lambda actor, critic: hcrl.td3_actor_loss(actor, critic, train.nets, obs)  # noqa: E731
        mean, _ = np_actor(np_params(params["actor"]), obs64)
        want = -np.mean(np_mlp(c["q1"], np.concatenate([obs64, np.tanh(mean)], -1))[:, 0])
    np.testing.assert_allclose(float(f(params["actor"], params["critic"])), want, rtol=1e-4, atol=1e-5)
    g_actor, g_critic = jax.grad(f, argnums=(0, 1))(params["actor"], params["critic"])
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(g_critic))
    assert sum(float(jnp.abs(x).sum()) for x in jax.tree.leaves(g_actor)) > 0

    if algo == "td3":
        mean = 2.0 * rng.normal(size=(n, 2))
        eps = np.asarray(jax.random.normal(key, mean.shape))
        inner = np.tanh(mean) + np.clip(eps, -0.5, 0.5)
        assert (np.abs(eps) > 0.5).any() and (np.abs(inner) > 1).any()  # both clips bind
        np.testing.assert_allclose(np.asarray(hcrl.td3_explore(jnp.asarray(mean, jnp.float32), key, 1.0, 0.5)),
                                   np.clip(inner, -1, 1), rtol=1e-5, atol=1e-6)


def td_buffer(num_envs=3, steps=90, cap=60, seed=0):
    """State (time, episode id), commanded goal (-50 - ep, 50): obs = (t, ep, gx, gy); next_obs
    holds s_{t+1} = (t + 1, ep) even at an episode's end; some episode ends are terminations."""
    rng = np.random.default_rng(seed)
    ep = np.zeros((steps, num_envs), np.int32)
    term = np.zeros((steps, num_envs), bool)
    for e in range(num_envs):
        t, i = 0, 0
        while t < steps:
            k = int(rng.integers(1, 15))
            ep[t:t + k, e] = i
            term[min(t + k, steps) - 1, e] = rng.random() < 0.5
            t, i = t + k, i + 1
    time = np.broadcast_to(np.arange(steps, dtype=np.float32)[:, None], (steps, num_envs))
    goal = np.stack([-50.0 - ep, np.full(ep.shape, 50.0)], -1).astype(np.float32)
    obs = np.concatenate([np.stack([time, ep], -1), goal], -1).astype(np.float32)
    next_obs = obs.copy()
    next_obs[..., 0] += 1
    rows = {"obs": obs, "action": np.zeros((steps, num_envs, 1), np.float32), "ep": ep,
            "next_obs": next_obs, "terminated": term}
    return filled_replay(cap, rows, 11)


def plain_distance(obs):  # td_buffer's goal test: state_dim 2, goal = state[0:2]
    return jnp.linalg.norm(obs[:, :2] - obs[:, 2:], axis=-1)


def plain_goal(obs):  # td_buffer's goal map
    return obs[..., :2]


def plain_success(obs, thresh=0.5):
    return (plain_distance(obs) < thresh).astype(jnp.float32)


def test_her_relabels_with_future_goals_of_the_same_episode():
    buf = td_buffer()
    n, ratio, thresh = 20_000, 0.3, 0.5
    b = jax.jit(hcrl.sample_td_batch, static_argnums=(2, 3, 4, 5, 6, 7))(
        buf, jax.random.PRNGKey(0), n, 0.9, 2, plain_goal, plain_success, ratio)
    obs, nxt, g, rel = (np.asarray(x) for x in (b.obs, b.next_obs, b.obs[:, 2:], b.relabelled))
    r = np.asarray(b.reward)
    # the relabel ratio: binomial, 5 standard deviations
    assert abs(rel.mean() - ratio) < 5 * math.sqrt(ratio * (1 - ratio) / n)
    # relabelled: g = achieved goal (time, ep) of a later step of the same episode, still stored
    assert np.all(g[rel, 1] == obs[rel, 1]) and np.all(g[rel, 0] > obs[rel, 0])
    stored_time = np.asarray(buf.data["obs"])[..., 0]
    assert np.all(g[rel, 0] <= stored_time.max())
    # not relabelled: the commanded goal of the episode, unchanged
    np.testing.assert_array_equal(g[~rel], np.stack([-50 - obs[~rel, 1], np.full((~rel).sum(), 50.0)], -1))
    # next_obs carries the same goal; the reward is the next state's success against it
    np.testing.assert_array_equal(nxt[:, 2:], g)
    np.testing.assert_array_equal(r, (np.linalg.norm(nxt[:, :2] - g, axis=1) < thresh).astype(np.float32))
    # here r = 1 exactly when the goal is s_{t+1}'s (offset 1); the current state never matches
    np.testing.assert_array_equal(r == 1, rel & (g[:, 0] == obs[:, 0] + 1))
    assert 0 < r.mean() < rel.mean()
    # terminations come from the buffer, and episode ends are sampled (uniform over stored steps)
    assert 0 < np.asarray(b.terminated).mean() < 1


def test_td_batch_without_her_keeps_commanded_goals():
    b = hcrl.sample_td_batch(td_buffer(), jax.random.PRNGKey(1), 500, 0.9, 2, plain_goal, plain_success, 0.0)
    assert not np.asarray(b.relabelled).any() and float(np.asarray(b.reward).max()) == 0.0
    obs = np.asarray(b.obs)
    np.testing.assert_array_equal(obs[:, 2], -50 - obs[:, 1])


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_target_networks_move_by_tau(algo):
    """target' = (1 - tau) target + tau online' after each update (TD3: after every
    policy_delay-th update, the actor's target too; in between, neither target nor actor moves)."""
    env, args, train, ts = td_setup(algo, ["--tau", "0.1"])
    ts = train.prefill(ts, 3)
    b = hcrl.sample_td_batch(ts.buffer, jax.random.PRNGKey(2), 12, 0.9, 4, env.achieved_goal, env.success, 0.0)
    params = dict(ts.params, target=perturbed(ts.params["target"], 3))
    carry = (params, ts.opt)
    update = jax.jit(train.update)
    for i in range(1, 3):
        (new, opt), metrics = update(carry, (b, jax.random.PRNGKey(i)))
        assert all(np.isfinite(float(v)) for v in metrics.values())
        moves = algo == "sac" or i % args.policy_delay == 0
        pairs = [("critic", new["critic"])] + ([("actor", new["actor"])] if algo == "td3" else [])
        for name, online in pairs:
            old_t, new_t = carry[0]["target"][name], new["target"][name]
            expected = jax.tree.map(lambda t, o: 0.9 * t + 0.1 * o, old_t, online) if moves else old_t
            for x, y in zip(jax.tree.leaves(new_t), jax.tree.leaves(expected)):
                np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)
        if algo == "td3":
            same = all(np.array_equal(x, y)
                       for x, y in zip(jax.tree.leaves(new["actor"]), jax.tree.leaves(carry[0]["actor"])))
            assert same != moves
        carry = (new, opt)


def test_point_mass_learns_sac_her(tmp_path, optimised):
    """SAC+HER (JaxGCRL defaults but a short unroll: 0.5 updates per env step) reaches a clear
    success rate on the point mass in 32k env steps (0.98 with seeds 1 and 2 when written; ~45 s)."""
    summary = hcrl.main(parse(["--env", "point_mass", "--algo", "sac_her", "--num-envs", "16", "--batch-size", "49",
                               "--unroll-length", "2", "--min-replay-size", "100", "--hidden-dim", "128",
                               "--total-env-steps", "32000", "--num-evals", "2", "--num-eval-envs", "64",
                               "--logdir", str(tmp_path)]))
    assert summary["final"][hcrl.HEADLINE]["mean"] >= 0.6, summary["final"]


def test_baseline_buffer_stores_pre_reset_next_obs_and_no_termination_on_time_limit():
    """Collected rows: next_obs is s_{t+1} of the same episode (its goal, its dynamics) even on
    a time-limit step, where obs of the next row is already a fresh episode; terminated stays 0."""
    env, args, train, ts = td_setup("sac")
    ts = jax.jit(train.prefill, static_argnums=1)(ts, 4)  # 20 steps per env: two 10-step episodes
    d = {k: np.asarray(v) for k, v in ts.buffer.data.items()}
    rows = np.asarray(hcrl.buffer_row(ts.buffer, jnp.arange(int(ts.buffer.size))))
    obs, nxt, ep, term = d["obs"][rows], d["next_obs"][rows], d["ep"][rows], d["terminated"][rows]
    assert not term.any()
    same = ep[1:] == ep[:-1]
    np.testing.assert_array_equal(nxt[:-1][same], obs[1:][same])  # inside an episode: the next row
    ends = ~same
    assert ends.sum() == 4  # one truncation per env after 10 steps (4 envs)
    np.testing.assert_array_equal(nxt[:-1][ends][:, 4:], obs[:-1][ends][:, 4:])  # its own goal
    assert np.abs(obs[1:][ends][:, 4:] - obs[:-1][ends][:, 4:]).max() > 1e-3  # the next row: a new one


# ---------------------------------------------------------------------------------------
# Goals that are not states: the goal map, the region tasks' success rule, hindsight goals and
# HER's reward through them, and a tiny run of each region task
# ---------------------------------------------------------------------------------------
REGION_TASKS = ("ant_region", "ant_region_embed", "ant_u_maze_room", "point_mass_region", "point_mass_region_far")
# the region tasks' geometry as their docstrings state it, for the naive references below
RING = np.stack([np.cos(2 * np.pi * np.arange(8) / 8), np.sin(2 * np.pi * np.arange(8) / 8)], -1)
DISCS = {"ant_region": (10.0, 2.0), "ant_region_embed": (10.0, 2.0),  # (ring radius, disc radius)
         "point_mass_region": (3.0, 0.75), "point_mass_region_far": (4.0, 0.5)}
U_MAZE_ROOMS = {0: [(1, 2), (1, 3)], 1: [(2, 3), (3, 3)], 2: [(3, 1), (3, 2)]}  # cells (row, column), 4 m


@functools.lru_cache(maxsize=None)
def built(name):
    """A task as make_env builds it (MJCF and brax system only: nothing compiles)."""
    return envs.make_env(name)


def reference_region(name, x, y):
    """The region holding (x, y), one point at a time by the docstring's geometry; -1: none."""
    if name in DISCS:
        ring, r = DISCS[name]
        return next((k for k, (cx, cy) in enumerate(ring * RING) if math.hypot(x - cx, y - cy) < r), -1)
    for k, cells in U_MAZE_ROOMS.items():  # cells [4i - 2, 4i + 2) x [4j - 2, 4j + 2)
        if any(4 * i - 2 <= x < 4 * i + 2 and 4 * j - 2 <= y < 4 * j + 2 for i, j in cells):
            return k
    return -1


def reference_region_distance(name, x, y, k):
    if name in DISCS:
        ring, r = DISCS[name]
        return max(math.hypot(x - ring * RING[k][0], y - ring * RING[k][1]) - r, 0.0)
    return min(math.hypot(max(abs(x - 4 * i) - 2, 0), max(abs(y - 4 * j) - 2, 0)) for i, j in U_MAZE_ROOMS[k])


def region_points(env, rng, n):
    """Torso xy: half uniform over the task's extent, half within 1.2 region radii (a disc's;
    half a room cell's side, 2) of a random region's anchor (inside and just outside a disc;
    across the edges of a room's cell)."""
    ring, r = DISCS.get(env.name, (None, 2.0))
    lo, hi = (-ring - 2 * r, ring + 2 * r) if ring else (-3.0, 19.0)
    near = np.asarray(env.anchors)[rng.integers(env.num_regions, size=n - n // 2)]
    uniform = rng.uniform(lo, hi, (n // 2, 2))
    return np.concatenate([uniform, near + rng.uniform(-1.2 * r, 1.2 * r, near.shape)]).astype(np.float32)


def region_obs(env, xy, k_goal, rng):
    """Observations with the torso at xy, the rest of the state random, and the goal naming
    region k_goal (-1: the zero vector)."""
    obs = rng.normal(size=(len(xy), env.observation_size)).astype(np.float32)
    obs[:, list(env.goal_indices)] = xy
    obs[:, env.state_dim:] = np.where((k_goal >= 0)[:, None], np.asarray(env.codes)[np.maximum(k_goal, 0)], 0.0)
    return obs


def test_coordinate_goal_map_is_the_state_slice():
    """For every task whose goal is a point of the state, the goal map is obs[goal_indices], the
    goal space has len(goal_indices) dimensions and success is goal_distance < goal_reach_thresh:
    the trainer reads them through the map, and sees the slice it saw before."""
    rng = np.random.default_rng(0)
    for name in sorted(set(envs.REGISTRY) - set(REGION_TASKS)):
        env = built(name)
        assert env.goal_dim == len(env.goal_indices) and env.observation_size == env.state_dim + env.goal_dim, name
        obs = rng.normal(size=(64, env.observation_size)).astype(np.float32)
        obs[:32, env.state_dim:] = obs[:32, list(env.goal_indices)] + 0.01 * rng.normal(size=(32, env.goal_dim))
        np.testing.assert_array_equal(np.asarray(env.achieved_goal(obs)), obs[:, list(env.goal_indices)], err_msg=name)
        expected = (np.asarray(env.goal_distance(obs)) < env.goal_reach_thresh).astype(np.float32)
        np.testing.assert_array_equal(np.asarray(env.success(obs)), expected, err_msg=name)


def test_state_metrics_and_done_are_the_tasks_rules(monkeypatch):
    """GoalEnv._state, for every task whose goal is a point of the state and whose distance is
    the plain norm: observations whose goal part sits a known distance d from the achieved goal,
    d spread over [0, 2 x success_easy_thresh], give dist = d, success = d < goal_reach_thresh and
    success_easy = d < success_easy_thresh; done is 1 exactly where the torso's height lies
    outside the task's healthy range, the bounds themselves healthy, which is JaxGCRL's
    (0.2, 1.0) for the ant family and (1.0, 2.0) for the humanoids, and no range elsewhere."""
    rng = np.random.default_rng(0)
    checked = set()
    for name in sorted(set(envs.REGISTRY) - set(REGION_TASKS)):
        env = built(name)
        family = "ant" if isinstance(env, envs.AntBase) else "humanoid" if isinstance(env, envs.Humanoid) else None
        assert env.healthy_z_range == {"ant": (0.2, 1.0), "humanoid": (1.0, 2.0), None: None}[family], name
        if type(env).goal_distance is not envs.GoalEnv.goal_distance or type(env)._state is not envs.GoalEnv._state:
            continue  # its own distance or metrics (pusher2, arm_grasp): tested with the task
        n = 256
        d = np.linspace(0.0, 2 * env.success_easy_thresh, n, dtype=np.float32)
        direction = rng.normal(size=(n, env.goal_dim))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        obs = rng.normal(size=(n, env.observation_size)).astype(np.float32)
        obs[:, env.state_dim:] = obs[:, list(env.goal_indices)] + d[:, None] * direction
        lo, hi = env.healthy_z_range or (0.0, 0.0)
        z = np.concatenate([[lo, hi, lo - 1e-3, hi + 1e-3], rng.uniform(lo - 1.0, hi + 1.0, n - 4)]).astype(np.float32)
        monkeypatch.setattr(env, "_obs", lambda ps: ps.obs)  # a stand-in physics state: its obs and torso

        def state(o, z):
            s = env._state(types.SimpleNamespace(obs=o, x=types.SimpleNamespace(pos=jnp.zeros((1, 3)).at[0, 2].set(z))))
            return s.metrics, s.done

        metrics, done = jax.vmap(state)(jnp.asarray(obs), jnp.asarray(z))
        monkeypatch.undo()
        dist = np.asarray(metrics["dist"])
        np.testing.assert_allclose(dist, d, rtol=1e-4, atol=1e-4, err_msg=name)
        away = np.abs(dist - env.goal_reach_thresh) > 1e-4  # rounding may land either side of a bound
        np.testing.assert_array_equal(np.asarray(metrics["success"])[away], (d < env.goal_reach_thresh)[away], name)
        away = np.abs(dist - env.success_easy_thresh) > 1e-4
        np.testing.assert_array_equal(np.asarray(metrics["success_easy"])[away], (d < env.success_easy_thresh)[away], name)
        unhealthy = (z < lo) | (z > hi) if env.healthy_z_range else np.zeros(n, bool)
        np.testing.assert_array_equal(np.asarray(done), unhealthy.astype(np.float32), name)
        checked.add(family)
    assert checked == {"ant", "humanoid", None}  # each rule met on some task


@pytest.mark.parametrize("name", REGION_TASKS)
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_region_goal_map_is_the_code_of_the_region_holding_the_torso(name, seed):
    """The goal map of a region task at random torso positions: each achieved goal is one of the
    K codes or the zero vector, and it is the code of the region that holds the torso by the
    docstring's geometry (zero outside every region); the commanded goal plays no part."""
    env, rng = built(name), np.random.default_rng(seed)
    xy = region_points(env, rng, 256)
    obs = region_obs(env, xy, rng.integers(-1, env.num_regions, size=256), rng)
    ach = np.asarray(env.achieved_goal(obs))
    assert ach.shape == (256, env.goal_dim) == (256, len(env.codes[0]))
    k = np.array([reference_region(name, x, y) for x, y in xy])
    assert 0 < (k >= 0).sum() < 256  # both cases occur
    np.testing.assert_array_equal(ach, np.where((k >= 0)[:, None], np.asarray(env.codes)[np.maximum(k, 0)], 0.0))
    np.testing.assert_array_equal(np.asarray(env.region_of(ach)), k)  # and each code names its region


@pytest.mark.parametrize("name", REGION_TASKS)
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_region_success_is_inside_the_commanded_region(name, seed):
    """success = 1 exactly when the torso is inside the region the goal names (the zero goal
    names none: it never succeeds, not even for a state outside every region, whose achieved
    goal it equals); dist = the distance to the commanded region, 0 inside, inf for none."""
    env, rng = built(name), np.random.default_rng(seed)
    xy = region_points(env, rng, 256)
    k_torso = np.array([reference_region(name, x, y) for x, y in xy])
    # goals: half the torso's own region (where it has one), the rest random regions or none
    k_goal = np.where(rng.random(256) < 0.5, k_torso, rng.integers(-1, env.num_regions, size=256))
    obs = region_obs(env, xy, k_goal, rng)
    success, dist = np.asarray(env.success(obs)), np.asarray(env.goal_distance(obs))
    inside = (k_goal >= 0) & (k_torso == k_goal)
    assert 0 < inside.sum() < 256 and np.any((k_goal == -1) & (k_torso == -1))
    np.testing.assert_array_equal(success, inside.astype(np.float32))
    ref = np.array([reference_region_distance(name, x, y, k) if k >= 0 else np.inf for (x, y), k in zip(xy, k_goal)])
    np.testing.assert_allclose(dist, ref, rtol=1e-5, atol=1e-5)
    assert np.all(dist[inside] == 0.0)


def test_region_codes_anchors_and_nowhere():
    """Every code names its own region; each region's anchor (where the target sits) is inside
    it, where the docstring puts it, and `nowhere` (the zero goal's target) inside none; embed's
    codes are unit vectors and not one-hot."""
    for name in REGION_TASKS:
        env = built(name)
        np.testing.assert_array_equal(np.asarray(env.region_of(jnp.asarray(env.codes))), np.arange(env.num_regions))
        assert [reference_region(name, x, y) for x, y in env.anchors] == list(range(env.num_regions))
        assert reference_region(name, *env.nowhere) == -1
        np.testing.assert_allclose(np.linalg.norm(env.codes, axis=1), 1.0, rtol=1e-6)
        assert int(env.region_of(jnp.zeros(env.goal_dim))) == -1
    assert built("ant_region_embed").codes.max() < 0.9  # a real embedding, not a one-hot
    # where the docstrings put the targets: a disc's centre, a room's first cell (row-major)
    for name, (ring, _) in DISCS.items():
        np.testing.assert_allclose(built(name).anchors, ring * RING, atol=1e-5, err_msg=name)
    np.testing.assert_array_equal(built("ant_u_maze_room").anchors, [4.0 * np.array(c[0]) for _, c in sorted(U_MAZE_ROOMS.items())])


@pytest.mark.parametrize("name,ever,steps", [("point_mass_region", 0.36, 0.07), ("point_mass_region_far", 0.04, 0.005)])
def test_point_mass_regions_are_as_rare_by_chance_as_their_docstrings_say(name, ever, steps):
    """Under uniform random actions (a fresh policy's), the share of episodes that enter some
    disc at some step, and of their steps spent in one, are the docstring's figures (within
    the sampling error of 2,000 episodes and rounding): what makes most hindsight goals "none"
    at first, the condition of the experiment. Every start lies in no disc."""
    env = built(name)

    @jax.jit
    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, 2000))
        acts = jax.random.uniform(k_act, (env.episode_length, 2000, 2), minval=-1.0, maxval=1.0)
        _, obs = jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a),) * 2, s0, acts)
        return s0.obs, obs.obs

    start, obs = rollout(jax.random.PRNGKey(0))
    in_disc = np.asarray(env.region_of(env.achieved_goal(obs))) >= 0  # (T, episodes)
    assert not np.any(np.asarray(env.region_of(env.achieved_goal(start))) >= 0)
    assert in_disc.any(0).mean() == pytest.approx(ever, rel=0.15)
    assert in_disc.mean() == pytest.approx(steps, rel=0.15)


def test_region_with_goal_puts_the_target_where_the_goal_is_read_back(monkeypatch):
    """with_goal(state, g) for every code g and the zero goal: the target goes to g's region's
    anchor, or to `nowhere` for the zero goal, and the commanded goal read back from it
    (_commanded_goal) is g itself; the rest of the state is left as it was. (The physics is
    stood in for: only where the target is put is tested here.)"""
    for name in REGION_TASKS:
        env = built(name)
        monkeypatch.setattr(env, "_state", lambda ps: ps)
        if isinstance(env, envs.PointMass):  # a dict: the point, its velocity, the target's xy
            ps0 = {"pos": jnp.array([0.3, -0.2]), "vel": jnp.array([0.1, 0.2]), "goal": jnp.array([9.0, 9.0])}
            target, rest = (lambda ps: ps["goal"]), (lambda ps: (ps["pos"], ps["vel"]))
        else:  # a body on slide joints at goal_qpos
            monkeypatch.setattr(env, "pipeline_init", lambda q, qd: types.SimpleNamespace(q=q, qd=qd))
            q = jnp.arange(env.sys.q_size(), dtype=jnp.float32)
            ps0 = types.SimpleNamespace(q=q, qd=-q)
            keep = np.ones(len(q), bool)
            keep[env.goal_qpos] = False
            target, rest = (lambda ps: ps.q[env.goal_qpos]), (lambda ps: (ps.q[keep], ps.qd))  # noqa: B023
        goals = np.concatenate([np.asarray(env.codes), np.zeros((1, env.goal_dim), np.float32)])
        places = np.concatenate([np.asarray(env.anchors), [env.nowhere]])
        for g, place in zip(goals, places):
            ps = env.with_goal(types.SimpleNamespace(pipeline_state=ps0), jnp.asarray(g))
            np.testing.assert_array_equal(np.asarray(target(ps)), place, name)
            np.testing.assert_array_equal(np.asarray(env._commanded_goal(ps)), g, name)
            for now, before in zip(rest(ps), rest(ps0)):
                np.testing.assert_array_equal(np.asarray(now), np.asarray(before), name)
        monkeypatch.undo()


def region_buffer(env, steps=120, num_envs=3, cap=90, seed=0):
    """Replay rows of a region task without physics: episodes of 1-14 steps, each with one
    commanded region; torso xy random (region_points) and next_obs's torso elsewhere at random;
    state[2] = time and state[3] = env say which row a field came from."""
    rng = np.random.default_rng(seed)
    ep = random_episodes(rng, steps, num_envs, 1, 15)
    k_goal = rng.integers(env.num_regions, size=(ep.max() + 1, num_envs))[ep, np.arange(num_envs)]  # one per episode
    xy, xy_next = (region_points(env, rng, steps * num_envs) for _ in range(2))
    obs = region_obs(env, xy, k_goal.reshape(-1), rng).reshape(steps, num_envs, -1)
    next_obs = region_obs(env, xy_next, k_goal.reshape(-1), rng).reshape(steps, num_envs, -1)
    obs[..., 2] = next_obs[..., 2] = np.arange(steps)[:, None]
    obs[..., 3] = next_obs[..., 3] = np.arange(num_envs)[None, :]
    rows = {"obs": obs, "action": np.zeros((steps, num_envs, 1), np.float32), "ep": ep, "next_obs": next_obs,
            "terminated": np.zeros((steps, num_envs), bool)}
    return filled_replay(cap, rows, 11), obs, ep


@pytest.mark.parametrize("name", ["ant_region", "ant_u_maze_room"])
def test_hindsight_goals_lie_in_the_goal_space(name):
    """sample_batch with a region task's goal map: every hindsight goal g is a code or zero, and
    it is the code of the region holding the torso of s_{t'} (the future state of its row);
    the commanded goal g_cmd is the code of o_t's region, never zero."""
    env = built(name)
    buf, _, _ = region_buffer(env)
    b = jax.tree.map(np.asarray, jax.jit(hcrl.sample_batch, static_argnums=(2, 3, 4, 5))(
        buf, jax.random.PRNGKey(0), 2048, 0.9, env.state_dim, env.achieved_goal))
    assert b.g.shape == b.g_cmd.shape == (2048, env.goal_dim)
    xy = b.s_future[:, list(env.goal_indices)]
    k = np.array([reference_region(name, x, y) for x, y in xy])
    assert 0 < (k >= 0).sum() < len(k)
    np.testing.assert_array_equal(b.g, np.where((k >= 0)[:, None], env.codes[np.maximum(k, 0)], 0.0))
    assert np.all(np.asarray(env.region_of(b.g_cmd)) >= 0)
    np.testing.assert_array_equal(b.g_cmd, env.codes[np.asarray(env.region_of(b.g_cmd))])


@pytest.mark.parametrize("name", ["ant_region", "ant_u_maze_room"])
def test_her_relabels_through_the_goal_map_and_rewards_by_the_tasks_rule(name):
    """sample_td_batch with a region task: a relabelled g is the achieved goal (code or zero) of
    a later stored step of the same episode, and the reward is 1 exactly when s_{t+1}'s torso is
    inside the region g names. A zero g (a future state outside every region) never pays, though
    it equals the achieved goal of every next state outside the regions: a norm test on
    (achieved, g) would pay there, and such rows occur here."""
    env = built(name)
    buf, obs_all, ep_all = region_buffer(env)
    b = jax.tree.map(np.asarray, jax.jit(hcrl.sample_td_batch, static_argnums=(2, 3, 4, 5, 6, 7))(
        buf, jax.random.PRNGKey(0), 4000, 0.9, env.state_dim, env.achieved_goal, env.success, 0.5))
    sd, rel = env.state_dim, b.relabelled
    g, t, e = b.obs[:, sd:], b.obs[:, 2].astype(int), b.obs[:, 3].astype(int)
    np.testing.assert_array_equal(b.next_obs[:, sd:], g)
    k_g = np.asarray(env.region_of(g))
    np.testing.assert_array_equal(g, np.where((k_g >= 0)[:, None], env.codes[np.maximum(k_g, 0)], 0.0))
    stored = set(np.asarray(buf.data["obs"])[:, 0, 2].astype(int).tolist())
    ach_all = np.asarray(env.achieved_goal(obs_all))
    for i in np.flatnonzero(rel):  # g is the achieved goal of some later stored step of the episode
        later = [u for u in range(t[i] + 1, len(obs_all)) if ep_all[u, e[i]] == ep_all[t[i], e[i]] and u in stored]
        assert any(np.array_equal(ach_all[u, e[i]], g[i]) for u in later)
    k_next = np.array([reference_region(name, x, y) for x, y in b.next_obs[:, list(env.goal_indices)]])
    np.testing.assert_array_equal(b.reward, ((k_g >= 0) & (k_next == k_g)).astype(np.float32))
    both_none = rel & (k_g == -1) & (k_next == -1)
    assert both_none.sum() > 0 and np.all(b.reward[both_none] == 0.0) and b.reward.sum() > 0
    np.testing.assert_array_equal(g[~rel], b.obs[~rel, sd:])  # not relabelled: the commanded goal, a code
    assert np.all(k_g[~rel] >= 0)


def test_no_goal_fraction_counts_the_hindsight_goals_that_name_no_region():
    """The training metric hindsight_no_goal of a region task is the fraction of a batch's
    hindsight goals whose future state's torso lies in no region (by the docstring geometry):
    over every row of HCRL's and CRL's batches, over the relabelled rows only under HER. A
    point-goal task, --goal-sampling fixed and SAC/TD3 without HER have none to count."""
    name = "ant_u_maze_room"
    env = built(name)
    buf, _, _ = region_buffer(env)

    def frac(*flags):
        return hcrl.no_goal_fraction(hcrl.validate(parse([*tiny_for(flags), "--env", name, *flags]), env), env)
    b = jax.tree.map(np.asarray, jax.jit(hcrl.sample_batch, static_argnums=(2, 3, 4, 5))(
        buf, jax.random.PRNGKey(1), 2048, 0.9, env.state_dim, env.achieved_goal))
    k = np.array([reference_region(name, x, y) for x, y in b.s_future[:, list(env.goal_indices)]])
    assert 0 < (k == -1).sum() < len(k) and (k == 0).sum() > 0  # none, region 0 and others all occur
    for algo in ("hcrl", "crl"):
        assert float(frac("--algo", algo)(b)) == pytest.approx((k == -1).mean(), abs=1e-6)
    td = jax.tree.map(np.asarray, jax.jit(hcrl.sample_td_batch, static_argnums=(2, 3, 4, 5, 6, 7))(
        buf, jax.random.PRNGKey(2), 4000, 0.9, env.state_dim, env.achieved_goal, env.success, 0.5))
    rel = td.relabelled
    zero = np.all(td.obs[:, env.state_dim:] == 0.0, axis=-1)  # the zero goal: no region (tests above)
    assert 0 < rel.sum() < len(rel) and 0 < zero[rel].sum() < rel.sum()
    for algo in ("sac_her", "td3_her"):
        assert float(frac("--algo", algo)(td)) == pytest.approx(zero[rel].mean(), abs=1e-6)
    assert frac("--goal-sampling", "fixed") is None and frac("--algo", "sac") is None and frac("--algo", "td3") is None
    assert frac("--algo", "sac_her", "--her-ratio", "0") is None  # HER that relabels nothing
    point = built("point_mass")
    assert hcrl.no_goal_fraction(hcrl.validate(parse([*TINY, "--env", "point_mass"]), point), point) is None


@pytest.mark.parametrize("algo_args", [["--algo", "hcrl"], ["--goal-sampling", "fixed"], ["--algo", "crl"],
                                       ["--algo", "sac_her"]], ids=lambda v: " ".join(v))
def test_every_algo_fits_a_goal_space_that_is_not_the_state_slice(algo_args):
    """On ant_region (goal_dim 8, two state coordinates read), every --algo's init, training
    epoch and evaluation trace with consistent shapes (jax.eval_shape: traced, not compiled):
    the networks take goal_dim-sized goals, and the sampled goals have that size."""
    env = built("ant_region")
    args = hcrl.validate(parse([*tiny_for(algo_args), "--env", "ant_region", *algo_args]), env)
    train = hcrl.make_train(args, env)
    ts = jax.eval_shape(train.init, jax.random.PRNGKey(0))
    first_kernel = lambda p: p["params"]["Dense_0"]["kernel"].shape[0]  # noqa: E731: a network's input size
    assert first_kernel({"params": ts.params["actor"]["params"]["MLP_0"]}) == env.state_dim + env.goal_dim == 37
    for name, net in ts.params["critic"].items():  # phi2 (hcrl, crl) or the twin Q (sac_her)
        want = {"phi2": env.goal_dim, "q1": 37 + env.action_size, "q2": 37 + env.action_size}.get(name)
        assert want is None or first_kernel(net) == want, name
    replay = jax.eval_shape(lambda ts: train.train_epoch(ts, 1), ts)[0].buffer.data["obs"]
    assert replay.shape[-1] == env.observation_size
    jax.eval_shape(train.evaluate, ts.params["actor"], jax.random.PRNGKey(0))


def test_evaluation_splits_a_region_task_s_success_by_commanded_region():
    """On a region task the evaluation also gives each region's share of the commanded goals and
    the success rate of the episodes commanding it, for both ways of acting: the shares sum to 1
    (every commanded goal names a region), each rate lies in [0, 1], and the rates weighted by
    the shares give the overall rate; a task whose goal is a point gets no such columns."""
    env = envs.make_env("point_mass_region")
    argv = [*TINY, "--env", "point_mass_region", "--episode-length", "50", "--batch-size", "14",
            "--num-eval-envs", "128"]
    train = hcrl.make_train(hcrl.validate(parse(argv), env), env)
    actor = train.init(jax.random.PRNGKey(0)).params["actor"]
    res = {k: float(v) for k, v in jax.jit(train.evaluate)(actor, jax.random.PRNGKey(3)).items()}
    share = np.array([res[f"commanded_share_region{k}"] for k in range(env.num_regions)])
    assert share.sum() == pytest.approx(1.0) and (share > 0).all()
    for way in ("sampled", "deterministic"):
        rate = np.array([res[f"{way}_success_region{k}"] for k in range(env.num_regions)])
        assert ((0 <= rate) & (rate <= 1)).all()
        assert (share * rate).sum() == pytest.approx(res[f"{way}_success_rate"], abs=1e-6), way
    # the two ways differ here, so a rate taken from the other half of the episodes shows
    assert res["sampled_success_rate"] != res["deterministic_success_rate"]
    args, train, ts, _ = nets_and_batch()  # point_mass: a goal that is a point
    assert not [k for k in jax.eval_shape(train.evaluate, ts.params["actor"], jax.random.PRNGKey(0)) if "region" in k]


@pytest.mark.parametrize("task,extra", [
    ("ant_region", []),  # hcrl on hindsight goals (--goal-sampling future)
    ("ant_region_embed", ["--goal-sampling", "fixed"]),
    ("ant_u_maze_room", ["--algo", "crl"]),
    ("point_mass_region", ["--algo", "crl"]),
    ("point_mass_region_far", ["--goal-sampling", "fixed"]),
])
def test_region_tasks_train_end_to_end(tmp_path, task, extra):
    """Each region task trains and evaluates through the CLI at TINY's sizes on its default
    physics; the evaluation's distance is finite (every commanded goal names a region). A run
    compiles the ant's physics four times (init, prefill, epoch, evaluation): 45-95 s of CPU
    each, so the default suite runs ant_region's and the point masses' (analytic: seconds), and
    the other two (whose every algorithm is traced above, and whose maps are checked without
    physics) run with HCRL_ALL_ENVS=1."""
    if task in ("ant_region_embed", "ant_u_maze_room") and not os.environ.get("HCRL_ALL_ENVS"):
        pytest.skip("a region task's CLI run beyond ant_region's: set HCRL_ALL_ENVS=1")
    summary, rows, on_disk = run_cli(tmp_path, "--env", task, *extra)
    assert on_disk["status"] == "done" and on_disk["config"]["env"] == task and len(rows) == 2
    assert on_disk["config"]["backend"] == envs.default_backend(task) == (
        "analytic" if task.startswith("point_mass") else "spring")
    for key in ("sampled_success_rate", "deterministic_success_rate", "sampled_final_dist", "deterministic_final_dist"):
        assert np.isfinite(float(rows[-1][key])), key
    assert 0.0 <= float(rows[-1]["sampled_success_rate"]) <= 1.0
    # TINY's 10-step episodes end metres from any region (the start is in none), so every
    # hindsight goal is the zero goal
    if "--goal-sampling" not in extra and task.startswith("ant"):
        assert float(rows[-1]["hindsight_no_goal"]) == 1.0
    elif "--goal-sampling" not in extra:  # a point mass may reach a disc in 10 steps
        assert 0.0 <= float(rows[-1]["hindsight_no_goal"]) <= 1.0
