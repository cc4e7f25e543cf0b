"""One planning round of :class:`~.dmd_mpc.DMDMPCPlanner` (private to :mod:`.dmd_mpc`).

The round's algorithm, as the planner's docstring states it: the shift's prior from
the policy's nominal rollout (:func:`plan`), the DMD iterations as the planner's
:class:`~.budget.DMDIterations` budget says (sample from the proposal, score on the
model, mirror-descent step: :func:`_optimise`), and the round's data and statistics
(:func:`_round_data`). Each function takes the planner first:
``DMDMPCPlanner._plan`` is :func:`plan`.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_demorl.planners import _rollouts
from torchrl_demorl.validation import NonFiniteError

__all__ = ["carried_count", "num_elites", "plan"]


def num_elites(planner) -> int:
    """The utility's elites among the planner's ``num_candidates`` (one without elites)."""
    count = getattr(planner.utility, "num_elites", None)
    return count(planner.num_candidates) if callable(count) else 1


def carried_count(planner, *, across_rounds: bool = False) -> int:
    """How many elites the planner's ``iterations`` carries (to the next round: ``across_rounds``)."""
    return planner.iterations.carried(num_elites=num_elites(planner), across_rounds=across_rounds)


@torch.no_grad()
def plan(planner, td: TensorDictBase, *, rollout: bool) -> dict:
    """One planning round at the start states ``td`` ``[*B]`` (``DMDMPCPlanner._plan``): the
    mean ``[*B, H, *A]``, its projected first action, the elites carried to the next round
    and (``rollout``) the round's data and statistics."""
    batch_size, horizon, act_shape = td.batch_size, planner.horizon, planner.action_spec.shape
    start_td = _rollouts.start_states(
        td, planner._obs_keys, planner.env.device, planner._obs_shapes
    )
    n, low = start_td.shape[0], planner._low
    zeros = planner._project(
        torch.zeros(n, horizon, *act_shape, device=low.device, dtype=low.dtype)
    )
    need_nominal = planner.policy is not None and (
        planner.shift.uses_policy or planner.proposal.uses_policy or rollout
    )
    # one start (reset / member draw / noise) per start state, shared by the policy's
    # nominal rollout and the final rollout of the plan: both meet the same model
    if need_nominal or rollout:  # step noise for the tail's steps too
        start = planner.stepper.start(start_td, horizon + planner._tail_steps)
    else:
        start = None
    nominal = planner._rollout_policy(start) if need_nominal else None
    prior = planner.shift.prior(
        td, policy_actions=None if nominal is None else nominal.action, zeros=zeros
    )
    std = planner._base_std.expand(horizon, *act_shape).expand(n, horizon, *act_shape)
    skip = planner.alpha == 0.0 and planner.shift.uses_policy  # MBPO: the policy's own rollout
    if skip:
        mean, spent = prior, None
    else:
        proposal_state = planner.proposal.begin(std, None if nominal is None else nominal.scale)
        k, carry = carried_count(planner, across_rounds=True), planner.iterations.elite_carry
        carried = carry.read(td, prior, k) if k else None  # the previous round's elites
        mean, spent = _optimise(planner, start_td, start, prior, proposal_state, carried)
    if not bool(torch.isfinite(mean).all()):
        raise NonFiniteError(
            "DMDMPCPlanner produced a non-finite action sequence (NaN/inf in the model, "
            "the policy or the value?)"
        )
    out_device = td.device if td.device is not None else planner.env.device
    # feedback: u_0 = pi(x_0) + (mu_0 - mu~_0) = mu_0 at the (real) start state itself
    out = {
        "mean": mean.reshape(*batch_size, horizon, *act_shape).to(out_device),
        "first": planner._project(mean[:, 0]).reshape(*batch_size, *act_shape).to(out_device),
    }
    if spent is not None and spent["elites"] is not None:
        elites = planner.iterations.elite_carry.shift(spent["elites"])
        out["elites"] = elites.reshape(*batch_size, *elites.shape[1:]).to(out_device)
    if rollout:
        data, stats = _round_data(planner, start, nominal, skip, mean, prior, spent)
        out["rollout"] = data.reshape(*batch_size, horizon).to(out_device)
        out["stats"] = stats.reshape(batch_size).to(out_device)
    return out


def _round_data(planner, start, nominal, skip: bool, mean, prior, spent):
    """The plan's rollout (or the policy's where it scores higher) and the round's stats."""
    plan = (
        nominal
        if skip
        else planner._rollout(
            start,
            planner.shift.controller(mean, prior, project=planner._project, policy=planner._policy),
        )
    )
    return _rollouts.rollout_data(
        plan,
        nominal,
        skip=skip,
        mean=mean,
        prior=prior,
        spent=spent,
        score=planner._score,
        never_worse=planner.never_worse,
        stepper=planner.stepper,
        valid_key=planner.tensor_keys.valid,
    )


def _optimise(planner, start_td, start, prior: torch.Tensor, proposal_state, carried):
    """The DMD iterations; returns the mean and what they spent (and the last elites)."""
    n, cap, mean = prior.shape[0], planner.stepper.max_batch_elements, prior
    its = planner.iterations
    elites = num_elites(planner)
    keep = carried_count(planner)
    model_steps = 0
    for iteration in range(its.steps):
        m = its.size(planner.num_candidates, iteration, num_elites=elites)
        # [n, M_i, H, *A]: a proposal may change its population per iteration
        samples = planner.proposal.sample(proposal_state, mean, m, iteration)
        if carried is not None:  # evaluated again among the new samples
            samples = torch.cat([samples, carried], dim=1)
        m_all = samples.shape[1] + planner.shift.policy_candidates
        chunk = n if cap is None else max(1, cap // m_all)
        # per-candidate model state for the whole [n, M] batch before chunking, so that
        # random per-trajectory state (e.g. an ensemble member) does not depend on it
        candidates = planner.stepper.candidates(start_td, start, m_all)
        scores, params = [], []
        for lo in range(0, n, chunk):
            sl = slice(lo, min(n, lo + chunk))
            act = planner.shift.candidate_actions(
                samples[sl], prior[sl], project=planner._project, policy=planner._policy
            )
            traj = planner._rollout(candidates[sl], act)
            scores.append(planner._score(traj)[0])  # [n_chunk, M]
            params.append(planner.shift.parameters(samples[sl], traj.action))
        params, scores = torch.cat(params), torch.cat(scores)
        model_steps += m_all * (planner.horizon + planner._tail_steps)
        # weights broadcast over [H, *action_shape]:
        weights = planner.utility(scores).reshape(n, m_all, *([1] * (prior.ndim - 1)))
        g = (weights * params).sum(1)
        new_mean = (1 - planner.alpha) * mean + planner.alpha * g
        proposal_state = planner.proposal.update(proposal_state, params, weights, g)
        stop = planner.proposal.converged(mean, new_mean) or its.stop(mean, new_mean)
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
