"""One home for input validation: the errors every part raises, with the valid choices named.

Every part of the library checks its arguments and inputs with these helpers, so that
the same mistake gets the same message everywhere, and so that one failure has one type:
NaN/inf anywhere (data, weights, losses, plans, model predictions) is a
:class:`NonFiniteError`, which recipes catch to stop cleanly.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

__all__ = [
    "NonFiniteError",
    "check_bool",
    "check_choice",
    "check_finite",
    "check_int",
    "check_key",
    "check_keys",
    "check_positive",
    "check_range",
    "key_name",
]


class NonFiniteError(ValueError):
    """NaN or inf where only finite numbers make sense (data, weights, losses, plans)."""


def check_finite(what: str, tensors: dict[str, Tensor]) -> None:
    """Raise :class:`NonFiniteError` naming each tensor of ``tensors`` with NaN/inf and counts.

    Args:
        what: what the tensors are (for the message).
        tensors: name -> tensor (non-floating tensors are skipped).

    Examples:
        >>> check_finite("weights", {"w": torch.ones(3)})
        >>> check_finite("weights", {"w": torch.tensor([1.0, float("nan"), float("inf")])})
        Traceback (most recent call last):
        ...
        torchrl_demorl.validation.NonFiniteError: non-finite values in weights: w (1 NaN, 1 inf of 3)
    """
    bad = []
    for name, value in tensors.items():
        value = value.detach()
        if not value.is_floating_point() or bool(torch.isfinite(value).all()):
            continue
        nan = int(torch.isnan(value).sum())
        inf = int(torch.isinf(value).sum())
        bad.append(f"{name} ({nan} NaN, {inf} inf of {value.numel()})")
    if bad:
        raise NonFiniteError(f"non-finite values in {what}: " + ", ".join(bad))


def check_bool(name: str, value) -> bool:
    """``value`` as a Python ``bool`` (``numpy.bool_`` too); anything else is one ``ValueError``.

    A string such as ``"no"`` is truthy: accepting it would silently mean ``True``.

    Examples:
        >>> check_bool("sample", False)
        False
        >>> check_bool("sample", "no")
        Traceback (most recent call last):
        ...
        ValueError: sample must be True or False; got 'no'
    """
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise ValueError(f"{name} must be True or False; got {value!r}")


def check_choice(name: str, value, choices: Iterable) -> None:
    """Raise one clear ``ValueError`` when ``value`` is not among ``choices``.

    Args:
        name: what the value is (used in the message).
        value: the value given.
        choices: the valid values.

    Examples:
        >>> check_choice("propagation", "ts1", ("ts1", "expectation"))
        >>> check_choice("propagation", "bad", ("ts1", "expectation"))
        Traceback (most recent call last):
        ...
        ValueError: unknown propagation 'bad'; valid choices: 'expectation', 'ts1'
    """
    choices = sorted(choices, key=str)
    if value not in choices:
        valid = ", ".join(repr(c) for c in choices)
        raise ValueError(f"unknown {name} {value!r}; valid choices: {valid}")


def check_int(name: str, value, minimum: int | None = None) -> int:
    """``value`` as a Python ``int``: any integral number (``numpy.int64`` too), never a bool.

    Args:
        name: what the value is (used in the message).
        value: the value given.
        minimum: the smallest valid value (``None``: no bound).

    Returns:
        ``int(value)``.

    Examples:
        >>> import numpy as np
        >>> check_int("horizon", np.int64(3), 1)
        3
        >>> check_int("horizon", 2.5, 1)
        Traceback (most recent call last):
        ...
        ValueError: horizon must be an integer >= 1; got 2.5
    """
    bound = "" if minimum is None else f" >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer{bound}; got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be an integer{bound}; got {value!r}")
    return int(value)


def check_range(
    name: str, value, lo: float, hi: float, *, open_low: bool = False, open_high: bool = False
) -> float:
    """``value`` as a ``float`` in ``[lo, hi]`` (``(lo`` with ``open_low``, ``hi)`` with
    ``open_high``), or one ``ValueError``.

    Bools, strings and NaN are refused like any value outside the range; ``hi=inf`` with
    ``open_high`` asks for a finite number.

    Examples:
        >>> check_range("alpha", 0.5, 0.0, 1.0)
        0.5
        >>> check_range("alpha", float("nan"), 0.0, 1.0)
        Traceback (most recent call last):
        ...
        ValueError: alpha must lie in [0.0, 1.0]; got nan
        >>> check_range("temperature", 0, 0.0, float("inf"), open_low=True)
        Traceback (most recent call last):
        ...
        ValueError: temperature must lie in (0.0, inf]; got 0
        >>> check_range("penalty", float("inf"), 0.0, float("inf"), open_high=True)
        Traceback (most recent call last):
        ...
        ValueError: penalty must lie in [0.0, inf); got inf
    """
    in_range = (
        not isinstance(value, bool)
        and isinstance(value, numbers.Real)
        and (lo < value if open_low else lo <= value)
        and (value < hi if open_high else value <= hi)
    )
    if not in_range:
        low, high = "(" if open_low else "[", ")" if open_high else "]"
        raise ValueError(f"{name} must lie in {low}{lo}, {hi}{high}; got {value!r}")
    return float(value)


def check_positive(name: str, value) -> float:
    """``value`` as a ``float > 0`` (``inf`` included), or one ``ValueError``; never a bool.

    Examples:
        >>> check_positive("temperature", 2)
        2.0
        >>> check_positive("temperature", "1.0")
        Traceback (most recent call last):
        ...
        ValueError: temperature must be > 0; got '1.0'
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
        raise ValueError(f"{name} must be > 0; got {value!r}")
    return float(value)


def check_device(device) -> torch.device:
    """``device`` as a ``torch.device``, or one ``ValueError`` naming it and the usual kinds.

    Examples:
        >>> check_device("cpu")
        device(type='cpu')
        >>> check_device("tpu")
        Traceback (most recent call last):
        ...
        ValueError: device must be a torch device such as 'cpu', 'cuda' or 'cuda:1'; got 'tpu'
    """
    try:
        if isinstance(device, bool) or not isinstance(device, str | int | torch.device):
            raise TypeError
        return torch.device(device)
    except (TypeError, RuntimeError):
        raise ValueError(
            f"device must be a torch device such as 'cpu', 'cuda' or 'cuda:1'; got {device!r}"
        ) from None


def key_name(key: NestedKey) -> str:
    """A key as messages name it: ``"observation"``, ``"next.reward"``.

    Examples:
        >>> key_name(("next", "reward"))
        'next.reward'
    """
    return key if isinstance(key, str) else ".".join(key)


def check_key(name: str, key) -> NestedKey:
    """``key`` if it is a tensordict key (a non-empty string or a non-empty tuple of them),
    else one ``TypeError`` naming ``name``.

    Examples:
        >>> check_key("imagined_key", ("next", "imagined"))
        ('next', 'imagined')
        >>> check_key("imagined_key", 3)
        Traceback (most recent call last):
        ...
        TypeError: imagined_key must be a tensordict key (a non-empty string or tuple of strings); got 3
    """
    parts = key if isinstance(key, tuple) else (key,)
    if not parts or not all(isinstance(part, str) and part for part in parts):
        raise TypeError(
            f"{name} must be a tensordict key (a non-empty string or tuple of strings); got {key!r}"
        )
    return key


def check_keys(what: str, td: TensorDictBase, keys: Iterable[NestedKey], hint: str = "") -> None:
    """Raise one ``KeyError`` naming the keys ``td`` lacks and the keys it has.

    Args:
        what: where ``td`` comes from (for the message), e.g. ``"the policy's output"``.
        td: the tensordict to check.
        keys: the keys it must hold.
        hint: appended to the message (how to fix it, e.g. ``set_keys``).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"act": torch.zeros(2, 1)}, [2])
        >>> check_keys("the policy's output", td, ["action"])
        Traceback (most recent call last):
        ...
        KeyError: "the policy's output lacks 'action'; it has: 'act'"
    """
    have = td.keys(True, True)
    missing = [key for key in keys if key not in have]
    if missing:
        names = ", ".join(repr(k) for k in missing)
        present = ", ".join(repr(k) for k in sorted(have, key=str)) or "no keys"
        raise KeyError(f"{what} lacks {names}; it has: {present}" + (f"; {hint}" if hint else ""))
