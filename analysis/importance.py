"""Event rates from importance-sampled runs: the weighted estimate, its interval, and the runs it needs.

A batch whose fields carry proposals (:mod:`cosim.batch.config`) draws sample ``i`` from
the proposal q and records its weight ``w_i = f(x_i) / q(x_i)`` (f the nominal density,
product over the fields). The rate of an event (a collision) under f is then estimated
without bias by the plain importance-sampling mean

    p_hat = (1/n) sum_i I_i w_i,          E_q[I w] = E_f[I] = p,

(not the self-normalised sum(I w) / sum(w), which is biased for finite n), with variance
Var(I w) / n, estimated by the sample variance s^2 of ``y_i = I_i w_i`` over n
(Owen, *Monte Carlo theory, methods and examples*, 2013, ch. 9.1-9.2; the estimator of
accelerated evaluation, Zhao et al. 2017, and of NADE / D2RL, Feng et al. 2021, 2023).
Without proposals all w_i = 1 and everything below reduces to plain Monte Carlo.

The interval (:func:`is_rate_interval`)
---------------------------------------
``method="wilson"`` (default): Wilson's score interval at the estimate with the
*effective number of runs* ``n_eff = p_hat (1 - p_hat) / (v / n)`` (v: the variance of ``I w``
with divisor n, so that all weights 1 give n_eff = n and the binomial Wilson interval): the number of plain
Monte Carlo runs whose binomial variance equals the weighted estimate's. This is Korn and
Graubard's device for proportions from weighted survey data (Korn, E. L. & Graubard,
B. I., "Confidence intervals for proportions with small expected number of positive counts
estimated from survey data", Survey Methodology 24(2):193-201, 1998; Dean and Pagano,
"Evaluating confidence interval methods for binomial proportions in clustered surveys",
J. Survey Statistics and Methodology 3(4):484-503, 2015, compare such effective-size
intervals), chosen here on its measured coverage (tests/importance_test.py: 0.95 at 95 %
with 200 runs of a good proposal, 0.90 with 20 runs, where the normal interval gives 0.945
and 0.887). Why not the plain normal (CLT) interval ``p_hat +- z s / sqrt(n)``: with a
handful of events the distribution of ``p_hat`` is skewed to the right (a few large
``I w``), the symmetric interval then covers too seldom and can reach below 0, and with
no event at all it is the point {0}; Wilson's interval is asymmetric, stays in [0, 1]
and equals the CLT interval when ``n_eff p_hat`` is large. With no event (s = 0)
n_eff = n (Korn and Graubard's choice: the design effect is set to 1): the plain
Monte Carlo upper bound, conservative for a proposal that makes the event more
frequent. ``method="normal"`` gives the CLT interval (clipped at 0) for comparison. Both
rest on the sample variance, so both cover too seldom while the rare large weights of a
heavy-tailed weight distribution have not been drawn yet.

Kish's effective sample size ``(sum w)^2 / sum w^2`` (:func:`effective_sample_size`)
measures how uneven the weights are (n when all are equal); it is the usual diagnostic of a
proposal (Owen 2013, 9.3), not the size the interval uses: for a rate the variance that
matters is that of ``I w``, over the events.

Runs needed
-----------
For a relative half-width l at confidence c (z = the two-sided normal quantile, 1.645 at
90 %): plain Monte Carlo needs ``z^2 (1 - p) / (p l^2)`` runs (:func:`plain_mc_runs_needed`),
the importance sampler ``z^2 s^2 / (p^2 l^2)`` with s^2 the variance of ``I w`` per run
from a pilot (:func:`runs_needed` gives both). NADE and D2RL stop at l = 0.3, c = 90 %.

Pure functions over arrays (or pandas Series); nothing here runs a simulation.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2, norm

from analysis.run_planning import plain_mc_runs

__all__ = [
    "INTERVAL_METHODS",
    "effective_runs",
    "effective_sample_size",
    "is_rate_interval",
    "plain_mc_runs_needed",
    "relative_half_width",
    "runs_needed",
    "weighted_rate",
    "weighted_rate_ratio",
]

INTERVAL_METHODS = ("wilson", "normal")


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence!r}: allowed 0 < confidence < 1")
    return float(norm.ppf(0.5 + confidence / 2.0))


def _arrays(events, weights) -> tuple[np.ndarray, np.ndarray]:
    """``events`` as 0/1 floats and ``weights`` as floats, checked (ValueError naming the argument)."""
    e = np.asarray(events)
    w = np.asarray(weights, dtype=float)
    if e.ndim != 1 or w.ndim != 1:
        raise ValueError(f"events, weights: expected 1-d arrays, got shapes {e.shape} and {w.shape}")
    if len(e) != len(w):
        raise ValueError(f"events ({len(e)}) and weights ({len(w)}): expected the same length")
    if len(e) < 1:
        raise ValueError("events: expected at least one run")
    if e.dtype != bool:
        ef = e.astype(float)
        if not np.all((ef == 0.0) | (ef == 1.0)):
            raise ValueError("events: expected booleans (or 0 / 1)")
        e = ef.astype(bool)
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        bad = w[~(np.isfinite(w) & (w >= 0))][0]
        raise ValueError(f"weights: {bad!r} is not a weight; expected finite numbers >= 0")
    return e.astype(float), w


def _moments(events, weights) -> tuple[int, float, float]:
    """(n, mean of I w, sample variance of I w per run; 0 for n = 1)."""
    e, w = _arrays(events, weights)
    y = e * w
    n = len(y)
    return n, float(y.mean()), float(y.var(ddof=1)) if n > 1 else 0.0


def effective_sample_size(weights) -> float:
    """Kish's effective sample size ``(sum w)^2 / sum w^2`` (n for equal weights; 0 if all are 0)."""
    _, w = _arrays(np.zeros(len(np.atleast_1d(weights))), weights)
    s2 = float(np.sum(w * w))
    return float(np.sum(w)) ** 2 / s2 if s2 > 0 else 0.0


def effective_runs(events, weights) -> float:
    """Plain Monte Carlo runs with the same variance as the weighted estimate:
    ``p_hat (1 - p_hat) / (v / n)`` with v the variance of I w with divisor n (Korn & Graubard
    1998; exactly n for all weights 1); n when v = 0 (no event)."""
    n, p, s2 = _moments(events, weights)
    v = s2 * (n - 1) / n  # the variance with divisor n: for all weights 1 it is p (1 - p), and n_eff = n
    if v <= 0.0 or not 0.0 < p < 1.0:
        return float(n)
    return p * (1.0 - p) / (v / n)


def is_rate_interval(events, weights, confidence: float = 0.95, method: str = "wilson") -> tuple[float, float, float]:
    """(estimate, low, high) of an event's rate under the nominal distribution from weighted runs.

    Parameters
    ----------
    events : array of bool
        Whether each run had the event (a collision).
    weights : array of float
        Each run's importance weight f(x) / q(x) (>= 0; all 1.0 for plain Monte Carlo).
    confidence : float
        Two-sided confidence level, in (0, 1).
    method : str
        "wilson" (default: Wilson's interval with the variance-matched effective number of runs,
        module docstring) or "normal" (``p_hat +- z s / sqrt(n)``, clipped at 0).

    Returns
    -------
    (estimate, low, high)
        ``estimate = mean(I w)``, unbiased (not self-normalised). For all weights 1 the
        Wilson form is the binomial Wilson interval of k events in n runs.

    Raises
    ------
    ValueError
        Naming the argument: lengths differ, no run, a weight negative or not finite, an
        event not boolean, a confidence outside (0, 1), an unknown method.
    """
    if method not in INTERVAL_METHODS:
        raise ValueError(f"method = {method!r}: allowed {', '.join(map(repr, INTERVAL_METHODS))}")
    z = _z(confidence)
    n, p, s2 = _moments(events, weights)
    if method == "normal" or p >= 1.0:
        half = z * math.sqrt(s2 / n)
        return p, max(0.0, p - half), p + half
    m = effective_runs(events, weights)
    z2 = z * z
    centre = (p + z2 / (2.0 * m)) / (1.0 + z2 / m)
    half = z / (1.0 + z2 / m) * math.sqrt(p * (1.0 - p) / m + z2 / (4.0 * m * m))
    # with no event the lower end is exactly 0 (centre = half: their difference is rounding)
    return p, 0.0 if p == 0.0 else max(0.0, centre - half), min(1.0, centre + half)


def relative_half_width(events, weights, confidence: float = 0.95, method: str = "wilson") -> float:
    """Half the interval's width over the estimate, ``(high - low) / (2 p_hat)`` (inf with no event)."""
    p, lo, hi = is_rate_interval(events, weights, confidence, method)
    return (hi - lo) / (2.0 * p) if p > 0 else math.inf


def plain_mc_runs_needed(p: float, rel_half_width: float = 0.3, confidence: float = 0.90) -> float:
    """Plain Monte Carlo runs for a relative half-width ``rel_half_width`` at rate ``p``:
    ``z^2 (1 - p) / (p l^2)`` (the normal approximation of the binomial)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p = {p!r}: allowed 0 < p < 1")
    if not rel_half_width > 0:
        raise ValueError(f"rel_half_width = {rel_half_width!r}: allowed > 0")
    _z(confidence)  # checks it
    return plain_mc_runs(p, rel_half_width, confidence)


def runs_needed(events, weights, rel_half_width: float = 0.3, confidence: float = 0.90) -> dict:
    """From a pilot: the runs the importance sampler needs for a relative half-width, beside plain MC's.

    Returns a dict: ``estimate`` (p_hat of the pilot), ``variance_per_run`` (s^2 of I w),
    ``runs_is`` = z^2 s^2 / (p_hat^2 l^2), ``runs_plain_mc`` = z^2 (1 - p_hat) / (p_hat l^2),
    ``speedup`` = their ratio (the variance reduction per run), ``pilot_runs``, ``pilot_events``.
    ValueError if the pilot has no event (nothing to extrapolate from).
    """
    if not rel_half_width > 0:
        raise ValueError(f"rel_half_width = {rel_half_width!r}: allowed > 0")
    z = _z(confidence)
    e, _ = _arrays(events, weights)
    n, p, s2 = _moments(events, weights)
    if p <= 0.0:
        raise ValueError(f"events: no event in the {n} pilot runs; a pilot needs events to estimate the variance")
    runs_is = z * z * s2 / (p * p * rel_half_width**2)
    runs_mc = plain_mc_runs_needed(min(p, 1.0 - 1e-12), rel_half_width, confidence)
    return {
        "estimate": p,
        "variance_per_run": s2,
        "runs_is": runs_is,
        "runs_plain_mc": runs_mc,
        "speedup": runs_mc / runs_is if runs_is > 0 else math.inf,
        "pilot_runs": n,
        "pilot_events": int(e.sum()),
    }


def weighted_rate(events, exposure, weights, confidence: float = 0.90) -> dict:
    """A rate per unit of exposure from importance-sampled rows, with the stopping rule's half-width.

    R = sum(w k) / sum(w x) over the rows (k events, x exposure, w the likelihood ratio f/q): the
    ratio of two unbiased sums, consistent for the nominal rate E_f[k] / E_f[x]. Its standard
    error is the delta method's (the ratio estimator of survey sampling, Cochran, *Sampling
    techniques*, 3rd ed., 1977, 6.3): SE^2 = sum((w (k - R x))^2) / (sum(w x))^2. Returns a dict:
    ``rate``, ``se``, ``low``, ``high`` (R -+ z SE, the low end clipped at 0; with no event at all
    the high end is Fay and Feuer's, max(w) chi2(c'; 2) / (2 sum(w x)), c' = (1 + c) / 2), ``rel_half_width``
    (z SE / R, inf with no event: what NADE and D2RL stop on, 0.3 at 90 %), ``runs``, ``events``
    (rows with k > 0) and ``exposure`` (sum of x, unweighted). With every weight 1 it is the
    plain rate with its normal interval.
    """
    z = _z(confidence)
    k = np.asarray(events, dtype=float)
    x = np.asarray(exposure, dtype=float)
    w = np.asarray(weights, dtype=float)
    if not (k.shape == x.shape == w.shape):
        raise ValueError(f"events {k.shape}, exposure {x.shape} and weights {w.shape} differ in shape")
    if not (np.isfinite(w).all() and (w >= 0).all() and np.isfinite(x).all() and (x >= 0).all()):
        raise ValueError("weighted_rate: expected finite weights and exposures >= 0")
    wx = float(np.sum(w * x))
    if wx <= 0.0:
        raise ValueError("weighted_rate: no exposure")
    rate = float(np.sum(w * k)) / wx
    se = math.sqrt(float(np.sum((w * (k - rate * x)) ** 2))) / wx
    high = rate + z * se
    if rate == 0.0:  # no event: the normal interval is the point 0; Fay and Feuer's bound is not
        # (analysis.exposure.weighted_poisson_interval at zero events: the largest weight's gamma bound)
        high = float(w.max()) / wx * float(chi2.ppf(0.5 + confidence / 2.0, 2)) / 2.0
    return {
        "rate": rate,
        "se": se,
        "low": max(rate - z * se, 0.0),
        "high": high,
        "rel_half_width": z * se / rate if rate > 0 else math.inf,
        "runs": int(k.size),
        "events": int(np.count_nonzero(k)),
        "exposure": float(x.sum()),
    }


def weighted_rate_ratio(a: dict, b: dict, confidence: float = 0.95) -> dict:
    """The ratio of two weighted rates measured on the same samples (paired): R_a / R_b.

    ``a`` and ``b``: dicts of equal-length arrays ``events``, ``exposure`` and ``weights``, row i of
    both the same sample (two controllers of one batch; each row its own weight, since their runs
    part). The log ratio's standard error is the delta method's over the samples, so the pairing
    (the covariance of the two rates) is in it: with u_i = w_ai (k_ai - R_a x_ai) / (R_a sum(w_a x_a))
    - w_bi (k_bi - R_b x_bi) / (R_b sum(w_b x_b)), SE^2 = sum(u_i^2). Returns ``ratio``, ``low``,
    ``high`` (exp(log ratio -+ z SE)); NaN where either rate has no event.
    """
    z = _z(confidence)
    parts = []
    for d in (a, b):
        k, x, w = (np.asarray(d[key], dtype=float) for key in ("events", "exposure", "weights"))
        wx = float(np.sum(w * x))
        r = float(np.sum(w * k)) / wx if wx > 0 else math.nan
        parts.append((k, x, w, wx, r))
    (ka, xa, wa, sa, ra), (kb, xb, wb, sb, rb) = parts
    if ka.shape != kb.shape:
        raise ValueError(f"weighted_rate_ratio: {ka.shape} and {kb.shape} rows: the same samples are needed")
    if not (ra > 0 and rb > 0):
        return {"ratio": math.nan if not rb > 0 else 0.0, "low": math.nan, "high": math.nan}
    u = wa * (ka - ra * xa) / (ra * sa) - wb * (kb - rb * xb) / (rb * sb)
    se = math.sqrt(float(np.sum(u * u)))
    ratio = ra / rb
    return {"ratio": ratio, "low": ratio * math.exp(-z * se), "high": ratio * math.exp(z * se), "se_log": se}
