"""The scenario-file reference page is what the declarations give, and each parameter is declared
once: a bound of an :mod:`aeb` parameter is the bound its scenario key checks."""

from __future__ import annotations

import dataclasses

import pytest

from aeb.declared import declarations
from aeb.params import SupervisorParams
from cosim.scenario import SECTIONS, Scenario, ScenarioError, load_scenario
from cosim.scenario_reference import reference_markdown
from tests.conftest import REPO_ROOT

PAGE = REPO_ROOT / "docs" / "scenario-reference.md"


def test_the_committed_reference_page_is_up_to_date():
    assert PAGE.read_text(encoding="utf-8") == reference_markdown(), (
        "docs/scenario-reference.md is out of date: python -m cosim.scenario_reference docs/scenario-reference.md"
    )


def test_the_page_lists_every_key_of_every_table():
    page = reference_markdown()
    keys = [f.name for f in dataclasses.fields(Scenario) if f.name not in SECTIONS]
    for cls in SECTIONS.values():
        keys += [f.name for f in dataclasses.fields(cls) if f.name not in ("segments", "hard_braking")]
    missing = [k for k in keys if f"| `{k}` |" not in page]
    assert len(keys) > 60 and missing == []


@pytest.mark.parametrize(
    "key, record, name",
    [
        ("supervisor.min_dwell_s", SupervisorParams, "min_dwell_s"),
        ("supervisor.sample_time_s", SupervisorParams, "sample_time_s"),
        ("supervisor.release_hysteresis_m", SupervisorParams, "release_hysteresis_m"),
    ],
)
def test_a_file_key_and_its_aeb_parameter_share_one_bound(key, record, name):
    hi = declarations(record)[name].hi
    above = hi * 1.5
    with pytest.raises(ValueError, match=f"{record.__name__}.{name}"):
        record(**{name: above})
    with pytest.raises(ScenarioError, match=f"{key} = {above!r} is out of range: expected a number >= 0.0 and <= {hi}"):
        load_scenario("ccrs", [f"{key}={above!r}"])
    ok = load_scenario("paper", [f"{key}={hi!r}"]) if name != "sample_time_s" else None
    assert ok is None or getattr(ok.supervisor, name.split(".")[-1]) == hi


def test_every_key_that_sets_an_aeb_parameter_reaches_the_ego():
    from cosim.run import ego_config

    sc = load_scenario(
        "ccrs",
        ["supervisor.min_dwell_s=0.3", "actuator.reaction_time_s=0.5", "ttc_aeb.reset_speed_kmh=7.2", "margin_m=2.5"],
    )
    cfg = ego_config(sc)
    assert cfg.supervisor.min_dwell_s == 0.3 and cfg.supervisor.reaction_time_s == 0.5
    assert cfg.supervisor.margin_m == 2.5 and cfg.ttc_aeb.reset_speed_mps == pytest.approx(2.0, abs=1e-12)
