"""Collision rates and their binomial intervals."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis.rates import collision_rates, rate_interval


def test_wilson_interval_matches_the_formula():
    k, n, z = 3, 100, 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    rate, lo, hi = rate_interval(k, n)
    assert rate == 0.03
    assert lo == pytest.approx(centre - half, rel=1e-9) and hi == pytest.approx(centre + half, rel=1e-9)


def test_zero_events_exact_interval_is_the_rule_of_three_ish():
    # Clopper-Pearson upper bound for 0/n is 1 - (alpha/2)^(1/n)
    rate, lo, hi = rate_interval(0, 30, method="exact")
    assert rate == 0 and lo == 0
    assert hi == pytest.approx(1 - 0.025 ** (1 / 30), rel=1e-9)


def test_interval_covers_the_true_rate_about_as_often_as_promised():
    rng = np.random.default_rng(0)
    p, n, trials = 0.05, 200, 2000
    ks = rng.binomial(n, p, trials)
    covered = np.mean([lo <= p <= hi for lo, hi in (rate_interval(int(k), n)[1:] for k in ks)])
    assert 0.93 <= covered <= 0.97


def test_rates_by_group_and_failed_runs_apart():
    df = pd.DataFrame(
        {
            "family": ["A"] * 4 + ["B"] * 3,
            "collision": [True, False, False, False, True, True, False],
            "error": ["", "", "", "boom", "", "", ""],
        }
    )
    t = collision_rates(df, by="family")
    assert t.loc["A", "runs"] == 3 and t.loc["A", "failed"] == 1 and t.loc["A", "events"] == 1
    assert t.loc["B", "rate"] == pytest.approx(2 / 3)
    assert (t["ci_low"] <= t["rate"]).all() and (t["rate"] <= t["ci_high"]).all()
    overall = collision_rates(df)
    assert overall.loc[0, "runs"] == 6 and overall.loc[0, "events"] == 3


@pytest.mark.parametrize(
    "args, message",
    [((1, 0), "n = 0"), ((5, 3), "k = 5"), ((1, 3, 1.5), "confidence"), ((1, 3, 0.95, "normal"), "method = 'normal'")],
)
def test_bad_arguments(args, message):
    with pytest.raises(ValueError, match=message):
        rate_interval(*args)


def test_unknown_event_column():
    with pytest.raises(ValueError, match="event = 'crash'"):
        collision_rates(pd.DataFrame({"collision": [True]}), event="crash")


# -- event_rates, derived events, weights ---------------------------------------------------------
from analysis.rates import event_rates  # noqa: E402


def _batch_table():
    # 3 samples x 2 controllers; sample 2 of lqr failed
    return pd.DataFrame(
        {
            "sample_id": [0, 1, 2, 0, 1, 2],
            "controller": ["smc"] * 3 + ["lqr"] * 3,
            "collision": [True, False, False, False, False, False],
            "follower_collision": [False, True, False, False, True, True],
            "status": ["ok", "ok", "ok", "ok", "ok", "failed"],
            "error": ["", "", "", "", "", "boom"],
        }
    )


def test_event_rates_tidy_table_with_either_contact():
    t = event_rates(_batch_table(), by="controller").set_index(["controller", "event"])
    assert list(t.columns) == ["runs", "failed", "events", "rate", "ci_low", "ci_high"]
    # smc: front 1/3, follower 1/3, either 2/3 (different samples)
    assert t.loc[("smc", "collision"), "events"] == 1
    assert t.loc[("smc", "any_collision"), "events"] == 2
    assert t.loc[("smc", "any_collision"), "rate"] == pytest.approx(2 / 3)
    # lqr: the failed row is not a "no event": 2 runs, 1 failed, follower 1/2
    assert t.loc[("lqr", "follower_collision"), "runs"] == 2
    assert t.loc[("lqr", "follower_collision"), "failed"] == 1
    assert t.loc[("lqr", "follower_collision"), "rate"] == pytest.approx(0.5)
    lo, hi = t.loc[("smc", "any_collision"), ["ci_low", "ci_high"]]
    assert (lo, hi) == pytest.approx(rate_interval(2, 3)[1:])


def test_event_rates_without_groups_and_bad_input():
    t = event_rates(_batch_table(), events="any_collision")
    assert len(t) == 1 and t.loc[0, "runs"] == 5 and t.loc[0, "events"] == 3
    with pytest.raises(ValueError, match="event = 'crash'"):
        event_rates(_batch_table(), events=("crash",))
    with pytest.raises(ValueError, match="by = 'road'"):
        event_rates(_batch_table(), by="road")
    with pytest.raises(ValueError, match="confidence"):
        event_rates(_batch_table(), confidence=95)
    with pytest.raises(ValueError, match="empty"):
        event_rates(_batch_table().iloc[:0])
    with pytest.raises(ValueError, match="follower_collision"):
        event_rates(_batch_table().drop(columns="follower_collision"), events="any_collision")


def test_collision_rates_status_failed_and_derived_event():
    t = collision_rates(_batch_table(), by="controller", event="any_collision")
    assert t.loc["lqr", "runs"] == 2 and t.loc["lqr", "failed"] == 1 and t.loc["lqr", "events"] == 1


def test_collision_rates_with_weights_uses_the_importance_estimator():
    df = _batch_table().assign(weight=[0.5, 1.0, 2.0, 1.0, 1.0, 1.0])
    try:
        from analysis.importance import is_rate_interval
    except ImportError:
        with pytest.raises(ImportError, match="analysis.importance.is_rate_interval is not available"):
            collision_rates(df, by="controller")
        return
    t = collision_rates(df, by="controller")
    ok = df[df["status"] == "ok"]
    smc = ok[ok["controller"] == "smc"]
    expected = is_rate_interval(smc["collision"].to_numpy(), smc["weight"].to_numpy(), 0.95)
    assert tuple(t.loc["smc", ["rate", "ci_low", "ci_high"]]) == pytest.approx(tuple(map(float, expected)))


def test_event_rates_honour_importance_weights():
    """With weights (not all 1) event_rates gives the weighted estimate of each event, the same as
    collision_rates; with all weights 1 the plain binomial rate, and ``method`` still applies."""
    from analysis.rates import collision_rates, event_rates

    df = pd.DataFrame(
        {
            "controller": ["a"] * 6 + ["b"] * 6,
            "collision": [True, False, False, True, False, False] * 2,
            "follower_collision": [False, True, False, False, False, False] * 2,
            "weight": [0.5, 2.0, 1.0, 0.25, 1.0, 1.0] * 2,
            "status": "ok",
        }
    )
    ev = event_rates(df, events=("collision", "any_collision"), by="controller")
    col = collision_rates(df, by="controller").reset_index()
    got = ev[ev["event"] == "collision"].reset_index(drop=True)
    assert got["rate"].tolist() == pytest.approx(col["rate"].tolist())
    assert got["rate"].iloc[0] == pytest.approx((0.5 + 0.25) / 6)  # mean(I w), not k / n
    anyc = ev[ev["event"] == "any_collision"]["rate"].iloc[0]
    assert anyc == pytest.approx((0.5 + 2.0 + 0.25) / 6)
    plain = event_rates(df.assign(weight=1.0), events=("collision",), by="controller", method="exact")
    assert plain["rate"].iloc[0] == pytest.approx(2 / 6)
    from scipy.stats import binomtest

    assert plain["ci_low"].iloc[0] == pytest.approx(binomtest(2, 6).proportion_ci(method="exact").low)
