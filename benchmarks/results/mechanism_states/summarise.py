"""Which part of the planned data SAC fails on: the table of README.md from the runs.

    PYTHONPATH=.:benchmarks python benchmarks/results/mechanism_states/summarise.py [--task hopper]

For every arm with runs in ``../mechanism_fair/runs`` (and ``../mechanism_critic/runs``, the
same design): the seeds, the mean eval return over the eval points after 0, its paired
difference to ``demorl`` and to ``mbpo`` on the seeds both have (bootstrap 95%,
``benchmarks/stats.py``), and the round figures of its imagined data (means over rounds and
seeds): mean stored reward, terminal share, ``state_shift`` (the stored states' standardised
mean difference from the round's real start states; only runs made after it was added log
it), the true 5-step gain and the plan-then-policy gain in MuJoCo.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
from stats import paired_bootstrap

HERE = Path(__file__).resolve().parent
RUN_DIRS = (HERE.parent / "mechanism_fair" / "runs", HERE.parent / "mechanism_critic" / "runs")
ROUND_FIGURES = (
    ("mean_reward", "stored reward", "{:.3f}"),
    ("terminal_share", "terminal share", "{:.2%}"),
    ("state_shift", "state shift", "{:.3f}"),
    ("true_gain", "true 5-step gain", "{:+.2f}"),
    ("true_tail_gain", "plan-then-policy gain", "{:+.1f}"),
)


def load(task: str) -> dict[str, dict[int, dict]]:
    """``{arm: {seed: run}}``; a seed found in both folders is the same run (the first kept)."""
    runs: dict[str, dict[int, dict]] = defaultdict(dict)
    for folder in RUN_DIRS:
        for path in sorted(folder.glob(f"{task}_*_seed*.json")):
            run = json.loads(path.read_text())
            runs[run["arm"]].setdefault(run["seed"], run)
    return runs


def score(run: dict) -> float:
    """Mean eval return over the eval points after 0."""
    return float(np.mean([e["mean"] for e in run["evals"][1:]]))


def difference(runs: dict, arm: str, base: str) -> str:
    seeds = sorted(set(runs[arm]) & set(runs.get(base, {})))
    if arm == base or len(seeds) < 2:
        return ""
    d = paired_bootstrap([score(runs[arm][s]) - score(runs[base][s]) for s in seeds])
    return f"{d['mean']:+.1f} [{d['low']:+.1f}, {d['high']:+.1f}] (n {d['n']})"


def round_figure(by_seed: dict, key: str, fmt: str) -> str:
    values = [r[key] for run in by_seed.values() for r in run["rounds"] if r.get(key) is not None]
    values = [v for v in values if np.isfinite(v)]
    return fmt.format(float(np.mean(values))) if values else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="hopper")
    args = parser.parse_args()
    runs = load(args.task)
    head = ["arm", "seeds", "eval (mean after 0)", "- demorl [95%]", "- mbpo [95%]"]
    head += [name for _, name, _ in ROUND_FIGURES]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for arm in sorted(runs, key=lambda a: -np.mean([score(r) for r in runs[a].values()])):
        by_seed = runs[arm]
        cells = [
            arm,
            ",".join(map(str, sorted(by_seed))),
            f"{np.mean([score(r) for r in by_seed.values()]):.1f}",
            difference(runs, arm, "demorl"),
            difference(runs, arm, "mbpo"),
        ]
        cells += [round_figure(by_seed, key, fmt) for key, _, fmt in ROUND_FIGURES]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
