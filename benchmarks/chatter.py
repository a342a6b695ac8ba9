"""Mode chatter after re-engagement: what the supervisor's timing options change.

Runs the paper scenario and Euro NCAP CCRm at 70 km/h (target 20 km/h) through SUMO,
with SMC and LQR, at ego steps of 1 ms and 0.1 ms, for each supervisor option, and
prints per run: switches per second over the intervention (and from t2 on), torque jumps per second,
jerk RMS, the largest drive torque during the intervention, the shortest brake
release, the desired-speed offset V_desired - V at the releases, final gap, t1, t2
(definitions in :mod:`analysis.chatter`).

    python benchmarks/chatter.py            # everything (about 3 min on 2 cores)
    python benchmarks/chatter.py --quick    # 1 ms only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # measure this checkout's code

import pandas as pd  # noqa: E402

from analysis.chatter import chatter_metrics  # noqa: E402
from analysis.paper_metrics import release_and_reengage  # noqa: E402
from cosim.run import run_scenario  # noqa: E402
from cosim.scenario import SupervisorSpec, load_scenario  # noqa: E402

#: The supervisor options compared: (label, [supervisor] fields).
OPTIONS = (
    ("paper (every step)", SupervisorSpec.PAPER),
    ("10 ms sample", {**SupervisorSpec.PAPER, "sample_time_s": 0.01}),
    ("10 ms + 0.5 m hyst.", {**SupervisorSpec.PAPER, "sample_time_s": 0.01, "release_hysteresis_m": 0.5}),
    ("10 ms + 0.1 s dwell", {**SupervisorSpec.PAPER, "sample_time_s": 0.01, "min_dwell_s": 0.1}),
    ("default (all + 1 s no-drive)", {}),
)
SCENARIOS = (("paper", "paper", ()), ("CCRm 70", "ccrm", ("ego_speed_kmh=70",)))


def measure(preset: str, overrides: tuple[str, ...], sup: dict, controller: str, step_s: float) -> dict:
    """One run's chatter metrics plus final gap, t1 and t2."""
    fields = {**SupervisorSpec().__dict__, **sup}
    sets = (
        list(overrides)
        + [f"supervisor.{k}={v!r}" for k, v in fields.items()]
        + [f"ego_step_s={step_s!r}", f"controller={controller}"]
    )
    sc = load_scenario(preset, sets)
    res = run_scenario(sc)
    t1, t2 = release_and_reengage(res.trace)
    after = chatter_metrics(res.trace[res.trace["time_s"] >= t2])["switches_per_s"] if t2 == t2 else float("nan")
    return {
        **chatter_metrics(res.trace),
        "switches_per_s_after_t2": after,
        "final_gap_m": res.outcome["final_gap_m"],
        "collision": res.outcome["collision"],
        "t1_s": t1,
        "t2_s": t2,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="ego step 1 ms only")
    args = ap.parse_args()
    steps = (1e-3,) if args.quick else (1e-3, 1e-4)
    rows = []
    for scen, preset, overrides in SCENARIOS:
        for label, sup in OPTIONS:
            for controller in ("smc", "lqr"):
                for step in steps:
                    m = measure(preset, overrides, sup, controller, step)
                    rows.append({"scenario": scen, "option": label, "ctrl": controller, "step_ms": step * 1e3, **m})
                    print(
                        f"{scen:8s} {label:28s} {controller} {step * 1e3:4.1f} ms: {m['switches_per_s']:7.1f} sw/s",
                        file=sys.stderr,
                        flush=True,
                    )
    df = pd.DataFrame(rows)
    cols = [
        "scenario",
        "option",
        "ctrl",
        "step_ms",
        "switches",
        "switches_per_s",
        "max_switches_1s",
        "switches_per_s_after_t2",
        "torque_jumps_per_s",
        "jerk_rms_mps3",
        "max_drive_Nm",
        "min_release_s",
        "vd_offset_min_mps",
        "vd_offset_max_mps",
        "final_gap_m",
        "t1_s",
        "t2_s",
    ]
    with pd.option_context("display.width", 250, "display.max_columns", 30, "display.max_rows", 200):
        print(df[cols].to_string(index=False, float_format=lambda x: f"{x:.3f}"))


if __name__ == "__main__":
    main()
