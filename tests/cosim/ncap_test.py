"""Tests of cosim.ncap: the Euro NCAP car-to-car rear grid, TTC, target profiles, scores."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from cosim.manoeuvre import PiecewiseProfile, SpeedProfile
from cosim.ncap import (
    FAMILIES,
    NcapTest,
    impact_score,
    ncap_grid,
    ncap_subset,
    ncap_table,
)

GRID = ncap_grid()
CCRS = [t for t in GRID if t.family == "CCRs"]
CCRM = [t for t in GRID if t.family == "CCRm"]
CCRB = [t for t in GRID if t.family == "CCRb"]


# ----------------------------------------------------------------- grid


def test_grid_has_15_ccrs_11_ccrm_4_ccrb() -> None:
    assert (len(CCRS), len(CCRM), len(CCRB)) == (15, 11, 4)
    assert len(GRID) == 30
    assert GRID == CCRS + CCRM + CCRB  # family order


def test_ccrs_speeds() -> None:
    assert [t.ego_speed_kmh for t in CCRS] == [10, 15, 20, 25, 30, 35, 40, 45, 50, 55, 60, 65, 70, 75, 80]
    assert all(t.target_speed_kmh == 0.0 and t.target_decel_mps2 == 0.0 for t in CCRS)


def test_ccrm_speeds() -> None:
    assert [t.ego_speed_kmh for t in CCRM] == [30, 35, 40, 45, 50, 55, 60, 65, 70, 75, 80]
    assert all(t.target_speed_kmh == 20.0 and t.target_decel_mps2 == 0.0 for t in CCRM)


def test_ccrb_combinations() -> None:
    assert {(t.target_decel_mps2, t.headway_m) for t in CCRB} == {(2.0, 12.0), (2.0, 40.0), (6.0, 12.0), (6.0, 40.0)}
    assert all(t.ego_speed_kmh == 50.0 and t.target_speed_kmh == 50.0 for t in CCRB)


def test_test_ids_are_unique_and_well_formed() -> None:
    ids = [t.test_id for t in GRID]
    assert len(set(ids)) == len(ids)
    assert ids[0] == "CCRs-10" and ids[14] == "CCRs-80" and ids[15] == "CCRm-30"
    assert [t.test_id for t in CCRB] == ["CCRb-2-12", "CCRb-2-40", "CCRb-6-12", "CCRb-6-40"]
    assert NcapTest("CCRs", 12.5).test_id == "CCRs-12.5"


def test_subset_is_part_of_the_grid() -> None:
    sub = ncap_subset()
    assert [t.test_id for t in sub] == ["CCRs-20", "CCRs-50", "CCRm-50", "CCRb-6-12"]
    assert all(t in GRID for t in sub)
    assert {t.family for t in sub} == set(FAMILIES)


# ------------------------------------------------------------------ gap and TTC


@pytest.mark.parametrize("test", CCRS + CCRM, ids=lambda t: t.test_id)
def test_ttc_at_start_is_exactly_4_s(test: NcapTest) -> None:
    closing_mps = test.ego_speed_kmh / 3.6 - test.target_speed_kmh / 3.6
    assert test.initial_gap_m / closing_mps == 4.0
    assert test.initial_ttc_s == 4.0
    assert test.initial_gap_m == pytest.approx(4.0 * (test.ego_speed_kmh - test.target_speed_kmh) / 3.6, rel=1e-15)


@pytest.mark.parametrize("test", CCRS + CCRM, ids=lambda t: t.test_id)
def test_constant_speeds_close_the_gap_after_4_s(test: NcapTest) -> None:
    # Ego front at 0, target rear at the initial gap; both at their constant speeds.
    target = test.target_profile()
    t = 4.0
    ego_front_m = test.ego_speed_mps * t
    target_rear_m = test.initial_gap_m + target.distance(t)
    assert target_rear_m - ego_front_m == pytest.approx(0.0, abs=1e-12)
    assert target_rear_m - test.ego_speed_mps * 3.9 > 0.0


@pytest.mark.parametrize("test", CCRB, ids=lambda t: t.test_id)
def test_ccrb_gap_is_the_headway(test: NcapTest) -> None:
    assert test.initial_gap_m == test.headway_m
    assert test.initial_ttc_s == math.inf


def test_known_gaps() -> None:
    assert NcapTest.ccrs(50.0).initial_gap_m == pytest.approx(55.5556, abs=1e-4)
    assert NcapTest.ccrm(80.0).initial_gap_m == pytest.approx(66.6667, abs=1e-4)
    assert NcapTest.ccrs(10.0).initial_gap_m == pytest.approx(11.1111, abs=1e-4)


# -------------------------------------------------------------- target profiles


def test_ccrs_target_stands() -> None:
    p = NcapTest.ccrs(50.0).target_profile()
    assert isinstance(p, SpeedProfile)
    assert all(p.speed(t) == 0.0 and p.accel(t) == 0.0 for t in np.linspace(0, 10, 11))


def test_ccrm_target_drives_20_kmh() -> None:
    p = NcapTest.ccrm(60.0).target_profile()
    assert all(p.speed(t) == pytest.approx(20 / 3.6, rel=1e-15) for t in np.linspace(0, 10, 11))
    assert p.accel(5.0) == 0.0


@pytest.mark.parametrize("test", CCRB, ids=lambda t: t.test_id)
def test_ccrb_target_brakes_after_1_s_reaching_the_decel_within_1_s(test: NcapTest) -> None:
    p = test.target_profile()
    assert isinstance(p, PiecewiseProfile)
    a, v0 = test.target_decel_mps2, 50 / 3.6
    for t in (0.0, 0.5, 1.0):
        assert p.speed(t) == pytest.approx(v0, rel=1e-15)
    assert p.accel(0.99) == 0.0
    assert p.accel(1.5) == pytest.approx(-a / 2, rel=1e-12)
    assert p.accel(2.0) == pytest.approx(-a, rel=1e-12)  # reached within 1 s of the onset
    assert max(p.accel(t) for t in np.linspace(2.0, p.t_end_s - 1e-6, 200)) == pytest.approx(-a, rel=1e-12)
    t_stop = 1.0 + 0.5 + v0 / a
    assert p.t_end_s == pytest.approx(t_stop, rel=1e-12)
    assert p.speed(t_stop) == 0.0 and p.speed(t_stop + 10.0) == 0.0
    # 1 s at v0, the 1 s ramp (v0 - a/6), then (v0 - a/2)^2 / (2a).
    assert p.distance(t_stop + 1.0) == pytest.approx(v0 + (v0 - a / 6) + (v0 - a / 2) ** 2 / (2 * a), rel=1e-12)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"family": "CCRx"}, "family"),
        ({"family": "ccrs"}, "family"),
        ({"ego_speed_kmh": 0.0}, "ego_speed_kmh"),
        ({"ego_speed_kmh": float("nan")}, "ego_speed_kmh"),
        ({"target_speed_kmh": 5.0}, "target_speed_kmh"),
        ({"target_decel_mps2": 2.0}, "target_decel_mps2"),
        ({"headway_m": 12.0}, "headway_m"),
        ({"family": "CCRm", "target_speed_kmh": 50.0}, "target_speed_kmh"),
        ({"family": "CCRm", "target_speed_kmh": 0.0}, "target_speed_kmh"),
        ({"family": "CCRb", "target_speed_kmh": 50.0, "target_decel_mps2": 6.0}, "headway_m"),
        ({"family": "CCRb", "target_speed_kmh": 50.0, "headway_m": 12.0}, "target_decel_mps2"),
        (
            {"family": "CCRb", "target_speed_kmh": 50.0, "target_decel_mps2": -6.0, "headway_m": 12.0},
            "target_decel_mps2",
        ),
        ({"family": "CCRb", "target_speed_kmh": 50.0, "target_decel_mps2": 6.0, "headway_m": 0.0}, "headway_m"),
    ],
)
def test_bad_test_definition_names_the_field(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"family": "CCRs", "ego_speed_kmh": 50.0, **kwargs}
    with pytest.raises(ValueError, match=rf"^{field} must be .*, got "):
        NcapTest(**args)  # type: ignore[arg-type]


# ------------------------------------------------------------------- scores


@pytest.mark.parametrize(
    ("impact_kmh", "score"),
    [
        (None, 1.0),
        (float("nan"), 1.0),
        (0.0, 1.0),
        (4.999, 1.0),
        (5.0, 0.75),
        (14.999, 0.75),
        (15.0, 0.5),
        (29.999, 0.5),
        (30.0, 0.25),
        (39.999, 0.25),
        (40.0, 0.0),
        (80.0, 0.0),
    ],
)
@pytest.mark.parametrize("family", FAMILIES)
def test_impact_score_band_edges(family: str, impact_kmh: float | None, score: float) -> None:
    assert impact_score(family, impact_kmh) == score


@pytest.mark.parametrize(
    ("family", "impact_kmh", "field"),
    [("CCRs", -1.0, "impact_speed_kmh"), ("CCRs", math.inf, "impact_speed_kmh"), ("AEB", 3.0, "family")],
)
def test_impact_score_rejects_bad_input(family: str, impact_kmh: float, field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field} must be"):
        impact_score(family, impact_kmh)


def test_ncap_table_totals_per_family() -> None:
    rows = [
        {"test_id": t.test_id, "family": t.family, "score": impact_score(t.family, v)}
        for t, v in zip(ncap_subset(), [None, 12.0, 31.0, 50.0])
    ]
    rows.append({"test_id": "CCRs-25", "family": "CCRs", "score": 0.5})
    for results in (rows, pd.DataFrame(rows)):
        tab = ncap_table(results)
        assert list(tab.index) == ["CCRs", "CCRm", "CCRb"]
        assert tab["n_tests"].tolist() == [3, 1, 1]
        assert tab["score"].tolist() == [2.25, 0.25, 0.0]
        assert tab["max_score"].tolist() == [3.0, 1.0, 1.0]
        assert tab["fraction"].tolist() == pytest.approx([0.75, 0.25, 0.0])


def test_ncap_table_full_grid_all_avoided() -> None:
    tab = ncap_table([{"family": t.family, "score": impact_score(t.family, None)} for t in GRID])
    assert tab["score"].to_dict() == {"CCRs": 15.0, "CCRm": 11.0, "CCRb": 4.0}
    assert (tab["fraction"] == 1.0).all()


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ([{"family": "CCRs"}], "missing \\['score'\\]"),
        ([{"family": "CCRq", "score": 1.0}], "family must be one of"),
        ([{"family": "CCRs", "score": 1.5}], "score must be a number in \\[0, 1\\]"),
        ([{"family": "CCRs", "score": "good"}], "score must be a number"),
    ],
)
def test_ncap_table_rejects_bad_rows(rows: list[dict[str, object]], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ncap_table(rows)


def test_ncap_table_of_nothing_is_empty() -> None:
    tab = ncap_table([])
    assert tab.empty
    assert list(tab.columns) == ["n_tests", "score", "max_score", "fraction"]


def test_simplified_score_and_euro_ncap_2026_score_differ_where_the_protocol_does() -> None:
    """The simplified bands give a 3 km/h touch at 20 km/h full marks; Euro NCAP 2026 colours it
    red and, since it is a CCRs test <= 20 km/h, zeroes the whole frontal score (the gate)."""
    from analysis.ncap_score import ncap_score

    rows = [
        {
            "family": t.family,
            "test_id": t.test_id,
            "ego_speed_kmh": t.ego_speed_kmh,
            "collision": t.test_id == "CCRs-20",
            "impact_relative_speed_kmh": 3.0 if t.test_id == "CCRs-20" else math.nan,
            "error": "",
        }
        for t in GRID
    ]
    df = pd.DataFrame(rows)
    df["score"] = [impact_score(f, v) for f, v in zip(df["family"], df["impact_relative_speed_kmh"])]
    assert ncap_table(df)["fraction"].tolist() == [1.0, 1.0, 1.0]
    real = ncap_score(df)
    assert real.attrs["gate_passed"] is False
    assert real.loc["total", "score_ungated"] == pytest.approx(7 / 8 * 1.2 + 2.4 + 1.6)
    assert real.loc["total", "score"] == 0.0
