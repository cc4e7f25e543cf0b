"""The M-DeMoRL recipe end to end: smoke runs, resume after SIGKILL, determinism, bad config."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "demorl.py"
ENV = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def run_recipe(
    *overrides: str, check: bool = True, timeout: float = 600
) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, str(RECIPE), *overrides],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=ROOT,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"recipe failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        )
    return proc


def read_csv(path: Path) -> list[tuple[int, float]]:
    rows = [line.split(",") for line in path.read_text().splitlines() if line]
    return [(int(float(a)), float(b)) for a, b in rows if a.replace(".", "").isdigit()]


def scalars(run_dir: Path, name: str) -> list[tuple[int, float]]:
    files = list((run_dir / "logs").glob(f"*/scalars/{name}.csv"))
    assert files, f"no {name} in {run_dir}"
    return read_csv(files[0])


@pytest.mark.parametrize("preset", ["demorl", "sac"])
def test_tiny_run_produces_curve_checkpoint_and_logs(tmp_path, preset):
    run_dir = tmp_path / preset
    proc = run_recipe("scale=tiny", f"preset={preset}", f"run_dir={run_dir}")
    assert "learning curve:" in proc.stdout
    assert (run_dir / "learning_curve.png").stat().st_size > 1000
    evals = (run_dir / "eval.csv").read_text().splitlines()
    assert len(evals) == 1 + 3  # header + one eval per epoch (120 steps / 40)
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert ckpt["progress"]["env_steps"] == 120
    assert scalars(run_dir, "train/loss_qvalue")
    if preset == "demorl":
        assert scalars(run_dir, "model/holdout_mse")
        improvement = scalars(run_dir, "planner/improvement")
        assert improvement and all(v == v for _, v in improvement)  # not NaN
        assert scalars(run_dir, "planner/d_mpc_size")[-1][1] > 0
        assert "world_model" in ckpt and "imagined_buffer" in ckpt


@pytest.mark.parametrize("backend", ["wandb", "tensorboard"])
def test_other_logger_backends(tmp_path, backend):
    run_recipe(
        "scale=tiny", "task.total_steps=40", f"logger.backend={backend}", f"run_dir={tmp_path}"
    )
    logged = (
        list(tmp_path.rglob("*tfevents*"))
        if backend == "tensorboard"
        else list(tmp_path.rglob("*.wandb"))
    )
    assert logged, f"no {backend} files under {tmp_path}"


def test_act_with_planner_and_mopac_run(tmp_path):
    run_recipe("scale=tiny", "preset=mopac", "act_with_planner=true", f"run_dir={tmp_path}")
    assert (tmp_path / "learning_curve.png").exists()


def test_resume_after_sigkill_continues(tmp_path):
    run_dir = tmp_path / "run"
    args = [
        sys.executable,
        str(RECIPE),
        "scale=tiny",
        "task.total_steps=400",
        f"run_dir={run_dir}",
    ]
    proc = subprocess.Popen(
        args, env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    ckpt_path = run_dir / "checkpoint.pt"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if ckpt_path.exists():
            steps = torch.load(ckpt_path, weights_only=False)["progress"]["env_steps"]
            if steps >= 80:  # two epochs stored; now kill mid-epoch
                break
        time.sleep(0.5)
    assert proc.poll() is None, "run ended before it could be killed"
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = torch.load(ckpt_path, weights_only=False)
    steps_before = before["progress"]["env_steps"]
    assert 80 <= steps_before < 400
    stored_obs = before["real_buffer"]["data"]["observation"]

    proc = run_recipe("scale=tiny", "task.total_steps=400", f"run_dir={run_dir}", "resume=true")
    assert f"resumed from {ckpt_path} at {steps_before} env steps" in proc.stdout
    after = torch.load(ckpt_path, weights_only=False)
    assert after["progress"]["env_steps"] == 400
    assert after["progress"]["updates"] > before["progress"]["updates"]
    assert (
        after["progress"]["eval_steps"][: len(before["progress"]["eval_steps"])]
        == before["progress"]["eval_steps"]
    )
    # D_ENV still holds what was stored before the last checkpoint, then more.
    obs_after = after["real_buffer"]["data"]["observation"]
    assert torch.equal(obs_after[:steps_before], stored_obs)
    # The logger continued its steps rather than starting over.
    steps_logged = [s for s, _ in scalars(run_dir, "eval/return")]
    assert max(steps_logged) == 400


def test_missing_or_corrupt_checkpoint_fails_loudly(tmp_path):
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", "resume=true", check=False)
    assert proc.returncode != 0 and "no checkpoint at" in proc.stderr
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", "resume=true", check=False)
    assert proc.returncode != 0 and "unreadable" in proc.stderr
    assert "refusing to start fresh" in proc.stderr


def test_existing_run_is_not_overwritten_silently(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"a previous run")
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", check=False, timeout=120)
    assert proc.returncode != 0 and "resume=true" in proc.stderr
    assert (tmp_path / "checkpoint.pt").read_bytes() == b"a previous run"


def test_same_seed_same_first_epoch_losses(tmp_path):
    losses = []
    for name in ("a", "b"):
        run_dir = tmp_path / name
        run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={run_dir}")
        losses.append(scalars(run_dir, "train/loss_qvalue"))
    assert losses[0] and losses[0] == losses[1]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("task=pendulumm", "pendulum"),  # Hydra lists the available tasks
        ("preset=cem", "demorl"),
        ("preset.real_ratio=1.5", "real_ratio"),
        ("task.horizon=0", "task.horizon"),
        ("resume=maybe", "valid: true, false, auto"),
        ("logger.backend=mlflow", "valid: csv"),
    ],
)
def test_bad_configuration_fails_before_training(tmp_path, override, message):
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", override, check=False, timeout=120)
    assert proc.returncode != 0
    assert message in proc.stderr + proc.stdout
    assert not (tmp_path / "checkpoint.pt").exists()
