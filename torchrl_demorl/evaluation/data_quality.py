"""What SAC is fed: imagined transitions and the critic, checked against the real simulator.

Better plans are not enough: SAC's critic fits the *stored labels at the stored
actions*. These diagnostics measure what the planned-data pool ``D_MPC`` gives
the learner, each against the real simulator where the state can be set from
an observation (:class:`~torchrl_demorl.evaluation.SimulatorReplay`):

- :func:`label_errors`: the stored one-step reward and next state of imagined
  transitions against the simulator stepped from the same ``(s, a)``; a positive
  reward bias is the optimiser's curse (plans selected on one model sample's
  errors, then labelled by that sample).
- :func:`critic_overestimation`: ``Q(s, a)`` of SAC's critics against the soft
  Monte-Carlo return of the policy from real states: what the critic believes
  against what the policy earns.
- :func:`pool_statistics`: the pool's terminal share and how often SAC draws each
  imagined transition (MBPO: 3-6 times a round; far more means SAC fits a few
  transitions many times over); :func:`reuse_statistics` adds the same for the
  real buffer, from a mixed batch's split.
- :func:`state_shift`: how far the stored states lie from the real states the
  round started from (standardised mean difference): a planner that steers its
  rollouts elsewhere feeds SAC states its policy does not visit.
- :func:`newest_transitions`: the last-written rows of a replay buffer (the round's
  new imagined data), an evenly spaced subsample of them drawing no random number.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import ReplayBuffer

from torchrl_demorl.evaluation.planner_gain import SimulatorReplay
from torchrl_demorl.validation import check_finite, check_int, check_keys, check_range, key_name

__all__ = [
    "critic_overestimation",
    "label_errors",
    "newest_transitions",
    "pool_statistics",
    "reuse_statistics",
    "state_shift",
]

_OBS: NestedKey = "observation"
_ACTION: NestedKey = "action"
_REWARD: NestedKey = ("next", "reward")
_NEXT_OBS: NestedKey = ("next", "observation")
_TERMINATED: NestedKey = ("next", "terminated")


def label_errors(
    transitions: TensorDictBase, replay: SimulatorReplay, *, max_transitions: int | None = None
) -> dict[str, float]:
    """Stored labels of transitions against the simulator stepped from the same ``(s, a)``.

    Args:
        transitions: ``[N]`` transitions with ``"observation"``, ``"action"``,
            ``("next", "reward")`` and ``("next", "observation")`` (e.g. a sample of ``D_MPC``).
        replay: the real simulator of the task.
        max_transitions: measure only the first this many (the simulator steps one at a time).

    Returns:
        ``{"transitions", "reward_bias", "reward_bias_stderr", "reward_mae",
        "next_observation_rmse", "terminated_mismatch"}``: the mean of the stored reward
        minus the true one (positive: the labels promise more than the simulator gives),
        its standard error, the mean absolute reward error, the root mean squared
        next-observation error per dimension, and the share of transitions whose stored
        ``terminated`` differs from the simulator's (0 if none stored).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> replay = SimulatorReplay("Pendulum-v1", gamma=1.0)
        >>> obs = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        >>> action = torch.zeros(2, 1)
        >>> true = replay.returns(obs, lambda x, h: action, horizon=1)
        >>> exact = TensorDict({"observation": obs, "action": action, "next": {
        ...     "reward": true.returns.float().unsqueeze(-1) + 0.5,  # labels 0.5 too high
        ...     "observation": true.final_observation}}, [2])
        >>> errors = label_errors(exact, replay)
        >>> round(errors["reward_bias"], 4), round(errors["next_observation_rmse"], 4)
        (0.5, 0.0)
    """
    if not isinstance(transitions, TensorDictBase):
        raise TypeError(
            f"label_errors takes a tensordict of transitions, got {type(transitions).__name__}"
        )
    if not isinstance(replay, SimulatorReplay):
        raise TypeError(
            "label_errors needs a SimulatorReplay of the real task (the truth), got "
            f"{type(replay).__name__}"
        )
    check_keys("label_errors' transitions", transitions, [_OBS, _ACTION, _REWARD, _NEXT_OBS])
    if transitions.batch_dims != 1:
        transitions = transitions.reshape(-1)
    if max_transitions is not None:
        transitions = transitions[: check_int("max_transitions", max_transitions, 1)]
    n = transitions.shape[0]
    if n == 0:
        raise ValueError("label_errors got no transitions (an empty tensordict)")
    check_finite("label_errors' transitions", dict(transitions.items(True, True)))
    _check_label_shapes(transitions, n)
    obs, action = transitions[_OBS], transitions[_ACTION]
    one_step = SimulatorReplay(replay.env_id, gamma=1.0) if replay.gamma != 1.0 else replay
    true = one_step.returns(obs, lambda x, h: action, horizon=1)
    reward_error = transitions[_REWARD].reshape(n).double().cpu() - true.returns.double()
    next_error = transitions[_NEXT_OBS].double().cpu() - true.final_observation.double().cpu()
    stored_terminal = transitions.get(_TERMINATED, None)
    mismatch = 0.0
    if stored_terminal is not None:
        mismatch = float((stored_terminal.reshape(n).cpu() != true.terminated).double().mean())
    return {
        "transitions": n,
        "reward_bias": float(reward_error.mean()),
        "reward_bias_stderr": float(reward_error.std() / math.sqrt(n)) if n > 1 else math.nan,
        "reward_mae": float(reward_error.abs().mean()),
        "next_observation_rmse": float(next_error.pow(2).mean().sqrt()),
        "terminated_mismatch": mismatch,
    }


@torch.no_grad()
def critic_overestimation(
    loss,
    observations: torch.Tensor,
    replay: SimulatorReplay,
    *,
    horizon: int | None = None,
) -> dict[str, float]:
    """SAC's ``min_i Q_i(s, a)`` against the policy's soft Monte-Carlo return from real states.

    From each real state ``s`` the policy samples ``a_0`` and then acts for ``horizon``
    steps in the real simulator; the soft return is
    ``sum_h gamma^h r_h - alpha sum_{h>=1} gamma^h log pi(a_h|s_h)``, SAC's own target
    (the first action's entropy is not part of ``Q``). The sum is cut at ``horizon``
    with no bootstrap: by default where ``gamma^H < 0.01``, so the cut changes the
    return by at most 1 % of a step's scale divided by ``1 - gamma``.

    Args:
        loss: a TorchRL ``SACLoss`` (or :class:`~torchrl_demorl.objectives.FusedSACLoss`):
            its actor, critics, ``log_alpha`` and its value estimator's ``gamma``.
        observations: ``[N, obs_dim]`` real start states.
        replay: the real simulator (its gamma must be the loss's discount).
        horizon: steps of the Monte-Carlo return (default: ``log(0.01) / log(gamma)``).

    Returns:
        ``{"states", "q", "soft_return", "overestimation", "overestimation_stderr",
        "horizon"}``: means over the states of ``Q``, of the soft return and of their
        difference (positive: the critic promises more than the policy earns).

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <...>
        >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(16,))
        >>> loss, _ = make_sac_loss(actor, qvalue, gamma=0.9)
        >>> obs = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        >>> out = critic_overestimation(loss, obs, SimulatorReplay("Pendulum-v1", gamma=0.9),
        ...     horizon=5)
        >>> out["states"], out["horizon"], out["soft_return"] < 0  # Pendulum's rewards are <= 0
        (2, 5, True)
    """
    gamma = float(loss.value_estimator.gamma)
    check_range("the SAC loss's gamma", gamma, 1e-6, 1.0 - 1e-6)
    if abs(gamma - replay.gamma) > 1e-6:  # the loss keeps gamma in float32
        raise ValueError(
            f"critic_overestimation needs the replay's gamma ({replay.gamma}) to be the "
            f"loss's ({gamma:.6g}): build SimulatorReplay(..., gamma={gamma:.6g})"
        )
    gamma = replay.gamma
    if horizon is None:
        horizon = math.ceil(math.log(0.01) / math.log(gamma))
    horizon = check_int("horizon", horizon, 1)
    if observations.ndim != 2 or observations.shape[0] == 0:
        raise ValueError(
            f"observations must be [N > 0, obs_dim]; got shape {tuple(observations.shape)}"
        )
    want = replay.env.observation_space.shape[-1]
    if observations.shape[-1] != want:
        raise ValueError(
            f"observations must be [N, {want}] ({replay.env_id}'s observations); got shape "
            f"{tuple(observations.shape)}"
        )
    check_finite("critic_overestimation's observations", {"observation": observations})
    actor, params = loss.actor_network, loss.actor_network_params
    device = next(iter(params.values(True, True))).device
    alpha = float(loss.log_alpha.exp())
    n = observations.shape[0]
    log_probs = torch.zeros(horizon, n, dtype=torch.float64)

    def sample(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with params.to_module(actor):
            dist = actor.get_dist(TensorDict({_OBS: obs.to(device)}, [obs.shape[0]]))
        action = dist.sample()
        return action, dist.log_prob(action)

    first_action, _ = sample(observations)

    def policy(obs: torch.Tensor, h: int) -> torch.Tensor:
        if h == 0:
            return first_action
        action, log_prob = sample(obs)
        log_probs[h] = log_prob.reshape(n).double().cpu()
        return action

    result = replay.returns(observations, policy, horizon=horizon)
    # the entropy terms of steps the trajectory took (a terminated one stops adding them)
    taken = torch.arange(horizon).unsqueeze(-1) < result.steps.unsqueeze(0)
    discounts = gamma ** torch.arange(horizon, dtype=torch.float64).unsqueeze(-1)
    entropy = -(alpha * discounts * log_probs * taken).sum(0)
    soft_return = result.returns.double() + entropy

    qvalue = loss.qvalue_network

    def one_critic(critic_params, data):
        with critic_params.to_module(qvalue):
            return qvalue(data).get("state_action_value")

    data = TensorDict({_OBS: observations.to(device), _ACTION: first_action}, [n])
    q = torch.vmap(one_critic, (0, None), randomness="same")(loss.qvalue_network_params, data)
    q = q.min(0).values.reshape(n).double().cpu()
    gap = q - soft_return
    return {
        "states": n,
        "q": float(q.mean()),
        "soft_return": float(soft_return.mean()),
        "overestimation": float(gap.mean()),
        "overestimation_stderr": float(gap.std() / math.sqrt(n)) if n > 1 else math.nan,
        "horizon": horizon,
    }


def _check_label_shapes(transitions: TensorDictBase, n: int) -> None:
    """One reward and one next observation (the observation's size) per transition, a bool
    ``terminated``: a wrong one would fail deep in a reshape, or broadcast silently."""
    obs_dim = transitions[_OBS].shape[-1]
    expected = {_REWARD: [n, 1], _NEXT_OBS: [n, obs_dim], _TERMINATED: [n, 1]}
    for key, shape in expected.items():
        value = transitions.get(key, None)
        if value is None:
            continue
        ok = list(value.shape) == shape or (key != _NEXT_OBS and list(value.shape) == [n])
        if key == _TERMINATED and value.dtype != torch.bool:
            ok = False
        if not ok:
            kind = "bool " if key == _TERMINATED else ""
            also = " (the observation's size)" if key == _NEXT_OBS else f" or [{n}]"
            raise ValueError(
                f"label_errors' transitions: {key_name(key)!r} must be {kind}{shape}{also}, "
                f"got {value.dtype} {list(value.shape)}"
            )


def pool_statistics(
    pool: TensorDictBase, *, draws: int, terminated_key: NestedKey = _TERMINATED
) -> dict[str, float]:
    """Terminal share of an imagined pool and the mean draws per transition.

    Args:
        pool: the imagined transitions (``D_MPC``'s content), ``[N]``.
        draws: rows SAC drew from the pool since it was filled (updates x batch x
            imagined share of a batch).
        terminated_key: where the pool stores predicted terminations.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> pool = TensorDict({"next": {"terminated": torch.tensor([[True], [False]] * 2)}}, [4])
        >>> pool_statistics(pool, draws=40)
        {'pool_size': 4, 'terminal_share': 0.5, 'draws_per_transition': 10.0}
    """
    draws = check_int("draws", draws, 0)
    if not isinstance(pool, TensorDictBase):
        raise TypeError(
            "the imagined pool must be a tensordict of transitions (D_MPC's content, e.g. "
            f"buffer[:len(buffer)]), got {type(pool).__name__}"
        )
    n = pool.batch_size.numel()  # TensorDict.numel() is 1 when empty
    terminated = pool.get(terminated_key, None)
    share = float(terminated.double().mean()) if terminated is not None and n else math.nan
    return {
        "pool_size": n,
        "terminal_share": share,
        "draws_per_transition": draws / n if n else math.inf,
    }


def reuse_statistics(
    real: TensorDictBase | int,
    imagined: TensorDictBase,
    *,
    updates: int,
    split: tuple[int, int],
    terminated_key: NestedKey = _TERMINATED,
) -> dict[str, float]:
    """How often SAC draws each real and each imagined transition in a round, and the
    imagined pool's terminal share.

    Args:
        real: ``D_ENV``'s content or its size.
        imagined: ``D_MPC``'s content (its ``terminated_key`` is read, if stored).
        updates: SAC updates in the round (updates per real step x real steps per round).
        split: ``(real, imagined)`` rows of each batch
            (:meth:`~torchrl_demorl.data.MixedReplayBuffer.split`).

    Returns:
        ``{"real_size", "imagined_size", "terminal_share", "real_draws_per_transition",
        "imagined_draws_per_transition"}``: the draws are ``updates x rows / size``
        (``inf`` for an empty buffer that is drawn from, ``0`` if not drawn from).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> pool = TensorDict({"next": {"terminated": torch.tensor([[True], [False]] * 50)}}, [100])
        >>> stats = reuse_statistics(1000, pool, updates=10, split=(13, 243))
        >>> stats["imagined_draws_per_transition"], stats["real_draws_per_transition"]
        (24.3, 0.13)
        >>> stats["terminal_share"]
        0.5
    """
    updates = check_int("updates", updates, 0)
    if not isinstance(split, (tuple, list)) or len(split) != 2:
        raise ValueError(
            f"split must be the (real, imagined) rows of a batch (MixedReplayBuffer.split()), "
            f"got {split!r}"
        )
    real_rows, imagined_rows = (check_int("split's rows", r, 0) for r in split)
    if isinstance(real, ReplayBuffer):
        raise TypeError(
            "real must be D_ENV's content or its size: pass len(buffer), not the buffer"
        )
    if isinstance(real, TensorDictBase):
        real_size = real.batch_size.numel()  # TensorDict.numel() is 1 when empty
    else:  # an integer size (numpy's too); a buffer, a float or a negative size are refused
        real_size = check_int("real (D_ENV's content or its size)", real, 0)
    pool = pool_statistics(imagined, draws=updates * imagined_rows, terminated_key=terminated_key)
    real_draws = updates * real_rows
    return {
        "real_size": real_size,
        "imagined_size": pool["pool_size"],
        "terminal_share": pool["terminal_share"],
        "real_draws_per_transition": real_draws / real_size if real_size else _none(real_draws),
        "imagined_draws_per_transition": pool["draws_per_transition"]
        if pool["pool_size"]
        else _none(updates * imagined_rows),
    }


def _none(draws: int) -> float:
    return math.inf if draws else 0.0


def newest_transitions(buffer, newest: int, *, count: int | None = None) -> TensorDictBase:
    """The ``newest`` rows last written to a round-robin replay buffer, or ``count`` of them.

    ``count`` rows are evenly spaced over the newest ones (newest first), so taking
    them draws no random number: a measurement with them leaves the run's random
    stream as it was.

    Args:
        buffer: a TorchRL replay buffer with a round-robin writer (``D_MPC``, ``D_ENV``).
        newest: how many of the last-written rows to consider (at most the buffer's length).
        count: how many of those to return (``None``: all).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import TensorDictReplayBuffer, TensorStorage
        >>> rb = TensorDictReplayBuffer(storage=TensorStorage(TensorDict({"x": torch.zeros(5)}, [5])))
        >>> _ = rb.extend(TensorDict({"x": torch.arange(7.0)}, [7]))  # 5, 6 overwrote 0, 1
        >>> newest_transitions(rb, 3)["x"].tolist()
        [6.0, 5.0, 4.0]
        >>> newest_transitions(rb, 5, count=3)["x"].tolist()
        [6.0, 4.0, 2.0]
    """
    if not isinstance(buffer, ReplayBuffer):
        raise TypeError(
            "newest_transitions reads a TorchRL replay buffer's write cursor; got "
            f"{type(buffer).__name__}"
        )
    size = len(buffer)
    newest = min(check_int("newest", newest, 1), size)
    if size == 0:
        raise ValueError("newest_transitions got an empty buffer")
    positions = torch.arange(newest)
    if count is not None and check_int("count", count, 1) < newest:
        positions = torch.linspace(0, newest - 1, count).round().long()
    cursor = int(buffer.writer.state_dict()["_cursor"])
    return buffer[(cursor - 1 - positions) % size]


def state_shift(states: torch.Tensor, reference: torch.Tensor, *, eps: float = 1e-6) -> float:
    r"""Standardised mean difference of ``states`` from ``reference``, averaged over dimensions.

    ``mean_d |mean(states_d) - mean(reference_d)| / std(reference_d)``: ``0`` when the
    stored states are distributed (in mean) as the reference, ``1`` when they lie a
    reference standard deviation away on average. For an imagined round the reference is
    the real start states it was drawn from: an H = 1 policy rollout (MBPO's) stores
    exactly those states (``0``); a planner that steers its rollouts elsewhere feeds SAC
    states the policy does not visit (issue 18). Dimensions that do not vary in the
    reference (``std < eps``) are left out.

    Args:
        states: ``[N, O]`` stored observations.
        reference: ``[M, O]`` real observations.
        eps: the smallest reference std counted.

    Examples:
        >>> ref = torch.randn(1000, 3, generator=torch.Generator().manual_seed(0))
        >>> round(state_shift(ref, ref), 6)
        0.0
        >>> round(state_shift(ref + torch.tensor([1.0, 0.0, 0.0]), ref), 2)  # one dim moved 1 std
        0.33
        >>> state_shift(torch.zeros(0, 3), ref)
        nan
    """
    for name, value in (("states", states), ("reference", reference)):
        if not isinstance(value, torch.Tensor) or value.dtype == torch.bool:
            what = (
                f"a {value.dtype} tensor"
                if isinstance(value, torch.Tensor)
                else type(value).__name__
            )
            raise TypeError(
                f"state_shift's {name} must be a numeric torch.Tensor [N, O], got {what}"
            )
    check_range("eps", eps, 0.0, math.inf, open_high=True)
    check_finite("state_shift's states and reference", {"states": states, "reference": reference})
    if states.ndim != 2 or reference.ndim != 2 or states.shape[-1] != reference.shape[-1]:
        raise ValueError(
            "state_shift takes states [N, O] and reference [M, O] with the same O; got "
            f"{tuple(states.shape)} and {tuple(reference.shape)}"
        )
    if states.shape[0] == 0 or reference.shape[0] < 2:
        return math.nan
    states, reference = states.double(), reference.double()
    std = reference.std(0)
    varies = std >= eps
    if not bool(varies.any()):
        return math.nan
    diff = (states.mean(0) - reference.mean(0)).abs()[varies] / std[varies]
    return float(diff.mean())
