"""Tests of the low-level slip controllers: SMC (eq. 2.2.2.3-2.2.2.12) and gain-scheduled LQR (2.2.3)."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from aeb.ego import Ego
from aeb.integrator import backward_euler_step
from aeb.params import EgoConfig, LQRParams, ModelParams, SMCParams, TyreParams, VehicleParams
from aeb.recorder import Recorder
from aeb.slip_lqr import GainSchedule, axle_mass_kg, linearisation, lqr_gain
from aeb.slip_smc import smc_brake_torque, switching_term
from aeb.switching import EMERGENCY
from aeb.tyre import friction
from aeb.vehicle import EgoState, Plant

VEH = VehicleParams()
TYRE = TyreParams()
LQR = LQRParams()
SMC = SMCParams()
G = VEH.g_mps2
PLANT = Plant(VEH, TYRE, ModelParams())


def emergency_run(controller: str):
    """Full AEB demand from 100 km/h (the target sits 0.5 m ahead and moves with the ego)."""
    ego = Ego(EgoConfig(controller=controller), 100 / 3.6)
    rec = Recorder()
    for _ in range(400):
        s = ego.state
        ego.advance(0.01, s.position_m + 0.5, s.speed_mps, True, recorder=rec)
        if ego.state.speed_mps[0] == 0.0:
            break
    return rec.columns()


def relative_slip_errors(cols, after_s: float = 0.05):
    sel = (cols["mode"][:, 0] == EMERGENCY) & (cols["time_s"][:, 0] >= after_s)
    assert sel.sum() > 2000  # most of the 2.7 s above 4 m/s
    out = []
    for axle in ("front", "rear"):
        ref = cols[f"slip_ref_{axle}"][sel, 0]
        np.testing.assert_allclose(ref, TYRE.peak_slip, rtol=1e-12)  # full demand: the friction peak
        out.append(np.abs(cols[f"slip_{axle}"][sel, 0] - ref) / ref)
    return out


@pytest.fixture(scope="module")
def smc_run():
    return emergency_run("smc")


@pytest.fixture(scope="module")
def lqr_run():
    return emergency_run("lqr")


# ---------------------------------------------------------------------------- SMC


def test_smc_tracks_peak_slip_within_1_percent_after_50_ms(smc_run) -> None:
    for err in relative_slip_errors(smc_run):
        assert err.max() < 0.01


def test_smc_starts_from_zero_slip_and_needs_the_transient(smc_run) -> None:
    """At t = 0 the wheels roll freely: the error is 100 %; the 50 ms allowance is really used."""
    err0 = abs(smc_run["slip_front"][0, 0] - smc_run["slip_ref_front"][0, 0]) / TYRE.peak_slip
    assert err0 == pytest.approx(1.0)


@pytest.mark.parametrize("speed", [4.5, 10.0, 27.8])
def test_switching_term_is_piecewise_as_eq_2_2_2_12(speed: float) -> None:
    s = np.array([[-5.0, -1.0], [-0.999, -0.3], [0.0, 1e-3], [0.5, 0.999], [1.0, 7.0]])
    v = np.full(s.shape[0], speed)
    ts = switching_term(s, v, SMC, VEH)
    sat = SMC.eta * VEH.wheel_inertia_kgm2 * speed / VEH.wheel_radius_m
    expected = np.where(s >= 1, sat, np.where(s <= -1, -sat, sat * SMC.a * s))
    np.testing.assert_allclose(ts, expected, rtol=1e-14, atol=0)
    assert ts[0, 0] == pytest.approx(-sat) and ts[4, 1] == pytest.approx(sat)  # saturated outside |s| >= 1
    assert ts[2, 0] == 0.0


@pytest.mark.parametrize("a", [0.5, 1.0, 3.0])
def test_switching_term_linear_zone_slope_is_a(a: float) -> None:
    p = SMCParams(eta=100.0, a=a)
    s = np.linspace(-0.9, 0.9, 19)[:, None].repeat(2, axis=1)
    ts = switching_term(s, np.full(19, 20.0), p, VEH)
    gain = 100.0 * VEH.wheel_inertia_kgm2 * 20.0 / VEH.wheel_radius_m
    np.testing.assert_allclose(np.diff(ts[:, 0]) / np.diff(s[:, 0]), gain * a, rtol=1e-10)


def _state_at_slip(speed: float, slip: float) -> EgoState:
    w = np.full((1, 2), speed * (1 - slip) / VEH.wheel_radius_m)
    return EgoState(np.zeros(1), np.array([speed]), w)


@pytest.mark.parametrize("speed", [6.0, 15.0, 27.0])
@pytest.mark.parametrize("slip", [0.02, 0.05, 0.0722])
def test_equivalent_control_holds_the_slip(speed: float, slip: float) -> None:
    """On the surface (s = 0) the SMC torque is T_eq, which makes d lambda/dt = 0 in the real plant."""
    st = _state_at_slip(speed, slip)
    ty = PLANT.tyres(st.speed_mps, st.wheel_speed_radps)
    acc = PLANT.acceleration(ty.force_N)
    lam = np.full((1, 2), slip)
    t_eq = smc_brake_torque(lam, lam, st.speed_mps, ty.force_N, acc, SMC, VEH)
    h = 1e-6  # short against the open-loop slip pole (<= 8e3 1/s here), so the step shows the rate itself

    def slip_rate(torque):
        new, _ = backward_euler_step(PLANT, st, torque, np.zeros((1, 2)), h, tol_speed_mps=1e-14)
        return (PLANT.slip(new.speed_mps, new.wheel_speed_radps) - lam) / h

    held = np.abs(slip_rate(t_eq)).max()
    pushed = np.abs(slip_rate(t_eq + 50.0)).min()
    assert held < 0.02 * pushed
    # the predicted rate of eq. (2.2.2.3) for the extra 50 N m: R / (I V) * 50
    assert pushed == pytest.approx(VEH.wheel_radius_m / (VEH.wheel_inertia_kgm2 * speed) * 50.0, rel=0.02)


@pytest.mark.parametrize("ds", [-0.03, -0.005, 0.005, 0.03])
def test_smc_pushes_slip_back_to_the_surface(ds: float) -> None:
    """Slip above the target lowers the brake torque, below it raises it: s ds/dt < 0 (eq. 2.2.2.8)."""
    speed, ref = 20.0, 0.05
    st = _state_at_slip(speed, ref + ds)
    ty = PLANT.tyres(st.speed_mps, st.wheel_speed_radps)
    acc = PLANT.acceleration(ty.force_N)
    torque = smc_brake_torque(ty.slip, np.full((1, 2), ref), st.speed_mps, ty.force_N, acc, SMC, VEH)
    new, _ = backward_euler_step(PLANT, st, torque, np.zeros((1, 2)), 1e-4)
    s_before = ty.slip - ref
    s_after = PLANT.slip(new.speed_mps, new.wheel_speed_radps) - ref
    assert np.all(np.abs(s_after) < np.abs(s_before))
    assert np.all(np.sign(s_after) == np.sign(s_before))  # no overshoot in one 0.1 ms step


# ---------------------------------------------------------------------------- LQR


@pytest.fixture(scope="module")
def schedule() -> GainSchedule:
    return GainSchedule(VEH, TYRE, LQR)


def design_Q(C: np.ndarray) -> np.ndarray:
    # as aeb.slip_lqr builds it: q_slip C^T C + diag(q_speed, q_omega), exactly symmetric
    return LQR.q_slip * np.outer(C[0], C[0]) + np.diag([LQR.q_speed, LQR.q_omega])


def test_schedule_grid_is_as_configured(schedule: GainSchedule) -> None:
    np.testing.assert_allclose(schedule.speeds_mps, LQR.schedule_speeds_mps)
    assert schedule.slips.max() == pytest.approx(LQR.max_design_slip_fraction * TYRE.peak_slip)
    assert schedule.slips.max() < TYRE.peak_slip  # never linearised at the peak (A = 0 there)
    assert schedule.gains.shape == (2, schedule.slips.size, schedule.speeds_mps.size, 2)
    assert np.all(np.isfinite(schedule.gains))


@pytest.mark.parametrize("axle", [0, 1])
@pytest.mark.parametrize("j, k", [(0, 0), (2, 5), (5, 3), (5, 13), (3, 18)])
def test_scheduled_gain_equals_control_lqr(schedule: GainSchedule, axle: int, j: int, k: int) -> None:
    lam, v = schedule.slips[j], schedule.speeds_mps[k]
    m_i = axle_mass_kg(float(friction(lam, TYRE)), VEH)[axle]
    A, B, C = linearisation(v, lam, m_i, VEH, TYRE)
    Q = design_Q(C)
    R = np.array([[LQR.r_torque]])
    K, _, _ = control.lqr(A, B, Q, R)
    np.testing.assert_allclose(schedule.gains[axle, j, k], np.asarray(K)[0], rtol=1e-8)
    # independent check: K = R^-1 B^T P from scipy's CARE solver
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(schedule.gains[axle, j, k], (np.linalg.solve(R, B.T @ P))[0], rtol=1e-6)
    np.testing.assert_allclose(lqr_gain(v, lam, m_i, VEH, TYRE, LQR)[0], schedule.gains[axle, j, k], rtol=1e-12)


def test_axle_masses_carry_the_load_transfer() -> None:
    m = axle_mass_kg(0.9, VEH)
    assert m.sum() == pytest.approx(VEH.mass_kg)
    assert m[0] * G == pytest.approx(11.0e3, abs=50)  # front axle load at 0.9 g (field notes)
    assert m[1] * G == pytest.approx(2.9e3, abs=50)


@pytest.mark.parametrize("v, lam, axle", [(30.0, 0.05, 0), (4.0, 0.0686, 1), (12.0, 0.02, 0), (60.0, 0.0686, 0)])
def test_linearisation_matches_finite_differences_of_the_design_model(v: float, lam: float, axle: int) -> None:
    """A of eq. (2.2.3.7) is the Jacobian of eq. (2.2.3.2) in [V, omega]; B = d/dT; C = d lambda."""
    R, J = VEH.wheel_radius_m, VEH.wheel_inertia_kgm2
    m_i = axle_mass_kg(float(friction(lam, TYRE)), VEH)[axle]

    def f(x, T):
        s = 1 - x[1] * R / x[0]
        mu = float(friction(s, TYRE))
        return np.array([-G * mu, (m_i * G * mu * R - T) / J]), s

    x0 = np.array([v, v * (1 - lam) / R])
    A, B, C = linearisation(v, lam, m_i, VEH, TYRE)
    fd_A = np.empty((2, 2))
    fd_C = np.empty(2)
    for c in range(2):
        d = np.zeros(2)
        d[c] = 1e-6 * x0[c]
        (fp, sp), (fm, sm) = f(x0 + d, 0.0), f(x0 - d, 0.0)
        fd_A[:, c] = (fp - fm) / (2 * d[c])
        fd_C[c] = (sp - sm) / (2 * d[c])
    np.testing.assert_allclose(A, fd_A, rtol=1e-5)
    np.testing.assert_allclose(C[0], fd_C, rtol=1e-6)
    np.testing.assert_allclose(B[:, 0], (f(x0, 1.0)[0] - f(x0, 0.0)[0]), rtol=1e-9, atol=1e-12)
    assert np.linalg.det(A) == pytest.approx(0.0, abs=1e-9 * np.abs(A).max() ** 2)  # det A = 0 (field notes)


def test_interpolated_gain_at_grid_points_equals_grid(schedule: GainSchedule) -> None:
    for j, lam in enumerate(schedule.slips):
        for k, v in enumerate(schedule.speeds_mps):
            K = schedule.gain(np.full((1, 2), lam), np.full((1, 2), v))
            np.testing.assert_allclose(K[0], schedule.gains[:, j, k], rtol=1e-12)


def test_interpolated_gain_is_bilinear_between_grid_points(schedule: GainSchedule) -> None:
    j, k = 2, 7
    s = 0.5 * (schedule.slips[j] + schedule.slips[j + 1])
    v = 0.5 * (schedule.speeds_mps[k] + schedule.speeds_mps[k + 1])
    K = schedule.gain(np.full((1, 2), s), np.full((1, 2), v))[0]
    g = schedule.gains
    mean = 0.25 * (g[:, j, k] + g[:, j + 1, k] + g[:, j, k + 1] + g[:, j + 1, k + 1])
    np.testing.assert_allclose(K, mean, rtol=1e-12)
    # outside the grid the gain is held at the edge
    K_hi = schedule.gain(np.full((1, 2), 1.0), np.full((1, 2), 500.0))[0]
    np.testing.assert_allclose(K_hi, g[:, -1, -1], rtol=1e-12)


def test_closed_loop_is_hurwitz_at_every_schedule_point(schedule: GainSchedule) -> None:
    worst = -np.inf
    for axle in (0, 1):
        for j, lam in enumerate(schedule.slips):
            m_i = axle_mass_kg(float(friction(lam, TYRE)), VEH)[axle]
            for k, v in enumerate(schedule.speeds_mps):
                A, B, _ = linearisation(v, lam, m_i, VEH, TYRE)
                eig = np.linalg.eigvals(A - B @ schedule.gains[axle, j, k][None, :])
                worst = max(worst, eig.real.max())
                assert np.all(eig.real < 0), (axle, lam, v, eig)
    assert worst < 0


def test_open_loop_has_the_zero_eigenvalue_the_lqr_removes(schedule: GainSchedule) -> None:
    """Without feedback one eigenvalue of A is 0 (the braking mode); the slip pole is fast and stable."""
    lam, v = schedule.slips[-1], 30.0
    A, _, _ = linearisation(v, lam, axle_mass_kg(float(friction(lam, TYRE)), VEH)[0], VEH, TYRE)
    eig = np.sort(np.linalg.eigvals(A).real)
    assert eig[1] == pytest.approx(0.0, abs=1e-9 * abs(eig[0]))
    assert eig[0] < 0


def test_lqr_tracks_peak_slip_within_5_percent_after_50_ms(lqr_run) -> None:
    for err in relative_slip_errors(lqr_run):
        assert err.max() < 0.05


def test_gain_schedule_is_built_once_per_parameter_set():
    from aeb.params import LQRParams, TyreParams, VehicleParams
    from aeb.slip_lqr import gain_schedule

    a = gain_schedule(VehicleParams(), TyreParams(), LQRParams())
    assert gain_schedule(VehicleParams(), TyreParams(), LQRParams()) is a
    b = gain_schedule(VehicleParams(), TyreParams(D=0.5), LQRParams())
    assert b is not a and not np.array_equal(b.gains, a.gains)
