"""The 2026-12-18 demo runs (50-episode evaluations): the table, M - A and the curves.

    python benchmarks/results/demo_cpu/eval50/report.py [RUN_ROOT]

Reads ``RUN_ROOT/demo50_{A,M}_s{S}/eval.csv`` (default ``/work/diag``), copies each to
``{A,M}_seed{S}.csv`` beside this file, prints the markdown table and the paired bootstrap
of ``M - A`` (``benchmarks/stats.py``: 10,000 resamples, seed 0) of the final evaluation and of
the mean of the evaluations at 800, 1,000 and 1,200 steps, and draws ``learning_curves.png``.
Works on the copies alone when ``RUN_ROOT`` is gone.
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))  # benchmarks/
from stats import paired_bootstrap  # noqa: E402

ARMS, SEEDS, PLATEAU = ("A", "M"), range(7), (800, 1000, 1200)


def read(arm: str, seed: int, root: Path) -> dict[int, float] | None:
    copy = HERE / f"{arm}_seed{seed}.csv"
    run = root / f"demo50_{arm}_s{seed}" / "eval.csv"
    if run.exists():
        shutil.copyfile(run, copy)
    if not copy.exists():
        return None
    with copy.open() as f:
        return {int(r["env_steps"]): float(r["eval_return"]) for r in csv.DictReader(f)}


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("/work/diag")
    runs = {(a, s): read(a, s, root) for a in ARMS for s in SEEDS}
    done = {k: v for k, v in runs.items() if v and 1200 in v}
    print("| seed | " + " | ".join(f"{a} final | {a} mean 800-1200" for a in ARMS) + " |")
    print("|---|" + "---|---|" * len(ARMS))
    for s in SEEDS:
        cells = []
        for a in ARMS:
            r = done.get((a, s))
            cells += (
                [f"{r[1200]:.1f}", f"{sum(r[x] for x in PLATEAU) / 3:.1f}"] if r else ["-", "-"]
            )
        print(f"| {s} | " + " | ".join(cells) + " |")
    for a in ARMS:
        finals = [done[(a, s)][1200] for s in SEEDS if (a, s) in done]
        passed = sum(f >= -200 for f in finals)
        print(f"{a}: {passed} of {len(finals)} finals >= -200: {[round(f, 1) for f in finals]}")
    paired = [s for s in SEEDS if ("A", s) in done and ("M", s) in done]
    for label, f in (
        ("final", lambda r: r[1200]),
        ("mean 800-1200", lambda r: sum(r[x] for x in PLATEAU) / 3),
    ):
        d = [f(done[("M", s)]) - f(done[("A", s)]) for s in paired]
        b = paired_bootstrap(d)
        print(
            f"M - A, {label}: {b['mean']:+.1f} [{b['low']:+.1f}, {b['high']:+.1f}] "
            f"(seeds {paired}; per seed {[round(x, 1) for x in d]})"
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, a in zip(axes, ARMS):
        for s in SEEDS:
            r = done.get((a, s))
            if r:
                xs = sorted(r)
                ax.plot(xs, [r[x] for x in xs], marker="o", ms=3, label=f"seed {s}")
        ax.axhline(-200, color="k", lw=0.5, ls=":")
        ax.set_title(
            {"A": "A: scale=demo (whole plans in D_MPC)", "M": "M: mixed first step"}[a],
            fontsize=9,
        )
        ax.set_xlabel("env steps")
    axes[0].set_ylabel("eval return (50 episodes)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "learning_curves.png", dpi=110)


if __name__ == "__main__":
    main()
