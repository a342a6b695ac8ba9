"""Rates per million vehicle-km and vehicle-hours: the exact Poisson interval, its weighted form, the table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis.exposure import exposure_rates, garwood_interval, weighted_poisson_interval


@pytest.mark.parametrize(
    "k, low, high",
    # Garwood's exact 95 % limits as tabulated (e.g. Ulm 1990, Am. J. Epidemiol. 131:373; Sahai & Khurshid 1993)
    [(0, 0.0, 3.689), (1, 0.0253, 5.572), (5, 1.624, 11.668), (10, 4.795, 18.390), (30, 20.241, 42.827)],
)
def test_garwood_interval_is_the_tabulated_one(k, low, high):
    lo, hi = garwood_interval(k, 0.95)
    assert lo == pytest.approx(low, abs=1e-3)
    assert hi == pytest.approx(high, abs=1e-3)


def test_weighted_interval_with_unit_weights_is_garwoods():
    for k in (0, 1, 7, 40):
        counts = np.zeros(100)
        counts[:k] = 1.0
        y, lo, hi = weighted_poisson_interval(counts, np.ones(100), 0.9)
        assert y == k
        assert (lo, hi) == pytest.approx(garwood_interval(k, 0.9), rel=1e-9)


def test_weighted_interval_covers_the_mean_at_least_as_often_as_it_says():
    """Poisson counts with unequal known weights: the 90 % interval of sum(w k) holds the true
    sum(w lambda) in at least 90 % of 4,000 repetitions (Fay & Feuer's interval is conservative)."""
    rng = np.random.default_rng(7)
    n = 200
    lam = rng.uniform(0.001, 0.03, n)
    w = rng.lognormal(0.0, 1.0, n)
    truth = float(np.sum(w * lam))
    hits = 0
    reps = 4000
    for _ in range(reps):
        k = rng.poisson(lam)
        _, lo, hi = weighted_poisson_interval(k, w, 0.9)
        hits += lo <= truth <= hi
    assert hits / reps >= 0.9 - 3 * np.sqrt(0.9 * 0.1 / reps)  # 3 sigma of the coverage estimate


def _table():
    return pd.DataFrame(
        {
            "controller": ["smc"] * 4 + ["none"] * 4,
            "collision": [False, True, False, False, True, True, False, False],
            "follower_collision": [False] * 8,
            "min_ttc_s": [3.0, 0.1, 1.2, 2.0, 0.1, 0.2, 5.0, 9.0],
            "max_drac_mps2": [1.0, 9.0, 1.0, 4.0, 9.0, 9.0, 0.1, 0.1],
            "distance_m": [600.0, 550.0, 700.0, 650.0, 600.0, 500.0, 700.0, 650.0],
            "sim_time_s": [30.0] * 8,
            "status": ["ok", "ok", "ok", "failed", "ok", "ok", "ok", "ok"],
        }
    )


def test_rates_pool_events_over_the_exposure_of_the_rows_with_an_outcome():
    out = exposure_rates(_table(), events=("collision", "conflict"), per="km").set_index(["controller", "event"])
    smc = out.loc[("smc", "collision")]
    assert (smc.runs, smc.failed, smc.events) == (3, 1, 1)  # the failed row's exposure is not counted
    assert smc.exposure == pytest.approx(1.85)
    assert smc.rate == pytest.approx(1 / 1.85 * 1e6)
    lo, hi = garwood_interval(1)
    assert (smc.ci_low, smc.ci_high) == pytest.approx((lo / 1.85 * 1e6, hi / 1.85 * 1e6))
    # conflicts: TTC < 1.5 s or DRAC > 3.35 m/s^2 (the failed row's DRAC of 4 is not counted)
    assert out.loc[("smc", "conflict")].events == 2
    assert out.loc[("none", "conflict")].events == 2
    hours = exposure_rates(_table(), events="collision", per="h", scale=1.0).set_index("controller")
    assert hours.loc["none"].rate == pytest.approx(2 / (4 * 30 / 3600))


def test_weighted_rows_give_the_ratio_of_weighted_sums():
    t = _table()
    t["weight"] = [0.5, 0.25, 2.0, 1.0, 0.1, 0.1, 1.0, 1.0]
    out = exposure_rates(t, events="collision", per="km").set_index("controller")
    wx = 0.5 * 0.6 + 0.25 * 0.55 + 2.0 * 0.7
    assert out.loc["smc"].rate == pytest.approx(0.25 / wx * 1e6)
    assert out.loc["smc"].ci_low < out.loc["smc"].rate < out.loc["smc"].ci_high


def test_bad_requests_name_what_is_wrong():
    with pytest.raises(ValueError, match="per = 'miles'"):
        exposure_rates(_table(), per="miles")
    with pytest.raises(ValueError, match="'distance_m'"):
        exposure_rates(_table().drop(columns="distance_m"))
    bad = _table()
    bad.loc[0, "distance_m"] = np.nan
    with pytest.raises(ValueError, match="distance_m: 1 row"):
        exposure_rates(bad)
    with pytest.raises(ValueError, match="'min_ttc_s'"):
        exposure_rates(_table().drop(columns="min_ttc_s"), events="conflict")


def test_rate_ratio_interval_is_the_conditional_binomial_one():
    """10 events in 2 km against 20 in 1 km: ratio 0.25; p = k / n = 10 / 30 has the Clopper-Pearson
    limits Beta(0.025; 10, 21) and Beta(0.975; 11, 20), and R = p / (1 - p) x_ref / x."""
    from scipy import stats

    from analysis.exposure import rate_ratio_interval

    ratio, lo, hi = rate_ratio_interval(10, 2.0, 20, 1.0)
    p_lo, p_hi = stats.beta.ppf(0.025, 10, 21), stats.beta.ppf(0.975, 11, 20)
    assert ratio == pytest.approx(0.25)
    assert lo == pytest.approx(p_lo / (1 - p_lo) / 2.0, rel=1e-9)
    assert hi == pytest.approx(p_hi / (1 - p_hi) / 2.0, rel=1e-9)
    assert rate_ratio_interval(0, 1.0, 5, 1.0)[:2] == (0.0, 0.0)
    assert rate_ratio_interval(3, 1.0, 0, 1.0)[2] == np.inf


def test_rate_ratio_interval_covers_the_true_ratio():
    from analysis.exposure import rate_ratio_interval

    rng = np.random.default_rng(11)
    x, x_ref, lam, lam_ref = 3.0, 2.0, 4.0, 8.0  # true ratio 0.5
    reps, hits = 3000, 0
    for _ in range(reps):
        _, lo, hi = rate_ratio_interval(int(rng.poisson(lam * x)), x, int(rng.poisson(lam_ref * x_ref)), x_ref, 0.95)
        hits += lo <= 0.5 <= hi
    assert hits / reps >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / reps)


def test_rate_ratios_per_controller_against_the_reference():
    from analysis.exposure import rate_ratios

    out = rate_ratios(_table(), reference="none", events="collision").set_index("controller")
    assert (out.loc["smc"].events, out.loc["smc"].ref_events) == (1, 2)
    assert out.loc["smc"].ratio == pytest.approx((1 / 1.85) / (2 / 2.45))
    with pytest.raises(ValueError, match="reference = 'ttc'"):
        rate_ratios(_table(), reference="ttc")
    weighted = _table().assign(weight=0.5)
    with pytest.raises(ValueError, match="importance-sampled"):
        rate_ratios(weighted)
