"""Tests of aeb.vehicle: load transfer (eq. 2.1.4-2.1.5), slip (eq. 2.1.2), forces and their Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from aeb.integrator import residual

from aeb.params import ModelParams, TyreParams, VehicleParams
from aeb.vehicle import EgoState, Plant

VEH = VehicleParams()
PLANT = Plant(VEH, TyreParams(), ModelParams())
MG = VEH.mass_kg * VEH.g_mps2

rng = np.random.default_rng(20240611)
RANDOM_MU = rng.uniform(-0.9, 0.9, size=(200, 2))


def test_normal_loads_sum_to_weight_for_arbitrary_frictions() -> None:
    fz = PLANT.normal_loads(RANDOM_MU)
    np.testing.assert_allclose(fz.sum(axis=1), MG, rtol=1e-12)
    assert np.all(fz > 0)


def test_normal_loads_satisfy_pitch_moment_balance() -> None:
    """F_fz L = m g l_r + h (mu_f F_fz + mu_r F_rz): moments about the rear contact patch."""
    fz = PLANT.normal_loads(RANDOM_MU)
    lhs = fz[:, 0] * VEH.wheelbase_m
    rhs = MG * VEH.lr_m + VEH.h_m * (RANDOM_MU[:, 0] * fz[:, 0] + RANDOM_MU[:, 1] * fz[:, 1])
    np.testing.assert_allclose(lhs, rhs, rtol=1e-12)


@pytest.mark.parametrize(
    "mu, front_kN, rear_kN",
    [
        (0.0, 8.2, 5.7),  # static (field notes)
        (0.9, 11.0, 2.9),  # full braking at the peak (field notes)
    ],
)
def test_axle_loads_match_field_notes(mu: float, front_kN: float, rear_kN: float) -> None:
    fz = PLANT.normal_loads(np.array([[mu, mu]]))[0]
    assert fz[0] / 1e3 == pytest.approx(front_kN, abs=0.05)
    assert fz[1] / 1e3 == pytest.approx(rear_kN, abs=0.05)


def test_static_loads_are_the_lever_rule() -> None:
    fz = PLANT.normal_loads(np.zeros((1, 2)))[0]
    assert fz[0] == pytest.approx(MG * VEH.lr_m / VEH.wheelbase_m, rel=1e-12)
    assert fz[1] == pytest.approx(MG * VEH.lf_m / VEH.wheelbase_m, rel=1e-12)


@pytest.mark.parametrize("mu", [0.1, 0.5, 0.9])
def test_braking_shifts_load_forward_and_driving_backward(mu: float) -> None:
    static = PLANT.normal_loads(np.zeros((1, 2)))[0]
    braking = PLANT.normal_loads(np.array([[mu, mu]]))[0]
    driving = PLANT.normal_loads(np.array([[-mu, -mu]]))[0]
    assert braking[0] > static[0] > driving[0]
    # equal frictions: the transfer is exactly m g mu h / L
    assert braking[0] - static[0] == pytest.approx(MG * mu * VEH.h_m / VEH.wheelbase_m, rel=1e-12)


@pytest.mark.parametrize(
    "speed, slip", [(30.0, 0.0), (20.0, 0.1), (10.0, 0.0722), (5.0, 1.0), (1.0, 0.5), (25.0, -0.05)]
)
def test_slip_definition_above_the_floor(speed: float, slip: float) -> None:
    R = VEH.wheel_radius_m
    omega = speed * (1 - slip) / R
    lam = PLANT.slip(np.array([speed]), np.array([[omega, omega]]))
    np.testing.assert_allclose(lam, slip, rtol=0, atol=1e-12)


@pytest.mark.parametrize("speed", [0.0, 1e-6, 0.1, 0.3, 0.49])
def test_slip_denominator_is_floored_at_low_speed(speed: float) -> None:
    floor = ModelParams().slip_speed_floor_mps
    lam = PLANT.slip(np.array([speed]), np.array([[0.0, speed / VEH.wheel_radius_m]]))
    # locked front wheel: (V - 0)/max(V, floor) = V/floor, finite and below 1; rear free rolling: 0
    assert lam[0, 0] == pytest.approx(speed / floor, rel=1e-12, abs=1e-15)
    assert lam[0, 0] < 1.0
    assert lam[0, 1] == pytest.approx(0.0, abs=1e-15)
    assert np.all(np.isfinite(lam))


def test_forces_are_mu_times_load_and_decelerate() -> None:
    state = EgoState.rolling([20.0, 20.0])
    state.wheel_speed_radps[1] *= 0.95  # second car braking at 5 % slip
    ty = PLANT.tyres(state.speed_mps, state.wheel_speed_radps)
    np.testing.assert_allclose(ty.force_N, ty.mu * ty.normal_load_N)
    acc = PLANT.acceleration(ty.force_N)
    assert acc[0] == pytest.approx(0.0, abs=1e-12)
    assert acc[1] < 0
    assert acc[1] == pytest.approx(-ty.force_N[1].sum() / VEH.mass_kg)


def test_peak_slip_on_both_axles_decelerates_at_exactly_D_g() -> None:
    lam = TyreParams().peak_slip
    v = np.array([27.0])
    w = np.full((1, 2), 27.0 * (1 - lam) / VEH.wheel_radius_m)
    acc = PLANT.acceleration(PLANT.tyres(v, w).force_N)
    assert acc[0] == pytest.approx(-0.9 * 9.81, rel=1e-12)


JAC_CASES = [
    (27.0, 0.05, 0.02),  # braking, front more
    (15.0, 0.0722, 0.0722),  # at the peak
    (10.0, 0.3, 0.01),  # front past the peak
    (5.0, -0.03, -0.03),  # driving
    (0.3, 0.4, 0.1),  # below the slip floor
    (2.0, 1.0, 0.0),  # front locked
]


H = 1e-3  # integration step of the Jacobian tests [s]


def _residual_at(v, wf, wr, start=(20.0, 60.0, 60.0), tb=(500.0, 300.0)):
    """The integrator's backward-Euler residual and Jacobian (the code Newton uses) at (V, omega_f, omega_r),
    for a fixed state at the start of the step and fixed brake torques."""
    p, t, mp = VEH, TyreParams(), ModelParams()
    out = residual(
        v,
        wf,
        wr,
        start[0],
        start[1],
        start[2],
        tb[0],
        tb[1],
        0.0,
        0.0,
        H,
        p.mass_kg,
        p.g_mps2,
        p.lr_m,
        p.wheelbase_m,
        p.h_m,
        p.wheel_radius_m,
        p.wheel_inertia_kgm2,
        t.B,
        t.C,
        t.D,
        mp.slip_speed_floor_mps,
    )
    return np.array(out[:3]), np.array(out[3:12]).reshape(3, 3)


@pytest.mark.parametrize("speed, slip_f, slip_r", JAC_CASES)
def test_newton_jacobian_matches_finite_differences(speed: float, slip_f: float, slip_r: float) -> None:
    """The analytic Jacobian of the integrator's residual (load transfer included) equals finite differences."""
    R = VEH.wheel_radius_m
    den = max(speed, ModelParams().slip_speed_floor_mps)
    y = np.array([speed, (speed - slip_f * den) / R, (speed - slip_r * den) / R])
    _, jac = _residual_at(*y)
    for j in range(3):
        d = 1e-6 * max(abs(y[j]), 1.0)
        if j > 0 and y[j] - d < 0:  # a locked wheel: one-sided difference, omega stays >= 0
            yp, ym = y.copy(), y.copy()
            yp[j] += d
            fd = (_residual_at(*yp)[0] - _residual_at(*ym)[0]) / d
        else:
            yp, ym = y.copy(), y.copy()
            yp[j] += d
            ym[j] -= d
            fd = (_residual_at(*yp)[0] - _residual_at(*ym)[0]) / (2 * d)
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-6)


def test_load_transfer_couples_the_axles_in_the_jacobian() -> None:
    """The rear residual depends on the front wheel speed only through the load transfer."""
    _, jac = _residual_at(20.0, 20.0 * 0.95 / 0.3, 20.0 * 0.97 / 0.3)
    # slowing the front wheel raises front friction, moves load forward, lowers the rear force:
    # dF_r/domega_f > 0, and the rear wheel row is r2 = omega_r - ... - h/J (F_r R ...)
    assert jac[2, 1] != 0.0
    assert jac[2, 1] < 0


def test_rolling_state_has_zero_slip() -> None:
    s = EgoState.rolling([0.0, 10.0, 33.0], position_m=5.0)
    assert s.n == 3
    np.testing.assert_allclose(s.position_m, 5.0)
    np.testing.assert_allclose(PLANT.slip(s.speed_mps, s.wheel_speed_radps), 0.0, atol=1e-15)


@pytest.mark.parametrize(
    "vehicle_kw, tyre_kw",
    [
        ({}, {"D": 2.0}),  # default car, the highest D that TyreParams allows
        ({"h_m": 1.3}, {}),  # tall vehicle (van-like CoG height) on Table 1 tyres
    ],
    ids=["D=2.0", "h=1.3m"],
)
def test_accepted_parameters_never_give_negative_axle_loads(vehicle_kw: dict, tyre_kw: dict) -> None:
    """Either the combination is refused where it enters, or the loads stay physical (>= 0)."""
    try:
        vehicle, tyre = VehicleParams(**vehicle_kw), TyreParams(**tyre_kw)
        plant = Plant(vehicle, tyre, ModelParams())
    except ValueError:
        return  # refused at construction: acceptable fix
    mu = np.array([[tyre.D, tyre.D], [tyre.D, 0.0], [0.0, tyre.D]])
    assert np.all(plant.normal_loads(mu) >= 0.0)
