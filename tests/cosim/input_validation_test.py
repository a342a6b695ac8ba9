"""Whatever the scenario loader accepts must run; whatever cannot run is a named error at load time.

One test per class of input that used to pass loading and then die mid-run, plus the inputs that used to be ignored without a word. The runs are real
(libsumo, the committed networks).
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from cosim.network import NETWORKS
from cosim.run import run_scenario
from cosim.scenario import (
    LONG_RUN_S,
    MAX_TRACE_ACCEL_MPS2,
    SPEED_LIMIT_KMH,
    SPEED_LIMIT_MPS,
    Scenario,
    ScenarioError,
    load_scenario,
)


# -- speeds and the roads' limits ----------------------------------------------------------
def test_schema_and_networks_agree_on_speed_limits():
    assert SPEED_LIMIT_MPS == {name: road[5] for name, road in NETWORKS.items()}
    assert SPEED_LIMIT_KMH["straight"] >= 250.0  # the schema's ceiling fits the test track
    assert SPEED_LIMIT_KMH["multilane"] >= 130.0  # the motorway's 130 km/h fits its lanes


@pytest.mark.parametrize("road, kmh", [("straight", 180.0), ("straight", 250.0), ("multilane", 130.0)])
def test_a_speed_at_the_road_limit_runs_in_sumo(road, kmh):
    """SUMO used to refuse the departure ("Departure speed ... too high") above its lane speed."""
    sc = Scenario(name="fast", road=road, duration_s=0.5, ego_speed_kmh=kmh, ego_start_m=100.0)
    r = run_scenario(sc)
    assert r.outcome["end_reason"] == "duration" and r.outcome["sim_time_s"] == pytest.approx(0.5)
    assert r.trace["ego_speed_mps"].iloc[0] == pytest.approx(kmh / 3.6)


@pytest.mark.parametrize(
    "overrides, field",
    [
        (
            ["ego_speed_kmh=145", "road=multilane"],
            "ego_speed_kmh = 145 km/h is above the speed limit of road 'multilane'",
        ),
        (["ego_set_speed_kmh=172"], "ego_set_speed_kmh = 172 km/h is above the speed limit of road 'multilane'"),
    ],
)
def test_speeds_above_the_limit_are_named(overrides, field):
    with pytest.raises(ScenarioError, match=field + ".*allowed <= 130 km/h"):
        load_scenario("traffic", overrides)


def test_lead_speeds_above_the_limit_are_named(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(
        'name = "s"\nroad = "multilane"\nego_speed_kmh = 100\n[lead]\nspeed_kmh = 100\n'
        "segments = [{ change_to_kmh = 150, accel_mps2 = 2 }]\n"
    )
    with pytest.raises(ScenarioError, match=r"lead.segments\[0\].change_to_kmh = 150 km/h is above"):
        load_scenario(f)
    (tmp_path / "fast.csv").write_text("time_s,speed_mps\n0,30\n10,40\n")
    f.write_text('name = "s"\nroad = "multilane"\nego_speed_kmh = 100\n[lead]\ncsv = "fast.csv"\n')
    with pytest.raises(ScenarioError, match=r"lead.csv \(highest speed of the trace\) = 144 km/h is above"):
        load_scenario(f)


# -- Euro NCAP tables ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "preset, overrides, message",
    [
        ("ccrs", ["ego_speed_kmh=0"], "CCRs test: ego_speed_kmh must be a finite number > 0"),
        ("ccrb", ["ego_speed_kmh=0"], "CCRb test: ego_speed_kmh must be a finite number > 0"),
        (
            "ccrm",
            ["ego_speed_kmh=20"],
            r"CCRm test: ncap.target_speed_kmh must be a finite number in \(0, ego_speed_kmh",
        ),
        ("ccrm", ["ncap.target_speed_kmh=60"], "CCRm test: ncap.target_speed_kmh"),
        ("ccrs", ["ncap.target_speed_kmh=10"], "CCRs test: ncap.target_speed_kmh must be 0"),
        ("ccrs", ["ncap.headway_m=20"], "ncap.headway_m = 20.0 is only for CCRb"),
        ("ccrm", ["ncap.target_decel_mps2=4"], "ncap.target_decel_mps2 = 4.0 is only for CCRb"),
        ("ccrs", ["ego_start_m=2945"], "beyond the end of road"),
    ],
)
def test_ncap_tables_that_cannot_run_fail_at_load(preset, overrides, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(preset, overrides)


def test_ncap_defaults_are_the_protocol_and_the_test_plays_out():
    sc = load_scenario("ccrb", ["ncap.headway_m=40"])
    test = sc.ncap_test()
    assert (test.target_speed_kmh, test.target_decel_mps2, test.headway_m) == (50.0, 6.0, 40.0)
    assert load_scenario("ccrm").ncap_test().target_speed_kmh == 20.0
    r = run_scenario(load_scenario("ccrs", ["ego_speed_kmh=30"]))
    assert r.outcome["end_reason"] == "at_rest" and not r.outcome["collision"]
    assert r.outcome["sim_time_s"] > 3.0  # it approached from TTC = 4 s and stopped, not a 10 ms artefact


# -- lead CSV traces ----------------------------------------------------------------------
CSV_PROBLEMS = {
    "empty": ("", "empty file"),
    "header only": ("time_s,speed_mps\n", "no data rows"),
    "NaN": ("time_s,speed_mps\n0,10\n1,nan\n", r"row 2 \(line 3\), column 'speed_mps' must be a finite number"),
    "inf": ("time_s,speed_mps\n0,10\n1,inf\n", "must be a finite number"),
    "negative speed": ("time_s,speed_mps\n0,10\n1,-1\n", r"must be a finite number >= 0 \(m/s\), got -1.0"),
    "duplicate time": ("time_s,speed_mps\n0,10\n1,9\n1,8\n", "times strictly increasing"),
    "decreasing time": ("time_s,speed_mps\n0,10\n2,9\n1,8\n", "times strictly increasing"),
    "not from 0": ("time_s,speed_mps\n1,10\n2,9\n", "the trace starts at scenario time 0"),
    "wrong columns": ("t,v\n0,10\n", "missing column 'time_s'"),
    "not a number": ("time_s,speed_mps\n0,ten\n", "'ten' is not a number"),
    "impossible deceleration": (
        "time_s,speed_mps\n0,26\n0.01,10\n",
        f"acceleration of -1600 m/s\\^2; allowed \\|a\\| <= {MAX_TRACE_ACCEL_MPS2:g}",
    ),
}


@pytest.mark.parametrize("problem", sorted(CSV_PROBLEMS))
def test_every_lead_csv_problem_is_a_load_error(tmp_path, problem):
    content, message = CSV_PROBLEMS[problem]
    (tmp_path / "lead.csv").write_text(content)
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\nego_speed_kmh = 50\n[lead]\ncsv = "lead.csv"\n')
    with pytest.raises(ScenarioError, match="s.toml: lead.csv = .*lead.csv'?: " + ".*" + message):
        load_scenario(f)


def test_lead_csv_not_utf8_and_folder(tmp_path):
    (tmp_path / "lead.csv").write_bytes(b"\xff\xfe\x00t")
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\n[lead]\ncsv = "lead.csv"\n')
    with pytest.raises(ScenarioError, match="not a UTF-8 text file"):
        load_scenario(f)
    (tmp_path / "dir.csv").mkdir()
    f.write_text('name = "s"\n[lead]\ncsv = "dir.csv"\n')
    with pytest.raises(ScenarioError, match=r"no such file \(it is a folder\)"):
        load_scenario(f)


def test_a_good_lead_csv_runs(tmp_path):
    (tmp_path / "lead.csv").write_text("time_s,speed_mps\n0,15\n1,15\n3,0\n")
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\nego_speed_kmh = 54\nduration_s = 8\n[lead]\ngap_m = 30\ncsv = "lead.csv"\n')
    r = run_scenario(load_scenario(f))
    assert r.outcome["end_reason"] == "at_rest" and not r.outcome["collision"]
    assert r.trace["lead_speed_mps"].iloc[0] == pytest.approx(15.0)


@pytest.mark.parametrize("key", ["speed_kmh = 50", "start_delay_s = 1"])
def test_lead_fields_a_csv_would_override_are_errors(tmp_path, key):
    (tmp_path / "lead.csv").write_text("time_s,speed_mps\n0,15\n")
    f = tmp_path / "s.toml"
    f.write_text(f'name = "s"\n[lead]\ncsv = "lead.csv"\n{key}\n')
    with pytest.raises(ScenarioError, match=f"lead.{key.split()[0]} = .* cannot be used with lead.csv"):
        load_scenario(f)


# -- scenario files -----------------------------------------------------------------------
def test_scenario_files_that_are_not_files(tmp_path):
    (tmp_path / "d.toml").mkdir()
    with pytest.raises(ScenarioError, match="is a folder, not a TOML file"):
        load_scenario(tmp_path / "d.toml")
    (tmp_path / "u.toml").write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScenarioError, match="u.toml: not a UTF-8 text file"):
        load_scenario(tmp_path / "u.toml")
    (tmp_path / "e.toml").write_text("")
    with pytest.raises(ScenarioError, match="e.toml: name is required"):
        load_scenario(tmp_path / "e.toml")
    (tmp_path / "n.toml").write_text('name = "../../etc"\n')
    with pytest.raises(ScenarioError, match="name = '../../etc': expected 1-100 letters"):
        load_scenario(tmp_path / "n.toml")


def test_a_preset_is_found_by_its_file_name_too():
    assert load_scenario("paper.toml") == load_scenario("paper")
    with pytest.raises(ScenarioError, match="no scenario file 'nowhere/paper.toml'"):
        load_scenario("nowhere/paper.toml")


# -- steps --------------------------------------------------------------------------------
def test_step_combinations_fail_at_construction():
    from cosim.paper import PaperScenario

    with pytest.raises(ValueError, match="sumo_step_s = 0.0015: SUMO counts time in whole milliseconds"):
        PaperScenario(sumo_step_s=0.0015, ego_step_s=0.0005)
    with pytest.raises(ValueError, match="ego_step_s = 0.1 is out of range"):
        PaperScenario(ego_step_s=0.1, sumo_step_s=0.1)
    with pytest.raises(ScenarioError, match="ego_step_s = 1e-07 is out of range"):
        load_scenario("paper", ["ego_step_s=1e-7"])


def test_a_log_that_cannot_fit_is_refused_before_the_run():
    from cosim.run import check_log_fits, log_bytes_estimate

    sc = load_scenario("traffic", ["duration_s=3600", 'trace_resolution="ego_step"'])
    need = log_bytes_estimate(sc)
    # 3.6 million rows of ~35 columns, three copies: about 3 GB
    assert 2e9 < need < 5e9
    with pytest.raises(ScenarioError, match="needs a log of about .* GB, more than half of the 4.0 GB available"):
        check_log_fits(sc, available_bytes=4e9)
    check_log_fits(sc, available_bytes=8e9)  # fits: no error
    # the default for a long run is one row per SUMO step: ten times smaller
    auto = load_scenario("traffic", ["duration_s=3600"])
    assert auto.effective_trace_resolution() == "sumo_step" and log_bytes_estimate(auto) == pytest.approx(need / 10)
    assert load_scenario("paper").effective_trace_resolution() == "ego_step" and LONG_RUN_S >= 15.0


def test_cli_reports_bad_input_in_one_line_without_traceback(tmp_path):
    (tmp_path / "lead.csv").write_text("time_s,speed_mps\n0,10\n1,nan\n")
    (tmp_path / "s.toml").write_text('name = "s"\n[lead]\ncsv = "lead.csv"\n')
    out = tmp_path / "out"
    for argv in (
        ["run", str(tmp_path / "s.toml")],
        ["run", "ccrs", "--set", "ego_speed_kmh=0"],
        ["paper", "--sumo-step", "0.0015", "--ego-step", "0.0005"],
    ):
        p = subprocess.run(
            [sys.executable, "-m", "cosim.cli", *argv, "--out", str(out)], capture_output=True, text=True, timeout=120
        )
        assert p.returncode == 2, (argv, p.stderr)
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert not out.exists() or not any(out.iterdir())  # nothing that looks like a result


def test_nan_is_never_a_valid_number():
    with pytest.raises(ScenarioError, match="ego_speed_kmh"):
        Scenario(ego_speed_kmh=math.nan)


def test_krauss_only_fields_are_errors_with_other_models():
    with pytest.raises(ScenarioError, match='traffic.sigma_step_s = 2.0 is only for car_following = "Krauss"'):
        load_scenario("traffic", ["traffic.sigma_step_s=2.0"])
    sc = load_scenario("traffic", ['traffic.car_following="Krauss"', "traffic.sigma_step_s=2.0"])
    assert sc.traffic.sigma_step_s == 2.0


def test_cli_refuses_a_log_that_cannot_fit_before_writing(tmp_path):
    out = tmp_path / "out"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            "traffic",
            "--set",
            "duration_s=3600",
            "--set",
            "ego_step_s=1e-5",
            "--set",
            'trace_resolution="ego_step"',
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "needs a log of about" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not out.exists()
