"""Scenario files: every preset loads, overrides apply, bad input fails with clear messages."""

from __future__ import annotations

import pytest

from cosim.presets import preset_names
from cosim.scenario import (
    LeadSegment,
    LeadSpec,
    Scenario,
    ScenarioError,
    TrafficSpec,
    apply_overrides,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

PRESETS = preset_names()


def test_presets_shipped():
    assert {"paper", "ccrs", "ccrm", "ccrb", "traffic"} <= set(PRESETS)


@pytest.mark.parametrize("name", PRESETS)
def test_preset_loads_and_round_trips(name):
    sc = load_scenario(name)
    assert sc.name == name
    assert scenario_from_dict(scenario_to_dict(sc)) == sc


def test_paper_preset_is_the_paper():
    sc = load_scenario("paper")
    assert sc.ego_speed_kmh == 100 and sc.lead.gap_m == 10 and sc.lead.speed_kmh == 100
    assert sc.lead.segments == (LeadSegment(change_to_kmh=0.0, accel_mps2=8.0),)
    assert sc.road_friction == "dry" and sc.margin_m == 1.0


def test_overrides_by_name_and_by_path(tmp_path):
    assert load_scenario("ccrs", ["ego_speed_kmh=60"]).ego_speed_kmh == 60.0
    sc = load_scenario(
        "traffic",
        ["traffic.warmup_s=10", "traffic.hard_braking.rate_per_veh_h=0", "controller=lqr", "road_friction=wet"],
    )
    assert sc.traffic.warmup_s == 10 and sc.traffic.hard_braking.rate_per_veh_h == 0
    assert sc.controller == "lqr" and sc.road_friction == "wet"
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\nego_speed_kmh = 30\n[lead]\ngap_m = 20\nspeed_kmh = 0\n')
    assert load_scenario(f).lead.gap_m == 20


def test_python_structure_is_validated_like_a_file():
    with pytest.raises(ScenarioError, match="ego_speed_kmh"):
        Scenario(ego_speed_kmh=-1)
    with pytest.raises(ScenarioError, match="traffic.flow_veh_per_h_per_lane"):
        TrafficSpec(flow_veh_per_h_per_lane=1e6)
    with pytest.raises(ScenarioError, match="lead.gap_m"):
        LeadSpec(gap_m=0)


@pytest.mark.parametrize(
    "text, message",
    [
        ('name = "x"\nbogus = 1\n', "unknown key\\(s\\) bogus; allowed: "),
        (
            'name = "x"\nego_speed_kmh = -5\n',
            "ego_speed_kmh = -5 is out of range: expected a number >= 0.0 and <= 250.0",
        ),
        ('name = "x"\nego_speed_kmh = "fast"\n', "ego_speed_kmh = 'fast': expected a number"),
        ('name = "x"\ncontroller = "pid"\n', "controller = 'pid': allowed 'smc', 'lqr'"),
        ('name = "x"\nroad_friction = "mud"\n', "road_friction = 'mud': allowed 'dry', 'wet', 'snow', 'ice'"),
        ('name = "x"\nseed = 1.5\n', "seed = 1.5: expected an integer"),
        ('name = "x"\nego_lane = 2\n', "ego_lane = 2: road 'straight' has lanes 0..0"),
        ('name = "x"\n[traffic]\n', 'needs road = "multilane"'),
        ('name = "x"\n[lead]\nspeed_kmh = 50\nsegments = [{ hold_s = 1, change_to_kmh = 0 }]\n', "either hold_s"),
        ('name = "x"\n[lead]\nsegments = [{ change_to_kmh = 0 }]\n', "accel_mps2 is required"),
        ('name = "x"\n[lead]\ncolour = "red"\n', "lead: unknown key\\(s\\) colour"),
        ('name = "x"\n[lead]\n[ncap]\n', "either \\[lead\\] or \\[ncap\\]"),
        ('name = "x"\n[ncap]\nfamily = "CCRx"\n', "ncap.family = 'CCRx'"),
        ('name = "x"\nsumo_step_s = 0.0105\n', "whole multiple|whole milliseconds"),
        ('name = "x"\n[sensor]\ndropout_probability = 1.0\n', "sensor.dropout_probability = 1.0 is out of range"),
        ('name = "x"\nroad = "multilane"\n[traffic]\ncar_following = "Wiedemann"\n', "traffic.car_following"),
        (
            'name = "x"\nroad = "multilane"\n[traffic.hard_braking]\ndecel_min_mps2 = 9\ndecel_max_mps2 = 5\n',
            "decel_max_mps2 must be >= decel_min_mps2",
        ),
        ('name = "x"\nego_speed_kmh = \n', "not valid TOML"),
        ('name = "x"\nego_start_m = 3500\n', "road 'straight' is 3000 m long; allowed 0 <= ego_start_m <= 2950"),
        ('name = "x"\nego_start_m = 2900\n[lead]\ngap_m = 200\n', "beyond the end of road"),
    ],
)
def test_bad_files_fail_with_clear_messages(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=message) as exc:
        load_scenario(f)
    assert str(exc.value).startswith("bad.toml")  # the message names the file


def test_unknown_preset_lists_the_presets():
    with pytest.raises(ScenarioError, match="presets: .*ccrs"):
        load_scenario("nonexistent")


@pytest.mark.parametrize(
    "item, message",
    [("ego_speed_kmh", "key=value"), ("nosuch=1", "unknown key"), ("ego_speed_kmh=999", "out of range")],
)
def test_bad_overrides(item, message):
    with pytest.raises(ScenarioError, match=message):
        apply_overrides(load_scenario("ccrs"), [item])


def test_lead_csv_is_relative_to_the_scenario_file_and_must_exist(tmp_path):
    (tmp_path / "trace.csv").write_text("time_s,speed_mps\n0,20\n5,10\n")
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\n[lead]\ncsv = "trace.csv"\n')
    assert load_scenario(f).lead.csv == str((tmp_path / "trace.csv").resolve())
    f.write_text('name = "s"\n[lead]\ncsv = "missing.csv"\n')
    with pytest.raises(ScenarioError, match="lead.csv = '.*missing.csv': no such file"):
        load_scenario(f)


def test_set_lead_csv_replaces_a_presets_scripted_lead(tmp_path, monkeypatch):
    """`--set lead.csv=FILE` on a preset whose lead is scripted (the paper's segments and speed):
    the trace replaces the script; set with the trace, a scripted field is still an error."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lead.csv").write_text("time_s,speed_mps\n0,27.78\n1,27.78\n3,10\n5,10\n")
    sc = load_scenario("paper", ['lead.csv="lead.csv"'])
    assert sc.lead.csv == "lead.csv" and sc.lead.segments == () and sc.lead.speed_kmh is None
    assert load_scenario("paper").lead.segments  # the preset itself is untouched
    with pytest.raises(ScenarioError, match="lead.speed_kmh = 90.0 cannot be used with lead.csv"):
        load_scenario("paper", ['lead.csv="lead.csv"', "lead.speed_kmh=90"])
