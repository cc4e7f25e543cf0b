"""What the inner loop stores into ``D_MPC``: the labels and the actions of its transitions.

SAC's critic fits the stored labels at the stored actions, so *which* model
prediction labels a planned transition and *which* action is stored matter as
much as the plan itself (issue 18, causes 2 and 4). Two small strategy objects,
each owning its knobs, decide it; the
:class:`~torchrl_demorl.collectors.ModelRolloutCollector` applies them to the
flat ``[N]`` batch of stored transitions, actions first, then labels:

- :class:`StoredActions`: :class:`PlannedActions` (the rollout's own actions,
  today), :class:`PolicyNoiseActions` (the plan's action plus the policy's own
  sampling noise at that state) or :class:`PolicyActionsAtPlannedStates` (the
  policy's own sample at the plan's states), labels recomputed at the new action, or
  :class:`PlanAndPolicyActions` (both the planned and the policy's transition) and its
  control :class:`TwoPolicyActions` (two of the policy's own, no planned action).
- :class:`TransitionLabels`: :class:`SelectingElite` (the elite that scored the
  candidates, today), :class:`IndependentElite` (MoPAC: another random elite),
  :class:`EliteMean` (PETS' expectation) or :class:`Pessimistic` (MOPO: elite
  mean minus the elites' disagreement).

A batch holds ``"observation"``, the action, the elite slot the rollout ran on
(the model env's ``member_key``, ``"model_member"``, where it recorded one) and
``("next", ...)`` ``observation``, ``reward``, ``terminated`` and ``done``. Each
relabelling is one batched model call over all ``N`` transitions; ``terminated``
and ``done`` are recomputed from the relabelled next observation with the world
model's termination rule. :func:`make_labels` and :func:`make_stored_actions`
build them from the names a recipe's config uses.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType

from torchrl_demorl.planners._tensor_policy import policy_action, tanh_normal_actor_on_tensors
from torchrl_demorl.validation import check_choice, check_keys, check_range

__all__ = [
    "EliteMean",
    "IndependentElite",
    "LABELS",
    "Pessimistic",
    "PlanAndPolicyActions",
    "PlannedActions",
    "PolicyActionsAtPlannedStates",
    "PolicyNoiseActions",
    "STORED_ACTIONS",
    "TwoPolicyActions",
    "SelectingElite",
    "StoredActions",
    "TransitionLabels",
    "make_labels",
    "make_stored_actions",
]


# ---------------------------------------------------------------------------- helpers
def _world_model(model_env):
    """The model env's :class:`~torchrl_demorl.models.WorldModel`, or ``None``."""
    from torchrl_demorl.models.world_model import WorldModel

    world_model = getattr(model_env, "world_model", None)
    ok = isinstance(world_model, WorldModel) and callable(getattr(model_env, "step_tensors", None))
    return world_model if ok else None


def _check_ensemble_env(what: str, model_env) -> None:
    if _world_model(model_env) is None:
        raise ValueError(
            f"{what} relabels with the elites of a learned ensemble: it needs an "
            f"EnsembleModelEnv (a WorldModel with step_tensors); {type(model_env).__name__} has "
            "none: use labels=SelectingElite() (the rollout's own labels)"
        )


def _member_key(model_env):
    return getattr(model_env, "member_key", "model_member")


def _with_labels(model_env, batch: TensorDictBase, next_obs, reward, terminated=None):
    """A copy of ``batch`` with new ``next`` labels (terminated recomputed where not given)."""
    obs, action = batch.get("observation"), batch.get(model_env.action_key)
    if terminated is None:
        terminated = _world_model(model_env).termination_fn(obs, action, next_obs)
    out = batch.clone()
    old = out.get(("next", "observation"))
    out.set(("next", "observation"), next_obs.to(old.dtype).reshape(old.shape))
    old_reward = out.get(("next", model_env.reward_key))
    out.set(("next", model_env.reward_key), reward.to(old_reward.dtype).reshape(old_reward.shape))
    old_term = out.get(("next", "terminated"))
    terminated = terminated.to(old_term.dtype).reshape(old_term.shape)
    out.set(("next", "terminated"), terminated)
    out.set(("next", "done"), terminated.clone())  # imagined transitions are never truncated
    return out


# ---------------------------------------------------------------------------- labels
class TransitionLabels:
    """Which model prediction labels the stored transitions of ``D_MPC`` (base class).

    Subclasses implement :meth:`relabel`: the same ``(s, a)`` of a flat ``[N]``
    batch, with new ``("next", "observation")``, ``("next", "reward")``,
    ``("next", "terminated")`` and ``("next", "done")`` (terminations recomputed
    from the new next observation with the world model's termination rule), in
    one batched model call.

    Examples:
        >>> SelectingElite().name, IndependentElite().name, Pessimistic(penalty=2.0)
        ('selecting', 'independent', Pessimistic(penalty=2.0))
    """

    name: str = ""
    #: whether :meth:`relabel` returns the batch as it came (today's labels)
    identity: bool = False

    def check(self, model_env) -> None:
        """Refuse, before any rollout, a model env these labels cannot be computed on."""
        _check_ensemble_env(f"labels={self!r}", model_env)

    def relabel(self, model_env, batch: TensorDictBase) -> TensorDictBase:
        """The transitions of ``batch`` (``[N]``) with new labels at the same ``(s, a)``."""
        raise NotImplementedError

    def _check_batch(self, model_env, batch: TensorDictBase) -> None:
        """The model env (:meth:`check`) and the keys :meth:`relabel` reads, before any call."""
        self.check(model_env)
        keys = ["observation", model_env.action_key, ("next", "observation")]
        keys += [("next", model_env.reward_key), ("next", "terminated")]
        check_keys(f"the batch relabelled by {self!r}", batch, keys)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class SelectingElite(TransitionLabels):
    """Today's labels: the rollout's own prediction, on the elite that scored the candidates.

    The identity: the transitions are stored as the model rollout produced them
    (Algorithm 1 of M-DeMoRL, Mishra et al. 2022: "roll ``mu_t`` out on the
    model and push its transitions to ``D_MPC``"). With the planner's default
    ``scoring="mean"`` the rollout of ``mu`` runs on the very elite that scored
    (and so selected) the candidates: the labels inherit the optimiser's curse
    (Smith & Winkler 2006), biased upward where that elite is optimistic.

    Examples:
        >>> from tensordict import TensorDict
        >>> batch = TensorDict({"observation": torch.zeros(2, 3)}, [2])
        >>> SelectingElite().relabel(None, batch) is batch
        True
    """

    name = "selecting"
    identity = True

    def check(self, model_env) -> None:
        """Any model env: nothing is recomputed."""

    def relabel(self, model_env, batch: TensorDictBase) -> TensorDictBase:
        return batch


class IndependentElite(TransitionLabels):
    """Each transition relabelled by a random elite other than the one that scored it (MoPAC).

    MoPAC (Morgan et al. 2021, "Model Predictive Actor-Critic") stores planned
    transitions predicted by a freshly drawn random ensemble member, so that the
    sample whose errors the optimiser climbed does not also write the labels.
    Here each transition at its stored ``(s, a)`` gets the elite slot
    ``(m + U{1, ..., E-1}) mod E`` (uniform over the ``E - 1`` other elites; the
    elite itself when ``E = 1``; a random elite where the batch records none)
    and the world model's own propagation and sampling (``step_tensors(...,
    scoring="sample")``: a sampling model adds fresh noise), one batched call
    (TS1 layout) over all transitions. Draws come from the world model's
    ``generator`` when it has one.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.envs import EnsembleModelEnv
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
        >>> ens = ProbabilisticEnsemble(4, 4, num_members=4, num_elites=3, hidden_features=8)
        >>> env = EnsembleModelEnv(WorldModel(ens, observation_dim=3, action_dim=1),
        ...     action_spec=Bounded(-1.0, 1.0, shape=(1,)))
        >>> batch = TensorDict({"observation": torch.randn(6, 3), "action": torch.zeros(6, 1),
        ...     "model_member": torch.tensor([0, 1, 2, 0, 1, 2]), "next": {
        ...     "observation": torch.zeros(6, 3), "reward": torch.zeros(6, 1),
        ...     "terminated": torch.zeros(6, 1, dtype=torch.bool),
        ...     "done": torch.zeros(6, 1, dtype=torch.bool)}}, [6])
        >>> out = IndependentElite().relabel(env, batch)
        >>> bool((out["model_member"] != batch["model_member"]).all())
        True
    """

    name = "independent"

    @torch.no_grad()
    def relabel(self, model_env, batch: TensorDictBase) -> TensorDictBase:
        self._check_batch(model_env, batch)
        world_model = _world_model(model_env)
        num_elites = world_model.ensemble.num_elites
        key = _member_key(model_env)
        obs, action = batch.get("observation"), batch.get(model_env.action_key)
        n = batch.shape[0]
        member = batch.get(key, None)
        if member is not None:  # integer slots in [0, E): a wrong one would silently wrap
            world_model._check_member_slot(member, batch.batch_size)
        if member is None:
            member = model_env.draw_members((n,))
        elif num_elites > 1:
            offset = torch.randint(
                1, num_elites, (n,), device=member.device, generator=world_model.generator
            )
            member = (member.to(torch.long) + offset) % num_elites
        next_obs, reward, terminated = model_env.step_tensors(
            obs, action, member=member, scoring="sample"
        )
        out = _with_labels(model_env, batch, next_obs, reward, terminated)
        out.set(key, member)  # the elite that labelled each transition now
        return out


class EliteMean(TransitionLabels):
    """Labels from the mean over elites of their mean predictions (PETS' expectation).

    The expectation propagation of PETS (Chua et al. 2018), used as a label:
    ``(1/E) sum_e mu_e(s, a)`` for the next observation and the reward, a
    deterministic estimate that no single elite's error dominates (issue 18
    measured a HalfCheetah reward bias of 0.000/step with it, against +0.035 for
    the selecting elite). One forward through every elite
    (:meth:`~torchrl_demorl.models.WorldModel.predict_elites`).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.envs import EnsembleModelEnv
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
        >>> ens = ProbabilisticEnsemble(4, 4, num_members=4, num_elites=3, hidden_features=8)
        >>> wm = WorldModel(ens, observation_dim=3, action_dim=1)
        >>> env = EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
        >>> obs, act = torch.randn(4, 3), torch.zeros(4, 1)
        >>> batch = TensorDict({"observation": obs, "action": act, "next": {
        ...     "observation": obs, "reward": torch.zeros(4, 1),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = EliteMean().relabel(env, batch)
        >>> torch.allclose(out["next", "reward"], wm.predict_elites(obs, act)[1].mean(0))
        True
    """

    name = "elite_mean"

    def _elites(self, model_env, batch):
        self._check_batch(model_env, batch)
        world_model = _world_model(model_env)
        return world_model.predict_elites(batch.get("observation"), batch.get(model_env.action_key))

    @torch.no_grad()
    def relabel(self, model_env, batch: TensorDictBase) -> TensorDictBase:
        next_obs, reward = self._elites(model_env, batch)
        return _with_labels(model_env, batch, next_obs.mean(0), reward.mean(0))


class Pessimistic(EliteMean):
    """MOPO's pessimistic labels: elite mean, reward minus ``penalty`` x the elites' disagreement.

    MOPO (Yu et al. 2020, "Model-based Offline Policy Optimization") trains on
    ``r~(s, a) = r(s, a) - lambda u(s, a)`` with ``u`` an estimate of the model
    error. Here the labels are :class:`EliteMean`'s and ``u`` is the ensemble
    *disagreement* variant of MOPO's code (``penalty_learned_var=False`` in
    tianheyu927/mopo's ``fake_env.py``)::

        u(s, a) = max_e || mu_e^obs(s, a) - (1/E) sum_j mu_j^obs(s, a) ||_2

    the largest Euclidean distance of an elite's mean next observation from the
    elites' mean, in observation units (unnormalised, as MOPO's
    ``normalize_diffs=False``). Disagreement rather than MOPO's default (the
    largest learned standard deviation, an aleatoric estimate): the bias this
    removes is epistemic, the planner climbing the errors of one elite where the
    elites disagree, and the learned variance is bounded by the ensemble's
    log-variance bounds whatever the elites think. The reward is therefore never
    above :class:`EliteMean`'s, and equal to it exactly where the elites agree.

    Args:
        penalty: ``lambda >= 0``, finite (MOPO: 1.0 on most D4RL tasks), in reward per
            unit of observation distance.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.envs import EnsembleModelEnv
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
        >>> ens = ProbabilisticEnsemble(4, 4, num_members=4, num_elites=3, hidden_features=8)
        >>> env = EnsembleModelEnv(WorldModel(ens, observation_dim=3, action_dim=1),
        ...     action_spec=Bounded(-1.0, 1.0, shape=(1,)))
        >>> obs = torch.randn(4, 3)
        >>> batch = TensorDict({"observation": obs, "action": torch.zeros(4, 1), "next": {
        ...     "observation": obs, "reward": torch.zeros(4, 1),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> mean = EliteMean().relabel(env, batch)["next", "reward"]
        >>> low = Pessimistic(penalty=1.0).relabel(env, batch)["next", "reward"]
        >>> bool((low <= mean).all())
        True
    """

    name = "pessimistic"

    def __init__(self, *, penalty: float = 1.0) -> None:
        self.penalty = check_range("penalty", penalty, 0.0, math.inf, open_high=True)

    @staticmethod
    def disagreement(elite_next_observation: torch.Tensor) -> torch.Tensor:
        """``u``: the largest distance of an elite's mean next observation from their mean.

        Args:
            elite_next_observation: ``[E, ..., obs_dim]``.

        Returns:
            ``[..., 1]``.

        Examples:
            >>> Pessimistic.disagreement(torch.tensor([[[0.0, 0.0]], [[3.0, 4.0]]]))
            tensor([[2.5000]])
        """
        diff = elite_next_observation - elite_next_observation.mean(0, keepdim=True)
        return diff.norm(dim=-1).amax(0).unsqueeze(-1)

    @torch.no_grad()
    def relabel(self, model_env, batch: TensorDictBase) -> TensorDictBase:
        next_obs, reward = self._elites(model_env, batch)
        reward = reward.mean(0) - self.penalty * self.disagreement(next_obs)
        return _with_labels(model_env, batch, next_obs.mean(0), reward)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(penalty={self.penalty})"


#: name in a recipe's config -> labels class
LABELS = {
    "selecting": SelectingElite,
    "independent": IndependentElite,
    "elite_mean": EliteMean,
    "pessimistic": Pessimistic,
}


def make_labels(name: str, *, penalty: float = 1.0) -> TransitionLabels:
    """The labels named ``name`` (``selecting``, ``independent``, ``elite_mean``, ``pessimistic``).

    Args:
        name: a key of :data:`LABELS`.
        penalty: MOPO's ``lambda``, read by ``pessimistic`` only.

    Examples:
        >>> make_labels("pessimistic", penalty=0.5)
        Pessimistic(penalty=0.5)
        >>> make_labels("mean")
        Traceback (most recent call last):
        ...
        ValueError: unknown labels 'mean'; valid choices: 'elite_mean', 'independent', 'pessimistic', 'selecting'
    """
    check_choice("labels", name, LABELS)
    # checked whatever the labels, so that a bad penalty is not ignored until labels change
    penalty = check_range("penalty", penalty, 0.0, math.inf, open_high=True)
    if name == "pessimistic":
        return Pessimistic(penalty=penalty)
    return LABELS[name]()


# ---------------------------------------------------------------------------- actions
class StoredActions:
    """Which actions the stored transitions carry (base class).

    :meth:`resample` returns the batch with its actions replaced and, where they
    changed, its labels recomputed at the new ``(s, a)`` by the elite the rollout
    ran on (the :class:`SelectingElite` labels of the new action; any other
    :class:`TransitionLabels` then relabel from there).

    Examples:
        >>> PlannedActions().name, PolicyNoiseActions().name
        ('plan', 'plan_with_policy_noise')
    """

    name: str = ""
    identity: bool = False
    #: whether :meth:`resample` reads the policy
    needs_policy: bool = False
    #: stored transitions per kept transition of the rollout
    transitions_per_state: int = 1

    def resample(self, model_env, batch: TensorDictBase, *, policy=None) -> TensorDictBase:
        """The transitions of ``batch`` (``[N]``) with their stored actions (and labels)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class PlannedActions(StoredActions):
    """Today's actions: those the rollout executed (the plan's, or the policy's where kept).

    One action per state: M-DeMoRL's Algorithm 1 stores the rollout of the
    optimised mean ``mu_t`` as it was played.

    Examples:
        >>> from tensordict import TensorDict
        >>> batch = TensorDict({"action": torch.zeros(2, 1)}, [2])
        >>> PlannedActions().resample(None, batch) is batch
        True
    """

    name = "plan"
    identity = True

    def resample(self, model_env, batch, *, policy=None):
        return batch


class _PolicyResampledActions(StoredActions):
    """Stored actions made from the policy at the stored states, labelled again (shared part)."""

    needs_policy = True

    def __init__(self, *, policy=None) -> None:
        self.policy = _check_policy(policy, owner=type(self).__name__)

    def _actions(self, planned, mean, sample) -> torch.Tensor:
        """The new actions from the planned ones and the policy's mean and sample."""
        raise NotImplementedError

    @torch.no_grad()
    def resample(self, model_env, batch, *, policy=None):
        policy = _require_policy(self, policy)
        check_keys(f"the batch given to {self!r}", batch, ["observation", model_env.action_key])
        if batch.shape[0] == 0:
            return batch
        fast = self.__dict__.get("_fast")
        if fast is None or fast[0] is not policy:
            fast = (policy, tanh_normal_actor_on_tensors(policy))
            self.__dict__["_fast"] = fast
        action_key = model_env.action_key
        obs, planned = batch.get("observation"), batch.get(action_key)
        kwargs = {"action_key": action_key, "scale_key": "scale"}
        mean = policy_action(policy, fast[1], obs, ExplorationType.DETERMINISTIC, **kwargs)[0]
        sample = policy_action(policy, fast[1], obs, ExplorationType.RANDOM, **kwargs)[0]
        action = self._actions(planned, mean.to(planned), sample.to(planned))
        spec = model_env.action_spec
        low, high = getattr(spec, "low", None), getattr(spec, "high", None)
        if low is not None and high is not None:
            action = torch.maximum(torch.minimum(action, high.to(action)), low.to(action))
        return _step_selecting(model_env, batch, action)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(policy={type(self.policy).__name__ if self.policy else None})"
        )


class PolicyNoiseActions(_PolicyResampledActions):
    """The plan's action plus the policy's own sampling noise at that state.

    ``a = clip(a_plan + (pi_sample(s) - pi_mean(s)))`` on the action bounds: the
    stored actions vary around the plan as SAC's own samples vary around its
    mean, so that the critic sees several actions near a planned state rather
    than one deterministic action per state (issue 18, cause 4: with one action
    per state the critic cannot tell good states from good actions; TD-M(PC)^2,
    arXiv 2502.03550, reports the same for planner data fed to SAC). The labels
    are recomputed at the new ``(s, a)`` by the elite the rollout ran on (the
    model env's own ``step``, one batched call); the chosen
    :class:`TransitionLabels` relabel from there.

    Args:
        policy: the stochastic policy (e.g. SAC's ``ProbabilisticActor``); ``None``:
            the collector's (or its planner's) policy.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> env = PendulumDynamicsEnv()
        >>> actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(8,))
        >>> obs = torch.tensor([[1.0, 0.0, 0.0]] * 4)
        >>> batch = TensorDict({"observation": obs, "action": torch.full((4, 1), 1.9), "next": {
        ...     "observation": obs, "reward": torch.zeros(4, 1),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = PolicyNoiseActions(policy=actor).resample(env, batch)
        >>> bool((out["action"] != 1.9).any()), bool((out["action"].abs() <= 2.0).all())
        (True, True)
    """

    name = "plan_with_policy_noise"

    def _actions(self, planned, mean, sample):
        return planned + (sample - mean)


class PolicyActionsAtPlannedStates(_PolicyResampledActions):
    """The policy's own sampled action at each state the plan visited, labelled by the model.

    A decomposition of the planned data (issue 18): the *states* are the plan's
    (those its rollout reaches), the *actions* are what SAC's policy samples there,
    as MBPO stores at the states its own rollouts reach, and the labels are one
    model step at the new ``(s, a)`` on the rollout's elite. Paired with
    :class:`PlannedActions` it separates the harm of the states the plans reach from
    that of the planned actions themselves.

    Args:
        policy: the stochastic policy; ``None``: the collector's (or its planner's).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> env = PendulumDynamicsEnv()
        >>> actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(8,))
        >>> obs = torch.tensor([[1.0, 0.0, 0.0]] * 4)
        >>> batch = TensorDict({"observation": obs, "action": torch.full((4, 1), 1.9), "next": {
        ...     "observation": obs, "reward": torch.zeros(4, 1),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = PolicyActionsAtPlannedStates(policy=actor).resample(env, batch)
        >>> bool((out["action"] != 1.9).all()), torch.equal(out["observation"], obs)  # new actions
        (True, True)
    """

    name = "policy_at_planned_states"

    def _actions(self, planned, mean, sample):
        return sample


class _WithPolicySampleAtEachState(StoredActions):
    """``[2N]``: a first transition per state (:meth:`_first`), then the policy's sample
    there labelled by one model step (shared part of the two-per-state strategies)."""

    needs_policy = True
    transitions_per_state = 2

    def __init__(self, *, policy=None) -> None:
        self.policy = _check_policy(policy, owner=type(self).__name__)
        self._policy_actions = PolicyActionsAtPlannedStates(policy=policy)

    def _first(self, model_env, batch, policy) -> TensorDictBase:
        raise NotImplementedError

    def resample(self, model_env, batch, *, policy=None):
        policy = _require_policy(self, policy)
        first = self._first(model_env, batch, policy)
        second = self._policy_actions.resample(model_env, batch, policy=policy)
        keys = batch.keys(True, True)
        return torch.cat([first.select(*keys), second.select(*keys)], 0)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(policy={type(self.policy).__name__ if self.policy else None})"
        )


class PlanAndPolicyActions(_WithPolicySampleAtEachState):
    """Both at every kept state: the planned transition and the policy's own sampled one.

    The batch ``[N]`` becomes ``[2N]``: first the rollout's transitions as planned
    (:class:`PlannedActions`), then the same states with the policy's sampled action,
    labelled by one model step on the rollout's elite
    (:class:`PolicyActionsAtPlannedStates`). SAC's critic is then fitted at the planned
    action *and* at the policy's own actions of the same states, so that
    ``Q(s, pi(s))``, which the actor climbs, is not an extrapolation from one planned
    action per state (issue 18: at the plan's states SAC learns no better from the
    policy's actions than from the planned ones; at real states the planned actions alone
    fall short of the policy's own). Two stored transitions per kept state: at equal
    imagined volume, half the start states.

    Args:
        policy: the stochastic policy; ``None``: the collector's (or its planner's).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> env = PendulumDynamicsEnv()
        >>> actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(8,))
        >>> obs = torch.tensor([[1.0, 0.0, 0.0]] * 4)
        >>> batch = TensorDict({"observation": obs, "action": torch.full((4, 1), 1.9), "next": {
        ...     "observation": obs, "reward": torch.zeros(4, 1),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = PlanAndPolicyActions(policy=actor).resample(env, batch)
        >>> out.shape, bool((out["action"][:4] == 1.9).all())
        (torch.Size([8]), True)
    """

    name = "plan_and_policy"

    def _first(self, model_env, batch, policy):
        return batch  # the planned transitions as they are


class TwoPolicyActions(_WithPolicySampleAtEachState):
    """Two of the policy's own sampled transitions at every kept state, no planned one.

    The control of :class:`PlanAndPolicyActions`: the same ``[2N]`` layout, the same
    states and the same labels (one model step on the rollout's elite), with the planned
    transition replaced by a second, independent policy sample
    (:class:`PolicyActionsAtPlannedStates` twice). Two runs that differ only in this
    choice separate what the planned *actions* do to SAC from what the planner's *states*
    (its start states, the branch states of ``ModelRolloutCollector(branch_steps=k)``) do
    (issue 18).

    Args:
        policy: the stochastic policy; ``None``: the collector's (or its planner's).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> env = PendulumDynamicsEnv()
        >>> actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(8,))
        >>> obs = torch.tensor([[1.0, 0.0, 0.0]] * 4)
        >>> batch = TensorDict({"observation": obs, "action": torch.full((4, 1), 1.9), "next": {
        ...     "observation": obs, "reward": torch.zeros(4, 1),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = TwoPolicyActions(policy=actor).resample(env, batch)
        >>> out.shape, bool((out["action"] != 1.9).all())  # no planned action is kept
        (torch.Size([8]), True)
        >>> bool((out["action"][:4] != out["action"][4:]).all())  # two independent samples
        True
    """

    name = "policy_twice"

    def _first(self, model_env, batch, policy):
        return self._policy_actions.resample(model_env, batch, policy=policy)


def _require_policy(owner: StoredActions, given):
    """``owner``'s own policy, else ``given`` (the collector's), else one ``ValueError``."""
    policy = owner.policy if owner.policy is not None else given
    if policy is None:
        name = type(owner).__name__
        raise ValueError(
            f"{name} needs a policy (it samples the policy at the stored states): pass "
            f"{name}(policy=...) or a collector/planner with a policy"
        )
    return policy


def _check_policy(policy, *, owner: str = "make_stored_actions"):
    """``policy`` if it is ``None`` or a tensordict module, else one ``TypeError``."""
    if policy is not None and not isinstance(policy, TensorDictModuleBase):
        raise TypeError(
            f"the policy of {owner} must be a tensordict module (e.g. SAC's "
            f"ProbabilisticActor) or None (the collector's), got {type(policy).__name__}"
        )
    return policy


def _step_selecting(model_env, batch: TensorDictBase, action: torch.Tensor) -> TensorDictBase:
    """``batch`` at new actions, labelled by one model step on the rollout's own elite."""
    key = _member_key(model_env)
    state_keys = ["observation"] + ([key] if key in batch.keys() else [])
    td = batch.select(*state_keys).clone()
    td.set(model_env.action_key, action)
    stepped = model_env.step(td)
    out = batch.clone()
    out.set(model_env.action_key, action)
    return _with_labels(
        model_env,
        out,
        stepped.get(("next", "observation")),
        stepped.get(("next", model_env.reward_key)),
        stepped.get(("next", "terminated")),
    )


#: name in a recipe's config -> stored-actions class
STORED_ACTIONS = {
    "plan": PlannedActions,
    "plan_with_policy_noise": PolicyNoiseActions,
    "policy_at_planned_states": PolicyActionsAtPlannedStates,
    "plan_and_policy": PlanAndPolicyActions,
    "policy_twice": TwoPolicyActions,
}


def make_stored_actions(name: str, *, policy=None) -> StoredActions:
    """The stored actions named ``name`` (a key of :data:`STORED_ACTIONS`).

    Examples:
        >>> make_stored_actions("plan")
        PlannedActions()
        >>> make_stored_actions("noise")
        Traceback (most recent call last):
        ...
        ValueError: unknown stored_actions 'noise'; valid choices: 'plan', 'plan_and_policy', 'plan_with_policy_noise', 'policy_at_planned_states', 'policy_twice'
    """
    check_choice("stored_actions", name, STORED_ACTIONS)
    _check_policy(policy)  # whatever the name, so that a bad policy is not ignored
    cls = STORED_ACTIONS[name]
    return cls(policy=policy) if cls.needs_policy else cls()
