"""Paired statistics for the study: PE-PSO minus conventional, paired by seed or fold.

No scipy: the Student t quantile is computed here (CDF by Simpson integration of the density,
inverted by bisection; checked against tabulated values in the tests), and the paired test is the
sign-flip permutation test, exact (all ``2**n`` sign patterns) for ``n <= 16`` and Monte Carlo with
a seeded generator above that. Under the null hypothesis "PE-PSO and conventional are exchangeable
within a pair", each paired difference is equally likely to have either sign; the two-sided p-value
is the share of sign patterns whose mean difference is at least as far from zero as the observed
one. With ``n`` pairs the smallest possible p-value is ``2 / 2**n`` (0.25 for 3 seeds).
"""

from __future__ import annotations

import functools
import itertools
import math
import random
from collections.abc import Sequence
from dataclasses import asdict, dataclass

__all__ = [
    "t_quantile",
    "t_cdf",
    "sign_flip_test",
    "PairedSummary",
    "paired_summary",
    "minimum_detectable_effect",
    "pairs_needed",
]


def _t_pdf(x: float, df: float) -> float:
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    return math.exp(log_c - (df + 1) / 2 * math.log1p(x * x / df))


def t_cdf(x: float, df: float) -> float:
    """CDF of Student's t with ``df`` degrees of freedom.

    >>> round(t_cdf(0.0, 3), 12), round(t_cdf(1.0, 1), 6)   # Cauchy: 1/2 + atan(1)/pi
    (0.5, 0.75)
    """
    if not df > 0:
        raise ValueError(f"df must be > 0, got {df!r}")
    if x < 0:
        return 1.0 - t_cdf(-x, df)
    # Integrate over u = atan(x): the density in u is smooth and bounded even for heavy tails.
    upper = math.atan(x)
    steps = 2048
    h = upper / steps

    def g(u: float) -> float:
        t = math.tan(u)
        return _t_pdf(t, df) / math.cos(u) ** 2

    total = g(0.0) + g(upper)
    for i in range(1, steps):
        total += (4 if i % 2 else 2) * g(i * h)
    return 0.5 + total * h / 3


@functools.lru_cache(maxsize=4096)
def t_quantile(p: float, df: float) -> float:
    """Inverse CDF of Student's t (e.g. ``t_quantile(0.975, n - 1)`` for a 95% interval).

    >>> round(t_quantile(0.975, 10), 4)
    2.2281
    """
    if not 0 < p < 1:
        raise ValueError(f"p must be in (0, 1), got {p!r}")
    if p < 0.5:
        return -t_quantile(1 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        hi *= 2
    for _ in range(80):
        mid = (lo + hi) / 2
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def sign_flip_test(
    differences: Sequence[float], *, exact_max_n: int = 16, samples: int = 100_000, seed: int = 0
) -> float:
    """Two-sided sign-flip permutation p-value for a zero mean of paired differences.

    >>> sign_flip_test([1.0, 2.0, 3.0])   # only all-plus and all-minus reach |mean| = 2: 2 of 8
    0.25
    """
    d = [float(v) for v in differences]
    if not d:
        raise ValueError("differences must not be empty")
    n = len(d)
    observed = abs(sum(d))
    tol = 1e-12 * max(1.0, sum(abs(v) for v in d))
    if n <= exact_max_n:
        hits = sum(
            1
            for signs in itertools.product((1, -1), repeat=n)
            if abs(sum(s * v for s, v in zip(signs, d, strict=True))) >= observed - tol
        )
        return hits / 2**n
    rng = random.Random(seed)
    hits = sum(1 for _ in range(samples) if abs(sum(v if rng.random() < 0.5 else -v for v in d)) >= observed - tol)
    return (hits + 1) / (samples + 1)  # counts the observed pattern, so p is never 0


@dataclass(frozen=True)
class PairedSummary:
    """Mean of ``treatment - control`` over pairs, its 95% t interval and the sign-flip p-value."""

    n: int
    mean_difference: float
    ci_low: float
    ci_high: float
    p_value: float
    mean_control: float
    mean_treatment: float

    @property
    def relative_change(self) -> float:
        """Mean difference as a fraction of the control mean (negative = lower error)."""
        return self.mean_difference / self.mean_control if self.mean_control else math.nan

    def as_dict(self) -> dict[str, float]:
        return {**asdict(self), "relative_change": self.relative_change}


def paired_summary(control: Sequence[float], treatment: Sequence[float], confidence: float = 0.95) -> PairedSummary:
    """Paired comparison; the interval is ``nan`` for one pair (no spread to estimate).

    >>> s = paired_summary([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    >>> s.mean_difference, round(s.ci_low, 4), round(s.ci_high, 4), s.p_value
    (2.0, -0.4841, 4.4841, 0.25)
    """
    if len(control) != len(treatment):
        raise ValueError(f"control and treatment must pair up, got {len(control)} and {len(treatment)} values")
    if not control:
        raise ValueError("no pairs")
    diffs = [float(b) - float(a) for a, b in zip(control, treatment, strict=True)]
    n = len(diffs)
    mean = sum(diffs) / n
    if n > 1:
        sd = math.sqrt(sum((v - mean) ** 2 for v in diffs) / (n - 1))
        half = t_quantile(0.5 + confidence / 2, n - 1) * sd / math.sqrt(n)
    else:
        half = math.nan
    return PairedSummary(
        n=n,
        mean_difference=mean,
        ci_low=mean - half,
        ci_high=mean + half,
        p_value=sign_flip_test(diffs),
        mean_control=sum(map(float, control)) / n,
        mean_treatment=sum(map(float, treatment)) / n,
    )


def minimum_detectable_effect(sd_difference: float, n: int, *, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest true mean difference a paired t test of ``n`` pairs detects with probability
    ``power`` (two-sided level ``alpha``), given the SD of the paired differences:
    ``(t(1 - alpha/2, n-1) + t(power, n-1)) * sd / sqrt(n)`` (the usual approximation of the
    noncentral t; e.g. Cohen 1988, ch. 2, or any power-analysis text).

    >>> round(minimum_detectable_effect(1.0, 10), 3)   # (2.262 + 0.883) / sqrt(10)
    0.995
    """
    if n < 2:
        return math.nan
    if not (0 < alpha < 1 and 0 < power < 1):
        raise ValueError(f"alpha and power must be in (0, 1), got alpha={alpha!r}, power={power!r}")
    return (t_quantile(1 - alpha / 2, n - 1) + t_quantile(power, n - 1)) * float(sd_difference) / math.sqrt(n)


def pairs_needed(
    sd_difference: float, effect: float, *, alpha: float = 0.05, power: float = 0.8, max_n: int = 10_000
) -> int:
    """The fewest pairs whose :func:`minimum_detectable_effect` is at most ``effect`` (a bisection:
    the minimum detectable effect falls as ``n`` grows).

    >>> pairs_needed(1.0, 0.995)
    10
    """
    if not effect > 0:
        raise ValueError(f"effect must be > 0, got {effect!r}")

    def enough(n: int) -> bool:
        return minimum_detectable_effect(sd_difference, n, alpha=alpha, power=power) <= effect

    if not enough(max_n):
        raise ValueError(f"more than {max_n} pairs needed for effect {effect!r} at SD {sd_difference!r}")
    lo, hi = 1, max_n  # enough(hi); lo is not (one pair detects nothing)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if enough(mid) else (mid, hi)
    return hi
