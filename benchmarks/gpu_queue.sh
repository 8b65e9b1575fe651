#!/bin/bash
# The queue of device calls for the open issues, one or more stages per call (STAGE="a b").
# Every run writes under $OUT/runs and its progress.csv / summary.json are copied flat into $OUT
# as soon as it ends (or is cut by its limit), so a lost machine loses one run, not the call.
#   STAGE=headline  the README's command, `python hcrl.py --env ant --energy norm`, with 3 seeds
#                   (the paper config: 256 envs, 10M env steps, brax spring under --backend auto)
#   STAGE=crl       the same with --algo crl (the one-stage baseline beside it)
#   STAGE=chunked   one seed of the README's command run in chunks (--stop-after-seconds CHUNK, then
#                   --resume until it exits with something other than 75, "paused"), then the same
#                   seed unsplit: chunked_* and unsplit_* {progress.csv,summary.json}, chunked.log.
#                   Both at --total-env-steps 4000000, since a 10M-step run (about 5 min on an H100)
#                   does not fit twice in one call; the stage keeps within 580 s (CHUNK default 100;
#                   STEPS and EVALS set --total-env-steps and --num-evals of both runs)
#   STAGE=overhead  what watching and saving cost: one seed of the README's command at STEPS (default
#                   1000000) three times, as is (a progress line every training step, a checkpoint
#                   at every evaluation), with --progress-every 0, and with --checkpoint-every 0:
#                   overhead_{default,noprogress,nockpt}_{progress.csv,summary.json}
#   STAGE=spread    is the early-curve gap between runs of one config a code change or a fresh draw?
#                   The README's command with 5 seeds to the 2.24M evaluation (4 epochs of the 10M
#                   plan's length), alternating this tree and an older one (TREE, default .trees/0f5178a:
#                   make it with `mkdir -p .trees/0f5178a && git archive 0f5178a hcrl.py envs.py | tar -x
#                   -C .trees/0f5178a`, and carry .trees), REPS times each (default 2): spread.tar.gz
#   STAGE=update_bound  #21: what bounds an update of this tree on ant at the paper config: µs,
#                   kernels, profiled busy time and compile time per part (throughput.py --breakdown
#                   --trace), in this order, as far as UB_SECONDS (570) go: hcrl and crl (spring, one
#                   seed); hcrl with --energy-matmul; hcrl and crl with the command buffers' kernels
#                   scheduled concurrently (XLA's default, LHS, runs them one after another; each
#                   such row also times the default in its process and compares the outputs bit for
#                   bit: BENCHMARKS §22); hcrl at 5 seeds, without and with that; hcrl and crl with
#                   loops in the graphs too (hcrl then with FP32 and bf16 networks, --matmul-precision,
#                   today's default being TF32, §29b; crl), hcrl so at 5 seeds
#                   (§26), then at 5 seeds with bf16 products; hcrl at 5 seeds with --energy-matmul
#                   (concurrent, loops: today's spring defaults); hcrl on MJX; crl at 5 seeds; crl with
#                   --energy-matmul; hcrl on MJX without XLA's GEMM autotuning; the env-only ceilings on
#                   this card: update_bound_{s1,s1_matmul,concurrent,concurrent_crl,s5,s5_concurrent,
#                   loops_concurrent,float32,bf16,loops_concurrent_crl,s5_loops,s5_bf16,
#                   s5_matmul,mjx,s5_crl,s1_matmul_crl,mjx_noat,ceiling_*}.json;
#                   UB_SKIP: names not to run (s1 and s1_matmul ran on an H200, concurrent on an H100,
#                   BENCHMARKS §22; the
#                   `concurrent` row times the default HCRL update in its own process, so on either
#                   card UB_SKIP="s1 s1_matmul" still leaves a same-machine baseline; each name takes
#                   100-170 s, more at 5 seeds)
#   STAGE=env_profile  #18: where a pusher and an arm env step's time goes on the GPU, per lever
#                   (default, command buffers for loops, their kernels scheduled concurrently, pruned
#                   contacts, MJX solver limits; BENCHMARKS
#                   §14d; and the speed of §14e's other substep splits): env_profile_gpu.jsonl;
#                   BUDGET (default 540) seconds, what is left then skipped; VARIANTS picks some of
#                   them (env_profile.py's --variants, TASK@VARIANT for one task). hcrl.py's programs
#                   get its `concurrent` variant by default on MJX, `cmdbuf_concurrent` on spring and
#                   positional, `default` (XLA's) on generalized since §14k (the options' auto). Ran 2026-12-24 (§14d): the
#                   readings of all 22 workers came back, the timing of one; env_time times them
#   STAGE=env_time  #18: the env-only speed alone (env_profile.py --time-only: no probe, no HLO
#                   readings, one compile a variant) of pusher_easy, pusher_hard (generalized and
#                   MJX), arm_push_easy and arm_push_hard, under XLA's defaults and hcrl.py's options
#                   and at the solver bounds §14d/§14h keep (the push arms at JaxGCRL's 12 beside
#                   today's 6, §14j): env_time_gpu.jsonl (BUDGET, default 450)
#   STAGE=manip_train  #18: hcrl's training step at the paper config (throughput.py --breakdown)
#                   on the four tasks under hcrl.py's options, and on the easy ones under XLA's
#                   defaults too (§14d: generalized's env step is slower under both options):
#                   manip_train_{pusher_easy,pusher_easy_xla,arm_push_easy,arm_push_easy_xla,
#                   pusher_hard,arm_push_hard,reacher,reacher_xla}.json (UB_SECONDS, default 540;
#                   UB_ONLY picks; those eight ran on 2026-12-25, BENCHMARKS §14k), then five seeds at
#                   once: manip_train_{reacher_s5,pusher_easy_xla_s5,arm_push_easy_s5}.json (the first
#                   two ran, §14k), then cheetah at one seed and five: manip_train_{cheetah,cheetah_s5}.json
#                   (cheetah_s5 ran, §14k)
#   STAGE=td_train  #16's TD baselines: SAC's and TD3's training steps on ant (spring) at the paper
#                   config under hcrl.py's options there, one seed and five (throughput.py
#                   --breakdown; HER samples differently, not more): td_train_{sac,sac_s5,td3,td3_s5}.json
#                   (UB_SECONDS, default 540; UB_ONLY picks). Ran 2026-12-25 (BENCHMARKS §30): their
#                   16 rows on the ant tasks are sized from these (reproduce.py's ANT_STEPS_S)
#   STAGE=env_profile_cheetah  §14f: the cheetah's env step on the GPU with its line search of 8
#                   (the default) against JaxGCRL's 50 and with command buffers for loops, the
#                   probe under full-force strokes: env_profile_cheetah_gpu.jsonl (BUDGET, default 300)
#   STAGE=reset_program  §19: the compile time and size of an MJX reset, an auto-resetting env step
#                   and the training epoch (hcrl, crl) on ant and arm_push_easy, brax's init against
#                   envs.mjx_reset_state, and the time of an env step with and without every env
#                   resetting: reset_program_gpu.jsonl (about 5 min)
#   STAGE=maze_broadphase  §20: a maze's env-only ceiling (256, 1024 envs), contacts and compile
#                   time with MJX's broadphase at Maze.pair_limit (the default) and with every wall
#                   pair (JaxGCRL's model), and the two rollouts' drift beside the physics' own:
#                   maze_broadphase_gpu.jsonl (TASKS, default ant_u_maze,ant_big_maze,simple_u_maze;
#                   SIZES, default "256 1024"; DRIFT steps, default 100, 0 for none; about 6 min)
#   STAGE=reproduce the next seed groups of the paper's rows that are not done (benchmarks/reproduce.py
#                   run): each group is one `hcrl.py ROW_FLAGS --seed S --num-seeds K` sized to fit one
#                   call (ant__hcrl: seeds 1-3, then 4-5; `reproduce.py list` shows every row's groups),
#                   started only where its estimate fits what is left of BUDGET seconds (default 560),
#                   one ROW__seeds_S-E.tar.gz per group in $OUT, which `python benchmarks/reproduce.py
#                   ingest FETCHED_DIR` brings into the repo. ROWS picks rows (globs over row ids or
#                   figures), GPUS how many groups at once (default 0: one per GPU), GROUP_SIZE the seeds
#                   per group of every row (default: each row's estimate), REPRO_ARGS more flags of `run`
#                   (--calls N when N - 1 calls will follow this one at once on the same warm machine:
#                   groups sized for N calls, cheaper per seed; --no-new-rows for the last call on a
#                   machine, --multi-call for the rows whose one seed takes more than a call, --dry-run)
#                   A session's 1800 s hold three such calls (BUDGET=545, ~570 s each with the start):
#                   chained at once on the warm machine, pass --calls 3, then --calls 2, then --calls 1,
#                   so that groups span calls (HCRL's 5 seeds on ant_u_maze: one 850 s group against
#                   2+2+1 at 1391 s); the last, at --calls 1, starts only what ends within it
#                   (or two, --calls 2 then --calls 1, and the session's last ~550 s for a stage that
#                   can close an issue: STAGE=update_bound UB_SECONDS=<what is left less 40>).
#                   Next (the queue; figs 5-8 are done, and 2026-12-25's thirteenth session ran fig 9's
#                   cheetah__crl, 5 seeds in one group over two calls on one H200, 823 s of run against
#                   825 s by the estimate since corrected for CRL's step): fig 9's last row.
#                   ROWS=cheetah__hcrl STAGE=reproduce BUDGET=545 with REPRO_ARGS="--calls 2", then
#                   "--calls 1" (five seeds in one group, 906 s with its restart by HCRL's own timed step,
#                   cheetah_s5, §14k). Start it only where ~1,000 s of device time is left once the
#                   machine came: its checkpoint does not cross machines. Then
#                   cheetah's one-seed step, UB_ONLY="cheetah" STAGE=manip_train UB_SECONDS=300, and
#                   arm_push_easy_s5 (its 320 s did not fit the first call's end), with a call's spare time.
#                   A group starts only where its estimate fits BUDGET; a call's own timeout may be
#                   shorter than BUDGET where the group is known to take less (ant__td3_her: BUDGET=420
#                   under a 335 s timeout, 222 s). Machines were taken back 360-450 s into a call on
#                   2026-12-24, twice, so calls stay under about 450 s where they can
#   STAGE=side_by_side  #21's "done when": 1M-step runs of the paper config on ant, JaxGCRL 0.2.8's
#                   CRL (../shared/anchors/jaxgcrl, set up as its README says in .anchor; carry .anchor)
#                   beside ours from UTREE (default: this tree; a `git archive` of another commit in
#                   .trees/NAME with its COMMIT file, carried), one run per item of SBS (default
#                   below): anchor:BACKEND, or ALGO:BACKEND[:bf16][:noat][:lhs][:noloops][:loops][:det][:sN] (N seeds;
#                   noat: XLA's GEMM autotuning off, for compile time; lhs: --concurrent-kernels off; noloops: --graph-loops off;
#                   loops: --graph-loops on, where auto leaves them off (MJX);
#                   det: XLA's deterministic GPU ops, so that two runs of one seed agree to the bit);
#                   every run's files in sbs.tar, re-made after each run (a cut call keeps what ran)
# LIMIT (seconds per run, default 560) bounds each run inside the call's 600 s.
set -u
OUT=${OUT:-out}; mkdir -p "$OUT/runs"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader
run() {  # run NAME ARGS...: one training run, its files copied to $OUT/NAME_{progress.csv,summary.json}
  local name=$1; shift
  echo "RUN $name $(date +%T): python3 ${HCRL:-hcrl.py} $*"
  timeout ${LIMIT:-560} python3 "${HCRL:-hcrl.py}" --logdir "$OUT/runs/$name" "$@" 2>&1 | tee "$OUT/${name}.log" | grep -v "^$"
  local dir; dir=$(ls -d "$OUT/runs/$name"/*/ 2>/dev/null | head -1)
  [ -n "$dir" ] && cp "$dir/progress.csv" "$OUT/${name}_progress.csv" 2>/dev/null
  [ -n "$dir" ] && cp "$dir/summary.json" "$OUT/${name}_summary.json" 2>/dev/null
  rm -rf "$OUT/runs/$name"
}
chunked() {  # chunked NAME SECONDS ARGS...: a run in chunks of SECONDS (0: one piece, no log kept)
  local name=$1 secs=$2; shift 2
  local log=$OUT/${name}.log; [ "$secs" = 0 ] && log=/dev/null
  local left=$((580 - SECONDS + STAGE_START)) stop=""; [ "$secs" = 0 ] || stop="--stop-after-seconds $secs"
  [ $left -gt 30 ] || { echo "$name: skipped, ${left}s left"; return; }
  echo "RUN $name $(date +%T): python3 hcrl.py $* $stop (${left}s left)"
  timeout $left python3 hcrl.py --logdir "$OUT/runs/$name" "$@" $stop 2>&1 | tee "$log" | grep -v "^  epoch"
  local code=${PIPESTATUS[0]} chunks=1 dir; dir=$(ls -d "$OUT/runs/$name"/*/ 2>/dev/null | head -1)
  while [ "$code" = 75 ] && [ $chunks -lt 8 ]; do  # 75: paused, a checkpoint to go on from
    chunks=$((chunks + 1)); left=$((580 - SECONDS + STAGE_START))
    [ $left -gt 30 ] || break
    echo "CHUNK $chunks $(date +%T): python3 hcrl.py --resume $dir $stop (${left}s left)"
    timeout $left python3 hcrl.py --resume "$dir" $stop 2>&1 | tee -a "$log" | grep -v "^  epoch"
    code=${PIPESTATUS[0]}
  done
  echo "$name: $chunks process(es), exit code $code"
  [ -n "$dir" ] && cp "$dir/progress.csv" "$OUT/${name}_progress.csv" 2>/dev/null
  [ -n "$dir" ] && cp "$dir/summary.json" "$OUT/${name}_summary.json" 2>/dev/null
  rm -rf "$OUT/runs/$name"
}
speeds() {  # speeds NAME SUMMARY_JSON: one line of a run's speed and compile figures (ours or JaxGCRL's)
  python3 -c "import json, sys; d = json.load(open(sys.argv[2])); print('SBS', sys.argv[1], {k: v for k, v in d.items()
    if k.endswith(('sps', '_s')) or 'sps_' in k or 'compile' in k})" "$1" "$2" 2>/dev/null
}
tp() {  # tp NAME ARGS...: one throughput.py --breakdown row of the stage ($stage_NAME.json), on
  # TP_ENV (default ant), while the stage's $ub seconds from STAGE_START last; UB_ONLY/UB_SKIP pick rows
  local name=$1 left=$((ub - SECONDS + STAGE_START)); shift
  [ $left -gt 60 ] || { echo "$stage $name: skipped, ${left}s left"; return; }
  case " ${UB_SKIP:-} " in *" $name "*) echo "$stage $name: skipped (UB_SKIP)"; return ;; esac
  [ -z "${UB_ONLY:-}" ] || case " $UB_ONLY " in *" $name "*) ;; *) return ;; esac  # UB_ONLY: just these
  echo "${stage^^} $name $(date +%T) (${left}s left)"
  local cap=${UB_ROW_S:-200}
  timeout $((left < cap ? left : cap)) python3 benchmarks/throughput.py --env "${TP_ENV:-ant}" --skip-ceiling --breakdown \
    ${TP_TRACE---trace} --out "$OUT/${stage}_$name.json" "$@" 2>&1 | grep -E "^(breakdown|  traced|  with)|Error"; }
gpu_options() {  # cc, loops: the concurrent schedule and loops as graphs, as throughput.py's flags
  cc="--compiler-option xla_gpu_command_buffer_scheduling_mode=CONCURRENT"
  loops=$(python3 -c 'import hcrl; print(*(f"{k}={v}" for k, v in hcrl.GRAPH_LOOPS.items()))') || exit 2; }
for stage in ${STAGE:-headline}; do
case $stage in
headline) run headline_hcrl_ant_3seeds --env ant --energy norm --num-seeds 3 ;;
crl) run headline_crl_ant_3seeds --env ant --energy norm --num-seeds 3 --algo crl ;;
chunked) STAGE_START=$SECONDS
  chunked chunked "${CHUNK:-100}" --env ant --energy norm --seed 1 --total-env-steps ${STEPS:-4000000} --num-evals ${EVALS:-20}
  chunked unsplit 0 --env ant --energy norm --seed 1 --total-env-steps ${STEPS:-4000000} --num-evals ${EVALS:-20} ;;
overhead) for v in "default" "noprogress --progress-every 0" "nockpt --checkpoint-every 0"; do
    set -- $v; name=$1; shift
    run "overhead_$name" --env ant --energy norm --seed 1 --total-env-steps ${STEPS:-1000000} --num-evals 5 "$@"
  done ;;
spread) for rep in $(seq "${REPS:-2}"); do
    for tree in . "${TREE:-.trees/0f5178a}"; do
      [ -f "$tree/hcrl.py" ] || { echo "spread: no $tree/hcrl.py (see STAGE=spread above)"; exit 2; }
      tag=$([ "$tree" = . ] && echo this || basename "$tree")
      HCRL=$tree/hcrl.py run "spread_${tag}_$rep" --env ant --energy norm --seed 1 \
        --num-seeds 5 --total-env-steps 2237952 --num-evals 4
    done
  done
  tar czf "$OUT/spread.tar.gz" -C "$OUT" $(cd "$OUT" && ls -d spread_*) && rm -f "$OUT"/spread_* ;;
update_bound) STAGE_START=$SECONDS; ub=${UB_SECONDS:-570}
  tp s1 --algos hcrl crl
  tp s1_matmul --algos hcrl --set energy_matmul=True
  cc="--compiler-option xla_gpu_command_buffer_scheduling_mode=CONCURRENT"
  tp concurrent --algos hcrl $cc
  tp concurrent_crl --algos crl $cc
  tp s5 --algos hcrl --num-seeds 5
  tp s5_concurrent --algos hcrl --num-seeds 5 $cc
  # hcrl.GRAPH_LOOPS, XLA's default command types with WHILE and CONDITIONAL added (a per-program
  # option takes the whole list, not env_profile's "+WHILE" form): the scan of updates and the
  # collect's loops as graphs
  loops=$(python3 -c 'import hcrl; print(*(f"{k}={v}" for k, v in hcrl.GRAPH_LOOPS.items()))') || exit 2
  tp loops_concurrent --algos hcrl $cc $loops
  # the networks' matmul precisions (--matmul-precision) beside today's default (TF32) of the same
  # program, so right after it: rows run in this order whatever the order of UB_ONLY's names.
  # (§29b's float32 row set JAX_DEFAULT_MATMUL_PRECISION for the whole process, physics included)
  tp float32 --algos hcrl $cc $loops --set "matmul_precision='float32'"
  tp bf16 --algos hcrl $cc $loops --set "matmul_precision='bf16'"
  tp loops_concurrent_crl --algos crl $cc $loops  # CRL on spring is 5% short of 1.5x JaxGCRL's (§24)
  tp s5_loops --algos hcrl --num-seeds 5 $cc $loops
  # at five seeds the GPU is busy 95% and the GEMMs are over half of it (BENCHMARKS §29a, §29b)
  tp s5_bf16 --algos hcrl --num-seeds 5 $cc $loops --set "matmul_precision='bf16'"
  # under today's defaults on spring ($cc $loops): beside s5_loops, loops_concurrent in one call
  tp s5_matmul --algos hcrl --num-seeds 5 --set energy_matmul=True $cc $loops
  tp mjx --algos hcrl --backend mjx
  tp s5_crl --algos crl --num-seeds 5
  tp s1_matmul_crl --algos crl --set energy_matmul=True
  XLA_FLAGS=--xla_gpu_autotune_level=0 tp mjx_noat --algos hcrl --backend mjx
  for b in spring mjx; do [ $((ub - SECONDS + STAGE_START)) -gt 40 ] || break
    timeout 40 python3 benchmarks/throughput.py --env ant --backend $b --num-envs 256 \
    --out "$OUT/update_bound_ceiling_$b.json" 2>&1 | grep "env-only"; done ;;
env_profile) python3 benchmarks/env_profile.py pusher_easy arm_push_easy --backend auto,mjx --num-envs 256 \
    --repeats 3 --budget "${BUDGET:-540}" --out "$OUT/env_profile_gpu.jsonl" --variants \
    "${VARIANTS:-default,cmdbuf,cmdbuf_min1,concurrent,cmdbuf_concurrent,prune,pusher_easy@set:opt.ls_iterations=32,pusher_easy@set:opt.ls_iterations=8,arm_push_easy@set:opt.ls_iterations=6,arm_push_easy@substeps:10,pusher_easy@substeps:3}" \
    2>&1 | grep -v "^$" ;;
env_time) python3 benchmarks/env_profile.py pusher_easy pusher_hard arm_push_easy arm_push_hard --backend auto,mjx \
    --num-envs 256 --repeats 3 --time-only --budget "${BUDGET:-450}" --out "$OUT/env_time_gpu.jsonl" --variants \
    "${VARIANTS:-default,concurrent,cmdbuf_concurrent,pusher_hard@set:opt.ls_iterations=8,arm_push_easy@set:opt.ls_iterations=12,arm_push_hard@set:opt.ls_iterations=12}" \
    2>&1 | grep -v "^[{]" ;;
manip_train) STAGE_START=$SECONDS; ub=${UB_SECONDS:-540}; TP_TRACE=""; gpu_options
  # the concurrent schedule on each physics, with loops as graphs on generalized (hcrl.py's options
  # there until §14k), each row also timing its updates under XLA's defaults; the whole step under
  # XLA's defaults (hcrl.py's for the pushers since §14k) in the *_xla rows
  # An arm's env step is 55-90 ms (line search 6 or 12, §14j): 2 prefill unrolls, not 17 (the same programs, 85 s sooner), and
  # about 250 s a row (two compiles of its collect, 12 timed unrolls)
  arm="--prefill-unrolls 2"
  TP_ENV=pusher_easy tp pusher_easy --algos hcrl $cc $loops
  TP_ENV=pusher_easy tp pusher_easy_xla --algos hcrl
  UB_ROW_S=320 TP_ENV=arm_push_easy tp arm_push_easy --algos hcrl $cc $arm
  TP_ENV=pusher_hard tp pusher_hard --algos hcrl $cc $loops
  UB_ROW_S=320 TP_ENV=arm_push_hard tp arm_push_hard --algos hcrl $cc $arm
  UB_ROW_S=320 TP_ENV=arm_push_easy tp arm_push_easy_xla --algos hcrl $arm
  # reacher is generalized too, with a lighter env step: its balance went the other way (§14k), so
  # hcrl.py keeps both options on for it
  TP_ENV=reacher tp reacher --algos hcrl $cc $loops
  TP_ENV=reacher tp reacher_xla --algos hcrl
  # five seeds at once, as reproduce.py's groups train them, under hcrl.py's options for each task:
  # what a seed costs beyond the first on generalized and on an arm, whose groups are one seed
  # each (reproduce.py's CEILING_1024) while their steps are launch-bound (a group of 5 may cost
  # far less than 5 groups of 1)
  TP_ENV=reacher tp reacher_s5 --algos hcrl $cc $loops --num-seeds 5
  TP_ENV=pusher_easy tp pusher_easy_xla_s5 --algos hcrl --num-seeds 5
  UB_ROW_S=320 TP_ENV=arm_push_easy tp arm_push_easy_s5 --algos hcrl $cc $arm --num-seeds 5
  # cheetah (MJX, line search 8 since §14f) under hcrl.py's options there (the concurrent schedule),
  # one seed and five: its rows' group sizes rest on a ceiling from before §14f
  UB_ROW_S=260 TP_ENV=cheetah tp cheetah --algos hcrl $cc
  UB_ROW_S=260 TP_ENV=cheetah tp cheetah_s5 --algos hcrl $cc --num-seeds 5 ;;
td_train) STAGE_START=$SECONDS; ub=${UB_SECONDS:-540}; TP_TRACE=""; gpu_options
  for algo in sac td3; do
    tp $algo --algos $algo $cc $loops
    tp ${algo}_s5 --algos $algo $cc $loops --num-seeds 5
  done ;;
env_profile_cheetah) python3 benchmarks/env_profile.py cheetah --num-envs 256 --repeats 3 --budget "${BUDGET:-300}" \
    --actions bangbang --out "$OUT/env_profile_cheetah_gpu.jsonl" --variants "default,set:opt.ls_iterations=50,cmdbuf,concurrent" \
    2>&1 | grep -v "^$" ;;
side_by_side) ut=${UTREE:-.}; mkdir -p "$OUT/sbs"
  [ -f "$ut/hcrl.py" ] && [ -f .anchor/run_anchor.sh ] || { echo "side_by_side: no $ut/hcrl.py or .anchor"; exit 2; }
  # a tree's summaries name the checkout around it; its own commit, where written, goes beside them
  [ -f "$ut/COMMIT" ] && echo "tree $ut at $(cat "$ut/COMMIT")" | tee "$OUT/sbs/TREE_COMMIT"
  for item in ${SBS:-anchor:spring hcrl:spring crl:spring anchor:mjx hcrl:mjx crl:mjx hcrl:spring:s5}; do
    IFS=: read -r algo backend mods <<< "$item"; name=sbs_${item//:/_}
    n=1; while [ -e "$OUT/sbs/${name}.log" ] || [ -d "$OUT/sbs/$name" ]; do n=$((n + 1)); name=sbs_${item//:/_}_$n; done  # a rerun
    if [ "$algo" = anchor ]; then
      echo "RUN $name $(date +%T)"
      ( [ "$backend" = mjx ] && export BACKEND=mjx; [ -d /tmp/site/jaxgcrl ] && export SKIP_INSTALL=1; OUT=$OUT/sbs/$name NUM_EVALS=5 timeout ${LIMIT:-560} \
        bash .anchor/run_anchor.sh 1000000 ant 2>&1 | grep -E "^\[anchor\]|Error" | tail -8 )
      rm -rf "$OUT/sbs/$name/jaxgcrl_anchor/runs"
      speeds "$name" "$OUT/sbs/$name/jaxgcrl_anchor/summary.json"
    else
      flags=(--env ant --energy norm --algo "$algo" --backend "$backend" --seed 1 --total-env-steps 1000000 --num-evals 5)
      for m in ${mods//:/ }; do case $m in
        s*) flags+=(--num-seeds "${m#s}") ;; lhs) flags+=(--concurrent-kernels off) ;; noloops) flags+=(--graph-loops off) ;; loops) flags+=(--graph-loops on) ;;
        bf16) flags+=(--matmul-precision bf16) ;; noat) export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0" ;;
        det) export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_deterministic_ops=true" ;; *) echo "side_by_side: unknown $m"; exit 2 ;;
      esac; done
      HCRL=$ut/hcrl.py OUT=$OUT/sbs run "$name" "${flags[@]}" | grep -v "^  epoch"; unset XLA_FLAGS
      speeds "$name" "$OUT/sbs/${name}_summary.json"
    fi
    rm -rf "$OUT/sbs/runs"; tar cf "$OUT/sbs.tar" -C "$OUT" sbs
  done
  rm -rf "$OUT/sbs" ;;
reset_program) timeout ${LIMIT:-560} python3 benchmarks/reset_program.py --tasks ant,arm_push_easy --algos hcrl,crl \
    --parts reset,env_step,resetting_step,epoch --out "$OUT/reset_program_gpu.jsonl" 2>&1 | grep -v "^$" ;;
maze_broadphase) timeout ${LIMIT:-560} python3 benchmarks/maze_broadphase.py --tasks "${TASKS:-ant_u_maze,ant_big_maze,simple_u_maze}" \
    --num-envs ${SIZES:-256 1024} --drift-steps "${DRIFT:-100}" --out "$OUT/maze_broadphase_gpu.jsonl" 2>&1 | grep -v "^$" ;;
reproduce) python3 benchmarks/reproduce.py run --budget "${BUDGET:-560}" --work /tmp/repro --out "$OUT" \
  --gpus "${GPUS:-0}" ${ROWS:+--rows "$ROWS"} ${GROUP_SIZE:+--group-size "$GROUP_SIZE"} ${REPRO_ARGS:-} ;;
*) echo "unknown stage $stage"; exit 2 ;;
esac
done
rm -rf "$OUT/runs"
