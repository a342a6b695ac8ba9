"""Paired comparison of two controllers: 2x2 table, exact McNemar, Newcombe's paired interval."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

from analysis.paired import newcombe_paired_interval, paired_comparison, paired_table, pairwise_table


def test_newcombe_interval_matches_the_published_example():
    # Fagerland, Lydersen & Laake (2017), Statistical Analysis of Contingency Tables, ch. 8:
    # complete response before/after consolidation therapy (Cavo et al. 2012), table
    # [[59, 6], [16, 80]]: Newcombe square-and-add: -0.0621 (95 % CI -0.1186 to -0.0046).
    d, lo, hi = newcombe_paired_interval(59, 6, 16, 80)
    assert round(d, 4) == -0.0621 and round(lo, 4) == -0.1186 and round(hi, 4) == -0.0046


def test_newcombe_interval_covers_about_as_promised():
    rng = np.random.default_rng(1)
    # cell probabilities both, only_a, only_b, neither; true difference 0.08 - 0.03 = 0.05
    probs, n, trials = [0.02, 0.08, 0.03, 0.87], 300, 1500
    d_true = probs[1] - probs[2]
    counts = rng.multinomial(n, probs, trials)
    covered = np.mean([lo <= d_true <= hi for _, lo, hi in (newcombe_paired_interval(*map(int, c)) for c in counts)])
    assert 0.93 <= covered <= 0.975


def _table(n_both, n_a, n_b, n_neither, extra_failed=0):
    rows, sid = [], 0
    for ea, eb, count in ((True, True, n_both), (True, False, n_a), (False, True, n_b), (False, False, n_neither)):
        for _ in range(count):
            rows += [
                {"sample_id": sid, "controller": "smc", "collision": ea, "status": "ok", "error": ""},
                {"sample_id": sid, "controller": "lqr", "collision": eb, "status": "ok", "error": ""},
            ]
            sid += 1
    for _ in range(extra_failed):  # lqr failed: the pair drops out even though smc collided
        rows += [
            {"sample_id": sid, "controller": "smc", "collision": True, "status": "ok", "error": ""},
            {"sample_id": sid, "controller": "lqr", "collision": False, "status": "failed", "error": "x"},
        ]
        sid += 1
    return pd.DataFrame(rows)


def test_table_and_exact_mcnemar():
    df = _table(4, 9, 2, 85, extra_failed=3)
    t = paired_table(df, "smc", "lqr")
    assert t == {"n": 100, "both": 4, "only_a": 9, "only_b": 2, "neither": 85}
    r = paired_comparison(df, "smc", "lqr")
    # exact McNemar = two-sided binomial test of 9 vs 2 discordant pairs at 1/2
    assert r["mcnemar_p"] == pytest.approx(binomtest(9, 11, 0.5).pvalue, rel=1e-12)
    assert r["rate_a"] == pytest.approx(0.13) and r["rate_b"] == pytest.approx(0.06)
    assert r["risk_difference"] == pytest.approx(0.07)
    assert r["rd_low"] < 0.07 < r["rd_high"]


def test_pairwise_table_over_all_pairs_and_groups():
    df = _table(1, 5, 0, 14)
    third = df[df["controller"] == "smc"].assign(controller="ttc", collision=False)
    df = pd.concat([df, third], ignore_index=True)
    df["friction"] = np.where(df["sample_id"] < 10, "low", "high")
    t = pairwise_table(df)
    assert list(zip(t["a"], t["b"])) == [("smc", "lqr"), ("smc", "ttc"), ("lqr", "ttc")]
    assert t.loc[1, "only_a"] == 6 and t.loc[1, "only_b"] == 0
    g = pairwise_table(df, by="friction")
    assert set(g["friction"]) == {"low", "high"} and len(g) == 6
    assert g.groupby(["a", "b"])["n"].sum().eq(20).all()


def test_pairwise_table_adjusts_its_p_values_by_holm():
    # three controllers, six groups: 3 pairs x 2 groups = 6 tests, one of them with a
    # discordance strong enough to survive the adjustment
    df = _table(1, 5, 0, 14)
    third = df[df["controller"] == "smc"].assign(controller="ttc", collision=False)
    third.loc[third["sample_id"] < 3, "collision"] = True
    df = pd.concat([df, third], ignore_index=True)
    df["friction"] = np.where(df["sample_id"] < 10, "low", "high")
    t = pairwise_table(df, by="friction")
    p = t["mcnemar_p"].to_numpy()
    m = np.isfinite(p).sum()
    assert m == 6 and len(set(np.round(p, 12))) > 2
    # Holm by hand: sort, multiply the i-th smallest (from 0) by m - i, running maximum, cap at 1
    order = np.argsort(p, kind="stable")
    adj = np.minimum(np.maximum.accumulate((m - np.arange(m)) * p[order]), 1.0)
    want = np.empty(m)
    want[order] = adj
    assert t["mcnemar_p_holm"].to_numpy() == pytest.approx(want, rel=1e-12)
    assert (t["mcnemar_p_holm"] >= t["mcnemar_p"]).all()
    # a table with one test keeps its p-value
    one = pairwise_table(_table(4, 9, 2, 85))
    assert one.loc[0, "mcnemar_p_holm"] == pytest.approx(one.loc[0, "mcnemar_p"], rel=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"a": "pid"}, "a = 'pid'"),
        ({"b": "smc"}, "a = b"),
        ({"event": "crash"}, "event = 'crash'"),
        ({"confidence": 0}, "confidence"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = {"a": "smc", "b": "lqr", **kwargs}
    with pytest.raises(ValueError, match=match):
        paired_comparison(_table(1, 1, 1, 1), **args)


def test_duplicate_sample_rows_are_refused():
    df = _table(1, 1, 1, 1)
    with pytest.raises(ValueError, match="more than one row"):
        paired_table(pd.concat([df, df.iloc[:1]]), "smc", "lqr")
