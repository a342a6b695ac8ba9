"""Tests of aeb.actuator (first-order brake torque lag) on its own, open loop on the plant, and in the ego."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from tests.support import stops

from aeb.actuator import BrakeLag
from aeb.integrator import backward_euler_step
from aeb.params import ActuatorParams, EgoConfig, ModelParams, TyreParams, VehicleParams
from aeb.vehicle import EgoState, Plant

G = 9.81
D = 0.9
V0 = 100 / 3.6
H = 1e-3
OUTER = 0.01


# --------------------------------------------------------------------------------------
# the lag on its own


@pytest.mark.parametrize("tau", [0.01, 0.05, 0.1, 0.25])
def test_step_response_reaches_63_percent_after_tau(tau: float) -> None:
    lag = BrakeLag(tau, 2, H)
    cmd = np.array([[1000.0, 400.0], [3000.0, 0.0]])
    out = [lag.apply(cmd) for _ in range(int(round(3 * tau / H)))]
    k = int(round(tau / H))
    np.testing.assert_allclose(out[k - 1], cmd * (1 - math.exp(-1)), rtol=1e-12)  # 63.2 % at t = tau
    np.testing.assert_allclose(out[2 * k - 1], cmd * (1 - math.exp(-2)), rtol=1e-12)  # 86.5 % at 2 tau
    np.testing.assert_allclose(out[0], cmd * (1 - math.exp(-H / tau)), rtol=1e-12)
    seq = np.stack(out)
    assert np.all(np.diff(seq, axis=0) >= 0) and np.all(seq <= cmd)  # monotone, no overshoot


def test_discretisation_is_exact_at_any_step() -> None:
    """The same tau with 1 ms or 10 ms steps gives the same torque at the same instants."""
    fine, coarse = BrakeLag(0.05, 1, 1e-3), BrakeLag(0.05, 1, 1e-2)
    cmd = np.array([[2000.0, 800.0]])
    for _ in range(5):
        for _ in range(10):
            a = fine.apply(cmd)
        b = coarse.apply(cmd)
        np.testing.assert_allclose(a, b, rtol=1e-12)


def test_release_decays_with_tau_too() -> None:
    lag = BrakeLag(0.1, 1, H, initial_torque_Nm=3000.0)
    zero = np.zeros((1, 2))
    for _ in range(100):
        out = lag.apply(zero)
    np.testing.assert_allclose(out, 3000.0 * math.exp(-1), rtol=1e-12)


def test_zero_lag_passes_the_command_through_bit_for_bit() -> None:
    lag = BrakeLag(0.0, 3, H, initial_torque_Nm=123.4)
    rng = np.random.default_rng(0)
    for _ in range(50):
        cmd = rng.uniform(0.0, 4000.0, (3, 2))
        out = lag.apply(cmd)
        assert np.array_equal(out, cmd) and out is not cmd


@pytest.mark.parametrize(
    "value, message",
    [
        (-0.01, "ActuatorParams.brake_lag_s = -0.01 is out of range: allowed 0.0 <= ActuatorParams.brake_lag_s <= 1.0"),
        (1.5, "ActuatorParams.brake_lag_s = 1.5 is out of range: allowed 0.0 <= ActuatorParams.brake_lag_s <= 1.0"),
        (float("nan"), "ActuatorParams.brake_lag_s must be finite"),
    ],
)
def test_bad_lag_is_refused_by_name(value: float, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        ActuatorParams(brake_lag_s=value)
    assert ActuatorParams().brake_lag_s == 0.0
    assert ActuatorParams(brake_lag_s=1.0).brake_lag_s == 1.0


# --------------------------------------------------------------------------------------
# open loop on the plant: a lagged torque step costs v0 * tau - a tau^2 / 2 of distance


def open_loop_stop(tau: float) -> float:
    """Stop from 100 km/h with a constant torque that holds 0.95 D on both axles, through the lag."""
    plant = Plant(VehicleParams(), TyreParams(), ModelParams())
    mu = np.full((1, 2), 0.95 * D)
    cmd = plant.normal_loads(mu) * mu * VehicleParams().wheel_radius_m  # the stable side of the peak
    lag = BrakeLag(tau, 1, H)
    s = EgoState.rolling([V0])
    for _ in range(20_000):
        s, info = backward_euler_step(plant, s, lag.apply(cmd), np.zeros((1, 2)), H)
        assert info.converged.all()
        if s.speed_mps[0] == 0.0:
            return float(s.position_m[0])
    raise AssertionError("no stop")


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.2])
def test_open_loop_lag_costs_v_tau(tau: float) -> None:
    """With a(t) = a (1 - exp(-t / tau)) the stop is longer by v0 tau - a tau^2 / 2 (T >> tau).
    Measured: 1.364 m, 2.722 m, 5.374 m against 1.378 m, 2.736 m, 5.388 m (the wheels' own
    slip build-up, a few ms, takes the remaining 14 mm)."""
    a = 0.95 * D * G
    extra = open_loop_stop(tau) - open_loop_stop(0.0)
    assert extra == pytest.approx(V0 * tau - 0.5 * a * tau**2, abs=0.03)


# --------------------------------------------------------------------------------------
# in the ego


def full_braking_stop(controller: str, tau: float):
    """Stop from 100 km/h under permanent full AEB demand (target 0.5 m ahead, as in integrator_test)."""
    dist, _, cols, _ = stops.full_braking_stop(
        EgoConfig(controller=controller, actuator=ActuatorParams(brake_lag_s=tau)), V0, 15.0
    )
    return dist, cols


@pytest.fixture(scope="module")
def smc_stops():
    return {tau: full_braking_stop("smc", tau) for tau in (0.0, 0.05, 0.1)}


def test_zero_lag_applies_the_command(smc_stops) -> None:
    _, cols = smc_stops[0.0]
    for axle in ("front", "rear"):
        np.testing.assert_array_equal(cols[f"brake_torque_{axle}_Nm"], cols[f"brake_torque_cmd_{axle}_Nm"])
    # and the stop is the one integrator_test pins (within 0.3 % of the 43.70 m bound)
    assert smc_stops[0.0][0] == pytest.approx(43.83, abs=0.01)


def test_ego_applies_the_lagged_command(smc_stops) -> None:
    _, cols = smc_stops[0.1]
    gain = 1 - math.exp(-H / 0.1)
    for axle in ("front", "rear"):
        cmd = cols[f"brake_torque_cmd_{axle}_Nm"][:, 0]
        applied = cols[f"brake_torque_{axle}_Nm"][:, 0]
        expect = np.empty_like(cmd)
        prev = 0.0  # brakes released at t = 0
        for k, c in enumerate(cmd):
            prev = prev + gain * (c - prev)
            expect[k] = prev
        np.testing.assert_allclose(applied, expect, rtol=1e-12, atol=1e-9)
        assert not np.array_equal(applied, cmd)


@pytest.mark.parametrize("tau", [0.05, 0.1])
def test_lag_makes_the_smc_stop_longer(tau: float, smc_stops) -> None:
    """Measured: 43.83 m without lag, 46.32 m at 50 ms, 48.80 m at 100 ms: 1.79 v0 tau longer, not
    v0 tau. The SMC's command is not a step: it rises with the slip it measures (from 0.9 kN m
    towards the 3.0 kN m of the peak), so the lag slows its own loop and the build-up to D g takes
    about 1.8 tau."""
    base = smc_stops[0.0][0]
    dist, cols = smc_stops[tau]
    assert dist >= V0**2 / (2 * D * G)
    extra = dist - base
    assert V0 * tau - 0.5 * D * G * tau**2 < extra < 2.5 * V0 * tau  # never better than a lagged step
    # once built up it brakes at the peak again: no cost beyond the build-up
    t = cols["time_s"][:, 0]
    assert cols["ego_accel_mps2"][(t > 1.0) & (t < 2.5), 0].mean() == pytest.approx(-D * G, rel=1e-3)


def test_lag_longer_stop_is_monotone_in_tau(smc_stops) -> None:
    d = [smc_stops[t][0] for t in (0.0, 0.05, 0.1)]
    assert d[0] < d[1] < d[2]


def test_lag_makes_the_lqr_stop_longer() -> None:
    """LQR, 100 ms: 48.99 m against 43.77 m. Its command starts high (3.6 kN m, above the 3.0 kN m
    of the peak), so the build-up is quicker than the SMC's, but the lag destabilises its slip
    loop: the wheels overshoot to locking (17 % of the stop with the front wheel locked)."""
    base = full_braking_stop("lqr", 0.0)[0]
    dist, cols = full_braking_stop("lqr", 0.1)
    assert dist >= V0**2 / (2 * D * G)
    assert 0.0 < dist - base < 2.5 * V0 * 0.1
    assert np.all(cols["brake_torque_front_Nm"] >= 0) and np.all(cols["brake_torque_front_Nm"] <= 4000.0)


@pytest.mark.parametrize("dead_time_s, rate, lag", [(0.02, 3e4, 0.07), (0.005, 0.0, 0.05), (0.03, 1e4, 0.0)])
def test_carried_prediction_is_the_buffer_run_bit_for_bit(dead_time_s, rate, lag):
    """advance_prediction, one step per ego step, gives predicted_state's (T, u) exactly, every step."""
    from aeb.actuator import BrakeActuator, actuator_one, advance_prediction, predicted_state

    h = 1e-3
    ba = BrakeActuator(dead_time_s, rate, lag, 1, h)
    gain = ba.lag_gain
    rng = np.random.default_rng(3)
    for k in range(400):
        slot = k % ba.dead_steps
        expect = predicted_state(0, 0, slot, ba.dead_steps, ba.rate_step_Nm, gain, ba.buffer_Nm, ba.state)
        assert (ba.pred_torque_Nm[0, 0], ba.pred_held_Nm[0, 0]) == expect, k
        c = float(rng.uniform(0.0, 3000.0)) if k % 50 < 30 else 0.0
        actuator_one(0, 0, c, slot, ba.dead_steps, ba.rate_step_Nm, gain, ba.buffer_Nm, ba.state)
        advance_prediction(0, 0, c, ba.rate_step_Nm, gain, ba.state)
