"""Success rate against env steps from runs' progress.csv files: mean ± std over seeds as a
band, one line per run, one panel per evaluation (sampled actions, the headline, and the
deterministic tanh(mean)). Needs matplotlib (`pip install matplotlib`; not a training dependency).

    python benchmarks/plot_curves.py --title "ant, 3 seeds, H100" --out curve.png \
        HCRL=runs/a/progress.csv CRL=runs/b/progress.csv
"""

import argparse
import csv
from collections import defaultdict

import numpy as np


def curves(path: str, metric: str):
    """(env steps, mean over seeds, std over seeds) of one metric of one progress.csv."""
    by_step = defaultdict(list)
    for row in csv.DictReader(open(path)):
        by_step[int(row["env_steps"])].append(float(row[metric]))
    steps = np.array(sorted(by_step))
    values = [np.asarray(by_step[s]) for s in steps]
    return steps, np.array([v.mean() for v in values]), np.array([v.std() for v in values])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", help="LABEL=path/to/progress.csv")
    p.add_argument("--out", required=True)
    p.add_argument("--title", default="")
    a = p.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("sampled_success_rate", "sampled actions (the paper's evaluator)"),
              ("deterministic_success_rate", "deterministic tanh(mean)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), sharey=True)
    for ax, (metric, name) in zip(axes, panels):
        for run in a.runs:
            label, path = run.split("=", 1)
            steps, mean, std = curves(path, metric)
            ax.plot(steps / 1e6, mean, label=label)
            ax.fill_between(steps / 1e6, mean - std, mean + std, alpha=0.25)
        ax.set_title(name)
        ax.set_xlabel("env steps (millions)")
        ax.set_ylim(-0.02, 1.02)  # a line at 0 or 1 shows inside the frame
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (mean ± std over seeds)")
    axes[0].legend(loc="lower right")
    fig.suptitle(a.title)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)


if __name__ == "__main__":
    main()
