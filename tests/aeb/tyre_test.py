"""Tests of aeb.tyre: the Pacejka magic formula (eq. 2.1.3), its slope and its inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aeb.params import TyreParams
from aeb.tyre import friction, friction_slope, slip_for_friction

TABLE1 = TyreParams()  # B = 24, C = 1.5, D = 0.9

TYRES = [
    TABLE1,
    TyreParams(B=10.0, C=1.9, D=1.0),  # dry, soft peak
    TyreParams(B=5.0, C=1.3, D=0.3),  # snow-like
    TyreParams(B=30.0, C=1.1, D=1.2),
]


def test_table1_peak_slip_is_0_0722() -> None:
    expected = math.tan(math.pi / (2 * 1.5)) / 24.0
    assert TABLE1.peak_slip == pytest.approx(expected, rel=1e-12)
    assert TABLE1.peak_slip == pytest.approx(0.0722, abs=5e-5)


@pytest.mark.parametrize("tyre", TYRES)
def test_friction_at_peak_slip_is_D_and_slope_vanishes(tyre: TyreParams) -> None:
    lam = tyre.peak_slip
    assert friction(lam, tyre) == pytest.approx(tyre.D, rel=1e-12)
    # slope scale is B*C*D; at the peak it must vanish relative to that scale
    assert abs(friction_slope(lam, tyre)) < 1e-9 * tyre.B * tyre.C * tyre.D


@pytest.mark.parametrize("tyre", TYRES)
def test_peak_is_the_maximum_of_the_curve(tyre: TyreParams) -> None:
    lam = np.linspace(-1.0, 1.0, 20001)
    mu = friction(lam, tyre)
    assert mu.max() <= tyre.D * (1 + 1e-12)
    assert lam[np.argmax(mu)] == pytest.approx(tyre.peak_slip, abs=2e-4)
    # odd function: driving slip gives the mirrored forward force
    np.testing.assert_allclose(friction(-lam, tyre), -mu, rtol=0, atol=1e-15)


def test_locked_wheel_friction_is_75_percent_of_peak() -> None:
    mu_locked = friction(1.0, TABLE1)
    assert mu_locked == pytest.approx(0.675, abs=5e-4)
    assert mu_locked / TABLE1.D == pytest.approx(0.75, abs=5e-4)


def test_slope_at_zero_is_BCD() -> None:
    assert friction_slope(0.0, TABLE1) == pytest.approx(24 * 1.5 * 0.9, rel=1e-12)  # 32.4


@pytest.mark.parametrize("tyre", TYRES)
@pytest.mark.parametrize("lam", [-0.8, -0.2, -0.05, 0.0, 0.01, 0.03, 0.0722, 0.1, 0.3, 1.0])
def test_slope_matches_central_difference(tyre: TyreParams, lam: float) -> None:
    d = 1e-6
    fd = (friction(lam + d, tyre) - friction(lam - d, tyre)) / (2 * d)
    assert friction_slope(lam, tyre) == pytest.approx(fd, rel=1e-6, abs=1e-6 * tyre.B * tyre.C * tyre.D)


@pytest.mark.parametrize("tyre", TYRES)
def test_inverse_round_trips_on_rising_branch(tyre: TyreParams) -> None:
    mu = np.linspace(-tyre.D, tyre.D, 401)[1:-1] * (1 - 1e-9)
    lam = slip_for_friction(mu, tyre)
    # on the rising branch: |lambda| <= lambda*, same sign as mu
    assert np.all(np.abs(lam) <= tyre.peak_slip * (1 + 1e-12))
    assert np.all(np.sign(lam) == np.sign(mu))
    np.testing.assert_allclose(friction(lam, tyre), mu, rtol=1e-10, atol=1e-12)
    # and monotone: more friction asks for more slip
    assert np.all(np.diff(lam) > 0)


@pytest.mark.parametrize("tyre", TYRES)
@pytest.mark.parametrize("factor", [1.0, 1.0 + 1e-12, 1.1, 2.0, 100.0])
def test_demand_at_or_above_peak_maps_to_peak_slip(tyre: TyreParams, factor: float) -> None:
    assert slip_for_friction(factor * tyre.D, tyre) == pytest.approx(tyre.peak_slip, rel=1e-12)
    assert slip_for_friction(-factor * tyre.D, tyre) == pytest.approx(-tyre.peak_slip, rel=1e-12)


def test_inverse_works_elementwise_on_arrays() -> None:
    mu = np.array([[0.0, 0.45], [0.9, 5.0]])
    lam = slip_for_friction(mu, TABLE1)
    assert lam.shape == (2, 2)
    assert lam[0, 0] == 0.0
    assert lam[1, 0] == pytest.approx(TABLE1.peak_slip)
    assert lam[1, 1] == pytest.approx(TABLE1.peak_slip)
    assert friction(lam[0, 1], TABLE1) == pytest.approx(0.45, rel=1e-12)
