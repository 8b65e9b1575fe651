"""Every registered task trains through the command line: a tiny `python hcrl.py --env NAME` run
per task (each in its own process, as a user runs it), with the task's own defaults for energy
and episode length except where the tiny size needs a shorter one. Writes a JSON table.

    python benchmarks/every_task.py --jobs 2 --out every_task.json   # CPU, tiny sizes: 2-3 min a task (an arm ~14 before BENCHMARKS §16)
    python benchmarks/every_task.py --tasks ant,arm_push_easy --num-envs 256 --total-env-steps 200000
"""
import argparse
import concurrent.futures
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import envs  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--tasks", default="all", help="comma-separated names, or 'all'")
p.add_argument("--num-envs", type=int, default=4)
p.add_argument("--total-env-steps", type=int, default=400)
p.add_argument("--episode-length", type=int, default=20)
p.add_argument("--algo", default="hcrl")
p.add_argument("--jobs", type=int, default=1, help="tasks run at once (each compile uses about one core)")
p.add_argument("--out", default="every_task.json")
a = p.parse_args()
names = sorted(envs.REGISTRY) if a.tasks == "all" else a.tasks.split(",")
tiny = a.num_envs <= 16


def run(name):
    with tempfile.TemporaryDirectory() as logdir:
        cmd = [sys.executable, os.path.join(ROOT, "hcrl.py"), "--env", name, "--algo", a.algo,
               "--num-envs", str(a.num_envs), "--num-eval-envs", str(a.num_envs),
               "--total-env-steps", str(a.total_env_steps), "--num-evals", "2", "--logdir", logdir]
        if tiny:  # sizes a 2-core CPU runs in minutes
            cmd += ["--episode-length", str(a.episode_length), "--batch-size", "19", "--unroll-length", "5",
                    "--min-replay-size", "20", "--max-replay-size", "60", "--hidden-dim", "16"]
        t0 = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        row = {"task": name, "rc": proc.returncode, "wall_s": round(time.time() - t0, 1), "cmd": " ".join(cmd[1:])}
        summaries = [os.path.join(d, "summary.json") for d, _, fs in os.walk(logdir) if "summary.json" in fs]
        if summaries:
            s = json.load(open(summaries[0]))
            row.update(status=s["status"], env_steps=s.get("env_steps"),
                       success=s.get("final", {}).get("sampled_success_rate", {}).get("mean"))
        if proc.returncode:
            row["stderr_tail"] = proc.stderr[-2000:]
    print(json.dumps({k: v for k, v in row.items() if k != "cmd"}), flush=True)
    with lock:  # the table so far survives an interrupted sweep
        done.append(row)
        with open(a.out, "w") as f:
            json.dump(done, f, indent=1)
    return row


lock, done = threading.Lock(), []
with concurrent.futures.ThreadPoolExecutor(a.jobs) as pool:
    rows = list(pool.map(run, names))
ok = [r for r in rows if r["rc"] == 0 and r.get("status") == "done"]
print(f"{len(ok)} of {len(rows)} tasks trained and evaluated through the CLI")
sys.exit(0 if len(ok) == len(rows) else 1)
