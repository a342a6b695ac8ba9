"""Tests of the PID speed regulator, eq. (2.2.1.2.1)-(2.2.1.2.5), alone and in the closed loop (CRUISE)."""

from __future__ import annotations

import numpy as np
import pytest

from aeb.ego import Ego
from aeb.params import EgoConfig, PIDParams
from aeb.recorder import Recorder
from aeb.speed_regulator import SpeedRegulator, load_allocation
from aeb.switching import CRUISE
from aeb.vehicle import EgoState

OUTER = 0.01
G, D = 9.81, 0.9


def cruise(ego: Ego, seconds: float, rec: Recorder | None = None) -> None:
    """No leader: the AEB stays in CRUISE and the PID holds the desired speed."""
    for _ in range(int(round(seconds / OUTER))):
        ego.advance(OUTER, 0.0, 0.0, False, recorder=rec)


@pytest.mark.parametrize("v0", [5.0, 20.0, 33.0])
def test_cruise_holds_speed(v0: float) -> None:
    ego = Ego(EgoConfig(), v0)
    rec = Recorder()
    cruise(ego, 2.0, rec)
    c = rec.columns()
    assert np.all(c["mode"] == CRUISE)
    np.testing.assert_allclose(c["ego_speed_mps"], v0, atol=1e-6)
    assert ego.state.position_m[0] == pytest.approx(2.0 * v0, rel=1e-6)


@pytest.mark.parametrize("kick", [-1.0, +0.5])
def test_cruise_recovers_the_desired_speed_after_a_disturbance(kick: float) -> None:
    ego = Ego(EgoConfig(), 20.0)
    cruise(ego, 0.1)
    # a disturbance of the speed with the wheels rolling (e.g. a gust or a bump)
    ego.state = EgoState.rolling(ego.state.speed_mps + kick, ego.state.position_m)
    rec = Recorder()
    cruise(ego, 3.0, rec)
    v = rec.columns()["ego_speed_mps"][:, 0]
    assert ego.controller.regulator.desired_speed_mps[0] == 20.0  # no demand: the set point never moved
    assert v[-1] == pytest.approx(20.0, abs=0.01)
    assert np.max(np.abs(v - 20.0)) <= abs(kick) + 1e-9  # no overshoot beyond the kick


@pytest.mark.parametrize("v_new", [5.0, 25.0])
def test_step_in_desired_speed_converges_without_wild_overshoot(v_new: float) -> None:
    v0 = 20.0
    ego = Ego(EgoConfig(), v0)
    cruise(ego, 0.5)
    ego.controller.regulator.desired_speed_mps[:] = v_new
    rec = Recorder()
    cruise(ego, 6.0, rec)
    c = rec.columns()
    v = c["ego_speed_mps"][:, 0]
    step = abs(v_new - v0)
    assert np.all(c["mode"] == CRUISE)
    assert v[-1] == pytest.approx(v_new, abs=0.02)
    overshoot = v_new - v.min() if v_new < v0 else v.max() - v_new
    assert overshoot < 0.1 * step  # measured ~0.14 m/s for a 5 m/s step
    # it moves the right way and gets within 0.1 m/s in a reasonable time
    t = c["time_s"][:, 0] - c["time_s"][0, 0]
    assert np.all(t[np.abs(v - v_new) > 0.1] < 5.0)
    # never beyond the friction limit
    assert np.all(np.abs(c["ego_accel_mps2"]) <= D * G * (1 + 1e-9))
    # only brake when slowing, only drive when speeding up (never both on one axle)
    br = c["brake_torque_front_Nm"] + c["brake_torque_rear_Nm"]
    dr = c["drive_torque_front_Nm"] + c["drive_torque_rear_Nm"]
    assert np.all((br == 0) | (dr == 0))


def test_torque_is_allocated_by_axle_load() -> None:
    """K of eq. (2.2.1.2.4): each axle gets its share of the normal load."""
    ego = Ego(EgoConfig(), 20.0)
    ego.controller.regulator.desired_speed_mps[:] = 17.0
    rec = Recorder()
    cruise(ego, 1.0, rec)
    c = rec.columns()
    braking = c["brake_torque_front_Nm"][:, 0] > 1.0
    assert braking.sum() > 100
    ratio_t = c["brake_torque_front_Nm"][braking, 0] / c["brake_torque_rear_Nm"][braking, 0]
    ratio_n = c["normal_load_front_N"][braking, 0] / c["normal_load_rear_N"][braking, 0]
    np.testing.assert_allclose(ratio_t, ratio_n, rtol=1e-9)


def test_load_allocation_sums_to_one() -> None:
    fz = np.array([[8215.0, 5715.0], [11016.0, 2914.0], [1.0, 1.0]])
    k = load_allocation(fz)
    np.testing.assert_allclose(k.sum(axis=1), 1.0)
    np.testing.assert_allclose(k[2], [0.5, 0.5])
    assert k[1, 0] == pytest.approx(11016.0 / 13930.0)


def test_desired_speed_integrates_the_demand_and_is_held_afterwards() -> None:
    """Eq. (2.2.1.2.1): V_des = V(0) - int |a_desired| dt; between threats the PID holds it."""
    ego = Ego(EgoConfig(), 25.0)
    rec = Recorder()
    lead_x = 30.0  # a slower leader 30 m ahead: inside the 36.4 m threshold at 25 m/s
    for _ in range(400):
        ego.advance(OUTER, lead_x, 15.0, True, recorder=rec)
        lead_x += 15.0 * OUTER
    c = rec.columns()
    braking_time = np.count_nonzero(c["desired_accel_mps2"][:, 0] < 0) * ego.config.step_s
    assert braking_time > 0.1
    v_des = ego.controller.regulator.desired_speed_mps[0]
    assert v_des == pytest.approx(25.0 - D * G * braking_time, rel=1e-9)
    assert np.all(np.diff(c["desired_speed_mps"][:, 0]) <= 0)  # only a demand changes it, and it only lowers it
    assert np.any(c["mode"][:, 0] == CRUISE) and np.any(c["mode"][:, 0] != CRUISE)


# ---- the regulator on its own


def test_inactive_regulator_gives_zero_torque() -> None:
    reg = SpeedRegulator(PIDParams(), np.array([20.0, 20.0]))
    reg.desired_speed_mps[:] = 10.0
    out = reg.torque(np.array([20.0, 20.0]), np.array([False, False]), np.full(2, 1e4), 1e-3)
    np.testing.assert_array_equal(out, 0.0)
    out = reg.torque(np.array([20.0, 20.0]), np.array([True, False]), np.full(2, 1e4), 1e-3)
    assert out[0] < 0 and out[1] == 0.0


def test_first_active_sample_is_proportional_only() -> None:
    """Bumpless start: no derivative kick, integral starts from zero."""
    p = PIDParams()
    reg = SpeedRegulator(p, np.array([20.0]))
    reg.desired_speed_mps[:] = 21.0
    dt = 1e-3
    out = reg.torque(np.array([20.0]), np.array([True]), np.array([1e6]), dt)
    assert out[0] == pytest.approx(p.kp * 1.0 + p.ki * 1.0 * dt, rel=1e-12)


def test_saturation_and_no_windup() -> None:
    p = PIDParams()
    reg = SpeedRegulator(p, np.array([20.0]))
    reg.desired_speed_mps[:] = 30.0
    limit = np.array([500.0])
    dt = 1e-3
    for _ in range(1000):
        out = reg.torque(np.array([20.0]), np.array([True]), limit, dt)
        assert out[0] == 500.0
    assert reg.integral[0] == 0.0  # conditional integration: nothing accumulated while saturated
    # the car then reaches the set point at 2 m/s^2; at zero error the output is not held at the
    # limit by a wound-up integral (a naive integral would hold ~25 m s * ki = 75 kN m here)
    for v in np.linspace(20.0, 30.0, 5001)[1:]:
        out = reg.torque(np.array([v]), np.array([True]), limit, dt)
    assert abs(out[0]) < 0.5 * 500.0
    assert p.ki * reg.integral[0] < 100.0


def test_integral_resets_when_switched_on_again() -> None:
    p = PIDParams()
    reg = SpeedRegulator(p, np.array([20.0]))
    reg.desired_speed_mps[:] = 20.5
    for _ in range(100):
        reg.torque(np.array([20.0]), np.array([True]), np.array([1e6]), 1e-3)
    assert reg.integral[0] > 0
    reg.torque(np.array([20.0]), np.array([False]), np.array([1e6]), 1e-3)
    out = reg.torque(np.array([20.0]), np.array([True]), np.array([1e6]), 1e-3)
    assert reg.integral[0] == pytest.approx(0.5 * 1e-3)
    assert out[0] == pytest.approx(p.kp * 0.5 + p.ki * 0.5e-3, rel=1e-12)


def test_desired_speed_never_goes_below_zero() -> None:
    reg = SpeedRegulator(PIDParams(), np.array([1.0, 10.0]))
    for _ in range(200):
        reg.integrate_desired_speed(np.array([8.829, 0.0]), 1e-3)
    assert reg.desired_speed_mps[0] == 0.0
    assert reg.desired_speed_mps[1] == 10.0
