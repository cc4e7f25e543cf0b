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
from torchrl.modules.planners.common import MPCPlannerBase, _planning_done_keys

from torchrl_demorl._utils import valid_until_done
from torchrl_demorl.planners._tensor_policy import tanh_normal_actor_on_tensors
from torchrl_demorl.planners.shifts import DMDShift, PreviousMeanShift, make_shift
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility
from torchrl_demorl.validation import (
    NonFiniteError,
    check_choice,
    check_finite,
    check_int,
    check_range,
)

__all__ = ["DMDMPCPlanner"]

_STD_SOURCES = ("fixed", "policy")
_EXECUTIONS = ("open_loop", "feedback")
_SCORINGS = ("sample", "mean", "elite_mean")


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
        shift: str | DMDShift = "policy",
        action_std: float | torch.Tensor | None = None,
        std_source: str = "fixed",
        optim_steps: int = 1,
        gamma: float = 0.99,
        num_policy_candidates: int = 0,
        covariance_step: float = 0.0,
        previous_fill: str = "repeat",
        sample_shift: bool = False,
        scoring: str | None = None,
        execution: str = "open_loop",
        never_worse: bool = True,
        tensor_path: bool | None = None,
        check_finite: bool = True,
        max_batch_elements: int | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        check_choice("std_source", std_source, _STD_SOURCES)
        check_choice("execution", execution, _EXECUTIONS)
        shift_name = repr(shift)
        shift = make_shift(shift, previous_fill=previous_fill)
        check_int("horizon", horizon, 1)
        check_int("num_candidates", num_candidates, 1)
        check_int("optim_steps", optim_steps, 1)
        check_int("num_policy_candidates", num_policy_candidates, 0)
        if num_policy_candidates > num_candidates:
            raise ValueError(
                f"num_policy_candidates must lie in [0, num_candidates={num_candidates}]; "
                f"got {num_policy_candidates}"
            )
        if max_batch_elements is not None:
            check_int("max_batch_elements", max_batch_elements, 1)
        check_range("alpha", alpha, 0.0, 1.0)
        check_range("covariance_step", covariance_step, 0.0, 1.0)
        if not 0.0 < float(gamma) <= 1.0:
            raise ValueError(f"gamma must lie in (0, 1]; got {gamma!r}")
        if policy is None:
            needs = [
                why
                for why, bad in (
                    (f"shift={shift_name}", shift.uses_policy),
                    ("std_source='policy'", std_source == "policy"),
                    ("num_policy_candidates > 0", num_policy_candidates > 0),
                    ("execution='feedback'", execution == "feedback"),
                )
                if bad
            ]
            if needs:
                raise ValueError(
                    f"{' and '.join(needs)} needs a policy; pass policy= or use "
                    "shift='previous' or 'zero', std_source='fixed', num_policy_candidates=0, "
                    "execution='open_loop'"
                )
        if execution == "feedback":
            if not shift.uses_policy or sample_shift or num_policy_candidates:
                raise ValueError(
                    "execution='feedback' plans offsets around the policy's mean: it needs "
                    "shift='policy', sample_shift=False and num_policy_candidates=0"
                )
        supports_tensors = callable(getattr(env, "step_tensors", None))
        if tensor_path is None:
            tensor_path = supports_tensors
        if tensor_path and not supports_tensors:
            raise ValueError(
                f"tensor_path=True needs a model env with step_tensors (EnsembleModelEnv); "
                f"{type(env).__name__} has none"
            )
        if scoring is None:
            scoring = "mean" if tensor_path else "sample"
        check_choice("scoring", scoring, _SCORINGS)
        if scoring != "sample" and not tensor_path:
            raise ValueError(
                f"scoring={scoring!r} needs the tensor path of a model env with step_tensors "
                f"(EnsembleModelEnv); {type(env).__name__} is stepped through env.step: use "
                "scoring='sample'"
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
        self.sample_shift = bool(sample_shift)
        self.execution = execution
        self.never_worse = bool(never_worse)
        self.check_finite = bool(check_finite)
        self._tensor_path = bool(tensor_path)
        self._candidate_scoring = scoring
        self.max_batch_elements = max_batch_elements
        self.generator = generator
        obs_keys = list(env.observation_spec.keys(True, True))
        if self._tensor_path and obs_keys != ["observation"]:
            raise ValueError(
                f"the tensor path reads one 'observation' key; the env has {obs_keys}: "
                "pass tensor_path=False"
            )
        self._obs_keys = obs_keys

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
        self.to(env.device if device is None else device)

    @property
    def scoring(self) -> str:
        """How candidates are scored: ``"sample"``, ``"mean"`` or ``"elite_mean"``."""
        return self._candidate_scoring

    @property
    def _prev_mean(self) -> torch.Tensor | None:
        """The previous round's mean kept by a :class:`PreviousMeanShift` (``None`` otherwise)."""
        return getattr(self.shift, "mean", None)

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
        check_int("horizon", value, 1)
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
            if key == "is_init" and isinstance(self.shift, PreviousMeanShift):
                self.shift.is_init_key = value
        self.out_keys = [self.tensor_keys.action]

    def reset(self) -> None:
        """Forget the shift's state (``shift="previous"``'s mean), e.g. at an episode start.

        Examples:
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="previous")
            >>> planner.reset()
        """
        self.shift.reset()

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
        return self._plan(td, rollout=False)["first"]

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

    def plan_controller(self, stats: TensorDictBase):
        """The round's plans as an action rule ``(observation [N, O], h) -> action [N, A]``.

        How the planner executes its optimised sequence ``mu`` (and so how its
        ``D_MPC`` data was made): ``execution="open_loop"`` plays ``mu_h``
        whatever the state; ``"feedback"`` plays ``clip(pi(x_h) + mu_h - mu~_h)``,
        the plan's offsets around the policy's mean at the state reached. Used
        to replay the plans in a real simulator
        (:func:`~torchrl_demorl.evaluation.true_gain_of_round`).

        Args:
            stats: the round's statistics from ``plan_rollout(..., return_stats=True)``,
                flattened to ``[N]``.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="zero")
            >>> _, stats = planner.plan_rollout(TensorDict({"observation": torch.randn(2, 3)}, [2]),
            ...     return_stats=True)
            >>> act = planner.plan_controller(stats)
            >>> torch.equal(act(torch.zeros(2, 3), 1), stats["plan_actions"][:, 1])
            True
        """
        mean = stats.get("plan_actions")
        t_dim = -1 - self.action_spec.ndim
        if self.execution == "open_loop":
            return lambda obs, h: mean.select(t_dim, h)
        offset = mean - stats.get("prior_actions")
        feedback = self._feedback_actions(offset)
        return lambda obs, h: feedback(obs.to(offset.device), h)

    def policy_controller(self):
        """The policy as an action rule ``(observation [N, O], h) -> action [N, A]``.

        Its mean (or a sample with ``sample_shift=True``, as in the shift),
        projected on the action bounds: the baseline that the planner's data
        must beat.

        Examples:
            >>> import torch
            >>> from tensordict.nn import TensorDictModule
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> policy = TensorDictModule(lambda o: 5 * o[..., :1], ["observation"], ["action"])
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), policy=policy, horizon=3,
            ...     alpha=0.5)
            >>> planner.policy_controller()(torch.ones(2, 3), 0).tolist()  # clipped to [-2, 2]
            [[2.0], [2.0]]
        """
        if self.policy is None:
            raise ValueError("policy_controller needs a planner with a policy")
        exploration = ExplorationType.RANDOM if self.sample_shift else ExplorationType.DETERMINISTIC
        return lambda obs, h: self._policy_action(obs, exploration)[0]

    # ------------------------------------------------------------------ internals
    @property
    def uses_tensor_path(self) -> bool:
        """Whether rounds step the model on tensors (:meth:`EnsembleModelEnv.step_tensors`).

        True for a model env that has ``step_tensors`` (unless ``tensor_path=False``);
        any other ``ModelBasedEnvBase`` is stepped through ``env.step``.
        """
        return self._tensor_path

    @torch.no_grad()
    def _plan(self, td: TensorDictBase, *, rollout: bool) -> dict:
        batch_size = td.batch_size
        start_td = td.select(*self._obs_keys).reshape(-1).to(self.env.device).clone()
        n = start_td.shape[0]
        act_shape = self.action_spec.shape
        horizon = self.horizon
        if self.check_finite:
            _check_finite_inputs(start_td)
        zeros = self._project(
            torch.zeros(n, horizon, *act_shape, device=self._low.device, dtype=self._low.dtype)
        )
        has_policy = self.policy is not None
        need_nominal = has_policy and (
            self.shift.uses_policy
            or self.std_source == "policy"
            or self.execution == "feedback"
            or rollout
        )
        # one start (reset / member draw / noise) per start state, shared by the policy's
        # nominal rollout and the final rollout of the plan: both meet the same model
        start = self._start(start_td) if (need_nominal or rollout) else None
        nominal = None
        if need_nominal:
            nominal = self._rollout_policy(start)

        # 1. shift: the prior mean mu~
        prior = self.shift.prior(
            td,
            policy_actions=None if nominal is None else nominal.action,
            zeros=zeros,
        )
        std = self.action_std.expand(horizon, *act_shape).expand(n, horizon, *act_shape)
        if self.std_source == "policy":
            if nominal.scale is None:
                raise ValueError(
                    f"std_source='policy' needs the policy to write "
                    f"{self.tensor_keys.scale!r} (e.g. a ProbabilisticActor's 'scale')"
                )
            std = std * nominal.scale

        # 2-4. sample, score, DMD step (skipped for alpha = 0 with the policy shift: MBPO)
        skip = self.alpha == 0.0 and self.shift.uses_policy
        mean = prior if skip else self._optimise(start_td, start, prior, std)
        self.shift.observe(mean, batch_size)
        if self.check_finite and not bool(torch.isfinite(mean).all()):
            raise NonFiniteError(
                "DMDMPCPlanner produced a non-finite action sequence (NaN/inf in the model, "
                "the policy or the value?)"
            )
        out_device = td.device if td.device is not None else self.env.device
        # feedback: u_0 = pi(x_0) + (mu_0 - mu~_0) = mu_0 at the (real) start state itself
        first = self._project(mean[:, 0])
        out = {
            "mean": mean.reshape(*batch_size, horizon, *act_shape).to(out_device),
            "first": first.reshape(*batch_size, *act_shape).to(out_device),
        }
        if not rollout:
            return out

        # 5. roll the optimised sequence out (open loop, or around the policy) for D_MPC
        if skip:
            plan = nominal  # the policy's own closed-loop rollout (MBPO)
        elif self.execution == "feedback":
            offset = mean - prior
            plan = self._rollout(start, self._feedback_actions(offset))
        else:
            plan = self._rollout(start, lambda _, h: mean[:, h])
        plan_return, plan_reward_return = self._score(plan)
        if nominal is not None:
            policy_return, policy_reward_return = (
                (plan_return, plan_reward_return) if skip else self._score(nominal)
            )
        else:
            policy_return = policy_reward_return = torch.full_like(plan_return, math.nan)
        # never worse than the policy on the model: keep its rollout where the plan loses
        if skip or nominal is None:
            use_plan = torch.full_like(plan_return, not skip, dtype=torch.bool)
        elif self.never_worse:
            use_plan = plan_return >= policy_return
        else:
            use_plan = torch.ones_like(plan_return, dtype=torch.bool)
        data = self._select(use_plan, plan, nominal) if nominal is not None else plan
        data_return = torch.where(use_plan, plan_return, policy_return)
        data_td = self._to_tensordict(data)
        data_td.set(self.tensor_keys.valid, valid_until_done(data.done))
        stats = TensorDict(
            {
                "plan_return": plan_return,
                "policy_return": policy_return,
                "data_return": data_return,
                "improvement": data_return - policy_return,
                "plan_reward_return": plan_reward_return,
                "policy_reward_return": policy_reward_return,
                "used_plan": use_plan,
                "plan_actions": mean,
                "prior_actions": prior,
            },
            batch_size=[n],
        )
        out["rollout"] = data_td.reshape(*batch_size, horizon).to(out_device)
        out["stats"] = stats.reshape(batch_size).to(out_device)
        return out

    # -- starts and rollouts --------------------------------------------------------
    def _start(self, start_td: TensorDictBase):
        """Per-start-state model state shared by the nominal and the final rollout."""
        if not self._tensor_path:
            return self.env.reset(start_td.clone())
        obs = start_td.get("observation")
        obs = obs.to(self.env.observation_spec["observation"].dtype)
        n = obs.shape[0]
        member = self.env.draw_members((n,))
        noise = None
        if getattr(self.env.world_model, "sample", False):
            # common random numbers: the plan and the policy rollouts see the same noise,
            # so "never worse" compares the two sequences, not two noise draws
            noise = torch.randn(
                (n, self.horizon, self.env.world_model.observation_dim + 1),
                generator=self.env.world_model.generator,
                device=obs.device,
                dtype=obs.dtype,
            )
        return _TensorStart(obs, member, noise)

    def _rollout(self, start, action_fn, *, scoring: str = "sample") -> _Trajectory:
        """``H`` model steps from ``start`` (batch ``[*b]``) with ``action_fn(state, h)``."""
        if isinstance(start, _TensorStart):
            return self._rollout_tensors(start, action_fn, scoring)
        return self._rollout_env(start, action_fn)

    def _rollout_tensors(self, start: _TensorStart, action_fn, scoring: str) -> _Trajectory:
        obs_t, act_t, rew_t, next_t, done_t = [], [], [], [], []
        x = start.observation
        for h in range(self.horizon):
            a = action_fn(x, h)
            noise = None if start.noise is None else start.noise[..., h, :]
            x_next, r, d = self.env.step_tensors(
                x, a, member=start.member, scoring=scoring, noise=noise
            )
            obs_t.append(x)
            act_t.append(a)
            rew_t.append(r)
            next_t.append(x_next)
            done_t.append(d)
            x = x_next
        dim = start.observation.ndim - 1
        done = torch.stack(done_t, dim)
        return _Trajectory(
            observation=torch.stack(obs_t, dim),
            action=torch.stack(act_t, dim),
            reward=torch.stack(rew_t, dim),
            next_observation=torch.stack(next_t, dim),
            terminated=done,
            done=done.reshape(*done.shape[: dim + 1], -1).any(-1),
            member=start.member,
        )

    def _rollout_env(self, td: TensorDictBase, action_fn) -> _Trajectory:
        steps = []
        for h in range(self.horizon):
            td = td.copy()  # shallow: never write into the caller's tensordict
            td.set(self.tensor_keys.action, action_fn(td, h))
            td = self.env.step(td)
            steps.append(td)
            if h + 1 < self.horizon:
                td = self.env.step_mdp(td)
        traj = torch.stack(steps, dim=td.batch_dims)
        done = torch.zeros(traj.batch_size, dtype=torch.bool, device=traj.device)
        for key in self._done_keys:
            done = done | traj.get(key).reshape(*traj.batch_size, -1).any(-1)
        return _Trajectory(
            action=traj.get(self.tensor_keys.action),
            reward=traj.get(("next", self.tensor_keys.reward)),
            done=done,
            td=traj,
        )

    def _policy_action(self, state, exploration: ExplorationType) -> tuple[torch.Tensor, ...]:
        """The policy's (projected) action and its ``scale`` (or ``None``) at ``state``.

        A SAC actor of the usual layout is evaluated on tensors (same deterministic
        action, ~4x less overhead per call; see ``_tensor_policy``), on both paths.
        """
        fast = self._policy_on_tensors()
        if fast is not None:
            obs = state if isinstance(state, torch.Tensor) else state.get("observation")
            action, scale = fast(obs, exploration)
            return self._project(action), scale
        if isinstance(state, torch.Tensor):
            state = TensorDict({"observation": state}, state.shape[:-1])
        else:
            state = state.copy()
        with set_exploration_type(exploration):
            out = self.policy(state)
        return self._project(out.get(self.tensor_keys.action)), out.get(
            self.tensor_keys.scale, None
        )

    def _policy_on_tensors(self):
        """The policy's tensor-level function, rebuilt when ``self.policy`` is replaced."""
        cached = self.__dict__.get("_fast_policy")
        if cached is None or cached[0] is not self.policy:
            cached = (self.policy, tanh_normal_actor_on_tensors(self.policy))
            self.__dict__["_fast_policy"] = cached
        return cached[1]

    def _rollout_policy(self, start) -> _Trajectory:
        """The policy's closed-loop rollout (mean, or sampled with ``sample_shift``)."""
        scales: list[torch.Tensor] = []
        exploration = ExplorationType.RANDOM if self.sample_shift else ExplorationType.DETERMINISTIC

        def act(state, h):
            action, scale = self._policy_action(state, exploration)
            if scale is not None:
                scales.append(scale)
            return action

        traj = self._rollout(start, act)
        if len(scales) == self.horizon:
            traj.scale = torch.stack(scales, -1 - self.action_spec.ndim)
        return traj

    def _feedback_actions(self, offset: torch.Tensor):
        """``u_h = clip(pi(x_h) + offset_h)``: the plan executed around the policy."""
        t_dim = -1 - self.action_spec.ndim

        def act(state, h):
            action, _ = self._policy_action(state, ExplorationType.DETERMINISTIC)
            return self._project(action + offset.select(t_dim, h))

        return act

    # -- optimisation -----------------------------------------------------------------
    def _optimise(
        self, start_td: TensorDictBase, start, mean: torch.Tensor, std: torch.Tensor
    ) -> torch.Tensor:
        n = start_td.shape[0]
        m, m_pol = self.num_candidates, self.num_policy_candidates
        m_open = m - m_pol
        act_shape = self.action_spec.shape
        # [n, M, 1, 1...]-style view to broadcast a per-candidate weight over [H, *action_shape]
        w_view = (m,) + (1,) * (1 + len(act_shape))
        chunk = n if self.max_batch_elements is None else max(1, self.max_batch_elements // m)
        var = std.pow(2)
        prior = mean
        feedback = self.execution == "feedback"
        for _ in range(self.optim_steps):
            noise = torch.randn(
                (n, m_open, self.horizon, *act_shape),
                generator=self.generator,
                device=mean.device,
                dtype=mean.dtype,
            )
            # draw per-candidate model state for the whole [n, M] batch before chunking, so
            # that random per-trajectory state (e.g. an ensemble member) does not depend on it
            candidates = self._candidate_start(start_td, start, n, m)
            std = var.sqrt()
            new_mean, new_var = torch.empty_like(mean), torch.empty_like(var)
            for lo in range(0, n, chunk):
                sl = slice(lo, min(n, lo + chunk))
                sampled = mean[sl, None] + std[sl, None] * noise[sl]
                if feedback:
                    offset = sampled - prior[sl, None]
                    action_fn = self._feedback_actions(offset)
                else:
                    sampled = self._project(sampled)
                    action_fn = self._candidate_actions(sampled)
                traj = self._rollout(candidates[sl], action_fn, scoring=self._candidate_scoring)
                weights = self.utility(self._score(traj)[0])  # [n_chunk, M]
                weights = weights.reshape(-1, *w_view)
                # feedback: average the sampled sequences (the parameters around the policy);
                # open loop: the executed (projected, or policy-candidate) actions
                params = sampled if feedback else traj.action
                g = (weights * params).sum(1)
                new_mean[sl] = (1 - self.alpha) * mean[sl] + self.alpha * g
                if self.covariance_step > 0:
                    spread = (weights * (params - g.unsqueeze(1)).pow(2)).sum(1)
                    beta = self.covariance_step
                    new_var[sl] = (1 - beta) * var[sl] + beta * spread
                else:
                    new_var[sl] = var[sl]
            mean, var = new_mean, new_var
        return mean

    def _candidate_start(self, start_td: TensorDictBase, start, n: int, m: int):
        """Start of the ``[n, M]`` candidate rollouts (sliceable along the start states)."""
        if not self._tensor_path:
            return self.env.reset(start_td.unsqueeze(-1).expand(n, m).clone())
        if start is None:
            obs = start_td.get("observation").to(self.env.observation_spec["observation"].dtype)
            member0 = None
        else:
            obs, member0 = start.observation, start.member
        obs = obs.unsqueeze(1).expand(n, m, obs.shape[-1])
        scoring = self._candidate_scoring
        if scoring == "sample":  # each candidate its own random elite (TS1)
            member = self.env.draw_members((n, m))
        elif scoring == "mean":  # every candidate of a start state on that state's elite
            if member0 is None:
                member0 = self.env.draw_members((n,))
            member = member0.unsqueeze(1).expand(n, m)
        else:  # elite_mean: no member
            member = None
        return _TensorStart(obs, member, None)

    def _candidate_actions(self, open_loop: torch.Tensor):
        """Per-step action function of the candidate batch: open loop, then policy candidates."""
        m_open = open_loop.shape[1]
        m_pol = self.num_policy_candidates
        t_dim = -1 - self.action_spec.ndim
        if m_pol == 0:
            return lambda _, h: open_loop.select(t_dim, h)

        def act(state, h):
            pol, _ = self._policy_action(state[:, m_open:], ExplorationType.RANDOM)
            if m_open == 0:
                return pol
            return torch.cat([open_loop.select(t_dim, h), pol], dim=1)

        return act

    # -- scores and outputs -------------------------------------------------------------
    def _score(self, traj: _Trajectory) -> tuple[torch.Tensor, torch.Tensor]:
        """``(C, R)``: ``R = sum_h gamma^h r_h`` up to the first done, ``C = R + gamma^H V(x_H)``.

        Rewards after the first done are masked (TorchRL's planners do the same)
        and the terminal value is dropped for trajectories that are done.
        """
        lead = traj.done.shape[:-1]
        valid = valid_until_done(traj.done)
        reward = traj.reward.reshape(*traj.done.shape, -1).sum(-1)
        disc = self.gamma ** torch.arange(self.horizon, device=reward.device, dtype=torch.float64)
        ret = (reward * valid * disc.to(reward.dtype)).sum(-1)
        if self.value is None:
            return ret, ret
        if traj.td is not None:
            last = traj.td[..., -1].get("next").copy()
        else:
            last = TensorDict({"observation": traj.next_observation[..., -1, :]}, lead)
        v = self.value(last).get(self.tensor_keys.state_value)
        v = v.reshape(*lead, -1).sum(-1)
        done = traj.done.any(-1)
        score = ret + torch.where(done, torch.zeros_like(v), self.gamma**self.horizon * v)
        return score, ret

    def _select(self, use_plan: torch.Tensor, plan: _Trajectory, nominal: _Trajectory):
        """Per start state, the plan's trajectory where ``use_plan``, else the policy's."""
        if plan is nominal or bool(use_plan.all()):
            return plan
        if not bool(use_plan.any()):
            return nominal
        if plan.td is not None:
            td = nominal.td.clone(False)
            td[use_plan] = plan.td[use_plan]
            return _Trajectory(
                action=td.get(self.tensor_keys.action),
                reward=None,
                done=torch.where(use_plan[:, None], plan.done, nominal.done),
                td=td,
            )

        def pick(a, b):
            cond = use_plan.view(-1, *([1] * (a.ndim - 1)))
            return torch.where(cond, a, b)

        return _Trajectory(
            observation=pick(plan.observation, nominal.observation),
            action=pick(plan.action, nominal.action),
            reward=pick(plan.reward, nominal.reward),
            next_observation=pick(plan.next_observation, nominal.next_observation),
            terminated=pick(plan.terminated, nominal.terminated),
            done=pick(plan.done, nominal.done),
            member=plan.member,
        )

    def _to_tensordict(self, traj: _Trajectory) -> TensorDictBase:
        if traj.td is not None:
            return traj.td
        n, horizon = traj.done.shape
        keys = self.tensor_keys
        data = {
            "observation": traj.observation,
            keys.action: traj.action,
            "next": {
                "observation": traj.next_observation,
                keys.reward: traj.reward,
                "terminated": traj.terminated,
                "done": traj.terminated.clone(),
            },
        }
        if traj.member is not None:
            data[self.env.member_key] = traj.member.unsqueeze(-1).expand(n, horizon)
        return TensorDict(data, [n, horizon], device=traj.done.device)

    def _project(self, action: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(action, self._high), self._low)


@dataclass
class _TensorStart:
    """Start of tensor-path rollouts: observations, elite slots, step noise ``[.., H, O+1]``."""

    observation: torch.Tensor
    member: torch.Tensor | None
    noise: torch.Tensor | None

    def __getitem__(self, index) -> _TensorStart:
        return _TensorStart(
            self.observation[index],
            None if self.member is None else self.member[index],
            None if self.noise is None else self.noise[index],
        )


@dataclass
class _Trajectory:
    """A batch of ``H``-step model rollouts; tensors ``[*b, H, ...]``, ``done`` ``[*b, H]``.

    The tensor path fills the tensors; the env path keeps the stacked
    tensordict ``td`` (and ``action``, ``reward``, ``done`` read from it).
    """

    action: torch.Tensor
    reward: torch.Tensor | None
    done: torch.Tensor
    observation: torch.Tensor | None = None
    next_observation: torch.Tensor | None = None
    terminated: torch.Tensor | None = None
    member: torch.Tensor | None = None
    td: TensorDictBase | None = None
    scale: torch.Tensor | None = None


def _check_finite_inputs(td: TensorDictBase) -> None:
    try:
        check_finite("the start states", dict(td.items(True, True)))
    except NonFiniteError as err:  # the message names the keys and counts
        raise NonFiniteError(f"DMDMPCPlanner got non-finite start states: {err}") from None
