"""How the DMD-MPC planner steps its model: one small protocol, two steppers.

The planner has one rollout loop (``H`` calls of :meth:`ModelStepper.step`) and
one trajectory layout; a stepper says what a rollout *state* is and how the
model advances it:

- :class:`EnsembleStepper`: the tensor hot path of an
  :class:`~torchrl_demorl.envs.EnsembleModelEnv` (plain tensors, no tensordict
  per step), with the candidates' ``scoring`` (``"mean"``, ``"sample"`` or
  ``"elite_mean"``) inside it;
- :class:`EnvStepper`: any TorchRL
  :class:`~torchrl.envs.model_based.ModelBasedEnvBase` through ``env.reset`` and
  ``env.step`` (the state is a tensordict; per-trajectory model state drawn in
  ``reset``, e.g. an ensemble member, is kept along the rollout).

:func:`make_stepper` picks the first for an env with ``step_tensors`` and the
second otherwise. Both take ``max_batch_elements``, the cap on start states x
candidates per model pass (the planner splits the start states in chunks).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_demorl._torchrl_private import planning_done_keys
from torchrl_demorl.validation import check_choice, check_int

__all__ = [
    "EnsembleStepper",
    "EnvStepper",
    "ModelStepper",
    "Trajectory",
    "check_stepper_settings",
    "make_stepper",
]

_SCORINGS = ("sample", "mean", "elite_mean")


@dataclass
class Trajectory:
    """A batch of ``H``-step model rollouts: ``action [*b, H, *A]``, ``reward``/``done [*b, H]``.

    ``last`` is the state reached (for the terminal value), ``records`` the
    stepper's per-step records (turned into TorchRL transitions on demand).
    """

    action: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    last: object
    records: list = field(default_factory=list)
    scale: torch.Tensor | None = None


def check_stepper_settings(
    *, scoring: str | None = None, max_batch_elements: int | None = None
) -> int | None:
    """The steppers' settings, checked in this one place: ``scoring`` one of ``"sample"``,
    ``"mean"``, ``"elite_mean"`` (``None``: not given), ``max_batch_elements`` an integer
    ``>= 1`` or ``None`` (returned as an ``int``).

    Examples:
        >>> check_stepper_settings(scoring="median")
        Traceback (most recent call last):
        ...
        ValueError: unknown scoring 'median'; valid choices: 'elite_mean', 'mean', 'sample'
    """
    if scoring is not None:
        check_choice("scoring", scoring, _SCORINGS)
    if max_batch_elements is not None:
        max_batch_elements = check_int("max_batch_elements", max_batch_elements, 1)
    return max_batch_elements


class ModelStepper(abc.ABC):
    """The planner's view of a model env: starts, one step, and the rollout's tensordict.

    A *state* is whatever the stepper carries along a rollout (a tensordict, or
    tensors); it is sliceable along its leading (start-state) dimension.

    Args:
        env: the model env.
        max_batch_elements: cap on start states x candidates per model pass
            (``None``: no cap).
    """

    def __init__(self, env: ModelBasedEnvBase, *, max_batch_elements: int | None = None) -> None:
        max_batch_elements = check_stepper_settings(max_batch_elements=max_batch_elements)
        self.env = env
        self.max_batch_elements = max_batch_elements

    @abc.abstractmethod
    def start(self, start_td: TensorDictBase, horizon: int):
        """One state per start state ``[n]``, shared by the policy's and the plan's rollouts."""

    @abc.abstractmethod
    def candidates(self, start_td: TensorDictBase, start, m: int):
        """The ``[n, m]`` candidate states (drawn whole, before any chunking)."""

    @abc.abstractmethod
    def step(self, state, action: torch.Tensor, h: int) -> tuple:
        """``(next_state, reward [*b], done [*b] bool, record)`` of one model step."""

    @abc.abstractmethod
    def observation(self, state):
        """What the policy reads at ``state``: a tensor or a tensordict."""

    @abc.abstractmethod
    def value_input(self, state) -> TensorDictBase:
        """The tensordict the value module reads at ``state``."""

    @abc.abstractmethod
    def to_tensordict(self, records: list) -> TensorDictBase:
        """The rollout's transitions ``[*b, H]`` with TorchRL's keys, from the step records."""


class EnvStepper(ModelStepper):
    """Any :class:`~torchrl.envs.model_based.ModelBasedEnvBase`, stepped with ``env.step``.

    Candidates are reset as one ``[n, M]`` batch (so the env can draw per-trajectory
    state, e.g. an ensemble member, in its reset); rewards after a ``done`` are
    masked by the planner.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> stepper = EnvStepper(PendulumDynamicsEnv())
        >>> state = stepper.start(TensorDict({"observation": torch.zeros(2, 3)}, [2]), 5)
        >>> _, reward, done, _ = stepper.step(state, torch.zeros(2, 1), 0)
        >>> reward.shape, done.dtype
        (torch.Size([2]), torch.bool)
    """

    def __init__(self, env: ModelBasedEnvBase, *, max_batch_elements: int | None = None) -> None:
        super().__init__(env, max_batch_elements=max_batch_elements)
        self._done_keys = planning_done_keys(env)

    def start(self, start_td, horizon):
        return self.env.reset(start_td.clone())

    def candidates(self, start_td, start, m):
        n = start_td.shape[0]
        return self.env.reset(start_td.unsqueeze(-1).expand(n, m).clone())

    def step(self, state, action, h):
        td = state.copy()  # shallow: never write into the caller's tensordict
        td.set(self.env.action_key, action)
        td = self.env.step(td)
        reward = td.get(("next", self.env.reward_key))
        reward = reward.reshape(*td.batch_size, -1).sum(-1)
        done = torch.zeros(td.batch_size, dtype=torch.bool, device=td.device)
        for key in self._done_keys:
            done = done | td.get(key).reshape(*td.batch_size, -1).any(-1)
        return self.env.step_mdp(td), reward, done, td

    def observation(self, state):
        return state

    def value_input(self, state):
        return state.copy()

    def to_tensordict(self, records):
        return torch.stack(records, dim=records[0].batch_dims)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({type(self.env).__name__})"


@dataclass
class _TensorState:
    """Tensor rollout state: observations, elite slots, step noise ``[.., H, O+1]``, scoring."""

    observation: torch.Tensor
    member: torch.Tensor | None
    noise: torch.Tensor | None
    scoring: str

    def __getitem__(self, index) -> _TensorState:
        return _TensorState(
            self.observation[index],
            None if self.member is None else self.member[index],
            None if self.noise is None else self.noise[index],
            self.scoring,
        )


class EnsembleStepper(ModelStepper):
    """The tensor hot path of an :class:`~torchrl_demorl.envs.EnsembleModelEnv`.

    The policy's and the plan's rollouts use the world model's own propagation
    (one random elite per start state, and, for a sampling model, the same step
    noise for both: common random numbers, so that "never worse" compares two
    sequences, not two noise draws). The candidates are scored with ``scoring``:

    - ``"mean"`` (default, the paper's "deterministic reward estimate"): every
      candidate of a start state on that state's elite, mean predictions;
    - ``"sample"``: each candidate on its own random elite, the model's sampling;
    - ``"elite_mean"``: the mean of every elite's mean (PETS' expectation).

    Args:
        env: the :class:`~torchrl_demorl.envs.EnsembleModelEnv` (one ``"observation"`` key).
        scoring: ``"mean"``, ``"sample"`` or ``"elite_mean"``.
        max_batch_elements: cap on start states x candidates per model pass.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.envs import EnsembleModelEnv
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
        >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=8)
        >>> env = EnsembleModelEnv(WorldModel(ens, observation_dim=3, action_dim=1),
        ...     action_spec=Bounded(-1.0, 1.0, shape=(1,)))
        >>> stepper = EnsembleStepper(env, scoring="mean")
        >>> start_td = TensorDict({"observation": torch.zeros(2, 3)}, [2])
        >>> state = stepper.candidates(start_td, stepper.start(start_td, 4), 5)
        >>> stepper.step(state, torch.zeros(2, 5, 1), 0)[1].shape
        torch.Size([2, 5])
    """

    def __init__(
        self,
        env: ModelBasedEnvBase,
        *,
        scoring: str = "mean",
        max_batch_elements: int | None = None,
    ) -> None:
        if not callable(getattr(env, "step_tensors", None)):
            raise ValueError(
                f"EnsembleStepper needs a model env with step_tensors (EnsembleModelEnv); "
                f"{type(env).__name__} has none: use EnvStepper(env)"
            )
        obs_keys = list(env.observation_spec.keys(True, True))
        if obs_keys != ["observation"]:
            raise ValueError(
                f"EnsembleStepper reads one 'observation' key; the env has {obs_keys}: "
                "use EnvStepper(env)"
            )
        check_stepper_settings(scoring=scoring)
        super().__init__(env, max_batch_elements=max_batch_elements)
        self.scoring = scoring

    def _observations(self, start_td):
        return start_td.get("observation").to(self.env.observation_spec["observation"].dtype)

    def start(self, start_td, horizon):
        obs = self._observations(start_td)
        n = obs.shape[0]
        member = self.env.draw_members((n,))
        noise = None
        world_model = self.env.world_model
        if getattr(world_model, "sample", False):
            noise = torch.randn(
                (n, horizon, world_model.observation_dim + 1),
                generator=world_model.generator,
                device=obs.device,
                dtype=obs.dtype,
            )
        return _TensorState(obs, member, noise, "sample")

    def candidates(self, start_td, start, m):
        if start is None:
            obs, member0 = self._observations(start_td), None
        else:
            obs, member0 = start.observation, start.member
        n = obs.shape[0]
        obs = obs.unsqueeze(1).expand(n, m, obs.shape[-1])
        if self.scoring == "sample":  # each candidate its own random elite (TS1)
            member = self.env.draw_members((n, m))
        elif self.scoring == "mean":  # every candidate of a start state on that state's elite
            if member0 is None:
                member0 = self.env.draw_members((n,))
            member = member0.unsqueeze(1).expand(n, m)
        else:  # elite_mean: no member
            member = None
        return _TensorState(obs, member, None, self.scoring)

    def step(self, state, action, h):
        noise = None if state.noise is None else state.noise[..., h, :]
        x_next, reward, done = self.env.step_tensors(
            state.observation, action, member=state.member, scoring=state.scoring, noise=noise
        )
        record = (state.observation, action, reward, x_next, done, state.member)
        reward = reward.reshape(*done.shape[:-1], -1).sum(-1)
        next_state = _TensorState(x_next, state.member, state.noise, state.scoring)
        return next_state, reward, done.reshape(*done.shape[:-1], -1).any(-1), record

    def observation(self, state):
        return state.observation

    def value_input(self, state):
        obs = state.observation
        return TensorDict({"observation": obs}, obs.shape[:-1])

    def to_tensordict(self, records):
        obs, action, reward, next_obs, terminated = (
            torch.stack(parts, dim=parts[0].ndim - 1) for parts in list(zip(*records))[:5]
        )
        batch = list(obs.shape[:-1])
        env = self.env
        data = {
            "observation": obs,
            env.action_key: action,
            "next": {
                "observation": next_obs,
                env.reward_key: reward,
                "terminated": terminated,
                "done": terminated.clone(),
            },
        }
        member = records[0][-1]
        if member is not None:  # one elite per trajectory, as EnsembleModelEnv.reset draws it
            data[env.member_key] = member.unsqueeze(-1).expand(batch).clone()
        return TensorDict(data, batch, device=obs.device)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(scoring={self.scoring!r})"


def make_stepper(
    env: ModelBasedEnvBase,
    *,
    stepper: ModelStepper | None = None,
    max_batch_elements: int | None = None,
) -> ModelStepper:
    """The default stepper of ``env`` (:class:`EnsembleStepper` where it has ``step_tensors``).

    A given ``stepper`` is returned as it is, once checked to step ``env``
    itself (the planner's specs and the stepper's model must be the same env).

    Examples:
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> env = PendulumDynamicsEnv()
        >>> make_stepper(env)
        EnvStepper(PendulumDynamicsEnv)
        >>> make_stepper(env, stepper=EnvStepper(PendulumDynamicsEnv()))
        Traceback (most recent call last):
        ...
        ValueError: stepper steps another env than env=: build it on the same env
    """
    if stepper is not None:
        if stepper.env is not env:
            raise ValueError("stepper steps another env than env=: build it on the same env")
        return stepper
    if isinstance(env, ModelStepper):
        return env
    if callable(getattr(env, "step_tensors", None)):
        return EnsembleStepper(env, max_batch_elements=max_batch_elements)
    return EnvStepper(env, max_batch_elements=max_batch_elements)
