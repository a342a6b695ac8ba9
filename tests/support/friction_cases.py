"""Friction cases: CCRs 50 km/h on each road, the controller believing the
road's friction or a higher one, both slip controllers, both brake configurations.

Each cell: collision, impact speed [km/h] (bold) or "no" / minimum gap [m] / largest slip in
EMERGENCY / largest slip in STOPPING [-] ("-": the mode never ran). "default" is the presets'
supervisor timing and hydraulic brake; "instantaneous" the paper's supervisor and brake
(``SupervisorSpec.PAPER`` and ``ActuatorSpec.PAPER`` as overrides). Through SUMO, 40 s allowed.

    python benchmarks/friction_cases.py [--ego-step 0.001]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from aeb.switching import EMERGENCY, MODE_NAMES, STOPPING
from cosim.run import run_scenario
from cosim.scenario import ActuatorSpec, SupervisorSpec, load_scenario

#: (road, what the controller believes) in the table's order
CASES = (
    ("dry", "same"),
    ("wet", "same"),
    ("wet", "dry"),
    ("snow", "same"),
    ("snow", "dry"),
    ("ice", "same"),
    ("ice", "dry"),
)
INSTANTANEOUS = [f"actuator.{k}={v!r}" for k, v in ActuatorSpec.PAPER.items()] + [
    f"supervisor.{k}={v!r}" for k, v in SupervisorSpec.PAPER.items()
]


def friction_case(
    road: str,
    believed: str,
    controller: str,
    instantaneous: bool,
    ego_step_s: float = 1e-3,
    ego_speed_kmh: float = 50.0,
) -> dict:
    """One CCRs run; returns the outcome's collision and impact speed [km/h], the minimum gap [m],
    the largest slip over both axles in EMERGENCY and in STOPPING [-] (NaN: mode never ran) and the trace."""
    over = [
        f"road_friction={road!r}",
        f"assumed_friction={believed!r}",
        "duration_s=40.0",
        f"ego_step_s={ego_step_s!r}",
        f"ego_speed_kmh={ego_speed_kmh!r}",
        "trace_resolution='ego_step'",
    ]
    if instantaneous:
        over += INSTANTANEOUS
    sc = replace(load_scenario("ccrs", over), controller=controller)
    res = run_scenario(sc)
    tr, o = res.trace, res.outcome
    slip = np.maximum(tr["slip_front"].to_numpy(), tr["slip_rear"].to_numpy())
    mode = tr["mode"].astype(str).to_numpy()  # the trace's mode is a name (aeb.switching.MODE_NAMES)
    is_em = mode == MODE_NAMES[EMERGENCY]
    is_st = mode == MODE_NAMES[STOPPING]
    return {
        "collision": bool(o["collision"]),
        "impact_speed_kmh": o["impact_speed_kmh"],
        "min_gap_m": o["min_gap_m"],
        "max_slip_emergency": float(slip[is_em].max()) if is_em.any() else math.nan,
        "max_slip_stopping": float(slip[is_st].max()) if is_st.any() else math.nan,
        "trace": tr,
        "outcome": o,
    }


def cell(r: dict) -> str:
    def s(x):
        return "-" if not np.isfinite(x) else f"{x:.2f}"

    head = f"**{r['impact_speed_kmh']:.1f}** / -" if r["collision"] else f"no / {r['min_gap_m']:.2f}"
    return f"{head} / {s(r['max_slip_emergency'])} / {s(r['max_slip_stopping'])}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ego-step", type=float, default=1e-3)
    a = ap.parse_args(argv)
    print("| road | controller believes | ctrl | default | instantaneous |")
    print("|---|---|---|---|---|")
    for road, believed in CASES:
        for k, ctrl in enumerate(("smc", "lqr")):
            cells = [cell(friction_case(road, believed, ctrl, inst, a.ego_step)) for inst in (False, True)]
            lead = f"| {road} | {believed} |" if k == 0 else "| | |"
            print(f"{lead} {ctrl.upper()} | {cells[0]} | {cells[1]} |", flush=True)


if __name__ == "__main__":
    main()
