"""Small shared helpers (errors that name the valid choices)."""

from __future__ import annotations

from collections.abc import Iterable

import torch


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
    choices = sorted(choices)
    if value not in choices:
        valid = ", ".join(repr(c) for c in choices)
        raise ValueError(f"unknown {name} {value!r}; valid choices: {valid}")


def valid_until_done(done: torch.Tensor) -> torch.Tensor:
    """``[*b, H]`` mask of the steps up to and including the first ``done`` along ``H``.

    What follows a (predicted) termination is not a real transition: planners
    ignore it and imagined-data collectors drop it.

    Examples:
        >>> valid_until_done(torch.tensor([[False, True, False], [False, False, False]]))
        tensor([[ True,  True, False],
                [ True,  True,  True]])
    """
    done = done.to(torch.int64)
    return done.cumsum(-1) <= done
