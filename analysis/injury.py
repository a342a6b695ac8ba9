"""Injury risk of car occupants from the impact speed, and impact-speed distributions per group.

Risk model: Lubbe N., Wu Y., Jeppsson H. (2022), Safe speeds: fatality and injury risks of
pedestrians, cyclists, motorcyclists and car drivers impacting with passenger cars as a function
of speed and age, Traffic Safety Research 2:000006 -- the car-occupant curve as the project's
field notes give it:

    P(MAIS3+F) = 1 / (1 + exp(-(b0 + b1 v + b2 age))),  b0 = -7.654, b1 = 0.041, b2 = 0.021,

with v the closing (relative) speed at impact [km/h] and the occupant's age [years]. A run
without contact has risk 0 (no crash, no injury). The default age is 45 years (a mid-aged adult
driver; it is a parameter, and it shifts the log-odds by 0.021 per year). Why: a collision rate
counts a 5 km/h touch and a 60 km/h crash alike; the expected MAIS3+ risk weighs them by harm.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from analysis.rates import event_column, failed_mask
from analysis.tables import check_table, group_keys

#: Lubbe, Wu, Jeppsson 2022, car occupants, MAIS3+F: intercept, per km/h of closing speed, per year.
LUBBE_B0, LUBBE_B1, LUBBE_B2 = -7.654, 0.041, 0.021
#: Occupant age used unless given [years].
DEFAULT_AGE_YEARS = 45.0


def _check_age(age_years: float) -> None:
    if not (isinstance(age_years, (int, float)) and math.isfinite(age_years) and 0.0 <= age_years <= 120.0):
        raise ValueError(f"age_years = {age_years!r}: allowed a number in [0, 120] (years)")


def mais3_risk(closing_speed_kmh, age_years: float = DEFAULT_AGE_YEARS):
    """P(MAIS3+F) of a car occupant at closing speed ``closing_speed_kmh`` [km/h] (Lubbe et al.
    2022). NaN (no contact) gives 0. Works on scalars and arrays; negative speeds are refused."""
    _check_age(age_years)
    v = np.asarray(closing_speed_kmh, dtype=float)
    if np.any(v[~np.isnan(v)] < 0) or np.any(np.isinf(v)):
        raise ValueError("closing_speed_kmh: allowed finite numbers >= 0 (km/h), or NaN for no contact")
    p = 1.0 / (1.0 + np.exp(-(LUBBE_B0 + LUBBE_B1 * v + LUBBE_B2 * age_years)))
    p = np.where(np.isnan(v), 0.0, p)
    return float(p) if p.ndim == 0 else p


def run_risk(
    df: pd.DataFrame,
    age_years: float = DEFAULT_AGE_YEARS,
    speed: str = "impact_relative_speed_kmh",
    event: str = "collision",
) -> pd.Series:
    """MAIS3+ risk of each row: :func:`mais3_risk` of ``speed`` where ``event`` is True, 0 where
    not, NaN in failed rows (``status`` not ok / an ``error``). Index as ``df``."""
    check_table(df, "df")
    if speed not in df.columns:
        raise ValueError(f"speed = {speed!r}: no such column")
    hit = event_column(df, event).to_numpy()
    v = pd.to_numeric(df[speed], errors="coerce").to_numpy(dtype=float)
    if np.any(hit & np.isnan(v) & ~failed_mask(df).to_numpy()):
        raise ValueError(f"speed = {speed!r}: NaN in a row with {event} True; a contact needs its impact speed")
    risk = np.where(hit, mais3_risk(np.where(hit, v, np.nan), age_years), 0.0)
    risk = np.where(failed_mask(df).to_numpy(), np.nan, risk)
    return pd.Series(risk, index=df.index, name="mais3_risk")


def risk_by_group(
    df: pd.DataFrame,
    by=None,
    age_years: float = DEFAULT_AGE_YEARS,
    speed: str = "impact_relative_speed_kmh",
    event: str = "collision",
) -> pd.DataFrame:
    """Mean MAIS3+ risk per run, per group.

    Returns columns ``*by``, ``runs`` (ok rows), ``collisions``, ``mean_risk`` (expected MAIS3+
    injuries per run, occupant of age ``age_years``), ``risk_se`` (standard error of that mean,
    std/sqrt(runs)), ``mean_risk_given_collision``, ``age_years``.
    """
    keys = group_keys(df, by)
    risk = run_risk(df, age_years, speed, event)
    frame = pd.DataFrame({"risk": risk, "hit": event_column(df, event)})
    if keys:
        frame = pd.concat([df[keys], frame], axis=1)
    frame = frame[risk.notna()]
    groups = frame.groupby(keys, sort=False, observed=True) if keys else [((), frame)]
    rows = []
    for key, g in groups:
        key = key if isinstance(key, tuple) else (key,)
        n = len(g)
        hits = g.loc[g["hit"], "risk"]
        rows.append(
            {
                **dict(zip(keys, key)),
                "runs": n,
                "collisions": int(g["hit"].sum()),
                "mean_risk": float(g["risk"].mean()) if n else math.nan,
                "risk_se": float(g["risk"].std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
                "mean_risk_given_collision": float(hits.mean()) if len(hits) else math.nan,
                "age_years": float(age_years),
            }
        )
    return pd.DataFrame(
        rows, columns=[*keys, "runs", "collisions", "mean_risk", "risk_se", "mean_risk_given_collision", "age_years"]
    )


def impact_speed_summary(
    df: pd.DataFrame,
    by=None,
    speed: str = "impact_relative_speed_kmh",
    event: str = "collision",
    quantiles=(0.05, 0.25, 0.5, 0.75, 0.95),
) -> pd.DataFrame:
    """Distribution of the impact speed [km/h] over the collisions of each group.

    Returns columns ``*by``, ``collisions``, ``mean_kmh``, ``std_kmh``, ``max_kmh`` and one column
    ``q{100 q:g}_kmh`` per quantile (e.g. ``q50_kmh``; linear interpolation, numpy's default).
    Only ok rows with ``event`` True count; a group without collisions has NaN statistics.
    """
    check_table(df, "df")
    if speed not in df.columns:
        raise ValueError(f"speed = {speed!r}: no such column")
    qs = tuple(quantiles)
    if not qs or any(not (isinstance(q, (int, float)) and 0.0 <= q <= 1.0) for q in qs):
        raise ValueError(f"quantiles = {quantiles!r}: allowed numbers in [0, 1]")
    keys = group_keys(df, by)
    keep = event_column(df, event) & ~failed_mask(df)
    frame = pd.DataFrame({"v": pd.to_numeric(df[speed], errors="coerce"), "keep": keep})
    if keys:
        frame = pd.concat([df[keys], frame], axis=1)
    groups = frame.groupby(keys, sort=False, observed=True) if keys else [((), frame)]
    qcols = [f"q{100 * q:g}_kmh" for q in qs]
    rows = []
    for key, g in groups:
        key = key if isinstance(key, tuple) else (key,)
        v = g.loc[g["keep"], "v"].dropna().to_numpy()
        stats = {
            "collisions": int(v.size),
            "mean_kmh": float(v.mean()) if v.size else math.nan,
            "std_kmh": float(v.std(ddof=1)) if v.size > 1 else math.nan,
            "max_kmh": float(v.max()) if v.size else math.nan,
        }
        qv = np.quantile(v, qs) if v.size else [math.nan] * len(qs)
        rows.append({**dict(zip(keys, key)), **stats, **dict(zip(qcols, map(float, qv)))})
    return pd.DataFrame(rows, columns=[*keys, "collisions", "mean_kmh", "std_kmh", "max_kmh", *qcols])


def impact_speed_ecdf(
    df: pd.DataFrame, by=None, speed: str = "impact_relative_speed_kmh", event: str = "collision", grid_kmh=None
) -> pd.DataFrame:
    """Empirical CDF of the impact speed over ALL ok runs of a group, a run without contact at
    speed 0 (so ``ecdf`` at 0 km/h is the fraction of runs without contact -- plus contacts at 0).

    ``grid_kmh``: speeds [km/h] at which to evaluate (default 0..max in 1 km/h steps). Returns
    columns ``*by``, ``speed_kmh``, ``ecdf`` (fraction of runs with impact speed <= speed_kmh),
    ``exceed`` (1 - ecdf, the fraction of runs that hit faster), ``runs``.
    """
    check_table(df, "df")
    if speed not in df.columns:
        raise ValueError(f"speed = {speed!r}: no such column")
    keys = group_keys(df, by)
    ok = ~failed_mask(df)
    hit = event_column(df, event)
    v = pd.to_numeric(df[speed], errors="coerce").where(hit, 0.0)
    frame = pd.DataFrame({"v": v})
    if keys:
        frame = pd.concat([df[keys], frame], axis=1)
    frame = frame[ok.to_numpy()]
    if grid_kmh is None:
        top = float(np.nanmax(frame["v"])) if len(frame) else 0.0
        grid = np.arange(0.0, math.ceil(top) + 1.0, 1.0)
    else:
        grid = np.asarray(grid_kmh, dtype=float)
        if grid.ndim != 1 or grid.size == 0 or not np.all(np.isfinite(grid)):
            raise ValueError("grid_kmh: allowed a non-empty 1-d sequence of finite speeds (km/h)")
    groups = frame.groupby(keys, sort=False, observed=True) if keys else [((), frame)]
    parts = []
    for key, g in groups:
        key = key if isinstance(key, tuple) else (key,)
        s = np.sort(g["v"].dropna().to_numpy())
        F = np.searchsorted(s, grid, side="right") / s.size if s.size else np.full(grid.size, math.nan)
        part = pd.DataFrame({"speed_kmh": grid, "ecdf": F, "exceed": 1.0 - F, "runs": s.size})
        for k, val in zip(keys, key):
            part.insert(keys.index(k), k, val)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)
