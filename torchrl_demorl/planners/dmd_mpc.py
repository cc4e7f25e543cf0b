"""DMD-MPC planner (Wagener et al. 2019) with the policy shift of M-DeMoRL.

The planner is a TorchRL :class:`~torchrl.modules.planners.MPCPlannerBase`:
called on a tensordict of start states it writes the first action of the
optimised control sequence (online MPC, usable as the policy of
``env.rollout`` or of a :class:`~torchrl.collectors.Collector`), and
:meth:`DMDMPCPlanner.plan_rollout` returns the whole optimised sequence rolled
out on the model, the transitions M-DeMoRL pushes to ``D_MPC``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.planners.common import (
    MPCPlannerBase,
    _mask_post_done_reward,
    _planning_done_keys,
)

from torchrl_demorl._utils import check_choice, valid_until_done
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility

__all__ = ["DMDMPCPlanner"]

_SHIFTS = ("policy", "previous", "zero")
_STD_SOURCES = ("fixed", "policy")
_PREVIOUS_FILLS = ("repeat", "zero")


class DMDMPCPlanner(MPCPlannerBase):
    r"""Dynamic-mirror-descent MPC over a model env, with M-DeMoRL's policy shift.

    One planning round at start states ``x_{t,0}`` (batch ``[*B]``):

    1. **Shift** ``Phi_t`` gives the prior mean ``mu~_t`` (``[*B, H, *action_shape]``):

       - ``"policy"`` (M-DeMoRL): ``mu~_{t,h} = pi(x_{t,h})`` along the model
         rollout of the policy itself from ``x_{t,0}`` (closed loop, one
         nominal rollout per start state, deterministic policy:
         :class:`~torchrl.envs.utils.ExplorationType` ``DETERMINISTIC``, or
         sampled with ``sample_shift=True``);
       - ``"previous"`` (classical DMD-MPC): the previous round's mean
         shifted by one step, its last step repeated (``previous_fill="repeat"``)
         or zero; zeros on the first round, after :meth:`reset`, when the batch
         shape changes, and for entries whose ``"is_init"`` flag is set (every
         call, :meth:`planning` or :meth:`plan_rollout`, is one round);
       - ``"zero"``: zeros (projected on the action bounds).

    2. **Sample** ``M = num_candidates`` sequences ``U_i ~ N(mu~, diag(sigma^2))``
       projected on the action bounds; the last ``num_policy_candidates`` of
       them are instead the policy's own closed-loop actions (sampled with
       ``ExplorationType.RANDOM``) along their model rollout.
    3. **Score** ``C_i = sum_h gamma^h r_h + gamma^H V(x_H)``, rewards after the
       first predicted ``done`` masked with TorchRL's ``_mask_post_done_reward``
       and the terminal value dropped for trajectories that are done.
    4. **DMD step** ``g = sum_i w_i U_i`` with ``w = utility(C)``, then
       ``mu = (1 - alpha) mu~ + alpha g``; with ``covariance_step = beta > 0``
       also ``sigma^2 = (1 - beta) sigma^2 + beta sum_i w_i (U_i - g)^2``.
       Steps 2-4 repeat ``optim_steps`` times, each re-centred on the new mean.

    All of it runs over the ``[*B, M]`` batch at once: one step loop of ``H``
    ``env.step`` calls per optimisation step, after one ``env.reset`` of the
    expanded candidate batch (so that a model env can draw per-trajectory
    state, e.g. an ensemble member, in its reset).

    Choices where the paper is silent or vague:

    - ``alpha`` has no default (the paper leaves it open); with ``alpha = 0``
      and the policy shift the planner returns the policy's own action and
      :meth:`plan_rollout` the policy's own closed-loop rollout (MBPO) without
      sampling any candidate.
    - The optimised sequence is rolled out open loop from the same reset
      tensordict as the nominal policy rollout, so that it meets the same
      per-trajectory model state (e.g. the same ensemble member).
    - ``Sigma`` is diagonal, fixed (``action_std``, default a quarter of the
      action range) or read from the policy's ``"scale"`` output along the
      nominal rollout (``std_source="policy"``; for tanh-squashed actors this
      is the pre-squash scale, an approximation; ``action_std`` then
      multiplies it). It restarts from that value every round.
    - The paper's return-weighted elite mean is ill-defined for negative
      returns; the default :class:`CEMEliteUtility` uses a shift-invariant
      margin weighting (see there).
    - Memory cap: with ``max_batch_elements`` the start states are split into
      chunks of ``max(1, max_batch_elements // M)``. The Gaussian noise and the
      candidate reset are drawn for the whole batch before the split, so
      results do not depend on the chunking as long as the model's step and
      the policy are deterministic given the reset tensordict (randomness
      drawn inside ``env.step`` or by a stochastic policy comes from torch's
      global RNG in chunk order). The cap therefore bounds the model passes
      and rollout tensordicts, not the ``N x M x H x A`` noise nor the
      ``[N, M]`` reset tensordict, which are held whole for one step.
    - The Gaussian noise comes from ``generator`` (or torch's global RNG) as one
      ``randn((N, M - num_policy_candidates, H, *action_shape))`` per
      optimisation step, ``N`` the flattened number of start states.

    Args:
        env: the model env (:class:`~torchrl.envs.model_based.ModelBasedEnvBase`,
            batch-unlocked, ``Bounded`` action spec).
        horizon: planning horizon ``H >= 1``; may be reassigned later
            (``planner.horizon = 15``), e.g. by a horizon schedule.
        alpha: DMD step size in ``[0, 1]``.
        policy: optional module reading the observation and writing
            ``"action"`` (e.g. SAC's ``ProbabilisticActor``); needed by
            ``shift="policy"``, ``std_source="policy"`` and policy candidates.
        value: optional module reading the observation and writing
            ``"state_value"`` ``[..., 1]``, the terminal term ``gamma^H V(x_H)``.
        num_candidates: ``M``, candidate sequences per start state.
        utility: the weighting rule (:class:`CEMEliteUtility` or
            :class:`MPPIUtility`); default ``CEMEliteUtility(elite_fraction=0.1)``.
        shift: ``"policy"``, ``"previous"`` or ``"zero"``.
        action_std: std of the sampling distribution, a float or a tensor
            broadcastable to ``[H, *action_shape]``.
        std_source: ``"fixed"`` or ``"policy"``.
        optim_steps: DMD iterations per round.
        gamma: discount in ``(0, 1]``.
        num_policy_candidates: how many of the ``M`` candidates follow the policy
            closed loop.
        covariance_step: step size ``beta`` in ``[0, 1]`` of the covariance
            update (``0``: fixed covariance).
        previous_fill: how ``shift="previous"`` fills the last step: ``"repeat"``
            or ``"zero"``.
        sample_shift: draw the policy's actions along its nominal rollout
            (``ExplorationType.RANDOM``) instead of taking its mean, the paper's
            footnote for stochastic policies (``mu~_{t,h} ~ pi(x_{t,h})``). The
            imagined data then keeps the policy's exploration noise, and with
            ``alpha = 0`` ``plan_rollout`` is MBPO's stochastic policy rollout.
        max_batch_elements: cap on start states x candidates per model pass.
        generator: ``torch.Generator`` (on the env's device) for the noise.
        device: device of the planner; defaults to the env's.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.planners import DMDMPCPlanner
        >>> env = PendulumDynamicsEnv()
        >>> planner = DMDMPCPlanner(env=env, horizon=10, alpha=1.0, shift="previous",
        ...     num_candidates=64, generator=torch.Generator().manual_seed(0))
        >>> td = TensorDict({"observation": torch.tensor([[-1.0, 0.0, 0.0]] * 3)}, [3])
        >>> planner(td)["action"].shape
        torch.Size([3, 1])
        >>> data, stats = planner.plan_rollout(td, return_stats=True)
        >>> data.batch_size, data["next", "reward"].shape, stats["plan_return"].shape
        (torch.Size([3, 10]), torch.Size([3, 10, 1]), torch.Size([3]))
        >>> env.rollout(4, planner).batch_size  # as the policy of a rollout
        torch.Size([4])
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the planner reads or writes (rename with :meth:`set_keys`).

        Attributes:
            action: action key of the env, and the key the planner writes.
            reward: reward key of the env (read under ``"next"``).
            state_value: output key of ``value``.
            scale: policy output read by ``std_source="policy"``.
            is_init: optional input flag (TorchRL's ``InitTracker``) that resets
                the ``"previous"`` shift for the flagged entries.
            valid: bool ``[*B, H]`` key of :meth:`plan_rollout`'s output, ``False``
                after the first predicted ``done``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        state_value: NestedKey = "state_value"
        scale: NestedKey = "scale"
        is_init: NestedKey = "is_init"
        valid: NestedKey = "valid"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        *,
        env: ModelBasedEnvBase,
        horizon: int,
        alpha: float,
        policy: TensorDictModuleBase | None = None,
        value: TensorDictModuleBase | None = None,
        num_candidates: int = 100,
        utility: DMDUtility | None = None,
        shift: str = "policy",
        action_std: float | torch.Tensor | None = None,
        std_source: str = "fixed",
        optim_steps: int = 1,
        gamma: float = 0.99,
        num_policy_candidates: int = 0,
        covariance_step: float = 0.0,
        previous_fill: str = "repeat",
        sample_shift: bool = False,
        max_batch_elements: int | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        check_choice("shift", shift, _SHIFTS)
        check_choice("std_source", std_source, _STD_SOURCES)
        check_choice("previous_fill", previous_fill, _PREVIOUS_FILLS)
        _check_int("horizon", horizon, 1)
        _check_int("num_candidates", num_candidates, 1)
        _check_int("optim_steps", optim_steps, 1)
        _check_int("num_policy_candidates", num_policy_candidates, 0)
        if num_policy_candidates > num_candidates:
            raise ValueError(
                f"num_policy_candidates must lie in [0, num_candidates={num_candidates}]; "
                f"got {num_policy_candidates}"
            )
        if max_batch_elements is not None:
            _check_int("max_batch_elements", max_batch_elements, 1)
        _check_range("alpha", alpha, 0.0, 1.0)
        _check_range("covariance_step", covariance_step, 0.0, 1.0)
        if not 0.0 < float(gamma) <= 1.0:
            raise ValueError(f"gamma must lie in (0, 1]; got {gamma!r}")
        if policy is None:
            needs = [
                why
                for why, bad in (
                    ("shift='policy'", shift == "policy"),
                    ("std_source='policy'", std_source == "policy"),
                    ("num_policy_candidates > 0", num_policy_candidates > 0),
                )
                if bad
            ]
            if needs:
                raise ValueError(
                    f"{' and '.join(needs)} needs a policy; pass policy= or use "
                    "shift='previous' or 'zero', std_source='fixed', num_policy_candidates=0"
                )
        if utility is None:
            utility = CEMEliteUtility(elite_fraction=0.1)
        if not callable(utility):
            raise ValueError(f"utility must be a callable DMDUtility; got {utility!r}")

        super().__init__(env=env)
        self.tensor_keys = self._AcceptedKeys(action=env.action_key, reward=env.reward_key)
        self.policy = policy
        self.value = value
        self._horizon = int(horizon)
        self.alpha = float(alpha)
        self.num_candidates = int(num_candidates)
        self.num_policy_candidates = int(num_policy_candidates)
        self.utility = utility
        self.shift = shift
        self.std_source = std_source
        self.optim_steps = int(optim_steps)
        self.gamma = float(gamma)
        self.covariance_step = float(covariance_step)
        self.previous_fill = previous_fill
        self.sample_shift = bool(sample_shift)
        self.max_batch_elements = max_batch_elements
        self.generator = generator

        spec = self.action_spec
        low, high = getattr(spec, "low", None), getattr(spec, "high", None)
        if low is None:  # unbounded spec: nothing to project on
            low = torch.full(spec.shape, -math.inf, dtype=spec.dtype)
            high = torch.full(spec.shape, math.inf, dtype=spec.dtype)
        self.register_buffer("_low", low.clone())
        self.register_buffer("_high", high.clone())
        if action_std is None:
            # a quarter of the range, 1 for Pendulum's [-2, 2]; 1 where unbounded
            default = (high - low) / 4
            action_std = torch.where(torch.isfinite(default), default, torch.ones_like(default))
            if std_source == "policy":
                action_std = torch.ones_like(default)
        action_std = torch.as_tensor(action_std, dtype=spec.dtype, device=low.device).clone()
        # kept as given (not expanded) so that the horizon can change later
        self._check_std_shape(action_std, self._horizon)
        if (action_std <= 0).any():
            raise ValueError("action_std must be > 0")
        self.register_buffer("action_std", action_std)
        self._done_keys = _planning_done_keys(env)
        self._prev_mean: torch.Tensor | None = None
        self._prev_batch_size: torch.Size | None = None
        self.to(env.device if device is None else device)

    # ------------------------------------------------------------------ keys / state
    @property
    def horizon(self) -> int:
        """Planning horizon ``H``; may be reassigned between rounds (e.g. by a schedule).

        A new horizon forgets the ``"previous"`` shift's mean.

        Examples:
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=5, alpha=1.0, shift="zero")
            >>> planner.horizon = 15
            >>> planner.horizon
            15
        """
        return self._horizon

    @horizon.setter
    def horizon(self, value: int) -> None:
        _check_int("horizon", value, 1)
        self._check_std_shape(self.action_std, value)
        if value != self._horizon:
            self.reset()
        self._horizon = int(value)

    def _check_std_shape(self, action_std: torch.Tensor, horizon: int) -> None:
        target = [horizon, *self.action_spec.shape]
        try:
            ok = torch.broadcast_shapes(action_std.shape, torch.Size(target)) == torch.Size(target)
        except RuntimeError:
            ok = False
        if not ok:
            raise ValueError(
                f"action_std must broadcast to [horizon, *action_shape] = {target}; "
                f"got shape {list(action_std.shape)}"
            )

    def set_keys(self, **kwargs) -> None:
        """Rename tensordict keys (see :class:`DMDMPCPlanner._AcceptedKeys`).

        Examples:
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="zero")
            >>> planner.set_keys(state_value="soft_value")
            >>> planner.tensor_keys.state_value
            'soft_value'
        """
        for key, value in kwargs.items():
            if key not in self._AcceptedKeys.__dataclass_fields__:
                raise ValueError(
                    f"{key} is not an accepted tensordict key; accepted keys: "
                    f"{sorted(self._AcceptedKeys.__dataclass_fields__)}"
                )
            if value is None:
                value = getattr(self.default_keys(), key)
            setattr(self.tensor_keys, key, value)
        self.out_keys = [self.tensor_keys.action]

    def reset(self) -> None:
        """Forget the previous round's mean (``shift="previous"``), e.g. at an episode start.

        Examples:
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="previous")
            >>> planner.reset()
        """
        self._prev_mean = None
        self._prev_batch_size = None

    # ------------------------------------------------------------------ public API
    def planning(self, td: TensorDictBase) -> torch.Tensor:
        """First action of the optimised mean, ``[*B, *action_shape]`` (one planning round).

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=5, alpha=1.0,
            ...     shift="zero", num_candidates=32)
            >>> planner.planning(TensorDict({"observation": torch.tensor([1.0, 0.0, 0.0])})).shape
            torch.Size([1])
        """
        mean = self._plan(td, rollout=False)["mean"]
        return mean.select(-1 - self.action_spec.ndim, 0)

    def plan_rollout(
        self, td: TensorDictBase, *, return_stats: bool = False
    ) -> TensorDictBase | tuple[TensorDictBase, TensorDictBase]:
        """Optimise from the start states in ``td`` and roll the result out on the model.

        Args:
            td: start states, any batch shape ``[*B]``, holding the observation.
            return_stats: also return the per-start-state statistics.

        Returns:
            The transitions ``[*B, H]`` with TorchRL's keys (``observation``,
            ``action``, ``("next", "observation")``, ``("next", "reward")``,
            ``("next", "terminated")``, ``("next", "done")``, any state key of
            the model env) and ``"valid"`` (``False`` after the first predicted
            ``done``: those are not real transitions). With ``return_stats``
            also a tensordict ``[*B]`` with ``"plan_return"`` (model score of
            the optimised sequence, terminal value included), ``"policy_return"``
            (same score of the policy's own nominal rollout, NaN without a
            policy) and ``"improvement"`` (their difference).

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from tensordict.nn import TensorDictModule
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> env = PendulumDynamicsEnv()
            >>> policy = TensorDictModule(  # a damping controller
            ...     lambda obs: (-0.5 * obs[..., 2:]).clamp(-2, 2),
            ...     in_keys=["observation"], out_keys=["action"])
            >>> mbpo = DMDMPCPlanner(env=env, policy=policy, horizon=5, alpha=0.0)
            >>> td = TensorDict({"observation": torch.tensor([0.0, 1.0, 1.0])}, [])
            >>> data, stats = mbpo.plan_rollout(td, return_stats=True)
            >>> own = env.rollout(5, policy, auto_reset=False, tensordict=env.reset(td.clone()))
            >>> torch.equal(data["next", "observation"], own["next", "observation"])
            True
            >>> stats["improvement"]
            tensor(0.)
        """
        out = self._plan(td, rollout=True)
        if return_stats:
            return out["rollout"], out["stats"]
        return out["rollout"]

    # ------------------------------------------------------------------ internals
    @torch.no_grad()
    def _plan(self, td: TensorDictBase, *, rollout: bool) -> dict:
        batch_size = td.batch_size
        obs_keys = list(self.env.observation_spec.keys(True, True))
        start = td.select(*obs_keys).reshape(-1).to(self.env.device).clone()
        n = start.shape[0]
        act_shape = self.action_spec.shape
        horizon = self.horizon
        need_nominal = self.policy is not None and (
            self.shift == "policy" or self.std_source == "policy" or rollout
        )

        # one reset per start state, shared by the nominal and the final rollout
        td0 = self.env.reset(start.clone()) if (need_nominal or rollout) else None
        nominal = nominal_scale = None
        if need_nominal:
            nominal, nominal_scale = self._unroll_policy(td0)

        # --- shift: the prior mean mu~
        if self.shift == "policy":
            mean = nominal.get(self.tensor_keys.action)
        elif self.shift == "previous":
            mean = self._previous_mean(td, batch_size, n)
        else:
            mean = self._project(
                torch.zeros(n, horizon, *act_shape, device=self._low.device, dtype=self._low.dtype)
            )

        std = self.action_std.expand(horizon, *act_shape).expand(n, horizon, *act_shape)
        if self.std_source == "policy":
            if nominal_scale is None:
                raise ValueError(
                    f"std_source='policy' needs the policy to write "
                    f"{self.tensor_keys.scale!r} (e.g. a ProbabilisticActor's 'scale')"
                )
            std = std * nominal_scale

        skip = self.alpha == 0.0 and self.shift == "policy"
        if not skip:
            mean = self._optimise(start, mean, std)

        if self.shift == "previous":
            self._prev_mean = mean
            self._prev_batch_size = batch_size

        out_device = td.device if td.device is not None else self.env.device
        out = {"mean": mean.reshape(*batch_size, horizon, *act_shape).to(out_device)}
        if rollout:
            if skip:
                traj = nominal  # the policy's own closed-loop rollout (MBPO)
            else:
                traj = self._unroll(td0, lambda _, h: mean[:, h])
            plan_return = self._score(traj)
            if skip:
                policy_return = plan_return
            elif nominal is not None:
                policy_return = self._score(nominal)
            else:
                policy_return = torch.full_like(plan_return, math.nan)
            traj.set(self.tensor_keys.valid, self._valid_mask(traj))
            stats = TensorDict(
                {
                    "plan_return": plan_return,
                    "policy_return": policy_return,
                    "improvement": plan_return - policy_return,
                },
                batch_size=[n],
            )
            out["rollout"] = traj.reshape(*batch_size, horizon).to(out_device)
            out["stats"] = stats.reshape(batch_size).to(out_device)
        return out

    def _previous_mean(self, td: TensorDictBase, batch_size: torch.Size, n: int) -> torch.Tensor:
        act_shape = self.action_spec.shape
        zeros = self._project(
            torch.zeros(n, self.horizon, *act_shape, device=self._low.device, dtype=self._low.dtype)
        )
        prev = self._prev_mean
        if prev is None or self._prev_batch_size != batch_size:
            return zeros
        tail = prev[:, -1:] if self.previous_fill == "repeat" else zeros[:, -1:]
        shifted = torch.cat([prev[:, 1:], tail], dim=1)
        is_init = td.get(self.tensor_keys.is_init, None)
        if is_init is not None:
            is_init = is_init.reshape(n, -1).any(-1).to(shifted.device)
            shifted = torch.where(is_init.view(n, *([1] * (shifted.ndim - 1))), zeros, shifted)
        return shifted

    def _optimise(
        self, start: TensorDictBase, mean: torch.Tensor, std: torch.Tensor
    ) -> torch.Tensor:
        n = start.shape[0]
        m, m_pol = self.num_candidates, self.num_policy_candidates
        m_open = m - m_pol
        act_shape = self.action_spec.shape
        # [n, 1, 1...]-style views to broadcast a per-candidate weight over [H, *action_shape]
        w_view = (n, m) + (1,) * (1 + len(act_shape))
        chunk = n if self.max_batch_elements is None else max(1, self.max_batch_elements // m)
        var = std.pow(2)
        for _ in range(self.optim_steps):
            noise = torch.randn(
                (n, m_open, self.horizon, *act_shape),
                generator=self.generator,
                device=mean.device,
                dtype=mean.dtype,
            )
            # reset the whole [n, M] candidate batch at once, before chunking, so
            # that random per-trajectory state drawn by reset does not depend on it
            cand0 = self.env.reset(start.unsqueeze(-1).expand(n, m).clone())
            std = var.sqrt()
            new_mean, new_var = torch.empty_like(mean), torch.empty_like(var)
            for lo in range(0, n, chunk):
                sl = slice(lo, min(n, lo + chunk))
                actions = self._project(mean[sl, None] + std[sl, None] * noise[sl])
                traj = self._unroll(cand0[sl], self._candidate_actions(actions))
                weights = self.utility(self._score(traj))  # [n_chunk, M]
                executed = traj.get(self.tensor_keys.action)  # [n_chunk, M, H, *A]
                weights = weights.reshape(-1, *w_view[1:])
                g = (weights * executed).sum(1)
                new_mean[sl] = (1 - self.alpha) * mean[sl] + self.alpha * g
                if self.covariance_step > 0:
                    spread = (weights * (executed - g.unsqueeze(1)).pow(2)).sum(1)
                    beta = self.covariance_step
                    new_var[sl] = (1 - beta) * var[sl] + beta * spread
                else:
                    new_var[sl] = var[sl]
            mean, var = new_mean, new_var
        return mean

    def _candidate_actions(self, open_loop: torch.Tensor):
        """Per-step action function of the candidate batch: open loop, then policy candidates."""
        m_open = open_loop.shape[1]
        m_pol = self.num_policy_candidates
        t_dim = -1 - self.action_spec.ndim
        if m_pol == 0:
            return lambda _, h: open_loop.select(t_dim, h)

        def act(td: TensorDictBase, h: int) -> torch.Tensor:
            with set_exploration_type(ExplorationType.RANDOM):
                pol = self._project(self.policy(td[:, m_open:].copy()).get(self.tensor_keys.action))
            if m_open == 0:
                return pol
            return torch.cat([open_loop.select(t_dim, h), pol], dim=1)

        return act

    def _unroll_policy(self, td0: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor | None]:
        """Closed-loop policy rollout (mean, or sampled with ``sample_shift``) and its scale."""
        scales: list[torch.Tensor] = []

        exploration = ExplorationType.RANDOM if self.sample_shift else ExplorationType.DETERMINISTIC

        def act(td: TensorDictBase, h: int) -> torch.Tensor:
            with set_exploration_type(exploration):
                out = self.policy(td.copy())
            scale = out.get(self.tensor_keys.scale, None)
            if scale is not None:
                scales.append(scale)
            return self._project(out.get(self.tensor_keys.action))

        traj = self._unroll(td0, act)
        scale = torch.stack(scales, 1) if len(scales) == self.horizon else None
        return traj, scale

    def _unroll(self, td: TensorDictBase, action_fn) -> TensorDictBase:
        """``H`` model steps from the reset ``td`` (batch ``[*b]``) -> transitions ``[*b, H]``."""
        steps = []
        for h in range(self.horizon):
            td = td.copy()  # shallow: never write into the caller's tensordict
            td.set(self.tensor_keys.action, action_fn(td, h))
            td = self.env.step(td)
            steps.append(td)
            if h + 1 < self.horizon:
                td = self.env.step_mdp(td)
        return torch.stack(steps, dim=td.batch_dims)

    def _score(self, traj: TensorDictBase) -> torch.Tensor:
        """``sum_h gamma^h r_h (post-done masked) + gamma^H V(x_H) (if not done)``, ``[*b]``."""
        time_dim = traj.batch_dims - 1
        reward = _mask_post_done_reward(
            traj,
            reward_key=("next", self.tensor_keys.reward),
            done_key=self._done_keys,
            time_dim=time_dim,
        )
        disc = self.gamma ** torch.arange(self.horizon, device=reward.device, dtype=torch.float64)
        disc = disc.to(reward.dtype).view(self.horizon, *([1] * (reward.ndim - time_dim - 1)))
        ret = (reward * disc).sum(time_dim)
        ret = ret.reshape(*traj.batch_size[:-1], -1).sum(-1)
        if self.value is not None:
            last = traj[..., -1].get("next").copy()
            v = self.value(last).get(self.tensor_keys.state_value)
            v = v.reshape(*traj.batch_size[:-1], -1).sum(-1)
            done = self._any_done(traj)
            ret = ret + torch.where(done, torch.zeros_like(v), self.gamma**self.horizon * v)
        return ret

    def _any_done(self, traj: TensorDictBase) -> torch.Tensor:
        """Whether each trajectory hit ``done`` anywhere in the horizon, ``[*b]``."""
        lead = traj.batch_size[:-1]
        done = torch.zeros(lead, dtype=torch.bool, device=traj.device)
        for key in self._done_keys:
            done = done | traj.get(key).reshape(*lead, -1).any(-1)
        return done

    def _valid_mask(self, traj: TensorDictBase) -> torch.Tensor:
        """``True`` up to and including the first ``done`` step, ``[*b, H]``."""
        done = torch.zeros(traj.batch_size, dtype=torch.bool, device=traj.device)
        for key in self._done_keys:
            done = done | traj.get(key).reshape(*traj.batch_size, -1).any(-1)
        return valid_until_done(done)

    def _project(self, action: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(action, self._high), self._low)


def _check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; got {value!r}")


def _check_range(name: str, value, lo: float, hi: float) -> None:
    if not lo <= float(value) <= hi:
        raise ValueError(f"{name} must lie in [{lo}, {hi}]; got {value!r}")
