"""Termination functions for model-based rollouts, matching gymnasium's v5 MuJoCo rules.

A termination function maps a batch of transitions ``(observation, action,
next_observation)`` to a bool tensor of shape ``[..., 1]`` that says whether the
real environment would report ``terminated=True`` for that transition. Leading
batch dimensions are arbitrary (``[N]``, ``[B, M]``, ``[B, M, H]``, ...); every
function is pure torch, batched and device-agnostic.

The rules reproduce ``gymnasium/envs/mujoco/*_v5.py`` (gymnasium 1.x) with their
default constructor kwargs, including strict vs. non-strict inequalities and the
treatment of NaN (every comparison with NaN is false, exactly as in NumPy, so a
NaN observation counts as "unhealthy" wherever gymnasium's check would).

What the observation can and cannot tell (measured on thousands of real
transitions per task, see ``tests/test_termination.py``):

* Hopper-v5: gymnasium checks ``state_vector()[2:]`` (``qpos[2:]`` and the
  *unclipped* ``qvel``) against ``(-100, 100)``, but the observation clips
  ``qvel`` to ``[-10, 10]``. A clipped velocity is always inside the range, so
  a transition whose only violation is ``|qvel| >= 100`` cannot be detected and
  is reported as not terminated (NaN velocities survive clipping and *are*
  detected). Random and perturbed rollouts never reached ``|qvel| >= 100``;
  such speeds are far outside normal hopping.
* Walker2d-v5: only ``z`` and the torso angle matter; the clipped velocities
  are irrelevant, so the rule is exact.
* Ant-v5: gymnasium requires the full ``state_vector()`` (which includes the
  excluded ``x, y``) to be finite; the observation holds ``qpos[2:]`` and the
  unclipped ``qvel``, so only a non-finite ``x`` or ``y`` alongside a finite
  rest of the state would be missed (physically implausible: ``x, y`` are
  integrals of the observed velocities). Contact forces are not part of the
  check and are ignored.
* Humanoid-v5, InvertedPendulum-v5: exact.
* InvertedDoublePendulum-v5: gymnasium tests ``data.site_xpos[0][2] <= 1`` (the
  pole tip height) right after ``mj_step``. ``mj_step`` does not recompute
  kinematics on the final ``qpos``: with the model's RK4 integrator,
  ``site_xpos`` is left at the *last RK4 stage* of the last substep
  (``q0 + h * v2``, not the start of the substep and not the post-step ``qpos``;
  verified against a hand-written RK4 stage). Its offset from the post-step
  ``qpos`` is ``h**2 / 6 * (a0 - 2 a1 + a2)``, i.e. it depends on accelerations
  inside the last substep that the observation does not contain, so exact
  agreement is impossible. We use the tip height of the post-step ``qpos``,
  ``0.6 cos(t1) + 0.6 cos(t1 + t2)`` from the observed sines/cosines, which is
  what the rule intends (it agrees exactly with ``site_xpos`` recomputed by
  ``mj_kinematics`` on the post-step ``qpos``). Measured disagreement with
  gymnasium's ``terminated``: 5 of 300,000 random/saturated/biased transitions
  (51,519 terminated; 1.7e-5 per transition, 1e-4 per terminating one), and
  18 of 200,000 when resets also get velocity kicks (39,532 terminated;
  9e-5 per transition, 5e-4 per terminating one). The lagged height is within
  7e-5 of the post-step one for 99% of transitions but up to ~1.5e-2 while the
  cart is pushed against its rail limit (``next_observation[..., 8] != 0``,
  about 1% of transitions), which accounts for half of the disagreements.
* HalfCheetah-v5, Swimmer-v5, Reacher-v5, Pusher-v5, Pendulum-v1 never
  terminate (gymnasium returns ``terminated=False`` unconditionally).

Non-default health ranges are keyword-only hyperparameters named like
gymnasium's kwargs, e.g. ``register_termination_fn("MyHopper-v5",
functools.partial(hopper_termination, healthy_z_range=(0.5, math.inf)))``;
kwargs that change the observation layout are not supported.

Exact agreement assumes float64 inputs (gymnasium's dtype); float32 rounding
can flip transitions lying within float32 precision of a threshold.

Examples:
    >>> import torch
    >>> fn = get_termination_fn("Hopper-v5")
    >>> obs = torch.zeros(4, 11)
    >>> next_obs = torch.zeros(4, 11)
    >>> next_obs[:, 0] = torch.tensor([1.25, 0.5, 1.25, 1.25])  # torso height
    >>> next_obs[:, 1] = torch.tensor([0.0, 0.0, 0.3, 0.0])  # torso angle
    >>> fn(obs, torch.zeros(4, 3), next_obs).squeeze(-1)
    tensor([False,  True,  True, False])
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from torchrl_demorl._utils import check_choice

__all__ = [
    "TerminationFn",
    "ant_termination",
    "get_termination_fn",
    "hopper_termination",
    "humanoid_termination",
    "inverted_double_pendulum_termination",
    "inverted_pendulum_termination",
    "known_termination_ids",
    "no_termination",
    "register_termination_fn",
    "walker2d_termination",
]

TerminationFn = Callable[[Tensor, Tensor, Tensor], Tensor]
"""``(observation, action, next_observation) -> bool [..., 1]``."""

# Observation sizes of the v5 tasks with default kwargs.
_HOPPER_OBS_DIM = 11  # qpos[1:] (5) + clip(qvel) (6)
_WALKER2D_OBS_DIM = 17  # qpos[1:] (8) + clip(qvel) (9)
_ANT_OBS_DIM = 105  # qpos[2:] (13) + qvel (14) + cfrc_ext[1:] (78)
_ANT_STATE_DIM = 27  # the qpos[2:] + qvel part (what state_vector() shares with obs)
_HUMANOID_OBS_DIM = 348  # qpos[2:], qvel, cinert, cvel, qfrc_actuator, cfrc_ext
_INVERTED_PENDULUM_OBS_DIM = 4  # qpos (2) + qvel (2)
_INVERTED_DOUBLE_PENDULUM_OBS_DIM = 9  # x, sin(q1:), cos(q1:), clip(qvel), clip(qfrc_constraint[0])


def _check_obs_dim(task: str, expected: int, observation: Tensor, next_observation: Tensor) -> None:
    for name, value in (("observation", observation), ("next_observation", next_observation)):
        if not isinstance(value, Tensor):
            raise TypeError(
                f"{task} termination expects torch tensors, got {name} of type "
                f"{type(value).__name__}"
            )
        actual = value.shape[-1] if value.ndim > 0 else None
        if actual != expected:
            raise ValueError(
                f"{task} termination expects {name} with last dim {expected}, "
                f"got {actual} (shape {tuple(value.shape)})"
            )


def _in_open(x: Tensor, bounds: tuple[float, float]) -> Tensor:
    # gymnasium's `low < x < high`; NaN gives False, as in NumPy.
    return (x > bounds[0]) & (x < bounds[1])


def no_termination(observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
    """Never terminate (HalfCheetah, Swimmer, Reacher, Pusher, Pendulum).

    Accepts any observation size.

    Args:
        observation: ``[..., obs_dim]``, unused.
        action: ``[..., act_dim]``, unused.
        next_observation: ``[..., obs_dim]``; only its leading shape and device are used.

    Returns:
        All-False bool tensor of shape ``[..., 1]``.

    Examples:
        >>> import torch
        >>> no_termination(torch.zeros(2, 3, 17), torch.zeros(2, 3, 6), torch.zeros(2, 3, 17)).shape
        torch.Size([2, 3, 1])
    """
    return torch.zeros(
        (*next_observation.shape[:-1], 1), dtype=torch.bool, device=next_observation.device
    )


def hopper_termination(
    observation: Tensor,
    action: Tensor,
    next_observation: Tensor,
    *,
    healthy_state_range: tuple[float, float] = (-100.0, 100.0),
    healthy_z_range: tuple[float, float] = (0.7, math.inf),
    healthy_angle_range: tuple[float, float] = (-0.2, 0.2),
) -> Tensor:
    """Hopper-v5: terminate unless ``z``, torso angle and state are all strictly in range.

    Observation layout: ``[z, angle, 3 joint angles, 6 velocities clipped to ±10]``.
    gymnasium's state check covers ``qpos[2:]`` and the *unclipped* ``qvel``; an
    unclipped ``|qvel| >= 100`` is invisible in the clipped observation and is
    reported as not terminated (NaN velocities are still caught).

    Args:
        observation: ``[..., 11]``, only its size is checked.
        action: ``[..., 3]``, unused.
        next_observation: ``[..., 11]``.
        healthy_state_range: open interval for ``next_observation[..., 1:]``
            (gymnasium kwarg of the same name).
        healthy_z_range: open interval for the torso height.
        healthy_angle_range: open interval for the torso angle.

    Returns:
        Bool tensor ``[..., 1]``.

    Examples:
        >>> import torch
        >>> nxt = torch.zeros(3, 11)
        >>> nxt[:, 0] = torch.tensor([1.2, 0.7, 1.2])  # z == 0.7 is unhealthy (strict)
        >>> nxt[2, 5] = float("nan")
        >>> hopper_termination(torch.zeros(3, 11), torch.zeros(3, 3), nxt).squeeze(-1)
        tensor([False,  True,  True])
    """
    _check_obs_dim("Hopper-v5", _HOPPER_OBS_DIM, observation, next_observation)
    healthy = (
        _in_open(next_observation[..., 1:], healthy_state_range).all(dim=-1)
        & _in_open(next_observation[..., 0], healthy_z_range)
        & _in_open(next_observation[..., 1], healthy_angle_range)
    )
    return (~healthy).unsqueeze(-1)


def walker2d_termination(
    observation: Tensor,
    action: Tensor,
    next_observation: Tensor,
    *,
    healthy_z_range: tuple[float, float] = (0.8, 2.0),
    healthy_angle_range: tuple[float, float] = (-1.0, 1.0),
) -> Tensor:
    """Walker2d-v5: terminate unless torso height and angle are strictly in range.

    Observation layout: ``[z, angle, 6 joint angles, 9 clipped velocities]``.

    Args:
        observation: ``[..., 17]``, only its size is checked.
        action: ``[..., 6]``, unused.
        next_observation: ``[..., 17]``.
        healthy_z_range: open interval for the torso height.
        healthy_angle_range: open interval for the torso angle.

    Returns:
        Bool tensor ``[..., 1]``.

    Examples:
        >>> import torch
        >>> nxt = torch.zeros(3, 17)
        >>> nxt[:, 0] = torch.tensor([1.2, 2.0, 1.2])
        >>> nxt[:, 1] = torch.tensor([0.5, 0.0, -1.0])
        >>> walker2d_termination(torch.zeros(3, 17), torch.zeros(3, 6), nxt).squeeze(-1)
        tensor([False,  True,  True])
    """
    _check_obs_dim("Walker2d-v5", _WALKER2D_OBS_DIM, observation, next_observation)
    healthy = _in_open(next_observation[..., 0], healthy_z_range) & _in_open(
        next_observation[..., 1], healthy_angle_range
    )
    return (~healthy).unsqueeze(-1)


def ant_termination(
    observation: Tensor,
    action: Tensor,
    next_observation: Tensor,
    *,
    healthy_z_range: tuple[float, float] = (0.2, 1.0),
) -> Tensor:
    """Ant-v5: terminate unless the state is finite and ``low <= z <= high`` (inclusive).

    Observation layout: ``[qpos[2:] (13), qvel (14, unclipped), cfrc_ext[1:] (78)]``.
    The finiteness check covers the first 27 entries (the part of gymnasium's
    ``state_vector()`` present in the observation); the excluded ``x, y`` cannot
    be checked.

    Args:
        observation: ``[..., 105]``, only its size is checked.
        action: ``[..., 8]``, unused.
        next_observation: ``[..., 105]``.
        healthy_z_range: closed interval for the torso height.

    Returns:
        Bool tensor ``[..., 1]``.

    Examples:
        >>> import torch
        >>> nxt = torch.zeros(4, 105)
        >>> nxt[:, 0] = torch.tensor([0.55, 1.0, 1.01, 0.55])  # z == 1.0 is healthy
        >>> nxt[3, 20] = float("inf")
        >>> ant_termination(torch.zeros(4, 105), torch.zeros(4, 8), nxt).squeeze(-1)
        tensor([False, False,  True,  True])
    """
    _check_obs_dim("Ant-v5", _ANT_OBS_DIM, observation, next_observation)
    z = next_observation[..., 0]
    healthy = (
        torch.isfinite(next_observation[..., :_ANT_STATE_DIM]).all(dim=-1)
        & (z >= healthy_z_range[0])
        & (z <= healthy_z_range[1])
    )
    return (~healthy).unsqueeze(-1)


def humanoid_termination(
    observation: Tensor,
    action: Tensor,
    next_observation: Tensor,
    *,
    healthy_z_range: tuple[float, float] = (1.0, 2.0),
) -> Tensor:
    """Humanoid-v5: terminate unless the torso height is strictly in range.

    Observation layout starts with ``qpos[2:]``, so ``z`` is entry 0.

    Args:
        observation: ``[..., 348]``, only its size is checked.
        action: ``[..., 17]``, unused.
        next_observation: ``[..., 348]``.
        healthy_z_range: open interval for the torso height.

    Returns:
        Bool tensor ``[..., 1]``.

    Examples:
        >>> import torch
        >>> nxt = torch.zeros(3, 348)
        >>> nxt[:, 0] = torch.tensor([1.4, 1.0, 2.5])
        >>> humanoid_termination(torch.zeros(3, 348), torch.zeros(3, 17), nxt).squeeze(-1)
        tensor([False,  True,  True])
    """
    _check_obs_dim("Humanoid-v5", _HUMANOID_OBS_DIM, observation, next_observation)
    return (~_in_open(next_observation[..., 0], healthy_z_range)).unsqueeze(-1)


def inverted_pendulum_termination(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """InvertedPendulum-v5: terminate if any entry is non-finite or ``|angle| > 0.2``.

    Observation layout: ``[cart x, pole angle, cart velocity, pole angular velocity]``.

    Args:
        observation: ``[..., 4]``, only its size is checked.
        action: ``[..., 1]``, unused.
        next_observation: ``[..., 4]``.

    Returns:
        Bool tensor ``[..., 1]``.

    Examples:
        >>> import torch
        >>> nxt = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.21, 0.0, 0.0], [float("nan"), 0.0, 0.0, 0.0]])
        >>> inverted_pendulum_termination(torch.zeros(3, 4), torch.zeros(3, 1), nxt).squeeze(-1)
        tensor([False,  True,  True])
    """
    _check_obs_dim("InvertedPendulum-v5", _INVERTED_PENDULUM_OBS_DIM, observation, next_observation)
    terminated = ~torch.isfinite(next_observation).all(dim=-1) | (
        next_observation[..., 1].abs() > 0.2
    )
    return terminated.unsqueeze(-1)


def inverted_double_pendulum_termination(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """InvertedDoublePendulum-v5: terminate if the pole tip height is ``<= 1``.

    Observation layout: ``[x, sin t1, sin t2, cos t1, cos t2, 3 clipped velocities,
    clipped constraint force]``. Both links are 0.6 long, so the tip height is
    ``0.6 cos t1 + 0.6 cos(t1 + t2)``, expanded with the angle-sum identity.

    Not exact: gymnasium reads ``site_xpos`` after ``mj_step``, which holds the
    kinematics of the last RK4 stage of the last substep, not of the post-step
    ``qpos`` in the observation (see the module docstring). Measured
    disagreement: 2e-5 to 9e-5 per transition (1e-4 to 5e-4 per terminating
    one), only for transitions whose lagged and post-step tip heights lie on
    opposite sides of 1.

    Args:
        observation: ``[..., 9]``, only its size is checked.
        action: ``[..., 1]``, unused.
        next_observation: ``[..., 9]``.

    Returns:
        Bool tensor ``[..., 1]``.

    Examples:
        >>> import math, torch
        >>> def obs(t1, t2):
        ...     return torch.tensor([0.0, math.sin(t1), math.sin(t2), math.cos(t1), math.cos(t2), 0, 0, 0, 0])
        >>> nxt = torch.stack([obs(0.0, 0.0), obs(0.1, 0.2), obs(1.2, 0.0)])
        >>> inverted_double_pendulum_termination(torch.zeros(3, 9), torch.zeros(3, 1), nxt).squeeze(-1)
        tensor([False, False,  True])
    """
    _check_obs_dim(
        "InvertedDoublePendulum-v5",
        _INVERTED_DOUBLE_PENDULUM_OBS_DIM,
        observation,
        next_observation,
    )
    sin1, sin2, cos1, cos2 = next_observation[..., 1:5].unbind(dim=-1)
    tip_z = 0.6 * cos1 + 0.6 * (cos1 * cos2 - sin1 * sin2)
    return (tip_z <= 1.0).unsqueeze(-1)


_REGISTRY: dict[str, TerminationFn] = {
    "Hopper-v5": hopper_termination,
    "Walker2d-v5": walker2d_termination,
    "Ant-v5": ant_termination,
    "Humanoid-v5": humanoid_termination,
    "InvertedPendulum-v5": inverted_pendulum_termination,
    "InvertedDoublePendulum-v5": inverted_double_pendulum_termination,
    "HalfCheetah-v5": no_termination,
    "Swimmer-v5": no_termination,
    "Reacher-v5": no_termination,
    "Pusher-v5": no_termination,
    "Pendulum-v1": no_termination,
}


def register_termination_fn(env_id: str, fn: TerminationFn, *, overwrite: bool = False) -> None:
    """Register ``fn`` as the termination function of ``env_id``.

    Args:
        env_id: exact environment id, e.g. ``"MyHopper-v0"``.
        fn: callable ``(observation, action, next_observation) -> bool [..., 1]``.
        overwrite: replace an existing entry instead of raising.

    Raises:
        ValueError: ``env_id`` is already registered and ``overwrite`` is False.
        TypeError: ``fn`` is not callable or ``env_id`` is not a non-empty string.

    Examples:
        >>> register_termination_fn("MyTask-v0", no_termination)
        >>> get_termination_fn("MyTask-v0") is no_termination
        True
        >>> register_termination_fn("MyTask-v0", hopper_termination)
        Traceback (most recent call last):
        ...
        ValueError: termination function for 'MyTask-v0' is already registered; pass overwrite=True to replace it
        >>> register_termination_fn("MyTask-v0", hopper_termination, overwrite=True)
        >>> _ = _REGISTRY.pop("MyTask-v0")  # keep the doctest side-effect free
    """
    if not isinstance(env_id, str) or not env_id:
        raise TypeError(f"env_id must be a non-empty string, got {env_id!r}")
    if not callable(fn):
        raise TypeError(f"fn must be callable, got {type(fn).__name__}")
    if env_id in _REGISTRY and not overwrite:
        raise ValueError(
            f"termination function for {env_id!r} is already registered; "
            "pass overwrite=True to replace it"
        )
    _REGISTRY[env_id] = fn


def get_termination_fn(env_id_or_fn: str | TerminationFn | None) -> TerminationFn:
    """Resolve a termination function.

    Args:
        env_id_or_fn: an exact registered id (``"Hopper-v5"``; no version-less
            aliases), a callable (returned as is), or ``None`` (never terminate).

    Returns:
        The termination function.

    Raises:
        ValueError: unknown id; the message lists all known ids, sorted.
        TypeError: anything else.

    Examples:
        >>> get_termination_fn("Walker2d-v5") is walker2d_termination
        True
        >>> get_termination_fn(None) is no_termination
        True
        >>> get_termination_fn("Hopper")
        Traceback (most recent call last):
        ...
        ValueError: unknown termination env id 'Hopper'; valid choices: 'Ant-v5', ...
    """
    if env_id_or_fn is None:
        return no_termination
    if isinstance(env_id_or_fn, str):
        check_choice("termination env id", env_id_or_fn, _REGISTRY)
        return _REGISTRY[env_id_or_fn]
    if callable(env_id_or_fn):
        return env_id_or_fn
    raise TypeError(f"expected an env id, a callable or None, got {type(env_id_or_fn).__name__}")


def known_termination_ids() -> list[str]:
    """Registered env ids, sorted.

    Examples:
        >>> "Hopper-v5" in known_termination_ids()
        True
    """
    return sorted(_REGISTRY)
