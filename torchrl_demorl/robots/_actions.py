"""Action checks shared by the robot tasks and the robot link."""

from __future__ import annotations

import numpy as np

__all__ = ["checked_action"]


def checked_action(action, *, size: int, owner: str) -> np.ndarray:
    """``action`` as a float64 vector of ``size`` entries, or one clear error.

    A NaN or infinite torque command would be clipped to an arbitrary bound (NaN
    clips to NaN and MuJoCo then fills the state with NaNs), so the robot tasks
    and the link refuse it instead of acting on it.

    Args:
        action: the action, any array-like with ``size`` entries.

    Keyword Args:
        size: expected number of entries.
        owner: who checks, for the message (e.g. ``"Leg2REnv.step"``).

    Returns:
        The action, flattened, as ``float64``.

    Raises:
        ValueError: not numbers, wrong size, or a NaN / infinite entry.

    Examples:
        >>> checked_action([0.5, -1.0], size=2, owner="demo").tolist()
        [0.5, -1.0]
        >>> checked_action([float("nan"), 0.0], size=2, owner="demo")
        Traceback (most recent call last):
        ...
        ValueError: demo got a non-finite action [nan, 0.0]: every entry must be a finite number (normalised actions lie in [-1, 1])
    """
    try:
        array = np.asarray(action, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(
            f"{owner} expects an action of {size} numbers, got {type(action).__name__} {action!r}"
        ) from None
    if array.size != size:
        raise ValueError(
            f"{owner} expects an action of {size} entries, got shape {np.shape(action)}"
        )
    if not np.isfinite(array).all():
        raise ValueError(
            f"{owner} got a non-finite action {array.tolist()}: every entry must be a finite "
            "number (normalised actions lie in [-1, 1])"
        )
    return array
