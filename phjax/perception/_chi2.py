"""Chi-square quantiles without scipy (host-side NumPy/``math``, float64).

The regularised lower incomplete gamma function ``P(a, x)`` is evaluated by its
series (``x < a + 1``) or Lentz's continued fraction (Numerical Recipes §6.2);
quantiles are found by bisection to ~1e-13 relative. Used for the chi-square gates
of triangulation (SPEC §2.2) and the NEES/NIS bands (SPEC §3.6).
"""

from __future__ import annotations

import functools
import math


def _gammainc(a: float, x: float) -> float:
    """Regularised lower incomplete gamma ``P(a, x)``."""
    if x <= 0.0:
        return 0.0
    log_pref = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        total = term
        n = a
        for _ in range(100000):
            n += 1.0
            term *= x / n
            total += term
            if abs(term) < abs(total) * 1e-17:
                break
        return min(1.0, total * math.exp(log_pref))
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 100000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return max(0.0, 1.0 - math.exp(log_pref) * h)


def chi2_cdf(x: float, dof: float) -> float:
    """CDF of the chi-square distribution with ``dof`` degrees of freedom."""
    return _gammainc(0.5 * dof, 0.5 * x)


@functools.lru_cache(maxsize=4096)
def chi2_quantile(prob: float, dof: float) -> float:
    """Quantile ``x`` with ``chi2_cdf(x, dof) = prob`` (bisection, float64).

    Args:
        prob: probability in (0, 1).
        dof: degrees of freedom, > 0.

    Returns:
        The quantile as a Python float.

    Raises:
        ValueError: if ``prob`` is not in (0, 1) or ``dof`` is not positive.

    Examples:
        >>> round(chi2_quantile(0.99, 2), 4)
        9.2103
    """
    if not 0.0 < prob < 1.0:
        raise ValueError(f"`prob` must be in (0, 1), got {prob}")
    if not dof > 0:
        raise ValueError(f"`dof` must be positive, got {dof}")
    lo, hi = 0.0, max(10.0, 2.0 * dof)
    while chi2_cdf(hi, dof) < prob:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < prob:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-14 * hi:
            break
    return 0.5 * (lo + hi)


def chi2_band(dof: int, num_runs: int = 1, *, confidence: float = 0.95):
    """Two-sided band for a chi-square statistic averaged over ``num_runs`` runs.

    ``M ε̄ ~ χ²(dof·M)`` (SPEC §3.6), so the band for ``ε̄`` is
    ``[χ²_{(1-c)/2}(dof M), χ²_{(1+c)/2}(dof M)] / M``.

    Args:
        dof: degrees of freedom of one statistic (6 for the CV state NEES,
            3 for position NEES and NIS).
        num_runs: number ``M`` of independent runs averaged (or time steps for a
            single run's time average).
        confidence: two-sided probability mass inside the band.

    Returns:
        ``(low, high)`` Python floats.

    Raises:
        ValueError: if ``dof`` or ``num_runs`` is not a positive integer or
            ``confidence`` is not in (0, 1).

    Examples:
        >>> lo, hi = chi2_band(6, 50)
        >>> print(f"{lo:.2f} {hi:.2f}")
        5.08 7.00
    """
    if int(dof) != dof or dof < 1:
        raise ValueError(f"`dof` must be a positive integer, got {dof}")
    if int(num_runs) != num_runs or num_runs < 1:
        raise ValueError(f"`num_runs` must be a positive integer, got {num_runs}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"`confidence` must be in (0, 1), got {confidence}")
    k = dof * num_runs
    a = 0.5 * (1.0 - confidence)
    return chi2_quantile(a, k) / num_runs, chi2_quantile(1.0 - a, k) / num_runs
