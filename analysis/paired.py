"""Paired comparison of two controllers run on the same samples.

A batch runs every sample (the same sampled scenario, ``sample_id``) with each controller,
so the outcomes of two controllers are paired: comparing their rates as if they were
independent throws away the pairing and gives intervals that are too wide (the shared
"hard" samples cancel). Here:

* the 2x2 table of a boolean event over the samples where both runs are ok:
  ``both`` (both controllers had the event), ``only_a``, ``only_b``, ``neither``;
* the exact McNemar test of "same event rate" (a two-sided binomial test on the discordant
  pairs, :func:`statsmodels.stats.contingency_tables.mcnemar` with ``exact=True``);
* the paired risk difference p_A - p_B = (only_a - only_b) / n with Newcombe's hybrid score
  interval for paired data, "method 10" of Newcombe R.G. (1998), Improving confidence intervals
  for the difference between binomial proportions based on paired data, Statistics in Medicine
  17:2635-2650. Neither scipy nor statsmodels has a paired-difference interval, so it is written
  here from the paper (Wilson intervals of both margins combined with the phi correlation of the
  table, phi's numerator corrected as in the paper) and tested against the paper's worked example.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
from statsmodels.stats.contingency_tables import mcnemar

from analysis.binomial import check_confidence, rate_interval
from analysis.rates import event_column, failed_mask
from analysis.tables import check_table, group_keys

TABLE_COLUMNS = ("n", "both", "only_a", "only_b", "neither")


def newcombe_paired_interval(
    both: int, only_a: int, only_b: int, neither: int, confidence: float = 0.95
) -> tuple[float, float, float]:
    """(p_A - p_B, low, high): Newcombe's (1998) method 10 interval for a paired risk difference.

    ``both`` .. ``neither`` are the counts of the paired 2x2 table (Newcombe's a, b, c, d).
    p_A = (a + b) / n, p_B = (a + c) / n. With (l_i, u_i) the Wilson intervals of p_A and p_B and
    phi the table's correlation coefficient (its numerator ad - bc replaced by ad - bc - n/2 when
    that is > 0, by 0 when 0 <= ad - bc <= n/2, kept when negative; phi = 0 if a margin is 0):
    low  = D - sqrt((p_A - l_A)^2 - 2 phi (p_A - l_A)(u_B - p_B) + (u_B - p_B)^2),
    high = D + sqrt((p_B - l_B)^2 - 2 phi (p_B - l_B)(u_A - p_A) + (u_A - p_A)^2).
    """
    counts = {"both": both, "only_a": only_a, "only_b": only_b, "neither": neither}
    for name, v in counts.items():
        if not (isinstance(v, (int, np.integer)) and v >= 0):
            raise ValueError(f"{name} = {v!r}: allowed a whole number >= 0")
    check_confidence(confidence)
    a, b, c, d = both, only_a, only_b, neither
    n = a + b + c + d
    if n < 1:
        raise ValueError("both + only_a + only_b + neither = 0: allowed at least one pair")
    p1, l1, u1 = rate_interval(a + b, n, confidence, "wilson")
    p2, l2, u2 = rate_interval(a + c, n, confidence, "wilson")
    diff = (b - c) / n
    margins = float(a + b) * (c + d) * (a + c) * (b + d)
    phi = 0.0
    if margins > 0:
        num = float(a * d - b * c)
        num = num - n / 2 if num > n / 2 else (num if num < 0 else 0.0)
        phi = num / math.sqrt(margins)
    low = diff - math.sqrt(max((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2, 0.0))
    high = diff + math.sqrt(max((p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2, 0.0))
    return diff, max(low, -1.0), min(high, 1.0)


def paired_table(
    df: pd.DataFrame,
    a: str,
    b: str,
    event: str = "collision",
    controller: str = "controller",
    sample: str = "sample_id",
) -> dict:
    """The paired 2x2 counts of ``event`` for controllers ``a`` and ``b`` (dict with ``n``, ``both``,
    ``only_a``, ``only_b``, ``neither``): the rows of ``a`` and ``b`` joined on ``sample``, keeping
    the samples where both runs are ok (``status`` "ok" and no ``error``)."""
    check_table(df, "df")
    for name, col in (("controller", controller), ("sample", sample)):
        if col not in df.columns:
            raise ValueError(f"{name} = {col!r}: no such column; columns are {', '.join(map(str, df.columns))}")
    known = set(df[controller].astype(str))
    for name, c in (("a", a), ("b", b)):
        if c not in known:
            raise ValueError(f"{name} = {c!r}: no such controller; the table has {sorted(known)}")
    if a == b:
        raise ValueError(f"a = b = {a!r}: compare two different controllers")
    flags = event_column(df, event)
    ok = ~failed_mask(df)
    frame = pd.DataFrame(
        {
            "sample": df[sample].to_numpy(),
            "ctl": df[controller].astype(str).to_numpy(),
            "e": flags.to_numpy(),
            "ok": ok.to_numpy(),
        }
    )
    side = {}
    for name, c in (("a", a), ("b", b)):
        part = frame[frame["ctl"] == c]
        if part["sample"].duplicated().any():
            dup = part.loc[part["sample"].duplicated(), "sample"].iloc[0]
            raise ValueError(f"sample = {sample!r}: controller {c!r} has more than one row for sample {dup!r}")
        side[name] = part.set_index("sample")[["e", "ok"]].add_suffix(f"_{name}")
    j = side["a"].join(side["b"], how="inner")
    j = j[j["ok_a"] & j["ok_b"]]
    ea, eb = j["e_a"].to_numpy(bool), j["e_b"].to_numpy(bool)
    return {
        "n": int(len(j)),
        "both": int(np.sum(ea & eb)),
        "only_a": int(np.sum(ea & ~eb)),
        "only_b": int(np.sum(~ea & eb)),
        "neither": int(np.sum(~ea & ~eb)),
    }


def paired_comparison(
    df: pd.DataFrame,
    a: str,
    b: str,
    event: str = "collision",
    confidence: float = 0.95,
    controller: str = "controller",
    sample: str = "sample_id",
) -> dict:
    """Paired comparison of controllers ``a`` and ``b`` on ``event`` over the samples both ran ok.

    Returns a dict: ``a``, ``b``, ``event``, the 2x2 counts (``n``, ``both``, ``only_a``, ``only_b``,
    ``neither``), ``rate_a`` and ``rate_b`` (fractions of the n pairs), ``risk_difference``
    (rate_a - rate_b) with ``rd_low`` / ``rd_high`` (Newcombe 1998 method 10), and
    ``mcnemar_p`` (exact two-sided McNemar p-value; 1.0 with no discordant pair). NaN everywhere
    but the counts when there is no common ok sample.
    """
    check_confidence(confidence)
    t = paired_table(df, a, b, event, controller, sample)
    out = {"a": a, "b": b, "event": event, **t}
    nan = float("nan")
    if t["n"] == 0:
        return {
            **out,
            "rate_a": nan,
            "rate_b": nan,
            "risk_difference": nan,
            "rd_low": nan,
            "rd_high": nan,
            "mcnemar_p": nan,
        }
    table = np.array([[t["both"], t["only_a"]], [t["only_b"], t["neither"]]])
    p = float(mcnemar(table, exact=True).pvalue)
    rd, lo, hi = newcombe_paired_interval(t["both"], t["only_a"], t["only_b"], t["neither"], confidence)
    return {
        **out,
        "rate_a": (t["both"] + t["only_a"]) / t["n"],
        "rate_b": (t["both"] + t["only_b"]) / t["n"],
        "risk_difference": rd,
        "rd_low": lo,
        "rd_high": hi,
        "mcnemar_p": p,
    }


PAIRWISE_COLUMNS = (
    "a",
    "b",
    "event",
    *TABLE_COLUMNS,
    "rate_a",
    "rate_b",
    "risk_difference",
    "rd_low",
    "rd_high",
    "mcnemar_p",
    "mcnemar_p_holm",
)


def pairwise_table(
    df: pd.DataFrame,
    event: str = "collision",
    by: str | list[str] | None = None,
    confidence: float = 0.95,
    controller: str = "controller",
    sample: str = "sample_id",
) -> pd.DataFrame:
    """:func:`paired_comparison` for every pair of controllers (in order of appearance), optionally
    per condition group ``by`` (columns that are the same for both runs of a sample, e.g. a binned
    ``road_friction``).

    Returns a DataFrame with the columns ``*by``, ``a``, ``b``, ``event``, ``n``, ``both``,
    ``only_a``, ``only_b``, ``neither``, ``rate_a``, ``rate_b``, ``risk_difference``, ``rd_low``,
    ``rd_high``, ``mcnemar_p`` and ``mcnemar_p_holm``: the McNemar p-values adjusted for
    multiple comparisons by Holm's step-down method
    (:func:`statsmodels.stats.multitest.multipletests`, ``method="holm"``), the family being
    every test in the table (all pairs in all groups; NaN p-values, pairs with no sample both
    ran, are left out of it). Holm controls the family-wise error rate at any dependence
    between the tests, which pairs sharing a controller have. A single test keeps its p-value;
    the risk-difference intervals are per pair, not simultaneous.
    """
    check_table(df, "df")
    check_confidence(confidence)
    if controller not in df.columns:
        raise ValueError(f"controller = {controller!r}: no such column")
    event_column(df, event)  # validate before grouping
    keys = group_keys(df, by)
    controllers = list(dict.fromkeys(df[controller].astype(str)))
    if len(controllers) < 2:
        raise ValueError(f"controller = {controller!r}: the table has only {controllers}; need two or more")
    groups = df.groupby(keys, sort=False, observed=True) if keys else [((), df)]
    rows = []
    for key, g in groups:
        key = key if isinstance(key, tuple) else (key,)
        present = set(g[controller].astype(str))
        for ca, cb in itertools.combinations(controllers, 2):
            if ca in present and cb in present:
                rows.append(
                    {**dict(zip(keys, key)), **paired_comparison(g, ca, cb, event, confidence, controller, sample)}
                )
    out = pd.DataFrame(rows, columns=[*keys, *PAIRWISE_COLUMNS[:-1]])
    out["mcnemar_p_holm"] = holm_adjusted(out["mcnemar_p"].to_numpy(dtype=float))
    return out


def holm_adjusted(p: np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values of ``p`` (NaN entries stay NaN and are not counted
    in the family)."""
    from statsmodels.stats.multitest import multipletests

    p = np.asarray(p, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.isfinite(p)
    if ok.any():
        out[ok] = multipletests(p[ok], method="holm")[1]
    return out
