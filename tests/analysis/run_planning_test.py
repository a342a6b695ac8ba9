"""Run planning: plain Monte Carlo runs for a relative precision."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.run_planning import runs_for_precision, runs_from_pilot


def test_field_notes_example():
    # p = 1e-3, l = 0.2, 95 %: 1.96^2 * 0.999 / (1e-3 * 0.04) = 95,941 ~ "about 96,000"
    n = runs_for_precision(1e-3, 0.2, 0.95)
    assert n == math.ceil(1.959963984540054**2 * 0.999 / (1e-3 * 0.04))
    assert 95_000 < n < 97_000


def test_planned_n_gives_the_promised_precision():
    p, l = 0.02, 0.25
    n = int(runs_for_precision(p, l, 0.9))
    rng = np.random.default_rng(2)
    est = rng.binomial(n, p, 4000) / n
    within = np.mean(np.abs(est - p) <= l * p)
    assert 0.88 <= within <= 0.92  # 90 % of the estimates within +-25 %


def test_pilot_bounds_bracket_the_point_plan():
    r = runs_from_pilot(3, 2000)
    assert r["rate"] == 0.0015
    assert r["runs_needed_at_ci_high"] < r["runs_needed"] < r["runs_needed_at_ci_low"]
    assert r["runs_needed"] == runs_for_precision(0.0015)
    assert r["more_runs"] == r["runs_needed"] - 2000
    zero = runs_from_pilot(0, 500)
    assert zero["runs_needed"] == math.inf and math.isfinite(zero["runs_needed_at_ci_high"])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: runs_for_precision(1e-3, 0.0), "rel_half_width"),
        (lambda: runs_for_precision(1.5), "p = 1.5"),
        (lambda: runs_for_precision(1e-3, 0.2, 1.0), "confidence"),
        (lambda: runs_from_pilot(5, 3), "k = 5"),
        (lambda: runs_from_pilot(1, 0), "n = 0"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
