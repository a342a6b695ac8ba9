"""MAIS3+ injury risk (Lubbe, Wu, Jeppsson 2022) and impact-speed summaries."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis.injury import impact_speed_ecdf, impact_speed_summary, mais3_risk, risk_by_group, run_risk


def test_risk_matches_the_curve_by_hand():
    # 50 km/h, 45 years: log-odds -7.654 + 0.041*50 + 0.021*45 = -4.659
    assert mais3_risk(50.0) == pytest.approx(1 / (1 + math.exp(4.659)), rel=1e-12)
    # 70 km/h, 80 years: -7.654 + 2.87 + 1.68 = -3.104
    assert mais3_risk(70.0, age_years=80) == pytest.approx(1 / (1 + math.exp(3.104)), rel=1e-12)
    assert mais3_risk(float("nan")) == 0.0
    v = np.array([0.0, 20.0, 40.0, 80.0])
    assert np.all(np.diff(mais3_risk(v)) > 0)  # rises with speed


def test_risk_is_one_half_where_the_log_odds_vanish():
    v50 = (7.654 - 0.021 * 45) / 0.041  # about 163.6 km/h
    assert mais3_risk(v50) == pytest.approx(0.5, abs=1e-12)


def _runs():
    return pd.DataFrame(
        {
            "controller": ["a", "a", "a", "b", "b", "b"],
            "collision": [True, False, True, False, False, True],
            "impact_relative_speed_kmh": [50.0, np.nan, 10.0, np.nan, np.nan, 30.0],
            "status": ["ok", "ok", "ok", "ok", "failed", "ok"],
            "error": [""] * 4 + ["x", ""],
        }
    )


def test_run_risk_and_group_means():
    r = run_risk(_runs())
    assert r.iloc[1] == 0.0 and math.isnan(r.iloc[4])
    t = risk_by_group(_runs(), by="controller").set_index("controller")
    assert t.loc["a", "runs"] == 3 and t.loc["b", "runs"] == 2
    assert t.loc["a", "mean_risk"] == pytest.approx((mais3_risk(50.0) + mais3_risk(10.0)) / 3)
    assert t.loc["b", "mean_risk_given_collision"] == pytest.approx(mais3_risk(30.0))
    assert t.loc["a", "age_years"] == 45.0


def test_speed_summary_and_ecdf():
    s = impact_speed_summary(_runs(), by="controller", quantiles=(0.5,)).set_index("controller")
    assert s.loc["a", "collisions"] == 2 and s.loc["a", "mean_kmh"] == 30.0 and s.loc["a", "q50_kmh"] == 30.0
    e = impact_speed_ecdf(_runs(), by="controller", grid_kmh=[0, 10, 49, 50])
    a = e[e["controller"] == "a"]
    # runs of a: 0 (no contact), 10, 50 -> ECDF 1/3, 2/3, 2/3, 1
    assert a["ecdf"].tolist() == pytest.approx([1 / 3, 2 / 3, 2 / 3, 1.0])
    assert a["exceed"].tolist() == pytest.approx([2 / 3, 1 / 3, 1 / 3, 0.0])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: mais3_risk(-1.0), "closing_speed_kmh"),
        (lambda: mais3_risk(10.0, age_years=200), "age_years"),
        (lambda: run_risk(_runs(), speed="v"), "speed = 'v'"),
        (lambda: risk_by_group(_runs(), by="road"), "by = 'road'"),
        (lambda: impact_speed_summary(_runs(), quantiles=(2,)), "quantiles"),
        (lambda: run_risk(_runs().iloc[:0]), "empty"),
        (lambda: run_risk(_runs().assign(impact_relative_speed_kmh=np.nan)), "needs its impact speed"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
