"""What XLA's CPU fusion emitters cost a CPU run (BENCHMARKS.md §16): each config of CONFIGS
trained by hcrl.py twice, one process at a time, with hcrl.cpu_compiler_options() (the older
emitters, hcrl.py's choice on a CPU where XLA still has them) and with XLA's default (no options),
one JSON line per run: compile, prefill (its compile included), steady env steps/s, wall time.

    python benchmarks/cpu_emitters.py --out benchmarks/results/cpu_emitters.jsonl
    python benchmarks/cpu_emitters.py --configs ant_2seeds --limit 900
"""
import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from reproduce import SHORT  # noqa: E402: the short table's sizes

TINY = [*SHORT, "--seed", "1"]
CONFIGS = {
    "point_mass_1seed": ["--env", "point_mass", *TINY],
    "ant_2seeds": ["--env", "ant", *TINY, "--num-seeds", "2"],
    "pusher_easy_2seeds": ["--env", "pusher_easy", *TINY, "--num-seeds", "2"],
    "arm_push_easy_1seed": ["--env", "arm_push_easy", *TINY],
    "arm_push_easy_2seeds": ["--env", "arm_push_easy", *TINY, "--num-seeds", "2"],
}
# hcrl.main with XLA's default emitters: the same script without its CPU options
DEFAULT = ("import sys, hcrl; hcrl.cpu_compiler_options = lambda: None; "
           "sys.exit(hcrl.exit_code(hcrl.main(hcrl.parse_args(sys.argv[1:]))))")


def one(name, emitters, limit):
    with tempfile.TemporaryDirectory() as logdir:
        head = [sys.executable, "-c", DEFAULT] if emitters == "default" else [sys.executable, "hcrl.py"]
        t0 = time.time()
        try:
            proc = subprocess.run([*head, *CONFIGS[name], "--logdir", logdir], cwd=ROOT, capture_output=True,
                                  text=True, timeout=limit)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            code = "timeout"
        row = {"config": name, "emitters": emitters, "exit": code, "process_s": round(time.time() - t0, 1)}
        found = glob.glob(os.path.join(logdir, "*", "summary.json"))
        if found:
            s = json.load(open(found[0]))
            row.update({k: round(s[k], 1) for k in ("compile_s", "prefill_s", "train_s", "wall_s", "steady_sps")},
                       jax=s["versions"]["jax"], device=s["versions"]["device"])
        return row


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {', '.join(CONFIGS)}")
    p.add_argument("--emitters", default="older,default", help="older (hcrl.py's CPU options), default (XLA's)")
    p.add_argument("--limit", type=float, default=1800, help="seconds a run may take before it is stopped")
    p.add_argument("--out", default="cpu_emitters.jsonl")
    a = p.parse_args()
    for name in a.configs.split(","):
        if name not in CONFIGS:
            p.error(f"--configs: unknown {name!r}; choose from {', '.join(CONFIGS)}")
        for emitters in a.emitters.split(","):
            if emitters not in ("older", "default"):
                p.error(f"--emitters: unknown {emitters!r}; choose from older, default")
            row = one(name, emitters, a.limit)
            print(json.dumps(row), flush=True)
            with open(a.out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
