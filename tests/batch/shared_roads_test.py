"""Many scenarios in one SUMO (cosim.batch.shared_roads.SharedRoads) give what each gives alone.

Alone = :func:`cosim.run.run_scenario` with its full per-step log and
:func:`analysis.outcomes.outcome_record`; shared = K scenarios side by side on
disconnected roads, egos advanced together, outcomes computed online. Tested on a mix
of the things that differ per vehicle (controller, friction, sensor noise and latency,
brake chain, margin, NCAP family), at several K, on the paper scenario and on the
whole Euro NCAP grid.
"""

from __future__ import annotations

import math
from pathlib import Path
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from analysis.outcomes import outcome_record
from cosim.batch.chunk_runner import OUTCOME_COLUMNS, outcome_columns, run_chunk
from cosim.batch.shared_roads import SharedRoads, can_share, profile_speeds
from cosim.run import run_scenario
from cosim.scenario import load_scenario

TOL = 1e-9


def _mixed_scenarios():
    """Twelve scenarios that differ in everything a vehicle's record carries."""
    rng = np.random.default_rng(5)
    out = []
    for i in range(12):
        base = ("ccrs", "ccrm", "ccrb")[i % 3]
        ov = [f"ego_speed_kmh={rng.uniform(20, 80):.3f}", f"seed={i}"]
        if i % 4 == 1:
            ov += ["sensor.gap_noise_std_m=0.2", "sensor.latency_s=0.05", "sensor.dropout_probability=0.05"]
        if i % 5 == 2:
            ov += ["road_friction='wet'", "assumed_friction='dry'"]
        if i % 6 == 3:
            ov += ["actuator.dead_time_s=0.05", "margin_m=2.5"]
        out.append((i, load_scenario(base, ov), "lqr" if i % 2 else "smc"))
    return out


def _same(a: dict, b: dict, keys) -> list:
    bad = []
    for k in keys:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float):
            if not ((math.isnan(x) and math.isnan(y)) or abs(x - y) <= TOL):
                bad.append((k, x, y))
        elif x != y:
            bad.append((k, x, y))
    return bad


@pytest.fixture(scope="module")
def alone():
    jobs = _mixed_scenarios()
    return jobs, {i: outcome_columns(run_scenario(replace(sc, controller=c)).outcome) for i, sc, c in jobs}


@pytest.mark.parametrize("slots", [1, 5, 12])
def test_shared_equals_alone(alone, slots):
    """Every outcome column agrees to 1e-9, whatever the number of roads (1, 5, 12)."""
    jobs, ref = alone
    with SharedRoads(slots, 0.01, 0.001) as roads:
        got = {k: outcome_columns(o) for k, c, o in roads.run(jobs)}
        # a slot's two vehicles serve all its scenarios (moved into place, not added anew; a contact's
        # leave, 0 of these 12 collide), and none is left in SUMO at the end
        import libsumo

        assert roads._n_added == 2 * slots and libsumo.vehicle.getIDCount() == 0
    assert set(got) == set(ref)
    for i in ref:
        assert _same(ref[i], got[i], OUTCOME_COLUMNS) == [], i
    # the scenarios played out: each ran to an end of its own (a CCRm at 23 km/h starts 3.6 m behind
    # the target and is over in 0.2 s), and most braked, the noisy ones too
    assert all(
        ref[i]["sim_time_s"] >= 0.1 and ref[i]["end_reason"] in ("at_rest", "slower_than_target", "duration", "contact")
        for i in ref
    )
    assert sum(not math.isnan(ref[i]["t_first_activation_s"]) for i in ref) >= 9


def test_compiled_calls_are_built():
    """The install built cosim.batch._slot_calls and it found its libsumo functions (else batches fall back,
    silently slower, to the Python loops)."""
    import cosim.batch.shared_roads as mr

    assert mr.COMPILED_SLOT_CALLS, "cosim.batch._slot_calls is not built (no C++ compiler at install?)"


def test_compiled_calls_are_used_only_with_the_libsumo_release_they_were_written_for():
    """The extension looks up libsumo's C++ symbols by their mangled names: another release may
    keep a name and change what it does, so any release but SLOT_CALLS_LIBSUMO's runs the Python
    loops (with a warning), and the dependencies hold libsumo to that release."""
    import tomllib

    import cosim.batch.shared_roads as mr

    assert mr.slot_calls_fit(mr.libsumo_release())  # this install's
    assert mr.slot_calls_fit(mr.SLOT_CALLS_LIBSUMO + ".7")
    for other in ("1.29.0", "1.2.8", "2.28.0", "unknown", ""):
        assert not mr.slot_calls_fit(other), other
    deps = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"][
        "dependencies"
    ]
    for wheel in ("libsumo", "eclipse-sumo", "sumolib", "sumo-data"):
        assert f"{wheel}=={mr.SLOT_CALLS_LIBSUMO}.*" in deps, wheel


def test_compiled_calls_equal_the_python_loops(alone):
    """The per-slot libsumo calls made from C++ give the Python loops' outcomes, bit for bit."""
    jobs, ref = alone
    got = {}
    for compiled in (True, False):
        with SharedRoads(5, 0.01, 0.001, compiled_calls=compiled) as roads:
            got[compiled] = {k: o for k, c, o in roads.run(jobs)}
    assert set(got[True]) == set(got[False]) == set(ref)
    for i in ref:
        a, b = got[True][i], got[False][i]
        assert a.keys() == b.keys()
        assert [k for k in a if not (a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]))] == [], i
    # played out: every run went on past its start to an end of its own, and most braked
    assert all(
        got[True][i]["sim_time_s"] >= 0.1
        and got[True][i]["end_reason"] in ("at_rest", "slower_than_target", "duration", "contact")
        for i in ref
    )
    assert sum(not math.isnan(got[True][i]["t_first_activation_s"]) for i in ref) >= 9


def test_shared_equals_alone_at_other_steps():
    """At a 20 ms SUMO step and a 2 ms ego step too, with the roads refilled (3 roads, 6 scenarios):
    the compiled calls, the kept vehicles and the lead commands follow the step, and the outcomes
    are the single runs'."""
    jobs = [(i, replace(sc, sumo_step_s=0.02, ego_step_s=0.002), c) for i, sc, c in _mixed_scenarios()[:6]]
    ref = {i: outcome_columns(run_scenario(replace(sc, controller=c), trace=False).outcome) for i, sc, c in jobs}
    with SharedRoads(3, 0.02, 0.002) as roads:
        got = {k: outcome_columns(o) for k, c, o in roads.run(jobs)}
        assert roads._n_added == 6  # 3 roads' vehicles served all 6
    for i in ref:
        assert _same(ref[i], got[i], OUTCOME_COLUMNS) == [], i
    assert all(
        ref[i]["sim_time_s"] >= 0.1 and ref[i]["end_reason"] in ("at_rest", "slower_than_target", "duration", "contact")
        for i in ref
    )
    assert sum(not math.isnan(ref[i]["t_first_activation_s"]) for i in ref) >= 4


def test_online_outcome_equals_the_trace_outcome():
    """The kernel's online accumulators give outcome_record's numbers on the same run."""
    for i, sc, c in _mixed_scenarios()[:6]:
        res = run_scenario(replace(sc, controller=c))
        offline = outcome_record(res.trace)
        online = run_scenario(replace(sc, controller=c), trace=False).outcome
        assert _same(offline, online, OUTCOME_COLUMNS.keys() & offline.keys()) == [], (i, sc.name)
        assert res.trace is not None and len(res.trace) > 200


def test_paper_scenario_through_the_batched_path():
    """The paper's scenario gives the same outcome in a batch as through run_scenario (both controllers)."""
    sc = load_scenario("paper")
    assert can_share(sc) == ""
    sample = SimpleNamespace(sample_id=0, values={}, scenario=sc)
    rows = {r["controller"]: r for r in run_chunk([sample], ["smc", "lqr"])}
    for c in ("smc", "lqr"):
        ref = outcome_columns(run_scenario(replace(sc, controller=c)).outcome)
        assert rows[c]["status"] == "ok"
        assert _same(ref, rows[c], OUTCOME_COLUMNS) == []
        assert rows[c]["end_reason"] == "at_rest" and not rows[c]["collision"]
        assert rows[c]["final_gap_m"] == pytest.approx(0.94, abs=0.01)  # the paper summary's 0.939 / 0.940


def test_ncap_grid_through_the_batched_path():
    """All 30 Euro NCAP tests, both controllers, 60 at once on shared roads: the single-run numbers."""
    from cosim.ncap import ncap_grid

    def scenario(t):
        ov = [f"ego_speed_kmh={t.ego_speed_kmh}", f"ncap.target_speed_kmh={t.target_speed_kmh}"]
        if t.family == "CCRb":
            ov += [f"ncap.target_decel_mps2={t.target_decel_mps2}", f"ncap.headway_m={t.headway_m}"]
        return load_scenario(t.family.lower(), ov)

    tests = ncap_grid()
    assert len(tests) == 30
    jobs = [((t.test_id, c), scenario(t), c) for t in tests for c in ("smc", "lqr")]
    with SharedRoads(len(jobs), 0.01, 0.001) as roads:
        got = {k: o for k, c, o in roads.run(jobs)}
    for (tid, c), sc, _ in jobs:
        ref = run_scenario(replace(sc, controller=c)).outcome
        assert _same(ref, got[(tid, c)], OUTCOME_COLUMNS) == [], (tid, c)
        assert got[(tid, c)]["manoeuvre_complete"] == ref["manoeuvre_complete"]


def test_profile_speeds_are_the_scalar_calls():
    sc = load_scenario("ccrb", ["ncap.target_decel_mps2=4", "ego_speed_kmh=50"])
    prof = sc.ncap_test().target_profile()
    t = np.arange(700) * 0.01
    assert np.array_equal(profile_speeds(prof, t), np.array([prof.speed(float(x)) for x in t]))


def test_what_cannot_share_runs_alone():
    assert "traffic" in can_share(load_scenario("traffic"))
    assert can_share(load_scenario("ccrs")) == ""
    with SharedRoads(2, 0.01, 0.001) as roads, pytest.raises(ValueError, match="cannot run on this SharedRoads"):
        list(roads.run([(0, load_scenario("traffic", ["duration_s=1"]), "smc")]))


def test_kept_collision_traces_do_not_end_the_shared_roads(tmp_path, monkeypatch):
    """--traces collisions: a kept trace is a run alone (a simulation of its own), made after the
    shared roads' SUMO closed. Made inside the roads' loop it ended their simulation, and the rest
    of the chunk silently ran alone, one run at a time (188 of 800 runs in one chunk)."""

    import cosim.batch.chunk_runner as runner
    from cosim.batch.config import load_batch_config

    cfg = load_batch_config(Path(__file__).resolve().parents[2] / "examples" / "lead_braking_mc.toml", n=400)
    samples = cfg.samples(range(300, 340))  # sample 308 collides with both controllers (seed 1)
    plain = {(r["sample_id"], r["controller"]): r for r in run_chunk(samples, ["smc", "lqr"])}
    alone = []
    real_alone = runner.run_alone
    monkeypatch.setattr(runner, "run_alone", lambda *a, **k: alone.append(a[:2]) or real_alone(*a, **k))
    rows = list(run_chunk(samples, ["smc", "lqr"], traces="collisions", trace_dir=tmp_path))
    hits = sorted((r["sample_id"], r["controller"]) for r in rows if r["collision"])
    assert len(rows) == 80 and all(r["status"] == "ok" and r["error"] == "" for r in rows)
    assert (308, "lqr") in hits and (308, "smc") in hits
    # the runs played out: every one ran for seconds and ended for a reason, the colliding ones in contact
    assert all(r["sim_time_s"] > 3.0 and r["end_reason"] in ("at_rest", "contact", "duration") for r in rows)
    assert all(r["end_reason"] == "contact" for r in rows if r["collision"])
    assert alone == []  # every run on the shared roads
    assert sorted(p.name for p in tmp_path.glob("*.parquet")) == sorted(f"{s}_{c}.parquet" for s, c in hits)
    for r in rows:
        assert _same(plain[(r["sample_id"], r["controller"])], r, OUTCOME_COLUMNS) == []
