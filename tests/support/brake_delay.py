"""Brakes with delay: collisions, impact speed, gap and slip error against the brake lag.

Cases (the ego of Table 1, dry road D = 0.9, margin 1 m):

- ``paper``: section 3 of the paper, both at 100 km/h, lead 10 m ahead brakes at 8 m/s^2 to rest;
- ``CCRs50``, ``CCRs100``: Euro NCAP car-to-car rear stationary, ego at 50 / 100 km/h, the
  target at rest 4 s ahead (TTC 4 s at the start, the protocol's start).

Each runs both slip controllers at first-order brake lags tau = 0, 20, 50, 100, 150 ms:

- before: ``ActuatorParams(brake_lag_s=tau)`` with today's controllers and supervisor, without
  the stopping brake's slip limit (``SupervisorParams.stop_slip_limit_ratio = 0``);
- after: the same brake with the controllers' actuator-state feedback
  (``feedback_time_s`` = :data:`FEEDBACK_TIME_S`) and the supervisor's reaction distance
  (``SupervisorParams.reaction_time_s`` = aeb.actuator.equivalent_delay_s: dead time + tau
  + (front peak-friction torque) / (2 r)).

``--dead-time`` and ``--rate-limit`` add the other two stages of the brake to both columns
(e.g. ``--dead-time 0.02 --rate-limit 3e4``, aeb.actuator.HYDRAULIC_BRAKE).

``--dead-times`` prints the dead-time table instead: dead times 0, 20, 50, 100, 200, 300 ms
behind the default lag and rate limit (70 ms, 30 kN m/s), all with the feedback and the
reaction distance; before: the slip controllers on the measured wheel state
(``ActuatorParams.slip_prediction = False``), after: with the feed-forward and the dead-time
predictor (:mod:`aeb.slip_predictor`).

The lead is moved here exactly (analytic kinematics every 10 ms outer step, as the
co-simulation's SUMO lead with its ballistic update), so no SUMO is needed; with tau = 0
the paper case gives the co-simulation's summary (final gap 0.939 m SMC, 0.940 m LQR).
Metrics: collision (a bumper gap <= 0), impact speed (relative speed at the first substep
in contact) [km/h], minimum gap [m], slip error = the larger of the front and rear mean
relative slip errors over the first emergency phase (analysis.paper_metrics) [%].

    python benchmarks/brake_delay.py [--ego-step 0.001] [--dead-time 0] [--rate-limit 0] [--dead-times]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from aeb.actuator import equivalent_delay_s
from aeb.ego import Ego, peak_torques_of
from aeb.params import ActuatorParams, EgoConfig, SupervisorParams
from aeb.recorder import Recorder
from aeb.switching import MODE_NAMES
from analysis.paper_metrics import paper_summary

OUTER_S = 0.01  # outer (sensor / SUMO) step [s]
LAGS_S = (0.0, 0.02, 0.05, 0.1, 0.15)
#: tau_c of the actuator-state feedback [s]: the applied torque follows the slip controller's
#: torque with 2 ms (unsaturated), well inside the SMC's 5 ms slip loop (1 / (eta a)).
FEEDBACK_TIME_S = 0.002


@dataclass(frozen=True)
class Case:
    """A straight-line rear-end case: the ego and the lead start at ``speed_mps``
    (the lead at ``lead_speed_mps``) ``gap_m`` apart; the lead brakes at ``lead_decel_mps2``."""

    name: str
    speed_mps: float
    lead_speed_mps: float
    gap_m: float
    lead_decel_mps2: float


CASES = {
    "paper": Case("paper", 100 / 3.6, 100 / 3.6, 10.0, 8.0),
    "CCRs50": Case("CCRs50", 50 / 3.6, 0.0, 4.0 * 50 / 3.6, 0.0),
    "CCRs100": Case("CCRs100", 100 / 3.6, 0.0, 4.0 * 100 / 3.6, 0.0),
}


def config(
    controller: str,
    lag_s: float,
    after: bool,
    step_s: float = 1e-3,
    dead_time_s: float = 0.0,
    rate_limit_Nmps: float = 0.0,
    slip_prediction: bool = True,
) -> EgoConfig:
    """The ego with this brake; ``after`` adds the feedback and the reaction distance
    (``slip_prediction``: with the feed-forward and the dead-time predictor)."""
    act = ActuatorParams(
        brake_lag_s=lag_s,
        dead_time_s=dead_time_s,
        torque_rate_limit_Nmps=rate_limit_Nmps,
        feedback_time_s=FEEDBACK_TIME_S if after else 0.0,
        slip_prediction=slip_prediction,
    )
    cfg = EgoConfig(controller=controller, step_s=step_s, actuator=act)
    react = equivalent_delay_s(dead_time_s, lag_s, rate_limit_Nmps, peak_torques_of(cfg)[0]) if after else 0.0
    # before: the controllers as they were, without the stopping brake's slip limit (which engages on a
    # dry road when a lagged brake without feedback drives the slip past 2 lambda*)
    return replace(cfg, supervisor=SupervisorParams(reaction_time_s=react, stop_slip_limit_ratio=2.0 if after else 0.0))


def run(case: Case, cfg: EgoConfig, max_time_s: float = 15.0) -> dict:
    """Run one case; returns the metrics and the per-substep trace (``trace``, a DataFrame)."""
    ego = Ego(cfg, case.speed_mps)
    rec = Recorder()
    a = case.lead_decel_mps2
    t_lead_stop = case.lead_speed_mps / a if a > 0 else 0.0
    rest_since = None
    contact = False
    t = 0.0
    for k in range(int(round(max_time_s / OUTER_S))):
        t = k * OUTER_S
        tau = min(t, t_lead_stop)
        lead_x = case.gap_m + case.lead_speed_mps * tau - 0.5 * a * tau * tau
        lead_v = max(case.lead_speed_mps - a * tau, 0.0)
        gap = ego.advance(OUTER_S, lead_x, lead_v, True, recorder=rec, lead_accel_mps2=-a if lead_v > 0 else 0.0)
        if gap[0] <= 0.0:
            contact = True
            break
        if ego.state.speed_mps[0] == 0.0 and lead_v == 0.0:
            rest_since = t if rest_since is None else rest_since
            if t - rest_since >= 0.5:
                break
        else:
            rest_since = None
    tr = pd.DataFrame({k: np.asarray(c).reshape(len(c), -1)[:, 0] for k, c in rec.columns().items()})
    tr["mode"] = tr["mode"].map(MODE_NAMES)
    gaps = tr["gap_m"].to_numpy()
    hit = np.flatnonzero(gaps <= 0.0)
    impact_kmh = 0.0
    if hit.size:
        j = hit[0]
        impact_kmh = 3.6 * float(tr["ego_speed_mps"].iat[j] - tr["lead_speed_mps"].iat[j])
    s = paper_summary(tr)
    slip = max(s["slip_error_pct_front"], s["slip_error_pct_rear"])
    return {
        "collision": bool(contact or hit.size),
        "impact_kmh": impact_kmh,
        "min_gap_m": float(np.min(gaps)),
        "slip_error_pct": slip,
        "unconverged": int(ego.unconverged_steps[0]),
        "trace": tr,
    }


def table(
    step_s: float = 1e-3, dead_time_s: float = 0.0, rate_limit_Nmps: float = 0.0, cases=tuple(CASES), lags=LAGS_S
) -> pd.DataFrame:
    """The before/after table, one row per case, controller, lag and variant."""
    rows = []
    for name in cases:
        for ctl in ("smc", "lqr"):
            for lag in lags:
                for after in (False, True):
                    r = run(CASES[name], config(ctl, lag, after, step_s, dead_time_s, rate_limit_Nmps))
                    rows.append(
                        {
                            "case": name,
                            "controller": ctl,
                            "lag_ms": round(lag * 1e3),
                            "variant": "after" if after else "before",
                            **{k: v for k, v in r.items() if k != "trace"},
                        }
                    )
    return pd.DataFrame(rows)


DEAD_TIMES_S = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)
DEFAULT_LAG_S, DEFAULT_RATE_NMPS = 0.07, 3.0e4


def dead_time_table(step_s: float = 1e-3, cases=tuple(CASES), dead_times=DEAD_TIMES_S) -> pd.DataFrame:
    """The dead-time table: behind the default lag and rate limit, with the feedback and the reaction
    distance, the slip controllers on the measured (before) and the predicted (after) wheel state."""
    rows = []
    for name in cases:
        for ctl in ("smc", "lqr"):
            for td in dead_times:
                for pred in (False, True):
                    cfg = config(ctl, DEFAULT_LAG_S, True, step_s, td, DEFAULT_RATE_NMPS, slip_prediction=pred)
                    r = run(CASES[name], cfg)
                    rows.append(
                        {
                            "case": name,
                            "controller": ctl,
                            "lag_ms": round(td * 1e3),
                            "variant": "after" if pred else "before",
                            **{k: v for k, v in r.items() if k != "trace"},
                        }
                    )
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame, first: str = "lag ms") -> str:
    """The table as Markdown: one line per case, controller and lag, before | after."""

    def cell(r):
        hit = f"**hit {r.impact_kmh:.1f}**" if r.collision else "clear"
        gap = "-" if r.collision else f"{r.min_gap_m:.2f}"
        slip = "-" if math.isnan(r.slip_error_pct) else f"{r.slip_error_pct:.1f}"
        return f"{hit} | {gap} | {slip}"

    lines = [
        f"| case | ctrl | {first} | before: result, km/h | min gap m | slip err % | after: result, km/h | min gap m | slip err % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (case, ctl, lag), g in df.groupby(["case", "controller", "lag_ms"], sort=False):
        b = g[g.variant == "before"].iloc[0]
        a = g[g.variant == "after"].iloc[0]
        lines.append(f"| {case} | {ctl.upper()} | {lag} | {cell(b)} | {cell(a)} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ego-step", type=float, default=1e-3)
    ap.add_argument("--dead-time", type=float, default=0.0)
    ap.add_argument("--rate-limit", type=float, default=0.0)
    ap.add_argument(
        "--dead-times",
        action="store_true",
        help="the dead-time table (0-300 ms behind the default lag), before and after the predictor",
    )
    args = ap.parse_args(argv)
    if args.dead_times:
        df = dead_time_table(args.ego_step)
        print(
            f"ego step {args.ego_step} s, lag {DEFAULT_LAG_S} s, rate limit {DEFAULT_RATE_NMPS} N m/s, feedback "
            f"tau_c {FEEDBACK_TIME_S} s and reaction distance; before: measured wheel state, after: predicted"
        )
        print(markdown(df, "dead time ms"))
        bad = df[df.unconverged > 0]
        if len(bad):
            print(f"\nNewton solves unconverged in {len(bad)} runs")
        return
    df = table(args.ego_step, args.dead_time, args.rate_limit)
    print(
        f"ego step {args.ego_step} s, dead time {args.dead_time} s, rate limit {args.rate_limit} N m/s, "
        f"feedback tau_c {FEEDBACK_TIME_S} s (after)"
    )
    print(markdown(df))
    bad = df[df.unconverged > 0]
    if len(bad):
        print(f"\nNewton solves unconverged in {len(bad)} runs")


if __name__ == "__main__":
    main()
