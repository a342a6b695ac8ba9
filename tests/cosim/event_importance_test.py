"""Importance sampling over the traffic's events in real SUMO runs (``[importance]``).

Checked: a proposal without boosts changes nothing; the boosted processes come at the nominal rate
plus the boost where the boost acts (cut-ins and stops per km, the leader's hard brakings per
second it is the leader, distraction episodes per hour), at two SUMO steps; a run's statistics
columns count those events and their exposure; the distraction's ratio is the ``none`` driver's
only; a boost without its nominal process is refused, naming both. The ratio itself is checked
for unbiasedness in tests/cosim/event_proposal_test.py and, over whole batches, in
benchmarks/event_importance.py.
"""

from __future__ import annotations

import math

import pytest

from analysis.exposure import garwood_interval
from cosim.run import run_controllers, run_scenario
from cosim.scenario import ScenarioError, load_scenario

BASE = [
    "duration_s=20",
    "traffic.flow_veh_per_h_per_lane=1500",
    "traffic.hard_braking.rate_per_veh_h=0",
]
TIMES = ("wall_time_s", "warmup_wall_s")


def _same(a: dict, b: dict) -> bool:
    keys = set(a) - set(TIMES)
    return all((a[k] == b[k]) or (a[k] != a[k] and b[k] != b[k]) for k in keys)


def test_a_proposal_without_boosts_changes_nothing():
    over = BASE + ["traffic.cut_ins.rate_per_km=3", "traffic.hard_braking.rate_per_veh_h=60", "seed=4"]
    plain = run_scenario(load_scenario("traffic", over), "smc").outcome
    zero = run_scenario(load_scenario("traffic", over + ["importance.cut_in_boost_per_km=0"]), "smc").outcome
    assert plain["end_reason"] == "duration" and plain["hard_braking_events"] > 0
    assert _same(plain, zero) and zero["event_log_weight"] == 0.0


@pytest.mark.parametrize("sumo_step_s", [0.01, 0.02])
def test_boosted_cut_ins_and_stops_come_at_the_nominal_rate_plus_the_boost(sumo_step_s):
    """Nominal 2 cut-ins and 1 stop per km, boosts of 10 and 4 per km: made and skipped events
    over 3 runs are inside the exact 99 % intervals of 12 and 5 per km; each run's statistics
    count them, over the distance the ego drove."""
    counts = {"cut_in": 0, "stop": 0}
    km = 0.0
    for seed in range(3):
        sc = load_scenario(
            "traffic",
            BASE
            + [
                f"sumo_step_s={sumo_step_s}",
                "traffic.cut_ins.rate_per_km=2",
                "traffic.stops.rate_per_km=1",
                "importance.cut_in_boost_per_km=10",
                "importance.cut_in_gap_median_m=6",
                "importance.stop_boost_per_km=4",
                "importance.stop_decel_tilt=1",
                f"seed={seed}",
            ],
        )
        o = run_scenario(sc, "smc").outcome
        assert o["end_reason"] in ("duration", "contact"), o["end_reason"]
        assert o["is_cut_in_events"] == o["cut_ins"] + o["cut_ins_skipped"]
        assert o["is_stop_events"] == o["stops"] + o["stops_skipped"]
        for p in counts:  # the exposure is the distance to the last step (one step's travel at most)
            assert 0 <= o["distance_m"] - o[f"is_{p}_exposure"] <= 40.0 * sumo_step_s + 1e-9
        counts["cut_in"] += o["is_cut_in_events"]
        counts["stop"] += o["is_stop_events"]
        km += o["is_cut_in_exposure"] / 1000.0
        assert math.isfinite(o["event_log_weight"]) and o["event_log_weight"] != 0.0
    for p, rate in (("cut_in", 12.0), ("stop", 5.0)):
        lo, hi = garwood_interval(counts[p], 0.99)
        assert lo / km <= rate <= hi / km, (p, counts[p], km)


@pytest.mark.parametrize("sumo_step_s", [0.01, 0.02])
def test_the_leaders_hard_brakings_come_at_the_nominal_rate_plus_the_boost(sumo_step_s):
    """The boost acts on the ego's leader while it may brake (a traffic vehicle within the radius,
    not braking): there its events (nominal and boost) come at 60 + 1800 per hour."""
    events, hours = 0, 0.0
    for seed in range(3):
        sc = load_scenario(
            "traffic",
            BASE
            + [
                f"sumo_step_s={sumo_step_s}",
                "traffic.hard_braking.rate_per_veh_h=60",
                "importance.hard_braking_boost_per_h=1800",
                "importance.hard_braking_decel_tilt=0.5",
                f"seed={seed}",
            ],
        )
        o = run_scenario(sc, "smc").outcome
        assert o["end_reason"] in ("duration", "contact"), o["end_reason"]
        assert 0.0 < o["is_leader_braking_exposure"] <= o["sim_time_s"] + 1e-9
        assert o["hard_braking_events"] >= o["is_leader_braking_events"] - 3  # a few may find it braking
        events += o["is_leader_braking_events"]
        hours += o["is_leader_braking_exposure"] / 3600.0
    lo, hi = garwood_interval(events, 0.99)
    assert lo / hours <= 1860.0 <= hi / hours, (events, hours)
    assert events > 10


def test_distraction_episodes_weigh_for_the_none_driver_only():
    sc = load_scenario(
        "traffic",
        BASE
        + [
            "duration_s=30",
            "driver.distraction_rate_per_h=20",
            "importance.distraction_boost_per_h=1200",
            "importance.distraction_duration_tilt=1",
            "seed=2",
        ],
    )
    rows = {r.outcome["controller"]: r.outcome for r in run_controllers(sc, ("none", "smc"))}
    none, smc = rows["none"], rows["smc"]
    assert smc["end_reason"] == "duration" and smc["sim_time_s"] == pytest.approx(30.0)
    assert none["end_reason"] in ("duration", "contact") and none["sim_time_s"] > 0.0
    assert none["is_distraction_events"] >= 3 and none["is_distraction_exposure"] == none["sim_time_s"]
    assert 1.0 <= none["is_distraction_mark_mean"] <= 3.0
    assert none["event_log_weight"] != 0.0
    assert smc["event_log_weight"] == 0.0  # the AEB's driver never looks away: its ratio's expectation, 1


@pytest.mark.parametrize(
    "override, words",
    [
        (["importance.cut_in_boost_per_km=2"], "importance.cut_in_boost_per_km = 2.*traffic.cut_ins.rate_per_km > 0"),
        (["importance.distraction_boost_per_h=5"], "driver.distraction_rate_per_h > 0"),
        (["importance.hard_braking_boost_per_h=-1"], "importance.hard_braking_boost_per_h"),
        (["importance.speed=1"], "unknown key"),
    ],
)
def test_bad_proposals_are_named(override, words):
    with pytest.raises(ScenarioError, match=words):
        load_scenario("traffic", BASE + override)
