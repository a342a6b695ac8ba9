"""Scenario runs end to end: the run and ncap commands, Euro NCAP tests, traffic with a driver."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from analysis.ncap_score import cell_colour, cell_points, ncap_score
from cosim.cli import main
from cosim.ncap import ncap_grid, ncap_subset
from cosim.run import run_ncap_test, run_scenario
from cosim.scenario import load_scenario

OUTCOME_KEYS = {
    "collision",
    "impact_speed_kmh",
    "impact_relative_speed_kmh",
    "min_gap_m",
    "min_ttc_s",
    "t_first_activation_s",
    "n_activations",
    "peak_decel_mps2",
    "follower_collision",
    "min_follower_gap_m",
    "final_gap_m",
    "sim_time_s",
    "wall_time_s",
}
PAPER_KEYS = {
    "t_release_s",
    "t_reengage_s",
    "t_stop_s",
    "stopping_distance_m",
    "slip_error_pct_front",
    "slip_error_pct_rear",
}


def test_run_command_with_preset_and_override(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "ccrs", "--set", "ego_speed_kmh=60", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert OUTCOME_KEYS | PAPER_KEYS <= set(summary)
    assert summary["test_id"] == "CCRs-60"
    tr = pd.read_parquet(out / "trace.parquet")
    assert {"time_s", "gap_m", "ego_speed_mps", "leader_id", "mode"} <= set(tr.columns)
    assert "collision" in capsys.readouterr().out


def test_run_command_reports_bad_scenarios(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nego_speed_kmh = 900\n')
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "ego_speed_kmh = 900" in err and "<= 250" in err
    assert main(["run", "ccrs", "--set", "nosuch=1"]) == 2
    assert "unknown key(s) nosuch" in capsys.readouterr().err


def test_paper_preset_matches_the_paper_command():
    from cosim.paper import run_paper

    a = run_scenario(load_scenario("paper")).outcome
    b = run_paper("smc").summary
    for k in ("final_gap_m", "t_release_s", "t_reengage_s", "stopping_distance_m"):
        assert a[k] == pytest.approx(b[k], rel=1e-9)


@pytest.mark.parametrize("test", ncap_subset(), ids=lambda t: t.test_id)
def test_ncap_subset_avoids_collision(test):
    row = run_ncap_test(test, "smc")
    assert row["error"] == ""
    assert not row["collision"] and row["score"] == 1.0
    assert row["peak_decel_mps2"] <= 0.9 * 9.81 + 1e-9  # never beyond the friction limit
    assert row["t_first_activation_s"] > 0


def test_ncap_failure_is_a_row_not_a_crash():
    class Broken:
        family, test_id, ego_speed_kmh, target_speed_kmh, target_decel_mps2, headway_m = (
            "CCRs",
            "CCRs-999",
            999.0,
            0.0,
            0.0,
            None,
        )

    row = run_ncap_test(Broken(), "smc")
    assert "ego_speed_kmh" in row["error"]


def test_ncap_command_subset(tmp_path, capsys):
    out = tmp_path / "n"
    assert main(["ncap", "--subset", "--controller", "smc", "--out", str(out)]) == 0
    df = pd.read_parquet(out / "ncap.parquet")
    assert len(df) == len(ncap_subset())
    assert {
        "family",
        "ego_speed_kmh",
        "target_speed_kmh",
        "target_decel_mps2",
        "headway_m",
        "collision",
        "impact_speed_kmh",
        "score",
        "colour",
        "points",
    } <= set(df.columns)
    # the Euro NCAP 2026 colour of each test follows from its relative impact speed (analysis.ncap_score)
    for _, row in df.iterrows():
        v = row["impact_relative_speed_kmh"] if row["collision"] else None
        assert row["colour"] == cell_colour(row["ego_speed_kmh"], v)
        assert row["points"] == cell_points(row["colour"])
    printed = capsys.readouterr().out
    scored = ncap_score(df)
    assert "Euro NCAP 2026 car-to-car rear score, smc" in printed
    assert f"total: {scored.loc['total', 'score']:.3f} of 5.2 points" in printed
    assert "low-speed gate passed" in printed  # CCRs-20 is avoided


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_full_ncap_grid(controller):
    rows = [run_ncap_test(t, controller) for t in ncap_grid()]
    df = pd.DataFrame(rows)
    assert (df["error"] == "").all()
    assert len(df) == 30
    # Euro NCAP requires full avoidance up to 20 km/h; the AEB of the paper avoids every CCR test
    assert not df.loc[df["ego_speed_kmh"] <= 20, "collision"].any()
    assert df["collision"].sum() == 0


def test_traffic_run_with_driver_and_hard_braking():
    sc = load_scenario("traffic", ["duration_s=8", "traffic.warmup_s=30", "ego_start_m=500", "seed=2"])
    r = run_scenario(sc)
    o = r.outcome
    assert OUTCOME_KEYS <= set(o)
    tr = r.trace
    assert tr["leader_id"].astype(bool).any()  # there is traffic ahead
    assert np.all(tr["ego_speed_mps"] >= 0)
    # with nothing close ahead the driver holds about the set speed (130 km/h) or follows slower traffic
    assert tr["desired_speed_mps"].max() <= 130 / 3.6 + 1e-9
    assert o["hard_braking_events"] >= 0


def test_recorded_lead_trace_from_csv(tmp_path):
    """A lead replaying a recorded speed trace: the ego brakes behind it and stays clear."""
    (tmp_path / "lead.csv").write_text("time_s,speed_mps\n0,20\n2,20\n4,5\n6,5\n8,15\n")
    f = tmp_path / "csv.toml"
    f.write_text('name = "csv"\nduration_s = 10.0\nego_speed_kmh = 72.0\n[lead]\ngap_m = 30.0\ncsv = "lead.csv"\n')
    r = run_scenario(load_scenario(f))
    tr = r.trace.iloc[::10]
    lead_v = tr["lead_speed_mps"].to_numpy()
    t = tr["time_s"].to_numpy()
    np.testing.assert_allclose(lead_v[t <= 2.0], 20.0, atol=1e-9)
    np.testing.assert_allclose(lead_v[(t >= 4.02) & (t <= 6.0)], 5.0, atol=1e-9)
    assert not r.outcome["collision"] and r.outcome["n_activations"] >= 1


@pytest.mark.parametrize(
    "name, overrides, reason",
    [
        ("ccrs", ["ego_speed_kmh=50"], "at_rest"),
        ("ccrm", ["ego_speed_kmh=50"], "slower_than_target"),
        ("ccrs", ["ego_speed_kmh=50", "ego_start_m=2900", "duration_s=20"], "end_of_road"),
    ],
)
def test_end_reason(name, overrides, reason):
    sc = load_scenario(name, overrides)
    if reason == "end_of_road":  # no target: nothing ahead on the last 100 m of the road
        from dataclasses import replace

        sc = replace(sc, ncap=None)
    assert run_scenario(sc).outcome["end_reason"] == reason


def test_contact_ends_the_run():
    """A lead that stops dead 5 m ahead of a 50 km/h ego cannot be avoided: the run ends at contact."""
    from dataclasses import replace

    from cosim.scenario import ActuatorSpec, LeadSpec, Scenario

    v0 = 50 / 3.6
    # physics: braking at the friction peak from the first instant still hits at sqrt(v0^2 - 2 D g gap)
    best = np.sqrt(v0**2 - 2 * 0.9 * 9.81 * 5.0) * 3.6
    # the paper's instantaneous brake comes within 1 km/h of that bound
    sc = Scenario(
        name="crash",
        ego_speed_kmh=50.0,
        duration_s=5.0,
        lead=LeadSpec(gap_m=5.0, speed_kmh=0.0),
        actuator=ActuatorSpec(**ActuatorSpec.PAPER),
    )
    o = run_scenario(sc).outcome
    assert o["collision"] and o["end_reason"] == "contact"
    assert o["impact_relative_speed_kmh"] == pytest.approx(o["impact_speed_kmh"])
    assert best <= o["impact_speed_kmh"] <= best + 1.0
    # the default hydraulic brake starts braking later: never below the bound, and about as a pure
    # delay of its equivalent delay (0.14 s) would hit, sqrt(v0^2 - 2 D g (gap - v0 t_eq))
    o = run_scenario(replace(sc, actuator=ActuatorSpec())).outcome
    delayed = np.sqrt(v0**2 - 2 * 0.9 * 9.81 * (5.0 - v0 * 0.14)) * 3.6
    assert o["collision"] and best + 1.0 < o["impact_speed_kmh"] <= delayed + 1.0
