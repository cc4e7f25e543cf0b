"""The learning-sweep driver (Hydra multirun + report) and the policy renderer, end to end."""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import learning  # noqa: E402

ENV = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=timeout
    )
    assert proc.returncode == 0, f"{args} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


def rows(task, variant, seed, curve):
    return [
        {"task": task, "variant": variant, "seed": seed, "env_steps": s, "return": r}
        for s, r in curve
    ]


def test_steps_to_threshold_and_ratios():
    data = (
        rows("t", "demorl", 0, [(250, -5), (500, 40), (750, 90), (1000, 95)])
        + rows("t", "demorl", 1, [(250, -5), (500, 10), (750, 60), (1000, 80)])
        + rows("t", "mbpo", 0, [(250, -5), (500, 0), (750, 20), (1000, 50)])
        + rows("t", "mbpo", 1, [(250, -5), (500, 0), (750, 30), (1000, 70)])
        + rows("t", "sac", 0, [(250, -5), (500, 0), (750, 0), (1000, 10)])
        + rows("t", "sac", 1, [(250, -5), (500, 60)])  # stopped early: left out
    )
    s = learning.summarise(data, {"t": 55.0}, {"t": [500]})["t"]
    assert s["budget"] == 1000 and s["mbpo_final"] == pytest.approx(60.0)
    assert s["demorl"]["steps_to_threshold_per_seed"] == [750, 750]
    assert s["mbpo"]["steps_to_threshold_per_seed"] == [None, 1000]
    assert s["sac"]["steps_to_threshold"] is None  # never reached
    assert s["sac"]["seeds"] == [0] and s["partial_runs"] == ["sac/seed1 (500 steps)"]
    # Median over seeds with a never-reaching seed counted as infinitely slow.
    assert s["mbpo"]["steps_to_threshold"] is None
    assert s["demorl"]["steps_to_mbpo_final_per_seed"] == [750, 750]
    assert s["mbpo"]["steps_to_mbpo_final_per_seed"] == [None, 1000]
    assert s["demorl"]["return@500"] == pytest.approx((25.0, 21.2132), rel=1e-4)
    assert s["ratio_steps_to_mbpo_final_demorl_to_mbpo"] is None  # mbpo's median is inf
    assert learning.median_steps([500, 1000, None]) == 1000
    # mbpo ending below the untrained policy's first eval: "steps to reach it" is not reported.
    worse = rows("u", "demorl", 0, [(250, -1), (500, -300)]) + rows(
        "u", "mbpo", 0, [(250, -1), (500, -200)]
    )
    u = learning.summarise(worse, {}, {})["u"]
    assert u["mbpo_final"] == -200 and "steps_to_mbpo_final" not in u["demorl"]
    assert "| demorl | 0,1 |" in learning.table_markdown({"t": s})


def test_paired_comparison_keeps_seed_pairs_and_counts_never_as_slowest():
    import stats

    ours = {k: [(250, 0.0), (500, 50.0 + k), (750, 100.0)] for k in range(5)}
    theirs = {k: [(250, 0.0), (500, 10.0), (750, 60.0 + 10 * k)] for k in range(5)}
    theirs[5] = [(250, 0.0), (500, 500.0), (750, 500.0)]  # no partner in ours: left out
    p = learning.paired_comparison(ours, theirs, [500, 750], 90.0, 50.0)
    assert p["seeds"] == [0, 1, 2, 3, 4]
    assert p["return@500"]["mean"] == pytest.approx(42.0) and p["return@500"]["low"] > 0
    # ours reach 90 at 750 on every seed; theirs only on seeds 3 and 4: median never
    assert p["steps_to_threshold_ratio"]["ratio"] == 0.0
    # 50: ours at 500 on every seed; theirs at 750 on each
    r = p["steps_to_mbpo_final_ratio"]
    assert r["ratio"] == pytest.approx(500 / 750) and r["low"] == r["high"] == r["ratio"]
    # same RNG, same interval; unpaired input refused
    assert stats.paired_bootstrap_median_ratio([1, None, 3], [2, 2, 2]) == (
        stats.paired_bootstrap_median_ratio([1, None, 3], [2, 2, 2])
    )
    with pytest.raises(ValueError, match="paired seeds"):
        stats.paired_bootstrap_median_ratio([1, 2], [1])
    both_never = stats.paired_bootstrap_median_ratio([None, None], [None, None])
    assert both_never["undefined"] == 1.0
    table = learning.paired_markdown("demorl_vs_mbpo", p)
    assert "| return difference @ 500 | +42 |" in table


def test_planner_true_gains_read_from_the_run_logs(tmp_path):
    for seed, values in ((0, ["1.0", "3.0", "nan"]), (1, ["0.0", "2.0"])):
        logs = tmp_path / f"t/demorl/seed{seed}/logs/t-demorl-seed{seed}/scalars/planner"
        logs.mkdir(parents=True)
        rows = "".join(f"{250 * (i + 1)},{v}\n" for i, v in enumerate(values))
        (logs / "true_gain.csv").write_text(rows)
    gains = learning.planner_true_gains(tmp_path)["t"]["demorl"]["true_gain"]
    assert gains["n"] == 2 and gains["mean"] == pytest.approx(1.5)  # means 2.0, 1.0; nan dropped


def test_compare_runs_the_frozen_sweeps(monkeypatch):
    sweeps = []
    monkeypatch.setattr(learning, "run", lambda a: sweeps.append(learning.sweep_command(a)))
    learning.compare(argparse.Namespace(root="runs/x", jobs=2, threads=1))
    assert len(sweeps) == len(learning.COMPARISON["tasks"])
    for cmd, (task, spec) in zip(sweeps, learning.COMPARISON["tasks"].items(), strict=True):
        assert f"task={task}" in cmd and f"scale={spec['scale']}" in cmd
        assert "preset=demorl,mbpo,sac" in cmd and "seed=0,1,2,3,4" in cmd
        assert set(spec["overrides"]) <= set(cmd) and "task.eval_episodes=10" in cmd
        assert learning.THRESHOLDS[task] is not None  # fixed before the runs


def test_sweep_through_hydra_multirun_then_report(tmp_path):
    root = tmp_path / "runs"
    common = ["--tasks", "pendulum", "--seeds", "0", "--scale", "tiny", "--root", str(root)]
    proc = run("benchmarks/learning.py", "run", "--presets", "demorl", "sac", *common)
    assert "--multirun" in proc.stdout and "hydra/launcher=joblib" in proc.stdout
    for preset in ("demorl", "sac"):
        assert (root / "pendulum" / preset / "seed0" / "checkpoint.pt").exists()
    # Rerunning the sweep resumes: finished runs are skipped, not started over.
    mtime = (root / "pendulum" / "sac" / "seed0" / "checkpoint.pt").stat().st_mtime
    proc = run("benchmarks/learning.py", "run", "--presets", "sac", *common)
    assert (root / "pendulum" / "sac" / "seed0" / "checkpoint.pt").stat().st_mtime == mtime

    out = tmp_path / "results"
    proc = run("benchmarks/learning.py", "report", "--root", str(root), "--out", str(out))
    with (out / "evals.csv").open() as f:
        evals = list(csv.DictReader(f))
    assert {r["variant"] for r in evals} == {"demorl", "sac"}
    assert max(int(r["env_steps"]) for r in evals) == 120  # the tiny budget
    assert "### pendulum" in (out / "table.md").read_text()
    assert (out / "pendulum.png").stat().st_size > 1000
    assert proc.stdout.strip().splitlines()[-1].startswith('{"benchmark": "learning"')


def test_render_policy_writes_gif_strip_and_foot_path(tmp_path):
    run_dir = tmp_path / "leg"
    run(
        "recipes/demorl.py",
        "task=leg2r",
        "scale=tiny",
        "preset=sac",
        f"run_dir={run_dir}",
        "logger.backend=none",
    )
    proc = run("recipes/render_policy.py", str(run_dir), "--every", "10", "--strip", "3")
    assert "episode return" in proc.stdout
    names = ("leg2r_sac.gif", "leg2r_sac_strip.png", "leg2r_sac_foot_path.png")
    for name in (*names, "leg2r_sac_tracking_error.png"):
        assert (run_dir / name).stat().st_size > 1000
    # --env-kwargs updates the run's env: the episode starts at a random phase of the path
    # (the task's own start is phase 0), so it is another episode with another return
    shown = run("recipes/render_policy.py", str(run_dir), "--every", "50", "--strip", "2",
                "--env-kwargs", '{"initial_phase": "random"}', "-o", str(tmp_path / "other"))  # fmt: skip
    assert shown.stdout.split("over")[0] != proc.stdout.split("over")[0]  # another return
    bad = subprocess.run(
        [sys.executable, "recipes/render_policy.py", str(run_dir), "--env-kwargs", "[1]"],
        capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "a JSON object {key: value} is needed" in bad.stderr


def test_sweep_through_submitit_launcher(tmp_path):
    """The cluster path: the same sweep through Hydra's submitit plugin (local executor)."""
    root = tmp_path / "runs"
    run(
        "benchmarks/learning.py",
        "run",
        "--launcher",
        "submitit_local",
        "--tasks",
        "pendulum",
        "--presets",
        "sac",
        "--seeds",
        "0",
        "1",
        "--scale",
        "tiny",
        "--root",
        str(root),
        "--",
        "hydra.launcher.timeout_min=10",
    )
    for seed in (0, 1):
        assert (root / "pendulum" / "sac" / f"seed{seed}" / "eval.csv").exists()


def test_report_parts_shared_by_the_benchmarks():
    import doctest

    import report

    result = doctest.testmod(report)
    assert result.attempted > 0 and result.failed == 0
    # an empty cell stays a single space; an empty interval reads n/a
    assert report.markdown_table(["a", "b"], [["x", ""]])[-1] == "| x | |"
    nan = float("nan")
    assert report.fmt_interval({"mean": nan, "low": nan, "high": nan, "n": 0}) == "n/a"
