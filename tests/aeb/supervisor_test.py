"""Tests of aeb.supervisor (Algorithms 1-2, eq. 2.2.1.1.1-2.2.1.1.3) and aeb.switching (Algorithm 3)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aeb.params import SupervisorParams
from aeb.supervisor import braking_threshold, supervise
from aeb.switching import CRUISE, EMERGENCY, MODE_NAMES, STOPPING, select_mode

G = 9.81
MU = 0.9
PARAMS = SupervisorParams()  # margin 1 m, 4 m/s


def test_threshold_at_100_kmh_is_about_45_m() -> None:
    thr = braking_threshold(100 / 3.6, MU, 1.0, G)
    assert thr == pytest.approx(44.70, abs=0.005)
    assert thr == pytest.approx(45, abs=0.5)  # the paper's "approximately 45 m"


@pytest.mark.parametrize("v", [0.0, 4.0, 13.9, 27.8, 40.0])
@pytest.mark.parametrize("mu", [0.3, 0.9, 1.2])
@pytest.mark.parametrize("margin", [0.0, 1.0, 5.0])
def test_threshold_is_minimum_braking_distance_plus_margin(v: float, mu: float, margin: float) -> None:
    assert braking_threshold(v, mu, margin, G) == pytest.approx(v * v / (2 * mu * G) + margin, rel=1e-14)


def test_threshold_grows_with_speed_and_falls_with_friction() -> None:
    v = np.linspace(0, 50, 101)
    assert np.all(np.diff(braking_threshold(v, MU, 1.0)) > 0)
    assert braking_threshold(20.0, 0.3, 1.0) > braking_threshold(20.0, 0.9, 1.0)


# truth table: (leader detected, gap <= threshold, speed above 4 m/s)
TRUTH_TABLE = [
    # detected, close, fast -> brake, slip_control_ok, mode
    (True, True, True, True, True, EMERGENCY),
    (True, True, False, True, False, STOPPING),
    (True, False, True, False, True, CRUISE),
    (True, False, False, False, False, CRUISE),
    (False, True, True, False, True, CRUISE),
    (False, True, False, False, False, CRUISE),
    (False, False, True, False, True, CRUISE),
    (False, False, False, False, False, CRUISE),
]


def case_inputs(detected: bool, close: bool, fast: bool):
    v = 20.0 if fast else 3.0
    thr = v * v / (2 * MU * G) + PARAMS.margin_m
    gap = thr - 0.5 if close else thr + 0.5
    return v, gap


@pytest.mark.parametrize("detected, close, fast, brake, ok, mode", TRUTH_TABLE)
def test_rule_truth_table(detected, close, fast, brake, ok, mode) -> None:
    v, gap = case_inputs(detected, close, fast)
    out = supervise(np.array([v]), np.array([gap]), np.array([detected]), MU, PARAMS, G)
    assert bool(out.brake[0]) is brake
    assert bool(out.slip_control_ok[0]) is ok
    # eq. (2.2.1.1.3): V^2 / (2 x_br,min) = mu g when braking, zero otherwise
    assert out.target_decel_mps2[0] == pytest.approx(MU * G if brake else 0.0, rel=1e-14, abs=0)
    assert out.threshold_m[0] == pytest.approx(v * v / (2 * MU * G) + 1.0, rel=1e-14)
    assert select_mode(out.brake, out.slip_control_ok)[0] == mode


def test_truth_table_as_one_batch() -> None:
    """The whole table in one call gives the same answers row by row (element-wise batch)."""
    rows = [case_inputs(d, c, f) for d, c, f, *_ in TRUTH_TABLE]
    v = np.array([r[0] for r in rows])
    gap = np.array([r[1] for r in rows])
    det = np.array([r[0] for r in TRUTH_TABLE])
    out = supervise(v, gap, det, MU, PARAMS, G)
    np.testing.assert_array_equal(out.brake, [r[3] for r in TRUTH_TABLE])
    np.testing.assert_array_equal(out.slip_control_ok, [r[4] for r in TRUTH_TABLE])
    modes = select_mode(out.brake, out.slip_control_ok)
    np.testing.assert_array_equal(modes, [r[5] for r in TRUTH_TABLE])
    assert modes.dtype == np.int8
    np.testing.assert_allclose(out.target_decel_mps2, np.where(out.brake, MU * G, 0.0))


def test_gap_equal_to_threshold_brakes() -> None:
    """The rule is Delta x <= Delta x_thres (inclusive)."""
    v = np.array([27.0])
    thr = braking_threshold(v, MU, 1.0, G)
    assert supervise(v, thr, np.array([True]), MU, PARAMS, G).brake[0]
    assert not supervise(v, np.nextafter(thr, np.inf), np.array([True]), MU, PARAMS, G).brake[0]


@pytest.mark.parametrize("v, ok", [(3.999, False), (4.0, False), (4.001, True)])
def test_slip_control_limit_is_strictly_above_4_mps(v: float, ok: bool) -> None:
    """Algorithm 1 runs while speed > 4 m/s."""
    out = supervise(np.array([v]), np.array([0.0]), np.array([True]), MU, PARAMS, G)
    assert bool(out.slip_control_ok[0]) is ok
    assert select_mode(out.brake, out.slip_control_ok)[0] == (EMERGENCY if ok else STOPPING)


def test_undetected_leader_never_brakes_even_at_zero_or_infinite_gap() -> None:
    v = np.full(3, 25.0)
    out = supervise(v, np.array([0.0, -5.0, np.inf]), np.zeros(3, bool), MU, PARAMS, G)
    assert not out.brake.any()
    np.testing.assert_array_equal(out.target_decel_mps2, 0.0)


@pytest.mark.parametrize("mu", [0.3, 0.6, 1.1])
def test_target_deceleration_follows_assumed_friction(mu: float) -> None:
    out = supervise(np.array([15.0]), np.array([0.5]), np.array([True]), mu, PARAMS, G)
    assert out.target_decel_mps2[0] == pytest.approx(mu * G)


def test_margin_and_speed_limit_come_from_params() -> None:
    p = SupervisorParams(margin_m=5.0, min_speed_mps=10.0)
    v = np.array([8.0, 12.0])
    thr = v * v / (2 * MU * G) + 5.0
    out = supervise(v, thr - 1e-9, np.array([True, True]), MU, p, G)
    np.testing.assert_allclose(out.threshold_m, thr)
    np.testing.assert_array_equal(select_mode(out.brake, out.slip_control_ok), [STOPPING, EMERGENCY])


def test_mode_names_cover_every_mode() -> None:
    assert set(MODE_NAMES) == {CRUISE, EMERGENCY, STOPPING}
    assert len({CRUISE, EMERGENCY, STOPPING}) == 3
    for brake, ok in itertools.product([False, True], repeat=2):
        assert int(select_mode(np.array([brake]), np.array([ok]))[0]) in MODE_NAMES
