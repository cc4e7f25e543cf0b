"""Builders shared by the test modules: one definition each, imported as ``from helpers import``.

Plain functions rather than conftest fixtures: the tests call them at import time (the
parametrize lists and the tables of bad inputs build planners and transitions) and from their
own builders, where a fixture cannot reach; a factory fixture would only wrap the import.
pytest puts ``tests/`` on ``sys.path`` (rootdir conftest, no ``__init__.py``), so the import
works under ``pytest -n auto`` too.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, TensorDictReplayBuffer

from torchrl_demorl.data import make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
from torchrl_demorl.planners import DMDMPCPlanner, EnvStepper, GaussianProposal


def generator(seed: int = 0, device: torch.device | str = "cpu") -> torch.Generator:
    """A seeded ``torch.Generator`` on ``device``."""
    return torch.Generator(device=device).manual_seed(seed)


def pendulum_start_states(n: int, seed: int = 0, device=None) -> TensorDict:
    """``n`` Pendulum-v1 start states: a tensordict ``[n]`` holding ``observation`` only."""
    env = PendulumDynamicsEnv(device=device)
    env.set_seed(seed)
    return env.reset(TensorDict({}, [n], device=device)).select("observation")


def damping_policy(gain: float = 0.3) -> TensorDictModule:
    """A poor Pendulum controller, ``-gain * thdot``: plenty of room for a planner to improve."""
    return TensorDictModule(
        lambda obs: (-gain * obs[..., 2:]).clamp(-2, 2),
        in_keys=["observation"],
        out_keys=["action"],
    )


def ensemble_env(
    device: torch.device | str = "cpu",
    *,
    sample: bool = False,
    hidden_features: int = 32,
    num_elites: int = 3,
    termination_fn=None,
    seed: int = 0,
) -> EnsembleModelEnv:
    """An untrained Pendulum-sized ensemble (4 members, 3-d observation, 1-d action in [-2, 2]),
    its weights and its step noise from ``seed``; mean predictions unless ``sample``."""
    torch.manual_seed(seed)
    ens = ProbabilisticEnsemble(
        4, 4, num_members=4, num_elites=num_elites, hidden_features=hidden_features, device=device
    )
    wm = WorldModel(
        ens,
        observation_dim=3,
        action_dim=1,
        sample=sample,
        termination_fn=termination_fn,
        generator=generator(seed, device),
    )
    return EnsembleModelEnv(wm, action_spec=Bounded(-2.0, 2.0, shape=(1,), device=device))


def dmd_planner(*, seed: int = 0, **overrides) -> DMDMPCPlanner:
    """A small DMD-MPC planner, by default on the known pendulum with no policy (zero shift);
    ``overrides`` replace any of its arguments, the proposal's generator is seeded ``seed``."""
    env = overrides["env"] if "env" in overrides else PendulumDynamicsEnv()
    kwargs = dict(env=env, horizon=5, alpha=1.0, shift="zero", num_candidates=16)
    # a bad env under test (env=None) gets its error from the planner, not from here
    device = getattr(env, "device", "cpu")
    kwargs["proposal"] = GaussianProposal(generator=generator(seed, device))
    return DMDMPCPlanner(**{**kwargs, **overrides})


class CountingStepper(EnvStepper):
    """Counts the model transitions it steps."""

    steps = 0

    def step(self, state, action, h):
        self.steps += state.numel()
        return super().step(state, action, h)


def transition_buffer(data: TensorDict, capacity: int = 1000) -> TensorDictReplayBuffer:
    """A transition replay buffer of ``capacity`` holding ``data``."""
    buffer = make_transition_buffer(capacity)
    buffer.extend(data)
    return buffer
