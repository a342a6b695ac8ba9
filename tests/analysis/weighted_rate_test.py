"""Weighted rates per exposure (the accelerated batch's estimate and stopping rule) and their paired ratio:
the plain case, and the interval's coverage under importance sampling with exact Poisson weights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.importance import weighted_rate, weighted_rate_ratio


def _is_rows(rng, n, rate, boost):
    """n rows of exposure U(0.5, 1.5), counts drawn at rate * boost, each weighted by the exact ratio
    of the Poisson densities at rate over rate * boost."""
    x = rng.uniform(0.5, 1.5, n)
    k = rng.poisson(rate * boost * x)
    w = np.exp((rate * boost - rate) * x) * (1.0 / boost) ** k
    return k, x, w


def test_all_weights_one_is_the_plain_rate():
    k, x = np.array([0, 1, 0, 2]), np.array([1.0, 2.0, 1.0, 4.0])
    r = weighted_rate(k, x, np.ones(4), 0.9)
    assert r["rate"] == pytest.approx(3 / 8) and r["events"] == 2 and r["exposure"] == 8.0
    assert r["rel_half_width"] == pytest.approx(1.6448536 * r["se"] / r["rate"])
    none = weighted_rate([0, 0], [1.0, 1.0], [1.0, 1.0], 0.95)
    assert none["rel_half_width"] == math.inf and none["low"] == 0.0
    assert none["high"] == pytest.approx(3.6889 / 2.0, rel=1e-4)  # Garwood's 95 % bound of 0 events, over 2
    with pytest.raises(ValueError, match="differ in shape"):
        weighted_rate([0], [1.0, 2.0], [1.0])


@pytest.mark.parametrize("boost", [1.0, 8.0])
def test_the_interval_covers_at_its_confidence_under_importance_sampling(boost):
    rng = np.random.default_rng(5)
    rate, covered, reps = 0.02, 0, 400
    for _ in range(reps):
        k, x, w = _is_rows(rng, 2000, rate, boost)
        r = weighted_rate(k, x, w, 0.9)
        covered += r["low"] <= rate <= r["high"]
    assert abs(covered / reps - 0.9) < 0.045, covered / reps


def test_the_paired_ratio_covers_and_is_one_on_itself():
    rng = np.random.default_rng(9)
    k, x, w = _is_rows(rng, 500, 0.05, 4.0)
    same = weighted_rate_ratio({"events": k, "exposure": x, "weights": w}, {"events": k, "exposure": x, "weights": w})
    assert (
        same["ratio"] == pytest.approx(1.0) and same["low"] == pytest.approx(1.0) and same["high"] == pytest.approx(1.0)
    )
    covered, reps = 0, 300
    for _ in range(reps):  # controller b: the events of a and as many again (true ratio a / b = 1 / 2)
        k, x, w = _is_rows(rng, 2000, 0.02, 4.0)
        extra = rng.poisson(0.02 * 4.0 * x)
        wb = w * (1.0 / 4.0) ** extra * np.exp(0.02 * 3.0 * x)
        r = weighted_rate_ratio(
            {"events": k, "exposure": x, "weights": w}, {"events": k + extra, "exposure": x, "weights": wb}, 0.9
        )
        covered += r["low"] <= 0.5 <= r["high"]
    assert abs(covered / reps - 0.9) < 0.05, covered / reps
