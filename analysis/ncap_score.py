"""The Euro NCAP 2026 AEB car-to-car rear score (CCRs, CCRm, CCRb), as Euro NCAP's own 2026
rating calculator computes it (github.com/Euro-NCAP/euroncap_rating_2026, Apache-2.0, commit
94b1035: ``crash_avoidance/data_model.py`` TOTAL_SCORES, ``matrix_processing.py``
(``_compute_color_logic``, ``get_band_color``, ``TestPoint.predicted_score``),
``compute_score.py`` (``check_general_requirements_rules``)); our own code, checked against
those files and the project's field notes ("Euro NCAP AEB Car-to-Car").

How a cell (one test) is scored:

* its **colour** comes from the relative impact speed v_rel [km/h] (ego minus target at contact;
  0 without contact) in the band table of its ego (VUT) speed row, bands closed above
  ((-inf, 0] green, (0, 10] ...): 10 and 20 km/h rows: green 0, red > 0; 30: green 0, brown
  <= 10, red > 10; 40: green 0, orange <= 10, brown <= 20, red > 20; 50 km/h and faster (the
  calculator uses the 50 row for every ego speed >= 50): green 0, yellow <= 10, orange <= 20,
  brown <= 30, red > 30. This is the measured ("true") colour of the calculator; the 2 km/h
  tolerance it applies only when checking a manufacturer's predicted colour, which we do not have.
* its **points**: standard range green 1, yellow 0.75, orange 0.5, brown 0.25, red 0; extended
  range 1 for any colour but red.
* a **scenario** (family) scores (sum of cell points / number of cells) x points available,
  per range: standard CCRs 1.2, CCRm 2.4, CCRb 1.6; extended CCRs 0.15, CCRm 0.3, CCRb 0.2, the
  extended-range score then snapped to its band (``test_info.apply_extended_range_bands``: below
  50 % of the available points 0, [50 %, 75 %) 50 %, [75 %, 100 %) 75 %, else 100 %). The
  robustness layer (0.15 / 0.3 / 0.2) needs robustness tests and is not computed.
* the **gate**: any standard-range CCRs cell at an ego speed <= 20 km/h that is not green sets the
  whole frontal-collision score to 0 (every family here). The calculator's matrix has the 10 and
  20 km/h rows only; our 15 km/h test counts for the gate too (whatever ``rows``), since the
  protocol requires full avoidance up to 20 km/h.

What our grid covers (:func:`cosim.ncap.ncap_grid`, test protocol v4.3.1, 100 % overlap only):
CCRs 10..80 km/h and CCRm 30..80 km/h in 5 km/h steps, CCRb 50/50 km/h with 2 and 6 m/s^2 at 12
and 40 m. The 2026 matrices have rows every 10 km/h (CCRs 8 rows, 10..80; CCRm 11 rows; CCRb 11)
and 7 overlap columns; our cells are the 100 % overlap column, which is standard range, so all our
cells are standard range unless a ``test_range`` column says otherwise (the extended range of the
2026 matrices is in the outer overlap columns and, for CCRb, the last 5 rows, none of which we run).
The calculator has no band table for ego speeds 15, 25, 35, 45 km/h (it looks its rows up by
exact speed); ``rows="calculator"`` (default) therefore scores only cells at whole multiples of
10 km/h and reports the others' colour from the next lower row without counting them;
``rows="all"`` counts them too (with that stricter band). A family's score is the mean over the
cells we ran: the 2026 matrix has cells we do not run (other overlaps, CCRm above 80 km/h).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from analysis.rates import failed_mask

FAMILIES = ("CCRs", "CCRm", "CCRb")
COLOURS = ("green", "yellow", "orange", "brown", "red")
#: Points available per family and range (data_model.TOTAL_SCORES).
POINTS_AVAILABLE = {
    "CCRs": {"Standard": 1.2, "Extended": 0.15, "Robustness": 0.15},
    "CCRm": {"Standard": 2.4, "Extended": 0.3, "Robustness": 0.3},
    "CCRb": {"Standard": 1.6, "Extended": 0.2, "Robustness": 0.2},
}
#: Points of a standard-range cell per colour (TestPoint.predicted_score).
STANDARD_POINTS = {"green": 1.0, "yellow": 0.75, "orange": 0.5, "brown": 0.25, "red": 0.0}
#: Band table per ego-speed row [km/h]: (colour, upper bound of v_rel in km/h, inclusive).
BANDS = {
    10.0: (("green", 0.0), ("red", math.inf)),
    20.0: (("green", 0.0), ("red", math.inf)),
    30.0: (("green", 0.0), ("brown", 10.0), ("red", math.inf)),
    40.0: (("green", 0.0), ("orange", 10.0), ("brown", 20.0), ("red", math.inf)),
    50.0: (("green", 0.0), ("yellow", 10.0), ("orange", 20.0), ("brown", 30.0), ("red", math.inf)),
}
#: The gate: standard CCRs cells at or below this ego speed must all be green [km/h].
GATE_SPEED_KMH = 20.0
RANGES = ("Standard", "Extended")


def band_row(ego_speed_kmh: float) -> float:
    """The band-table row [km/h] of an ego speed: 50 for >= 50 km/h (as the calculator), else the
    row itself, or the next lower 10 km/h row for a speed between rows (e.g. 25 -> 20)."""
    if not (
        isinstance(ego_speed_kmh, (int, float, np.floating)) and math.isfinite(ego_speed_kmh) and ego_speed_kmh >= 10.0
    ):
        raise ValueError(f"ego_speed_kmh = {ego_speed_kmh!r}: allowed a finite speed >= 10 km/h")
    if ego_speed_kmh >= 50.0:
        return 50.0
    return float(math.floor(ego_speed_kmh / 10.0 + 1e-9) * 10.0)


def on_calculator_row(ego_speed_kmh: float) -> bool:
    """True if the calculator's 2026 matrix has a row at this ego speed (a whole multiple of 10 km/h)."""
    return abs(ego_speed_kmh / 10.0 - round(ego_speed_kmh / 10.0)) < 1e-9


def cell_colour(ego_speed_kmh: float, relative_impact_speed_kmh: float | None) -> str:
    """Colour of one cell from the relative impact speed [km/h] (None / NaN: no contact, green)."""
    row = band_row(ego_speed_kmh)
    v = relative_impact_speed_kmh
    if v is None or (isinstance(v, float) and math.isnan(v)):
        v = 0.0
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(
            f"relative_impact_speed_kmh = {v!r}: allowed a finite number >= 0 (km/h), or None / NaN for no contact"
        )
    for colour, upper in BANDS[row]:
        if v <= upper:
            return colour
    return "red"  # not reached: the last band is unbounded


def cell_points(colour: str, test_range: str = "Standard") -> float:
    """Points of one cell: standard range by colour (:data:`STANDARD_POINTS`), extended range 1
    for any colour but red."""
    if colour not in COLOURS:
        raise ValueError(f"colour = {colour!r}: allowed one of {COLOURS}")
    if test_range not in RANGES:
        raise ValueError(f"test_range = {test_range!r}: allowed one of {RANGES}")
    if test_range == "Standard":
        return STANDARD_POINTS[colour]
    return 0.0 if colour == "red" else 1.0


def extended_range_band(score: float, available: float) -> float:
    """Snap an extended-range score [points] to its band: < 50 % of ``available`` -> 0,
    [50 %, 75 %) -> 50 %, [75 %, 100 %) -> 75 %, else all of it (compared at 6 decimals, half up)."""

    def q(v: float) -> float:
        return math.floor(v * 1e6 + 0.5) / 1e6

    sc, half, three_q = q(score), q(0.5 * available), q(0.75 * available)
    if sc < half:
        return 0.0
    if sc < three_q:
        return 0.5 * available
    if sc < available:
        return 0.75 * available
    return available


def _check_rows(rows: str) -> None:
    if rows not in ("calculator", "all"):
        raise ValueError(f"rows = {rows!r}: allowed 'calculator' (only the 2026 matrix rows, every 10 km/h) or 'all'")


def score_cells(ncap: pd.DataFrame, rows: str = "calculator") -> pd.DataFrame:
    """The NCAP table with per-cell scoring columns added (a copy).

    Needs ``family``, ``ego_speed_kmh`` and ``impact_relative_speed_kmh`` (NaN: no contact; with a
    ``collision`` column, a row with collision False is no contact). Adds ``band_row_kmh``,
    ``test_range`` (kept if present, else "Standard"), ``colour`` ("" for a failed row),
    ``points`` (NaN for a failed row) and ``in_score`` (the cell counts in the family score:
    ok, and on a calculator row unless ``rows="all"``).
    """
    if not isinstance(ncap, pd.DataFrame):
        raise ValueError(f"ncap must be a pandas DataFrame, got {type(ncap).__name__}")
    if ncap.empty:
        raise ValueError("ncap is empty: no tests to score")
    _check_rows(rows)
    missing = [c for c in ("family", "ego_speed_kmh", "impact_relative_speed_kmh") if c not in ncap.columns]
    if missing:
        raise ValueError(f"ncap: missing column(s) {missing}")
    unknown = sorted(set(ncap["family"]) - set(FAMILIES))
    if unknown:
        raise ValueError(f"family: allowed {FAMILIES}, got {unknown}")
    out = ncap.copy()
    if "test_range" not in out:
        out["test_range"] = "Standard"
    bad_range = sorted(set(out["test_range"]) - set(RANGES))
    if bad_range:
        raise ValueError(f"test_range: allowed {RANGES}, got {bad_range}")
    failed = failed_mask(out).to_numpy()
    contact = out["collision"].fillna(False).astype(bool).to_numpy() if "collision" in out else None
    colours, points, rows_kmh = [], [], []
    for i, (ve, v, rng) in enumerate(zip(out["ego_speed_kmh"], out["impact_relative_speed_kmh"], out["test_range"])):
        rows_kmh.append(band_row(float(ve)))
        if failed[i]:
            colours.append("")
            points.append(math.nan)
            continue
        v = float(v) if v is not None else math.nan
        if contact is not None and not contact[i]:
            v = math.nan
        elif contact is not None and math.isnan(v):
            raise ValueError(f"impact_relative_speed_kmh: row {out.index[i]!r} has a collision but no impact speed")
        c = cell_colour(float(ve), v)
        colours.append(c)
        points.append(cell_points(c, rng))
    out["band_row_kmh"] = rows_kmh
    out["colour"] = colours
    out["points"] = points
    on_row = np.array([on_calculator_row(float(v)) for v in out["ego_speed_kmh"]])
    out["in_score"] = ~failed & (on_row if rows == "calculator" else True)
    return out


SCORE_COLUMNS = ("cells", "failed", *COLOURS, "mean_points", "points_available", "score_ungated", "score")


def ncap_score(ncap: pd.DataFrame, rows: str = "calculator") -> pd.DataFrame:
    """The score of one vehicle (one controller) per family and in total.

    Returns a DataFrame indexed by ``family`` (the families present, in protocol order) plus a
    ``total`` row, columns: ``cells`` (counted cells), ``failed`` (tests without an outcome),
    ``green`` .. ``red`` (counted cells per colour), ``mean_points`` (mean standard-range cell
    points), ``points_available`` (standard range, plus extended if any extended cell; the
    extended part banded by :func:`extended_range_band`),
    ``score_ungated`` (points before the gate) and ``score`` (points after the low-speed gate).
    Attributes ``gate_passed`` (bool, or None if no standard CCRs cell <= 20 km/h was run) and
    ``complete`` (no failed test) are in ``.attrs``. A family with a failed test scores NaN: a
    test that did not run is neither a pass nor a fail.
    """
    cells = score_cells(ncap, rows)
    if "controller" in cells and cells["controller"].nunique() > 1:
        raise ValueError("ncap: more than one controller; use ncap_scores(ncap, by='controller')")
    out = []
    for fam in [f for f in FAMILIES if f in set(cells["family"])]:
        g = cells[cells["family"] == fam]
        counted = g[g["in_score"]]
        n_failed = int((g["colour"] == "").sum())
        rec = {
            "family": fam,
            "cells": len(counted),
            "failed": n_failed,
            **{c: int((counted["colour"] == c).sum()) for c in COLOURS},
        }
        score, avail = 0.0, 0.0
        mean_std = math.nan
        for rng in RANGES:
            part = counted[counted["test_range"] == rng]
            if len(part):
                mean = float(part["points"].mean())
                part_score = mean * POINTS_AVAILABLE[fam][rng]
                if rng == "Extended":
                    part_score = extended_range_band(part_score, POINTS_AVAILABLE[fam][rng])
                score += part_score
                avail += POINTS_AVAILABLE[fam][rng]
                if rng == "Standard":
                    mean_std = mean
        if not len(counted):
            score = math.nan
        rec.update(
            {"mean_points": mean_std, "points_available": avail, "score_ungated": math.nan if n_failed else score}
        )
        out.append(rec)
    table = pd.DataFrame(out).set_index("family")
    gate_cells = cells[
        (cells["family"] == "CCRs") & (cells["test_range"] == "Standard") & (cells["ego_speed_kmh"] <= GATE_SPEED_KMH)
    ]
    gate_failed = bool((gate_cells["colour"] == "").any())
    gate = None if gate_cells.empty or gate_failed else bool((gate_cells["colour"] == "green").all())
    table["score"] = table["score_ungated"] * (0.0 if gate is False else 1.0)
    if gate_failed:
        table["score"] = math.nan
    total = {
        "cells": int(table["cells"].sum()),
        "failed": int(table["failed"].sum()),
        **{c: int(table[c].sum()) for c in COLOURS},
        "mean_points": math.nan,
        "points_available": float(table["points_available"].sum()),
        "score_ungated": float(table["score_ungated"].sum(skipna=False)),
        "score": float(table["score"].sum(skipna=False)),
    }
    table.loc["total"] = total
    table = table[list(SCORE_COLUMNS)]
    for c in ("cells", "failed", *COLOURS):
        table[c] = table[c].astype(int)
    table.attrs["gate_passed"] = gate
    table.attrs["complete"] = total["failed"] == 0
    return table


def ncap_scores(ncap: pd.DataFrame, by: str = "controller", rows: str = "calculator") -> pd.DataFrame:
    """:func:`ncap_score` per value of ``by`` (e.g. each controller): a long table with the columns
    ``by``, ``family`` (including "total"), the :func:`ncap_score` columns and ``gate_passed``."""
    if not isinstance(ncap, pd.DataFrame) or ncap.empty:
        raise ValueError("ncap must be a non-empty pandas DataFrame")
    if by not in ncap.columns:
        raise ValueError(f"by = {by!r}: no such column")
    parts = []
    for key, g in ncap.groupby(by, sort=False):
        scored = ncap_score(g, rows)
        t = scored.reset_index()
        t.insert(0, by, key)
        t["gate_passed"] = scored.attrs["gate_passed"]
        parts.append(t)
    return pd.concat(parts, ignore_index=True)
