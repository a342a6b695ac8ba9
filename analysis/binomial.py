"""Binomial rate intervals, the primitive every analysis module shares (no other analysis import).

Intervals come from ``scipy.stats.binomtest``: Wilson's score interval (default; good coverage at
small n and for rates near 0) or the exact Clopper-Pearson interval (conservative).
"""

from __future__ import annotations

from scipy.stats import binomtest

METHODS = ("wilson", "exact")


def rate_interval(k: int, n: int, confidence: float = 0.95, method: str = "wilson") -> tuple[float, float, float]:
    """(rate, low, high) for ``k`` events in ``n`` runs.

    Raises ValueError naming the argument for n < 1, k outside [0, n], a confidence outside
    (0, 1) or an unknown method.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed {', '.join(map(repr, METHODS))}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence!r}: allowed 0 < confidence < 1")
    if n < 1:
        raise ValueError(f"n = {n!r}: allowed n >= 1")
    if not 0 <= k <= n:
        raise ValueError(f"k = {k!r}: allowed 0 <= k <= n = {n}")
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method=method)
    return k / n, float(ci.low), float(ci.high)


def check_confidence(confidence: float) -> None:
    """A two-sided confidence level must lie in (0, 1): else ValueError naming it."""
    if not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence = {confidence!r}: allowed 0 < confidence < 1")


__all__ = ["METHODS", "check_confidence", "rate_interval"]
