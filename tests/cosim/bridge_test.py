"""The two-way libsumo bridge: exact lead manoeuvre, the ego seen by SUMO traffic, leader changes."""

from __future__ import annotations

import math

import libsumo
import numpy as np
import pytest

from cosim.bridge import EGO_ID, LEAD_ID, EgoBridge
from cosim.paper import run_paper
from cosim.run import run_scenario
from cosim.scenario import HardBrakingSpec, Scenario, TrafficSpec

V0 = 100 / 3.6


@pytest.fixture(scope="module")
def paper_trace():
    return run_paper("smc").trace


def test_lead_manoeuvre_is_exact(paper_trace):
    """SUMO drives the paper's lead exactly: -8 m/s^2 (within 1 %) to rest, ballistic positions."""
    tr = paper_trace.iloc[::10]  # one row per 10 ms SUMO step
    v = tr["lead_speed_mps"].to_numpy()
    dv = np.diff(v) / 0.01
    braking = (v[:-1] > 0.1) & (v[1:] > 0.0)
    assert braking.sum() > 300
    np.testing.assert_allclose(dv[braking], -8.0, rtol=0.01)
    stopped = tr["lead_speed_mps"].to_numpy() == 0.0
    assert stopped.any()
    # the lead's rear bumper comes to rest v0^2/(2a) beyond where it started (100 + 10 m)
    lead_pos = tr["lead_position_m"].to_numpy()[stopped]
    assert lead_pos == pytest.approx(110.0 + V0**2 / 16.0, abs=0.01)


def _bridge(**kw) -> EgoBridge:
    defaults = dict(
        road="multilane",
        step_s=0.01,
        seed=1,
        rng=np.random.default_rng(1),
        ego_lane=1,
        ego_front_m=500.0,
        ego_speed_mps=25.0,
    )
    defaults.update(kw)
    return EgoBridge(**defaults)


def test_sumo_sees_the_ego_and_its_follower_brakes():
    """A SUMO car behind the ego slows down when the Python ego brakes."""
    with _bridge() as b:
        b.start()
        libsumo.vehicle.add(
            "follower",
            "through",
            typeID="DEFAULT_VEHTYPE",
            depart="now",
            departLane="1",
            departPos="460",
            departSpeed="25",
        )
        libsumo.vehicle.setLaneChangeMode("follower", 0)
        x, v = 500.0, 25.0
        sur = b.step(x + 0.25, v)
        speeds = []
        for _ in range(300):  # ego brakes at 6 m/s^2 for 3 s
            v_new = max(v - 6 * 0.01, 0.0)
            x += 0.01 * (v + v_new) / 2
            v = v_new
            sur = b.step(x, v)
            speeds.append(libsumo.vehicle.getSpeed("follower"))
        assert libsumo.vehicle.getLanePosition(EGO_ID) == pytest.approx(x, abs=1e-6)
        assert libsumo.vehicle.getSpeed(EGO_ID) == pytest.approx(v)
        assert sur.follower_id == "follower"
        assert speeds[-1] < 20.0 and speeds[-1] < speeds[0] - 5.0  # it reacted to the ego
        assert sur.follower_gap_m > 0


def test_leader_change_is_followed():
    """A cut-in makes the gap jump to the new leader; no leader means no target."""
    with _bridge(lead=(580.0, 25.0, 4.5)) as b:
        sur = b.start()
        assert sur.leader_id == LEAD_ID
        assert sur.gap_m == pytest.approx(80.0, abs=1e-6)
        libsumo.vehicle.add("cutter", "through", depart="now", departLane="0", departPos="535", departSpeed="25")
        x = 500.0
        ids, gaps = [], []
        for k in range(400):
            x += 0.25
            sur = b.step(x, 25.0, 25.0)
            if k == 5:
                libsumo.vehicle.changeLane("cutter", 1, 5.0)
            ids.append(sur.leader_id)
            gaps.append(sur.gap_m)
        assert ids[0] == LEAD_ID and ids[-1] == "cutter"
        i = ids.index("cutter")
        assert gaps[i - 1] > 70 and gaps[i] < 40  # the gap jumps at the cut-in
        libsumo.vehicle.remove("cutter")
        libsumo.vehicle.remove(LEAD_ID)
        sur = b.step(x + 0.25, 25.0, None)
        assert sur.leader_id == "" and math.isinf(sur.gap_m)


def test_no_leader_no_aeb():
    sc = Scenario(name="alone", road="straight", duration_s=3.0, ego_speed_kmh=80.0)
    r = run_scenario(sc)
    assert (r.trace["mode"] == "cruise").all()
    # no leader: every leader quantity is NaN (one convention for an absent vehicle)
    for c in ("gap_m", "lead_speed_mps", "lead_position_m", "measured_gap_m", "measured_lead_speed_mps"):
        assert r.trace[c].isna().all(), c
    assert (r.trace["leader_id"] == "").all() and not r.trace["aeb_target"].any()
    assert r.outcome["sim_time_s"] == pytest.approx(3.0) and r.outcome["end_reason"] == "duration"
    assert math.isnan(r.outcome["min_gap_m"]) and math.isnan(r.outcome["min_ttc_s"])
    assert r.outcome["n_activations"] == 0 and not r.outcome["collision"]
    assert r.trace["ego_speed_mps"].iloc[-1] == pytest.approx(80 / 3.6, abs=0.05)


def traffic_scenario(seed: int) -> Scenario:
    return Scenario(
        name="t",
        road="multilane",
        duration_s=6.0,
        seed=seed,
        ego_speed_kmh=100.0,
        ego_lane=1,
        ego_start_m=600.0,
        ego_set_speed_kmh=120.0,
        traffic=TrafficSpec(
            flow_veh_per_h_per_lane=1800.0, warmup_s=25.0, hard_braking=HardBrakingSpec(rate_per_veh_h=600.0)
        ),
    )


def test_same_seed_same_traffic_and_outcome():
    a, b, c = (run_scenario(traffic_scenario(s)) for s in (7, 7, 8))
    strip = lambda o: {k: v for k, v in o.items() if k not in ("wall_time_s", "warmup_wall_s")}  # noqa: E731
    assert strip(a.outcome) == strip(b.outcome) or all(
        (x == y) or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(strip(a.outcome).values(), strip(b.outcome).values())
    )
    assert a.trace["leader_id"].tolist() == b.trace["leader_id"].tolist()
    np.testing.assert_array_equal(a.trace["gap_m"].to_numpy(), b.trace["gap_m"].to_numpy())
    assert a.outcome["hard_braking_events"] > 0
    # another seed gives other traffic
    assert a.trace["leader_id"].tolist() != c.trace["leader_id"].tolist() or not np.array_equal(
        a.trace["gap_m"].to_numpy(), c.trace["gap_m"].to_numpy()
    )


def test_one_bridge_per_process_and_clean_restart():
    with _bridge() as b:
        b.start()
        with pytest.raises(RuntimeError, match="one simulation per process"):
            _bridge()
    with _bridge() as b:  # the first one closed cleanly: a new one starts
        assert b.start().leader_id == ""


def test_follower_into_ego_contact_is_seen_and_nobody_teleports():
    """A follower that does not brake runs into the braking ego: the follower gap reaches 0,
    SUMO only reports it (no teleport), and the outcome records it."""
    from analysis.outcomes import outcome_record
    import pandas as pd

    with _bridge() as b:
        b.start()
        libsumo.vehicle.add("blind", "through", depart="now", departLane="1", departPos="455", departSpeed="25")
        libsumo.vehicle.setLaneChangeMode("blind", 0)
        x, v = 500.0, 25.0
        sur = b.step(x + 0.25, v)
        libsumo.vehicle.setSpeedMode("blind", 0)
        gaps = []
        for _ in range(400):
            libsumo.vehicle.setSpeed("blind", 25.0)  # never brakes
            v_new = max(v - 8 * 0.01, 0.0)
            x += 0.01 * (v + v_new) / 2
            v = v_new
            sur = b.step(x, v)
            if sur.follower_id == "blind":
                gaps.append(sur.follower_gap_m)
        assert min(gaps) <= 0.0
        assert "blind" in libsumo.vehicle.getIDList() and EGO_ID in libsumo.vehicle.getIDList()
    trace = pd.DataFrame(
        {
            "time_s": np.arange(len(gaps)) * 0.01,
            "gap_m": np.inf,
            "ego_speed_mps": 1.0,
            "lead_speed_mps": np.nan,
            "mode": "cruise",
            "ego_accel_mps2": 0.0,
            "follower_gap_m": gaps,
        }
    )
    rec = outcome_record(trace)
    assert rec["follower_collision"] and rec["min_follower_gap_m"] <= 0.0 and not rec["collision"]


def test_hard_braking_events_decelerate_traffic_as_drawn():
    """Injected events brake a SUMO vehicle at a rate inside the configured range, then release it."""
    hb = HardBrakingSpec(
        rate_per_veh_h=3600.0,
        decel_min_mps2=6.0,
        decel_max_mps2=7.0,
        duration_min_s=0.5,
        duration_max_s=0.6,
        radius_m=2000.0,
    )
    tr = TrafficSpec(flow_veh_per_h_per_lane=1500.0, warmup_s=20.0, hard_braking=hb)
    with _bridge(traffic=tr, ego_front_m=300.0) as b:
        b.start()
        x = 300.0
        seen: dict[tuple[str, float], list[tuple[int, float]]] = {}  # (vehicle, event) -> (step, speed)
        for k in range(200):
            x += 0.25
            b.step(x, 25.0)
            for vid, (decel, end) in b._braking.items():
                seen.setdefault((vid, end), []).append((k, libsumo.vehicle.getSpeed(vid)))
        assert b.hard_braking_events > 0
        rates = []
        for (vid, end), samples in seen.items():
            steps = np.array([k for k, _ in samples])
            speeds = np.array([v for _, v in samples])
            assert np.all(np.diff(steps) == 1)  # one event: consecutive steps
            dv = -np.diff(speeds) / 0.01
            moving = speeds[1:] > 0.0
            rates.extend(dv[moving])
        assert len(rates) > 20
        rates = np.array(rates)
        assert np.all((rates >= 6.0 - 1e-6) & (rates <= 7.0 + 1e-6))  # braking at a rate drawn from [6, 7]
