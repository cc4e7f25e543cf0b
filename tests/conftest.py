"""Fixtures for every test module; the builders they share are plain functions in helpers.py."""

from __future__ import annotations

import os

# Headless rendering for MuJoCo envs (no display on CI machines).
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

if os.environ.get("PYTEST_XDIST_WORKER"):
    # One worker per core (make test: pytest -n auto): a worker with torch's default of one
    # thread per core would fight the others for every core.
    torch.set_num_threads(1)


@pytest.fixture(params=["cpu", "cuda"])
def device(request) -> torch.device:
    """Every available device: CUDA tests run where a GPU is present and skip otherwise."""
    if request.param == "cuda" and not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    return torch.device(request.param)
