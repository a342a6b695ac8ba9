"""The Euro NCAP 2026 car-to-car score: colours at every band edge, points, scenario score, gate."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from analysis.ncap_score import cell_colour, cell_points, ncap_score, ncap_scores, score_cells
from cosim.ncap import ncap_grid


@pytest.mark.parametrize(
    "ego, v, colour",
    [
        (10, 0.0, "green"),
        (10, 0.01, "red"),
        (20, None, "green"),
        (20, 0.5, "red"),
        (30, 0.0, "green"),
        (30, 10.0, "brown"),
        (30, 10.01, "red"),
        (40, 0.0, "green"),
        (40, 0.1, "orange"),
        (40, 10.0, "orange"),
        (40, 10.1, "brown"),
        (40, 20.0, "brown"),
        (40, 20.1, "red"),
        (50, 0.0, "green"),
        (50, 10.0, "yellow"),
        (50, 10.1, "orange"),
        (50, 20.0, "orange"),
        (50, 20.1, "brown"),
        (50, 30.0, "brown"),
        (50, 30.1, "red"),
        (80, 30.0, "brown"),
        (80, 31.0, "red"),
        (65, 5.0, "yellow"),  # every ego speed >= 50 uses the 50 row
        (25, 5.0, "red"),
        (35, 10.0, "brown"),
        (45, 15.0, "brown"),
        (45, 10.0, "orange"),  # between rows: the next lower row
    ],
)
def test_colour_at_each_band_edge(ego, v, colour):
    assert cell_colour(ego, v) == colour


def test_points_per_colour_and_range():
    assert [cell_points(c) for c in ("green", "yellow", "orange", "brown", "red")] == [1.0, 0.75, 0.5, 0.25, 0.0]
    assert [cell_points(c, "Extended") for c in ("green", "yellow", "brown", "red")] == [1.0, 1.0, 1.0, 0.0]


def _grid(v_rel: dict, failed=()):
    rows = []
    for t in ncap_grid():
        v = v_rel.get(t.test_id, math.nan)
        rows.append(
            {
                "controller": "smc",
                "family": t.family,
                "test_id": t.test_id,
                "ego_speed_kmh": t.ego_speed_kmh,
                "collision": not math.isnan(v),
                "impact_relative_speed_kmh": v,
                "error": "boom" if t.test_id in failed else "",
            }
        )
    return pd.DataFrame(rows)


def test_scenario_score_by_hand():
    # CCRs: 8 calculator rows (10..80). 50 -> yellow 0.75, 60 -> brown 0.25 (v 25), 80 -> red 0;
    # CCRs-55 (v 40, red) is off the calculator rows and does not count.
    # mean = (5 * 1 + 0.75 + 0.25 + 0) / 8 = 0.75 -> 0.75 * 1.2 = 0.9
    # CCRm: 6 rows (30..80); 40 -> v 15 brown 0.25: (5 + 0.25) / 6 * 2.4 = 2.1
    # CCRb: 4 cells at the 50 row; 6-12 -> v 12 orange 0.5: (3 + 0.5) / 4 * 1.6 = 1.4
    df = _grid({"CCRs-50": 8.0, "CCRs-60": 25.0, "CCRs-80": 45.0, "CCRs-55": 40.0, "CCRm-40": 15.0, "CCRb-6-12": 12.0})
    s = ncap_score(df)
    assert s.loc["CCRs", "cells"] == 8 and s.loc["CCRs", "red"] == 1 and s.loc["CCRs", "yellow"] == 1
    assert s.loc["CCRs", "score"] == pytest.approx(0.9)
    assert s.loc["CCRm", "score"] == pytest.approx(2.1)
    assert s.loc["CCRb", "score"] == pytest.approx(1.4)
    assert s.loc["total", "score"] == pytest.approx(0.9 + 2.1 + 1.4)
    assert s.loc["total", "points_available"] == pytest.approx(5.2)
    assert s.attrs["gate_passed"] is True
    cells = score_cells(df).set_index("test_id")
    assert cells.loc["CCRs-55", "colour"] == "red" and not cells.loc["CCRs-55", "in_score"]
    # rows="all": CCRs-55 counts too: 15 cells, 11 green + yellow + brown + 2 red
    assert ncap_score(df, rows="all").loc["CCRs", "score"] == pytest.approx((11 + 0.75 + 0.25) / 15 * 1.2)


def test_low_speed_gate_zeroes_every_family():
    df = _grid({"CCRs-20": 0.5})
    s = ncap_score(df)
    assert s.attrs["gate_passed"] is False
    assert s.loc["CCRs", "score_ungated"] == pytest.approx(7 / 8 * 1.2)
    assert (s["score"] == 0).all()
    # a 15 km/h contact is <= 20 km/h too: the gate looks at every standard CCRs cell at or below 20
    assert ncap_score(_grid({"CCRs-15": 1.0})).attrs["gate_passed"] is False
    assert ncap_score(_grid({"CCRs-25": 1.0})).attrs["gate_passed"] is True


def test_failed_test_leaves_its_family_unscored():
    s = ncap_score(_grid({}, failed=("CCRm-50",)))
    assert math.isnan(s.loc["CCRm", "score"]) and s.loc["CCRs", "score"] == pytest.approx(1.2)
    assert math.isnan(s.loc["total", "score"]) and not s.attrs["complete"]


def test_per_controller_and_bad_input():
    df = pd.concat([_grid({}), _grid({"CCRs-10": 3.0}).assign(controller="lqr")])
    t = ncap_scores(df).set_index(["controller", "family"])
    assert t.loc[("smc", "total"), "score"] == pytest.approx(5.2)
    assert t.loc[("lqr", "total"), "score"] == 0.0 and not t.loc[("lqr", "total"), "gate_passed"]
    with pytest.raises(ValueError, match="more than one controller"):
        ncap_score(df)
    with pytest.raises(ValueError, match="missing column"):
        score_cells(df.drop(columns="impact_relative_speed_kmh"))
    with pytest.raises(ValueError, match="rows = 'some'"):
        ncap_score(_grid({}), rows="some")
    with pytest.raises(ValueError, match="relative_impact_speed_kmh"):
        cell_colour(50, -3.0)
    with pytest.raises(ValueError, match="ego_speed_kmh"):
        cell_colour(5, 0.0)
    with pytest.raises(ValueError, match="empty"):
        score_cells(df.iloc[:0])


@pytest.mark.parametrize(
    "score, banded",
    [(0.0, 0.0), (0.149, 0.0), (0.15, 0.15), (0.2249, 0.15), (0.225, 0.225), (0.2999, 0.225), (0.3, 0.3)],
)
def test_extended_range_bands(score, banded):
    from analysis.ncap_score import extended_range_band

    assert extended_range_band(score, 0.3) == pytest.approx(banded)


def test_extended_cells_score_in_their_own_range():
    # CCRm with two extended cells (say, outer overlaps): one red, one brown -> extended mean 0.5
    # -> 0.5 * 0.3 = 0.15 = exactly 50 % -> band 0.15; standard 6 green cells -> 2.4
    df = _grid({}).query("family == 'CCRm'").copy()
    df["test_range"] = "Standard"
    ext = df.iloc[[0, 2]].copy()  # CCRm-30 and CCRm-40 (calculator rows)
    ext["test_range"] = "Extended"
    ext["collision"] = True
    ext["impact_relative_speed_kmh"] = [5.0, 25.0]  # 30 row: brown (<= 10); 40 row: red (> 20)
    s = ncap_score(pd.concat([df, ext], ignore_index=True))
    assert s.loc["CCRm", "points_available"] == pytest.approx(2.7)
    assert s.loc["CCRm", "score"] == pytest.approx(2.4 + 0.15)
    assert s.loc["CCRm", "red"] == 1 and s.loc["CCRm", "brown"] == 1


def test_all_failed_table_scores_nothing():
    df = _grid({}, failed=tuple(t.test_id for t in ncap_grid()))
    s = ncap_score(df)
    assert s["score"].isna().all() and s.loc["total", "failed"] == 30
    assert s.attrs["gate_passed"] is None and not s.attrs["complete"]
    assert (score_cells(df)["colour"] == "").all()
