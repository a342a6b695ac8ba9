"""The ego kernel's own speed, of two checkouts side by side: :meth:`Ego.advance` and :meth:`Ego.advance_one`.

SUMO's step dominates a batch's wall time and its noise; this isolates the part of the
time that is the ego's. Each child process (``PYTHONPATH=DIR``, one checkout) times, after
an untimed warm-up, the best of ``--repeats`` runs of

- ``advance``: a batch of 64 egos (both controllers, alternating, with the realistic brake
  chain and sensor latency) closing on a leader that brakes at 6 m/s^2, 300 SUMO steps of 10 ms;
- ``advance_one``: one ego (SMC, realistic chain) through the same 300 steps, ten times.

The checkouts alternate over ``--rounds`` rounds; the best time per checkout over all rounds
is compared (a best-of on a noisy machine measures the code, not the load). The last line is
one JSON object.

    python benchmarks/ego_kernel.py --code /tmp/old . --rounds 5
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CHILD = """
import json, sys, time
import numpy as np
from aeb.ego import Ego
from aeb.params import ActuatorParams, EgoConfig, SensorParams

repeats = int(sys.argv[1])
act = ActuatorParams(dead_time_s=0.02, brake_lag_s=0.07, torque_rate_limit_Nmps=3.0e4)  # the realistic chain
cfgs = [EgoConfig(controller=c, actuator=act, sensor=SensorParams(latency_s=0.03)) for c in ("smc", "lqr")]
dt, steps = 0.01, 300


def lead(t):
    v = max(20.0 - 6.0 * max(t - 0.5, 0.0), 0.0)
    return 40.0 + 20.0 * t - (3.0 * max(t - 0.5, 0.0) ** 2 if v > 0 else 0.0), v


def batch():
    n = 64
    ego = Ego(cfgs[0], np.full(n, 25.0))
    for i in range(n):
        ego.reset_vehicle(i, cfgs[i % 2], 25.0, 0.0)
    t0 = time.perf_counter()
    for k in range(steps):
        x, v = lead(k * dt)
        ego.advance(dt, np.full(n, x), np.full(n, v), np.ones(n, bool), lead_accel_mps2=np.zeros(n))
    return time.perf_counter() - t0


def one():
    t0 = time.perf_counter()
    for _ in range(10):
        ego = Ego(cfgs[0], 25.0)
        for k in range(steps):
            x, v = lead(k * dt)
            ego.advance_one(dt, x, v, True)
    return time.perf_counter() - t0


batch(), one()  # warm: the kernel's cache, the gain schedule
print(json.dumps({"advance": min(batch() for _ in range(repeats)), "advance_one": min(one() for _ in range(repeats))}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--code", nargs=2, required=True, metavar="DIR", help="the reference checkout, then the measured one"
    )
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per child (its best counts)")
    args = ap.parse_args()
    dirs = [str(Path(d).resolve()) for d in args.code]
    best: dict[str, dict[str, float]] = {d: {} for d in dirs}
    for r in range(args.rounds):
        for d in dirs if r % 2 == 0 else dirs[::-1]:
            env = dict(os.environ, PYTHONPATH=d)
            out = subprocess.run(
                [sys.executable, "-c", CHILD, str(args.repeats)], env=env, cwd=d, capture_output=True, text=True
            )
            if out.returncode != 0:
                print(out.stderr, file=sys.stderr)
                return 1
            res = json.loads(out.stdout.strip().splitlines()[-1])
            for k, v in res.items():
                best[d][k] = min(best[d].get(k, float("inf")), v)
            print(f"round {r + 1}: {d}: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in res.items()), flush=True)
    ratio = {k: best[dirs[1]][k] / best[dirs[0]][k] for k in best[dirs[0]]}
    for k, v in ratio.items():
        print(
            f"{k}: best {best[dirs[0]][k] * 1e3:.1f} ms / {best[dirs[1]][k] * 1e3:.1f} ms; {dirs[1]} / {dirs[0]} = {v:.3f}"
        )
    print(json.dumps({"best_s": best, "ratio": ratio}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
