"""How fast the brake reaches full braking behind a dead time: from the end of the dead time to 90 % of D g.

The ego of Table 1 at 100 km/h on a dry road (D = 0.9) is told to brake at t = 0 (a standing
target 150 m ahead with a 150 m margin: EMERGENCY from the first sample, and the paper's
rule holds it to 4 m/s). Measured: the first time the car's deceleration reaches 0.9 D g,
minus the dead time (round(Td / h) ego steps), for

- dead times 0, 20, 50, 100, 200, 300 ms,
- the dead time alone, and with the hydraulic brake's lag and rate limit (70 ms, 30 kN m/s,
  :data:`aeb.actuator.HYDRAULIC_BRAKE`),
- both slip controllers with the actuator-state feedback (tau_c = 2 ms), ``before``: acting on
  the measured wheel state (``ActuatorParams.slip_prediction = False``), ``after``: with the
  feed-forward and the dead-time predictor (:mod:`aeb.slip_predictor`),
- ego steps 1 ms and 0.1 ms.

Second table: how much farther the full ego travels than the point mass of
:mod:`aeb.point_mass` (same supervisor and chain, no slip build-up) before it slows to 5 m/s:
the slip build-up's cost in distance, the band of the point-mass check.

Beside each: the brake chain's own response, the time from the end of the dead time until a
step command to both axles' peak torques (:func:`aeb.ego.peak_torques_of`) has brought their
applied sum to 90 % (0 without lag and rate limit). The goal is that response plus at most
20 ms (the feedback may command above the target while the lag builds, so it can be faster).

    python benchmarks/brake_rise.py [--steps 0.001 0.0001] [--max-time 3]
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pandas as pd

from aeb.actuator import BrakeActuator, dead_steps_of
from aeb.ego import Ego, peak_torques_of
from aeb.params import ActuatorParams, EgoConfig, SupervisorParams
from aeb.point_mass import run_point_mass
from aeb.recorder import Recorder
from aeb.switching import EMERGENCY

SPEED_MPS = 100 / 3.6
DEAD_TIMES_S = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)
LAG_S, RATE_NMPS = 0.07, 3.0e4
FEEDBACK_TIME_S = 0.002
GOAL_MARGIN_S = 0.02
OUTER_S = 0.01
TARGET_M = 150.0  # the standing target's rear bumper [m]
END_SPEED_MPS = 5.0  # the distance comparison ends here (above the stopping brake's speeds)


def config(controller: str, dead_time_s: float, with_lag: bool, after: bool, step_s: float) -> EgoConfig:
    act = ActuatorParams(
        dead_time_s=dead_time_s,
        brake_lag_s=LAG_S if with_lag else 0.0,
        torque_rate_limit_Nmps=RATE_NMPS if with_lag else 0.0,
        feedback_time_s=FEEDBACK_TIME_S,
        slip_prediction=after,
    )
    return EgoConfig(controller=controller, step_s=step_s, actuator=act, supervisor=SupervisorParams(margin_m=150.0))


def chain_response_s(cfg: EgoConfig) -> float:
    """From the end of the dead time to 90 % of the summed peak torques, for a step command of them [s]."""
    act, h = cfg.actuator, cfg.step_s
    peak = np.array([peak_torques_of(cfg)])
    chain = BrakeActuator(0.0, act.torque_rate_limit_Nmps, act.brake_lag_s, 1, h)
    for k in range(int(round(5.0 / h))):
        if chain.apply(peak)[0].sum() >= 0.9 * peak.sum():
            return (k + 1) * h if (act.brake_lag_s > 0 or act.torque_rate_limit_Nmps > 0) else 0.0
    return math.inf


def rise_s(cfg: EgoConfig, max_time_s: float = 3.0) -> dict:
    """From the end of the dead time after the first EMERGENCY command to 90 % of D g [s] (inf: not
    within ``max_time_s``)."""
    ego = Ego(cfg, SPEED_MPS)
    h = cfg.step_s
    target = 0.9 * cfg.tyre.D * cfg.vehicle.g_mps2
    rec = Recorder()
    for _ in range(int(round(max_time_s / OUTER_S))):
        ego.advance(OUTER_S, TARGET_M, 0.0, True, recorder=rec)
        if -ego.last_accel_mps2[0] >= target:
            break
    cols = rec.columns()
    acc = np.asarray(cols["ego_accel_mps2"]).reshape(-1)
    mode = np.asarray(cols["mode"]).reshape(-1)
    t = np.asarray(cols["time_s"]).reshape(-1)
    k0 = int(np.flatnonzero(mode == EMERGENCY)[0])
    hit = np.flatnonzero(-acc >= target)
    if not hit.size:
        return {"rise_s": math.inf, "first_emergency_s": t[k0]}
    td = dead_steps_of(cfg.actuator.dead_time_s, h) * h
    # row k is the step from t[k] to t[k] + h; the command of row k0 acts from t[k0] + Td
    return {"rise_s": (t[hit[0]] + h) - (t[k0] + td), "first_emergency_s": t[k0]}


def distance_lost_m(cfg: EgoConfig, end_speed_mps: float = END_SPEED_MPS) -> float:
    """How much farther the full ego travels than the point mass (:func:`aeb.point_mass.run_point_mass`:
    the same supervisor and brake chain, the tyre at its peak as soon as the brake gives the torque)
    before its speed first falls to ``end_speed_mps`` [m]: the slip build-up's cost in distance."""
    ego = Ego(cfg, SPEED_MPS)
    n = int(round(8.0 / OUTER_S))
    x_full = math.nan
    for _ in range(n):
        x0, v0 = float(ego.state.position_m[0]), float(ego.state.speed_mps[0])
        ego.advance(OUTER_S, TARGET_M, 0.0, True)
        v1 = float(ego.state.speed_mps[0])
        if v1 <= end_speed_mps:  # linear in speed within the outer step
            x1 = float(ego.state.position_m[0])
            x_full = x0 + (x1 - x0) * (v0 - end_speed_mps) / (v0 - v1)
            break
    pm = run_point_mass(
        cfg, np.full(n, TARGET_M), np.zeros(n), np.zeros(n), OUTER_S, SPEED_MPS, threat_rule=False, trace=True
    ).trace
    gap, v = pm.gap_m.to_numpy(), pm.speed_mps.to_numpy()
    k = int(np.flatnonzero(v <= end_speed_mps)[0])
    x_pm = (TARGET_M - gap[k - 1]) + (gap[k - 1] - gap[k]) * (v[k - 1] - end_speed_mps) / (v[k - 1] - v[k])
    return x_full - x_pm


def table(steps=(1e-3, 1e-4), dead_times=DEAD_TIMES_S, max_time_s: float = 3.0) -> pd.DataFrame:
    rows = []
    for h in steps:
        for with_lag in (False, True):
            for td in dead_times:
                for ctl in ("smc", "lqr"):
                    for after in (False, True):
                        cfg = config(ctl, td, with_lag, after, h)
                        r = rise_s(cfg, max_time_s)
                        rows.append(
                            {
                                "step_ms": h * 1e3,
                                "brake": "dead time, lag, rate limit" if with_lag else "dead time",
                                "dead_ms": round(td * 1e3),
                                "controller": ctl,
                                "variant": "after" if after else "before",
                                "rise_ms": r["rise_s"] * 1e3,
                                "chain_ms": chain_response_s(cfg) * 1e3,
                                "distance_lost_m": distance_lost_m(cfg),
                            }
                        )
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame) -> str:
    def ms(x):
        return "never" if not math.isfinite(x) else f"{x:.0f}"

    steps = sorted(df.step_ms.unique(), reverse=True)
    head = " | ".join(f"{c} {v} {s:g} ms" for c in ("SMC", "LQR") for v in ("before", "after") for s in steps)
    lines = [f"| brake | dead time ms | chain alone ms | goal ms | {head} |", "|---" * (4 + 4 * len(steps)) + "|"]
    for (brake, td), g in df.groupby(["brake", "dead_ms"], sort=False):
        chain = g.chain_ms.iloc[0]
        cells = []
        for c in ("smc", "lqr"):
            for v in ("before", "after"):
                for s in steps:
                    r = g[(g.controller == c) & (g.variant == v) & (g.step_ms == s)]
                    cells.append(ms(r.rise_ms.iloc[0]) if len(r) else "-")
        lines.append(f"| {brake} | {td} | {ms(chain)} | {ms(chain + GOAL_MARGIN_S * 1e3)} | {' | '.join(cells)} |")
    return "\n".join(lines)


def distance_markdown(df: pd.DataFrame) -> str:
    """The distance lost against the point mass [m], after (with the predictor) and before."""
    steps = sorted(df.step_ms.unique(), reverse=True)
    head = " | ".join(f"{c} {v} {s:g} ms" for c in ("SMC", "LQR") for v in ("before", "after") for s in steps)
    lines = [f"| brake | dead time ms | {head} |", "|---" * (2 + 4 * len(steps)) + "|"]
    for (brake, td), g in df.groupby(["brake", "dead_ms"], sort=False):
        cells = []
        for c in ("smc", "lqr"):
            for v in ("before", "after"):
                for s in steps:
                    r = g[(g.controller == c) & (g.variant == v) & (g.step_ms == s)]
                    cells.append(f"{r.distance_lost_m.iloc[0]:.2f}" if len(r) else "-")
        lines.append(f"| {brake} | {td} | {' | '.join(cells)} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=float, nargs="+", default=[1e-3, 1e-4])
    ap.add_argument("--max-time", type=float, default=3.0)
    args = ap.parse_args(argv)
    df = table(tuple(args.steps), max_time_s=args.max_time)
    print(markdown(df))
    print()
    print(distance_markdown(df))


if __name__ == "__main__":
    main()
