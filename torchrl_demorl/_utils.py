"""Small shared helpers (errors that name the valid choices)."""

from __future__ import annotations

from collections.abc import Iterable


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
