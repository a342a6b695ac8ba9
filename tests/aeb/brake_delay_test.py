"""Brakes with delay: the brake chain (dead time, rate limit, first-order lag),
the controllers' actuator-state feedback, the supervisor's reaction distance, and the lag table.

The table runs are those of ``tests/support/brake_delay.py``, printed by ``benchmarks/brake_delay.py`` (the lead moved exactly, no SUMO).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from tests.support import stops

from aeb.actuator import (
    HYDRAULIC_BRAKE,
    BrakeActuator,
    BrakeLag,
    equivalent_delay_s,
    feedback_command,
    feedback_ratio_of,
    predicted_state,
)
from aeb.params import ActuatorParams, EgoConfig, SupervisorParams
from aeb.supervisor import braking_threshold, supervise, threshold_of

from tests.support import brake_delay as bd

G, D = 9.81, 0.9
STEPS = (1e-3, 1e-4)


def step_response(act: BrakeActuator, amplitude: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Applied torque at the end of each step (times (k+1) h) for a step command at t = 0."""
    n = int(round(duration_s / act.step_s))
    cmd = np.full((1, 2), amplitude)
    out = np.array([act.apply(cmd)[0, 0] for _ in range(n)])
    return (np.arange(n) + 1) * act.step_s, out


# --------------------------------------------------------------------------------------
# the chain on its own, against its analytic step response


@pytest.mark.parametrize("h", STEPS)
def test_dead_time_then_first_order_is_exact(h: float) -> None:
    """T(t) = 0 for t <= Td, then A (1 - exp(-(t - Td) / tau)), at every sample, at any step."""
    td, tau, A = 0.03, 0.05, 3000.0
    t, y = step_response(BrakeActuator(td, 0.0, tau, 1, h), A, 0.3)
    expected = np.where(t <= td + 1e-12, 0.0, A * -np.expm1(-(t - td) / tau))
    np.testing.assert_allclose(y, expected, rtol=1e-9, atol=1e-9)
    k = int(round((td + tau) / h)) - 1
    assert y[k] == pytest.approx(A * (1 - math.exp(-1)), rel=1e-9)  # 63.2 % at Td + tau


def _ramp_lag(t, td, r, tau, A):
    """Continuous answer: a ramp of slope r to A from t = Td through tau dT/dt = u - T."""
    s = np.maximum(t - td, 0.0)
    t1 = A / r
    ramp = r * (s - tau * -np.expm1(-s / tau))
    y1 = r * (t1 - tau * -math.expm1(-t1 / tau))
    hold = A + (y1 - A) * np.exp(-(s - t1) / tau)
    return np.where(s < t1, ramp, hold)


def test_rate_limited_step_response_converges_to_its_analytic_form_and_never_beats_the_limit() -> None:
    """Dead time, then the lag of a ramp of slope r: the sampled chain lies within r h of the
    continuous answer (the held ramp leads it by at most one step), the error falls with h, and
    the applied torque never rises faster than r."""
    td, r, tau, A = 0.02, 2.0e4, 0.05, 3000.0
    err = {}
    for h in STEPS:
        t, y = step_response(BrakeActuator(td, r, tau, 1, h), A, 0.5)
        e = np.abs(y - _ramp_lag(t, td, r, tau, A))
        err[h] = e.max()
        assert err[h] <= r * h
        slope = np.diff(np.concatenate([[0.0], y])) / h
        assert slope.max() <= r * (1 + 1e-12)
        assert np.all(y[t <= td + 1e-12] == 0.0)
        assert y[-1] == pytest.approx(A, rel=1e-3) and np.all(y <= A)
    assert err[1e-4] < 0.2 * err[1e-3]


@pytest.mark.parametrize("h", STEPS)
def test_rate_limit_alone_is_a_ramp_and_applies_to_release(h: float) -> None:
    act = BrakeActuator(0.0, 1.0e4, 0.0, 1, h)
    t, y = step_response(act, 2000.0, 0.3)
    np.testing.assert_allclose(y, np.minimum(1.0e4 * t, 2000.0), rtol=1e-9)
    t2, y2 = step_response(act, 0.0, 0.3)
    np.testing.assert_allclose(y2, np.maximum(2000.0 - 1.0e4 * t2, 0.0), rtol=1e-9, atol=1e-9)


def test_all_stages_off_is_a_bit_identical_pass_through_and_lag_only_is_the_old_lag() -> None:
    rng = np.random.default_rng(1)
    off, chain, old = (
        BrakeActuator(0.0, 0.0, 0.0, 3, 1e-3),
        BrakeActuator(0.0, 0.0, 0.07, 3, 1e-3),
        BrakeLag(0.07, 3, 1e-3),
    )
    for _ in range(200):
        cmd = rng.uniform(0.0, 4000.0, (3, 2))
        assert np.array_equal(off.apply(cmd), cmd)
        assert np.array_equal(chain.apply(cmd), old.apply(cmd))


def test_predictor_is_the_torque_a_dead_time_later() -> None:
    """predicted_state over the buffered commands equals what the chain then applies."""
    h, td = 1e-3, 0.025
    act = BrakeActuator(td, 3.0e4, 0.07, 1, h)
    rng = np.random.default_rng(2)
    N = act.dead_steps
    history, predicted = [], []
    for k in range(300):
        slot = act.count % N
        predicted.append(predicted_state(0, 0, slot, N, act.rate_step_Nm, act.lag_gain, act.buffer_Nm, act.state)[0])
        history.append(act.torque_Nm[0, 0])
        act.apply(np.full((1, 2), rng.uniform(0.0, 4000.0)))
    history.append(act.torque_Nm[0, 0])
    # the state before step k + N is what was predicted at step k
    np.testing.assert_allclose(predicted[:-N], history[N:-1], rtol=1e-12)


@pytest.mark.parametrize("h", STEPS)
def test_feedback_makes_the_lag_a_first_order_loop_with_tau_c(h: float) -> None:
    """Unsaturated, command = T + (g_c / g)(T_des - T) gives T = T_des (1 - exp(-t / tau_c)) exactly."""
    tau, tau_c, target = 0.1, 0.005, 150.0
    act = BrakeActuator(0.0, 0.0, tau, 1, h)
    ratio = feedback_ratio_of(tau, tau_c, h)
    ts, ys = [], []
    for k in range(int(round(0.05 / h))):
        u = feedback_command(target, act.torque_Nm[0, 0], ratio, 4000.0)
        assert u < 4000.0  # unsaturated
        ys.append(act.apply(np.full((1, 2), u))[0, 0])
        ts.append((k + 1) * h)
    np.testing.assert_allclose(ys, target * -np.expm1(-np.array(ts) / tau_c), rtol=1e-9)
    assert feedback_ratio_of(0.0, tau_c, h) == 0.0 and feedback_ratio_of(tau, 0.0, h) == 0.0  # off
    assert feedback_ratio_of(0.004, tau_c, h) == 1.0  # a lag already faster than tau_c: no gain
    assert feedback_ratio_of(0.0, tau_c, h, dead_time_s=0.02) == 1.0


def test_rate_limited_feedback_does_not_overshoot() -> None:
    """Lag 70 ms and 30 kN m/s: the feedback builds to 1500 N m; the applied torque exceeds it by
    less than one step of the rate limit (the rule is exact for the continuous ramp; the held
    ramp of the sampled chain leads it by at most r h), an excess that falls with the step."""
    tau, r, target = 0.07, 3.0e4, 1500.0
    over = {}
    for h in STEPS:
        n = int(round(0.6 / h))
        act = BrakeActuator(0.0, r, tau, 1, h)
        ratio = feedback_ratio_of(tau, 0.002, h, rate_limit_Nmps=r)
        ys = []
        for _ in range(n):
            u = feedback_command(target, act.torque_Nm[0, 0], ratio, 4000.0, r * tau)
            ys.append(act.apply(np.full((1, 2), u))[0, 0])
        ys = np.array(ys)
        over[h] = ys.max() - target
        assert over[h] <= r * h
        assert ys[-1] == pytest.approx(target, rel=1e-3)
        # and it is faster than the plain chain with the target as its command
        plain = BrakeActuator(0.0, r, tau, 1, h)
        slow = np.array([plain.apply(np.full((1, 2), target))[0, 0] for _ in range(n)])
        assert np.argmax(ys >= 0.9 * target) < 0.7 * np.argmax(slow >= 0.9 * target)
    assert over[1e-4] < 0.2 * max(over[1e-3], 1e-9)


def test_equivalent_delay_is_the_centroid_shift_of_the_step_response() -> None:
    """Td + tau + T / (2 r): the integral of (A - T(t)) / A over the response, measured."""
    td, tau, r, A, h = 0.02, 0.07, 3.0e4, 3000.0, 1e-4
    t, y = step_response(BrakeActuator(td, r, tau, 1, h), A, 1.5)
    measured = float(np.sum(A - y) * h / A)
    assert measured == pytest.approx(equivalent_delay_s(td, tau, r, A), abs=2 * h)
    assert equivalent_delay_s(td, tau, 0.0, A) == td + tau


# --------------------------------------------------------------------------------------
# parameters, the supervisor option and the scenario fields


@pytest.mark.parametrize(
    "field, value, message",
    [
        (
            "dead_time_s",
            -0.01,
            "ActuatorParams.dead_time_s = -0.01 is out of range: allowed 0.0 <= ActuatorParams.dead_time_s <= 1.0",
        ),
        ("dead_time_s", 1.5, "ActuatorParams.dead_time_s = 1.5 is out of range"),
        ("torque_rate_limit_Nmps", -1.0, "ActuatorParams.torque_rate_limit_Nmps = -1.0 is out of range"),
        ("torque_rate_limit_Nmps", float("inf"), "ActuatorParams.torque_rate_limit_Nmps must be finite"),
        ("feedback_time_s", 2.0, "ActuatorParams.feedback_time_s = 2.0 is out of range"),
    ],
)
def test_bad_actuator_fields_are_refused_by_name(field: str, value: float, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        ActuatorParams(**{field: value})
    a = ActuatorParams()
    assert (a.dead_time_s, a.brake_lag_s, a.torque_rate_limit_Nmps, a.feedback_time_s) == (0.0, 0.0, 0.0, 0.0)
    ActuatorParams(**HYDRAULIC_BRAKE)


def test_reaction_distance_adds_v_times_t_and_defaults_to_the_paper() -> None:
    v = np.array([0.0, 10.0, 27.7])
    paper = v * v / (2 * D * G) + 1.0
    assert np.array_equal(braking_threshold(v, D, 1.0, G), paper)
    np.testing.assert_allclose(threshold_of(v, D, 1.0, G, 0.12), paper + 0.12 * v, rtol=1e-15)
    out = supervise(v, np.array([5.0, 8.0, 47.0]), np.ones(3, bool), D, SupervisorParams(reaction_time_s=0.12), G)
    np.testing.assert_allclose(out.threshold_m, paper + 0.12 * v, rtol=1e-15)
    assert out.brake.tolist() == [False, False, True]  # 47 m < 44.5 + 3.3 m at 27.7 m/s; 8 < 6.66+1.2 fails
    assert np.array_equal(supervise(v, v, np.ones(3, bool), D, SupervisorParams(), G).threshold_m, paper)
    with pytest.raises(ValueError, match=re.escape("SupervisorParams.reaction_time_s = -0.1 is out of range")):
        SupervisorParams(reaction_time_s=-0.1)


def test_scenario_actuator_fields_reach_the_ego() -> None:
    from cosim.run import ego_config
    from cosim.scenario import load_scenario, scenario_from_dict

    sc = load_scenario("paper")
    cfg = ego_config(sc)
    assert cfg.actuator == ActuatorParams() and cfg.supervisor.reaction_time_s == 0.0
    d = {
        "name": "x",
        "lead": {"gap_m": 10.0, "segments": [{"change_to_kmh": 0.0, "accel_mps2": 8.0}]},
        "actuator": {
            "dead_time_s": 0.02,
            "brake_lag_s": 0.07,
            "torque_rate_limit_Nmps": 3e4,
            "feedback_time_s": 0.002,
            "reaction_time_s": 0.09,
        },
    }
    cfg = ego_config(scenario_from_dict(d))
    assert cfg.actuator == ActuatorParams(feedback_time_s=0.002, **HYDRAULIC_BRAKE)
    assert cfg.supervisor.reaction_time_s == 0.09
    d["actuator"] = {"dead_time_s": -1.0}
    with pytest.raises(ValueError, match="actuator.dead_time_s"):
        scenario_from_dict(d)


# --------------------------------------------------------------------------------------
# the ego through the brake


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_full_stop_through_a_hydraulic_brake_obeys_physics_at_both_steps(controller: str) -> None:
    """From 100 km/h: never shorter than v Td + v^2 / (2 D g), and the same stop at 1 and 0.1 ms."""
    v0 = 100 / 3.6
    dist = {}
    for h in STEPS:
        cfg = EgoConfig(
            controller=controller,
            step_s=h,
            actuator=ActuatorParams(feedback_time_s=bd.FEEDBACK_TIME_S, **HYDRAULIC_BRAKE),
        )
        dist[h], _, log, _ = stops.full_braking_stop(cfg, v0)
        assert dist[h] >= v0 * HYDRAULIC_BRAKE["dead_time_s"] + v0 * v0 / (2 * D * G)
        cmd = np.asarray(log["brake_torque_front_Nm"]).ravel()
        assert np.max(np.diff(cmd)) / h <= HYDRAULIC_BRAKE["torque_rate_limit_Nmps"] * (1 + 1e-9)
    assert dist[1e-3] == pytest.approx(dist[1e-4], rel=0.01)


def test_feedback_and_reaction_options_are_inert_without_a_lag() -> None:
    """feedback_time_s acts only on a lag slower than tau_c: with brake_lag_s = 0 the ego is bit-identical."""
    plain = stops.full_braking_stop(EgoConfig(), 20.0)
    fb = stops.full_braking_stop(EgoConfig(actuator=ActuatorParams(feedback_time_s=0.002)), 20.0)
    for k in plain[2]:
        assert np.array_equal(np.asarray(plain[2][k]), np.asarray(fb[2][k]), equal_nan=True), k


# --------------------------------------------------------------------------------------
# the lag table (benchmarks/brake_delay.py)


@pytest.fixture(scope="module")
def table_1ms():
    return bd.table(1e-3)


def _row(df, case, ctl, lag_ms, variant):
    return df[(df.case == case) & (df.controller == ctl) & (df.lag_ms == lag_ms) & (df.variant == variant)].iloc[0]


def test_lag_table_collisions_avoided_rows(table_1ms) -> None:
    """After the change no case, controller or lag of the table collides; before, the SMC collides in
    the paper scenario from 50 ms and in both CCRs from 20 ms, and the LQR in both CCRs from 50 ms."""
    df = table_1ms
    after = df[df.variant == "after"]
    assert not after.collision.any(), after[after.collision]
    assert (after.min_gap_m > 0.5).all()
    for case, ctl, first in (
        ("paper", "smc", 50),
        ("CCRs50", "smc", 20),
        ("CCRs100", "smc", 20),
        ("CCRs50", "lqr", 50),
        ("CCRs100", "lqr", 50),
    ):
        for lag in (0, 20, 50, 100, 150):
            assert _row(df, case, ctl, lag, "before").collision == (lag >= first), (case, ctl, lag)
    assert _row(df, "paper", "smc", 100, "before").impact_kmh == pytest.approx(22.0, abs=1.0)  # the 22 km/h
    assert _row(df, "paper", "lqr", 100, "before").slip_error_pct == pytest.approx(107.0, abs=2.0)  # and 107 %


def test_lag_table_slip_error_falls_and_lag_zero_is_unchanged(table_1ms) -> None:
    df = table_1ms
    for (case, ctl, lag), g in df.groupby(["case", "controller", "lag_ms"]):
        b, a = g[g.variant == "before"].iloc[0], g[g.variant == "after"].iloc[0]
        if lag == 0:
            assert (a.min_gap_m, a.slip_error_pct) == (b.min_gap_m, b.slip_error_pct)
        else:
            assert a.slip_error_pct < b.slip_error_pct, (case, ctl, lag)
    assert _row(df, "paper", "smc", 0, "before").min_gap_m == pytest.approx(0.939, abs=5e-4)
    assert _row(df, "paper", "lqr", 0, "before").min_gap_m == pytest.approx(0.940, abs=5e-4)


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_paper_scenario_avoided_with_100_ms_lag_at_both_steps(controller: str) -> None:
    res = {h: bd.run(bd.CASES["paper"], bd.config(controller, 0.1, True, h)) for h in STEPS}
    for h, r in res.items():
        assert not r["collision"], h
    assert res[1e-3]["min_gap_m"] == pytest.approx(res[1e-4]["min_gap_m"], abs=0.02)
    assert res[1e-3]["slip_error_pct"] == pytest.approx(res[1e-4]["slip_error_pct"], rel=0.1)


def test_hydraulic_chain_table_after_rows_are_all_clear() -> None:
    """With 20 ms dead time and 30 kN m/s on top of every lag, no row collides after the change,
    while before it every CCRs row collides (the plain controllers lock the wheels)."""
    df = bd.table(1e-3, dead_time_s=0.02, rate_limit_Nmps=3.0e4)
    after, before = df[df.variant == "after"], df[df.variant == "before"]
    assert not after.collision.any(), after[after.collision]
    assert before[before.case != "paper"].collision.all()
    assert (after.slip_error_pct < 30.0).all()


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_hydraulic_chain_paper_and_ccrs100_at_both_steps(controller: str) -> None:
    for case in ("paper", "CCRs100"):
        res = {h: bd.run(bd.CASES[case], bd.config(controller, 0.07, True, h, 0.02, 3.0e4)) for h in STEPS}
        assert not any(r["collision"] for r in res.values()), case
        assert res[1e-3]["min_gap_m"] == pytest.approx(res[1e-4]["min_gap_m"], abs=0.05), case
