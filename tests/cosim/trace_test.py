"""The per-step log and the outcome record mean what they say.

- a long run can log one row per SUMO step, and its outcome matches the full log's;
- metrics that do not apply to a run are NaN, not numbers that mean nothing;
- TTC >= 0; one convention for "no vehicle" (NaN); one sign convention for accelerations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aeb.recorder import Recorder
from analysis.paper_metrics import MIN_SLIP_PHASE_S
from cosim.run import run_scenario
from cosim.scenario import ActuatorSpec, load_scenario


@pytest.fixture(scope="module")
def ice_contact():
    """CCRs at 60 km/h on ice: the AEB cannot stop in time, a real contact."""
    full = run_scenario(load_scenario("ccrs", ["ego_speed_kmh=60", "road_friction=ice"]))
    coarse = run_scenario(
        load_scenario("ccrs", ["ego_speed_kmh=60", "road_friction=ice", 'trace_resolution="sumo_step"'])
    )
    return full, coarse


def test_recorder_decimation_keeps_first_rows_and_can_expand_the_last_block():
    rec = Recorder(every=5)
    for k in range(3):
        block = np.arange(2 * 5 * 1, dtype=float).reshape(2, 5, 1) + 100 * k
        rec.record_packed(("a", "b"), block)
    assert len(rec) == 3 and rec.last_block_rows == 1
    np.testing.assert_array_equal(rec.columns()["a"][:, 0], [0, 100, 200])
    rec.expand_last()
    assert len(rec) == 7
    np.testing.assert_array_equal(rec.columns()["a"][:, 0], [0, 100, 200, 201, 202, 203, 204])
    with pytest.raises(ValueError, match="every = 0"):
        Recorder(every=0)


def test_a_sumo_step_log_has_one_row_per_step_and_the_same_outcome(ice_contact):
    full, coarse = ice_contact
    o_f, o_c = full.outcome, coarse.outcome
    assert o_f["collision"] and o_c["collision"] and o_f["end_reason"] == o_c["end_reason"] == "contact"
    assert o_c["trace_resolution"] == "sumo_step" and o_f["trace_resolution"] == "ego_step"
    steps = round(o_f["sim_time_s"] / 0.01)
    assert o_c["sim_time_s"] == o_f["sim_time_s"]
    # one row per SUMO step, except the contact step, kept at the ego step (10 rows)
    assert len(coarse.trace) == steps - 1 + 10 and len(full.trace) == steps * 10
    # the contact is found at the same substep: the impact speed is the same number
    assert o_c["impact_speed_kmh"] == o_f["impact_speed_kmh"] > 20.0
    assert o_c["t_first_activation_s"] == pytest.approx(o_f["t_first_activation_s"], abs=0.01)
    assert o_c["peak_decel_mps2"] == pytest.approx(o_f["peak_decel_mps2"], rel=0.02)
    # same simulation underneath: the ego's state at the kept rows is the full log's
    rows = full.trace.iloc[::10]
    np.testing.assert_array_equal(
        coarse.trace["ego_speed_mps"].to_numpy()[: steps - 1], rows["ego_speed_mps"].to_numpy()[: steps - 1]
    )


def test_ttc_is_never_negative(ice_contact):
    for r in ice_contact:
        assert r.outcome["min_ttc_s"] == 0.0  # at contact, not a negative number
        assert r.outcome["min_gap_m"] <= 0.0


def test_paper_metrics_that_do_not_apply_are_nan():
    # CCRs-60 on a dry road, the paper's instantaneous brake (so that its slip error is the
    # controller's alone): the AEB brakes the ego to rest and lets go only then: no t1, t2
    instant = [f"actuator.{k}={v!r}" for k, v in ActuatorSpec.PAPER.items()]
    r = run_scenario(load_scenario("ccrs", ["ego_speed_kmh=60"] + instant))
    o = r.outcome
    assert o["end_reason"] == "at_rest" and not o["collision"]
    assert math.isnan(o["t_release_s"]) and math.isnan(o["t_reengage_s"])
    assert o["t_stop_s"] > o["t_first_activation_s"] > 0
    assert 0.0 <= o["slip_error_pct_front"] < 2.0  # a full emergency phase of > 0.5 s: meaningful
    # CCRs-20: the emergency phase above 4 m/s lasts less than MIN_SLIP_PHASE_S: no slip error
    r = run_scenario(load_scenario("ccrs", ["ego_speed_kmh=20"] + instant))
    phase = (r.trace["mode"] == "emergency").sum() * 0.001
    assert 0 < phase < MIN_SLIP_PHASE_S
    assert math.isnan(r.outcome["slip_error_pct_front"]) and math.isnan(r.outcome["slip_error_pct_rear"])
    # the paper scenario keeps all of them
    r = run_scenario(load_scenario("paper"))
    for k in ("t_release_s", "t_reengage_s", "t_stop_s", "slip_error_pct_front"):
        assert math.isfinite(r.outcome[k]), k
    assert r.outcome["t_release_s"] < r.outcome["t_reengage_s"] < r.outcome["t_stop_s"]


def test_trace_conventions(ice_contact):
    tr = ice_contact[0].trace
    assert "aeb_target" in tr and "measured_leader_detected" not in tr
    assert tr["aeb_target"].dtype == bool and tr["aeb_target"].any()
    # accelerations signed: braking is negative for the ego and for the desired value
    braking = tr["mode"].astype(str).isin(["emergency", "stopping"])
    assert (tr.loc[braking, "desired_accel_mps2"] < 0).all() and (tr.loc[~braking, "desired_accel_mps2"] == 0).all()
    assert tr["ego_accel_mps2"].min() < -0.9 and "desired_decel_mps2" not in tr  # ice: mu g = 0.98
    # absent vehicle: NaN, never inf
    for c in ("follower_gap_m", "follower_speed_mps"):
        assert tr[c].isna().all() and not np.isinf(tr[c]).any()
    assert np.isfinite(tr["gap_m"]).all()  # the target is always there
