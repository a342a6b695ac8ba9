"""Figures matching the paper's Figures 3-12, drawn from a run's trace DataFrame.

For each controller five figures, numbered as in the paper (SMC: 3-7, LQR: 8-12):
desired vs actual speed with the first release interval marked (Fig. 3/8), gap vs
threshold (4/9), ego vs lead speed (5/10), and front and rear slip vs their targets
(6-7/11-12). Only matplotlib's non-interactive Agg backend is used, so this runs headless.

What every figure shows beyond the paper's lines, so a reader can tell what happened:

* a title naming the figure and the controller, and a subtitle naming the scenario, the
  ego step and the SUMO step (passed in by the caller);
* the mode phases of the switching algorithm (``mode`` column: cruise / emergency /
  stopping, :mod:`aeb.switching`) as shaded spans; where the mode alternates within
  :data:`PHASE_WINDOW_S` the span is hatched "alternating";
* t1 and t2 (first release and re-engagement) as dashed lines, their labels set beside
  the lines, not on them.

Gap figures show the whole threshold course (it starts near 45 m for the paper's
scenario) and a zoom on the gap. Slip figures draw the actual slip as its rolling
min/max envelope with the rolling mean, the target dashed on top in a contrasting
colour (absent where slip control is off, which the phase shading marks), and a zoom
panel with the raw ego-step samples where the envelope is widest.

:func:`paper_figure` builds one figure and returns the :class:`matplotlib.figure.Figure`
(for a report); :func:`paper_figures` writes the five PNGs of a controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

FIRST_FIGURE = {"smc": 3, "lqr": 8}
TITLES = {
    "smc": "RBSC + sliding-mode slip control",
    "lqr": "RBSC + gain-scheduled LQR",
    # the baselines (not in the paper): the same five figures, unnumbered
    "ttc": "TTC-staged AEB + sliding-mode slip control (baseline, not in the paper)",
    "none": "no AEB: a driver brakes (baseline, not in the paper)",
}
#: Figure names in the paper's order (offset from FIRST_FIGURE).
FIGURE_NAMES = ("speed_desired_vs_actual", "gap_vs_threshold", "ego_vs_lead_speed", "front_slip", "rear_slip")
#: Half-width of the window that classifies a phase and of the slip envelope [s].
PHASE_WINDOW_S = 0.010
#: Window of the rolling mean of the actual slip [s]: long enough to smooth the alternation.
MEAN_WINDOW_S = 0.050
#: Phase shading: mode name -> (label, colour). "alternating" = more than one mode in the window.
PHASE_STYLE = {
    "cruise": ("CRUISE: PID speed regulator, slip control off", "#9ecae1"),
    "emergency": ("EMERGENCY: slip control", "#fcbba1"),
    "stopping": ("STOPPING: open-loop brake, slip control off", "#bdbdbd"),
    "alternating": ("CRUISE/EMERGENCY alternating", "#fdd0a2"),
}
ACTUAL = "tab:green"
REFERENCE = "tab:blue"
TARGET = "black"


@dataclass(frozen=True)
class RunLabel:
    """What the subtitle of a figure names.

    Attributes
    ----------
    scenario : scenario name (e.g. "paper")
    ego_step_s : ego control and integration step [s]; None: the trace's median time step
    sumo_step_s : SUMO step [s]; None: not named
    options : free text on the controller options (e.g. "mu = 0.9, margin 1 m"); "" for none
    """

    scenario: str = "paper"
    ego_step_s: float | None = None
    sumo_step_s: float | None = None
    options: str = ""


def _ms(step_s: float) -> str:
    return f"{step_s * 1e3:g} ms"


def subtitle(label: RunLabel, trace: pd.DataFrame) -> str:
    """'scenario paper | ego step 1 ms | SUMO step 10 ms | options' for a figure's subtitle."""
    ego = label.ego_step_s
    if ego is None and len(trace) > 1:
        ego = float(np.median(np.diff(trace["time_s"].to_numpy())))
    parts = [f"scenario {label.scenario}"]
    parts.append(f"ego step {_ms(ego)}" if ego else "ego step ?")
    parts.append(f"SUMO step {_ms(label.sumo_step_s)}" if label.sumo_step_s else "SUMO step not given")
    if label.options:
        parts.append(label.options)
    return " | ".join(parts)


def mode_phases(trace: pd.DataFrame, window_s: float = PHASE_WINDOW_S) -> list[tuple[str, float, float]]:
    """Contiguous phases ``(name, t_start, t_end)`` [s] of the ``mode`` column.

    A sample whose window ``[t - window_s, t + window_s]`` holds two or more mode switches is
    "alternating" (the mode switching every few ego steps); any other sample is in its own
    mode's phase, so one clean switch is a boundary between two phases.
    Each phase ends where the next starts; the last one at the last sample plus one step.
    """
    t = trace["time_s"].to_numpy(dtype=float)
    if len(t) == 0:
        return []
    codes, names = pd.factorize(trace["mode"].astype(str))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    w = max(1, int(round(window_s / dt))) if dt > 0 else 1
    switches = pd.Series(np.r_[0, (np.diff(codes) != 0).astype(int)], dtype=float)
    n_switch = switches.rolling(2 * w + 1, center=True, min_periods=1).sum().to_numpy()
    phase = np.where(n_switch >= 2, -1, codes)  # one clean switch is a phase boundary, two or more alternate
    edges = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, edges]
    ends = np.r_[edges, len(t)]
    out = []
    for a, b in zip(starts, ends):
        name = "alternating" if phase[a] < 0 else str(names[phase[a]])
        out.append((name, float(t[a]), float(t[b]) if b < len(t) else float(t[-1] + dt)))
    return out


def _shade_phases(ax, phases) -> list[Patch]:
    seen = []
    for name, a, b in phases:
        label, colour = PHASE_STYLE.get(name, (name, "0.9"))
        ax.axvspan(
            a, b, fc=colour, ec="#f0a050", alpha=0.3, lw=0, zorder=0, hatch="////" if name == "alternating" else None
        )
        if name not in seen:
            seen.append(name)
    return [
        Patch(
            facecolor=PHASE_STYLE.get(n, (n, "0.9"))[1],
            alpha=0.4,
            ec="#f0a050",
            lw=0,
            label=PHASE_STYLE.get(n, (n,))[0],
            hatch="////" if n == "alternating" else None,
        )
        for n in seen
    ]


def _mark_release(ax, t_release: float, t_reengage: float, y: float = 0.97) -> None:
    """t1 and t2 as dashed lines; t1's label left of its line, t2's right of its line, at height ``y`` (axes fraction)."""
    for t, name, dx, ha in ((t_release, "t1", -4, "right"), (t_reengage, "t2", 4, "left")):
        if not math.isnan(t):
            ax.axvline(t, color="0.3", ls="--", lw=0.8, zorder=3)
            ax.annotate(
                f"{name} = {t:.3f} s",
                (t, y),
                xycoords=("data", "axes fraction"),
                xytext=(dx, 0),
                textcoords="offset points",
                ha=ha,
                va="top",
                fontsize=8,
                zorder=6,
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85),
            )


def _envelope(t: np.ndarray, y: pd.Series, window_s: float):
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    w = 2 * max(1, int(round(window_s / dt))) + 1
    r = y.rolling(w, center=True, min_periods=1)
    return r.min().to_numpy(), r.max().to_numpy(), r.mean().to_numpy()


def _slip_axes(ax, zoom, t, trace, col, ref_col, phases):
    actual = trace[col].astype(float)
    lo, hi, _ = _envelope(t, actual, PHASE_WINDOW_S)
    mean = _envelope(t, actual, MEAN_WINDOW_S / 2)[2]
    ax.fill_between(
        t,
        lo,
        hi,
        color=ACTUAL,
        alpha=0.35,
        lw=0,
        zorder=2,
        label=f"actual: min/max over {2 * PHASE_WINDOW_S * 1e3:g} ms",
    )
    ax.plot(t, mean, color="darkgreen", lw=1.0, zorder=3, label=f"actual: rolling mean over {MEAN_WINDOW_S * 1e3:g} ms")
    target = trace[ref_col].astype(float).to_numpy()
    alternating = np.zeros(len(t), dtype=bool)
    for n, a, b in phases:
        if n == "alternating":
            alternating |= (t >= a) & (t < b)
    held = pd.Series(target).ffill().to_numpy()
    if alternating.any():  # the target while slip control is on, in the phases where it switches on and off
        ax.plot(
            t,
            np.where(alternating, held, np.nan),
            color=TARGET,
            ls=":",
            lw=1.2,
            zorder=5,
            label="target while slip control is on (alternating)",
        )
    ax.plot(
        t, target, color=TARGET, ls=(0, (5, 2)), lw=1.4, zorder=5, label="slip target (none where slip control is off)"
    )
    # the zoom: raw samples where the envelope is widest, inside the alternating phases if there are any
    width = np.where(np.isfinite(hi - lo), hi - lo, 0.0)
    if alternating.any():
        width = np.where(alternating, width, 0.0)
    span = 0.03
    tc = float(t[int(np.argmax(width))]) if width.max() > 0 else float(t[len(t) // 2])
    sel = (t >= tc - span) & (t <= tc + span)
    _shade_phases(
        zoom, [(n, max(a, tc - span), min(b, tc + span)) for n, a, b in phases if b > tc - span and a < tc + span]
    )
    zoom.plot(t[sel], actual.to_numpy()[sel], color=ACTUAL, lw=0.8, marker=".", ms=3, zorder=3, label="actual")
    zoom.plot(t[sel], target[sel], color=TARGET, ls=(0, (5, 2)), lw=1.4, zorder=5, label="target")
    zoom.set_xlim(tc - span, tc + span)
    zoom.set_title(f"zoom: raw samples, {2 * span * 1e3:g} ms", fontsize=8)
    zoom.set_xlabel("Time [s]")
    zoom.tick_params(labelsize=7)
    zoom.grid(alpha=0.3)
    ax.axvspan(tc - span, tc + span, fill=False, ec="0.2", lw=0.8, zorder=6, label="zoom window (right)")


def paper_figure(
    trace: pd.DataFrame, controller: str, index: int, t_release: float, t_reengage: float, label: RunLabel | None = None
) -> Figure:
    """Figure ``FIRST_FIGURE[controller] + index`` of the paper (index 0..4, see FIGURE_NAMES) as a Figure.

    ``trace`` is a run's trace (columns time_s [s], mode, speeds [m/s], gap_m and threshold_m
    [m], slips [-]); ``t_release``/``t_reengage`` are t1/t2 [s] (NaN: not marked). The caller
    closes the figure (``plt.close(fig)``).
    """
    if controller not in TITLES:
        raise ValueError(f"controller = {controller!r}: allowed {', '.join(map(repr, TITLES))}")
    if not 0 <= index < len(FIGURE_NAMES):
        raise ValueError(f"index = {index!r}: allowed 0..{len(FIGURE_NAMES) - 1}")
    label = label or RunLabel()
    name = FIGURE_NAMES[index]
    number = FIRST_FIGURE[controller] + index if controller in FIRST_FIGURE else None
    t = trace["time_s"].to_numpy(dtype=float)
    phases = mode_phases(trace) if "mode" in trace else []
    slip = name.endswith("_slip")
    if slip:
        fig, (ax, zoom) = plt.subplots(1, 2, figsize=(10, 4.8), gridspec_kw={"width_ratios": [3, 1]})
    else:
        fig, ax = plt.subplots(figsize=(8, 4.8))
        zoom = None
    handles = _shade_phases(ax, phases)
    if name == "speed_desired_vs_actual":
        ax.plot(t, trace["desired_speed_mps"], color=REFERENCE, lw=1.2, label="desired speed", zorder=4)
        ax.plot(t, trace["ego_speed_mps"], color=ACTUAL, lw=1.2, ls="--", label="actual ego speed", zorder=4)
        ax.set_ylabel("Speed [m/s]")
    elif name == "ego_vs_lead_speed":
        ax.plot(t, trace["lead_speed_mps"], color=REFERENCE, lw=1.2, label="lead vehicle (GVT)", zorder=4)
        ax.plot(t, trace["ego_speed_mps"], color=ACTUAL, lw=1.2, label="ego", zorder=4)
        ax.set_ylabel("Speed [m/s]")
    elif name == "gap_vs_threshold":
        thr, gap = trace["threshold_m"].astype(float), trace["gap_m"].astype(float)
        # the threshold wide under the gap: where the gap tracks it both stay visible
        thr_label = {
            "ttc": "gap at which PB1 starts, $d_0 + (v - v_l)\\,t_{PB1}$",
            "none": "gap at which the driver notices by TTC",
        }.get(controller, "threshold $\\Delta x_{thres}$")
        # the threshold dashed under the gap, the gap drawn last: where it tracks the threshold both stay visible
        ax.plot(t, thr, color=REFERENCE, lw=1.6, ls=(0, (6, 3)), label=thr_label, zorder=4)
        ax.plot(t, gap, color=ACTUAL, lw=1.3, label="gap $\\Delta x$", zorder=5)
        top = float(np.nanmax([thr.max(), gap.max()]))
        ax.set_ylim(0, top * 1.05)  # the whole threshold course: it starts near 45 m in the paper's scenario
        ax.set_ylabel("Distance [m]")
        ins = ax.inset_axes([0.52, 0.42, 0.45, 0.42])
        _shade_phases(ins, phases)
        # the zoom: the end of the run, from where the gap first falls below three times its last value
        # (the closing phase and the stop), in time and in distance
        g = gap.to_numpy()
        final = float(g[np.isfinite(g)][-1]) if np.isfinite(g).any() else 0.0
        near = np.flatnonzero(np.isfinite(g) & (g <= max(3.0 * final, 1.0)))
        t0 = float(t[near[0]]) if near.size else float(t[0])
        t0 = min(t0, float(t[-1]) - 0.5)
        win = t >= t0
        ins.plot(t, thr, color=REFERENCE, lw=1.4, ls=(0, (6, 3)))
        ins.plot(t, gap, color=ACTUAL, lw=1.1, zorder=5)
        ins.set_xlim(t0, t[-1])
        ins.set_ylim(0, float(np.nanmax(g[win])) * 1.15 if win.any() else float(np.nanmax(g)) * 1.15)
        ins.set_title(f"zoom: the last {float(t[-1]) - t0:.1f} s", fontsize=7, pad=2)
        ins.tick_params(labelsize=7)
        ins.grid(alpha=0.3)
    else:
        axle = "front" if name == "front_slip" else "rear"
        _slip_axes(ax, zoom, t, trace, f"slip_{axle}", f"slip_ref_{axle}", phases)
        sym = "f" if axle == "front" else "r"
        ax.set_ylabel(f"{axle.capitalize()} slip $\\lambda_{sym}$ [-]")
    if name != "ego_vs_lead_speed":  # the paper marks t1/t2 on the speed and slip figures; the gap too helps
        _mark_release(ax, t_release, t_reengage, 0.6 if slip else 0.97)  # slip: clear of the target line
    ax.set_xlabel("Time [s]")
    ax.set_xlim(t[0], t[-1] if len(t) else 1.0)
    ax.grid(alpha=0.3)
    lines, texts = ax.get_legend_handles_labels()  # below the axes: nothing of the data hides under it
    ax.legend(
        lines + handles,
        texts + [h.get_label() for h in handles],
        fontsize=7,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.14),
        ncol=2,
        frameon=False,
    )
    head = f"Figure {number}" if number is not None else name.replace("_", " ").capitalize()
    fig.suptitle(f"{head}: {TITLES[controller]}", fontsize=11, y=0.99)
    ax.set_title(subtitle(label, trace), fontsize=8, color="0.25")
    fig.tight_layout()
    return fig


def paper_figures(
    trace: pd.DataFrame,
    controller: str,
    out_dir: Path,
    t_release: float,
    t_reengage: float,
    label: RunLabel | None = None,
) -> list[Path]:
    """Write the five figures of one controller to ``out_dir`` as PNG; returns their paths.

    ``label`` names the scenario, steps and options in each subtitle (default: scenario
    "paper", the trace's ego step, SUMO step not given).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, name in enumerate(FIGURE_NAMES):
        fig = paper_figure(trace, controller, i, t_release, t_reengage, label)
        path = out_dir / (
            f"fig{FIRST_FIGURE[controller] + i:02d}_{controller}_{name}.png"
            if controller in FIRST_FIGURE
            else f"{controller}_{name}.png"
        )  # a baseline: not a figure of the paper
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
