"""SAC's tanh-Gaussian actor evaluated on plain tensors (the planner's hot path).

Calling a TorchRL ``ProbabilisticActor`` builds a tensordict, a distribution
object and a transform chain on every call: ~0.19 ms for one state on the
project's CPU, against ~0.05 ms for its network alone. The planner calls the
policy ``H`` times per round for the shift (and per candidate step with
feedback execution), so for the online latency target it reads the actor's
network and bounds once and computes the same action itself. Only the layout
:func:`~torchrl_demorl.objectives.make_sac_modules` builds (and TorchRL's SAC
examples use) is recognised: a ``TensorDictModule`` ``observation -> (loc,
scale)`` followed by a ``TanhNormal`` with ``low``/``high`` and no
``tanh_loc``; any other policy goes through its tensordict interface.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import NestedKey, TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_demorl._torchrl_private import safetanh_noeps
from torchrl_demorl.validation import check_keys

PolicyOnTensors = Callable[[torch.Tensor, ExplorationType], tuple[torch.Tensor, torch.Tensor]]


def tanh_normal_actor_on_tensors(policy) -> PolicyOnTensors | None:
    """``(observation, exploration) -> (action, scale)`` for a SAC actor, or ``None``.

    ``DETERMINISTIC`` gives TanhNormal's deterministic sample
    ``(high + low) / 2 + (high - low) / 2 * tanh(loc)`` (exactly what the
    actor returns); ``RANDOM`` a reparameterised sample ``tanh(loc + scale *
    eps)`` mapped on the bounds, ``eps`` from torch's global RNG (the same law
    as the actor's sample, not the same draws).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.envs.utils import set_exploration_type
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> actor, _ = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(8,))
        >>> fast = tanh_normal_actor_on_tensors(actor)
        >>> obs = torch.randn(4, 3)
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     slow = actor(TensorDict({"observation": obs}, [4]))["action"]
        >>> torch.equal(fast(obs, ExplorationType.DETERMINISTIC)[0], slow)
        True
    """
    if not isinstance(policy, ProbabilisticActor) or len(policy.module) != 2:
        return None
    net_module, dist_module = policy.module[0], policy.module[1]
    kwargs = dict(getattr(dist_module, "distribution_kwargs", {}) or {})
    if (
        not isinstance(net_module, TensorDictModule)
        or list(net_module.in_keys) != ["observation"]
        or list(net_module.out_keys) != ["loc", "scale"]
        or getattr(dist_module, "distribution_class", None) is not TanhNormal
        or kwargs.pop("tanh_loc", False)
        or set(kwargs) - {"low", "high", "upscale", "safe_tanh"}
        or "low" not in kwargs
        or "high" not in kwargs
    ):
        return None
    net = net_module.module
    low = torch.as_tensor(kwargs["low"])
    high = torch.as_tensor(kwargs["high"])
    middle, half = (high + low) / 2, (high - low) / 2

    def act(observation: torch.Tensor, exploration: ExplorationType):
        loc, scale = net(observation)
        if exploration == ExplorationType.RANDOM:
            loc = loc + scale * torch.randn_like(loc)
        # TanhNormal's transforms: safe tanh (|y| < 1), then the affine map onto the bounds
        return middle.to(loc) + half.to(loc) * safetanh_noeps(loc), scale

    return act


def cached_actor_on_tensors(cache: dict, policy) -> PolicyOnTensors | None:
    """:func:`tanh_normal_actor_on_tensors` of ``policy``, built once and kept in ``cache``.

    Rebuilt when ``policy`` is another object than the cached one (a replaced policy).

    Examples:
        >>> cache, policy = {}, TensorDictModule(lambda o: o[..., :1], ["observation"], ["action"])
        >>> cached_actor_on_tensors(cache, policy) is None, cache["_fast_policy"][0] is policy
        (True, True)
    """
    cached = cache.get("_fast_policy")
    if cached is None or cached[0] is not policy:
        cached = cache["_fast_policy"] = (policy, tanh_normal_actor_on_tensors(policy))
    return cached[1]


def policy_action(
    policy,
    fast: PolicyOnTensors | None,
    state,
    exploration: ExplorationType,
    *,
    action_key: NestedKey,
    scale_key: NestedKey,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(action, scale)`` of ``policy`` at ``state`` (observations, or a tensordict).

    Through ``fast`` (:func:`tanh_normal_actor_on_tensors`) where there is one,
    else through the policy's tensordict interface, whose output must hold
    ``action_key`` (one ``KeyError`` naming the keys it has and how to rename).

    Examples:
        >>> policy = TensorDictModule(lambda o: o[..., :1], ["observation"], ["act"])
        >>> policy_action(policy, None, torch.ones(2, 3), ExplorationType.DETERMINISTIC,
        ...     action_key="action", scale_key="scale")
        Traceback (most recent call last):
        ...
        KeyError: "the policy's output lacks 'action'; it has: 'act', 'observation'; the planner reads 'action': rename the planner's key with planner.set_keys(action=...) or the policy's out_keys"
    """
    if fast is not None:
        obs = state if isinstance(state, torch.Tensor) else state.get("observation")
        return fast(obs, exploration)
    if isinstance(state, torch.Tensor):
        state = TensorDict({"observation": state}, state.shape[:-1])
    else:
        state = state.copy()
    with set_exploration_type(exploration):
        out = policy(state)
    hint = (
        f"the planner reads {action_key!r}: rename the planner's key with "
        "planner.set_keys(action=...) or the policy's out_keys"
    )
    check_keys("the policy's output", out, [action_key], hint=hint)
    return out.get(action_key), out.get(scale_key, None)


def policy_noise(
    policy, fast: PolicyOnTensors | None, state, *, action_key: NestedKey, scale_key: NestedKey
) -> torch.Tensor:
    """The policy's sampling noise at ``state``, ``a - mean(pi)`` with ``a ~ pi``.

    Both through :func:`policy_action` (the random draw first).

    Examples:
        >>> policy = TensorDictModule(lambda o: o[..., :1], ["observation"], ["action"])
        >>> policy_noise(policy, None, torch.ones(2, 3), action_key="action", scale_key="scale")
        tensor([[0.],
                [0.]])
    """
    sample = {}
    for kind in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        sample[kind], _ = policy_action(
            policy, fast, state, kind, action_key=action_key, scale_key=scale_key
        )
    return sample[ExplorationType.RANDOM] - sample[ExplorationType.DETERMINISTIC]
