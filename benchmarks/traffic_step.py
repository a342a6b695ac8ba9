"""SUMO step 10 ms against 50 ms and 100 ms for the traffic (the ego at its 1 ms substeps throughout).

The shipped ``traffic`` preset with ``duration_s = 30`` (default) on seeds 1..N for each
``sumo_step_s`` (interleaved per seed), in one process. With a 50 ms SUMO step the ego
advances 50 substeps of 1 ms per SUMO step and its supervisor still decides every 10 ms,
on the leader SUMO reported at the start of the SUMO step. The traffic (warm-up,
arrivals, car following, hard braking) is a different model at another step: the same
seeds do not give the same traffic, only the same distribution if the step does not
matter. Printed side by side: the rates (collision, follower collision, near miss) with
Wilson 95 % intervals, the min-gap distributions with two-sample KS p-values against
10 ms, hard-braking events and the wall time per run [s]. The last line is JSON.

    python benchmarks/traffic_step.py [--n N] [--steps 0.01 0.05 0.1] [--duration S] [--set key=value ...]

Measured (2-core machine shared with others, N = 60, duration 30 s, pool 0; 2026-12-13):

    SUMO step                         10 ms           50 ms           100 ms
    ego into leader              0/60 [0, .060]  0/60 [0, .060]  0/60 [0, .060]
    follower into ego            0/60 [0, .060]  0/60 [0, .060]  0/60 [0, .060]
    near miss (min TTC < 1 s)    2/60 [.009,.114] 0/60 [0, .060] 0/60 [0, .060]
    min gap mean, q05, q50 [m]   38.9 3.6 36.4   40.0 10.4 35.1  40.9 13.4 38.3   KS p .99 / .93
    hard-braking events per run  11.3            11.5            11.4
    wall per run [s]             1.61            0.41 (3.9x)     0.25 (6.3x)

No distribution test tells the steps apart at N = 60, but the close encounters thin out at
the coarser steps (the min-gap q05 and the near misses): a coarser step is a model change,
to be validated on the tail before use. (Before the bridge cleared the ego's place again
after the insertion step, 5 of the 120 coarse-step runs started with the ego inside a car
that had changed lanes into its place during that step.)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
_spec = importlib.util.spec_from_file_location("warmup_reuse", HERE / "warmup_reuse.py")
wr = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(wr)

COLUMNS = ("min_gap_m", "min_follower_gap_m", "min_ttc_s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=60, help="runs per SUMO step (seeds 1..N)")
    ap.add_argument("--steps", type=float, nargs="+", default=[0.01, 0.05, 0.1])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    from cosim.run import run_scenario
    from cosim.scenario import load_scenario

    base = [f"duration_s={args.duration}", *args.overrides]
    run_scenario(load_scenario("traffic", ["duration_s=0.1", "traffic.warmup_s=0"]))  # kernel load, outside
    rows: dict[float, list[dict]] = {s: [] for s in args.steps}
    t0 = time.perf_counter()
    for seed in range(1, args.n + 1):
        for step in args.steps:
            sc = load_scenario("traffic", [*base, f"seed={seed}", f"sumo_step_s={step}"])
            rows[step].append(run_scenario(sc).outcome)
        if seed % 10 == 0:
            print(f"  {seed}/{args.n} seeds, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    frames = {s: pd.DataFrame(r) for s, r in rows.items()}
    ref = args.steps[0]
    names = {s: f"SUMO {s * 1000:g} ms" for s in args.steps}
    arms = {names[s]: wr.summarize(f) for s, f in frames.items()}
    pvalues = {names[s]: {c: wr.ks(frames[ref], frames[s], c) for c in COLUMNS} for s in args.steps[1:]}
    print(
        f"traffic preset, duration_s = {args.duration:g}, N = {args.n} seeds per step, ego_step_s 1 ms; "
        f"KS against {names[ref]}; {' '.join(args.overrides)}"
    )
    wr.print_side_by_side(arms, pvalues)
    speed = {names[s]: arms[names[ref]]["wall_s_mean"] / arms[names[s]]["wall_s_mean"] for s in args.steps}
    print(
        "wall time per run, speed-up against "
        + names[ref]
        + ": "
        + ", ".join(f"{k} {v:.2f}x" for k, v in speed.items())
    )
    print(
        json.dumps(
            {
                "benchmark": "traffic_step",
                "n": args.n,
                "duration_s": args.duration,
                "steps_s": args.steps,
                "arms": arms,
                "ks_pvalues_vs_first": pvalues,
                "speedup_mean": speed,
            }
        )
    )


if __name__ == "__main__":
    main()
