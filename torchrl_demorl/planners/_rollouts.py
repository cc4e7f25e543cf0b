"""The planner's model rollouts, their scores and the round's data (private to :mod:`.dmd_mpc`).

One loop of ``H`` :meth:`~.steppers.ModelStepper.step` calls (:func:`rollout`,
and the policy's closed loop :func:`rollout_policy`), the score ``C = sum_h
gamma^h r_h + gamma^H V(x_H)`` up to the first ``done``, optionally after a
:class:`~.tail.PolicyTail` of policy steps (:func:`score`), and the transitions a
round keeps with its statistics (:func:`rollout_data`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_demorl._utils import valid_until_done
from torchrl_demorl.planners.steppers import ModelStepper, Trajectory
from torchrl_demorl.validation import NonFiniteError, check_finite, check_keys, key_name

__all__ = ["rollout", "rollout_data", "rollout_policy", "score", "start_states"]


def start_states(td: TensorDictBase, keys: list, device, shapes=None) -> TensorDictBase:
    """The ``keys`` of ``td`` flattened to ``[n]`` on ``device`` (a copy), checked present,
    non-empty, each of ``shapes[key]`` after the batch (the env's observation spec; ``None``: not checked) and
    finite: one named error each, not an unpacking error deep in a rollout.

    Examples:
        >>> import torch
        >>> td = TensorDict({"observation": torch.zeros(2, 3, 3), "other": torch.ones(2, 3)}, [2, 3])
        >>> start_states(td, ["observation"], "cpu").batch_size
        torch.Size([6])
        >>> start_states(td.fill_("observation", float("nan")), ["observation"], "cpu")
        Traceback (most recent call last):
        ...
        torchrl_demorl.validation.NonFiniteError: DMDMPCPlanner got non-finite start states: non-finite values in the start states: observation (18 NaN, 0 inf of 18)
    """
    if not isinstance(td, TensorDictBase):
        raise TypeError(
            f"DMDMPCPlanner plans from a TensorDict of start states; got {type(td).__name__}"
        )
    check_keys("DMDMPCPlanner's start states", td, keys)
    if math.prod(td.batch_size) == 0:  # (TensorDict.numel() is 1 for an empty batch)
        raise ValueError(f"DMDMPCPlanner got no start states (batch size {list(td.batch_size)})")
    for key in keys if shapes is not None else ():
        want, got = shapes[key], td.get(key).shape[td.batch_dims :]
        if got != want:
            raise ValueError(
                f"DMDMPCPlanner's start state {key_name(key)!r} must have shape "
                f"[*batch, {', '.join(map(str, want))}] (the env's observation spec); "
                f"got {list(td.get(key).shape)} with batch size {list(td.batch_size)}"
            )
    start_td = td.select(*keys).reshape(-1).to(device).clone()
    try:
        check_finite("the start states", dict(start_td.items(True, True)))
    except NonFiniteError as err:  # the message names the keys and counts
        raise NonFiniteError(f"DMDMPCPlanner got non-finite start states: {err}") from None
    return start_td


def rollout(
    stepper: ModelStepper, horizon: int, state, act: Callable, *, first_step: int = 0
) -> Trajectory:
    """``horizon`` model steps from ``state`` (batch ``[*b]``) with ``act(state, h)``: the one loop.

    ``h`` counts from ``first_step`` (a tail continuing a rollout reads the step noise
    drawn for its later steps).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.planners.steppers import EnvStepper
        >>> stepper = EnvStepper(PendulumDynamicsEnv())
        >>> start = stepper.start(TensorDict({"observation": torch.zeros(2, 3)}, [2]), 4)
        >>> traj = rollout(stepper, 4, start, lambda state, h: torch.zeros(2, 1))
        >>> traj.action.shape, traj.reward.shape
        (torch.Size([2, 4, 1]), torch.Size([2, 4]))
    """
    actions, rewards, dones, records = [], [], [], []
    for h in range(first_step, first_step + horizon):
        action = act(state, h)
        state, reward, done, record = stepper.step(state, action, h)
        actions.append(action)
        rewards.append(reward)
        dones.append(done)
        records.append(record)
    return Trajectory(
        action=torch.stack(actions, dones[0].ndim),
        reward=torch.stack(rewards, -1),
        done=torch.stack(dones, -1),
        last=state,
        records=records,
    )


def rollout_policy(
    stepper: ModelStepper, horizon: int, start, policy_action: Callable, action_ndim: int
) -> Trajectory:
    """The policy's closed-loop rollout; ``policy_action(state) -> (action, scale or None)``.

    The trajectory's ``scale`` ``[*b, H, *A]`` is the policy's at each step where it has one.
    """
    scales: list[torch.Tensor] = []

    def act(state, h):
        action, scale = policy_action(state)
        if scale is not None:
            scales.append(scale)
        return action

    traj = rollout(stepper, horizon, start, act)
    if len(scales) == horizon:
        traj.scale = torch.stack(scales, -1 - action_ndim)
    return traj


def score(
    traj: Trajectory,
    *,
    gamma: float,
    value: TensorDictModuleBase | None,
    stepper: ModelStepper,
    value_key: NestedKey,
    tail: Callable | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(C, R)``: ``R = sum_h gamma^h r_h`` up to the first done, ``C = R + gamma^H V(x_H)``.

    With ``tail`` (``last state -> Trajectory`` of ``K`` more steps, a
    :class:`~.tail.PolicyTail`'s rollout) ``C`` adds the tail's discounted rewards and
    reads the value at its end, ``gamma^{H+K} V(x_{H+K})``; ``R`` stays the planned
    steps' own. The terminal value (``value``'s ``value_key`` at the last state) is
    dropped for trajectories that are done.
    """
    ret = _discounted(traj.reward, traj.done, gamma)
    reward_return, reward, done, last = ret, traj.reward, traj.done, traj.last
    if tail is not None:
        more = tail(traj.last)
        reward, done = torch.cat([reward, more.reward], -1), torch.cat([done, more.done], -1)
        ret, last = _discounted(reward, done, gamma), more.last
    if value is None:
        return ret, reward_return
    lead = done.shape[:-1]
    out = value(stepper.value_input(last))
    check_keys(
        "the value module's output",
        out,
        [value_key],
        hint=f"the planner reads {value_key!r}: rename with planner.set_keys(state_value=...)",
    )
    v = out.get(value_key).reshape(*lead, -1).sum(-1)
    steps = reward.shape[-1]
    return ret + torch.where(done.any(-1), torch.zeros_like(v), gamma**steps * v), reward_return


def _discounted(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """``sum_h gamma^h r_h`` over ``[..., H]`` up to (and including) the first done."""
    disc = gamma ** torch.arange(reward.shape[-1], device=reward.device, dtype=torch.float64)
    return (reward * valid_until_done(done) * disc.to(reward.dtype)).sum(-1)


def rollout_data(
    plan: Trajectory,
    nominal: Trajectory | None,
    *,
    skip: bool,
    mean: torch.Tensor,
    prior: torch.Tensor,
    spent: dict | None,
    score: Callable,
    never_worse: bool,
    stepper: ModelStepper,
    valid_key: NestedKey,
) -> tuple[TensorDictBase, TensorDictBase]:
    """The round's transitions (the plan's, or the policy's where it scores higher) and stats.

    Args:
        plan: the rollout of the optimised ``mean``.
        nominal: the policy's own rollout (``None`` without a policy).
        skip: no optimisation ran (``alpha = 0`` with a policy shift): ``plan`` is ``nominal``.
        mean: the optimised sequence; ``prior``: the shift's.
        spent: what the iterations spent (``"iterations"``, ``"model_steps"``,
            ``"best_candidate_score"``); ``None``: none ran.
        score: ``traj -> (C, R)``, :func:`score` with the planner's settings.
        never_worse: keep the policy's rollout where it scores higher than the plan's.
        stepper: the stepper that made the records; ``valid_key``: where the valid mask goes.
    """
    plan_return, plan_reward_return = score(plan)
    if nominal is None:
        policy_return = policy_reward_return = torch.full_like(plan_return, math.nan)
    elif skip:
        policy_return, policy_reward_return = plan_return, plan_reward_return
    else:
        policy_return, policy_reward_return = score(nominal)
    if skip or nominal is None:
        use_plan = torch.full_like(plan_return, not skip, dtype=torch.bool)
    elif never_worse:
        use_plan = plan_return >= policy_return
    else:
        use_plan = torch.ones_like(plan_return, dtype=torch.bool)
    data, done = stepper.to_tensordict(plan.records), plan.done
    if nominal is not None and plan is not nominal and not bool(use_plan.all()):
        policy_data = stepper.to_tensordict(nominal.records)
        if bool(use_plan.any()):
            policy_data[use_plan] = data[use_plan]
        data, done = policy_data, torch.where(use_plan[:, None], plan.done, nominal.done)
    data.set(valid_key, valid_until_done(done))
    data_return = torch.where(use_plan, plan_return, policy_return)
    stats = {
        "plan_return": plan_return,
        "policy_return": policy_return,
        "data_return": data_return,
        "improvement": data_return - policy_return,
        "plan_reward_return": plan_reward_return,
        "policy_reward_return": policy_reward_return,
        "used_plan": use_plan,
        "plan_actions": mean,
        "prior_actions": prior,
    }
    if spent is None:
        spent = {"iterations": 0, "model_steps": 0}
        spent["best_candidate_score"] = torch.full_like(plan_return, math.nan)
    for key in ("iterations", "model_steps"):
        stats[key] = torch.full(plan_return.shape, spent[key], dtype=torch.long, device=mean.device)
    stats["best_candidate_score"] = spent["best_candidate_score"]
    return data, TensorDict(stats, batch_size=plan_return.shape)
