"""Imagined-transition collector: start states from ``D_ENV``, rollouts on the model."""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterator, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import BaseCollector
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl._utils import valid_until_done
from torchrl_demorl.collectors.stored_data import (
    PlannedActions,
    SelectingElite,
    StoredActions,
    TransitionLabels,
)
from torchrl_demorl.data.mixed import TRANSITION_KEYS
from torchrl_demorl.evaluation import gain_summary, state_shift, true_gain_of_round
from torchrl_demorl.schedules import TruncatedLinearSchedule
from torchrl_demorl.validation import check_finite, check_int, check_keys, key_name


class ModelRolloutCollector(BaseCollector):
    """Yields batches of imagined transitions for ``D_MPC`` (Algorithm 1's inner loop).

    Each batch samples ``num_start_states`` observations uniformly from the
    real buffer ``D_ENV`` (``x_{t,0}``), then either

    - plans with a :class:`~torchrl_demorl.planners.DMDMPCPlanner` on the
      model env and rolls the optimised sequence ``mu_t`` out
      (``planner.plan_rollout``: M-DeMoRL / MoPAC), or
    - rolls the policy itself out on the model, sampling its actions
      (``planner=None``: MBPO),

    for ``horizon`` steps, and returns the transitions up to and including the
    first predicted ``done`` of each trajectory, flattened to ``[N]`` and
    restricted to :data:`~torchrl_demorl.data.TRANSITION_KEYS`. Horizon and
    number of start states follow truncated-linear schedules over epochs, which
    the collector owns (:attr:`horizon_schedule`, :attr:`start_schedule`);
    :meth:`set_epoch` moves them and is the one place that writes the planner's
    horizon.

    It is a TorchRL collector (:class:`~torchrl.collectors.BaseCollector`): an
    iterator (``for batch in collector``, ``total_batches`` of them, endless by
    default), with ``update_policy_weights_`` (weights copied in place into the
    policy: the planner's, else the collector's), ``next()`` (one batch at a time, as
    :class:`~torchrl_demorl.model_based.ModelBasedImagination` draws them), ``set_seed``
    (the model env's generator), ``state_dict``/``load_state_dict`` (epoch and batches
    made) and ``shutdown``, so code written for TorchRL's collectors and trainers takes it.
    :attr:`last_stats` holds the statistics of the last batch (planner
    improvement, sizes, terminal share, and ``state_shift``: the standardised mean
    difference of the stored states from the round's real start states,
    :func:`~torchrl_demorl.evaluation.state_shift`).

    With a planner, each start state contributes the optimised sequence's
    rollout only where it scores at least as well on the model as the
    policy's own rollout from the same state (the planner's ``never_worse``
    rule, on by default); :attr:`last_stats` then holds ``improvement >= 0``
    and ``plan_used_fraction``, the share of start states whose plan was kept.
    With ``true_gain`` (a :class:`~torchrl_demorl.evaluation.SimulatorReplay`
    of the real task), the first ``true_gain_states`` start states of each
    batch are replayed in the real simulator, plan and policy, and
    :attr:`last_stats` adds ``true_gain`` (mean over those states of the plan's
    true ``H``-step gain over the policy), ``true_data_gain`` (the same for the
    data kept), ``predicted_gain`` and ``true_gain_sign_agreement``; with
    ``true_gain_tail_steps > 0`` also ``true_tail_gain``: the plan's ``H`` steps
    followed by that many steps of the policy, against the policy throughout
    (whether the states the plans reach are good for the policy afterwards: a
    myopic plan gains in ``H`` steps and loses after them).

    Args:
        model_env: the model env (e.g. :class:`~torchrl_demorl.envs.EnsembleModelEnv`).
        real_buffer: ``D_ENV``, sampled for start states (``None``: set
            :attr:`real_buffer` before the first batch).

    Keyword Args:
        planner: the DMD-MPC planner (must plan on ``model_env``), or ``None``; built
            at any horizon: :meth:`set_epoch` sets it from ``horizon``.
        policy: the policy rolled out when ``planner`` is ``None``.
        num_start_states: start states per batch: a number, ``[epoch_a, epoch_b, y_a,
            y_b]`` or an integer :class:`~torchrl_demorl.schedules.TruncatedLinearSchedule`
            (e.g. one capped by a compute budget, ``schedule.capped(500)``); >= 1 at every
            epoch.
        horizon: ``H``, a number, ``[epoch_a, epoch_b, y_a, y_b]`` or an integer
            schedule; >= 1 at every epoch.
        total_batches: stop after this many batches (``None``: endless).
        true_gain: optional real-simulator replay for the true-gain statistics
            (needs a planner with a policy).
        true_gain_states: how many start states of each batch are replayed.
        true_gain_tail_steps: policy steps after the plan's ``H`` for ``true_tail_gain``
            (``0``: not measured).
        labels: a :class:`~torchrl_demorl.collectors.TransitionLabels`
            (``None``: :class:`~torchrl_demorl.collectors.SelectingElite`, the
            rollout's own labels).
        stored_actions: a :class:`~torchrl_demorl.collectors.StoredActions`
            (``None``: :class:`~torchrl_demorl.collectors.PlannedActions`).
            :class:`~torchrl_demorl.collectors.PolicyNoiseActions` and
            :class:`~torchrl_demorl.collectors.PolicyActionsAtPlannedStates` need a
            planner (the policy path already stores the policy's sampled actions) and
            a policy (their own, the collector's or the planner's).
        store_steps: store only the first ``k`` steps of each rollout (``None``: all).
        branch_steps: with a planner, plan from the real start states *and* from the
            states of the policy's own sampled ``branch_steps``-step model rollout from
            them (MBPO's branched rollout, up to the first predicted ``done``), so that
            the plans start where the policy goes (issue 18: the plans' own states lie
            far from the policy's); ``0``: from the real start states only.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_demorl.data import make_transition_buffer
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> real = make_transition_buffer(100)
        >>> _ = real.extend(TensorDict({"observation": torch.randn(20, 3)}, [20]))
        >>> policy = TensorDictModule(lambda o: -0.5 * o[..., 2:], in_keys=["observation"],
        ...     out_keys=["action"])
        >>> collector = ModelRolloutCollector(PendulumDynamicsEnv(), real, policy=policy,
        ...     num_start_states=8, horizon=[0, 2, 1, 3], total_batches=1)
        >>> [batch.batch_size for batch in collector]  # 8 start states x horizon 1 at epoch 0
        [torch.Size([8])]
        >>> collector.set_epoch(5); collector.horizon
        3
        >>> from torchrl_demorl.schedules import TruncatedLinearSchedule
        >>> starts = TruncatedLinearSchedule(0, 10, 8, 800, integer=True).capped(16)
        >>> capped = ModelRolloutCollector(PendulumDynamicsEnv(), real, policy=policy,
        ...     num_start_states=starts)
        >>> capped.set_epoch(10); capped.next().batch_size  # 16 start states x horizon 1
        torch.Size([16])
    """

    def __init__(
        self,
        model_env: EnvBase,
        real_buffer: ReplayBuffer,
        *,
        planner: TensorDictModuleBase | None = None,
        policy: TensorDictModuleBase | None = None,
        num_start_states: int | list = 400,
        horizon: int | list = 1,
        total_batches: int | None = None,
        true_gain=None,
        true_gain_states: int = 32,
        true_gain_tail_steps: int = 0,
        labels: TransitionLabels | None = None,
        stored_actions: StoredActions | None = None,
        store_steps: int | None = None,
        branch_steps: int = 0,
    ) -> None:
        if not isinstance(model_env, EnvBase):
            raise TypeError(
                "model_env must be a TorchRL model env (e.g. EnsembleModelEnv); got "
                f"{type(model_env).__name__}"
            )
        for name, module in (("planner", planner), ("policy", policy)):
            if module is not None and not callable(module):
                raise TypeError(
                    f"{name} must be a TensorDict module (or None); got {type(module).__name__}"
                )
        if planner is None and policy is None:
            raise ValueError("ModelRolloutCollector needs a planner or a policy to roll out")
        if real_buffer is not None and not isinstance(real_buffer, ReplayBuffer):
            raise TypeError(
                "real_buffer must be a torchrl ReplayBuffer (D_ENV, e.g. make_transition_buffer),"
                f" got {type(real_buffer).__name__}"
            )
        if true_gain is not None and (planner is None or planner.policy is None):
            raise ValueError("true_gain needs a planner with a policy (the gain is over it)")
        true_gain_states = check_int("true_gain_states", true_gain_states, 1)
        self.true_gain_tail_steps = check_int("true_gain_tail_steps", true_gain_tail_steps, 0)
        if total_batches is not None:
            total_batches = check_int("total_batches", total_batches, 1)
        if planner is None:
            _check_policy_writes_action(policy, model_env)
        self.true_gain = true_gain
        self.true_gain_states = true_gain_states
        if planner is not None and getattr(planner, "env", model_env) is not model_env:
            raise ValueError("the planner must plan on the collector's model_env")
        self.model_env = model_env
        self.real_buffer = real_buffer
        self.planner = planner
        self.policy = policy
        self._start_schedule = TruncatedLinearSchedule.from_spec(num_start_states, integer=True)
        self._horizon_schedule = TruncatedLinearSchedule.from_spec(horizon, integer=True)
        for name, sched in (
            ("num_start_states", self._start_schedule),
            ("horizon", self._horizon_schedule),
        ):
            if sched.bounds[0] < 1:
                raise ValueError(f"{name} must be >= 1 at every epoch, got {sched!r}")
        super().__init__()
        self.total_batches = total_batches
        self.batches = 0
        self._set_stored_data(labels, stored_actions, store_steps)
        self.branch_steps = check_int("branch_steps", branch_steps, 0)
        if self.branch_steps and (planner is None or planner.policy is None):
            raise ValueError(
                f"branch_steps={self.branch_steps} plans from the states of the policy's own "
                "model rollout: it needs a planner with a policy; valid without one: 0"
            )
        self.last_stats: dict[str, float] = {}
        self.set_epoch(0)

    def _set_stored_data(self, labels, stored_actions, store_steps) -> None:
        """Check and keep the strategies of what is stored (refused before any rollout)."""
        labels = SelectingElite() if labels is None else labels
        stored_actions = PlannedActions() if stored_actions is None else stored_actions
        if not isinstance(labels, TransitionLabels):
            raise TypeError(
                "labels must be a TransitionLabels (SelectingElite(), IndependentElite(), "
                f"EliteMean() or Pessimistic(penalty=...)) or None, got {labels!r}"
            )
        if not isinstance(stored_actions, StoredActions):
            raise TypeError(
                "stored_actions must be a StoredActions (PlannedActions(), PolicyNoiseActions() "
                f"or PolicyActionsAtPlannedStates()) or None, got {stored_actions!r}"
            )
        labels.check(self.model_env)
        if not stored_actions.identity and self.planner is None:
            raise ValueError(
                f"stored_actions={stored_actions!r} changes planned actions, "
                "but this collector has no planner: the policy's rollout (MBPO) already stores "
                "the policy's sampled actions; valid choices without a planner: PlannedActions()"
            )
        if stored_actions.needs_policy:
            candidates = (getattr(stored_actions, "policy", None), self.policy)
            candidates += (getattr(self.planner, "policy", None),)
            policy = next((p for p in candidates if p is not None), None)
            if policy is None:
                raise ValueError(
                    f"stored_actions={stored_actions!r} needs a policy (it samples it): "
                    "pass one to it, to the collector (policy=) or to the planner; valid "
                    "choices without a policy: PlannedActions()"
                )
            self._actions_policy = policy
        else:
            self._actions_policy = None
        if store_steps is not None:
            store_steps = check_int("store_steps", store_steps, 1)
        self.labels, self.stored_actions, self.store_steps = labels, stored_actions, store_steps

    @property
    def horizon_schedule(self) -> TruncatedLinearSchedule:
        """The horizon's schedule (``horizon=``); read-only: :meth:`set_epoch` follows it."""
        return self._horizon_schedule

    @property
    def start_schedule(self) -> TruncatedLinearSchedule:
        """The start states' schedule (``num_start_states=``); read-only."""
        return self._start_schedule

    def set_epoch(self, epoch: int) -> None:
        """Move the schedules to ``epoch``: the horizon, the start states, the planner's horizon."""
        self.epoch = epoch
        self.horizon = self.horizon_schedule(epoch)
        self.num_start_states = self.start_schedule(epoch)
        if self.planner is not None:
            self.planner.horizon = self.horizon

    # -- TorchRL's collector interface (BaseCollector) ---------------------------
    def iterator(self) -> Iterator[TensorDictBase]:
        """``total_batches`` batches (endless if ``None``), counted across calls."""
        while self.total_batches is None or self.batches < self.total_batches:
            batch = self.next_batch()
            self.batches += 1  # counted once made: a state_dict() between batches says so
            yield batch

    def next(self) -> TensorDictBase | None:
        """The next batch (``None`` once ``total_batches`` are made): TorchRL's ``next()``.

        A batch that raises (non-finite data, no start states) ends TorchRL's generator;
        the next call starts a fresh one, so the collector stays usable after the error.
        """
        try:
            return super().next()
        except Exception:
            self._iterator = None
            raise

    def __len__(self) -> int:
        if self.total_batches is None:
            raise RuntimeError(
                "an endless ModelRolloutCollector (total_batches=None) has no length"
            )
        return self.total_batches

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seed the model env's generator (its member draws and sampling); returns its next seed."""
        if seed is not None:
            seed = check_int("seed", seed, 0)
        return self.model_env.set_seed(seed, static_seed=static_seed)

    def state_dict(self) -> OrderedDict:
        """The schedules' epoch and the batches made (the buffers and model save themselves)."""
        return OrderedDict(epoch=self.epoch, batches=self.batches)

    def load_state_dict(self, state_dict: OrderedDict) -> None:
        """Restore what :meth:`state_dict` returned (a foreign dict is refused, naming its keys)."""
        if not isinstance(state_dict, Mapping):
            raise TypeError(
                "ModelRolloutCollector.load_state_dict needs the mapping state_dict() returned, "
                f"got {type(state_dict).__name__}"
            )
        missing = [key for key in ("epoch", "batches") if key not in state_dict]
        if missing:
            raise KeyError(
                "a ModelRolloutCollector state needs 'epoch' and 'batches' (what state_dict() "
                f"returns); missing {missing}; it has: {sorted(map(str, state_dict))}"
            )
        epoch = check_int("the state's epoch", state_dict["epoch"], 0)
        batches = check_int("the state's batches", state_dict["batches"], 0)
        self.set_epoch(epoch)
        self.batches = batches

    def shutdown(
        self, timeout: float | None = None, close_env: bool = True, raise_on_error: bool = True
    ) -> None:
        """Nothing to release: no worker processes; the model env belongs to its owner."""

    def _maybe_fallback_update(
        self, policy_or_weights=None, *, model_id: str | None = None
    ) -> None:
        """``update_policy_weights_`` without a weight-sync scheme: copy the weights in place.

        The policy is usually the learner's own module (shared, so ``None`` is a no-op);
        a module or a TensorDict / dict of weights is copied into it.
        """
        if policy_or_weights is None:
            return
        target = self.planner.policy if self.planner is not None else self.policy
        if target is None:
            raise RuntimeError("update_policy_weights_: this collector has no policy to update")
        if isinstance(policy_or_weights, torch.nn.Module):
            policy_or_weights = TensorDict.from_module(policy_or_weights)
        elif isinstance(policy_or_weights, dict):
            policy_or_weights = TensorDict(policy_or_weights).unflatten_keys(".")
        elif not isinstance(policy_or_weights, TensorDictBase):
            raise TypeError(
                "update_policy_weights_ takes a module, a TensorDict or a dict of the policy's "
                f"weights (or None), got {type(policy_or_weights).__name__}"
            )
        weights = policy_or_weights.detach()
        check_finite(
            "the weights given to update_policy_weights_",
            {key_name(k): v for k, v in weights.items(True, True)},
        )
        try:
            with torch.no_grad():
                TensorDict.from_module(target).update_(weights)
        except (KeyError, RuntimeError) as error:  # another module's weights, or other shapes
            raise ValueError(
                f"update_policy_weights_: the weights given do not match the policy's "
                f"({type(target).__name__}) parameters: {error}"
            ) from error

    @torch.no_grad()
    def next_batch(self) -> TensorDictBase:
        """One batch of imagined transitions, ``[N]`` (N <= start states x horizon)."""
        if self.real_buffer is None:
            raise RuntimeError(
                "this ModelRolloutCollector has no real buffer (real_buffer=None) to draw start "
                "states from: build it with ModelRolloutCollector(model_env, d_env, ...) or set "
                "collector.real_buffer to D_ENV"
            )
        if len(self.real_buffer) == 0:
            raise RuntimeError("the real buffer is empty: no start states to imagine from")
        start = self.real_buffer.sample(self.num_start_states)
        check_keys("the real buffer's transitions (start states)", start, ["observation"])
        start = TensorDict({"observation": start["observation"]}, start.batch_size)
        start = start.to(self.model_env.device)
        check_finite("the start states sampled from the real buffer", dict(start.items()))
        stats: dict[str, float] = {"horizon": self.horizon, "start_states": self.num_start_states}
        real_start = start
        if self.branch_steps:
            start = self._branched_starts(start)
            stats["planner_start_states"] = start.shape[0]
        if self.planner is not None:
            rollout, plan_stats = self.planner.plan_rollout(start, return_stats=True)
            valid = rollout.get("valid")
            for key in ("plan_return", "policy_return", "improvement"):
                stats[key] = float(plan_stats[key].float().nanmean())
            stats["plan_used_fraction"] = float(plan_stats["used_plan"].float().mean())
            if self.true_gain is not None:
                stats.update(self._true_gain(start, plan_stats))
        else:
            with set_exploration_type(ExplorationType.RANDOM):
                rollout = self.model_env.rollout(
                    self.horizon,
                    self.policy,
                    tensordict=self.model_env.reset(start),
                    auto_reset=False,
                    break_when_any_done=False,
                )
            valid = valid_until_done(rollout.get(("next", "done")).squeeze(-1))
        valid = valid.reshape(rollout.batch_size)
        if self.store_steps is not None:  # the first k planned steps of each trajectory
            steps = torch.arange(valid.shape[-1], device=valid.device) < self.store_steps
            valid = valid & steps
        check_keys("the model rollout", rollout, TRANSITION_KEYS)
        default = self.labels.identity and self.stored_actions.identity
        if default:
            batch = rollout.select(*TRANSITION_KEYS)[valid]
        else:
            batch, label_stats = self._stored(rollout, valid)
            stats.update(label_stats)
        # finite starts can still give NaN/inf (a diverging model, a NaN policy): never yield them
        check_finite(
            "the imagined transitions (model rollout from finite start states)",
            {key_name(key): batch.get(key) for key in TRANSITION_KEYS},
        )
        if self.planner is None:
            _check_actions_in_spec(batch.get("action"), self.model_env.action_spec)
        stats["transitions"] = batch.batch_size.numel()  # TensorDict.numel() is 1 when empty
        stats["mean_reward"] = (
            float(batch["next", "reward"].mean()) if batch.batch_size.numel() else 0.0
        )
        stats["terminal_share"] = (
            float(batch["next", "terminated"].float().mean())
            if batch.batch_size.numel()
            else math.nan
        )
        obs_dim = real_start["observation"].shape[-1]
        stats["state_shift"] = state_shift(  # of the stored states from the real starts
            batch.get("observation").reshape(-1, obs_dim),
            real_start["observation"].reshape(-1, obs_dim),
        )
        self.last_stats = stats
        return batch

    def _branched_starts(self, start: TensorDictBase) -> TensorDictBase:
        """The real start states and the states the policy's sampled model rollout reaches
        from them in ``branch_steps`` steps (those before any predicted ``done``)."""
        with set_exploration_type(ExplorationType.RANDOM):
            rollout = self.model_env.rollout(
                self.branch_steps,
                self.planner.policy,
                tensordict=self.model_env.reset(start),
                auto_reset=False,
                break_when_any_done=False,
            )
        done = rollout.get(("next", "done")).reshape(rollout.batch_size)
        alive = valid_until_done(done) & ~done  # reached, and not a terminal state
        reached = rollout.get(("next", "observation"))[alive]
        states = torch.cat([start["observation"], reached.to(start["observation"])], 0)
        return TensorDict({"observation": states}, [states.shape[0]], device=start.device)

    def _stored(self, rollout: TensorDictBase, valid: torch.Tensor) -> tuple:
        """The kept transitions with the stored actions and labels, and their statistics."""
        member_key = getattr(self.model_env, "member_key", "model_member")
        keys = [*TRANSITION_KEYS] + ([member_key] if member_key in rollout.keys() else [])
        batch = rollout.select(*keys)[valid]
        stats = {}
        batch = self.stored_actions.resample(self.model_env, batch, policy=self._actions_policy)
        if not self.labels.identity:
            selecting = batch.get(("next", "reward"))
            batch = self.labels.relabel(self.model_env, batch)
            stats["relabel_reward_shift"] = (
                float((batch.get(("next", "reward")) - selecting).mean())
                if batch.shape[0]
                else math.nan
            )
        return batch.select(*TRANSITION_KEYS), stats

    def _true_gain(self, start: TensorDictBase, plan_stats: TensorDictBase) -> dict[str, float]:
        k = min(self.true_gain_states, start.shape[0])
        # measurement only: the replay's random draws (a sampled policy, the soft value) must not
        # shift torch's global stream, so that a run with and without true_gain is the same run
        device = torch.device(self.model_env.device)
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            per_state = true_gain_of_round(
                self.planner,
                start["observation"][:k],
                plan_stats[:k],
                self.true_gain,
                tail_steps=self.true_gain_tail_steps,
            )
        summary = gain_summary(per_state)
        out = {
            "true_gain": summary["mean_true_gain"],
            "true_data_gain": summary["mean_true_data_gain"],
            "predicted_gain": summary["mean_predicted_gain"],
            "true_gain_sign_agreement": summary["sign_agreement"],
        }
        if self.true_gain_tail_steps:
            out["true_tail_gain"] = summary["mean_true_tail_gain"]
        return out


def _check_actions_in_spec(action, spec) -> None:
    """Refuse imagined actions the real env could never take (an unbounded policy).

    A float tolerance of ``1e-5`` of the range: a tanh-squashed action mapped onto
    ``[low, high]`` can land one rounding step outside it.
    """
    low, high = getattr(spec, "low", None), getattr(spec, "high", None)
    if action.numel() == 0 or low is None or high is None:
        return
    low, high = low.to(action), high.to(action)
    tol = 1e-5 * (high - low).clamp_min(1.0)
    if bool(((action >= low - tol) & (action <= high + tol)).all()):
        return
    raise ValueError(
        f"the policy's actions lie outside the model env's action spec "
        f"[{low.min().item():g}, {high.max().item():g}] (got min {action.min().item():g}, max "
        f"{action.max().item():g}): bound the policy (e.g. TanhNormal, as make_sac_modules "
        "does) or clip its actions"
    )


def _check_policy_writes_action(policy, model_env: EnvBase) -> None:
    """Refuse, before any rollout, a policy whose declared ``out_keys`` lack the env's action."""
    out_keys = getattr(policy, "out_keys", None)
    action_key = getattr(model_env, "action_key", "action")
    if out_keys is None or action_key in out_keys:
        return
    raise KeyError(
        f"the policy writes {list(out_keys)} but the model env reads the action from "
        f"{action_key!r}: rename the policy's out_keys to {action_key!r}"
    )
