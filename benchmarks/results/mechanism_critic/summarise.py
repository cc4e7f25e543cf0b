"""Table of the critic check and the plan-then-policy gain of the runs in ``runs/``.

    python benchmarks/results/mechanism_critic/summarise.py [RUNS_DIR ...]

For each arm (seeds that have it): the eval return at each eval point, SAC's critic
``Q(s, pi(s))`` minus the policy's soft Monte-Carlo return from 16 fixed real states at each
eval point (``evals[i]["critic"]``), and for planner arms each round's true 5-step gain and
plan-then-policy gain (5 planned steps + 50 policy steps against 55 policy steps). Means over
seeds; the demorl - mbpo critic gap is paired by seed.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def load(dirs: list[Path]) -> dict:
    runs = defaultdict(dict)
    for d in dirs:
        for f in sorted(d.glob("*.json")):
            r = json.loads(f.read_text())
            if "critic" in r["evals"][0]:
                runs[r["arm"]][r["seed"]] = r
    return runs


def row(values) -> str:
    return " | ".join(f"{v:+.1f}" if np.isfinite(v) else "" for v in values)


def main() -> None:
    here = Path(__file__).resolve().parent
    dirs = [Path(a) for a in sys.argv[1:]] or [
        here / "runs",
        here.parent / "mechanism_fair" / "runs",
    ]
    runs = load(dirs)
    points = [e["updates"] for e in next(iter(next(iter(runs.values())).values()))["evals"]]
    print("| arm | seeds | figure | " + " | ".join(f"{p:,}" for p in points) + " |")
    print("|---|---|---|" + "---|" * len(points))
    for arm, by_seed in sorted(runs.items()):
        seeds = sorted(by_seed)
        evals = np.array([[e["mean"] for e in by_seed[s]["evals"]] for s in seeds])
        over = np.array(
            [[e["critic"]["overestimation"] for e in by_seed[s]["evals"]] for s in seeds]
        )
        label = f"| {arm} | {','.join(map(str, seeds))} |"
        print(f"{label} return | {row(evals.mean(0))} |")
        print(f"{label} Q - soft MC return | {row(over.mean(0))} |")
        rounds = [by_seed[s]["rounds"] for s in seeds]
        if rounds[0] and "true_tail_gain" in rounds[0][0]:
            for key, name in (
                ("true_gain", "true 5-step gain"),
                ("true_tail_gain", "plan-then-policy gain"),
            ):
                values = np.array([[r[key] for r in rs] for rs in rounds]).mean(0)
                print(f"{label} {name} by round | {row(values)} |")
    if "demorl" in runs and "mbpo" in runs:
        seeds = sorted(set(runs["demorl"]) & set(runs["mbpo"]))
        gap = [
            runs["demorl"][s]["evals"][-1]["critic"]["overestimation"]
            - runs["mbpo"][s]["evals"][-1]["critic"]["overestimation"]
            for s in seeds
        ]
        print(
            f"\ndemorl - mbpo, Q - soft MC return at the last eval point, seeds {seeds}: "
            f"{', '.join(f'{g:+.1f}' for g in gap)} (mean {np.mean(gap):+.1f})"
        )


if __name__ == "__main__":
    main()
