"""TorchRL model-based environment over a learned :class:`WorldModel`."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs import EnvBase, ModelBasedEnvBase

from torchrl_demorl._utils import check_choice
from torchrl_demorl.models.world_model import WorldModel
from torchrl_demorl.validation import check_device, check_finite, check_keys


class EnsembleModelEnv(ModelBasedEnvBase):
    """Imagined environment: steps are predictions of a :class:`WorldModel`.

    Batch-unlocked: any batch shape works (``[B]`` start states, ``[B, M]``
    candidates of a planner...). :meth:`reset` starts from the states given
    (a TensorDict with ``"observation"``) or, without them, from states drawn
    uniformly from ``start_states`` (e.g. observations of the real replay
    buffer, see :meth:`set_start_states`). It also draws, for TS1
    propagation, one elite per trajectory, stored under ``"model_member"``
    (a state key, so ``env.rollout`` carries it along and the member stays
    fixed for the whole trajectory). Predicted terminations are written to
    ``("next", "terminated")`` and ``("next", "done")``; what happens after
    a termination (masking, dropping) is the caller's choice, as TorchRL's
    planners and :meth:`~torchrl.envs.EnvBase.rollout` already handle it.

    Args:
        world_model: the learned model.

    Keyword Args:
        action_spec: bounded action spec (no batch dimensions).
        observation_spec: spec of ``"observation"`` (defaults to unbounded
            of the world model's observation size).
        start_states: optional ``[N, obs_dim]`` pool that :meth:`reset` draws
            from when no start states are passed.
        generator: optional ``torch.Generator`` for those draws.
        device: the env's device (defaults to the world model's).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
        >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=16)
        >>> wm = WorldModel(ens, observation_dim=3, action_dim=1)
        >>> env = EnsembleModelEnv(wm, action_spec=Bounded(-2.0, 2.0, shape=(1,)))
        >>> start = TensorDict({"observation": torch.randn(4, 5, 3)}, [4, 5])
        >>> rollout = env.rollout(7, tensordict=env.reset(start), auto_reset=False)
        >>> rollout.batch_size
        torch.Size([4, 5, 7])
        >>> bool((rollout["model_member"] == rollout["model_member"][..., :1]).all())
        True
        >>> env.set_start_states(torch.randn(100, 3))  # reset() without states draws from here
        >>> check_env_specs(env)  # doctest: +ELLIPSIS
        ...
    """

    def __init__(
        self,
        world_model: WorldModel,
        *,
        action_spec: Bounded,
        observation_spec: Unbounded | Bounded | None = None,
        start_states: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(world_model, WorldModel):
            raise TypeError(f"world_model must be a WorldModel, got {type(world_model).__name__}")
        if not isinstance(action_spec, TensorSpec):
            raise TypeError(
                f"action_spec must be a torchrl spec (e.g. Bounded(low, high, shape=("
                f"{world_model.action_dim},))), got {action_spec!r}"
            )
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {generator!r}")
        device = check_device(device) if device is not None else world_model.device
        super().__init__(world_model, device=device)
        obs_dim, act_dim = world_model.observation_dim, world_model.action_dim
        if observation_spec is None:
            observation_spec = Unbounded(shape=(obs_dim,), device=device)
        if tuple(observation_spec.shape) != (obs_dim,):
            raise ValueError(
                f"observation_spec shape {tuple(observation_spec.shape)} does not match the "
                f"world model's observation_dim {obs_dim} (specs must have no batch dims)"
            )
        if tuple(action_spec.shape) != (act_dim,):
            raise ValueError(
                f"action_spec shape {tuple(action_spec.shape)} does not match the world "
                f"model's action_dim {act_dim} (specs must have no batch dims)"
            )
        self.member_key = world_model.tensor_keys.member
        self.observation_spec = Composite(observation=observation_spec.to(device), shape=())
        self.action_spec = action_spec.to(device)
        self.reward_spec = Unbounded(shape=(1,), device=device)
        self.state_spec = Composite(
            {
                self.member_key: Categorical(
                    world_model.ensemble.num_elites, shape=(), dtype=torch.long, device=device
                )
            },
            shape=(),
        )
        self.generator = generator
        self.start_states = None
        if start_states is not None:
            self.set_start_states(start_states)

    def set_start_states(self, observations: torch.Tensor) -> None:
        """Pool of ``[N, obs_dim]`` observations that :meth:`reset` draws from."""
        obs_dim = self.world_model.observation_dim
        if not isinstance(observations, torch.Tensor) or observations.ndim == 0:
            raise ValueError(
                f"start states must be a non-empty [N, {obs_dim}] tensor, got {observations!r}"
            )
        observations = observations.reshape(-1, observations.shape[-1])
        if observations.shape[-1] != obs_dim or observations.shape[0] == 0:
            raise ValueError(
                f"start states must be a non-empty [N, {obs_dim}] "
                f"tensor, got {tuple(observations.shape)}"
            )
        check_finite("the start states", {"observation": observations})
        self.start_states = observations.to(self.device, self.observation_spec["observation"].dtype)

    @classmethod
    def from_env(cls, env: EnvBase, world_model: WorldModel, **kwargs) -> EnsembleModelEnv:
        """Build with the ``"observation"`` and action specs of a real env."""
        batch_dims = len(env.batch_size)
        obs_spec = env.observation_spec["observation"]
        action_spec = env.action_spec
        for _ in range(batch_dims):
            obs_spec, action_spec = obs_spec[0], action_spec[0]
        dtype = world_model.input_normalizer.mean.dtype
        if obs_spec.dtype != dtype:
            # The model predicts in its own dtype (e.g. float32 for gymnasium's float64 obs).
            obs_spec = (
                Bounded(obs_spec.space.low.to(dtype), obs_spec.space.high.to(dtype), dtype=dtype)
                if isinstance(obs_spec, Bounded)
                else Unbounded(shape=obs_spec.shape, dtype=dtype)
            )
        return cls(world_model, action_spec=action_spec, observation_spec=obs_spec, **kwargs)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "observation" in tensordict.keys():
            observation = tensordict.get("observation")
            batch_size = tensordict.batch_size
            # one check per reset, not per step: a NaN start gives NaN rollouts marked not done
            check_finite(
                "the start states given to EnsembleModelEnv.reset", {"observation": observation}
            )
        elif self.start_states is not None:
            batch_size = tensordict.batch_size if tensordict is not None else self.batch_size
            index = torch.randint(
                self.start_states.shape[0],
                tuple(batch_size),
                device=self.device,
                generator=self.generator,
            )
            observation = self.start_states[index]
        else:
            raise KeyError(
                "EnsembleModelEnv.reset needs start states: pass a TensorDict with "
                "'observation' (e.g. sampled from the real replay buffer) or call "
                "set_start_states() first"
            )
        if observation.shape[-1] != self.world_model.observation_dim:
            raise ValueError(
                f"start observations have {observation.shape[-1]} features, the world model "
                f"expects {self.world_model.observation_dim}"
            )
        observation = observation.to(self.device, self.observation_spec["observation"].dtype)
        out = TensorDict(
            {
                "observation": observation,
                self.member_key: self.world_model.draw_members(batch_size),
                "terminated": torch.zeros(*batch_size, 1, dtype=torch.bool, device=self.device),
                "done": torch.zeros(*batch_size, 1, dtype=torch.bool, device=self.device),
            },
            batch_size,
            device=self.device,
        )
        return out

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Partial reset of finished trajectories inside ``rollout``.

        With a start-state pool, finished trajectories restart from it (as a
        real env would). Without one there is nothing to restart from, so they
        continue from their last predicted state: callers ignore what follows
        a ``done`` (planners mask those rewards, the rollout collector drops
        those transitions), and planning rollouts with
        ``break_when_any_done=False`` never need start states they don't have.
        """
        if self.start_states is None:
            return tensordict
        return super().maybe_reset(tensordict)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        check_keys(
            "the tensordict given to EnsembleModelEnv.step",
            tensordict,
            ["observation", "action"],
            hint="a policy writes 'action' (rename its out_keys), or reset the env first",
        )
        observation = tensordict.get("observation")
        action = tensordict.get("action")
        member = tensordict.get(self.member_key, None)
        next_obs, reward, terminated = self.world_model.predict(
            observation, action, member_slot=member, check_inputs=False
        )  # reset refuses non-finite start states; the collector, non-finite predictions
        return TensorDict(
            {
                "observation": next_obs,
                "reward": reward,
                "terminated": terminated,
                "done": terminated.clone(),
            },
            tensordict.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ tensor hot path
    def draw_members(self, batch_shape: torch.Size | tuple[int, ...]) -> torch.Tensor:
        """Elite slots for ``batch_shape`` trajectories, as :meth:`reset` draws them.

        Examples:
            >>> from torchrl.data import Bounded
            >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
            >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=8)
            >>> env = EnsembleModelEnv(WorldModel(ens, observation_dim=3, action_dim=1),
            ...     action_spec=Bounded(-1.0, 1.0, shape=(1,)))
            >>> env.draw_members((2, 3)).shape
            torch.Size([2, 3])
        """
        return self.world_model.draw_members(batch_shape)

    def step_tensors(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        *,
        member: torch.Tensor | None,
        scoring: str = "sample",
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One model step on plain tensors: ``(next_observation, reward, done)``.

        The planner's hot path: the same prediction as :meth:`step`
        (``world_model.predict`` with the trajectory's elite slot) without
        building tensordicts, so that ``H`` steps of ``[B, M]`` candidates cost
        the model's forward passes and little else. With the world model's own
        settings (``scoring="sample"``) and the same generator state it returns
        exactly what :meth:`step` writes under ``"next"``.

        Args:
            observation: ``[..., obs_dim]``.
            action: ``[..., act_dim]``.
            member: elite slot per trajectory ``[...]`` (TS1), or ``None``.
            scoring: ``"sample"`` (the world model's own propagation and
                sampling), ``"mean"`` (the member's mean: deterministic given
                the member) or ``"elite_mean"`` (the mean of every elite's
                mean, PETS' expectation: deterministic).
            noise: optional standard-normal noise ``[..., obs_dim + 1]`` for
                ``"sample"`` (common random numbers across rollouts).

        Returns:
            next observation ``[..., obs_dim]``, reward ``[..., 1]`` and done
            ``[..., 1]`` (bool; the model's predicted termination).

        Examples:
            >>> from torchrl.data import Bounded
            >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
            >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=8)
            >>> env = EnsembleModelEnv(WorldModel(ens, observation_dim=3, action_dim=1),
            ...     action_spec=Bounded(-1.0, 1.0, shape=(1,)))
            >>> obs, act = torch.randn(4, 3), torch.rand(4, 1)
            >>> nxt, reward, done = env.step_tensors(obs, act, member=env.draw_members((4,)),
            ...     scoring="mean")
            >>> nxt.shape, reward.shape, done.dtype
            (torch.Size([4, 3]), torch.Size([4, 1]), torch.bool)
        """
        if scoring == "sample":
            kwargs = {"noise": noise}
        elif scoring == "mean":
            kwargs = {"sample": False}
        elif scoring == "elite_mean":
            kwargs = {"propagation": "expectation", "sample": False}
        else:
            check_choice("scoring", scoring, ("sample", "mean", "elite_mean"))
        dtype = self.observation_spec["observation"].dtype
        next_obs, reward, terminated = self.world_model.predict(
            observation.to(dtype), action, member_slot=member, check_inputs=False, **kwargs
        )  # the planner's hot path: it refuses non-finite start states and returns
        return next_obs, reward, terminated

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None and self.world_model.generator is not None:
            self.world_model.generator.manual_seed(seed)
