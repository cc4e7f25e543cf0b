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


@pytest.fixture
def make_generator():
    """``make_generator(seed=0, device="cpu")``: a seeded ``torch.Generator``."""
    return lambda seed=0, device="cpu": torch.Generator(device=device).manual_seed(seed)


@pytest.fixture
def pendulum_start_states():
    """``pendulum_start_states(n, seed=0)``: ``n`` Pendulum-v1 start states, a tensordict ``[n]``."""
    from tensordict import TensorDict

    from torchrl_demorl.envs.analytic import PendulumDynamicsEnv

    def make(n: int, seed: int = 0):
        env = PendulumDynamicsEnv()
        env.set_seed(seed)
        return env.reset(TensorDict({}, [n])).select("observation")

    return make


@pytest.fixture
def make_pendulum_planner(make_generator):
    """``make_pendulum_planner(**overrides)``: a small DMD-MPC planner on the known pendulum."""
    from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
    from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal

    def make(**overrides):
        kwargs = dict(env=PendulumDynamicsEnv(), horizon=5, alpha=1.0, shift="zero")
        kwargs.update(num_candidates=16, proposal=GaussianProposal(generator=make_generator(0)))
        return DMDMPCPlanner(**{**kwargs, **overrides})

    return make
