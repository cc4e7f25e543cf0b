"""The one helper that deprecates public names, the way TensorDict's ``_deprecation`` does.

Every deprecation names the release that removes it (:data:`REMOVAL`, one minor
version after the one that deprecated it) and what to use instead.
``tests/test_snippets.py::test_deprecation_deadline`` fails once
``torchrl_demorl.__version__`` reaches :data:`REMOVAL`, so that the removal is not
forgotten. ``CHANGELOG.md`` lists each deprecated name with its replacement.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

__all__ = ["REMOVAL", "deprecation_message", "pop_deprecated", "warn_deprecated"]

REMOVAL = "0.3"  # the release that removes what 0.2 deprecated


def deprecation_message(what: str, *, replacement: str | None, removal: str = REMOVAL) -> str:
    """The text of the warning :func:`warn_deprecated` emits.

    Args:
        what: the deprecated name as users write it, e.g. ``"DMDMPCPlanner(action_std=...)"``.
        replacement: what to write instead (``None``: nothing, the argument has no effect).
        removal: the release that removes ``what``.

    Examples:
        >>> deprecation_message("f(x=...)", replacement="f(y=...)")
        'f(x=...) is deprecated and will be removed in torchrl_demorl 0.3. Use f(y=...) instead.'
    """
    message = f"{what} is deprecated and will be removed in torchrl_demorl {removal}."
    if replacement is None:
        return message + " It has no effect: drop it."
    return message + f" Use {replacement} instead."


def warn_deprecated(
    what: str, *, replacement: str | None, removal: str = REMOVAL, stacklevel: int = 2
) -> None:
    """Emit a :class:`DeprecationWarning` naming ``what``, its ``replacement`` and its removal.

    Args:
        what: the deprecated name (see :func:`deprecation_message`).
        replacement: what to use instead, or ``None`` when the argument has no effect.
        removal: the release that removes ``what``.
        stacklevel: as in :func:`warnings.warn`, counted from the caller of this function
            (``2``: the code that called the deprecated function).

    Examples:
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     warn_deprecated("f(x=...)", replacement="f(y=...)")
        >>> caught[0].category.__name__, "Use f(y=...) instead" in str(caught[0].message)
        ('DeprecationWarning', True)
    """
    warnings.warn(
        deprecation_message(what, replacement=replacement, removal=removal),
        DeprecationWarning,
        stacklevel=stacklevel + 1,
    )


def pop_deprecated(
    owner: str, kwargs: dict, replacements: Mapping[str, str | None], *, stacklevel: int = 3
) -> dict:
    """Take the deprecated keyword arguments out of ``kwargs``, warning once for each.

    A keyword that is neither deprecated nor known raises the ``TypeError`` Python
    raises for an unexpected keyword argument, so a typo is not swallowed.

    Args:
        owner: the callable's name, e.g. ``"DMDMPCPlanner"``.
        kwargs: the ``**kwargs`` the callable received (left untouched).
        replacements: deprecated name -> replacement text (``None``: no effect, drop it).
        stacklevel: the frame the warnings point to, counted from the caller of this
            function (``3``: the code that called ``owner``, for a call from its ``__init__``).

    Returns:
        The deprecated arguments given, by name.

    Examples:
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     pop_deprecated("f", {"x": 1}, {"x": "f(y=...)"})
        {'x': 1}
        >>> str(caught[0].message)
        'f(x=...) is deprecated and will be removed in torchrl_demorl 0.3. Use f(y=...) instead.'
        >>> pop_deprecated("f", {"z": 1}, {"x": "f(y=...)"})
        Traceback (most recent call last):
        ...
        TypeError: f() got an unexpected keyword argument 'z'
    """
    unknown = sorted(set(kwargs) - set(replacements))
    if unknown:
        raise TypeError(f"{owner}() got an unexpected keyword argument {unknown[0]!r}")
    for name in kwargs:
        warn_deprecated(
            f"{owner}({name}=...)", replacement=replacements[name], stacklevel=stacklevel
        )
    return dict(kwargs)
