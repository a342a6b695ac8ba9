"""Rates per million vehicle-km from short and long windows of the same traffic: do they agree?

A row's exposure is the distance its ego drove in the measured window (``distance_m``), so a
rate pooled over 30 s windows and one pooled over 120 s windows estimate the same number, if the
exposure is counted right (no warm-up in it, no transient at the ego's start that a short window
over-weights). This runs the shipped traffic batch (``examples/traffic_mc.toml``: flows, car-following
models, hard-braking rates and frictions sampled) twice with the SMC, as ``--n-short`` windows of
30 s and as a quarter as many of 120 s (the same simulated time), and prints, for AEB interventions
(``n_activations``), conflicts (TTC < 1.5 s or DRAC > 3.35 m/s^2) and collisions, the rate per million
vehicle-km of each with its exact 95 % interval, and whether the intervals overlap. The last line is
one JSON object.

    python benchmarks/exposure_windows.py [--n-short 128] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EVENTS = ("n_activations", "conflict", "collision")


def run(duration_s: float, n: int, workers: int, out: Path):
    from cosim.batch import load_batch_config, run_batch

    text = (ROOT / "examples" / "traffic_mc.toml").read_text()
    text = text.replace('controllers = ["smc", "lqr"]', 'controllers = ["smc"]').replace(
        "duration_s = 30.0", f"duration_s = {duration_s}"
    )
    path = out / f"traffic_{int(duration_s)}s.toml"
    path.write_text(text)
    cfg = load_batch_config(path, n=n)
    t0 = time.perf_counter()
    summary = run_batch(cfg, out / f"w{int(duration_s)}", workers=workers, progress=False, force=True)
    return summary.table, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-short", type=int, default=128, help="30 s windows (the 120 s batch has a quarter as many)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from analysis.exposure import exposure_rates

    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        rates = {}
        for duration, n in ((30.0, args.n_short), (120.0, max(1, args.n_short // 4))):
            table, wall = run(duration, n, args.workers, Path(tmp))
            r = exposure_rates(table, events=EVENTS, by=None).set_index("event")
            rates[duration] = r
            km = r["exposure"].iloc[0]
            print(f"{n} windows of {duration:g} s: {km:.1f} vehicle-km, {wall:.0f} s wall", flush=True)
        for e in EVENTS:
            a, b = rates[30.0].loc[e], rates[120.0].loc[e]
            overlap = a.ci_low <= b.ci_high and b.ci_low <= a.ci_high
            print(
                f"{e}: 30 s {a.rate:,.0f} [{a.ci_low:,.0f}, {a.ci_high:,.0f}] ({a.events}) | "
                f"120 s {b.rate:,.0f} [{b.ci_low:,.0f}, {b.ci_high:,.0f}] ({b.events}) per million veh-km: "
                f"{'agree' if overlap else 'DISAGREE'}"
            )
            result[e] = {
                "30s": [a.rate, a.ci_low, a.ci_high, int(a.events)],
                "120s": [b.rate, b.ci_low, b.ci_high, int(b.events)],
                "overlap": bool(overlap),
            }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
