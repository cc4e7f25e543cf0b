"""Paired-seed bootstrap statistics shared by the benchmarks (mechanism, learning).

Seeds are the unit: every resample draws seed indices with replacement and uses the same
indices for both arms, so a seed's pairing (same initial weights and data) is kept. The RNG
is fixed, so a report gives the same interval every time it is made.
"""

from __future__ import annotations

import math

import numpy as np

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


def _resampled_indices(n: int, resamples: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def paired_bootstrap(
    differences, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED
) -> dict:
    """Mean of paired differences and its percentile bootstrap 95% interval over seeds.

    Examples:
        >>> s = paired_bootstrap([1.0, 1.2, 0.9, 1.1, 1.0])
        >>> round(s["mean"], 2), s["low"] > 0, s["n"]
        (1.04, True, 5)
    """
    d = np.asarray(differences, dtype=float)
    if d.size == 0:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    means = d[_resampled_indices(d.size, resamples, seed)].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"mean": float(d.mean()), "low": float(low), "high": float(high), "n": int(d.size)}


def excludes_zero_above(stat: dict) -> bool:
    """The interval lies strictly above zero."""
    return bool(stat["n"] > 0 and stat["low"] > 0)


def paired_bootstrap_median_ratio(
    numerator, denominator, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED
) -> dict:
    """Ratio of medians over paired seeds (e.g. env steps to a return) and its 95% interval.

    ``None`` (never reached) counts as infinitely many steps, so a median can be infinite:
    the ratio is then ``inf`` (numerator never) or ``0`` (denominator never), and ``nan``
    when both are. Percentiles are read off the sorted resamples without interpolation (so
    infinite ends stay infinite); ``undefined`` is the fraction of resamples whose ratio is
    ``nan``, left out of the interval.

    Examples:
        >>> s = paired_bootstrap_median_ratio([500, 750, 500, 1000, 500], [1000] * 5)
        >>> s["ratio"], s["high"] <= 1.0, s["n"]
        (0.5, True, 5)
        >>> paired_bootstrap_median_ratio([None] * 3, [250, 500, 250])["ratio"]
        inf
    """
    a = np.array([math.inf if v is None else v for v in numerator], dtype=float)
    b = np.array([math.inf if v is None else v for v in denominator], dtype=float)
    if a.size != b.size:
        raise ValueError(f"paired seeds needed: {a.size} numerators, {b.size} denominators")
    if a.size == 0:
        return {"ratio": math.nan, "low": math.nan, "high": math.nan, "undefined": 1.0, "n": 0}

    def ratio(x, y):
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.median(x, axis=-1) / np.median(y, axis=-1)

    idx = _resampled_indices(a.size, resamples, seed)
    ratios = ratio(a[idx], b[idx])
    defined = np.sort(ratios[~np.isnan(ratios)])
    if defined.size:
        low = defined[int(math.floor(0.025 * (defined.size - 1)))]
        high = defined[int(math.ceil(0.975 * (defined.size - 1)))]
    else:
        low = high = math.nan
    return {
        "ratio": float(ratio(a, b)),
        "low": float(low),
        "high": float(high),
        "undefined": float(1.0 - defined.size / ratios.size),
        "n": int(a.size),
    }
