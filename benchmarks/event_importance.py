"""Importance sampling over the traffic's events against plain Monte Carlo, on a configuration that
crashes often enough for plain Monte Carlo to count (at least 30 crashes per controller).

Two batches of the same size on the same traffic: plain (the nominal events) and importance-sampled
(the ``[importance]`` proposal below: more and shorter cut-ins, more and harder brakings of the
ego's leader). Per controller it prints the collision rate per million vehicle-km of each, with
95 % intervals, whether the intervals overlap, and the mean weight (1 in expectation).

    python benchmarks/event_importance.py --n 600 --out /tmp/event-is

Figures: docs/rare-events.md.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from analysis.exposure import exposure_rates
from analysis.importance import weighted_rate
from cosim.batch import run_batch
from cosim.batch.config import batch_config_from_dict

SET = {
    "duration_s": 20.0,
    "traffic.warmup_pool": 8,
    "traffic.hard_braking.rate_per_veh_h": 60.0,
    "traffic.cut_ins.rate_per_km": 3.0,
    "traffic.cut_ins.gap_median_m": 6.0,
    "traffic.cut_ins.rel_speed_min_mps": -10.0,
    "traffic.cut_ins.rel_speed_max_mps": -3.0,
}
PROPOSAL = {
    "importance.cut_in_boost_per_km": 3.0,
    "importance.cut_in_gap_median_m": 3.0,
    "importance.hard_braking_boost_per_h": 360.0,
    "importance.hard_braking_decel_tilt": 0.3,
}
CONTROLLERS = ["smc", "lqr", "ttc", "none"]


def batch(name: str, n: int, seed: int, proposal: bool):
    return batch_config_from_dict(
        {
            "name": name,
            "base": "traffic",
            "controllers": CONTROLLERS,
            "n": n,
            "seed": seed,
            "set": {**SET, **(PROPOSAL if proposal else {})},
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=600, help="samples per batch")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("/tmp/event-is"))
    a = ap.parse_args()
    tables = {}
    for label, prop, seed in (("plain", False, a.seed), ("importance", True, a.seed + 1)):
        t0 = time.perf_counter()
        s = run_batch(batch(label, a.n, seed, prop), a.out / label, workers=a.workers, progress=False)
        tables[label] = s.table[s.table["status"] == "ok"]
        print(f"{label}: {len(s.table)} rows in {time.perf_counter() - t0:.0f} s (resumed {s.resumed_rows})")
    print(f"\ncollisions per million vehicle-km, 95 % intervals ({a.n} samples each)")
    print(
        f"{'controller':<10} {'plain: crashes  rate [interval]':<42} {'weighted: crash rows  rate [interval]':<46} "
        "overlap  mean weight"
    )
    for c in CONTROLLERS:
        p = tables["plain"][tables["plain"]["controller"] == c]
        q = tables["importance"][tables["importance"]["controller"] == c]
        rp = exposure_rates(p, events="collision", by=None).iloc[0]
        rq = weighted_rate(q["collision"].astype(float), q["distance_m"] / 1e3, q["weight"], 0.95)
        lo, hi = rq["low"] * 1e6, rq["high"] * 1e6
        overlap = not (hi < rp["ci_low"] or lo > rp["ci_high"])
        w = q["weight"].to_numpy()
        print(
            f"{c:<10} {int(rp['events']):>6}  {rp['rate']:9.0f} [{rp['ci_low']:.0f}, {rp['ci_high']:.0f}]"
            f"{'':<8} {rq['events']:>6}  {rq['rate'] * 1e6:9.0f} [{lo:.0f}, {hi:.0f}]{'':<10} "
            f"{'yes' if overlap else 'NO':<7}  {w.mean():.3f} +- {w.std() / math.sqrt(len(w)):.3f}"
        )


if __name__ == "__main__":
    main()
