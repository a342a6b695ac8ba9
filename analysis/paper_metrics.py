"""Figures of merit of one AEB run, computed from its per-step trace (a DataFrame).

Pure functions over the columns written by :mod:`cosim.paper` (SI units in the names);
nothing here runs a simulation. The ``mode`` column holds "cruise", "emergency" or
"stopping" (see :mod:`aeb.switching`).
"""

from __future__ import annotations

import math

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only (see analysis.outcomes)
    import pandas as pd

BRAKING_MODES = ("emergency", "stopping")
#: The slip error is reported only over a first emergency phase at least this long [s]:
#: a shorter phase is mostly the slip build-up, and its mean error says nothing about
#: how well the slip controller holds the peak.
MIN_SLIP_PHASE_S = 0.5


def _first_time(trace: pd.DataFrame, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(trace["time_s"].to_numpy()[idx[0]]) if idx.size else math.nan


def release_and_reengage(trace: pd.DataFrame) -> tuple[float, float]:
    """(t_release_s, t_reengage_s): the paper's t1 and t2.

    t1 is the first end of an AEB braking phase while the ego still moves (the AEB
    releases and the speed regulator takes over), t2 the first AEB braking after it.
    NaN where there is none: an AEB that brakes the ego to rest and lets go only then
    has not released in the paper's sense.
    """
    mode = trace["mode"].astype(str).to_numpy()
    braking = np.isin(mode, BRAKING_MODES)
    released = np.flatnonzero(braking[:-1] & ~braking[1:]) + 1
    released = released[trace["ego_speed_mps"].to_numpy()[released] > 0.0]
    if released.size == 0:
        return math.nan, math.nan
    t = trace["time_s"].to_numpy()
    back = np.flatnonzero(braking[released[0] :])
    return float(t[released[0]]), (float(t[released[0] + back[0]]) if back.size else math.nan)


def first_emergency_phase(trace: pd.DataFrame) -> pd.DataFrame:
    """Rows of the first contiguous EMERGENCY (slip-controlled) phase."""
    em = (trace["mode"].astype(str) == "emergency").to_numpy()
    idx = np.flatnonzero(em)
    if idx.size == 0:
        return trace.iloc[0:0]
    start = idx[0]
    after = np.flatnonzero(~em[start:])
    stop = start + after[0] if after.size else len(trace)
    return trace.iloc[start:stop]


def slip_error_pct(phase: pd.DataFrame, axle: str) -> float:
    """Mean |lambda - lambda_ref| / lambda_ref over ``phase`` in %, for axle "front" or "rear".

    NaN for a phase shorter than :data:`MIN_SLIP_PHASE_S`.
    """
    if phase.empty:
        return math.nan
    t = phase["time_s"].to_numpy()
    step = t[1] - t[0] if t.size > 1 else 0.0
    if t[-1] - t[0] + step < MIN_SLIP_PHASE_S - 1e-9:
        return math.nan
    ref = phase[f"slip_ref_{axle}"].to_numpy()
    return float(np.mean(np.abs(phase[f"slip_{axle}"].to_numpy() - ref) / ref) * 100.0)


def paper_summary(trace: pd.DataFrame) -> dict:
    """The paper command's summary keys (without ``controller`` and ``wall_time_s``).

    * collision: bumper gap <= 0 at any step (judged on our trace, not by SUMO)
    * min_gap_m, final_gap_m: smallest and last gap [m] (NaN where there is no leader)
    * t_release_s, t_reengage_s: see :func:`release_and_reengage` [s]
    * t_stop_s: first time the ego is at rest [s] (NaN if it never is)
    * stopping_distance_m: ego travel from the first AEB braking to rest [m] (NaN without both)
    * slip_error_pct_front / _rear: mean relative slip error over the first emergency phase [%]
      (NaN if that phase lasts less than :data:`MIN_SLIP_PHASE_S`)
    """
    gap = trace["gap_m"].to_numpy()
    t_rel, t_re = release_and_reengage(trace)
    speed = trace["ego_speed_mps"].to_numpy()
    pos = trace["ego_position_m"].to_numpy()
    braking = np.isin(trace["mode"].astype(str).to_numpy(), BRAKING_MODES)
    at_rest = np.flatnonzero(speed <= 0.0)
    start = np.flatnonzero(braking)
    stop_dist = float(pos[at_rest[0]] - pos[start[0]]) if at_rest.size and start.size else math.nan
    phase = first_emergency_phase(trace)
    return {
        "collision": bool(np.any(gap <= 0.0)),
        "min_gap_m": float(np.nanmin(gap)) if np.isfinite(gap).any() else math.nan,
        "final_gap_m": float(gap[-1]),
        "t_release_s": t_rel,
        "t_reengage_s": t_re,
        "t_stop_s": _first_time(trace, speed <= 0.0),
        "stopping_distance_m": stop_dist,
        "slip_error_pct_front": slip_error_pct(phase, "front"),
        "slip_error_pct_rear": slip_error_pct(phase, "rear"),
    }
