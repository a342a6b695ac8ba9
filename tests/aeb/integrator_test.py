"""Tests of aeb.integrator (backward Euler with brake stiction) and of full closed-loop stops.

The closed-loop stops use the real ego (plant + AEB + integrator). The leader is a
target that always sits 0.5 m in front of the ego bumper and moves with it, so the
gap (0.5 m) is always below the braking threshold (>= the 1 m margin): the AEB brakes
at full demand all the way to standstill (EMERGENCY above 4 m/s, STOPPING below).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.support import stops

from aeb.ego import Ego
from aeb.integrator import backward_euler_step
from aeb.params import EgoConfig, ModelParams, TyreParams, VehicleParams
from aeb.switching import CRUISE, EMERGENCY, STOPPING
from aeb.tyre import friction
from aeb.vehicle import EgoState, Plant

G = 9.81
D = 0.9
V0 = 100 / 3.6
BOUND_100 = V0**2 / (2 * D * G)  # 43.70 m: both axles at the friction peak all the way
OUTER = 0.01

PLANT = Plant(VehicleParams(), TyreParams(), ModelParams())


def full_braking_stop(controller: str, step_s: float = 1e-3, v0: float = V0, max_time_s: float = 15.0):
    """Stop from ``v0`` under permanent full AEB demand; returns (distance, time, recorder columns, ego)."""
    return stops.full_braking_stop(EgoConfig(controller=controller, step_s=step_s), v0, max_time_s)


@pytest.fixture(scope="module")
def smc_stop():
    return full_braking_stop("smc")


@pytest.fixture(scope="module")
def lqr_stop():
    return full_braking_stop("lqr")


def test_bound_is_43_70_m() -> None:
    assert BOUND_100 == pytest.approx(43.70, abs=0.005)


@pytest.mark.parametrize("which", ["smc_stop", "lqr_stop"])
def test_stop_from_100_kmh_never_beats_the_friction_bound(which: str, request) -> None:
    dist, _, cols, _ = request.getfixturevalue(which)
    assert dist >= BOUND_100
    # the deceleration never exceeds the friction limit D g at any substep
    assert cols["ego_accel_mps2"].min() >= -D * G * (1 + 1e-9)
    # and the braking is never released: emergency, then the stopping brake, no cruise
    mode = cols["mode"][:, 0]
    assert not np.any(mode == CRUISE)
    assert mode[0] == EMERGENCY
    first_stop = np.argmax(mode == STOPPING)
    assert np.all(mode[:first_stop] == EMERGENCY) and np.all(mode[first_stop:] == STOPPING)
    assert cols["ego_speed_mps"][first_stop, 0] <= 4.0 < cols["ego_speed_mps"][first_stop - 1, 0]


@pytest.mark.parametrize("which", ["smc_stop", "lqr_stop"])
def test_stop_from_100_kmh_is_within_2_percent_of_the_bound(which: str, request) -> None:
    dist, t, _, _ = request.getfixturevalue(which)
    assert dist <= 1.02 * BOUND_100
    assert t == pytest.approx(V0 / (D * G), rel=0.03)  # 3.15 s at D g


def test_speed_and_position_monotone_during_stop(smc_stop) -> None:
    _, _, cols, ego = smc_stop
    v = cols["ego_speed_mps"][:, 0]
    x = cols["ego_position_m"][:, 0]
    assert np.all(v >= 0) and np.all(np.diff(v) <= 0)
    assert np.all(np.diff(x) >= 0)
    for k in ("wheel_speed_front_radps", "wheel_speed_rear_radps", "brake_torque_front_Nm", "brake_torque_rear_Nm"):
        assert np.all(np.isfinite(cols[k])) and np.all(cols[k] >= 0)


def test_stopped_ego_stays_at_rest_under_the_stopping_brake() -> None:
    ego = full_braking_stop("smc", v0=10.0)[3]
    x_stop = ego.state.position_m.copy()
    for _ in range(100):  # one more second with the demand still on
        s = ego.state
        ego.advance(OUTER, s.position_m + 0.5, 0.0, True)
        assert ego.state.speed_mps[0] == 0.0
        np.testing.assert_array_equal(ego.state.wheel_speed_radps, 0.0)
        np.testing.assert_array_equal(ego.state.position_m, x_stop)


@pytest.mark.parametrize("v0", [50 / 3.6, 80 / 3.6])
def test_stops_from_other_speeds_respect_the_bound(v0: float) -> None:
    dist = full_braking_stop("smc", v0=v0)[0]
    bound = v0**2 / (2 * D * G)  # 10.92 m at 50 km/h, 27.97 m at 80 km/h
    assert bound <= dist <= 1.02 * bound


def test_smc_stop_converges_with_the_step_size(smc_stop) -> None:
    """1 ms and 0.1 ms substeps (same 10 ms outer step) give the same stop within 1 %."""
    coarse = smc_stop[0]
    fine = full_braking_stop("smc", step_s=1e-4)[0]
    assert fine >= BOUND_100
    assert abs(coarse - fine) / fine < 0.01


@pytest.mark.slow
def test_lqr_stop_converges_with_the_step_size(lqr_stop) -> None:
    coarse = lqr_stop[0]
    fine = full_braking_stop("lqr", step_s=1e-4)[0]
    assert abs(coarse - fine) / fine < 0.01


# --------------------------------------------------------------------------------------
# the integrator on its own


def run_open_loop(state: EgoState, brake, drive, h: float, steps: int, plant: Plant = PLANT):
    """Step with constant torques; return the list of states (start included)."""
    n = state.n
    tb = np.broadcast_to(np.asarray(brake, dtype=float), (n, 2)).copy()
    td = np.broadcast_to(np.asarray(drive, dtype=float), (n, 2)).copy()
    states = [state]
    for _ in range(steps):
        state, info = backward_euler_step(plant, state, tb, td, h)
        assert np.all(info.converged)
        states.append(state)
    return states


@pytest.mark.parametrize("v0", [10.0, 20.0, V0])
@pytest.mark.parametrize("h", [1e-3, 1e-2])
def test_locked_wheels_stop_at_the_sliding_friction(v0: float, h: float) -> None:
    """A brake far above what the tyres can transmit locks both wheels: mu(1) = 0.675 decelerates."""
    state = EgoState.rolling([v0])
    x0 = float(state.position_m[0])
    for _ in range(int(20 / h)):
        state, info = backward_euler_step(PLANT, state, np.full((1, 2), 1e5), np.zeros((1, 2)), h)
        assert np.all(np.isfinite(state.speed_mps)) and state.speed_mps[0] >= 0
        if state.speed_mps[0] == 0.0:
            break
    assert state.speed_mps[0] == 0.0
    np.testing.assert_array_equal(state.wheel_speed_radps, 0.0)
    assert np.all(info.locked)
    dist = float(state.position_m[0]) - x0
    mu_locked = float(friction(1.0, PLANT.tyre))
    assert dist == pytest.approx(v0**2 / (2 * G * mu_locked), rel=0.02)
    assert dist >= v0**2 / (2 * D * G)


def test_locked_wheel_deceleration_is_mu_locked_g() -> None:
    state = EgoState.rolling([20.0])
    states = run_open_loop(state, 1e5, 0.0, 1e-3, 200)
    v = np.array([s.speed_mps[0] for s in states])
    acc = np.diff(v[50:]) / 1e-3
    np.testing.assert_allclose(acc, -float(friction(1.0, PLANT.tyre)) * G, rtol=1e-6)


@pytest.mark.parametrize("brake", [1.0, 100.0, 4000.0, 1e6])
def test_at_rest_with_brake_stays_exactly_at_rest(brake: float) -> None:
    state = EgoState(np.array([12.5]), np.zeros(1), np.zeros((1, 2)))
    for s in run_open_loop(state, brake, 0.0, 1e-3, 2000):
        assert s.speed_mps[0] == 0.0
        assert s.position_m[0] == 12.5
        np.testing.assert_array_equal(s.wheel_speed_radps, 0.0)


def test_at_rest_with_brake_stronger_than_drive_is_held() -> None:
    state = EgoState(np.zeros(1), np.zeros(1), np.zeros((1, 2)))
    for s in run_open_loop(state, 1000.0, 500.0, 1e-3, 500):
        assert s.speed_mps[0] == 0.0 and s.position_m[0] == 0.0
        np.testing.assert_array_equal(s.wheel_speed_radps, 0.0)


@pytest.mark.parametrize("drive", [10.0, 300.0, 2000.0])
def test_at_rest_with_drive_torque_moves_forward_never_backward(drive: float) -> None:
    state = EgoState(np.zeros(1), np.zeros(1), np.zeros((1, 2)))
    states = run_open_loop(state, 0.0, drive, 1e-3, 1000)
    v = np.array([s.speed_mps[0] for s in states])
    x = np.array([s.position_m[0] for s in states])
    w = np.array([s.wheel_speed_radps[0] for s in states])
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(x)) and np.all(np.isfinite(w))
    assert np.all(v >= 0) and np.all(np.diff(v) >= 0) and np.all(np.diff(x) >= 0)
    assert v[-1] > 0 and x[-1] > 0
    assert np.all(w >= 0)
    # after 1 s the car is no faster than the total drive force 2 T / R could make it (wheel inertia only slows it)
    assert v[-1] <= 2 * drive / PLANT.vehicle.wheel_radius_m / PLANT.vehicle.mass_kg * 1.0


MIXED = [
    # (speed, omega_f, omega_r, brake_f, brake_r, drive_f, drive_r)
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # at rest, nothing
    (0.0, 0.0, 0.0, 500.0, 500.0, 0.0, 0.0),  # at rest, braked
    (0.0, 0.0, 0.0, 0.0, 0.0, 800.0, 0.0),  # at rest, front drive
    (1e-9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # tiny speed, locked
    (1e-6, 1e-6 / 0.3, 1e-6 / 0.3, 100.0, 100.0, 0.0, 0.0),
    (1e-4, 0.0, 1e-4 / 0.3, 0.0, 3000.0, 0.0, 0.0),
    (0.2, 0.0, 0.0, 4000.0, 4000.0, 0.0, 0.0),  # below the slip floor, locked
    (0.2, 2.0, 0.2 / 0.3, 0.0, 0.0, 0.0, 0.0),  # wheel spinning faster than the road
    (0.49, 0.49 / 0.3, 0.49 / 0.3, 2000.0, 0.0, 0.0, 1000.0),
    (4.0, 10.0, 13.3, 3000.0, 800.0, 0.0, 0.0),
    (27.0, 90.0, 90.0, 4000.0, 4000.0, 0.0, 0.0),
    (30.0, 100.0, 100.0, 0.0, 0.0, 2000.0, 2000.0),
    (35.0, 0.0, 0.0, 1e6, 1e6, 0.0, 0.0),  # locked at speed
]


def mixed_batch():
    a = np.array(MIXED, dtype=float)
    state = EgoState(np.arange(a.shape[0], dtype=float), a[:, 0].copy(), a[:, 1:3].copy())
    return state, a[:, 3:5].copy(), a[:, 5:7].copy()


@pytest.mark.parametrize("h", [1e-4, 1e-3, 1e-2])
def test_mixed_batch_stays_finite_and_never_reverses(h: float) -> None:
    state, tb, td = mixed_batch()
    for _ in range(int(round(0.5 / h))):
        new, info = backward_euler_step(PLANT, state, tb, td, h)
        assert np.all(np.isfinite(new.speed_mps)) and np.all(np.isfinite(new.wheel_speed_radps))
        assert np.all(np.isfinite(new.position_m))
        assert np.all(new.speed_mps >= 0) and np.all(new.wheel_speed_radps >= 0)
        assert np.all(new.position_m >= state.position_m)
        assert np.all(info.converged)
        state = new
    # nothing driving, something braking, below 1 m/s: every such car has come to rest within 0.5 s
    braked_only = (tb.sum(axis=1) > 0) & (td.sum(axis=1) == 0) & (np.array(MIXED)[:, 0] < 1)
    assert braked_only.sum() >= 4
    assert np.all(state.speed_mps[braked_only] == 0.0)


def test_batch_equals_each_vehicle_alone() -> None:
    state, tb, td = mixed_batch()
    h = 1e-3
    batch = state
    singles = [
        EgoState(
            state.position_m[i : i + 1].copy(),
            state.speed_mps[i : i + 1].copy(),
            state.wheel_speed_radps[i : i + 1].copy(),
        )
        for i in range(state.n)
    ]
    for _ in range(300):
        batch, _ = backward_euler_step(PLANT, batch, tb, td, h)
        singles = [backward_euler_step(PLANT, s, tb[i : i + 1], td[i : i + 1], h)[0] for i, s in enumerate(singles)]
    for i, s in enumerate(singles):
        np.testing.assert_allclose(batch.speed_mps[i], s.speed_mps[0], rtol=1e-13, atol=0)
        np.testing.assert_allclose(batch.wheel_speed_radps[i], s.wheel_speed_radps[0], rtol=1e-13, atol=0)
        np.testing.assert_allclose(batch.position_m[i], s.position_m[0], rtol=1e-13, atol=0)


def test_ego_batch_equals_each_ego_alone() -> None:
    """Closed loop: egos at different speeds with different leaders, together and one by one."""
    v0 = np.array([8.0, 20.0, 27.0, 15.0])
    lead_gap = np.array([3.0, 30.0, 200.0, 10.0])
    lead_speed = np.array([0.0, 10.0, 27.0, 15.0])
    detected = np.array([True, True, True, False])
    cfg = EgoConfig()
    batch = Ego(cfg, v0)
    singles = [Ego(cfg, v0[i : i + 1]) for i in range(v0.size)]
    lead_x = batch.state.position_m + lead_gap
    for _ in range(100):
        batch.advance(OUTER, lead_x, lead_speed, detected)
        for i, e in enumerate(singles):
            e.advance(OUTER, lead_x[i : i + 1], lead_speed[i : i + 1], detected[i : i + 1])
        lead_x = lead_x + lead_speed * OUTER
    for i, e in enumerate(singles):
        np.testing.assert_allclose(batch.state.speed_mps[i], e.state.speed_mps[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batch.state.position_m[i], e.state.position_m[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            batch.state.wheel_speed_radps[i], e.state.wheel_speed_radps[0], rtol=1e-12, atol=1e-12
        )
    # the scenario really exercised different behaviours
    assert batch.state.speed_mps[0] < 8.0 and batch.state.speed_mps[3] == pytest.approx(15.0)


@pytest.mark.parametrize("step_s", [1e-3, 1e-4])
@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_logged_deceleration_never_exceeds_the_friction_limit(step_s, controller):
    """The snap to exact rest (below 1 mm/s) is numerics, not a deceleration: judged on the
    dynamics' own speed, the logged deceleration stays within D g at every step size (at
    0.1 ms it used to read 10.46 m/s^2 against D g = 8.83)."""
    cfg = EgoConfig(controller=controller, step_s=step_s)
    _, _, cols, _ = stops.full_braking_stop(cfg, 100 / 3.6)
    accel = cols["ego_accel_mps2"][:, 0]
    limit = TyreParams().D * cfg.vehicle.g_mps2
    assert -accel.min() <= limit * (1 + 1e-6)
    assert -accel.min() > 0.97 * limit  # it does brake at the peak
    assert cols["ego_speed_mps"][-1, 0] < 1e-3  # and the run did reach rest
