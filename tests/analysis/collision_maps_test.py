"""Collision maps: binned rates and a logistic surface recovering a known logistic truth."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis.collision_maps import binned_map, logistic_surface
from analysis.rates import rate_interval

X, Y = "road_friction", "lead.segments.0.accel_mps2"


def _synthetic(n=6000, seed=3, b=(-2.0, -4.0, -0.8, 0.0)):
    """Known truth: logit p = b0 + b1 (mu - 0.6) + b2 (a + 5) + b3 (mu - 0.6)(a + 5)."""
    rng = np.random.default_rng(seed)
    mu = rng.uniform(0.2, 1.0, n)
    a = rng.uniform(-9.0, -1.0, n)
    eta = b[0] + b[1] * (mu - 0.6) + b[2] * (a + 5) + b[3] * (mu - 0.6) * (a + 5)
    p = 1 / (1 + np.exp(-eta))
    return pd.DataFrame({X: mu, Y: a, "collision": rng.random(n) < p, "status": "ok", "error": ""}), p


def test_logistic_surface_recovers_known_coefficients():
    df, _ = _synthetic()
    s = logistic_surface(df, X, Y, terms="linear")
    c = s.coefficients()
    # truth in raw units: b1 = -4 per unit friction, b2 = -0.8 per m/s^2,
    # b0 = -2 - (-4)(0.6) + (-0.8)(5) = -3.6
    for term, truth in (("const", -3.6), ("x", -4.0), ("y", -0.8)):
        assert c.loc[term, "ci_low"] <= truth <= c.loc[term, "ci_high"], (term, c.loc[term].to_dict())
    assert c.loc["x", "p_value"] < 1e-6 and c.loc["y", "p_value"] < 1e-6
    g = s.grid
    assert len(g) == 41 * 41 and (g["p_low"] <= g["p"]).all() and (g["p"] <= g["p_high"]).all()
    # the surface at a point vs the truth there
    mu0, a0 = 0.5, -6.0
    truth = 1 / (1 + np.exp(-(-2 - 4 * (mu0 - 0.6) - 0.8 * (a0 + 5))))
    pt = s.predict([mu0], [a0]).iloc[0]
    assert pt["p_low"] <= truth <= pt["p_high"]


def test_interaction_term_is_found_when_present():
    df, _ = _synthetic(b=(-2.0, -4.0, -0.8, 1.5), seed=5)
    c = logistic_surface(df, X, Y, terms="interaction").coefficients()
    assert c.loc["x:y", "ci_low"] <= 1.5 <= c.loc["x:y", "ci_high"]
    assert c.loc["x:y", "ci_low"] > 0  # significantly non-zero
    q = logistic_surface(df, X, Y, terms="quadratic").coefficients()
    assert list(q.index) == ["const", "x", "y", "x:y", "x^2", "y^2"]
    assert q.loc["x^2", "ci_low"] <= 0 <= q.loc["x^2", "ci_high"]  # no true square term


def test_binned_map_counts_and_wilson():
    df, _ = _synthetic(n=2000)
    df.loc[0, "status"] = "failed"
    m = binned_map(df, X, Y, bins=(4, 3), binning="uniform")
    assert len(m) == 12 and m["runs"].sum() == 1999
    row = m.iloc[5]
    assert (row["rate"], row["ci_low"], row["ci_high"]) == pytest.approx(rate_interval(row["events"], row["runs"]))
    # friction helps: in every deceleration bin the rate falls from the lowest to the highest friction bin
    for _, g in m.groupby("y_bin", observed=True):
        g = g.sort_values("x_mid")
        assert g["rate"].iloc[0] > g["rate"].iloc[-1]
    q = binned_map(df, X, Y, bins=5)  # quantile bins: about 80 runs per cell
    assert len(q) == 25 and q["runs"].between(40, 130).all()
    e = binned_map(df, X, Y, bins=([0.2, 0.6, 1.0], [-9, -5, -1]))
    assert len(e) == 4 and e["runs"].sum() == 1999


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda df: logistic_surface(df, X, "mu"), "y = 'mu'"),
        (lambda df: logistic_surface(df, X, X), "x = y"),
        (lambda df: logistic_surface(df, X, Y, terms="cubic"), "terms = 'cubic'"),
        (lambda df: logistic_surface(df.assign(collision=False), X, Y), "happened in 0 of"),
        (lambda df: logistic_surface(df.assign(collision=df[X] < 0.5), X, Y), "separate perfectly"),
        (lambda df: binned_map(df, X, Y, binning="log"), "binning = 'log'"),
        (lambda df: binned_map(df, X, Y, bins=0), "bins for x"),
        (lambda df: binned_map(df, X, Y, confidence=2), "confidence"),
        (lambda df: binned_map(df.iloc[:0], X, Y), "empty"),
    ],
)
def test_bad_input(call, match):
    df, _ = _synthetic(n=300)
    with pytest.raises(ValueError, match=match):
        call(df)
