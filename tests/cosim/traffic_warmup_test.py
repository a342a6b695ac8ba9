"""Warm states, explicit traffic parameters and event-driven hard braking in the bridge.

Every traffic run starts a fresh SUMO session from a saved warm-up (``--load-state``);
with ``traffic.warmup_pool`` = P >= 1 the warm-up is made once per traffic configuration
and pool index and reused. A sample's outcome must depend on its scenario alone: the same
in a fresh process, after other runs, whether its warm state was made now or cached.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import libsumo
import numpy as np
import pandas as pd
import pytest

import cosim.bridge as bridge
from cosim.bridge import EGO_ID, EgoBridge, truncated_normal, warm_state, warmup_index, warmup_seed
from cosim.run import run_scenario
from cosim.scenario import HardBrakingSpec, TrafficSpec, load_scenario

ROOT = Path(__file__).resolve().parents[2]
OVERRIDES = [
    "duration_s=4",
    "traffic.warmup_s=20",
    "ego_start_m=600",
    "traffic.warmup_pool=4",
    "traffic.hard_braking.rate_per_veh_h=600",
    "trace_resolution=sumo_step",
]


def pooled(seed: int, *extra: str):
    return load_scenario("traffic", [*OVERRIDES, f"seed={seed}", *extra])


def digest(result) -> str:
    """A hash of the trace (every column, exact) and of the outcome without wall time."""
    h = hashlib.sha256(pd.util.hash_pandas_object(result.trace, index=True).to_numpy().tobytes())
    o = {k: v for k, v in result.outcome.items() if k not in ("wall_time_s", "warmup_wall_s")}
    h.update(json.dumps(o, sort_keys=True, default=repr).encode())
    return h.hexdigest()


def assert_same_run(a, b) -> None:
    pd.testing.assert_frame_equal(a.trace, b.trace, check_exact=True)
    assert digest(a) == digest(b)


def test_pooled_run_is_reproducible_in_a_fresh_process_and_after_other_runs():
    """Seed 11 in a fresh process, and here after runs of other seeds (some on the same warm
    state, some not): the same trace and outcome, bit for bit."""
    code = (
        "import sys, tests.cosim.traffic_warmup_test as t; from cosim.run import run_scenario; "
        "print(t.digest(run_scenario(t.pooled(11))))"
    )
    fresh = (
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, capture_output=True, text=True)
        .stdout.strip()
        .splitlines()[-1]
    )
    first = run_scenario(pooled(11))
    for seed in (12, 13, 14):
        run_scenario(pooled(seed))
    again = run_scenario(pooled(11))
    assert_same_run(first, again)
    assert digest(first) == fresh
    assert first.outcome["hard_braking_events"] > 0


def test_a_run_loading_the_cached_state_equals_the_run_that_made_it():
    bridge.clear_warm_cache()
    made = run_scenario(pooled(21))
    assert bridge.warm_states_made() == 1
    loaded = run_scenario(pooled(21))
    assert bridge.warm_states_made() == 1
    assert_same_run(made, loaded)


def test_the_warm_state_depends_on_the_pool_index_not_on_the_sample():
    """Seeds of one pool index share a warm state (its key and its file); another index
    gives another state; the sample's own seed then changes what follows the warm-up."""
    tr = pooled(1).traffic
    by_index: dict[int, list[int]] = {}
    for seed in range(40):
        by_index.setdefault(warmup_index(seed, tr.warmup_pool), []).append(seed)
    assert sorted(by_index) == [0, 1, 2, 3]  # every index is used
    (s1, s2), s3 = by_index[0][:2], by_index[1][0]
    keys = {s: warmup_seed("multilane", tr, 0.01, s)[2] for s in (s1, s2, s3)}
    assert keys[s1] == keys[s2] != keys[s3]
    bridge.clear_warm_cache()
    a, b, c = (warm_state("multilane", tr, 0.01, s, ROOT) for s in (s1, s2, s3))
    assert a is b and a.path.read_bytes() == b.path.read_bytes()
    assert a.path != c.path and a.index == 0 and c.index == 1

    def body(ws):  # the state without its header (which names the time of writing)
        text = ws.path.read_text()
        return text[text.index("<snapshot") :]

    assert body(a) != body(c)
    # the pool-0 warm-up is the sample's own: another seed, another state
    own = [warmup_seed("multilane", TrafficSpec(**{**tr.__dict__, "warmup_pool": 0}), 0.01, s)[2] for s in (s1, s2)]
    assert own[0] != own[1] != keys[s1]
    # two samples on one warm state differ after it (their own arrivals, hard braking, SUMO seed)
    r1, r2 = run_scenario(pooled(s1)), run_scenario(pooled(s2))
    assert not r1.trace.equals(r2.trace)


def test_pool_zero_run_goes_through_its_own_saved_state_and_is_reproducible():
    sc = load_scenario("traffic", ["duration_s=3", "traffic.warmup_s=15", "ego_start_m=500", "seed=5"])
    assert sc.traffic.warmup_pool == 0
    a, b = run_scenario(sc), run_scenario(sc)
    assert_same_run(a, b)
    assert not bridge._WARM_CACHE or all(ws.index is not None for ws in bridge._WARM_CACHE.values())


def test_traffic_preset_with_a_pool_plays_out():
    """The shipped preset (60 s warm-up) from a pooled warm state: vehicles around the ego,
    hard-braking events, a leader and a follower; when the ego brakes the follower slows."""
    sc = load_scenario("traffic", ["traffic.warmup_pool=8", "seed=3"])
    with EgoBridge(
        road=sc.road,
        step_s=sc.sumo_step_s,
        seed=sc.seed,
        rng=np.random.default_rng(sc.seed),
        ego_lane=sc.ego_lane,
        ego_front_m=sc.ego_start_m,
        ego_speed_mps=25.0,
        traffic=sc.traffic,
    ) as b:
        sur = b.start()
        assert b.warmup_index is not None and b.warm_state.time_s == pytest.approx(59.99)
        assert libsumo.vehicle.getIDCount() > 50
        assert libsumo.vehicle.getSpeedFactor("t0") != 1.0  # set from our draws
        x, v = sc.ego_start_m, 25.0
        for _ in range(500):  # 5 s at 25 m/s: the follower closes up
            x += 0.25
            sur = b.step(x, v)
        assert sur.follower_id
        follower, v_follow = sur.follower_id, sur.follower_speed_mps
        for _ in range(300):  # the ego brakes at 6 m/s^2 for 3 s
            v_new = max(v - 6 * 0.01, 0.0)
            x += 0.01 * (v + v_new) / 2
            v = v_new
            sur = b.step(x, v)
        assert b.hard_braking_events > 0
        assert libsumo.vehicle.getLanePosition(EGO_ID) == pytest.approx(x, abs=1e-6)
        if sur.follower_id == follower:
            assert sur.follower_speed_mps < v_follow - 5.0
        else:  # it changed lanes to pass: whoever follows now is slower than the follower was
            assert sur.follower_id == "" or sur.follower_speed_mps < v_follow


def test_hard_braking_events_come_at_the_configured_rate():
    """Event-driven injection: over 20 s the number of events is the rate times the time
    the vehicles spent eligible (on the road, within the radius, not braking), within 4 sigma."""
    hb = HardBrakingSpec(
        rate_per_veh_h=600.0,
        decel_min_mps2=5.0,
        decel_max_mps2=6.0,
        duration_min_s=0.5,
        duration_max_s=0.6,
        radius_m=5000.0,
    )
    tr = TrafficSpec(flow_veh_per_h_per_lane=1500.0, warmup_s=20.0, hard_braking=hb)
    with EgoBridge(
        road="multilane",
        step_s=0.01,
        seed=4,
        rng=np.random.default_rng(4),
        ego_lane=1,
        ego_front_m=300.0,
        ego_speed_mps=25.0,
        traffic=tr,
    ) as b:
        b.start()
        x, exposure = 300.0, 0.0
        for _ in range(2000):
            on_road = [vid for vid in libsumo.vehicle.getIDList() if vid.startswith("t")]
            exposure += sum(vid not in b._braking for vid in on_road) * 0.01
            x += 0.25
            b.step(x, 25.0)
        expected = exposure * 600.0 / 3600.0
        assert expected > 100
        assert abs(b.hard_braking_events - expected) < 4.0 * np.sqrt(expected)


def test_speed_factors_are_sumo_normc_from_our_rng():
    rng = np.random.default_rng(0)
    x = np.array([truncated_normal(rng, 1.0, 0.3, 0.5, 1.5) for _ in range(20000)])
    assert x.min() >= 0.5 and x.max() <= 1.5
    from scipy import stats

    ref = stats.truncnorm((0.5 - 1.0) / 0.3, (1.5 - 1.0) / 0.3, loc=1.0, scale=0.3)
    assert stats.kstest(x, ref.cdf).pvalue > 1e-3
    assert truncated_normal(rng, 1.2, 0.0, 0.2, 2.0) == 1.2


@pytest.mark.parametrize("step, seed", [(0.05, 24), (0.1, 7)])
def test_no_vehicle_overlaps_the_ego_at_insertion(step, seed):
    """A traffic vehicle that changes into the ego's lane during the insertion step is
    removed too: no contact at t = 0. (Before, these cases started with the ego inside a
    car, -1.7 m and -0.97 m; SUMO's lane changes are instantaneous and a longer step makes
    one at the ego's place more likely.)"""
    r = run_scenario(load_scenario("traffic", ["duration_s=1", f"seed={seed}", f"sumo_step_s={step}"]))
    assert not r.outcome["collision"]
    assert r.trace["gap_m"].dropna().iloc[0] > 30.0


def test_shared_warm_state_folder_gives_the_same_run(tmp_path, monkeypatch):
    """With AEB_COSIM_WARM_DIR (a batch's workers share warm states there) a run is the run that
    made its state in this process: made into the folder, then loaded from it by a fresh process."""
    bridge.clear_warm_cache()
    own = run_scenario(pooled(21))
    bridge.clear_warm_cache()
    monkeypatch.setenv(bridge.WARM_DIR_ENV, str(tmp_path / "warm"))
    made = run_scenario(pooled(21))
    files = sorted(p.suffix for p in (tmp_path / "warm").iterdir())
    assert files == [".json", ".lock", ".xml"]  # the state, its metadata and the lock its maker held
    code = (
        "import tests.cosim.traffic_warmup_test as t; from cosim.run import run_scenario; "
        "print(t.digest(run_scenario(t.pooled(21))))"
    )
    loaded = (
        subprocess.run(
            [sys.executable, "-c", code],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
            env={**__import__("os").environ, bridge.WARM_DIR_ENV: str(tmp_path / "warm")},
        )
        .stdout.strip()
        .splitlines()[-1]
    )
    bridge.clear_warm_cache()
    assert_same_run(own, made)
    assert loaded == digest(own)
    assert own.outcome["sim_time_s"] == pytest.approx(4.0)


def test_a_shared_warm_state_is_made_once(tmp_path):
    """Two processes that need the same warm state at once: one makes it while the other waits for its
    lock, then loads it (before the lock both made it); both runs are the run made in this process."""
    bridge.clear_warm_cache()
    run = run_scenario(pooled(21))
    assert run.outcome["sim_time_s"] == pytest.approx(4.0) and run.outcome["end_reason"] == "duration"
    own = digest(run)
    bridge.clear_warm_cache()
    code = (
        "import cosim.bridge as b, tests.cosim.traffic_warmup_test as t; from cosim.run import run_scenario\n"
        "made = b.make_warm_state\n"
        "def counted(*a, **k):\n    print('MADE', flush=True)\n    return made(*a, **k)\n"
        "b.make_warm_state = counted\n"
        "print(t.digest(run_scenario(t.pooled(21))))"
    )
    env = {**__import__("os").environ, bridge.WARM_DIR_ENV: str(tmp_path / "warm")}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300)[0].split() for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    assert sum(o.count("MADE") for o in outs) == 1, outs
    assert [o[-1] for o in outs] == [own, own]
