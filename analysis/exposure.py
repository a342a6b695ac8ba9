"""Event rates per unit of exposure: per million vehicle-kilometres and per million vehicle-hours.

A batch row's exposure is what its ego drove in the measured window: ``distance_m`` [m] and
``sim_time_s`` [s] (the ego enters after the traffic's warm-up, so its whole run is the window).
Rates pool the events and the exposure of all rows of a group, so windows of any length
combine: the rate of crashes per million km of 30 s windows and of 120 s windows estimate the
same number. Events are counted once per row (a run ends at contact), which makes the count a
Poisson variable in the exposure while events are rare per window.

Intervals:

- plain rows: the exact Poisson interval of Garwood (1936), [chi2(a/2; 2k) / 2,
  chi2(1 - a/2; 2k + 2) / 2] events, divided by the exposure;
- importance-sampled rows (a ``weight`` column that is not 1 throughout, the likelihood ratio
  of the nominal over the proposal): the rate is sum(w k) / sum(w x) over the rows (k events, x
  exposure; both sums are unbiased for their nominal expectations), and its interval is the gamma
  interval of Fay and Feuer (1997) for a weighted sum of Poisson counts, with the weights w /
  sum(w x). It reduces to Garwood's when every weight is 1, and is conservative; it takes the
  weighted exposure as known (its own variance is small against the events').
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from analysis.binomial import check_confidence
from analysis.rates import event_column, failed_mask
from analysis.tables import check_table, group_keys, is_weighted

#: Exposure units: name -> (the row's column, factor from the column's unit to the rate's unit).
EXPOSURES: dict[str, tuple[str, float]] = {"km": ("distance_m", 1e-3), "h": ("sim_time_s", 1.0 / 3600.0)}
#: A conflict with the leader (or, for the follower, with the ego): TTC below this [s] ...
CONFLICT_TTC_S = 1.5
#: ... or a deceleration to avoid the crash (DRAC) above this [m/s^2] (Archer 2005; Cooper & Ferguson 1976).
CONFLICT_DRAC_MPS2 = 3.35
#: Event columns made from a row's measures: name -> (TTC column, DRAC column).
CONFLICTS: dict[str, tuple[str, str]] = {
    "conflict": ("min_ttc_s", "max_drac_mps2"),
    "follower_conflict": ("follower_min_ttc_s", "follower_max_drac_mps2"),
}


def garwood_interval(events: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood 1936) interval of a Poisson mean from ``events`` observed: (low, high) events."""
    check_confidence(confidence)
    if events < 0:
        raise ValueError(f"events = {events}: expected a count >= 0")
    a = 1.0 - confidence
    low = 0.0 if events == 0 else float(stats.chi2.ppf(a / 2.0, 2 * events)) / 2.0
    high = float(stats.chi2.ppf(1.0 - a / 2.0, 2 * events + 2)) / 2.0
    return low, high


def weighted_poisson_interval(counts, weights, confidence: float = 0.95) -> tuple[float, float, float]:
    """Fay and Feuer's (1997) gamma interval of sum(w k) for Poisson counts ``k`` with known ``weights``
    w >= 0: (estimate, low, high). With every weight 1 it is Garwood's interval of sum(k)."""
    check_confidence(confidence)
    k = np.asarray(counts, dtype=float)
    w = np.asarray(weights, dtype=float)
    if k.shape != w.shape:
        raise ValueError(f"counts {k.shape} and weights {w.shape} differ in shape")
    if not (np.isfinite(w).all() and (w >= 0).all()):
        raise ValueError("weights: expected finite numbers >= 0")
    a = 1.0 - confidence
    y = float(np.sum(w * k))
    v = float(np.sum(w * w * k))
    wm = float(w.max()) if w.size else 0.0
    low = 0.0 if y == 0.0 else v / (2.0 * y) * float(stats.chi2.ppf(a / 2.0, 2.0 * y * y / v))
    if wm == 0.0:
        return y, low, 0.0
    high = (v + wm * wm) / (2.0 * (y + wm)) * float(stats.chi2.ppf(1.0 - a / 2.0, 2.0 * (y + wm) ** 2 / (v + wm * wm)))
    return y, low, high


def event_counts(df: pd.DataFrame, event: str) -> pd.Series:
    """Events per row of ``event``: a count column (integers >= 0, such as ``n_activations``, the AEB's
    interventions), or 0/1 of a boolean event of :func:`analysis.rates.event_column` or of a
    :data:`CONFLICTS` name (TTC below :data:`CONFLICT_TTC_S` or DRAC above :data:`CONFLICT_DRAC_MPS2`)."""
    if event in df.columns and pd.api.types.is_integer_dtype(df[event]) and not pd.api.types.is_bool_dtype(df[event]):
        counts = df[event].astype(float)
        if (counts < 0).any():
            raise ValueError(f"event = {event!r}: a count column, but it has negative values")
        return counts
    if event in CONFLICTS and event not in df.columns:
        ttc, drac = CONFLICTS[event]
        missing = [c for c in (ttc, drac) if c not in df.columns]
        if missing:
            raise ValueError(f"event = {event!r} needs the columns {[ttc, drac]}; missing {missing}")
        t = pd.to_numeric(df[ttc], errors="coerce")
        d = pd.to_numeric(df[drac], errors="coerce")
        return ((t < CONFLICT_TTC_S) | (d > CONFLICT_DRAC_MPS2)).astype(float)
    return event_column(df, event).astype(float)


def exposure_rates(
    outcomes: pd.DataFrame,
    events=("collision", "follower_collision", "conflict"),
    by: str | list[str] | None = "controller",
    per: str = "km",
    confidence: float = 0.95,
    scale: float = 1e6,
) -> pd.DataFrame:
    """Rates of ``events`` per ``scale`` units of exposure (``per``: "km" or "h"), per group of ``by``.

    One row per group and event (a long table): the group's keys, ``event``, ``runs`` (rows with an
    outcome), ``failed``, ``events``, ``exposure`` (vehicle-km or vehicle-hours), ``rate`` (events per
    ``scale`` of them: per million vehicle-km by default), ``ci_low``, ``ci_high`` (Garwood's exact
    interval, or Fay and Feuer's where the rows are importance-sampled: see the module docstring).
    Events (:func:`event_counts`): boolean columns (``collision``: the ego struck its leader;
    ``cut_in_collision``: within 5 s of a cut-in;
    ``follower_collision``: the vehicle behind struck the ego), ``any_collision``, ``conflict`` and
    ``follower_conflict`` (at most one per row), or counts (``n_activations``).
    """
    check_table(outcomes)
    check_confidence(confidence)
    if per not in EXPOSURES:
        raise ValueError(f"per = {per!r}: expected one of {', '.join(EXPOSURES)}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale = {scale!r}: expected a number > 0")
    column, factor = EXPOSURES[per]
    if column not in outcomes.columns:
        raise ValueError(
            f"per = {per!r} needs the exposure column {column!r}, which this table has not "
            "(results of a version before exposure was recorded: run the batch again)"
        )
    if isinstance(events, str):
        events = (events,)
    keys = group_keys(outcomes, by)
    failed = failed_mask(outcomes)
    exposure = pd.to_numeric(outcomes[column], errors="coerce") * factor
    bad = ~failed & ~(np.isfinite(exposure) & (exposure >= 0))
    if bad.any():
        raise ValueError(f"{column}: {int(bad.sum())} row(s) with an outcome have no finite exposure >= 0")
    weighted = is_weighted(outcomes)
    weight = pd.to_numeric(outcomes["weight"], errors="coerce") if weighted else pd.Series(1.0, index=outcomes.index)
    counts = {e: event_counts(outcomes, e) for e in events}
    df = pd.DataFrame({"_failed": failed, "_x": exposure, "_w": weight}, index=outcomes.index)
    for e, c in counts.items():
        df[f"_e_{e}"] = c.fillna(0.0)
    if keys:
        df = pd.concat([outcomes[keys], df], axis=1)
    groups = df.groupby(keys, sort=False, observed=True) if keys else [((), df)]
    rows = []
    for key, g in groups:
        ok = g[~g["_failed"]]
        key = key if isinstance(key, tuple) else (key,)
        x = ok["_x"].to_numpy(dtype=float)
        w = ok["_w"].to_numpy(dtype=float)
        for e in events:
            k = ok[f"_e_{e}"].to_numpy(dtype=float)
            if weighted:
                wx = float(np.sum(w * x))
                if wx > 0:
                    est, lo, hi = weighted_poisson_interval(k, w / wx, confidence)
                else:
                    est, lo, hi = (math.nan,) * 3
                exposure_total = wx
            else:
                exposure_total = float(x.sum())
                if exposure_total > 0:
                    lo, hi = garwood_interval(int(round(k.sum())), confidence)
                    est, lo, hi = k.sum() / exposure_total, lo / exposure_total, hi / exposure_total
                else:
                    est, lo, hi = (math.nan,) * 3
            rows.append(
                {
                    **dict(zip(keys, key)),
                    "event": e,
                    "runs": len(ok),
                    "failed": int(g["_failed"].sum()),
                    "events": int(round(k.sum())),
                    "exposure": exposure_total,
                    "rate": est * scale,
                    "ci_low": lo * scale,
                    "ci_high": hi * scale,
                }
            )
    return pd.DataFrame(rows)


def rate_ratio_interval(
    events: int, exposure: float, ref_events: int, ref_exposure: float, confidence: float = 0.95
) -> tuple[float, float, float]:
    """The ratio of two Poisson rates, (k / x) / (k_ref / x_ref), with its exact conditional interval:
    given n = k + k_ref events, k is binomial with p = R x / (R x + x_ref), and the Clopper-Pearson
    interval of p maps to R (Ederer and Mantel's method). Returns (ratio, low, high); a ratio with
    no reference events is inf with an upper bound of inf, one with no events at all NaN."""
    check_confidence(confidence)
    if min(events, ref_events) < 0 or not (exposure > 0 and ref_exposure > 0):
        raise ValueError("rate_ratio_interval: expected event counts >= 0 and exposures > 0")
    n = events + ref_events
    if n == 0:
        return math.nan, 0.0, math.inf
    ci = stats.binomtest(int(events), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    scale = ref_exposure / exposure

    def odds(p: float) -> float:
        return math.inf if p >= 1.0 else p / (1.0 - p) * scale

    ratio = math.inf if ref_events == 0 else (events / exposure) / (ref_events / ref_exposure)
    return ratio, odds(ci.low), odds(ci.high)


def rate_ratios(
    outcomes: pd.DataFrame,
    reference: str = "none",
    events=("collision", "follower_collision"),
    per: str = "km",
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Each controller's rate of each event over the ``reference`` controller's, per unit of exposure,
    with the exact conditional interval of :func:`rate_ratio_interval`.

    One row per controller (other than the reference) and event: ``controller``, ``event``,
    ``events``, ``ref_events``, ``ratio``, ``ci_low``, ``ci_high``. The interval treats the two
    counts as independent; on the same samples (a batch's common random numbers) the controllers'
    events are positively correlated, which makes it conservative. Importance-sampled rows are
    refused (their ratio needs the weighted counts' joint distribution).
    """
    if "controller" not in outcomes.columns:
        raise ValueError("rate_ratios: the table has no 'controller' column")
    if is_weighted(outcomes):
        raise ValueError("rate_ratios: importance-sampled rows (weight != 1) are not supported; use exposure_rates")
    rates = exposure_rates(outcomes, events=events, by="controller", per=per, confidence=confidence)
    if reference not in set(rates["controller"]):
        raise ValueError(
            f"reference = {reference!r}: no such controller in the table "
            f"(controllers: {', '.join(map(str, rates['controller'].unique()))})"
        )
    ref = rates[rates["controller"] == reference].set_index("event")
    rows = []
    for _, r in rates[rates["controller"] != reference].iterrows():
        b = ref.loc[r["event"]]
        ratio, lo, hi = rate_ratio_interval(
            int(r["events"]), float(r["exposure"]), int(b["events"]), float(b["exposure"]), confidence
        )
        rows.append(
            {
                "controller": r["controller"],
                "event": r["event"],
                "events": int(r["events"]),
                "ref_events": int(b["events"]),
                "ratio": ratio,
                "ci_low": lo,
                "ci_high": hi,
            }
        )
    return pd.DataFrame(rows)
