"""The outcome record of one run, computed from its per-step trace (pure pandas/numpy).

One record (a flat dict, one row of a results table) per run:

* ``collision``: the ego's bumper reached its leader's (gap <= 0, our judgement)
* ``impact_speed_kmh``, ``impact_relative_speed_kmh``: ego speed and closing speed at the
  first contact (NaN without contact) [km/h]
* ``min_gap_m``, ``final_gap_m``: smallest and last bumper gap to the leader [m]
  (NaN if there never was a leader, or none at the end)
* ``min_ttc_s``: smallest time to collision, gap / closing speed while closing [s]; >= 0
  (0 at contact), NaN if the ego never closes in on a leader
* ``t_first_activation_s``: first AEB braking (EMERGENCY or STOPPING) [s]
* ``n_activations``: AEB interventions, counting a new one only after the AEB has been off
  for at least ``REARM_S`` (the rule has no hysteresis and flickers at its threshold, so
  raw mode switches would count milliseconds, not interventions)
* ``peak_decel_mps2``: largest ego deceleration, a magnitude >= 0 [m/s^2]
* ``max_drac_mps2``: largest deceleration rate to avoid a crash toward the leader,
  DRAC = closing^2 / (2 gap) while closing with gap > 0 [m/s^2] (Cooper & Ferguson 1976;
  SUMO's SSM device, following case): the constant deceleration, on top of the leader's,
  that brings the ego to the leader's speed just at contact. NaN if the ego never closes in
* ``min_thw_s``: smallest time headway THW = gap / ego speed while the ego moves [s]
  (clipped at 0 at contact, as the TTC); NaN if there never was a leader with the ego moving
* ``follower_collision``, ``min_follower_gap_m``: contact of the vehicle behind with the
  ego, and its closest bumper gap [m] (NaN without a follower)
* ``follower_min_ttc_s``, ``follower_max_drac_mps2``, ``follower_min_thw_s``: the same
  measures of the follower toward the ego, from the follower's bumper gap and its closing
  speed (``follower_speed_mps - sumo_ego_speed_mps``, the ego's speed as SUMO has it),
  THW = follower gap / follower speed; NaN without a follower, or (TTC, DRAC) if it
  never closes in on the ego. Sampled per SUMO step (that is when SUMO reports the follower)
* ``leader_changes``: how often the leader id changed (cut-ins, cut-outs)
* ``sim_time_s``: simulated time [s]

The trace's conventions: a quantity of an absent vehicle (no leader, no follower) is
NaN; accelerations are signed (negative = braking); decelerations in the record are
magnitudes.
* plus the paper command's keys (:func:`analysis.paper_metrics.paper_summary`).
"""

from __future__ import annotations

import math

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # not imported at run time: a batch worker never needs pandas (0.25 s of its start)
    import pandas as pd

from analysis.paper_metrics import BRAKING_MODES, paper_summary

REARM_S = 1.0
MPS_TO_KMH = 3.6


def _nan_min(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.min()) if x.size else math.nan


def _nan_max(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else math.nan


def follower_measures(gap_m: np.ndarray, closing_mps: np.ndarray, speed_mps: np.ndarray) -> dict:
    """The follower's surrogate safety measures toward the ego over samples of its bumper gap [m],
    closing speed (follower speed - ego speed) [m/s] and speed [m/s] (NaN: no follower).

    ``follower_min_ttc_s`` = min max(gap, 0) / closing while closing; ``follower_max_drac_mps2``
    = max closing^2 / (2 gap) while closing with gap > 0 (Cooper & Ferguson 1976);
    ``follower_min_thw_s`` = min max(gap, 0) / speed while the follower moves. NaN where
    no sample qualifies. :mod:`cosim.run` accumulates the same online, step by step.
    """
    gap, closing, speed = (np.asarray(a, dtype=float) for a in (gap_m, closing_mps, speed_mps))
    there = np.isfinite(gap) & np.isfinite(closing)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(there & (closing > 0.0), np.maximum(gap, 0.0) / closing, np.inf)
        drac = np.where(there & (closing > 0.0) & (gap > 0.0), closing * closing / (2.0 * gap), -np.inf)
        thw = np.where(np.isfinite(gap) & (speed > 0.0), np.maximum(gap, 0.0) / speed, np.inf)
    return {
        "follower_min_ttc_s": _nan_min(ttc),
        "follower_max_drac_mps2": _nan_max(drac),
        "follower_min_thw_s": _nan_min(thw),
    }


def count_activations(time_s: np.ndarray, braking: np.ndarray, rearm_s: float = REARM_S) -> int:
    """AEB interventions: rising edges of ``braking`` after at least ``rearm_s`` off."""
    starts = np.flatnonzero(braking & ~np.r_[False, braking[:-1]])
    ends = np.flatnonzero(~braking & np.r_[False, braking[:-1]])
    n, last_end = 0, -math.inf
    for s in starts:
        if time_s[s] - last_end >= rearm_s or n == 0:
            n += 1
        later = ends[ends > s]
        last_end = time_s[later[0]] if later.size else math.inf
    return n


def outcome_record(trace: pd.DataFrame) -> dict:
    """The outcome of one run (see the module docstring)."""
    t = trace["time_s"].to_numpy()
    gap = trace["gap_m"].to_numpy(dtype=float)
    v = trace["ego_speed_mps"].to_numpy(dtype=float)
    vl = trace["lead_speed_mps"].to_numpy(dtype=float)
    has_leader = np.isfinite(gap)
    contact = np.flatnonzero(has_leader & (gap <= 0.0))
    closing = v - vl
    # TTC >= 0: at and after contact it is 0, not a negative number
    ttc = np.where(has_leader & (closing > 0.0), np.maximum(gap, 0.0) / np.where(closing > 0, closing, 1.0), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        # DRAC (Cooper & Ferguson 1976), closing^2 / (2 gap), while closing with gap > 0
        drac = np.where(has_leader & (closing > 0.0) & (gap > 0.0), closing * closing / (2.0 * gap), -np.inf)
        thw = np.where(has_leader & (v > 0.0), np.maximum(gap, 0.0) / v, np.inf)
    braking = np.isin(trace["mode"].astype(str).to_numpy(), BRAKING_MODES)
    accel = trace["ego_accel_mps2"].to_numpy(dtype=float)
    fgap = trace["follower_gap_m"].to_numpy(dtype=float) if "follower_gap_m" in trace else np.full(len(t), np.nan)
    fspeed = (
        trace["follower_speed_mps"].to_numpy(dtype=float) if "follower_speed_mps" in trace else np.full(len(t), np.nan)
    )
    # the follower closes in on the ego as SUMO has it (the trace's ego speed changes within a SUMO step)
    fclosing = (
        fspeed - trace["sumo_ego_speed_mps"].to_numpy(dtype=float)
        if "sumo_ego_speed_mps" in trace
        else np.full(len(t), np.nan)
    )
    fol = follower_measures(fgap, fclosing, fspeed)
    leaders = trace["leader_id"].astype(str).to_numpy() if "leader_id" in trace else np.array([""])
    record = {
        "collision": bool(contact.size),
        "impact_speed_kmh": float(v[contact[0]] * MPS_TO_KMH) if contact.size else math.nan,
        "impact_relative_speed_kmh": float(closing[contact[0]] * MPS_TO_KMH) if contact.size else math.nan,
        "min_gap_m": _nan_min(gap),
        "final_gap_m": float(gap[-1]) if np.isfinite(gap[-1]) else math.nan,
        "min_ttc_s": _nan_min(ttc),
        "t_first_activation_s": float(t[np.flatnonzero(braking)[0]]) if braking.any() else math.nan,
        "n_activations": count_activations(t, braking),
        "peak_decel_mps2": float(max(0.0, -accel.min())) if accel.size else 0.0,
        "max_drac_mps2": _nan_max(drac),
        "min_thw_s": _nan_min(thw),
        "follower_collision": bool(np.any(fgap <= 0.0)),
        "min_follower_gap_m": _nan_min(fgap),
        **fol,
        "leader_changes": int(np.count_nonzero(leaders[1:] != leaders[:-1])),
        "sim_time_s": float(t[-1] - t[0] + (t[1] - t[0] if t.size > 1 else 0.0)) if t.size else 0.0,
    }
    paper = paper_summary(trace) if has_leader.any() else {}
    for k, val in paper.items():
        record.setdefault(k, val)
    return record
