"""DMD-MPC planner (Wagener et al. 2019) with the policy shift of M-DeMoRL.

The planner is a TorchRL :class:`~torchrl.modules.planners.MPCPlannerBase`:
called on a tensordict of start states it writes the first action of the
optimised control sequence (online MPC, usable as the policy of
``env.rollout`` or of a :class:`~torchrl.collectors.Collector`), and
:meth:`DMDMPCPlanner.plan_rollout` returns the whole optimised sequence rolled
out on the model, the transitions M-DeMoRL pushes to ``D_MPC``.

It is composed of small objects owning their knobs (as mbrl-lib splits optimiser,
warm start and agent): the shift (:mod:`.shifts`: prior and execution), the
proposal (:mod:`.proposals`: sampling), the utility (:mod:`.utilities`: weights)
and the stepper (:mod:`.steppers`: stepping the model, scoring candidates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.envs.transforms import TensorDictPrimer
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_demorl._deprecation import pop_deprecated, warn_deprecated
from torchrl_demorl.planners import _rollouts
from torchrl_demorl.planners._tensor_policy import cached_actor_on_tensors, policy_action
from torchrl_demorl.planners.budget import DMDIterations
from torchrl_demorl.planners.proposals import GaussianProposal, check_std_shape
from torchrl_demorl.planners.shifts import DMDShift, make_shift
from torchrl_demorl.planners.steppers import ModelStepper, Trajectory, make_stepper
from torchrl_demorl.planners.tail import PolicyTail
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility
from torchrl_demorl.validation import (
    NonFiniteError,
    check_bool,
    check_device,
    check_int,
    check_range,
)

__all__ = ["DMDMPCPlanner"]

# planner key -> attribute of a shift that reads it
_SHIFT_KEYS = {"is_init": "is_init_key", "previous_mean": "mean_key"}


class DMDMPCPlanner(MPCPlannerBase):
    r"""Dynamic-mirror-descent MPC over a model env, with M-DeMoRL's policy shift.

    One planning round at start states ``x_{t,0}`` (batch ``[*B]``):

    1. **Shift** ``Phi_t`` (``shift``) gives the prior mean ``mu~_t``
       (``[*B, H, *action_shape]``): :class:`~.shifts.PolicyShift` (M-DeMoRL,
       the policy's closed-loop model rollout from ``x_{t,0}``, its mean or a
       sample), :class:`~.shifts.FeedbackShift` (the same prior, plans executed
       as offsets around the policy), :class:`~.shifts.PreviousMeanShift`
       (classical DMD-MPC: the previous round's mean, carried in the
       tensordict) or :class:`~.shifts.ZeroShift`.
    2. **Sample** ``M = num_candidates`` sequences from the ``proposal``
       (:class:`~.proposals.GaussianProposal`: ``N(mu, diag(sigma^2))``), executed
       as the shift says (open loop: projected on the action bounds).
    3. **Score** ``C_i = sum_h gamma^h r_h + gamma^H V(x_H)`` on the model, as the
       ``stepper`` steps it; rewards after the first predicted ``done`` masked
       and the terminal value dropped for trajectories that are done. A ``tail``
       (:class:`~.tail.PolicyTail`) lets the policy act ``K`` more model steps
       before the value is read.
    4. **DMD step** ``g = sum_i w_i U_i`` with ``w = utility(C)``, then
       ``mu = (1 - alpha) mu~ + alpha g``, and the proposal's update (e.g. its
       covariance step). Steps 2-4 repeat as the ``iterations`` budget says
       (:class:`~.budget.DMDIterations`: ``steps``, and iCEM's population decay,
       elite carry-over and early stop, off by default), each re-centred on the
       new mean; :meth:`plan_rollout`'s statistics count what a round spent.

    All of it runs over the ``[*B, M]`` batch at once (one loop of ``H`` model
    steps per iteration; noise and candidate starts drawn whole before the
    stepper's ``max_batch_elements`` splits it, so results do not depend on
    the split). With ``alpha = 0`` and a policy shift the planner returns the
    policy's own action and rollout (MBPO) without sampling. The plan is rolled
    out from the same start (reset, ensemble member, noise) as the policy's.

    Args:
        env: the model env (:class:`~torchrl.envs.model_based.ModelBasedEnvBase`,
            batch-unlocked, ``Bounded`` action spec).
        horizon: planning horizon ``H >= 1``; may be reassigned later
            (``planner.horizon = 15``), e.g. by a horizon schedule.
        alpha: DMD step size in ``[0, 1]`` (no default: the paper leaves it open).
        policy: optional module reading the observation and writing ``"action"``
            (e.g. SAC's ``ProbabilisticActor``); needed by the policy shifts and
            by a proposal with ``std_source="policy"``.
        value: optional module reading the observation and writing
            ``"state_value"`` ``[..., 1]``, the terminal term ``gamma^H V(x_H)``.
        num_candidates: ``M``, sampled sequences per start state (a
            :class:`~.shifts.PolicyShift` may add its policy candidates on top).
        utility: the weighting rule; default ``CEMEliteUtility(elite_fraction=0.1)``.
        shift: a :class:`~.shifts.DMDShift` or ``"policy"``, ``"previous"``, ``"zero"``.
        proposal: the sampling distribution; default :class:`~.proposals.GaussianProposal`
            (a quarter of the action range, fixed).
        stepper: how the model is stepped; default :func:`~.steppers.make_stepper`
            (:class:`~.steppers.EnsembleStepper` with ``scoring="mean"`` for an
            :class:`~torchrl_demorl.envs.EnsembleModelEnv`, else
            :class:`~.steppers.EnvStepper`).
        iterations: the iteration budget, a :class:`~.budget.DMDIterations`
            (``None``: one iteration of ``num_candidates``, nothing carried, no early stop).
        tail: a :class:`~.tail.PolicyTail`: every score continues with ``K`` model
            steps of the policy before the value (``None``: the value at ``x_H``).
        gamma: discount in ``(0, 1]``.
        never_worse: keep, per start state, the policy's rollout where it scores
            higher than the plan's (:meth:`plan_rollout`).
        generator: ``torch.Generator`` (on the env's device) for the proposal's noise.
        device: device of the planner; defaults to the env's.
        **deprecated: 0.1's keywords, accepted with a ``DeprecationWarning`` until 0.3 and
            turned into the objects that own them now: ``action_std``, ``std_source``,
            ``covariance_step`` (``proposal=GaussianProposal(...)``), ``sample_shift``,
            ``num_policy_candidates``, ``previous_fill``, ``execution`` (``shift=``),
            ``scoring``, ``max_batch_elements`` (``stepper=``), ``optim_steps``,
            ``population``, ``elite_carry``, ``early_stop`` (``iterations=DMDIterations(...)``);
            ``tensor_path`` and ``check_finite`` have no effect (see ``CHANGELOG.md``).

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
        >>> env = env.append_transform(planner.make_tensordict_primer())  # warm start carried
        >>> env.rollout(4, planner).batch_size  # as the policy of a rollout
        torch.Size([4])

        As the policy of a TorchRL :class:`~torchrl.collectors.Collector`, the
        env carries the warm start: append the primer (and TorchRL's
        ``InitTracker``, which restarts it on a new episode) and the collector
        has nothing to warn about. Keys with a leading underscore stay out of a
        collected batch: rename the carried mean to find it there.

        >>> import warnings
        >>> from torchrl.collectors import Collector
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> planner.set_keys(previous_mean="plan_mean")
        >>> env = TransformedEnv(PendulumDynamicsEnv(),
        ...     Compose(InitTracker(), planner.make_tensordict_primer()))
        >>> with warnings.catch_warnings():
        ...     warnings.simplefilter("error")  # quiet: any warning would raise here
        ...     collector = Collector(env, planner, frames_per_batch=4, total_frames=4)
        ...     batch = next(iter(collector))
        >>> collector.shutdown()
        >>> batch["plan_mean"].shape, batch["is_init"].flatten().tolist()
        (torch.Size([4, 10, 1]), [True, False, False, False])
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the planner reads or writes (rename with :meth:`set_keys`).

        Attributes:
            action: action key of the env, and the key the planner writes.
            reward: reward key of the env (read under ``"next"``).
            state_value: output key of ``value``.
            scale: policy output read by a proposal with ``std_source="policy"``.
            is_init: optional input flag (TorchRL's ``InitTracker``) that resets
                the ``"previous"`` shift for the flagged entries.
            previous_mean: where the ``"previous"`` shift carries its mean.
            valid: bool ``[*B, H]`` key of :meth:`plan_rollout`'s output, ``False``
                after the first predicted ``done``.
            carried_elites: where an :class:`~.budget.EliteCarryOver` with
                ``across_rounds`` carries its elites ``[*B, k, H, *A]``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        state_value: NestedKey = "state_value"
        scale: NestedKey = "scale"
        is_init: NestedKey = "is_init"
        previous_mean: NestedKey = "_dmd_previous_mean"
        valid: NestedKey = "valid"
        carried_elites: NestedKey = "_dmd_carried_elites"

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
        proposal: GaussianProposal | None = None,
        stepper: ModelStepper | None = None,
        iterations: DMDIterations | None = None,
        tail: PolicyTail | None = None,
        gamma: float = 0.99,
        never_worse: bool = True,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
        **deprecated,
    ) -> None:
        if deprecated:  # 0.1's keywords, moved into the objects (CHANGELOG.md)
            from torchrl_demorl.planners import _legacy

            legacy = pop_deprecated("DMDMPCPlanner", deprecated, _legacy.DEPRECATED_KWARGS)
            shift, proposal, stepper, iterations, num_candidates = _legacy.from_deprecated(
                legacy, env, shift, proposal, stepper, iterations, num_candidates
            )
        if not isinstance(env, EnvBase):
            raise TypeError(
                f"env must be a TorchRL model env (EnvBase, e.g. EnsembleModelEnv); got "
                f"{type(env).__name__}"
            )
        for name, module in (("policy", policy), ("value", value)):
            if module is not None and not callable(module):
                raise TypeError(
                    f"{name} must be a TensorDict module (or None); got {type(module).__name__}"
                )
        if proposal is not None and not isinstance(proposal, GaussianProposal):
            raise TypeError(
                "proposal must be a GaussianProposal (or a subclass such as "
                f"ColoredNoiseProposal) or None; got {proposal!r}"
            )
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None; got {generator!r}")
        device = None if device is None else check_device(device)
        shift_arg, shift = shift, make_shift(shift)
        proposal = GaussianProposal() if proposal is None else proposal
        stepper = make_stepper(env, stepper=stepper)  # a given one must step env itself
        iterations = DMDIterations() if iterations is None else iterations
        horizon = check_int("horizon", horizon, 1)
        self.num_candidates = check_int("num_candidates", num_candidates, 0)
        self.alpha = check_range("alpha", alpha, 0.0, 1.0)
        if not 0.0 < float(gamma) <= 1.0:
            raise ValueError(f"gamma must lie in (0, 1]; got {gamma!r}")
        utility = CEMEliteUtility(elite_fraction=0.1) if utility is None else utility
        if not callable(utility):
            raise ValueError(f"utility must be a callable DMDUtility; got {utility!r}")
        if not isinstance(iterations, DMDIterations):
            raise ValueError(f"iterations must be a DMDIterations or None; got {iterations!r}")
        if tail is not None and not isinstance(tail, PolicyTail):
            raise ValueError(f"tail must be a PolicyTail or None; got {tail!r}")
        self._validate(self.num_candidates, shift, shift_arg, proposal, policy, tail)
        super().__init__(env=env)
        self.tensor_keys = self._AcceptedKeys(action=env.action_key, reward=env.reward_key)
        for key, attr in _SHIFT_KEYS.items():  # a shift built with its own keys keeps them
            if hasattr(shift, attr):
                setattr(self.tensor_keys, key, getattr(shift, attr))
        self.policy, self.value, self.utility, self.shift = policy, value, utility, shift
        self.proposal, self.stepper, self.iterations = proposal, stepper, iterations
        self.tail = tail
        self.gamma = float(gamma)
        self.never_worse = check_bool("never_worse", never_worse)
        self.generator = generator
        self._obs_keys = list(env.observation_spec.keys(True, True))
        batch_dims = len(env.batch_size)
        self._obs_shapes = {
            key: env.observation_spec[key].shape[batch_dims:] for key in self._obs_keys
        }
        spec = self.action_spec
        low, high = getattr(spec, "low", None), getattr(spec, "high", None)
        if low is None:  # unbounded spec: nothing to project on
            low = torch.full(spec.shape, -math.inf, dtype=spec.dtype)
            high = torch.full(spec.shape, math.inf, dtype=spec.dtype)
        self.register_buffer("_low", low.clone())
        self.register_buffer("_high", high.clone())
        # kept as given (not expanded) so that the horizon can change later
        std = proposal.default_std(low=self._low, high=self._high).to(spec.dtype)
        check_std_shape(std, horizon, spec.shape)
        self.register_buffer("_base_std", std)
        self._horizon = horizon
        self.to(env.device if device is None else device)

    @staticmethod
    def _validate(num_candidates: int, shift: DMDShift, shift_arg, proposal, policy, tail) -> None:
        """The checks across arguments: candidates to score, and a policy where one is read."""
        if num_candidates + shift.policy_candidates == 0:
            raise ValueError("num_candidates must be >= 1 (or the shift must add policy ones)")
        needs = [f"shift={shift_arg!r}"] if shift.uses_policy else []
        needs += ["std_source='policy'"] if proposal.uses_policy else []
        needs += [f"tail={tail!r}"] if tail is not None else []
        if policy is None and needs:
            raise ValueError(
                f"{' and '.join(needs)} needs a policy; pass policy= or use shift='previous' "
                "or 'zero' and a proposal with std_source='fixed'"
            )

    # ------------------------------------------------------------------ keys / state
    @property
    def horizon(self) -> int:
        """Planning horizon ``H``; may be reassigned between rounds (e.g. by a schedule).

        A carried previous mean of another horizon is ignored (the zero prior).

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
        value = check_int("horizon", value, 1)
        check_std_shape(self._base_std, value, self.action_spec.shape)
        self._horizon = value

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
            if hasattr(self.shift, _SHIFT_KEYS.get(key, "")):
                setattr(self.shift, _SHIFT_KEYS[key], value)
        self.out_keys = [self.tensor_keys.action]

    def reset(self) -> None:
        """Deprecated (0.1's way to forget the warm start); it has no effect, removed in 0.3.

        The previous mean now lives in the tensordict: an env with
        :meth:`make_tensordict_primer` appended zero-fills it on reset, and TorchRL's
        ``InitTracker`` (``"is_init"``) makes the planner ignore it there.

        Examples:
            >>> import warnings
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0,
            ...     shift="previous")
            >>> with warnings.catch_warnings(record=True) as caught:
            ...     warnings.simplefilter("always")
            ...     planner.reset()
            >>> caught[0].category.__name__
            'DeprecationWarning'
        """
        warn_deprecated(
            "DMDMPCPlanner.reset()",
            replacement="the env's reset with planner.make_tensordict_primer() appended "
            "(and InitTracker), where the warm start lives now",
        )

    def make_tensordict_primer(self):
        """A :class:`~torchrl.envs.transforms.TensorDictPrimer` for the shift's carried state.

        Append it to the (real) env the planner acts in, so that the previous
        mean of a :class:`~.shifts.PreviousMeanShift` is part of the env's specs
        (carried by ``step_mdp``, kept by collectors, reset with the env). The
        zero-filled state of a reset is ignored where ``"is_init"`` is set.

        Examples:
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0,
            ...     shift="previous")
            >>> list(planner.make_tensordict_primer().primers.keys())
            ['_dmd_previous_mean']
        """
        shape = self.action_spec.shape
        spec = self.shift.state_spec(self.horizon, shape)
        k = self._carried_count(across_rounds=True)
        if k:
            from torchrl.data import Unbounded

            spec[self.tensor_keys.carried_elites] = Unbounded(shape=(k, self.horizon, *shape))
        return TensorDictPrimer(spec, expand_specs=True)

    def _carried_count(self, *, across_rounds: bool = False) -> int:
        """How many elites ``iterations`` carries (to the next round: ``across_rounds``)."""
        num_elites = self._num_elites(self.num_candidates)
        return self.iterations.carried(num_elites=num_elites, across_rounds=across_rounds)

    def _num_elites(self, num_candidates: int) -> int:
        num_elites = getattr(self.utility, "num_elites", None)
        return num_elites(num_candidates) if callable(num_elites) else 1

    # ------------------------------------------------------------------ public API
    def forward(self, tensordict: TensorDictBase, tensordict_out=None, **kwargs) -> TensorDictBase:
        """One planning round: writes the first action and (``"previous"`` shift) the warm start.

        The warm start goes under ``previous_mean`` of the same tensordict, where
        ``step_mdp`` keeps it for the next step (see :meth:`make_tensordict_primer`).

        Acting (the planner as the behaviour policy, the authors' released code's
        ``act_with_planner``), with a policy that shifts the plan:

        - ``never_worse`` holds online as in :meth:`plan_rollout`: where the plan scores
          below the policy's own rollout on the model, the policy's first action is taken;
        - under ``ExplorationType.RANDOM`` (a TorchRL ``Collector``'s default) the
          policy's own sampling noise at the state is added, ``u + (a - mean(pi))`` with
          ``a ~ pi``, so the acting controller explores as SAC's actor does (our choice:
          the released code acts with the mean); deterministic otherwise (evaluation).
        """
        guarded = self.never_worse and self.policy is not None and self.shift.uses_policy
        out = self._plan(tensordict, rollout=guarded)
        first = out["first"]
        if guarded:  # the kept data's first action: the plan's, or the policy's
            first = out["rollout"].get(self.tensor_keys.action)[..., 0, :].to(first.device)
        if self.policy is not None and exploration_type() == ExplorationType.RANDOM:
            first = first + self._policy_noise(tensordict).to(first.device)
        tensordict_out = tensordict if tensordict_out is None else tensordict_out
        tensordict_out.set(self.tensor_keys.action, self.action_spec.project(first))
        self.shift.write(tensordict_out, out["mean"])
        self._write_elites(tensordict_out, out)
        return tensordict_out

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

        A ``"previous"`` shift's mean for the next round on the same start
        states is written into ``td`` (under ``previous_mean``).

        Args:
            td: start states, any batch shape ``[*B]``, holding the observation.
            return_stats: also return the per-start-state statistics.

        Returns:
            The transitions ``[*B, H]`` with TorchRL's keys (any state key of the
            model env too) and ``"valid"`` (``False`` after the first predicted
            ``done``). With ``return_stats`` also ``[*B]`` statistics:
            ``"plan_return"`` (model score of the optimised sequence, terminal
            value included), ``"policy_return"`` (of the policy's own rollout,
            NaN without a policy), ``"improvement"`` (of the kept data), and
            the round's cost: ``"iterations"`` (DMD iterations run),
            ``"model_steps"`` (model steps per start state spent scoring
            candidates, ``sum_i M_i (H + K)`` over the iterations run, carried and
            policy candidates included, ``K`` a tail's steps; the policy's and the
            plan's own rollouts add ``H + K`` each) and ``"best_candidate_score"`` (the best
            candidate score of the last iteration; NaN when none ran).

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
        self.shift.write(td, out["mean"])
        self._write_elites(td, out)
        if return_stats:
            return out["rollout"], out["stats"]
        return out["rollout"]

    def plan_controller(self, stats: TensorDictBase):
        """The round's plans as an action rule ``(observation [N, O], h) -> action [N, A]``.

        The shift's execution of the optimised ``mu`` (open loop ``mu_h``, or
        :class:`~.shifts.FeedbackShift`'s ``clip(pi(x_h) + mu_h - mu~_h)``), to replay
        the plans in a simulator (:func:`~torchrl_demorl.evaluation.true_gain_of_round`).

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
        act = self.shift.controller(
            mean, stats.get("prior_actions"), project=self._project, policy=self._policy
        )
        return lambda obs, h: act(obs.to(mean.device), h)

    def policy_controller(self):
        """The policy as an action rule ``(observation [N, O], h) -> action [N, A]``.

        Its mean (or a sample with ``PolicyShift(sample=True)``, as in the
        shift), projected on the action bounds: the baseline that the planner's
        data must beat.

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
        return lambda obs, h: self._policy(obs, self.shift.exploration)

    # ------------------------------------------------------------------ one round
    @torch.no_grad()
    def _plan(self, td: TensorDictBase, *, rollout: bool) -> dict:
        batch_size, horizon, act_shape = td.batch_size, self.horizon, self.action_spec.shape
        start_td = _rollouts.start_states(td, self._obs_keys, self.env.device, self._obs_shapes)
        n, low = start_td.shape[0], self._low
        zeros = self._project(
            torch.zeros(n, horizon, *act_shape, device=low.device, dtype=low.dtype)
        )
        need_nominal = self.policy is not None and (
            self.shift.uses_policy or self.proposal.uses_policy or rollout
        )
        # one start (reset / member draw / noise) per start state, shared by the policy's
        # nominal rollout and the final rollout of the plan: both meet the same model
        if need_nominal or rollout:  # step noise for the tail's steps too
            start = self.stepper.start(start_td, horizon + self._tail_steps)
        else:
            start = None
        nominal = self._rollout_policy(start) if need_nominal else None
        prior = self.shift.prior(
            td, policy_actions=None if nominal is None else nominal.action, zeros=zeros
        )
        std = self._base_std.expand(horizon, *act_shape).expand(n, horizon, *act_shape)
        skip = self.alpha == 0.0 and self.shift.uses_policy  # MBPO: the policy's own rollout
        if skip:
            mean, spent = prior, None
        else:
            proposal_state = self.proposal.begin(std, None if nominal is None else nominal.scale)
            carried = self._read_elites(td, prior)
            mean, spent = self._optimise(start_td, start, prior, proposal_state, carried)
        if not bool(torch.isfinite(mean).all()):
            raise NonFiniteError(
                "DMDMPCPlanner produced a non-finite action sequence (NaN/inf in the model, "
                "the policy or the value?)"
            )
        out_device = td.device if td.device is not None else self.env.device
        # feedback: u_0 = pi(x_0) + (mu_0 - mu~_0) = mu_0 at the (real) start state itself
        out = {
            "mean": mean.reshape(*batch_size, horizon, *act_shape).to(out_device),
            "first": self._project(mean[:, 0]).reshape(*batch_size, *act_shape).to(out_device),
        }
        if spent is not None and spent["elites"] is not None:
            elites = self.iterations.elite_carry.shift(spent["elites"])
            out["elites"] = elites.reshape(*batch_size, *elites.shape[1:]).to(out_device)
        if rollout:
            data, stats = self._round_data(start, nominal, skip, mean, prior, spent)
            out["rollout"] = data.reshape(*batch_size, horizon).to(out_device)
            out["stats"] = stats.reshape(batch_size).to(out_device)
        return out

    def _round_data(self, start, nominal, skip: bool, mean, prior, spent):
        """The plan's rollout (or the policy's where it scores higher) and the round's stats."""
        plan = nominal if skip else self._rollout(start, self._controller(mean, prior))
        return _rollouts.rollout_data(
            plan,
            nominal,
            skip=skip,
            mean=mean,
            prior=prior,
            spent=spent,
            score=self._score,
            never_worse=self.never_worse,
            stepper=self.stepper,
            valid_key=self.tensor_keys.valid,
        )

    def _controller(self, mean: torch.Tensor, prior: torch.Tensor):
        return self.shift.controller(mean, prior, project=self._project, policy=self._policy)

    def _read_elites(self, td: TensorDictBase, prior: torch.Tensor) -> torch.Tensor | None:
        """The previous round's carried elites ``[n, k, H, *A]``, the prior where ``is_init``."""
        k, keys = self._carried_count(across_rounds=True), self.tensor_keys
        if not k:
            return None
        return self.iterations.elite_carry.read(
            td, prior, k, key=keys.carried_elites, is_init_key=keys.is_init
        )

    def _write_elites(self, td: TensorDictBase, out: dict) -> None:
        if "elites" in out and self.iterations.elite_carry.across_rounds:
            elites = out["elites"] if td.device is None else out["elites"].to(td.device)
            td.set(self.tensor_keys.carried_elites, elites)

    def _optimise(self, start_td, start, prior: torch.Tensor, proposal_state, carried):
        """The DMD iterations; returns the mean and what they spent (and the last elites)."""
        n, cap, mean, its = prior.shape[0], self.stepper.max_batch_elements, prior, self.iterations
        num_elites = self._num_elites(self.num_candidates)
        keep = self._carried_count()
        model_steps = 0
        for iteration in range(its.steps):
            m = its.size(self.num_candidates, iteration, num_elites=num_elites)
            samples = self.proposal.sample(
                proposal_state, mean, m, iteration, generator=self.generator
            )  # [n, M_i, H, *A]: a proposal may change its population per iteration
            if carried is not None:  # evaluated again among the new samples
                samples = torch.cat([samples, carried], dim=1)
            m_all = samples.shape[1] + self.shift.policy_candidates
            chunk = n if cap is None else max(1, cap // m_all)
            # per-candidate model state for the whole [n, M] batch before chunking, so that
            # random per-trajectory state (e.g. an ensemble member) does not depend on it
            candidates = self.stepper.candidates(start_td, start, m_all)
            scores, params = [], []
            for lo in range(0, n, chunk):
                sl = slice(lo, min(n, lo + chunk))
                act = self.shift.candidate_actions(
                    samples[sl], prior[sl], project=self._project, policy=self._policy
                )
                traj = self._rollout(candidates[sl], act)
                scores.append(self._score(traj)[0])  # [n_chunk, M]
                params.append(self.shift.parameters(samples[sl], traj.action))
            params, scores = torch.cat(params), torch.cat(scores)
            model_steps += m_all * (self.horizon + self._tail_steps)
            # weights broadcast over [H, *action_shape]:
            weights = self.utility(scores).reshape(n, m_all, *([1] * (prior.ndim - 1)))
            g = (weights * params).sum(1)
            new_mean = (1 - self.alpha) * mean + self.alpha * g
            proposal_state = self.proposal.update(proposal_state, params, weights, g)
            stop = self.proposal.converged(mean, new_mean) or its.stop(mean, new_mean)
            # what the mean averages is what is evaluated again (the executed actions open loop)
            carried = its.elite_carry.select(params, scores, keep) if keep else None
            mean = new_mean
            if stop:
                break
        spent = {
            "iterations": iteration + 1,
            "model_steps": model_steps,
            "best_candidate_score": scores.amax(1),
            "elites": carried,
        }
        return mean, spent

    # ------------------------------------------------------------------ rollouts and scores
    def _rollout(self, state, act) -> Trajectory:
        """``H`` model steps from ``state`` with ``act(state, h)`` (:func:`._rollouts.rollout`)."""
        return _rollouts.rollout(self.stepper, self.horizon, state, act)

    def _rollout_policy(self, start) -> Trajectory:
        """The policy's closed-loop rollout (its mean, or sampled, as the shift says)."""
        return _rollouts.rollout_policy(
            self.stepper,
            self.horizon,
            start,
            lambda state: self._policy_action(state, self.shift.exploration),
            self.action_spec.ndim,
        )

    @property
    def _tail_steps(self) -> int:
        return 0 if self.tail is None else self.tail.steps

    def _score(self, traj: Trajectory) -> tuple[torch.Tensor, torch.Tensor]:
        """``(C, R)``: ``R = sum_h gamma^h r_h`` up to the first done, ``C = R + gamma^H V(x_H)``
        (after the tail's policy steps, with one)."""
        return _rollouts.score(
            traj,
            gamma=self.gamma,
            value=self.value,
            stepper=self.stepper,
            value_key=self.tensor_keys.state_value,
            tail=None if self.tail is None else self._tail_rollout,
        )

    def _tail_rollout(self, state) -> Trajectory:
        """The tail's ``K`` policy steps from a rollout's last state (steps ``H .. H+K-1``)."""
        exploration = self.tail.exploration
        return _rollouts.rollout(
            self.stepper,
            self.tail.steps,
            state,
            lambda s, h: self._policy(s, exploration),
            first_step=self.horizon,
        )

    def _policy(self, state, exploration: ExplorationType) -> torch.Tensor:
        return self._policy_action(state, exploration)[0]

    def _policy_action(self, state, exploration: ExplorationType) -> tuple[torch.Tensor, ...]:
        """The policy's (projected) action and its ``scale`` (or ``None``) at ``state``."""
        state = state if isinstance(state, torch.Tensor) else self.stepper.observation(state)
        fast = cached_actor_on_tensors(self.__dict__, self.policy)  # rebuilt for a new policy
        keys = self.tensor_keys
        action, scale = policy_action(
            self.policy, fast, state, exploration, action_key=keys.action, scale_key=keys.scale
        )
        return self._project(action), scale

    @torch.no_grad()
    def _policy_noise(self, td: TensorDictBase) -> torch.Tensor:
        """The policy's sampling noise at ``td``'s states, ``a - mean(pi)`` with ``a ~ pi``."""
        start_td = _rollouts.start_states(td, self._obs_keys, self.env.device, self._obs_shapes)
        fast = cached_actor_on_tensors(self.__dict__, self.policy)
        keys, sample = self.tensor_keys, {}
        for kind in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
            sample[kind], _ = policy_action(
                self.policy, fast, start_td, kind, action_key=keys.action, scale_key=keys.scale
            )
        noise = sample[ExplorationType.RANDOM] - sample[ExplorationType.DETERMINISTIC]
        return noise.reshape(*td.batch_size, *self.action_spec.shape)

    def _project(self, action: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(action, self._high), self._low)
