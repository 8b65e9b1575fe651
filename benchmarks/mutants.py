"""Break each core definition of hcrl.py and envs.py on purpose and check that a fast unit test fails.

Each mutant is one textual change (a flipped sign, a sum for a mean, a dropped term, a moved
stop-gradient, a mis-wired goal, a wrong order) applied to a scratch copy of the repository;
the fast unit tests run there with -x, and the first failing test is the one that caught it.
A mutant that survives is a hole in the suite. Writes a markdown table to stdout (and --out).

    python benchmarks/mutants.py [--only NAME ...] [--file envs.py] [-k EXPR] [--out benchmarks/results/mutants.md]

-k narrows the tests run on each copy (default: every fast test, FAST): a mutant caught by fewer
tests is caught, while one that survives them must be run again under FAST before it counts as
a hole.
"""

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the slow end-to-end tests, env probes and learning checks are left out: a definition must be
# pinned by a fast unit test; and so is the test that checks this list against the code, which
# fails on every mutated copy (a mutant's text is no longer there) and would "catch" them all
FAST = ("not (env_invariants or end_to_end or learns or two_devices or capture_video or render or two_seeds "
        "or same_seed or nan_stops or cli_entry or importing or bad_input or load_model or help_list "
        "or every_mutant_still_applies)")

# name: (what breaks, old text in hcrl.py, new text)
HCRL_MUTANTS = {
    "norm_sign": ("energy norm: +||x - y||", "return -jnp.sqrt(jnp.sum((x - y) ** 2, -1) + 1e-6)",
                  "return jnp.sqrt(jnp.sum((x - y) ** 2, -1) + 1e-6)"),
    "l2_sign": ("energy l2: +||x - y||^2", "return -jnp.sum((x - y) ** 2, -1)", "return jnp.sum((x - y) ** 2, -1)"),
    "dot_sign": ("energy dot: -x.y", 'if kind == "dot":  # x . y\n        return jnp.sum(x * y, -1)',
                 'if kind == "dot":  # x . y\n        return -jnp.sum(x * y, -1)'),
    "cos_global_norm": ("energy cos: global norms (JaxGCRL's bug)", "nx = jnp.linalg.norm(x, axis=-1)",
                        "nx = jnp.linalg.norm(x)"),
    "infonce_sum": ("infonce: sum over rows, not mean", "return -jnp.mean(diag - jax.nn.logsumexp(logits, axis=1))",
                    "return -jnp.sum(diag - jax.nn.logsumexp(logits, axis=1))"),
    "infonce_axis": ("infonce: softmax over the other axis", "return -jnp.mean(diag - jax.nn.logsumexp(logits, axis=1))",
                     "return -jnp.mean(diag - jax.nn.logsumexp(logits[:, :b], axis=0))"),
    "infonce_sign": ("infonce: +L_ii", "return -jnp.mean(diag - jax.nn.logsumexp(logits, axis=1))",
                     "return -jnp.mean(-diag - jax.nn.logsumexp(logits, axis=1))"),
    "bwd_axis": ("infonce_bwd: softmax over rows", "logsumexp(logits[:, :b], axis=0))", "logsumexp(logits[:, :b], axis=1))"),
    "sigmoid_labels": ("sigmoid: labels all ones", "labels = jnp.eye(*logits.shape)", "labels = jnp.ones(logits.shape)"),
    "penalty_dropped": ("critic objective without the logsumexp penalty",
                        "return contrastive_loss(loss_kind, logits) + penalty * logsumexp_penalty(logits)",
                        "return contrastive_loss(loss_kind, logits)"),
    "penalty_coefficient": ("penalty coefficient fixed at 0.1",
                            "+ penalty * logsumexp_penalty(logits)", "+ 0.1 * logsumexp_penalty(logits)"),
    "penalty_not_squared": ("penalty: mean lse, not squared", "jax.nn.logsumexp(logits, axis=1) ** 2)",
                            "jax.nn.logsumexp(logits, axis=1))"),
    "penalty_axis": ("penalty: lse over columns", "jax.nn.logsumexp(logits, axis=1) ** 2)",
                     "jax.nn.logsumexp(logits, axis=0) ** 2)"),
    "stage1_current_state": ("stage 1 contrasts psi2(s), not psi2(s')",
                             'y = nets.psi2.apply(critic["psi2"], b.s_future)', 'y = nets.psi2.apply(critic["psi2"], b.s)'),
    "stage2_no_psi1": ("stage 2 skips phi1 (psi1 straight to the energy)",
                       'x = nets.phi1.apply(critic["phi1"], z)\n    y = nets.phi2.apply(critic["phi2"], b.g)\n',
                       'y = nets.phi2.apply(critic["phi2"], b.g)\n    x = z[..., :y.shape[-1]]\n'),
    "aba1_future_state": ("aba-1 uses psi2(s') instead of psi2(s_t)",
                          'z = nets.psi2.apply(critic["psi2"], b.s)', 'z = nets.psi2.apply(critic["psi2"], b.s_future)'),
    "aba2_moved_stop_grad": ("aba-2's stop-gradient on the goal side instead of psi1",
                             '        z = jax.lax.stop_gradient(z)\n    x = nets.phi1.apply(critic["phi1"], z)\n'
                             '    y = nets.phi2.apply(critic["phi2"], b.g)\n',
                             '        b = b._replace(g=jax.lax.stop_gradient(b.g))\n    x = nets.phi1.apply(critic["phi1"], z)\n'
                             '    y = nets.phi2.apply(critic["phi2"], b.g)\n'),
    "aba2_stop_grad_after_phi1": ("aba-2's stop-gradient after phi1 (cuts phi1 too)",
                                  'x = nets.phi1.apply(critic["phi1"], z)\n    y = nets.phi2.apply(critic["phi2"], b.g)\n',
                                  'x = nets.phi1.apply(critic["phi1"], z)\n    x = jax.lax.stop_gradient(x) if c.ablation == "stop_grad" else x\n'
                                  '    y = nets.phi2.apply(critic["phi2"], b.g)\n'),
    "fixed_earlier_rows_dropped": ("fixed goals: earlier (s, a) dropped from the loss",
                                   "logits = logits.T  # rows", "logits = logits[: logits.shape[1]].T  # rows"),
    "fixed_goal_hindsight": ("fixed goals: stage 2 gets the hindsight goal", 'nets.phi2.apply(critic["phi2"], b.g_cmd)',
                             'nets.phi2.apply(critic["phi2"], b.g)'),
    "actor_goal_fixed": ("fixed goals: the actor gets the hindsight goal",
                         "g = b.g_cmd if c.fixed_goals else b.g", "g = b.g"),
    "goal_from_current_state": ("Batch.g from s_t, not s_t'", "g=achieved_goal(obs_f)",
                                "g=achieved_goal(obs)"),
    "g_cmd_from_future": ("Batch.g_cmd from o_t'", "g_cmd=obs[:, state_dim:]", "g_cmd=obs_f[:, state_dim:]"),
    "future_offset_zero": ("future offset may be 0 (t' = t)", "k = 1 + jnp.floor(", "k = jnp.floor("),
    "actor_sign": ("actor loss +score (descends the score)", "loss = jnp.mean(jnp.exp(log_alpha) * log_prob - q)",
                   "loss = jnp.mean(jnp.exp(log_alpha) * log_prob + q)"),
    "actor_no_entropy": ("actor loss without the entropy term", "loss = jnp.mean(jnp.exp(log_alpha) * log_prob - q)",
                         "loss = jnp.mean(-q)"),
    "actor_log_alpha": ("actor loss weighs log pi by log_alpha", "loss = jnp.mean(jnp.exp(log_alpha) * log_prob - q)",
                        "loss = jnp.mean(log_alpha * log_prob - q)"),
    "actor_critic_gradient": ("actor loss moves the critic too (stop-gradient dropped)",
                              "q = score(jax.lax.stop_gradient(critic), nets, c, s, a, g)",
                              "q = score(critic, nets, c, s, a, g)"),
    "score_skips_phi1": ("the actor's score skips phi1", '    if c.two_stage:\n        x = nets.phi1.apply(critic["phi1"], x)\n',
                         ""),
    "tanh_correction": ("log pi without the tanh correction", " - jnp.log(1 - a**2 + 1e-6)", ""),
    "alpha_sign": ("alpha loss with the wrong sign", "jnp.mean(jax.lax.stop_gradient(-log_prob - target_entropy))",
                   "jnp.mean(jax.lax.stop_gradient(log_prob + target_entropy))"),
    "stage2_stale_psi1": ("stage 2 on the critic from before stage 1",
                          "moved = {n: critic[n] for n in stage.moves}",
                          'moved = {n: (params["critic"] if stage.name == "stage2" else critic)[n] for n in stage.moves}'),
    "actor_stale_critic": ("the actor on the critic from before the update",
                           'params["actor"], critic, params["log_alpha"], nets, c, b.s, g, key, normal)',
                           'params["actor"], params["critic"], params["log_alpha"], nets, c, b.s, g, key, normal)'),
    "stage2_no_grad_into_psi1": ("stage 2's Adam leaves psi1 alone",
                                 'first = {"state_goal": ("psi2",), "stop_grad": ()}.get(c.ablation, ("psi1",))',
                                 'first = {"state_goal": ("psi2",), "stop_grad": ()}.get(c.ablation, ())'),
    # the baselines (SAC, TD3, HER) and the evaluation: the curves they draw sit beside HCRL's
    "td_no_termination": ("TD target bootstraps through a termination", "return reward + gamma * (1.0 - terminated) * next_value",
                          "return reward + gamma * next_value"),
    "sac_target_max": ("SAC target: max of the twin targets", "v = jnp.minimum(q1, q2) - jnp.exp(params",
                       "v = jnp.maximum(q1, q2) - jnp.exp(params"),
    "sac_target_no_entropy": ("SAC target without - alpha log pi(a'|s')",
                              "v = jnp.minimum(q1, q2) - jnp.exp(params[\"log_alpha\"]) * log_prob",
                              "v = jnp.minimum(q1, q2)"),
    "sac_target_online_critic": ("SAC target from the online critics",
                                 "q1, q2 = twin_q(params[\"target\"][\"critic\"], nets, b.next_obs, a_next)\n    v =",
                                 "q1, q2 = twin_q(params[\"critic\"], nets, b.next_obs, a_next)\n    v ="),
    "td3_target_online_actor": ("TD3 target action from the online actor",
                                "mean, _ = nets.actor.apply(params[\"target\"][\"actor\"], b.next_obs)",
                                "mean, _ = nets.actor.apply(params[\"actor\"], b.next_obs)"),
    "td3_smoothing_unclipped": ("TD3 target smoothing noise not clipped",
                                "noise = jnp.clip(smoothing * normal(key, mean.shape), -clip, clip)",
                                "noise = smoothing * normal(key, mean.shape)"),
    "q_loss_one_critic": ("critic loss trains Q_1 only", "0.5 * (jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2))",
                          "jnp.mean((q1 - y) ** 2)"),
    "sac_actor_q1": ("SAC actor climbs Q_1, not min_k Q_k", "log_prob - jnp.minimum(q1, q2)), log_prob",
                     "log_prob - q1), log_prob"),
    "sac_actor_critic_gradient": ("SAC actor loss moves the critics (stop-gradient dropped)",
                                  "q1, q2 = twin_q(jax.lax.stop_gradient(critic), nets, obs, a)",
                                  "q1, q2 = twin_q(critic, nets, obs, a)"),
    "td3_actor_sign": ("TD3 actor descends Q_1", "return -jnp.mean(q1)", "return jnp.mean(q1)"),
    "soft_update_reversed": ("Polyak weights swapped", "(1 - tau) * t + tau * o", "tau * t + (1 - tau) * o"),
    "td3_no_delay": ("TD3 actor and targets every update", "delayed = opt[\"step\"] % policy_delay == 0",
                     "delayed = opt[\"step\"] >= 0"),
    "td3_explore_unclipped": ("TD3 exploration noise not clipped",
                              "eps = jnp.clip(noise * normal(key, mean.shape), -clip, clip)",
                              "eps = noise * normal(key, mean.shape)"),
    "her_goal_now": ("HER goal from o_t, not a future o_t'", "achieved_goal(take(\"obs\", row_f))",
                     "achieved_goal(take(\"obs\", row))"),
    "her_reward_current_state": ("TD reward from s_t, not s_{t+1}", "reward = success(next_obs)",
                                 "reward = success(jnp.concatenate([obs[:, :state_dim], g], -1))"),
    "her_ratio_inverted": ("HER relabels 1 - her_ratio", "< her_ratio", "> her_ratio"),
    "eval_success_at_end": ("evaluation: success on the last step only, not ever reached",
                            "jnp.maximum(reached, success)", "success"),
    "eval_final_dist_after_done": ("evaluation: final distance from the scan's last step, not the episode's",
                                   'final_dist = jnp.where(active > 0, nxt.metrics["dist"], final_dist)',
                                   'final_dist = nxt.metrics["dist"]'),
    "eval_length_after_done": ("evaluation: episode length counts steps after the end", "length = length + active",
                               "length = length + 1"),
    "eval_halves_swapped": ("evaluation: the sampled and deterministic halves reported under each other's names",
                            'halves = {"sampled": slice(None, n), "deterministic": slice(n, None)}',
                            'halves = {"sampled": slice(n, None), "deterministic": slice(None, n)}'),
    "eval_sampled_acts_deterministically": ("evaluation: the sampled half takes tanh(mean) too",
                                            "sampled = algo.act(actor_params, inner.obs[:n], k)",
                                            "sampled = jnp.tanh(algo.nets.actor.apply(actor_params, inner.obs[:n])[0])"),
    "cpu_options_always": ("the older CPU emitters asked for where XLA refuses them",
                           "        return None\n    return OLDER_CPU_EMITTERS", "        return OLDER_CPU_EMITTERS\n    return OLDER_CPU_EMITTERS"),
    "matmul_no_clamp": ("--energy-matmul: squared distances not clamped at zero",
                        "sq = jnp.maximum(jnp.sum(x**2, -1)[:, None] + jnp.sum(y**2, -1)[None, :] - 2 * xy, 0.0)",
                        "sq = jnp.sum(x**2, -1)[:, None] + jnp.sum(y**2, -1)[None, :] - 2 * xy"),
    "matmul_inexact_diagonal": ("--energy-matmul: the positives' distances from the expansion too",
                                "    sq = jnp.where(jnp.eye(len(x), len(y), dtype=bool), diagonal[:, None], sq)\n", ""),
    "matmul_l2_sign": ("--energy-matmul: l2 as +||x - y||^2", "        return -sq\n", "        return sq\n"),
    "matmul_not_wired": ("--energy-matmul never reaches the stages", "dev.negatives, args.energy_matmul)",
                         "dev.negatives)"),
    "eval_after_done": ("evaluation counts steps after the episode ended", "success = nxt.metrics[\"success\"] * active",
                        "success = nxt.metrics[\"success\"]"),
    "clock_at_log": ("the run's clock starts where the log opens, not where main began",
                     "train.updates_per_step, t_start, ck and ck.manifest)",
                     "train.updates_per_step, time.time(), ck and ck.manifest)"),
    "log_clock_now": ("RunLog's clock is its own opening", 'os.path.join(run_dir, "summary.json"), started',
                      'os.path.join(run_dir, "summary.json"), time.time()'),
    "concurrent_not_wired": ("--concurrent-kernels never reaches the compiler",
                             '**(CONCURRENT_KERNELS if args.concurrent_kernels == "on" else {}),', "**{},"),
    "concurrent_default_off": ("the command buffers' concurrent schedule off by default",
                               'concurrent_kernels: Literal["auto", "on", "off"] = "auto"',
                               'concurrent_kernels: Literal["auto", "on", "off"] = "off"'),
    "graph_loops_default_off": ("the command buffers' loops off by default",
                                'graph_loops: Literal["auto", "on", "off"] = "auto"',
                                'graph_loops: Literal["auto", "on", "off"] = "off"'),
    "graph_loops_dropped": ("--graph-loops asks XLA for nothing",
                            '**(GRAPH_LOOPS if args.graph_loops == "on" else {})} or None', "} or None"),
    "graph_loops_on_mjx": ("--graph-loops auto puts MJX's solver loops in graphs too",
                           'GPU_OPTIONS_OFF_BY_DEFAULT = {"mjx": ("graph_loops",), ',
                           'GPU_OPTIONS_OFF_BY_DEFAULT = {"mjx": (), '),
    "graph_loops_on_generalized": ("--graph-loops auto puts generalized's loops in graphs",
                                   '"generalized": ("concurrent_kernels", "graph_loops"),',
                                   '"generalized": ("concurrent_kernels",),'),
    "concurrent_on_generalized": ("--concurrent-kernels auto on for generalized too",
                                  '"generalized": ("concurrent_kernels", "graph_loops"),',
                                  '"generalized": ("graph_loops",),'),
    "reacher_follows_generalized": ("reacher's measured exception dropped: both options off on it",
                                    '("reacher", "generalized"): ()}', '}'),
    "task_exception_for_every_physics": ("reacher's exception applied on any physics (MJX's loops too)",
                                         "off = GPU_OPTIONS_OFF_BY_DEFAULT.get((args.env, args.backend), ",
                                         'off = () if args.env == "reacher" else GPU_OPTIONS_OFF_BY_DEFAULT.get((args.env, args.backend), '),
    "gpu_defaults_inverted": ("auto resolves on where it should be off, and off where on",
                              '**{flag: "off" if flag in off else "on"',
                              '**{flag: "on" if flag in off else "off"'),
    "graph_loops_by_spring": ("the GPU options' auto resolved for spring whatever the physics",
                              "args = with_gpu_defaults(dataclasses.replace(args, backend=env.backend))",
                              'args = dataclasses.replace(with_gpu_defaults(dataclasses.replace(args, backend="spring")), '
                              'backend=env.backend)'),
    "graph_loops_auto_passes": ("an unresolved auto compiles without a word",
                                '        if getattr(args, flag) == "auto":\n            raise ValueError(f"{cli_flag(flag)} auto',
                                '        if False:\n            raise ValueError(f"{cli_flag(flag)} auto'),
    "saved_bool_options_swapped": ("a run saved with a GPU option true resumes with it off",
                                   'RENAMED_VALUES = dict.fromkeys(GPU_OPTIONS, {True: "on", False: "off"})',
                                   'RENAMED_VALUES = dict.fromkeys(GPU_OPTIONS, {True: "off", False: "on"})'),
    "saved_flags_unread_on_resume": ("the resume's check of flags reads the saved values' old names",
                                     'for name, value in saved_flags(ck.manifest["flags"]).items():',
                                     'for name, value in ck.manifest["flags"].items():'),
    "graph_loops_without_while": ("the loops' command types leave WHILE out",
                                  "DYNAMIC_SLICE_FUSION,WHILE,CONDITIONAL", "DYNAMIC_SLICE_FUSION,CONDITIONAL"),
    "start_from_the_log": ("start_s counts from the log's opening, not from main's start",
                           'self.seg["start_s"] = time.time() - self.start\n',
                           'self.seg["start_s"] = time.time() - self.start - self.seg["startup_s"]\n'),
}

# name: (what breaks, old text in envs.py, new text): goal maps, success rules, and the
# speed-only changes to the physics that must leave what is simulated as it was
ENVS_MUTANTS = {
    "goal_map_not_the_slice": ("coordinate goal map reads the goal part, not the state",
                               "return obs[..., jnp.asarray(self.goal_indices)]",
                               "return obs[..., self.state_dim:]"),
    "goal_distance_squared": ("coordinate goal distance squared, not the norm",
                              "return jnp.linalg.norm(self.achieved_goal(obs) - obs[..., self.state_dim:], axis=-1)",
                              "return jnp.sum((self.achieved_goal(obs) - obs[..., self.state_dim:]) ** 2, axis=-1)"),
    "success_easy_threshold": ("success_easy by the strict threshold", '"success_easy": (dist < self.success_easy_thresh)',
                               '"success_easy": (dist < self.goal_reach_thresh)'),
    "healthy_range_never_ends": ("an unhealthy torso height never ends the episode", "return (z < lo) | (z > hi)",
                                 "return (z < lo) & (z > hi)"),
    "region_zero_goal_names_a_region": ("region goals: the zero vector names region 0",
                                        "jnp.sum(g**2, axis=-1) > 0.5, k, -1)", "jnp.sum(g**2, axis=-1) >= 0.0, k, -1)"),
    "region_none_succeeds": ("region goals: outside every region under the zero goal succeeds",
                             "return ((k_goal >= 0) & (k_achieved == k_goal))", "return ((k_achieved == k_goal))"),
    "region_map_reads_the_goal": ("region goals: the achieved goal is the commanded one",
                                  "return self.region_code(obs[..., jnp.asarray(self.goal_indices)])",
                                  "return obs[..., self.state_dim:]"),
    "region_disc_too_wide": ("ant_region: discs of radius 3, not 2", "axis=-1) < self.region_radius",
                             "axis=-1) < 1.5 * self.region_radius"),
    "region_distance_unclamped": ("ant_region: distance negative inside the disc",
                                  "return jnp.maximum(d - self.region_radius, 0.0)", "return d - self.region_radius"),
    "region_zero_goal_at_an_anchor": ("region goals: the zero goal's target at region 0's anchor, not nowhere",
                                      "jnp.where(k >= 0, jnp.asarray(self.anchors)[jnp.maximum(k, 0)], jnp.asarray(self.nowhere))",
                                      "jnp.asarray(self.anchors)[jnp.maximum(k, 0)]"),
    "region_of_farthest_code": ("region goals: a goal names its farthest code", "k = jnp.argmax(g @ jnp.asarray(self.codes).T, axis=-1)",
                                "k = jnp.argmin(g @ jnp.asarray(self.codes).T, axis=-1)"),
    "room_cells_floored": ("ant_u_maze_room: a point's cell by floor, not round", "jnp.floor(xy / self.rooms.scale + 0.5)",
                           "jnp.floor(xy / self.rooms.scale)"),
    "room_distance_full_cell": ("ant_u_maze_room: the distance to a cell of half-side s, not s/2",
                                "- self.rooms.scale / 2, 0.0)", "- self.rooms.scale, 0.0)"),
    "room_anchor_last_cell": ("ant_u_maze_room: a room's target in its last cell, not its first",
                              "self.anchors = np.stack([self.cell_xy[np.argmax(self.cell_room == k)]",
                              "self.anchors = np.stack([self.cell_xy[len(self.cell_room) - 1 - np.argmax(self.cell_room[::-1] == k)]"),
    "point_region_target_kept": ("point_mass_region: with_goal leaves the target where it was",
                                 'return {**ps, "goal": xy}', "return ps"),
    "point_arena_fixed": ("point_mass_region: point_mass's arena (a square of side 3), not the task's (side 8)",
                          "-self.bound, self.bound)", "-1.5, 1.5)"),
    "point_region_start_wide": ("point_mass_region: starts drawn over [-2.5, 2.5]^2, some inside a disc",
                                "(2,), minval=-0.5, maxval=0.5)", "(2,), minval=-2.5, maxval=2.5)"),
    "broadphase_linear_reach": ("maze broadphase: walls per geom floor(2 rho / s) + 1, not its square",
                                "// self.scale) + 1) ** 2", "// self.scale) + 1)"),
    "broadphase_no_free_pairs": ("maze broadphase: the pairs between moving geoms not counted",
                                 "limit = max(limit, free + sum(", "limit = max(limit, sum("),
    "broadphase_numeric_last": ("maze broadphase: max_geom_pairs after brax's numerics (MJX reads another value)",
                                'root.find("custom").insert(0, ET.Element', 'root.find("custom").insert(99, ET.Element'),
    "reset_no_com_vel": ("MJX reset: body velocities not computed", "d = mjx.fwd_actuation(sys, mjx.com_vel(sys, d))",
                         "d = mjx.fwd_actuation(sys, d)"),
}
MUTANTS = {**{k: v + ("hcrl.py",) for k, v in HCRL_MUTANTS.items()},
           **{k: v + ("envs.py",) for k, v in ENVS_MUTANTS.items()}}


def run_one(name, old, new, out_dir, file="hcrl.py", tests=FAST):
    """The tests `tests` on a scratch copy with `old` replaced by `new` in `file` (old == new:
    unmutated)."""
    src = open(os.path.join(HERE, file)).read()
    if src.count(old) != 1:
        return "not applied", f"{src.count(old)} matches", 0.0
    work = os.path.join(out_dir, name)
    os.makedirs(work)
    for f in ("hcrl.py", "envs.py", "test_hcrl.py", "pytest.ini"):
        shutil.copy(os.path.join(HERE, f), work)
    open(os.path.join(work, file), "w").write(src.replace(old, new))
    # the tests of benchmarks/ scripts import them; the compile cache is shared between copies
    for d in ("benchmarks", ".jax_cache"):
        os.symlink(os.path.join(HERE, d), os.path.join(work, d))
    t0 = time.time()
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:randomly", "-k", tests],
                       cwd=work, capture_output=True, text=True)
    failed = re.findall(r"^FAILED (\S+)", r.stdout, re.M) or re.findall(r"^ERROR (\S+)", r.stdout, re.M)
    verdict = {0: "SURVIVED", 5: "no tests ran"}.get(r.returncode, "caught")
    return verdict, (failed[0].split("::")[-1] if failed else r.stdout.strip().splitlines()[-1]), time.time() - t0


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--only", nargs="*")
    p.add_argument("--file", choices=("hcrl.py", "envs.py"), help="only the mutants of this file")
    p.add_argument("-k", dest="tests", default=FAST, help="the tests run on each copy (default: FAST)")
    p.add_argument("--out")
    a = p.parse_args()
    chosen = {n: m for n, m in MUTANTS.items() if (not a.only or n in a.only) and (not a.file or m[3] == a.file)}
    if a.only and set(a.only) - set(MUTANTS):
        sys.exit(f"--only: no mutant named {', '.join(sorted(set(a.only) - set(MUTANTS)))}")
    os.makedirs(os.path.join(HERE, ".jax_cache"), exist_ok=True)
    lines = ["| mutant | what breaks | verdict | first failing test | s |", "|---|---|---|---|---:|"]
    with tempfile.TemporaryDirectory() as out_dir:
        # a mutant counts as caught only if the same tests pass on the same scratch copy unmutated
        anchor = next(iter(HCRL_MUTANTS.values()))[1]
        verdict, test, dt = run_one("unmutated", anchor, anchor, out_dir, tests=a.tests)
        if verdict != "SURVIVED":
            sys.exit(f"the fast tests fail on an unmutated copy ({test}, {dt:.0f} s): fix that first")
        print(f"unmutated copy: the fast tests pass ({test}, {dt:.0f} s)", flush=True)
        for name, (what, old, new, file) in chosen.items():
            verdict, test, dt = run_one(name, old, new, out_dir, file, a.tests)
            lines.append(f"| `{name}` | {file}: {what} | {verdict} | `{test}` | {dt:.0f} |")
            print(lines[-1], flush=True)
    if a.out:
        open(a.out, "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return int(any(bad in ln for ln in lines for bad in ("SURVIVED", "not applied", "no tests ran")))


if __name__ == "__main__":
    sys.exit(main())
