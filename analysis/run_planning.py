"""How many runs a collision-rate estimate needs for a target relative precision.

Plain Monte Carlo estimates a rate p from n independent runs with standard error
sqrt(p (1 - p) / n). A normal-approximation interval of relative half-width l (half-width
l p) at confidence c therefore needs

    n = z^2 (1 - p) / (p l^2),  z = Phi^-1((1 + c) / 2)

runs (field notes, "Statistics for collision rates": p = 1e-3, l = 0.2 -> about 96,000 runs;
the rare-event literature, e.g. Feng et al. 2021, stops at l = 0.3 at 90 % confidence). Why: a
rare failure needs very many runs, ~1/p times (z/l)^2, which is what importance sampling saves.
From a pilot of k events in n runs the rate itself is uncertain, so :func:`runs_from_pilot` also
gives the runs needed at the ends of the pilot's interval.
"""

from __future__ import annotations

import math

from scipy.stats import norm

from analysis.binomial import check_confidence, rate_interval


def _check_rel(rel_half_width: float) -> None:
    if not (isinstance(rel_half_width, (int, float)) and 0.0 < rel_half_width < 1.0):
        raise ValueError(
            f"rel_half_width = {rel_half_width!r}: allowed 0 < rel_half_width < 1 "
            "(a fraction of the rate, e.g. 0.2 for +-20 %)"
        )


def runs_for_precision(p: float, rel_half_width: float = 0.2, confidence: float = 0.95) -> float:
    """Runs n = z^2 (1 - p) / (p l^2) for relative half-width ``rel_half_width`` (l) at
    ``confidence`` of a rate ``p`` (0 < p < 1), rounded up to a whole run; inf for p = 0."""
    _check_rel(rel_half_width)
    check_confidence(confidence)
    if not (isinstance(p, (int, float)) and 0.0 <= p < 1.0):
        raise ValueError(f"p = {p!r}: allowed 0 <= p < 1")
    if p == 0.0:
        return math.inf
    return float(math.ceil(plain_mc_runs(p, rel_half_width, confidence)))


def plain_mc_runs(p: float, rel_half_width: float, confidence: float) -> float:
    """The formula itself, not rounded and not checked: z^2 (1 - p) / (p l^2), z the two-sided
    normal quantile of ``confidence`` (the normal approximation of the binomial)."""
    z = norm.ppf(0.5 + confidence / 2.0)
    return float(z * z * (1.0 - p) / (p * rel_half_width**2))


def runs_from_pilot(
    k: int, n: int, rel_half_width: float = 0.2, confidence: float = 0.95, method: str = "wilson"
) -> dict:
    """Runs needed, planned from a pilot of ``k`` events in ``n`` runs.

    Returns a dict: ``pilot_events``, ``pilot_runs``, ``rate``, ``ci_low``, ``ci_high`` (the pilot
    interval at ``confidence``, ``method`` "wilson" or "exact"), ``runs_needed`` (at the pilot
    rate; inf with k = 0), ``runs_needed_at_ci_low`` (pessimistic: the rate may be as low as the
    interval's lower end, which needs the most runs; inf if it is 0), ``runs_needed_at_ci_high``
    (optimistic, fewest), and ``more_runs`` (runs_needed - n, at least 0).
    """
    _check_rel(rel_half_width)
    rate, lo, hi = rate_interval(k, n, confidence, method)
    need = runs_for_precision(rate, rel_half_width, confidence) if rate < 1 else 0.0
    return {
        "pilot_events": int(k),
        "pilot_runs": int(n),
        "rate": rate,
        "ci_low": lo,
        "ci_high": hi,
        "runs_needed": need,
        "runs_needed_at_ci_low": runs_for_precision(lo, rel_half_width, confidence) if lo < 1 else 0.0,
        "runs_needed_at_ci_high": runs_for_precision(hi, rel_half_width, confidence) if hi < 1 else 0.0,
        "more_runs": max(need - n, 0.0),
        "rel_half_width": rel_half_width,
        "confidence": confidence,
    }
