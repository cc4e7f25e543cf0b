"""recipes/hil.py end to end: reference server, acting process and learner on 127.0.0.1."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_demorl.data import DiskTransitionReader

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def _run(run_dir: Path, *overrides: str, check: bool = True):
    cmd = [sys.executable, str(RECIPES / "hil.py"), "task=leg2r_link", "preset=demorl",
           "scale=tiny", f"run_dir={run_dir}", "logger.backend=none", "threads=1",
           # a loaded 2-core machine can stall the simulated robot for ~0.1 s
           "task.env_kwargs.timeout=1.0", *overrides]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=RECIPES.parent)
    if not check:
        return done
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.mark.slow  # three processes start (server, acting, learner): ~25 s per run on 2 cores
def test_hil_recipe_trains_over_the_link_and_a_restart_picks_up_the_log(tmp_path):
    run_dir = tmp_path / "run"
    out = _run(run_dir, "task.total_steps=80")
    assert "hil run: {'env_steps': 80" in out, out
    first = DiskTransitionReader(run_dir / "real_transitions").read_new()
    assert len(first) == 80
    assert (run_dir / "checkpoint.pt").exists()
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert ckpt["progress"]["updates"] == 40  # utd 1 x (80 - 40 random steps)
    assert ckpt["progress"]["last_model_fit"] >= 40  # the world model was fitted

    # a resume checks the config as recipes/demorl.py does: a run-shaping change is refused
    refused = _run(run_dir, "task.total_steps=120", "resume=true", "seed=1", check=False)
    assert refused.returncode != 0 and "refusing to resume" in refused.stderr
    assert "seed: 0 -> 1" in refused.stderr and "Traceback" not in refused.stderr

    out = _run(run_dir, "task.total_steps=120", "resume=true")
    assert "hil run: {'env_steps': 120" in out, out
    both = DiskTransitionReader(run_dir / "real_transitions").read_new()
    assert len(both) == 120
    torch.testing.assert_close(both[:80].to_dict(), first.to_dict())
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert ckpt["progress"]["updates"] == 80


@pytest.mark.slow  # as above: three processes, two runs
def test_hil_recipe_stops_on_sigterm_saves_and_its_logger_resumes(tmp_path):
    """SIGTERM: the round ends, the checkpoint holds the logger's state; a resume restores it."""
    import signal
    import time

    run_dir = tmp_path / "run"
    cmd = [sys.executable, str(RECIPES / "hil.py"), "task=leg2r_link", "preset=demorl",
           "scale=tiny", f"run_dir={run_dir}", "logger.backend=csv", "threads=1",
           "task.env_kwargs.timeout=1.0", "task.total_steps=100000"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=RECIPES.parent)  # fmt: skip
    deadline = time.monotonic() + 240
    while not (run_dir / "checkpoint.pt").exists() and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-3000:]
    assert "stopped by SIGTERM at" in out and "resume=true continues" in out, out
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert ckpt["logger"] is not None and ckpt["progress"]["env_steps"] < 100000
    total = (ckpt["progress"]["env_steps"] // 20 + 2) * 20  # a multiple of frames_per_batch
    out = _run(run_dir, f"task.total_steps={total}", "resume=true", "logger.backend=csv")
    assert "hil run: {'env_steps': " in out, out  # the acting side may have logged past it
    assert torch.load(run_dir / "checkpoint.pt", weights_only=False)["logger"] is not None


def test_hil_recipe_refuses_a_task_without_a_link(tmp_path):
    cmd = [sys.executable, str(RECIPES / "hil.py"), "task=pendulum", f"run_dir={tmp_path}"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=RECIPES.parent)
    assert done.returncode != 0
    assert "valid tasks for recipes/hil.py: leg2r_link" in done.stderr


@pytest.mark.slow  # two processes start: ~20 s on 2 cores (the acting side: test_robot_link.py)
def test_an_acting_side_that_cannot_reach_the_robot_fails_the_run_promptly(tmp_path):
    """Issue 34: the learner waited task.link.acting_timeout (600 s), then exited 0."""
    done = _run(
        tmp_path / "run", "task.link.spawn_server=false", "task.env_kwargs.port=9",
        "+task.env_kwargs.reset_timeout=0.5", check=False,
    )  # fmt: skip
    assert done.returncode != 0
    assert "error: the acting process stopped after 0 logged env steps" in done.stderr
    assert "RobotLinkTimeout: robot at 127.0.0.1:9 did not answer a reset" in done.stderr
    assert "Traceback" not in done.stderr.split("error: the acting process")[-1]


def test_a_robot_host_that_does_not_resolve_is_refused_before_any_work(tmp_path):
    done = _run(
        tmp_path, "task.link.spawn_server=false", "task.env_kwargs.host=robot.invalid",
        "task.env_kwargs.port=5600", check=False,
    )  # fmt: skip
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert "error: task.env_kwargs.host='robot.invalid': robot host 'robot.invalid' does not " \
        "resolve" in done.stderr  # fmt: skip
    assert not (tmp_path / "real_transitions").exists()
