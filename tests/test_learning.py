"""Learning, not just running: the recipe's return must rise (slow; `make test-slow`)."""

from __future__ import annotations

import statistics

import pytest
from test_recipe import run_recipe

pytestmark = pytest.mark.slow


def eval_curve(run_dir):
    rows = (run_dir / "eval.csv").read_text().splitlines()[1:]
    return [(int(a), float(b)) for a, b in (r.split(",") for r in rows)]


def steps_to_reach(curve, threshold):
    return next((s for s, r in curve if r >= threshold), None)


@pytest.mark.parametrize(
    ("task", "budget", "threshold"),
    [("pendulum", 2000, -200.0), ("inverted_pendulum", 3000, 1000.0)],
)
def test_demorl_reaches_threshold_within_budget(tmp_path, task, budget, threshold):
    best = []
    for seed in range(3):
        run_dir = tmp_path / f"seed{seed}"
        run_recipe(
            f"task={task}",
            "preset=demorl",
            f"seed={seed}",
            f"task.total_steps={budget}",
            f"run_dir={run_dir}",
            timeout=3600,
        )
        curve = eval_curve(run_dir)
        best.append(max(r for _, r in curve))
        print(task, seed, "steps to", threshold, ":", steps_to_reach(curve, threshold), curve)
    assert statistics.median(best) >= threshold
