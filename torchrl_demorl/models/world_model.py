"""TensorDict-native world model over a probabilistic ensemble."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor

from torchrl_demorl._utils import check_choice
from torchrl_demorl.models.ensemble import ProbabilisticEnsemble
from torchrl_demorl.models.normalizer import Normalizer
from torchrl_demorl.models.termination import TerminationFn, get_termination_fn
from torchrl_demorl.validation import check_bool, check_finite, check_int, key_name

PROPAGATIONS = ("ts1", "expectation", "member")


class WorldModel(TensorDictModuleBase):
    """``(observation, action) -> (next observation, reward, terminated)``.

    The ensemble predicts normalised ``[delta_observation, reward]`` from
    normalised ``[observation, action]``; both normalisers are fitted on real
    data by :class:`~torchrl_demorl.models.training.WorldModelTrainer` and
    live in this module's ``state_dict`` together with the elites.
    ``terminated`` comes from a known termination function of the task
    (see :func:`~torchrl_demorl.models.termination.get_termination_fn`).

    Propagation (how a sample is drawn, chosen by ``propagation``):

    - ``"ts1"`` (default): every trajectory keeps one random elite for the
      whole rollout (PETS' TS1). The elite slot (``0..num_elites-1``) is read
      from ``member_key`` in the input TensorDict; it is drawn (balanced over
      elites) and written there when absent, so re-feeding the same
      TensorDict keeps the members. Inputs are laid out as
      ``[num_elites, ceil(N / num_elites)]`` so each input goes through its
      own member only: a step costs one member forward per input.
    - ``"expectation"``: the mean of the elites' predicted means
      (deterministic; ``sample`` is ignored).
    - ``"member"``: always member ``member`` (any member, elite or not).

    With ``sample=True`` the next state is drawn from the member's Gaussian
    (``mean + std * eps``, MBPO's default for imagined data); otherwise the
    mean is used. Randomness comes from ``generator`` when given, so rollouts
    are reproducible.

    Args:
        ensemble: the probabilistic ensemble; ``in_features`` must equal
            ``observation_dim + action_dim`` and ``out_features``
            ``observation_dim + 1``.

    Keyword Args:
        observation_dim: size of the observation vector.
        action_dim: size of the action vector.
        termination_fn: env id (e.g. ``"Hopper-v5"``), a callable
            ``(obs, action, next_obs) -> bool[..., 1]``, or ``None`` (never
            terminates).
        propagation: ``"ts1"``, ``"expectation"`` or ``"member"``.
        member: member index for ``propagation="member"``.
        sample: sample from the predicted Gaussian instead of using its mean.
        generator: optional ``torch.Generator`` for members and noise.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> ens = ProbabilisticEnsemble(3 + 1, 3 + 1, num_members=4, num_elites=2, hidden_features=16)
        >>> wm = WorldModel(ens, observation_dim=3, action_dim=1, termination_fn="Pendulum-v1")
        >>> td = TensorDict({"observation": torch.randn(6, 3), "action": torch.randn(6, 1)}, [6])
        >>> td = wm(td)
        >>> td["next", "observation"].shape, td["next", "reward"].shape, td["next", "terminated"].dtype
        (torch.Size([6, 3]), torch.Size([6, 1]), torch.bool)
        >>> td["model_member"].shape  # elite slot drawn per trajectory
        torch.Size([6])
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read and written by :class:`WorldModel` (rename with ``set_keys``).

        Attributes:
            observation: input observation.
            action: input action.
            next_observation: predicted next observation.
            reward: predicted reward.
            terminated: predicted termination flag.
            member: per-trajectory elite slot (TS1).
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")
        terminated: NestedKey = ("next", "terminated")
        member: NestedKey = "model_member"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        ensemble: ProbabilisticEnsemble,
        *,
        observation_dim: int,
        action_dim: int,
        termination_fn: str | TerminationFn | None = None,
        propagation: str = "ts1",
        member: int | None = None,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(ensemble, ProbabilisticEnsemble):
            raise TypeError(
                f"ensemble must be a ProbabilisticEnsemble, got {type(ensemble).__name__}"
            )
        observation_dim = check_int("observation_dim", observation_dim, 1)
        action_dim = check_int("action_dim", action_dim, 1)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {generator!r}")
        if ensemble.in_features != observation_dim + action_dim:
            raise ValueError(
                f"ensemble.in_features={ensemble.in_features} != observation_dim + action_dim "
                f"= {observation_dim} + {action_dim}"
            )
        if ensemble.out_features != observation_dim + 1:
            raise ValueError(
                f"ensemble.out_features={ensemble.out_features} != observation_dim + 1 "
                f"= {observation_dim + 1} (delta observation and reward)"
            )
        self.ensemble = ensemble
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        device = ensemble.elites.device
        # the ensemble's dtype: a float64 ensemble predicts (and is fitted) in float64
        dtype = ensemble.max_logvar.dtype
        self.input_normalizer = Normalizer(observation_dim + action_dim, device=device, dtype=dtype)
        self.target_normalizer = Normalizer(observation_dim + 1, device=device, dtype=dtype)
        self.termination_fn = get_termination_fn(termination_fn)
        self._check_termination_fits(termination_fn, device, dtype)
        self.sample = check_bool("sample", sample)
        self.generator = generator
        self.set_propagation(propagation, member=member)
        self._tensor_keys = self._AcceptedKeys()
        self._refresh_keys()

    def _check_termination_fits(self, given, device, dtype) -> None:
        """One call on a zero transition: a rule of another task (``"Hopper-v5"`` on a
        3-feature model) is refused here, naming both, not at the first prediction."""
        if self.termination_fn is None or not isinstance(given, str):
            return  # a user's callable may need real states; it is checked at its first call
        obs = torch.zeros(1, self.observation_dim, device=device, dtype=dtype)
        act = torch.zeros(1, self.action_dim, device=device, dtype=dtype)
        try:
            self.termination_fn(obs, act, obs)
        except ValueError as err:
            raise ValueError(
                f"termination_fn={given!r} does not fit this world model (observation_dim="
                f"{self.observation_dim}): {err}"
            ) from None

    # -- keys -------------------------------------------------------------
    @property
    def tensor_keys(self) -> _AcceptedKeys:
        return self._tensor_keys

    def set_keys(self, **kwargs: NestedKey) -> WorldModel:
        """Rename keys (see :class:`WorldModel._AcceptedKeys`)."""
        valid = set(self._AcceptedKeys.__dataclass_fields__)
        for key, value in kwargs.items():
            check_choice("world model key", key, valid)
            setattr(self._tensor_keys, key, value)
        self._refresh_keys()
        return self

    def _refresh_keys(self) -> None:
        k = self._tensor_keys
        self.in_keys = [k.observation, k.action]
        self.out_keys = [k.next_observation, k.reward, k.terminated]

    # -- configuration ----------------------------------------------------
    def set_propagation(self, propagation: str, *, member: int | None = None) -> None:
        """Change how samples are propagated (see class docstring)."""
        check_choice("propagation", propagation, PROPAGATIONS)
        if propagation == "member":
            num = self.ensemble.num_members
            integral = isinstance(member, numbers.Integral) and not isinstance(member, bool)
            if not integral or not 0 <= member < num:
                raise ValueError(
                    f"propagation='member' needs an integer member in [0, {num}), got {member!r}"
                )
            member = int(member)
        self.propagation = propagation
        self.member = member

    @property
    def device(self) -> torch.device:
        return self.ensemble.elites.device

    def draw_members(self, batch_shape: torch.Size | tuple[int, ...]) -> Tensor:
        """Elite slots for a batch of trajectories, balanced over elites.

        Slot ``i`` of a random permutation goes to elite ``i % num_elites``, so
        every elite serves ``N / num_elites`` trajectories (up to one) and the
        TS1 layout needs no padding when ``N`` is a multiple of the elites.
        """
        n = int(torch.Size(batch_shape).numel())
        perm = torch.randperm(n, device=self.device, generator=self.generator)
        return (perm % self.ensemble.num_elites).reshape(batch_shape)

    # -- prediction -------------------------------------------------------
    def _check_inputs(self, observation: Tensor, action: Tensor) -> None:
        if not isinstance(observation, Tensor) or not isinstance(action, Tensor):
            raise TypeError(
                "WorldModel expects observation and action tensors, got "
                f"{type(observation).__name__} and {type(action).__name__}"
            )
        if observation.shape[-1] != self.observation_dim or action.shape[-1] != self.action_dim:
            raise ValueError(
                f"WorldModel expects observation [..., {self.observation_dim}] and action "
                f"[..., {self.action_dim}], got {tuple(observation.shape)} and "
                f"{tuple(action.shape)}"
            )
        if observation.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"observation and action batch shapes differ: {tuple(observation.shape[:-1])} "
                f"vs {tuple(action.shape[:-1])}"
            )

    def _check_member_slot(self, slot: Tensor, batch_shape: torch.Size) -> None:
        """Elite slots read from a tensordict: integers in ``[0, num_elites)``, one per input."""
        num_elites = self.ensemble.num_elites
        k = self._tensor_keys.member
        if slot.is_floating_point() or slot.is_complex() or slot.dtype == torch.bool:
            raise ValueError(f"{k!r} must hold integer elite slots, got dtype {slot.dtype}")
        if slot.shape != batch_shape:
            raise ValueError(
                f"{k!r} must hold one elite slot per input, shape {tuple(batch_shape)}; "
                f"got {tuple(slot.shape)}"
            )
        if slot.numel() and not bool(((slot >= 0) & (slot < num_elites)).all()):
            raise ValueError(
                f"{k!r} holds elite slots outside [0, {num_elites}) (the slot indexes the "
                f"elites, not the members): got min {int(slot.min())}, max {int(slot.max())}"
            )

    def _ts1_forward(self, x: Tensor, slot: Tensor) -> tuple[Tensor, Tensor]:
        """Each flat input through its own elite: ``[E, ceil(N/E)]`` layout."""
        num_elites = self.ensemble.num_elites
        n = x.shape[0]
        if n < num_elites:
            # Fewer inputs than elites (online planning from one state): one slot each,
            # rather than a mostly empty [E, 1] layout that reads every elite's weights.
            mean, logvar = self.ensemble(x.unsqueeze(1), members=self.ensemble.elites[slot])
            return mean.squeeze(1), logvar.squeeze(1)
        members = self.ensemble.elites
        if bool((slot == slot[0]).all()) and int(slot[0]) >= 0:
            # one elite serves every input (a planner's candidates of one start state scored
            # on that state's elite): a plain forward through it, no layout (and no bincount)
            mean, logvar = self.ensemble(x.unsqueeze(0), members=members[slot[:1]])
            return mean[0], logvar[0]
        counts = torch.bincount(slot, minlength=num_elites)
        used = counts.nonzero().squeeze(-1)
        if used.numel() < num_elites:
            # Some elites serve no input (e.g. a planner scoring all candidates of a start
            # state on that state's elite): lay out the used ones only, not empty slices.
            remap = torch.full_like(counts, -1)
            remap[used] = torch.arange(used.numel(), device=x.device)
            slot, counts, members = remap[slot], counts[used], members[used]
        order = torch.argsort(slot, stable=True)
        sorted_slot = slot[order]
        starts = counts.cumsum(0) - counts
        column = torch.arange(n, device=x.device) - starts[sorted_slot]
        width = int(counts.max())
        layout = x.new_zeros(members.numel(), width, x.shape[-1])
        layout[sorted_slot, column] = x[order]
        mean, logvar = self.ensemble(layout, members=members)
        out_mean = torch.empty(n, mean.shape[-1], device=x.device, dtype=mean.dtype)
        out_logvar = torch.empty_like(out_mean)
        out_mean[order] = mean[sorted_slot, column]
        out_logvar[order] = logvar[sorted_slot, column]
        return out_mean, out_logvar

    def predict(
        self,
        observation: Tensor,
        action: Tensor,
        *,
        member_slot: Tensor | None = None,
        propagation: str | None = None,
        sample: bool | None = None,
        noise: Tensor | None = None,
        check_inputs: bool = True,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Next observation, reward ``[..., 1]`` and terminated ``[..., 1]``.

        NaN/inf inputs are refused (:class:`~torchrl_demorl.validation.NonFiniteError`): the
        model would return NaN predictions with ``terminated=False``.

        Args:
            observation: ``[..., observation_dim]``.
            action: ``[..., action_dim]`` with the same leading shape.
            member_slot: elite slot per trajectory (``propagation="ts1"``);
                drawn when ``None``.
            propagation: overrides the module's propagation for this call.
            sample: overrides the module's ``sample`` for this call (``False``:
                the member's mean, a deterministic estimate).
            noise: standard-normal noise ``[..., observation_dim + 1]`` to use
                instead of drawing it (common random numbers across calls).
            check_inputs: ``False`` skips the finiteness check (one ``isfinite().all()``
                per input): the model env's hot path, whose callers check what it yields.

        Examples:
            >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=8)
            >>> wm = WorldModel(ens, observation_dim=3, action_dim=1)
            >>> obs, act = torch.randn(5, 3), torch.randn(5, 1)
            >>> slot = torch.zeros(5, dtype=torch.long)
            >>> a = wm.predict(obs, act, member_slot=slot, sample=False)[0]
            >>> b = wm.predict(obs, act, member_slot=slot, noise=torch.zeros(5, 4))[0]
            >>> torch.equal(a, b)
            True
            >>> wm.predict(obs.index_fill(1, torch.tensor([0]), float("nan")), act)
            Traceback (most recent call last):
            ...
            torchrl_demorl.validation.NonFiniteError: non-finite values in the inputs of WorldModel.predict: observation (5 NaN, 0 inf of 15)
        """
        self._check_inputs(observation, action)
        if check_inputs:
            check_finite(
                "the inputs of WorldModel.predict", {"observation": observation, "action": action}
            )
        propagation = self.propagation if propagation is None else propagation
        if propagation not in PROPAGATIONS:
            check_choice("propagation", propagation, PROPAGATIONS)
        sample = self.sample if sample is None else sample
        batch_shape = observation.shape[:-1]
        dtype = self.input_normalizer.mean.dtype
        observation, action = observation.to(dtype), action.to(dtype)
        x = torch.cat([observation, action], -1).reshape(-1, self.observation_dim + self.action_dim)
        x = self.input_normalizer.normalize(x)
        if propagation == "ts1":
            if member_slot is None:
                member_slot = self.draw_members(batch_shape)
            mean, logvar = self._ts1_forward(x, member_slot.reshape(-1))
        elif propagation == "member":
            members = torch.tensor([self.member], device=x.device)
            mean, logvar = self.ensemble(x, members=members)
            mean, logvar = mean[0], logvar[0]
        else:  # expectation
            mean, _ = self.ensemble(x, members=self.ensemble.elites)
            mean, logvar = mean.mean(0), None
        if sample and logvar is not None:
            if noise is None:
                noise = torch.randn(
                    mean.shape, device=mean.device, dtype=mean.dtype, generator=self.generator
                )
            else:
                if noise.numel() != mean.numel() or noise.shape[-1] != mean.shape[-1]:
                    raise ValueError(
                        f"noise must be [..., {mean.shape[-1]}] like the inputs' batch "
                        f"{tuple(batch_shape)}, got {tuple(noise.shape)}"
                    )
                noise = noise.reshape(mean.shape).to(mean)
            mean = mean + noise * torch.exp(0.5 * logvar)
        target = self.target_normalizer.denormalize(mean).reshape(*batch_shape, mean.shape[-1])
        next_observation = observation + target[..., :-1]
        reward = target[..., -1:]
        terminated = self.termination_fn(observation, action, next_observation)
        if tuple(terminated.shape) != (*batch_shape, 1):
            raise ValueError(
                f"the termination function must return [..., 1] for inputs of batch "
                f"{tuple(batch_shape)}, i.e. {(*batch_shape, 1)}; it returned "
                f"{tuple(terminated.shape)}"
            )
        return next_observation, reward, terminated.to(torch.bool)

    def predict_elites(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Every elite's mean prediction at the same inputs, in one batched forward.

        What the elite mean (``propagation="expectation"``) averages, kept apart so that
        callers can measure the elites' disagreement (e.g. MOPO's penalty, see
        :class:`~torchrl_demorl.collectors.Pessimistic`).

        Args:
            observation: ``[..., observation_dim]``.
            action: ``[..., action_dim]`` with the same leading shape.

        Returns:
            next observations ``[num_elites, ..., observation_dim]`` and rewards
            ``[num_elites, ..., 1]`` (mean predictions, no sampling).

        Examples:
            >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=8)
            >>> wm = WorldModel(ens, observation_dim=3, action_dim=1)
            >>> obs, act = torch.randn(5, 3), torch.randn(5, 1)
            >>> nxt, rew = wm.predict_elites(obs, act)
            >>> nxt.shape, rew.shape
            (torch.Size([2, 5, 3]), torch.Size([2, 5, 1]))
            >>> mean = wm.predict(obs, act, propagation="expectation")[1]
            >>> torch.allclose(rew.mean(0), mean, atol=1e-6)
            True
        """
        self._check_inputs(observation, action)
        # NaN/inf in, NaN labels out (EliteMean, Pessimistic): refused as forward refuses them
        check_finite("the inputs of predict_elites", {"observation": observation, "action": action})
        batch_shape = observation.shape[:-1]
        dtype = self.input_normalizer.mean.dtype
        observation, action = observation.to(dtype), action.to(dtype)
        x = torch.cat([observation, action], -1).reshape(-1, self.observation_dim + self.action_dim)
        mean, _ = self.ensemble(self.input_normalizer.normalize(x), members=self.ensemble.elites)
        target = self.target_normalizer.denormalize(mean)
        target = target.reshape(mean.shape[0], *batch_shape, mean.shape[-1])
        return observation + target[..., :-1], target[..., -1:]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Predict ``next`` observation, reward and terminated for ``tensordict``'s inputs.

        Non-finite inputs are refused (:class:`~torchrl_demorl.validation.NonFiniteError`
        naming the key): the model would return NaN predictions with
        ``terminated=False``. The check is one per call (as in :meth:`predict`).

        Examples:
            >>> from tensordict import TensorDict
            >>> ens = ProbabilisticEnsemble(4, 4, num_members=3, num_elites=2, hidden_features=8)
            >>> wm = WorldModel(ens, observation_dim=3, action_dim=1)
            >>> obs = torch.tensor([[0.0, float("nan"), 0.0]])
            >>> wm(TensorDict({"observation": obs, "action": torch.zeros(1, 1)}, [1]))
            Traceback (most recent call last):
            ...
            torchrl_demorl.validation.NonFiniteError: non-finite values in the WorldModel inputs: observation (1 NaN, 0 inf of 3)
        """
        k = self._tensor_keys
        missing = [key for key in (k.observation, k.action) if key not in tensordict.keys(True)]
        if missing:
            raise KeyError(
                f"WorldModel needs keys {[k.observation, k.action]}, missing {missing}; "
                f"present: {sorted(map(str, tensordict.keys(True, True)))}"
            )
        observation = tensordict.get(k.observation)
        action = tensordict.get(k.action)
        self._check_inputs(observation, action)
        check_finite(
            "the WorldModel inputs",
            {key_name(k.observation): observation, key_name(k.action): action},
        )
        member_slot = None
        if self.propagation == "ts1":
            member_slot = tensordict.get(k.member, None)
            if member_slot is None:
                member_slot = self.draw_members(observation.shape[:-1])
                tensordict.set(k.member, member_slot)
            else:
                self._check_member_slot(member_slot, observation.shape[:-1])
        next_obs, reward, terminated = self.predict(
            observation, action, member_slot=member_slot, check_inputs=False
        )  # checked above, naming the keys
        tensordict.set(k.next_observation, next_obs)
        tensordict.set(k.reward, reward)
        tensordict.set(k.terminated, terminated)
        return tensordict
