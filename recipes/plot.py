"""Draw the eval curves of several runs on one figure.

    python recipes/plot.py outputs/pendulum/demorl/seed0 outputs/pendulum/sac/seed0 -o cmp.png

Each argument is a run directory (with ``eval.csv``) or a directory searched
recursively for them; runs are labelled by their path relative to the
common parent.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from run_files import read_eval_csv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("-o", "--output", type=Path, default=Path("learning_curves.png"))
    parser.add_argument("--title", default="eval return")
    args = parser.parse_args()
    files = []
    for run in args.runs:
        if (run / "eval.csv").exists():
            files.append(run / "eval.csv")
        else:
            files.extend(sorted(run.rglob("eval.csv")))
    if not files:
        raise SystemExit(f"no eval.csv under {', '.join(map(str, args.runs))}")
    common = Path(os.path.commonpath([f.parent for f in files])) if len(files) > 1 else None

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for f in files:
        steps, returns = read_eval_csv(f)
        label = str(f.parent.relative_to(common)) if common else str(f.parent)
        ax.plot(steps, returns, marker=".", label=label or f.parent.name)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return (deterministic)")
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output} ({len(files)} runs)")


if __name__ == "__main__":
    main()
