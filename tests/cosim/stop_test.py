"""Stopped vehicles ahead (``[traffic.stops]``): a traffic vehicle in the ego's lane stops and stays.

Checked: bad values are named; the ego meets the stopped vehicle (or the queue behind it) at speed
and comes to rest behind it; the events follow the ego's distance at the rate asked, at two SUMO
steps; a traffic without stops draws nothing for them.
"""

from __future__ import annotations

import pytest

from analysis.exposure import garwood_interval
from cosim.run import run_scenario
from cosim.scenario import ScenarioError, load_scenario

BASE = ["duration_s=30", "traffic.flow_veh_per_h_per_lane=1500", "traffic.hard_braking.rate_per_veh_h=0"]


@pytest.mark.parametrize(
    "override, words",
    [
        ("traffic.stops.rate_per_km=-1", "traffic.stops.rate_per_km"),
        ("traffic.stops.ahead_min_m=500", "ahead_max_m must be >= ahead_min_m"),
        ("traffic.stops.decel_min_mps2=0", "traffic.stops.decel_min_mps2"),
        ("traffic.stops.where=3", "unknown key"),
    ],
)
def test_bad_stop_values_are_named(override, words):
    with pytest.raises(ScenarioError, match=words):
        load_scenario("traffic", [override])


@pytest.mark.parametrize("controller", ["smc", "none"])
def test_the_ego_meets_a_standing_leader_and_stops_behind_it(controller):
    sc = load_scenario("traffic", BASE + ["traffic.stops.rate_per_km=3", "seed=0", "trace_resolution=sumo_step"])
    res = run_scenario(sc, controller, trace=True)
    o, log = res.outcome, res.trace
    assert o["end_reason"] == "duration" and o["stops"] >= 1, o  # it played out, with a stop
    detected = log["leader_detected"].astype(bool)
    standing = detected & (log["lead_speed_mps"] < 0.05)
    assert standing.any()  # a leader at rest in the ego's lane, seen from the ego
    first = standing.idxmax()
    assert log.loc[:first, "ego_speed_mps"].max() > 15.0  # the ego came at speed ...
    # ... and came (nearly: the driver's car following creeps up to a standing car) to rest behind it
    assert log.loc[first:, "ego_speed_mps"].min() < 1.0
    assert not o["collision"] and o["min_gap_m"] > 0.0


@pytest.mark.parametrize("sumo_step_s", [0.01, 0.02])
def test_stops_come_at_the_rate_per_km(sumo_step_s):
    """Made and skipped stops are the Poisson process in the ego's distance: over 3 runs their count is
    inside the exact 99 % interval of 10 per km, at either SUMO step."""
    events, km = 0, 0.0
    for seed in range(3):
        sc = load_scenario(
            "traffic", BASE + [f"sumo_step_s={sumo_step_s}", "traffic.stops.rate_per_km=10", f"seed={seed}"]
        )
        o = run_scenario(sc, "smc").outcome
        assert o["end_reason"] == "duration"
        events += o["stops"] + o["stops_skipped"]
        km += o["distance_m"] / 1000.0
    lo, hi = garwood_interval(events, 0.99)
    assert events > 0 and lo / km <= 10.0 <= hi / km, (events, km)


def test_no_stops_by_default():
    o = run_scenario(load_scenario("traffic", BASE), "smc").outcome
    assert (o["stops"], o["stops_skipped"]) == (0, 0)
