"""Tests of aeb.road: friction presets, their adaptation from the cited source, and stops on each surface.

The stops use the real ego (plant + AEB + integrator) under permanent full braking
demand: the leader is a target that always sits 0.5 m in front of the ego bumper, below
the braking threshold (>= the 1 m margin) at every speed, so the AEB brakes all the way
to standstill. (A target 1.5 m ahead would not do: below about 3 m/s on a dry road
v^2 / (2 mu g) + 1 m drops under 1.5 m and the supervisor releases.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.support import stops

from aeb.params import EgoConfig, TyreParams
from aeb.road import (
    FRICTION_PRESETS,
    MATHWORKS_MAGIC_FORMULA,
    adapt_magic_formula,
    friction_preset,
    magic_formula_with_e,
)
from aeb.switching import CRUISE
from aeb.tyre import friction

G = 9.81
OUTER = 0.01
SOURCE_OF = {"wet": "wet tarmac", "snow": "snow", "ice": "ice"}
SLIP = np.linspace(1e-5, 1.0, 200_001)  # dense slip grid for measuring curves


def source_curve(name: str) -> np.ndarray:
    B, C, D, E = MATHWORKS_MAGIC_FORMULA[name]
    x = B * SLIP
    return D * np.sin(C * np.arctan(x - E * (x - np.arctan(x))))


def bound_m(v0: float, tyre: TyreParams) -> float:
    """Shortest possible stop, both axles at the friction peak: v^2 / (2 D g) [m]."""
    return v0**2 / (2 * tyre.D * G)


def full_braking_stop(config: EgoConfig, v0: float, max_time_s: float = 40.0):
    """Stop from ``v0`` under permanent full AEB demand; returns (distance, time, recorder columns)."""
    return stops.full_braking_stop(config, v0, max_time_s)[:3]


# speeds per preset: 100 km/h where it is quick, 50 km/h on snow and ice (131 m and 393 m from 100 km/h)
STOP_SPEED_MPS = {"dry": 100 / 3.6, "wet": 100 / 3.6, "snow": 50 / 3.6, "ice": 50 / 3.6}


@pytest.fixture(scope="module")
def preset_stops():
    return {
        name: full_braking_stop(EgoConfig(tyre=friction_preset(name)), STOP_SPEED_MPS[name])
        for name in FRICTION_PRESETS
    }


# --------------------------------------------------------------------------------------
# the presets themselves


def test_names_and_dry_is_exactly_table_1() -> None:
    assert list(FRICTION_PRESETS) == ["dry", "wet", "snow", "ice"]
    dry = friction_preset("dry")
    assert (dry.B, dry.C, dry.D) == (24.0, 1.5, 0.9)
    assert dry == TyreParams()  # the paper's case, the package default


def test_peak_friction_values_as_cited_and_ordered() -> None:
    # D: the paper's 0.9 for dry; the source's 0.82, 0.3, 0.1 for wet tarmac, snow, ice
    assert [friction_preset(n).D for n in ("dry", "wet", "snow", "ice")] == [0.9, 0.82, 0.3, 0.1]
    for name in ("wet", "snow", "ice"):
        assert friction_preset(name).D == MATHWORKS_MAGIC_FORMULA[SOURCE_OF[name]][2]
    # measured on the curve of eq. (2.1.3), not read off the parameter
    peaks = [float(friction(SLIP, friction_preset(n)).max()) for n in ("dry", "wet", "snow", "ice")]
    assert peaks[0] > peaks[1] > peaks[2] > peaks[3] > 0
    for name, peak in zip(("dry", "wet", "snow", "ice"), peaks):
        assert peak == pytest.approx(friction_preset(name).D, rel=1e-8)


@pytest.mark.parametrize("name", ["wet", "snow", "ice"])
def test_adapted_set_keeps_the_sources_peak_slip_and_locked_friction(name: str) -> None:
    src = source_curve(SOURCE_OF[name])
    ours = friction(SLIP, friction_preset(name))
    # peak friction and the slip where it sits
    assert ours.max() == pytest.approx(src.max(), rel=1e-6)
    assert SLIP[ours.argmax()] == pytest.approx(SLIP[src.argmax()], rel=2e-3)
    assert friction_preset(name).peak_slip == pytest.approx(SLIP[src.argmax()], rel=2e-3)
    # locked wheel (slip 1)
    assert ours[-1] == pytest.approx(src[-1], rel=1e-3)
    # the two curves are close everywhere, not only at the three points imposed (relative to the peak)
    assert np.max(np.abs(ours - src)) / src.max() < 0.05  # measured 0.034 wet, 0.041 snow, 0.038 ice


@pytest.mark.parametrize("name", ["wet", "snow", "ice"])
def test_stored_set_is_the_adaptation_rounded(name: str) -> None:
    exact = adapt_magic_formula(*MATHWORKS_MAGIC_FORMULA[SOURCE_OF[name]])
    stored = friction_preset(name)
    assert stored.D == exact.D
    assert stored.B == pytest.approx(exact.B, rel=5e-4)
    assert stored.C == pytest.approx(exact.C, abs=5e-5)


def test_adaptation_maps_an_e_free_set_onto_itself() -> None:
    t = adapt_magic_formula(10.0, 1.2, 1.0, 0.0)
    assert (t.B, t.C, t.D) == pytest.approx((10.0, 1.2, 1.0), rel=1e-6)
    assert magic_formula_with_e(0.3, 10.0, 1.2, 1.0, 0.0) == pytest.approx(float(friction(0.3, t)), rel=1e-6)


def test_adaptation_refuses_a_curve_without_interior_peak() -> None:
    # B = 1, C = 1.9, E = 0: the peak would be beyond slip 1, so mu(1) is the peak: no 1 < C < 2 fits
    with pytest.raises(ValueError, match="no 1 < C < 2"):
        adapt_magic_formula(1.0, 1.9, 1.0, 0.0)


@pytest.mark.parametrize("name", ["gravel", "Dry", "", None])
def test_unknown_preset_is_refused_with_the_allowed_names(name) -> None:
    with pytest.raises(ValueError, match=r"unknown road friction preset .*allowed 'dry', 'wet', 'snow', 'ice'"):
        friction_preset(name)


# --------------------------------------------------------------------------------------
# closed-loop stops on each surface


@pytest.mark.parametrize("name", list(FRICTION_PRESETS))
def test_stop_on_each_preset_never_beats_its_friction_bound(name: str, preset_stops) -> None:
    tyre = friction_preset(name)
    v0 = STOP_SPEED_MPS[name]
    dist, t, cols = preset_stops[name]
    bound = bound_m(v0, tyre)
    assert dist >= bound
    assert dist <= 1.02 * bound  # the slip controller holds the (surface's own) peak
    assert t == pytest.approx(v0 / (tyre.D * G), rel=0.05)
    # the deceleration never exceeds D g, except at the one step where the integrator puts the car
    # exactly at rest once it is below 1 mm/s (ModelParams.rest_speed_mps): that step shows about
    # 1e-3 m/s / 1 ms = 1 m/s^2, which is more than D g = 0.98 m/s^2 on ice
    accel = cols["ego_accel_mps2"][:, 0]
    v = cols["ego_speed_mps"][:, 0]
    snap = (v > 0) & (v < 2e-3) & np.isclose(v + accel * 1e-3, 0.0, rtol=0, atol=1e-15)
    assert snap.sum() <= 1
    assert accel[~snap].min() >= -tyre.D * G * (1 + 1e-9)
    assert not np.any(cols["mode"] == CRUISE)
    # the slip target is the surface's own peak slip (first emergency phase)
    slip_ref = cols["slip_ref_front"][:, 0]
    assert np.nanmax(slip_ref) == pytest.approx(tyre.peak_slip, rel=1e-9)


def test_stopping_distances_ordered_by_surface(preset_stops) -> None:
    # at one speed (50 km/h) the order of the stops is the order of the peak frictions
    v0 = 50 / 3.6
    dry = full_braking_stop(EgoConfig(tyre=friction_preset("dry")), v0)[0]
    wet = full_braking_stop(EgoConfig(tyre=friction_preset("wet")), v0)[0]
    assert dry < wet < preset_stops["snow"][0] < preset_stops["ice"][0]


def test_controller_that_assumes_dry_on_ice_still_stops_but_later(preset_stops) -> None:
    """The controller believes Table 1 (D = 0.9, peak slip 0.072) on the ice preset (D = 0.1, peak slip 0.39).

    Measured (SMC, 50 km/h): 100.5 m against 98.8 m with the right friction estimate and
    the 98.3 m bound; the model-based equivalent torque of the SMC is about nine times too
    large, so the wheels lock for about a third of the stop (mu(1) = 0.096 on ice, close
    to the peak, which is why the loss is small). From 100 km/h: 412.7 m against 393.8 m.
    """
    ice = friction_preset("ice")
    v0 = STOP_SPEED_MPS["ice"]
    dist, _, cols = full_braking_stop(EgoConfig(tyre=ice, controller_tyre=friction_preset("dry")), v0)
    matched = preset_stops["ice"][0]
    assert dist >= bound_m(v0, ice)
    assert dist > matched
    # it aims at the dry peak slip, not at the ice's
    assert np.nanmax(cols["slip_ref_front"]) == pytest.approx(TyreParams().peak_slip, rel=1e-9)
    # and stays within 5 % of what sliding on locked wheels would give (better here, worse from 100 km/h)
    locked = v0**2 / (2 * float(friction(1.0, ice)) * G)
    assert dist < 1.05 * locked


@pytest.mark.slow
def test_lqr_that_assumes_dry_on_ice_stops_much_later() -> None:
    """LQR tracks the dry peak slip 0.072 well, but on ice that slip gives only mu = 0.056:
    measured 127.4 m from 50 km/h, 30 % beyond the bound (98.3 m) and beyond locked wheels (102.3 m)."""
    ice = friction_preset("ice")
    v0 = 50 / 3.6
    dist = full_braking_stop(EgoConfig(tyre=ice, controller_tyre=friction_preset("dry"), controller="lqr"), v0)[0]
    matched = full_braking_stop(EgoConfig(tyre=ice, controller="lqr"), v0)[0]
    assert dist >= bound_m(v0, ice)
    assert dist > 1.1 * matched


def test_bound_values_from_100_kmh() -> None:
    v0 = 100 / 3.6
    got = [bound_m(v0, friction_preset(n)) for n in ("dry", "wet", "snow", "ice")]
    assert got == pytest.approx([43.70, 47.96, 131.09, 393.27], abs=0.01)
    assert math.isclose(got[0], 43.697, abs_tol=1e-3)
