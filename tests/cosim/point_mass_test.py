"""Full braking one dead time after it is asked for, checked against a point mass.

The slip controllers behind a brake dead time (:mod:`aeb.slip_predictor`: the feed-forward
torque and the wheel state predicted over the dead time) and the point-mass bound of
:mod:`aeb.point_mass` (the same supervisor and brake chain, no slip build-up): its physics, its
lead as SUMO moves it, the rise to full braking at two ego steps, and a Monte Carlo batch whose
every sample is checked against it.

The rise and distance measurements are those of ``benchmarks/brake_rise.py``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aeb.controller import delay_compensated
from aeb.ego import Ego
from aeb.params import ActuatorParams, EgoConfig, SupervisorParams
from aeb.point_mass import run_point_mass
from aeb.recorder import Recorder
from cosim import batch
from cosim.batch.config import batch_config_from_dict
from cosim.point_mass import CLEAR_BAND_M, agreement, beside_point_mass, lead_track, point_mass_outcome
from cosim.run import run_scenario
from cosim.scenario import ScenarioError, load_scenario

from tests.support import brake_rise as br

G, D = 9.81, 0.9
STEPS = (1e-3, 1e-4)


# --------------------------------------------------------------------------------------
# the point mass on its own


def _standing_target_stop(cfg: EgoConfig, v0: float, target_m: float = 400.0, outer_s: float = 0.01):
    n = int(round(12.0 / outer_s))
    return run_point_mass(
        cfg, np.full(n, target_m), np.zeros(n), np.zeros(n), outer_s, v0, threat_rule=False, trace=True
    )


@pytest.mark.parametrize("h", STEPS)
def test_point_mass_stop_is_reaction_plus_v2_over_2_mu_g_and_never_shorter(h: float) -> None:
    """Told to brake from the first sample (a standing target inside the threshold), the point
    mass with a pure dead time travels v Td, then brakes at D g: v Td + v^2 / (2 D g) to the
    speed where the stopping brake takes over, within one step's travel. With the lag and rate
    limit it travels farther, never less."""
    v0, td = 25.0, 0.1
    sup = SupervisorParams(margin_m=500.0)
    cfg = EgoConfig(step_s=h, supervisor=sup, actuator=ActuatorParams(dead_time_s=td, feedback_time_s=0.002))
    tr = _standing_target_stop(cfg, v0).trace
    v_end = sup.min_speed_mps + 1.0  # above the stopping brake's speeds
    k = int(np.flatnonzero(tr.speed_mps.to_numpy() <= v_end)[0])
    travelled = 400.0 - tr.gap_m.iloc[k]
    analytic = v0 * td + (v0**2 - v_end**2) / (2 * D * G)
    assert travelled == pytest.approx(analytic, abs=2 * v0 * h)
    assert tr.decel_mps2.max() == pytest.approx(D * G, rel=1e-12)  # the friction limit, never above
    lagged = dataclasses.replace(
        cfg,
        actuator=ActuatorParams(dead_time_s=td, brake_lag_s=0.07, torque_rate_limit_Nmps=3.0e4, feedback_time_s=0.002),
    )
    tr2 = _standing_target_stop(lagged, v0).trace
    k2 = int(np.flatnonzero(tr2.speed_mps.to_numpy() <= v_end)[0])
    assert 400.0 - tr2.gap_m.iloc[k2] > travelled + 0.5  # the rate limit costs about v (rise / 2)


def test_point_mass_refuses_a_belief_other_than_the_road() -> None:
    from aeb.params import TyreParams

    cfg = EgoConfig(controller_tyre=TyreParams(D=0.8))
    with pytest.raises(ValueError, match="believe"):
        _standing_target_stop(cfg, 20.0)


def test_lead_track_is_the_lead_sumo_moves() -> None:
    """The point mass's lead (:func:`cosim.point_mass.lead_track`) is where SUMO put the scripted
    lead, step by step, in a real co-simulation (a hard-braking lead at 8 m/s^2 to a stop)."""
    sc = load_scenario("paper", ["lead.segments.0.accel_mps2=8.0", "duration_s=6.0"])
    x, v, a = lead_track(sc)
    run = run_scenario(sc, "smc")
    tr = run.trace
    assert run.outcome["end_reason"] == "at_rest" and tr.time_s.iloc[-1] > 4.0  # played out to the stop
    starts = tr[np.isclose(np.mod(tr.time_s + 1e-9, sc.sumo_step_s), 1e-9, atol=1e-7)]
    k = np.rint(starts.time_s.to_numpy() / sc.sumo_step_s).astype(int)
    seen = starts.leader_detected.to_numpy(dtype=bool)
    assert seen.sum() > 0.9 * len(k)
    np.testing.assert_allclose(starts.lead_position_m.to_numpy()[seen], x[k][seen], atol=1e-9)
    np.testing.assert_allclose(starts.lead_speed_mps.to_numpy()[seen], v[k][seen], atol=1e-9)
    assert v.min() == 0.0 and v[0] > 20.0  # it braked to a stop


# --------------------------------------------------------------------------------------
# the slip controllers behind a dead time: full braking one dead time after the command


@pytest.mark.parametrize("h", STEPS)
@pytest.mark.parametrize("controller", ["smc", "lqr"])
@pytest.mark.parametrize("with_lag", [False, True])
def test_full_braking_within_the_chains_own_response_after_the_dead_time(h, controller, with_lag) -> None:
    """From the end of the dead time to 90 % of D g takes at most the brake chain's own response
    to a step of the peak torques plus 20 ms, for 50 and 200 ms dead times, at both ego steps; and
    the stop costs at most the point-mass band more distance than the point mass's."""
    for td in (0.05, 0.2):
        cfg = br.config(controller, td, with_lag, True, h)
        assert delay_compensated(cfg)
        rise = br.rise_s(cfg)["rise_s"]
        assert rise <= br.chain_response_s(cfg) + br.GOAL_MARGIN_S, (td, rise)
        lost = br.distance_lost_m(cfg)
        assert -0.05 < lost < CLEAR_BAND_M, (td, lost)


def test_without_the_predictor_the_smc_waits_for_its_own_slip() -> None:
    """``slip_prediction = False`` is the design that acts on the measured wheel state: behind a
    200 ms dead time the SMC takes several dead times to reach full braking (the failure the
    predictor removes), and it costs metres against the point mass."""
    cfg = br.config("smc", 0.2, False, False, 1e-3)
    assert not delay_compensated(cfg)
    assert br.rise_s(cfg)["rise_s"] > 0.4
    assert br.distance_lost_m(cfg) > 2.0


def test_the_paper_brake_is_untouched_by_the_predictor() -> None:
    """No feedback, no compensation: the paper's ego (instant brake) gives bit-identical logs with
    ``slip_prediction`` on and off, for both controllers."""
    for controller in ("smc", "lqr"):
        logs = []
        for flag in (True, False):
            cfg = EgoConfig(controller=controller, actuator=ActuatorParams(slip_prediction=flag))
            assert not delay_compensated(cfg)
            ego, rec = Ego(cfg, 25.0), Recorder()
            for _ in range(300):
                ego.advance(0.01, 30.0, 10.0, True, recorder=rec)
            logs.append(rec.columns())
        for name in logs[0]:
            np.testing.assert_array_equal(logs[0][name], logs[1][name], err_msg=name)


def test_slip_prediction_must_be_a_bool() -> None:
    with pytest.raises(ValueError, match="slip_prediction"):
        ActuatorParams(slip_prediction=1)
    assert load_scenario("ccrs").actuator.slip_prediction is True
    with pytest.raises(ScenarioError, match="actuator.slip_prediction"):
        load_scenario("ccrs", ["actuator.slip_prediction='yes'"])


# --------------------------------------------------------------------------------------
# the whole distribution: a Monte Carlo batch, every sample against its point mass

ORACLE_BATCH = {
    "name": "point_mass_oracle",
    "base": "paper",
    "controllers": ["smc", "lqr"],
    "n": 256,
    "seed": 7,
    "method": "sobol",
    "set": {
        "duration_s": 10.0,
        "sensor.target_rule": "threat",
        "actuator.feedback_time_s": 0.002,
        "actuator.torque_rate_limit_Nmps": 3.0e4,
        "actuator.reaction_time_s": 0.14,
        "supervisor.sample_time_s": 0.01,
        "supervisor.release_hysteresis_m": 0.5,
        "supervisor.min_dwell_s": 0.1,
        "supervisor.intervention_end_s": 1.0,
    },
    "fields": {
        "ego_speed_kmh": {"dist": "uniform", "low": 40.0, "high": 100.0},
        "lead.speed_offset_kmh": {"dist": "fixed", "value": 0.0},
        "lead.time_headway_s": {"dist": "uniform", "low": 0.3, "high": 1.5},
        "lead.segments.0.accel_mps2": {"dist": "uniform", "low": 2.5, "high": 8.8},
        "lead.segments.0.ramp_s": {"dist": "uniform", "low": 0.2, "high": 1.0},
        "lead.start_delay_s": {"dist": "uniform", "low": 0.5, "high": 2.0},
        "actuator.dead_time_s": {"dist": "uniform", "low": 0.0, "high": 0.3},
        "actuator.brake_lag_s": {"dist": "uniform", "low": 0.0, "high": 0.15},
    },
}


def test_no_collision_where_the_point_mass_stops_clear(tmp_path: Path) -> None:
    """256 lead-braking samples (ego 40-100 km/h, headway 0.3-1.5 s, lead 2.5-8.8 m/s^2 after
    0.5-2 s, dead time 0-0.3 s, lag 0-0.15 s, the realistic supervisor timing), both slip
    controllers: no sample collides where the point mass stops clear by more than the band.
    The batch is not trivial: the point mass itself collides in some samples and stops within
    a few metres in many."""
    cfg = batch_config_from_dict(ORACLE_BATCH)
    batch.run_batch(cfg, tmp_path / "out", workers=2, progress=False)
    rows = pd.read_parquet(tmp_path / "out" / batch.RESULTS_DIR)
    assert len(rows) == 2 * 256 and (rows.status == "ok").all()
    rows = beside_point_mass(rows, cfg.samples())
    summary = agreement(rows)
    print()
    print(summary.to_string(index=False))
    for _, s in summary.iterrows():
        assert s.full_collides == 0, s.to_dict()
        assert 0 < s.pm_clear < s.samples
    assert rows.pm_collision.any() and rows.collision.any()
    assert (rows.pm_min_gap_m[~rows.pm_collision] < 2.0).mean() > 0.2
    assert set(rows.end_reason) <= {"duration", "contact", "at_rest", "slower_than_target"}


def test_a_sample_of_the_batch_is_the_scenario_the_point_mass_is_given() -> None:
    """The oracle's scenario of a sample is the batch's: its point mass behind the lead of that
    scenario matches a direct call."""
    cfg = batch_config_from_dict(dict(ORACLE_BATCH, n=4))
    s = cfg.samples()[2]
    rows = pd.DataFrame({"sample_id": [s.sample_id], "controller": ["smc"]})
    got = beside_point_mass(rows, cfg.samples())
    direct = point_mass_outcome(s.scenario, "smc")
    assert got.pm_min_gap_m.iloc[0] == direct.min_gap_m
    assert math.isnan(direct.impact_speed_kmh) == (not direct.collision)
