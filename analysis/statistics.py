"""The statistics behind every interval the toolkit prints: Wilson intervals for rates, Student-t
intervals for means (cut to the quantity's support)."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

Z95 = 1.959963984540054


def wilson(successes: int, n: int) -> tuple[float, float]:
    """95% Wilson score interval of a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_ci(values: Sequence[float | None],
            support: tuple[float, float] = (-math.inf, math.inf)) -> tuple[float, float, float]:
    """Mean and its 95% Student-t interval (None values are left out), cut to the quantity's
    `support`: the mean of a non-negative quantity is non-negative, so the part of the interval
    below 0 holds no possible value (20 episodes of waiting times, mostly 0, gave [-0.079, 1.059])."""
    xs = [v for v in values if v is not None and not math.isnan(v)]
    if not xs:
        return (math.nan, math.nan, math.nan)
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return (m, math.nan, math.nan)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    half = t95(len(xs) - 1) * sd / math.sqrt(len(xs))
    return (m, max(support[0], m - half), min(support[1], m + half))


@functools.lru_cache(maxsize=4096)
def t95(dof: int) -> float:
    """The 97.5% quantile of Student's t with `dof` degrees of freedom (1.96 as dof grows)."""
    from scipy.stats import t

    return float(t.ppf(0.975, dof))
