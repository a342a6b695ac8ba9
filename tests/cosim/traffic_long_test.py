"""Long traffic runs stay bounded: arrivals that cannot enter are dropped and counted.

Behind an ego at rest the queue reaches back to the road's start; from then on each
Poisson arrival of that lane would wait at the start for ever (a SUMO pending insertion,
retried every step), and the backlog would grow by one vehicle per arrival without end.
The bridge lets at most ``max_waiting_per_lane`` arrivals of a lane wait and drops the
others (``rejected_arrivals``), drawing their random numbers all the same.
"""

from __future__ import annotations

import libsumo
import numpy as np
import pandas as pd

import cosim.run as run
from cosim.bridge import EGO_ID, MAX_WAITING_PER_LANE, EgoBridge
from cosim.scenario import HardBrakingSpec, TrafficSpec, load_scenario

CAR_SPACE_M = 4.5 + 2.5  # a car and its minGap: the least room a queued car takes [m]


def blocked_overrides(duration_s: float) -> list[str]:
    """The traffic preset with the ego at rest 100 m from the start of lane 1 and no lane changes."""
    return [
        f"duration_s={duration_s}",
        "ego_speed_kmh=0",
        "ego_set_speed_kmh=0",
        "ego_start_m=100",
        "traffic.warmup_s=5",
        "traffic.lane_changes=false",
        "traffic.flow_veh_per_h_per_lane=3000",
        "trace_resolution=sumo_step",
    ]


def test_queue_behind_a_standing_ego_stays_within_what_the_road_holds(monkeypatch):
    """The ego stands 100 m from the start of its lane for 75 s at 3000 veh/h per lane: its
    lane's queue plus the arrivals waiting for it never exceed what 100 m hold plus the cap,
    and the arrivals that found the entry queue full are counted. (Without the cap every
    arrival of that lane after the first 15 or so waits: with the bridge before the cap,
    43 were waiting at the end, and queue plus waiting reached 56 > 15 + 30.)"""
    lane_of: dict[str, int] = {}
    add = libsumo.vehicle.add

    def add_and_note_lane(vid, *a, **kw):
        lane_of[vid] = int(kw["departLane"])
        return add(vid, *a, **kw)

    monkeypatch.setattr(libsumo.vehicle, "add", add_and_note_lane)
    seen = {"max_lane1": 0, "max_waiting": [0, 0, 0], "bridge": None}

    class Watched(EgoBridge):
        def step(self, *a, **kw):
            sur = super().step(*a, **kw)
            seen["bridge"] = self
            waiting = [0, 0, 0]
            for vid in libsumo.simulation.getPendingVehicles():
                waiting[lane_of[vid]] += 1
            ego_rear = libsumo.vehicle.getLanePosition(EGO_ID) - 4.5
            queued = [
                v
                for v in libsumo.lane.getLastStepVehicleIDs("road_1")
                if v != EGO_ID and libsumo.vehicle.getLanePosition(v) < ego_rear + 1e-6
            ]
            seen["max_lane1"] = max(seen["max_lane1"], len(queued) + waiting[1])
            seen["max_waiting"] = [max(m, w) for m, w in zip(seen["max_waiting"], waiting)]
            return sur

    monkeypatch.setattr(run, "EgoBridge", Watched)
    result = run.run_scenario(load_scenario("traffic", blocked_overrides(75.0)))
    b = seen["bridge"]
    assert result.outcome["end_reason"] == "duration" and result.outcome["sim_time_s"] == 75.0
    holds = int(100.0 // CAR_SPACE_M) + 1  # queued vehicles behind the ego, at most
    assert seen["max_lane1"] <= holds + MAX_WAITING_PER_LANE
    assert max(seen["max_waiting"]) <= MAX_WAITING_PER_LANE
    assert seen["max_waiting"][1] == MAX_WAITING_PER_LANE  # the blocked lane did fill its queue
    assert b.rejected_arrivals > 0
    assert result.outcome["rejected_arrivals"] == b.rejected_arrivals
    # every arrival was either added to SUMO (it entered or still waits) or dropped
    assert len(lane_of) + b.rejected_arrivals == b._next_id


def _blocked_bridge(max_waiting: int, hard_braking: float = 0.0) -> EgoBridge:
    tr = TrafficSpec(
        flow_veh_per_h_per_lane=3000.0,
        warmup_s=5.0,
        lane_changes=False,
        hard_braking=HardBrakingSpec(rate_per_veh_h=hard_braking),
    )
    return EgoBridge(
        road="multilane",
        step_s=0.01,
        seed=3,
        rng=np.random.default_rng(3),
        ego_lane=1,
        ego_front_m=100.0,
        ego_speed_mps=0.0,
        traffic=tr,
        max_waiting_per_lane=max_waiting,
    )


def test_dropping_arrivals_does_not_shift_the_random_stream():
    """With a cap of 2 many arrivals are dropped; the arrival times (drawn from the numpy
    Generator) are still exactly those of a run that drops none."""
    schedules = {}
    for cap in (2, 10**6):
        with _blocked_bridge(cap) as b:
            b.start()
            arrivals = []
            for _ in range(3000):
                b.step(100.0, 0.0)
                arrivals.append((b._next_id, tuple(b._next_arrival)))
            schedules[cap] = (arrivals, b.rejected_arrivals, len(libsumo.simulation.getPendingVehicles()))
    (small, rejected_small, pending_small), (large, rejected_large, pending_large) = schedules[2], schedules[10**6]
    assert small == large
    assert rejected_small > 10 and rejected_large == 0
    assert pending_small <= 3 * 2 < pending_large


def test_a_run_that_drops_nothing_is_the_run_without_a_cap(monkeypatch):
    """Free-flowing traffic (a few arrivals wait a moment, none is dropped) gives the same
    trace and outcome with the cap as with no cap at all."""
    sc = load_scenario(
        "traffic",
        ["duration_s=6", "traffic.warmup_s=25", "ego_start_m=600", "seed=7", "traffic.hard_braking.rate_per_veh_h=600"],
    )
    capped = run.run_scenario(sc)

    class Uncapped(EgoBridge):
        def __init__(self, **kw):
            super().__init__(**kw, max_waiting_per_lane=10**9)

    monkeypatch.setattr(run, "EgoBridge", Uncapped)
    uncapped = run.run_scenario(sc)
    assert capped.outcome["rejected_arrivals"] == 0 and capped.outcome["hard_braking_events"] > 0
    pd.testing.assert_frame_equal(capped.trace, uncapped.trace, check_exact=True)
    drop = ("wall_time_s", "warmup_wall_s")
    assert {k: v for k, v in capped.outcome.items() if k not in drop}.keys() == {
        k: v for k, v in uncapped.outcome.items() if k not in drop
    }.keys()
    for k, a in capped.outcome.items():
        if k not in drop:
            b = uncapped.outcome[k]
            assert a == b or (isinstance(a, float) and np.isnan(a) and np.isnan(b)), k
