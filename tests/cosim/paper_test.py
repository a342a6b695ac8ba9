"""End to end: the paper's scenario (section 3) through SUMO, and the aeb-cosim paper command."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from cosim.cli import main
from cosim.paper import PaperScenario, run_paper

V0 = 100 / 3.6
MU_G = 0.9 * 9.81


@pytest.fixture(scope="module", params=["smc", "lqr"])
def run(request):
    return run_paper(request.param)


def ideal_release_time() -> float:
    """First release if the ego decelerated at exactly mu g from t = 0 (instant slip build-up):
    10 + (mu g - 8) t^2 / 2 = (V0 - mu g t)^2 / (2 mu g) + margin."""
    f = lambda t: 10 + 0.5 * (MU_G - 8.0) * t * t - (V0 - MU_G * t) ** 2 / (2 * MU_G) - 1.0  # noqa: E731
    return brentq(f, 0.5, 3.0)


def test_no_collision_and_ends_at_rest_behind_the_lead(run):
    s = run.summary
    assert not s["collision"]
    assert s["min_gap_m"] > 0
    tr = run.trace
    assert tr["ego_speed_mps"].iloc[-1] == 0.0
    assert tr["lead_speed_mps"].iloc[-1] == 0.0
    # the paper: "bring the vehicle to a complete halt respecting the safety distance margin of 1 m";
    # ours ends a few cm short of it because the stopping brake below 4 m/s asks 0.95 mu g
    assert 0.85 < s["final_gap_m"] <= 1.05


def test_release_time_matches_the_kinematics(run):
    # the ego brakes at the friction peak from t = 0, so the first release is the ideal one
    # delayed only by the slip build-up (a few ms)
    t_ideal = ideal_release_time()
    assert t_ideal == pytest.approx(1.6332, abs=1e-4)  # the formula of docs/paper-scenario.md
    assert t_ideal <= run.summary["t_release_s"] <= t_ideal + 0.02
    assert run.summary["t_release_s"] < run.summary["t_reengage_s"] < 3.0


def test_stopping_distance_respects_the_physical_limit(run):
    # from 100 km/h nothing stops shorter than v^2/(2 D g) = 43.70 m; this run also pauses braking
    assert run.summary["stopping_distance_m"] >= V0**2 / (2 * MU_G)


def test_slip_tracking_in_the_first_emergency_phase(run):
    for axle in ("front", "rear"):
        assert 0 <= run.summary[f"slip_error_pct_{axle}"] < 2.0


def test_speed_stays_physical(run):
    tr = run.trace
    v = tr["ego_speed_mps"].to_numpy()
    # NaN by definition: no slip target outside EMERGENCY, no follower on the paper's road
    numeric = tr.select_dtypes("number").drop(
        columns=["slip_ref_front", "slip_ref_rear", "follower_gap_m", "follower_speed_mps"]
    )
    assert (
        tr["follower_id"].eq("").all() and tr["follower_gap_m"].isna().all() and tr["follower_speed_mps"].isna().all()
    )
    assert np.all(np.isfinite(numeric.to_numpy(dtype=float)))
    assert tr["slip_ref_front"].notna().sum() > 1000  # a target exists in emergency phases
    assert np.all(v >= 0)
    assert np.all(np.diff(tr["ego_position_m"].to_numpy()) >= 0)  # never rolls backwards
    assert np.all(tr["brake_torque_front_Nm"] >= 0) and np.all(tr["brake_torque_rear_Nm"] >= 0)
    loads = tr["normal_load_front_N"] + tr["normal_load_rear_N"]
    assert np.allclose(loads, 1420 * 9.81)


def test_final_gap_is_step_size_independent():
    """Dividing the ego step by 10 moves the final gap by less than 1 % (SMC; LQR in the slow suite)."""
    coarse = run_paper("smc").summary
    fine = run_paper("smc", PaperScenario(ego_step_s=1e-4)).summary
    assert fine["final_gap_m"] == pytest.approx(coarse["final_gap_m"], rel=0.01)
    assert fine["stopping_distance_m"] == pytest.approx(coarse["stopping_distance_m"], rel=0.01)


@pytest.mark.slow
def test_final_gap_is_step_size_independent_lqr_and_sumo_step():
    coarse = run_paper("lqr").summary
    fine = run_paper("lqr", PaperScenario(ego_step_s=1e-4, sumo_step_s=1e-3)).summary
    assert fine["final_gap_m"] == pytest.approx(coarse["final_gap_m"], rel=0.01)


def test_sumo_step_does_not_change_the_answer():
    a = run_paper("smc", PaperScenario(sumo_step_s=0.01)).summary
    b = run_paper("smc", PaperScenario(sumo_step_s=0.002)).summary
    assert b["final_gap_m"] == pytest.approx(a["final_gap_m"], rel=0.005)
    assert b["t_release_s"] == pytest.approx(a["t_release_s"], abs=0.002)


def test_paper_command_writes_summary_traces_and_figures(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["paper", "--controller", "both", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [s["controller"] for s in summary] == ["smc", "lqr"]
    keys = {
        "controller",
        "collision",
        "min_gap_m",
        "final_gap_m",
        "t_release_s",
        "t_reengage_s",
        "t_stop_s",
        "stopping_distance_m",
        "slip_error_pct_front",
        "slip_error_pct_rear",
        "wall_time_s",
    }
    for s in summary:
        assert set(s) == keys
        assert s["wall_time_s"] > 0
    for c in ("smc", "lqr"):
        tr = pd.read_parquet(out / f"trace_{c}.parquet")
        for col in (
            "time_s",
            "gap_m",
            "threshold_m",
            "ego_speed_mps",
            "lead_speed_mps",
            "desired_speed_mps",
            "desired_accel_mps2",
            "mode",
            "slip_front",
            "slip_rear",
            "slip_ref_front",
            "slip_ref_rear",
            "brake_torque_front_Nm",
            "brake_torque_rear_Nm",
            "normal_load_front_N",
            "normal_load_rear_N",
        ):
            assert col in tr.columns
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert [f[:5] for f in figs] == [f"fig{n:02d}" for n in range(3, 13)]
    printed = capsys.readouterr().out
    assert "t_release_s" in printed and "paper" in printed


@pytest.mark.parametrize(
    "args, message",
    [
        (["paper", "--ego-step", "0"], "step must be in"),
        (["paper", "--ego-step", "abc"], "expected a step"),
        (["paper", "--controller", "pid"], "invalid choice"),
    ],
)
def test_paper_command_rejects_bad_input(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_paper_command_rejects_incompatible_steps(tmp_path, capsys):
    assert main(["paper", "--ego-step", "0.0015", "--sumo-step", "0.01", "--out", str(tmp_path)]) == 2
    assert "whole multiple" in capsys.readouterr().err
    # outside the integrator's accuracy range (aeb.params.EGO_STEP_MIN_S/MAX_S): named with the range
    assert main(["paper", "--ego-step", "0.003", "--sumo-step", "0.03", "--out", str(tmp_path)]) == 2
    assert "ego_step_s = 0.003 is out of range: allowed 1e-05 <= ego_step_s <= 0.002" in capsys.readouterr().err


def test_scenario_validation_names_the_field():
    with pytest.raises(ValueError, match="gap_m"):
        PaperScenario(gap_m=-1)
    with pytest.raises(ValueError, match="mu"):
        PaperScenario(mu=math.nan)


def test_no_arguments_print_the_help_and_write_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "usage: aeb-cosim" in out and "aeb-cosim paper" in out
    assert list(tmp_path.iterdir()) == []
    assert main(["--controller", "lqr"]) == 2  # options without a command: the command is named
    assert "aeb-cosim paper --controller lqr" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_paper_runs_both_controllers_into_the_default_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["paper"]) == 0
    summary = json.loads((tmp_path / "results" / "paper" / "summary.json").read_text())
    assert [s["controller"] for s in summary] == ["smc", "lqr"]
    assert len(list((tmp_path / "results" / "paper" / "figures").glob("*.png"))) == 10
