"""Collision rates with binomial confidence intervals, over a table of outcome rows.

Pure pandas/scipy over the rows that :func:`analysis.outcomes.outcome_record` (or an
``aeb-cosim ncap`` table) produces. Intervals come from ``scipy.stats.binomtest``:
Wilson's score interval (default; good coverage at small n and for rates near 0) or the
exact Clopper-Pearson interval (conservative). A run with ``error`` set did not produce an
outcome and is counted apart, never as a non-collision.
"""

from __future__ import annotations

from collections.abc import Callable

import pandas as pd

from analysis.binomial import check_confidence, rate_interval  # rate_interval: also this module's API
from analysis.tables import check_table, group_keys, is_weighted


def collision_rates(
    outcomes: pd.DataFrame,
    by: str | list[str] | None = None,
    event: str = "collision",
    confidence: float = 0.95,
    method: str = "wilson",
) -> pd.DataFrame:
    """Rate of ``event`` (a boolean column, or a derived event such as ``any_collision``) per group,
    with its confidence interval.

    Columns of the result: ``runs`` (with an outcome), ``failed`` (rows with an ``error``, or a
    ``status`` other than "ok"), ``events``, ``rate``, ``ci_low``, ``ci_high``.

    Importance sampling: if the table has a ``weight`` column (f(x)/f*(x) per run, Zhao et al.
    2017) that is not 1.0 throughout, the rate and interval of each group come from
    :func:`analysis.importance.is_rate_interval` (events, weights, confidence) -> (rate, low, high)
    instead of the binomial interval, and ``method`` is not used.
    """
    check_table(outcomes)
    flags = event_column(outcomes, event)
    check_confidence(confidence)
    keys = group_keys(outcomes, by)
    # a batch without proposals has weight 1.0 on every row: then the plain binomial interval (and
    # ``method``) applies; with all weights 1 the importance interval would be Wilson's anyway
    weighted = is_weighted(outcomes)
    is_rate_interval: Callable[..., tuple[float, float, float]] | None = None
    if weighted:
        try:
            from analysis.importance import is_rate_interval
        except ImportError as exc:
            raise ImportError(
                "outcomes has a 'weight' column (importance sampling), but "
                "analysis.importance.is_rate_interval is not available; drop the column for "
                f"plain binomial rates ({exc})"
            ) from exc
    df = pd.DataFrame({"_event": flags.to_numpy(), "_failed": failed_mask(outcomes).to_numpy()}, index=outcomes.index)
    if weighted:
        df["_weight"] = pd.to_numeric(outcomes["weight"], errors="coerce")
    if keys:
        df = pd.concat([outcomes[keys], df], axis=1)
    groups = df.groupby(keys, sort=False, observed=True) if keys else [((), df)]
    rows = []
    for key, g in groups:
        ok = g[~g["_failed"]]
        n, k = len(ok), int(ok["_event"].sum())
        if not n:
            rate, lo, hi = (float("nan"),) * 3
        elif weighted:
            assert is_rate_interval is not None  # imported above whenever weighted (or raised)
            rate, lo, hi = (
                float(x) for x in is_rate_interval(ok["_event"].to_numpy(), ok["_weight"].to_numpy(), confidence)
            )
        else:
            rate, lo, hi = rate_interval(k, n, confidence, method)
        key = key if isinstance(key, tuple) else (key,)
        rows.append(
            {
                **dict(zip(keys, key)),
                "runs": n,
                "failed": int(g["_failed"].sum()),
                "events": k,
                "rate": rate,
                "ci_low": lo,
                "ci_high": hi,
            }
        )
    out = pd.DataFrame(rows)
    return out.set_index(keys) if keys else out


#: Derived events: name -> the boolean columns whose OR it is. ``any_collision``: the ego hit
#: its leader (front contact) or the vehicle behind ran into the ego (either contact).
DERIVED_EVENTS: dict[str, tuple[str, ...]] = {"any_collision": ("collision", "follower_collision")}


def failed_mask(df: pd.DataFrame) -> pd.Series:
    """True for rows that did not produce an outcome: ``status`` other than "ok" (batch tables) or
    a non-empty ``error`` (NCAP tables, outcome rows)."""
    bad = pd.Series(False, index=df.index)
    if "status" in df:
        bad |= df["status"].astype(str).ne("ok")
    if "error" in df:
        bad |= df["error"].notna() & df["error"].astype(str).ne("")
    return bad


def event_column(df: pd.DataFrame, event: str) -> pd.Series:
    """The boolean series of ``event``: a boolean column of ``df`` or a :data:`DERIVED_EVENTS` name.

    A missing value (a row without the outcome) counts as False only in a failed row, which the
    callers drop; in an ok row NaN is an error, since it would silently read as "no event".
    """
    if event in DERIVED_EVENTS and event not in df.columns:
        parts = DERIVED_EVENTS[event]
        missing = [p for p in parts if p not in df.columns]
        if missing:
            raise ValueError(f"event = {event!r} needs the columns {list(parts)}; missing {missing}")
        out = pd.Series(False, index=df.index)
        for p in parts:
            out |= df[p].fillna(False).astype(bool)
        return out
    if event not in df.columns:
        raise ValueError(
            f"event = {event!r}: no such column (nor a derived event: {', '.join(DERIVED_EVENTS)}); "
            f"columns are {', '.join(map(str, df.columns))}"
        )
    return df[event].fillna(False).astype(bool)


def event_rates(
    outcomes: pd.DataFrame,
    events=("collision", "follower_collision", "any_collision"),
    by: str | list[str] | None = None,
    confidence: float = 0.95,
    method: str = "wilson",
) -> pd.DataFrame:
    """Rates of several boolean events per group, as one tidy (long) table.

    What: for each group of ``by`` (e.g. ``"controller"``, or ``["controller", "road_friction"]``)
    and each event, the fraction of runs with an outcome in which the event happened, with a
    binomial interval (:func:`rate_interval`; Wilson by default). Failed rows (``status`` not
    "ok" or an ``error``) are counted in ``failed`` and never as "no event".

    ``events`` are boolean columns or derived events (:data:`DERIVED_EVENTS`: ``any_collision``
    = front contact or follower into the ego). Rows with importance-sampling weights (a
    ``weight`` column not 1.0 throughout) get the weighted estimate of :func:`collision_rates`.

    Returns a DataFrame with the columns ``*by``, ``event``, ``runs``, ``failed``, ``events``,
    ``rate``, ``ci_low``, ``ci_high`` (rates are fractions of runs, dimensionless), one row per
    (group, event), groups in order of appearance.
    """
    check_table(outcomes)
    check_confidence(confidence)
    if isinstance(events, str):
        events = (events,)
    events = tuple(events)
    if not events:
        raise ValueError("events is empty: give at least one event column")
    keys = group_keys(outcomes, by)
    if is_weighted(outcomes):
        # importance-sampled rows: each event's weighted estimate (collision_rates' weighted path)
        parts = [
            collision_rates(outcomes, by=keys or None, event=e, confidence=confidence).reset_index().assign(event=e)
            for e in events
        ]
        return pd.concat(parts, ignore_index=True)[
            [*keys, "event", "runs", "failed", "events", "rate", "ci_low", "ci_high"]
        ]
    bad = failed_mask(outcomes)
    flags = pd.DataFrame({e: event_column(outcomes, e) for e in events}, index=outcomes.index)
    frame = pd.concat([outcomes[keys], flags], axis=1) if keys else flags
    frame["_failed"] = bad.to_numpy()
    groups = frame.groupby(keys, sort=False, observed=True, dropna=False) if keys else [((), frame)]
    rows = []
    for key, g in groups:
        key = key if isinstance(key, tuple) else (key,)
        ok = g[~g["_failed"]]
        for e in events:
            n, k = len(ok), int(ok[e].sum())
            rate, lo, hi = rate_interval(k, n, confidence, method) if n else (float("nan"),) * 3
            rows.append(
                {
                    **dict(zip(keys, key)),
                    "event": e,
                    "runs": n,
                    "failed": int(g["_failed"].sum()),
                    "events": k,
                    "rate": rate,
                    "ci_low": lo,
                    "ci_high": hi,
                }
            )
    return pd.DataFrame(rows, columns=[*keys, "event", "runs", "failed", "events", "rate", "ci_low", "ci_high"])
