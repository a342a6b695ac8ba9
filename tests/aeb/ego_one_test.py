"""Ego.advance_one (one vehicle, no log: what a traffic run without a trace calls every SUMO step)
against Ego.advance on the same inputs: the same state, outcome and smallest gaps bit for bit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from aeb.ego import Ego
from aeb.params import ActuatorParams, EgoConfig
from aeb.sensor import SensorParams


def _lead(t: float) -> tuple[float, float, float]:
    """A lead 40 m ahead at 20 m/s that brakes at 6 m/s^2 from t = 1 s to rest: (rear bumper [m], speed, accel)."""
    if t < 1.0:
        return 40.0 + 20.0 * t, 20.0, 0.0
    tb = min(t - 1.0, 20.0 / 6.0)
    v = 20.0 - 6.0 * tb
    return 60.0 + 20.0 * tb - 3.0 * tb * tb, v, (-6.0 if v > 0.0 else 0.0)


def _pair(cfg: EgoConfig, outer_s: float, steps: int, driver: bool) -> tuple[Ego, Ego, list, list, int]:
    a = Ego(cfg, 25.0, 0.0, rng=np.random.default_rng(7))
    b = Ego(cfg, 25.0, 0.0, rng=np.random.default_rng(7))
    gaps_a, gaps_b, braked = [], [], 0
    for k in range(steps):
        t = k * outer_s
        lx, lv, la = _lead(t)
        det = lx - float(a.state.position_m[0]) < 150.0
        target = det and (lv < float(a.state.speed_mps[0]) or la < -2.0)
        drv = 27.0 if driver else None
        gaps_a.append(a.advance(outer_s, lx, lv, det, None, lead_accel_mps2=la, driver_speed_mps=drv, target=target)[0])
        gaps_b.append(b.advance_one(outer_s, lx, lv, det, la, math.nan if drv is None else drv, target))
        braked += int(a.has_braked[0])
    return a, b, gaps_a, gaps_b, braked


@pytest.mark.parametrize("step_s", [1e-3, 5e-4])
@pytest.mark.parametrize("controller", ["smc", "lqr", "ttc"])
def test_advance_one_is_advance_bit_for_bit(step_s: float, controller: str) -> None:
    cfg = replace(
        EgoConfig(controller=controller, step_s=step_s),
        sensor=SensorParams(gap_noise_std_m=0.2, speed_noise_std_mps=0.1, latency_s=0.02, dropout_probability=0.05),
        actuator=ActuatorParams(brake_lag_s=0.07, dead_time_s=0.02, torque_rate_limit_Nmps=3e4, feedback_time_s=0.002),
    )
    a, b, ga, gb, braked = _pair(cfg, 0.01, 600, driver=controller != "ttc")
    assert braked > 0, "the lead's braking must have made the AEB brake (else the test shows little)"
    assert ga == gb
    for name in ("position_m", "speed_mps", "wheel_speed_radps"):
        assert np.array_equal(getattr(a.state, name), getattr(b.state, name))
    assert a.outcome.tobytes() == b.outcome.tobytes()
    assert a.outcome_record(0) == pytest.approx(b.outcome_record(0), nan_ok=True, rel=0, abs=0)
    assert np.array_equal(a.last_accel_mps2, b.last_accel_mps2) and a.time_s == b.time_s
    assert a.unconverged_steps[0] == b.unconverged_steps[0]
    assert float(a.state.speed_mps[0]) < 20.0, "the ego must have slowed behind the braking lead"


def test_advance_one_copies_the_state_it_finds_then_advances_it_in_place() -> None:
    e = Ego(EgoConfig(), 20.0, 0.0)
    s0 = e.state
    x0 = s0.position_m.copy()
    e.advance_one(0.01, 100.0, 20.0, True)
    s1 = e.state
    assert s1 is not s0 and np.array_equal(s0.position_m, x0)  # the state found is left as it was
    assert s1.position_m[0] == pytest.approx(0.2, abs=1e-3)  # 20 m/s for 10 ms
    e.advance_one(0.01, 100.0, 20.0, True)
    assert e.state is s1 and s1.position_m[0] == pytest.approx(0.4, abs=1e-3)  # then in place
    # a state put in by hand is taken as it is (copied) at the next call
    from aeb.vehicle import EgoState

    e.state = EgoState(np.array([5.0]), np.array([10.0]), np.array([[10.0 / 0.3, 10.0 / 0.3]]))
    e.advance_one(0.01, 100.0, 20.0, True)
    assert e.state.position_m[0] == pytest.approx(5.1, abs=1e-3)


def test_advance_one_takes_one_vehicle_only() -> None:
    e = Ego(EgoConfig(), np.array([20.0, 25.0]), 0.0)
    with pytest.raises(ValueError, match="one vehicle"):
        e.advance_one(0.01, 100.0, 20.0, True)
