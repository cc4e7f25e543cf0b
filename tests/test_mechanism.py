"""The mechanism experiment: paired-bootstrap logic and a tiny end-to-end run of its core."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import mechanism  # noqa: E402


def test_paired_bootstrap_excludes_and_includes_zero():
    clear = mechanism.paired_bootstrap([10.0, 12.0, 9.0, 11.0, 13.0, 10.5])
    assert clear["low"] > 0 and mechanism.excludes_zero_above(clear)
    assert clear["mean"] == pytest.approx(10.9167, rel=1e-4) and clear["n"] == 6
    noisy = mechanism.paired_bootstrap([30.0, -25.0, 10.0, -15.0, 5.0])
    assert noisy["low"] < 0 < noisy["high"] and not mechanism.excludes_zero_above(noisy)
    # fixed RNG: the same interval every time
    assert mechanism.paired_bootstrap([30.0, -25.0, 10.0, -15.0, 5.0]) == noisy
    assert mechanism.paired_bootstrap([])["n"] == 0


def test_summary_pairs_seeds_and_checks_the_target():
    def run(arm, seed, curve):
        return {
            "task": "t",
            "env_id": "T-v0",
            "arm": arm,
            "seed": seed,
            "evals": [{"updates": u, "mean": v} for u, v in curve],
            "rounds": [],
        }

    runs = [run("mbpo", s, [(0, 0.0), (10, 10.0 + s)]) for s in range(5)]
    runs += [run("demorl", s, [(0, 0.0), (10, 15.0 + s + 0.1 * s * s)]) for s in range(5)]
    runs += [run("none", s, [(0, 0.0), (10, 15.0 + (-1) ** s * 20)]) for s in range(4)]
    s = mechanism.summarise(runs)["t"]
    assert s["target_met"]
    assert s["differences"]["demorl-mbpo"]["10"]["low"] > 0
    assert s["differences"]["demorl-mbpo"]["0"]["mean"] == 0.0
    # seed 4 is missing in one arm: left out everywhere, so all figures share the seeds
    assert s["seeds"] == [0, 1, 2, 3] and s["partial_seeds_left_out"] == [4]
    assert s["differences"]["demorl-none"]["seeds"] == [0, 1, 2, 3]
    assert s["arms"]["mbpo"]["seeds"] == [0, 1, 2, 3]
    assert not mechanism.excludes_zero_above(s["differences"]["demorl-none"]["10"])
    assert "mopac-mbpo" not in s["differences"]
    assert "|" in mechanism.markdown_table({"t": s})


ARMS_RUN = ("none", "mbpo", "demorl", "policy_h5_mean")


def test_arms_get_equal_imagined_volume():
    """Start states per round scale with 1 / transitions stored per start state."""
    spec = lambda arm: mechanism.RunSpec(  # noqa: E731
        "hopper", arm, 0, updates=2500, refresh_every=625, imagined_per_update=2.0,
        eval_points=5, eval_episodes=10, max_episode_steps=1000, out="/tmp",
    )  # fmt: skip
    assert spec("mbpo").start_states == 1250  # H = 1
    assert spec("demorl").start_states == 250  # H = 5: 1,250 transitions too
    assert spec("demorl_first_step").start_states == 1250  # one stored step each
    assert spec("mbpo_own").start_states == 625 * 20  # MBPO's 100k rollouts / 5,000 updates
    assert spec("demorl").settings()["arm_settings"]["horizon"] == 5


def test_tiny_end_to_end_run_writes_the_results(tmp_path, capsys):
    args = [
        "--tasks", "pendulum", "--seeds", "0", "1", "--updates", "12", "--refresh-every", "6",
        "--imagined-per-update", "4", "--eval-points", "3", "--eval-episodes", "2",
        "--arms", *ARMS_RUN,
        "--max-episode-steps", "10", "--workers", "1", "--model-epochs", "1", "--real-steps", "1000",
        "--out", str(tmp_path),
    ]  # fmt: skip
    result = mechanism.main(args)
    files = {p.name for p in tmp_path.iterdir()}
    assert {"pendulum_real_buffer.pt", "pendulum_world_model.pt"} <= files
    assert {"table.md", "pendulum.png", "README.md"} <= files
    runs = sorted(p.name for p in (tmp_path / "runs").glob("*.json"))
    assert runs == sorted(f"pendulum_{a}_seed{s}.json" for a in ARMS_RUN for s in (0, 1))
    last_line = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last_line)["benchmark"] == "mechanism" == result["benchmark"]
    s = result["summary"]["pendulum"]
    assert s["eval_points"] == [0, 6, 12]
    demorl = json.loads((tmp_path / "runs" / "pendulum_demorl_seed0.json").read_text())
    assert len(demorl["rounds"]) == 2 and "true_gain" in demorl["rounds"][0]
    # issue 18's data figures every round: draws per transition, labels vs the simulator
    first = demorl["rounds"][0]
    assert first["imagined_draws_per_transition"] == pytest.approx(
        6 * 256 * 0.95 / first["d_mpc_size"]
    )
    assert "label_reward_bias" in first and "terminal_share" in first
    # same seed, same initial weights: every arm scores the same at update 0
    assert s["differences"]["demorl-mbpo"]["0"]["mean"] == 0.0
    assert "true_gain" in s["arms"]["demorl"] and "true_gain" not in s["arms"]["mbpo"]
    # a rerun skips the finished runs
    mtime = (tmp_path / "runs" / "pendulum_mbpo_seed0.json").stat().st_mtime_ns
    mechanism.main([*args, "--no-report"])
    assert (tmp_path / "runs" / "pendulum_mbpo_seed0.json").stat().st_mtime_ns == mtime
    assert "8 of 8 runs done" in capsys.readouterr().out


def test_decision_rule_needs_seven_seeds_and_an_interval_above_zero():
    def run(arm, seed, curve):
        evals = [{"updates": u, "mean": v} for u, v in curve]
        return {
            "task": "t",
            "env_id": "T-v0",
            "arm": arm,
            "seed": seed,
            "evals": evals,
            "rounds": [],
        }

    def summary(seeds, lift):
        runs = [run("demorl", s, [(0, 0.0), (10, 10.0 + s)]) for s in range(seeds)]
        runs += [
            run("demorl_independent", s, [(0, 0.0), (10, 10.0 + s + lift + 0.1 * s)])
            for s in range(seeds)
        ]
        runs += [
            run("demorl_noise", s, [(0, 0.0), (10, 10.0 + s + (-1) ** s * 5)]) for s in range(seeds)
        ]
        return mechanism.summarise(runs)

    verdict = mechanism.decision(summary(7, 3.0), tasks=["t"])
    assert verdict["winner"] == "demorl_independent"
    assert not verdict["arms"]["demorl_noise"]["wins"]  # its interval straddles zero
    assert (
        mechanism.decision(summary(6, 3.0), tasks=["t"])["winner"] is None
    )  # fewer than 7 paired seeds
    assert mechanism.decision(summary(7, -3.0), tasks=["t"])["winner"] is None  # it loses
    assert mechanism.decision(summary(7, 3.0))["winner"] is None  # not on both design tasks


def test_the_scarce_leg_draws_a_fixed_uniform_subset_of_the_full_buffer(tmp_path):
    full_dir, leg = tmp_path / "full", tmp_path / "leg"
    mechanism.experiment.prepare_inputs(
        *mechanism.experiment.input_files(full_dir, "pendulum"), "Pendulum-v1",
        recipe=None, random_steps=300, epochs=1, lr=1e-3, seed=0,
    )  # fmt: skip
    mechanism.subset_buffer("pendulum", leg, 50, source_dir=full_dir)
    full = mechanism.experiment.load_buffer(full_dir / "pendulum_real_buffer.pt")
    part = mechanism.experiment.load_buffer(leg / "pendulum_real_buffer.pt")
    picked = part["subset_indices"]
    assert len(picked) == 50 == len(set(picked)) and picked == sorted(picked)
    assert picked[-1] > 150  # drawn from the whole buffer, not its first rows
    assert (part["transitions"]["observation"] == full["transitions"]["observation"][picked]).all()
    assert "50 of 300 transitions" in part["command"]
    # the same draw again (a resumed leg on another machine picks the same rows)
    mechanism.subset_buffer("pendulum", tmp_path / "again", 50, source_dir=full_dir)
    again = mechanism.experiment.load_buffer(tmp_path / "again" / "pendulum_real_buffer.pt")
    assert again["subset_indices"] == picked
    with pytest.raises(ValueError, match=r"--real-subset must lie in \[1, 299\]; got 300"):
        mechanism.subset_buffer("pendulum", tmp_path / "big", 300, source_dir=full_dir)
    with pytest.raises(ValueError, match="needs an --out of its own"):  # not the full buffer
        mechanism.subset_buffer("pendulum", full_dir, 50, source_dir=full_dir)
    with pytest.raises(FileNotFoundError, match="make it first"):
        mechanism.subset_buffer("pendulum", tmp_path / "x", 50, source_dir=tmp_path / "none")
