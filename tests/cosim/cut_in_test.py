"""Cut-ins (``[traffic.cut_ins]``): a traffic vehicle forced into the ego's lane just ahead of it.

Checked: the bad values are named; a cut-in puts the cutter at the drawn gap and speed (a fixed
gap and relative speed make them exact); the events follow the ego's distance at the rate asked,
at two SUMO steps; a traffic without cut-ins draws nothing for them (its runs are as before: the
behaviour snapshot's traffic batch).
"""

from __future__ import annotations

import numpy as np
import pytest

from analysis.exposure import garwood_interval
from cosim.run import run_scenario
from cosim.scenario import ScenarioError, load_scenario

BASE = [
    "duration_s=20",
    "traffic.flow_veh_per_h_per_lane=1500",
    "traffic.hard_braking.rate_per_veh_h=0",
]


@pytest.mark.parametrize(
    "override, words",
    [
        ("traffic.cut_ins.rate_per_km=-1", "traffic.cut_ins.rate_per_km"),
        ("traffic.cut_ins.gap_min_m=50", "gap_max_m must be >= gap_min_m"),
        ("traffic.cut_ins.rel_speed_min_mps=3", "rel_speed_max_mps must be >= rel_speed_min_mps"),
        ("traffic.cut_ins.speed=3", "unknown key"),
    ],
)
def test_bad_cut_in_values_are_named(override, words):
    with pytest.raises(ScenarioError, match=words):
        load_scenario("traffic", [override])


def test_a_cut_in_puts_the_cutter_at_the_drawn_gap_and_speed():
    """Gap fixed at 8 m and the cutter 3 m/s slower than the ego: after the step of each cut-in the
    ego's new leader is 8 m ahead (to SUMO's rounding), at the ego's speed - 3 m/s."""
    sc = load_scenario(
        "traffic",
        BASE
        + [
            "traffic.cut_ins.rate_per_km=8",
            "traffic.cut_ins.gap_median_m=8",
            "traffic.cut_ins.gap_log_sd=0",
            "traffic.cut_ins.gap_min_m=8",
            "traffic.cut_ins.gap_max_m=8",
            "traffic.cut_ins.rel_speed_min_mps=-3",
            "traffic.cut_ins.rel_speed_max_mps=-3",
            "trace_resolution=sumo_step",
            "seed=0",
        ],
    )
    res = run_scenario(sc, "none", trace=True)
    o, log = res.outcome, res.trace
    assert o["end_reason"] == "duration" and o["cut_ins"] >= 2, o  # it played out, with cut-ins
    gap = log["gap_m"].to_numpy()
    jumps = np.flatnonzero(np.diff(gap) < -3.0) + 1  # a new, nearer leader
    assert len(jumps) >= o["cut_ins"]
    hits = 0
    for k in jumps:
        if abs(gap[k] - 8.0) <= 0.02:
            hits += 1
            rel = log["lead_speed_mps"].iloc[k] - log["ego_speed_mps"].iloc[k]
            assert rel == pytest.approx(-3.0, abs=0.1)
    assert hits == o["cut_ins"]  # every cut-in is one of these jumps (others: SUMO's own lane changes)


@pytest.mark.parametrize("sumo_step_s", [0.01, 0.02])
def test_cut_ins_come_at_the_rate_per_km(sumo_step_s):
    """Made and skipped cut-ins together are the Poisson process in the ego's distance: their count
    over the distance of 3 runs is inside the exact 99 % interval of 20 per km, at either SUMO step."""
    events, km = 0, 0.0
    for seed in range(3):
        sc = load_scenario(
            "traffic", BASE + [f"sumo_step_s={sumo_step_s}", "traffic.cut_ins.rate_per_km=20", f"seed={seed}"]
        )
        o = run_scenario(sc, "smc").outcome
        assert o["end_reason"] == "duration"
        events += o["cut_ins"] + o["cut_ins_skipped"]
        km += o["distance_m"] / 1000.0
    lo, hi = garwood_interval(events, 0.99)
    assert lo / km <= 20.0 <= hi / km, (events, km)
    assert events > 0


def test_no_cut_ins_by_default():
    o = run_scenario(load_scenario("traffic", BASE), "smc").outcome
    assert (o["cut_ins"], o["cut_ins_skipped"], o["cut_in_collision"]) == (0, 0, False)
