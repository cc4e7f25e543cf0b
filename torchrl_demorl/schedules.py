"""Truncated-linear schedules over epochs (MBPO's ``[epoch_a, epoch_b, y_a, y_b]``)."""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Sequence

from torchrl_demorl.validation import check_bool


class TruncatedLinearSchedule:
    """``y_a`` until ``epoch_a``, linear to ``y_b`` at ``epoch_b``, then ``y_b``.

    MBPO schedules its rollout length this way; M-DeMoRL schedules the
    horizon (5 -> 15), the number of start states (up to 10,000) and, here,
    optionally the real-data ratio. A constant is ``TruncatedLinearSchedule.
    constant(y)`` (or :meth:`from_spec` with a number).

    Args:
        epoch_a: last epoch at ``y_a``.
        epoch_b: first epoch at ``y_b``.
        y_a: start value.
        y_b: end value.

    Keyword Args:
        integer: round to the nearest int (horizons, counts); ``y_a`` and
            ``y_b`` must then be whole numbers (``2.5`` is refused, not rounded).

    Every value is a finite real number (``numpy`` scalars too); bools and
    strings are refused. :meth:`capped` bounds a schedule from above (a compute
    budget on the start states per round).

    Examples:
        >>> horizon = TruncatedLinearSchedule(1, 11, 5, 15, integer=True)
        >>> [horizon(e) for e in (0, 1, 6, 11, 50)]
        [5, 5, 10, 15, 15]
        >>> TruncatedLinearSchedule.from_spec(0.05)(3)
        0.05
        >>> [horizon.capped(8)(e) for e in (0, 6, 50)]
        [5, 8, 8]
    """

    def __init__(
        self, epoch_a: float, epoch_b: float, y_a: float, y_b: float, *, integer: bool = False
    ) -> None:
        for name, value in (("epoch_a", epoch_a), ("epoch_b", epoch_b), ("y_a", y_a), ("y_b", y_b)):
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
            ):
                raise ValueError(f"schedule {name} must be a finite number; got {value!r}")
            if integer and name.startswith("y") and not float(value).is_integer():
                raise ValueError(
                    f"schedule {name} must be a whole number (an integer schedule); got {value!r}"
                )
        if epoch_b < epoch_a:
            raise ValueError(f"epoch_b ({epoch_b}) must be >= epoch_a ({epoch_a})")
        self.epoch_a, self.epoch_b = float(epoch_a), float(epoch_b)
        self.y_a, self.y_b = float(y_a), float(y_b)
        self.integer = check_bool("integer", integer)
        self.cap: float | int | None = None  # at most this at every epoch (:meth:`capped`)

    @classmethod
    def constant(cls, value: float, *, integer: bool = False) -> TruncatedLinearSchedule:
        """A schedule that is ``value`` at every epoch."""
        return cls(0, 0, value, value, integer=integer)

    @classmethod
    def from_spec(
        cls, spec: float | Sequence[float], *, integer: bool = False
    ) -> TruncatedLinearSchedule:
        """From a number (constant), ``[epoch_a, epoch_b, y_a, y_b]`` or a schedule.

        A :class:`TruncatedLinearSchedule` is returned as it is (an integer one where
        ``integer`` asks for one).

        Examples:
            >>> import numpy as np
            >>> TruncatedLinearSchedule.from_spec(np.int64(3), integer=True)(0)
            3
            >>> TruncatedLinearSchedule.from_spec("5", integer=True)
            Traceback (most recent call last):
            ...
            ValueError: a schedule is a number or [epoch_a, epoch_b, y_a, y_b], got '5'
        """
        if isinstance(spec, TruncatedLinearSchedule):
            if integer and not spec.integer:
                raise ValueError(
                    f"an integer schedule is needed here (a count or a horizon), got {spec!r}: "
                    "build it with integer=True, or give a number or [epoch_a, epoch_b, y_a, y_b]"
                )
            return spec
        if isinstance(spec, numbers.Real) and not isinstance(spec, bool):
            return cls.constant(spec, integer=integer)
        try:
            if isinstance(spec, str | bytes | bool):
                raise TypeError
            spec = list(spec)
        except TypeError:
            raise ValueError(
                f"a schedule is a number or [epoch_a, epoch_b, y_a, y_b], got {spec!r}"
            ) from None
        if len(spec) != 4:
            raise ValueError(
                f"a schedule is a number or [epoch_a, epoch_b, y_a, y_b], got {spec!r}"
            )
        return cls(*spec, integer=integer)

    def __call__(self, epoch: float) -> float | int:
        if isinstance(epoch, bool) or not isinstance(epoch, numbers.Real) or math.isnan(epoch):
            raise ValueError(f"a schedule is evaluated at a number (the epoch); got {epoch!r}")
        if epoch <= self.epoch_a or self.epoch_b == self.epoch_a:
            value = self.y_a if epoch <= self.epoch_a else self.y_b
        elif epoch >= self.epoch_b:
            value = self.y_b
        else:
            frac = (epoch - self.epoch_a) / (self.epoch_b - self.epoch_a)
            value = self.y_a + frac * (self.y_b - self.y_a)
        value = int(round(value)) if self.integer else value
        return value if self.cap is None else min(value, self.cap)

    def capped(self, cap: float) -> TruncatedLinearSchedule:
        """This schedule, at most ``cap`` at every epoch (a compute budget); ``self`` is unchanged.

        Args:
            cap: the largest value; a whole number for an integer schedule. Capping a
                capped schedule keeps the smaller cap.

        Examples:
            >>> starts = TruncatedLinearSchedule(0, 10, 100, 10_000, integer=True)
            >>> capped = starts.capped(500)
            >>> [capped(e) for e in (0, 10)], capped.bounds, starts(10)
            ([100, 500], (100.0, 500.0), 10000)
            >>> capped
            TruncatedLinearSchedule(epoch_a=0, epoch_b=10, y_a=100, y_b=10000, integer=True).capped(500)
            >>> starts.capped(2.5)
            Traceback (most recent call last):
            ...
            ValueError: a schedule's cap must be a whole number (an integer schedule); got 2.5
        """
        if isinstance(cap, bool) or not isinstance(cap, numbers.Real) or not math.isfinite(cap):
            raise ValueError(f"a schedule's cap must be a finite number; got {cap!r}")
        if self.integer:
            if not float(cap).is_integer():
                raise ValueError(
                    f"a schedule's cap must be a whole number (an integer schedule); got {cap!r}"
                )
            cap = int(cap)
        out = copy.copy(self)
        out.cap = cap if self.cap is None else min(self.cap, cap)
        return out

    @property
    def bounds(self) -> tuple[float, float]:
        """``(min, max)`` over all epochs."""
        low, high = min(self.y_a, self.y_b), max(self.y_a, self.y_b)
        if self.cap is not None:
            low, high = min(low, float(self.cap)), min(high, float(self.cap))
        return low, high

    def __repr__(self) -> str:
        text = (
            f"{type(self).__name__}(epoch_a={self.epoch_a:g}, epoch_b={self.epoch_b:g}, "
            f"y_a={self.y_a:g}, y_b={self.y_b:g}, integer={self.integer})"
        )
        return text if self.cap is None else f"{text}.capped({self.cap:g})"
