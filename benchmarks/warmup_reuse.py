"""Warm-up reuse: N traffic runs with their own warm-ups against N runs from a pool of P warm states.

The shipped ``traffic`` preset (60 s warm-up) with ``duration_s = 30`` (default), seeds
1..N, in one process as a batch would run them (interleaved: fresh seed i, pooled seed i).
Arm "fresh": ``traffic.warmup_pool = 0`` (every run warms up on its own seed); arm "pool":
``traffic.warmup_pool = P`` (P warm states made once, the first time each is needed).

Printed side by side per arm: ego-into-leader and follower-into-ego collision rates and
the near-miss rate (min TTC < 1 s) with Wilson 95 % intervals, the min-gap and
min-follower-gap distributions (mean and quantiles [m]) with two-sample KS p-values
between the arms, hard-braking events per run and the wall time per run [s]. The last
line is JSON.

    python benchmarks/warmup_reuse.py [--n N] [--pool P] [--duration S] [--set key=value ...]

Measured (2-core machine shared with others, N = 120 per arm, P = 8, duration 30 s; 2026-12-13):

                                 fresh (pool 0)        pool 8
    ego into leader              0/120 [0, .031]       0/120 [0, .031]
    follower into ego            0/120 [0, .031]       0/120 [0, .031]
    near miss (min TTC < 1 s)    2/120 [.005, .059]    4/120 [.013, .083]
    min gap mean, q05, q50 [m]   41.8  5.4  38.7       40.0  3.9  37.7     KS p = 0.80
    min follower gap mean, q50   37.0  30.9            39.9  31.8          KS p = 0.13
    min TTC q05, q50 [s]         1.58  5.89            1.20  5.38          KS p = 0.59
    hard-braking events per run  10.97                 11.60
    wall per run [s]             1.53 (median 1.43)    0.98 (median 0.86)  1.56x

No collisions in either arm; the distributions do not differ detectably at N = 120. Note
that 120 pooled samples share 8 warm states: their outcomes are not independent draws of
the warm traffic (the pool's between-state variance is that of 8 states, not 120).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.rates import rate_interval  # noqa: E402

NEAR_MISS_TTC_S = 1.0  # a run is a near miss when its min TTC to the leader is below this [s]
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def summarize(rows: pd.DataFrame) -> dict:
    """Rates with Wilson 95 % intervals and distribution figures of one arm's outcome rows."""
    n = len(rows)
    out: dict = {"runs": n}
    events = {
        "collision": rows["collision"].astype(bool),
        "follower_collision": rows["follower_collision"].astype(bool),
        "near_miss": rows["min_ttc_s"].fillna(np.inf) < NEAR_MISS_TTC_S,
    }
    for name, hit in events.items():
        k = int(hit.sum())
        rate, lo, hi = rate_interval(k, n)
        out[name] = {"k": k, "rate": rate, "low": lo, "high": hi}
    for col in ("min_gap_m", "min_follower_gap_m", "min_ttc_s"):
        x = rows[col].to_numpy(dtype=float)
        x = x[np.isfinite(x)]
        out[col] = {
            "n": int(x.size),
            "mean": float(x.mean()) if x.size else math.nan,
            **{f"q{int(q * 100):02d}": float(np.quantile(x, q)) if x.size else math.nan for q in QUANTILES},
        }
    out["hard_braking_events_per_run"] = float(rows["hard_braking_events"].mean())
    out["wall_s_mean"] = float(rows["wall_time_s"].mean())
    out["wall_s_median"] = float(rows["wall_time_s"].median())
    return out


def ks(a: pd.DataFrame, b: pd.DataFrame, col: str) -> float:
    """Two-sample KS p-value of ``col`` (finite values) between two arms."""
    x, y = (r[col].to_numpy(dtype=float) for r in (a, b))
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    return float(stats.ks_2samp(x, y).pvalue) if x.size and y.size else math.nan


def print_side_by_side(arms: dict[str, dict], pvalues: dict[str, dict[str, float]]) -> None:
    """One column per arm; KS p-values against the first arm."""
    names = list(arms)
    w = 34
    print(f"{'':44}" + "".join(f"{n:>{w}}" for n in names))
    for ev in ("collision", "follower_collision", "near_miss"):
        cells = [f"{a[ev]['k']}/{a['runs']} [{a[ev]['low']:.3f}, {a[ev]['high']:.3f}]" for a in arms.values()]
        label = {"near_miss": f"near miss (min TTC < {NEAR_MISS_TTC_S:g} s)"}.get(ev, ev + " (Wilson 95 %)")
        print(f"{label:44}" + "".join(f"{c:>{w}}" for c in cells))
    for col in ("min_gap_m", "min_follower_gap_m", "min_ttc_s"):
        cells = [
            f"{a[col]['mean']:.2f} ({a[col]['q05']:.2f} {a[col]['q50']:.2f} {a[col]['q95']:.2f}) n={a[col]['n']}"
            for a in arms.values()
        ]
        print(f"{col + ' mean (q05 q50 q95)':44}" + "".join(f"{c:>{w}}" for c in cells))
        ps = [""] + [f"KS p = {pvalues[n][col]:.3f}" for n in names[1:]]
        print(f"{'':44}" + "".join(f"{c:>{w}}" for c in ps))
    for key, fmt in (("hard_braking_events_per_run", "{:.2f}"), ("wall_s_mean", "{:.3f}"), ("wall_s_median", "{:.3f}")):
        print(f"{key:44}" + "".join(f"{fmt.format(a[key]):>{w}}" for a in arms.values()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=120, help="runs per arm (seeds 1..N)")
    ap.add_argument("--pool", type=int, default=8)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    from cosim import bridge
    from cosim.run import run_scenario
    from cosim.scenario import load_scenario

    base = [f"duration_s={args.duration}", *args.overrides]
    run_scenario(load_scenario("traffic", ["duration_s=0.1", "traffic.warmup_s=0"]))  # kernel load, outside
    rows: dict[str, list[dict]] = {"fresh": [], "pool": []}
    t0 = time.perf_counter()
    for seed in range(1, args.n + 1):
        for arm, pool in (("fresh", 0), ("pool", args.pool)):
            sc = load_scenario("traffic", [*base, f"seed={seed}", f"traffic.warmup_pool={pool}"])
            o = run_scenario(sc).outcome
            rows[arm].append(o)
        if seed % 20 == 0:
            print(f"  {seed}/{args.n} seeds, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    frames = {arm: pd.DataFrame(r) for arm, r in rows.items()}
    arms = {arm: summarize(f) for arm, f in frames.items()}
    pvalues = {
        "pool": {c: ks(frames["fresh"], frames["pool"], c) for c in ("min_gap_m", "min_follower_gap_m", "min_ttc_s")}
    }
    print(
        f"traffic preset, duration_s = {args.duration:g}, N = {args.n} per arm, pool P = {args.pool} "
        f"({bridge.warm_states_made()} warm states made); {' '.join(args.overrides)}"
    )
    print_side_by_side(
        {"fresh (pool 0)": arms["fresh"], f"pool {args.pool}": arms["pool"]}, {f"pool {args.pool}": pvalues["pool"]}
    )
    speedup = arms["fresh"]["wall_s_mean"] / arms["pool"]["wall_s_mean"]
    print(f"wall time per run: fresh / pool = {speedup:.2f}x (mean)")
    print(
        json.dumps(
            {
                "benchmark": "warmup_reuse",
                "n": args.n,
                "pool": args.pool,
                "duration_s": args.duration,
                "arms": arms,
                "ks_pvalues": pvalues["pool"],
                "speedup_mean": speedup,
                "warm_states_made": bridge.warm_states_made(),
            }
        )
    )


if __name__ == "__main__":
    main()
