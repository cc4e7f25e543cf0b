"""Builders shared by the test modules: one definition each, imported as ``from helpers import``.

Plain functions rather than conftest fixtures: the tests call them at import time (the
parametrize lists and the tables of bad inputs build planners and transitions) and from their
own builders, where a fixture cannot reach; a factory fixture would only wrap the import.
pytest puts ``tests/`` on ``sys.path`` (rootdir conftest, no ``__init__.py``), so the import
works under ``pytest -n auto`` too.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, TensorDictReplayBuffer

from torchrl_demorl.data import make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
from torchrl_demorl.planners import DMDMPCPlanner, EnvStepper, GaussianProposal

StepFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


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


def _drift(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    return obs + 0.1 * act


def fake_transitions(
    n: int,
    *,
    obs_dim: int = 3,
    act_dim: int = 1,
    action_bound: float = 1.0,
    seed: int | None = None,
    dtype: torch.dtype = torch.float32,
    observation: torch.Tensor | None = None,
    action: torch.Tensor | None = None,
    next_observation: StepFn | None = _drift,
    reward: StepFn | None = None,
    reward_shape: tuple[int, ...] = (1,),
    terminated_probability: float = 0.0,
    device=None,
    **extra: torch.Tensor,
) -> TensorDict:
    """``n`` made-up transitions ``[n]`` in TorchRL's layout, ``extra`` keys beside them.

    What is not given is drawn, from ``seed``'s generator (the global RNG when ``None``) in this
    order: ``terminated`` (only when ``terminated_probability > 0``; else none terminate), the
    observation (standard normal), the action (uniform in ``±action_bound``), the next
    observation (only when ``next_observation`` is ``None``; by default a small drift
    ``obs + 0.1 * act`` that a world model learns) and the reward (standard normal
    ``reward_shape``, unless ``reward(obs, act)`` gives it). ``done`` equals ``terminated``.
    """
    g = None if seed is None else generator(seed)
    if terminated_probability:
        terminated = torch.rand(n, 1, generator=g) < terminated_probability
    else:
        terminated = torch.zeros(n, 1, dtype=torch.bool)
    if observation is None:
        observation = torch.randn(n, obs_dim, generator=g, dtype=dtype)
    if action is None:
        action = (torch.rand(n, act_dim, generator=g, dtype=dtype) * 2 - 1) * action_bound
    if next_observation is None:
        next_obs = torch.randn(n, obs_dim, generator=g, dtype=dtype)
    else:
        next_obs = next_observation(observation, action)
    if reward is None:
        rew = torch.randn(n, *reward_shape, generator=g, dtype=dtype)
    else:
        rew = reward(observation, action)
    data = TensorDict(
        {
            "observation": observation,
            "action": action,
            "next": {
                "observation": next_obs,
                "reward": rew,
                "terminated": terminated,
                "done": terminated.clone(),
            },
            **extra,
        },
        [n],
    )
    return data if device is None else data.to(device)


def transition_buffer(data: TensorDict, capacity: int = 1000) -> TensorDictReplayBuffer:
    """A transition replay buffer of ``capacity`` holding ``data``."""
    buffer = make_transition_buffer(capacity)
    buffer.extend(data)
    return buffer
