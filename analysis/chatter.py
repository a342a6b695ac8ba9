"""How an AEB intervention switches and moves its torques: measures of mode chatter.

Pure functions over a per-ego-step trace (:func:`cosim.run.trace_frame`). Definitions:

* **intervention window**: from the first row in a braking mode ("emergency" or
  "stopping") to the first row after it with the ego at rest (speed 0), or the end of
  the trace. Every rate below is per second of this window.
* **switch**: a change of ``mode`` between two consecutive rows inside the window;
  ``switches`` counts them, ``switches_per_s`` divides by the window, and
  ``max_switches_1s`` is the most switches in any 1 s of the window (the window of a
  run that never comes to rest ends with the run, so its length, unlike the count,
  can depend on when the run happens to end).
* **torque jump**: a change of the applied brake torque of either axle by more than
  :data:`JUMP_NM` within :data:`JUMP_WINDOW_S`, the trace taken every
  ``JUMP_WINDOW_S`` (so the count means the same at any ego step that divides it).
  1 kN m in 1 ms is 1e6 N m/s; a hydraulic brake builds its 3-4 kN m in 100-200 ms,
  some 2-4e4 N m/s, so a jump is at least 25 times faster than a real brake.
* **jerk RMS**: the RMS over the window of the derivative of the ego acceleration
  averaged over :data:`JERK_BIN_S` bins (a 100 Hz accelerometer), [m/s^3].
* **shortest brake release**: the shortest run of rows with zero brake torque on both
  axles between two braked rows inside the window [s] (inf if the brake never lets go).
* **desired-speed offset at release**: V_desired - V (eq. 2.2.1.2.1 minus the real
  speed) at each switch from a braking mode to "cruise" [m/s]: positive means the PID
  would drive, negative that it brakes.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

JUMP_NM = 1000.0  # a torque jump: more than this [N m] ...
JUMP_WINDOW_S = 1e-3  # ... within this time [s]
JERK_BIN_S = 0.01  # acceleration averaged over bins of this length for the jerk [s]
BRAKING_MODES = ("emergency", "stopping")


def intervention_window(trace: pd.DataFrame) -> tuple[int, int]:
    """Row indices [start, stop) of the intervention window (see the module docstring); (0, 0) if none."""
    mode = trace["mode"].astype(str).to_numpy()
    braking = np.flatnonzero(np.isin(mode, BRAKING_MODES))
    if braking.size == 0:
        return 0, 0
    start = int(braking[0])
    rest = np.flatnonzero(trace["ego_speed_mps"].to_numpy()[start:] <= 0.0)
    stop = start + int(rest[0]) + 1 if rest.size else len(trace)
    return start, stop


def chatter_metrics(trace: pd.DataFrame) -> dict:
    """Switching and torque measures of the intervention in ``trace`` (per-ego-step log).

    Returns a dict: ``window_s``, ``switches``, ``switches_per_s``, ``max_switches_1s``, ``torque_jumps_per_s``,
    ``jerk_rms_mps3``, ``max_drive_Nm`` (largest drive torque commanded in the window),
    ``min_release_s`` (shortest brake release), ``vd_offset_min_mps`` /
    ``vd_offset_max_mps`` (desired-speed offset at the releases; NaN without one).
    """
    start, stop = intervention_window(trace)
    nan = math.nan
    if stop - start < 2:
        return {
            "window_s": 0.0,
            "switches": 0,
            "switches_per_s": nan,
            "max_switches_1s": 0,
            "torque_jumps_per_s": nan,
            "jerk_rms_mps3": nan,
            "max_drive_Nm": nan,
            "min_release_s": nan,
            "vd_offset_min_mps": nan,
            "vd_offset_max_mps": nan,
        }
    w = trace.iloc[start:stop]
    t = w["time_s"].to_numpy()
    h = float(t[1] - t[0])
    window = float(t[-1] - t[0]) + h
    mode = w["mode"].astype(str).to_numpy()
    changed = np.flatnonzero(mode[1:] != mode[:-1]) + 1
    ts = t[changed]
    # most switches in any 1 s: for each switch, those in [t_j, t_j + 1 s)
    per_1s = int((np.searchsorted(ts, ts + 1.0 - 0.5 * h) - np.arange(ts.size)).max()) if ts.size else 0
    # torque jumps on the trace taken every JUMP_WINDOW_S
    k = max(1, int(round(JUMP_WINDOW_S / h)))
    tb = w[["brake_torque_front_Nm", "brake_torque_rear_Nm"]].to_numpy()[::k]
    jumps = int(np.count_nonzero(np.any(np.abs(np.diff(tb, axis=0)) > JUMP_NM, axis=1)))
    # jerk of the 10 ms mean acceleration
    b = max(1, int(round(JERK_BIN_S / h)))
    acc = w["ego_accel_mps2"].to_numpy()
    nb = acc.size // b
    jerk_rms = nan
    if nb >= 2:
        mean_acc = acc[: nb * b].reshape(nb, b).mean(axis=1)
        jerk_rms = float(np.sqrt(np.mean((np.diff(mean_acc) / (b * h)) ** 2)))
    drive = w[["drive_torque_front_Nm", "drive_torque_rear_Nm"]].to_numpy()
    # shortest zero-brake run between braked rows
    off = np.all(w[["brake_torque_front_Nm", "brake_torque_rear_Nm"]].to_numpy() <= 0.0, axis=1)
    min_release = math.inf
    edges = np.diff(off.astype(np.int8))
    starts = np.flatnonzero(edges == 1) + 1
    ends = np.flatnonzero(edges == -1) + 1
    for s0 in starts:
        later = ends[ends > s0]
        if later.size:
            min_release = min(min_release, float(later[0] - s0) * h)
    rel = changed[np.isin(mode[changed - 1], BRAKING_MODES) & (mode[changed] == "cruise")]
    offset = (w["desired_speed_mps"].to_numpy() - w["ego_speed_mps"].to_numpy())[rel]
    return {
        "window_s": window,
        "switches": int(changed.size),
        "switches_per_s": changed.size / window,
        "max_switches_1s": per_1s,
        "torque_jumps_per_s": jumps / window,
        "jerk_rms_mps3": jerk_rms,
        "max_drive_Nm": float(drive.max()),
        "min_release_s": min_release,
        "vd_offset_min_mps": float(offset.min()) if offset.size else nan,
        "vd_offset_max_mps": float(offset.max()) if offset.size else nan,
    }
