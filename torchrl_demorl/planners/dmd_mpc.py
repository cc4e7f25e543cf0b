"""DMD-MPC planner (Wagener et al. 2019) with the policy shift of M-DeMoRL.

The planner is a TorchRL :class:`~torchrl.modules.planners.MPCPlannerBase`:
called on a tensordict of start states it writes the first action of the
optimised control sequence (online MPC, usable as the policy of
``env.rollout`` or of a :class:`~torchrl.collectors.Collector`), and
:meth:`DMDMPCPlanner.plan_rollout` returns the whole optimised sequence rolled
out on the model, the transitions M-DeMoRL pushes to ``D_MPC``.

It is composed of small objects owning their knobs (as mbrl-lib splits optimiser,
warm start and agent): the shift (:mod:`.shifts`: prior and execution), the
proposal (:mod:`.proposals`: sampling and its generator), the utility
(:mod:`.utilities`: weights), the stepper (:mod:`.steppers`: stepping the model,
scoring candidates) and the iteration budget (:mod:`.budget`). The parts that
carry state across rounds (the shift's previous mean, the carried elites) follow
one protocol (:mod:`.carried`): read at the root of the input, written under
``"next"``, declared in the planner's ``in_keys``/``out_keys`` and primer.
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

from torchrl_demorl._deprecation import pop_deprecated
from torchrl_demorl.planners import _legacy, _rollouts, _round
from torchrl_demorl.planners._tensor_policy import (
    cached_actor_on_tensors,
    policy_action,
    policy_noise,
)
from torchrl_demorl.planners.budget import DMDIterations
from torchrl_demorl.planners.carried import CarriedState, next_key
from torchrl_demorl.planners.proposals import GaussianProposal, check_std_shape
from torchrl_demorl.planners.shifts import DMDShift, make_shift
from torchrl_demorl.planners.steppers import ModelStepper, Trajectory, make_stepper
from torchrl_demorl.planners.tail import PolicyTail
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility
from torchrl_demorl.validation import (
    check_bool,
    check_device,
    check_int,
    check_range,
)

__all__ = ["DMDMPCPlanner", "check_planner_settings"]


def check_planner_settings(*, alpha, num_candidates, gamma, never_worse, policy_candidates=0):
    """The planner's own settings, checked in this one place (by the constructor and by
    :class:`~.config.DMDMPCPlannerConfig`): ``(alpha, num_candidates, gamma, never_worse)``.

    ``num_candidates >= 0`` with at least one candidate in all (``policy_candidates``, the
    shift's, may be the only ones): a single candidate is a valid, if degenerate, planner.

    Examples:
        >>> check_planner_settings(alpha=1, num_candidates=0, gamma=0.99, never_worse=True)
        Traceback (most recent call last):
        ...
        ValueError: num_candidates must be >= 1 (or the shift must add policy ones)
    """
    num_candidates = check_int("num_candidates", num_candidates, 0)
    if num_candidates + policy_candidates == 0:
        raise ValueError("num_candidates must be >= 1 (or the shift must add policy ones)")
    alpha = check_range("alpha", alpha, 0.0, 1.0)
    gamma = check_range("gamma", gamma, 0, 1, open_low=True)
    return alpha, num_candidates, gamma, check_bool("never_worse", never_worse)


class DMDMPCPlanner(_legacy.LegacyPlannerMethods, MPCPlannerBase):
    r"""Dynamic-mirror-descent MPC over a model env, with M-DeMoRL's policy shift.

    One planning round at start states ``x_{t,0}`` (batch ``[*B]``):

    1. **Shift** ``Phi_t`` (``shift``) gives the prior mean ``mu~_t``
       (``[*B, H, *action_shape]``): :class:`~.shifts.PolicyShift` (M-DeMoRL,
       the policy's closed-loop model rollout from ``x_{t,0}``, its mean or a
       sample), :class:`~.shifts.FeedbackShift` (the same prior, plans executed
       as offsets around the policy), :class:`~.shifts.PreviousMeanShift`
       (classical DMD-MPC: the previous round's mean, carried in the
       tensordict: read at the root, written under ``"next"``) or
       :class:`~.shifts.ZeroShift`.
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
        proposal: the sampling distribution and its ``generator``; default
            :class:`~.proposals.GaussianProposal` (a quarter of the action range, fixed,
            torch's global generator).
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
        device: device of the planner; defaults to the env's.
        **deprecated: 0.1's keywords, accepted with a ``DeprecationWarning`` until 0.3 and
            turned into the objects that own them now: ``action_std``, ``std_source``,
            ``covariance_step`` (``proposal=GaussianProposal(...)``), ``sample_shift``,
            ``num_policy_candidates``, ``previous_fill``, ``execution`` (``shift=``),
            ``scoring``, ``max_batch_elements`` (``stepper=``), ``optim_steps``,
            ``population``, ``elite_carry``, ``early_stop`` (``iterations=DMDIterations(...)``);
            ``tensor_path`` and ``check_finite`` have no effect; 0.2's ``generator``
            (``proposal=GaussianProposal(generator=...)``) (see ``CHANGELOG.md``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal
        >>> env = PendulumDynamicsEnv()
        >>> planner = DMDMPCPlanner(env=env, horizon=10, alpha=1.0, shift="previous",
        ...     num_candidates=64, proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)))
        >>> td = TensorDict({"observation": torch.tensor([[-1.0, 0.0, 0.0]] * 3)}, [3])
        >>> planner(td)["action"].shape
        torch.Size([3, 1])
        >>> data, stats = planner.plan_rollout(td, return_stats=True)
        >>> data.batch_size, data["next", "reward"].shape, stats["plan_return"].shape
        (torch.Size([3, 10]), torch.Size([3, 10, 1]), torch.Size([3]))
        >>> planner.in_keys, planner.out_keys  # the warm start: read, written under "next"
        (['observation', 'is_init', '_dmd_previous_mean'], ['action', ('next', '_dmd_previous_mean')])
        >>> env = env.append_transform(planner.make_tensordict_primer())  # warm start carried
        >>> env.rollout(4, planner).batch_size  # as the policy of a rollout
        torch.Size([4])

        In a TorchRL ``Collector``: :mod:`.carried`'s example.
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
                the carried state for the flagged entries.
            previous_mean: where the ``"previous"`` shift carries its mean (read at
                the root, written under ``"next"``).
            valid: bool ``[*B, H]`` key of :meth:`plan_rollout`'s output, ``False``
                after the first predicted ``done``.
            carried_elites: where an :class:`~.budget.EliteCarryOver` with
                ``across_rounds`` carries its elites ``[*B, k, H, *A]`` (as ``previous_mean``).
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
        device: torch.device | str | None = None,
        **deprecated,
    ) -> None:
        if deprecated:  # 0.1's keywords, moved into the objects (CHANGELOG.md)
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
        device = None if device is None else check_device(device)
        shift_arg, shift = shift, make_shift(shift)
        proposal = GaussianProposal() if proposal is None else proposal
        stepper = make_stepper(env, stepper=stepper)  # a given one must step env itself
        iterations = DMDIterations() if iterations is None else iterations
        horizon = check_int("horizon", horizon, 1)
        self.alpha, self.num_candidates, self.gamma, self.never_worse = check_planner_settings(
            alpha=alpha,
            num_candidates=num_candidates,
            gamma=gamma,
            never_worse=never_worse,
            policy_candidates=shift.policy_candidates,
        )
        utility = CEMEliteUtility(elite_fraction=0.1) if utility is None else utility
        if not callable(utility):
            raise ValueError(f"utility must be a callable DMDUtility; got {utility!r}")
        if not isinstance(iterations, DMDIterations):
            raise ValueError(f"iterations must be a DMDIterations or None; got {iterations!r}")
        if tail is not None and not isinstance(tail, PolicyTail):
            raise ValueError(f"tail must be a PolicyTail or None; got {tail!r}")
        self._validate(shift, shift_arg, proposal, policy, tail)
        super().__init__(env=env)
        self.policy, self.value, self.utility, self.shift = policy, value, utility, shift
        self.proposal, self.stepper, self.iterations = proposal, stepper, iterations
        self.tail = tail
        self._obs_keys = list(env.observation_spec.keys(True, True))
        self.tensor_keys = self._AcceptedKeys(action=env.action_key, reward=env.reward_key)
        for part in reversed(self._carried_parts()):  # a part built with its own keys keeps
            for key, attr in part.key_attrs.items():  # them (the shift's is_init first)
                setattr(self.tensor_keys, key, getattr(part, attr))
        self.set_keys()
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
    def _validate(shift: DMDShift, shift_arg, proposal, policy, tail) -> None:
        """The check across the parts: a policy where one is read."""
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
        keys, carried = self.tensor_keys, []
        for part in self._carried_parts():  # the parts read the planner's keys
            for key, attr in part.key_attrs.items():
                setattr(part, attr, getattr(keys, key))
            carried += part.carried_keys
        self.in_keys = [*self._obs_keys, *([keys.is_init] if carried else []), *carried]
        self.out_keys = [keys.action, *map(next_key, carried)]

    def _carried_parts(self) -> list[CarriedState]:
        """The parts that carry state across rounds (:mod:`.carried`): the shift, the elites."""
        carry = self.iterations.elite_carry
        return [self.shift] + ([carry] if carry is not None else [])

    def make_tensordict_primer(self):
        """A :class:`~torchrl.envs.transforms.TensorDictPrimer` for the carried state.

        Append it to the (real) env the planner acts in, so that the previous
        mean of a :class:`~.shifts.PreviousMeanShift` and the elites of an
        :class:`~.budget.EliteCarryOver` are part of the env's specs (carried by
        ``step_mdp``, kept by collectors, reset with the env). The zero-filled
        state of a reset is ignored where ``"is_init"`` is set.

        Examples:
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0,
            ...     shift="previous")
            >>> list(planner.make_tensordict_primer().primers.keys())
            ['_dmd_previous_mean']
        """
        spec, num_elites = {}, _round.num_elites(self)
        for part in self._carried_parts():
            spec.update(
                part.state_spec(self.horizon, self.action_spec.shape, num_elites=num_elites)
            )
        return TensorDictPrimer(spec, expand_specs=True)

    # ------------------------------------------------------------------ public API
    def forward(self, tensordict: TensorDictBase, tensordict_out=None, **kwargs) -> TensorDictBase:
        """One planning round: writes the first action and the carried state (:mod:`.carried`).

        The carried state (the ``"previous"`` shift's warm start, the carried elites) goes
        under ``("next", key)``, where ``step_mdp`` moves it to the next step's root (see
        :meth:`make_tensordict_primer`), as TorchRL's ``TdMpc2Planner`` carries its own.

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
        self._write_state(tensordict_out, out)
        return tensordict_out

    def _write_state(self, td: TensorDictBase, out: dict) -> None:
        """The round's carried state under ``"next"``: the shift's mean, the elites."""
        self.shift.write(td, out["mean"])
        if "elites" in out:
            self.iterations.elite_carry.write(td, out["elites"])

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

        The carried state for the next round (a ``"previous"`` shift's mean, the carried
        elites) is written into ``td`` under ``"next"``, as :meth:`forward` writes it
        (``step_mdp(td)`` or ``td.update(td["next"])`` plans the same states again with it).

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
        self._write_state(td, out)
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
    _plan = _round.plan  # the prior, the DMD iterations and the round's data (:mod:`._round`)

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
        return self.tail.rollout(self.stepper, state, self._policy, first_step=self.horizon)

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
        fast, keys = cached_actor_on_tensors(self.__dict__, self.policy), self.tensor_keys
        noise = policy_noise(
            self.policy, fast, start_td, action_key=keys.action, scale_key=keys.scale
        )
        return noise.reshape(*td.batch_size, *self.action_spec.shape)

    def _project(self, action: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(action, self._high), self._low)
