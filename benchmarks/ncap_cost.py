"""What one Euro NCAP test costs, against a bare SUMO run of the same vehicles.

Three runs of CCRs-50 (same road, same two vehicles, same number of 10 ms SUMO steps),
interleaved and repeated so that the shared machine's noise hits all alike:

* bare SUMO: SUMO moves both cars itself, no Python per step;
* bridge only: the two-way bridge with a kinematic Python ego (moveToXY + setSpeed and
  the leader/follower read-back every step), no AEB;
* full test: ``cosim.run.run_ncap_test`` (bridge + ego plant + AEB at 1 ms substeps +
  per-substep log + outcome).

Prints the best-of wall times and the ratios to bare SUMO.

    python benchmarks/ncap_cost.py [repeats]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import libsumo
import numpy as np

from cosim.bridge import EgoBridge
from cosim.ncap import NcapTest
from cosim.network import STRAIGHT_NET
from cosim.run import run_ncap_test

TEST = NcapTest("CCRs", 50.0)


def full_test() -> tuple[float, int]:
    t = time.perf_counter()
    row = run_ncap_test(TEST, "smc")
    return time.perf_counter() - t, int(round(row["sim_time_s"] / 0.01))


def bare_sumo(steps: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        routes = Path(tmp) / "r.rou.xml"
        gap = TEST.initial_gap_m
        routes.write_text(
            '<routes><route id="r" edges="road"/>'
            f'<vehicle id="lead" route="r" depart="0" departPos="{100 + gap + 4.5}" departSpeed="0"/>'
            f'<vehicle id="ego" route="r" depart="0" departPos="100" departSpeed="{50 / 3.6}"/></routes>'
        )
        t = time.perf_counter()
        libsumo.start(
            [
                "sumo",
                "-n",
                str(STRAIGHT_NET),
                "-r",
                str(routes),
                "--step-length",
                "0.01",
                "--step-method.ballistic",
                "true",
                "--no-step-log",
                "true",
                "--no-warnings",
                "true",
            ]
        )
        for _ in range(steps):
            libsumo.simulationStep()
        libsumo.close()
        return time.perf_counter() - t


def bridge_only(steps: int) -> float:
    t = time.perf_counter()
    v0 = 50 / 3.6
    with EgoBridge(
        road="straight",
        step_s=0.01,
        seed=0,
        rng=np.random.default_rng(0),
        ego_lane=0,
        ego_front_m=100.0,
        ego_speed_mps=v0,
        lead=(100.0 + TEST.initial_gap_m, 0.0, 4.5),
    ) as b:
        b.start()
        x, v = 100.0, v0
        for _ in range(steps):
            v_new = max(v - 3.0 * 0.01, 0.0)
            x += 0.01 * (v + v_new) / 2
            v = v_new
            b.step(x, v, 0.0)
    return time.perf_counter() - t


def main() -> None:
    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    full_test()  # warm-up: numba kernels, imports
    results = {"bare SUMO": [], "bridge only": [], "full NCAP test": []}
    steps = 0
    for _ in range(repeats):
        wall, steps = full_test()
        results["full NCAP test"].append(wall)
        results["bare SUMO"].append(bare_sumo(steps))
        results["bridge only"].append(bridge_only(steps))
    base = min(results["bare SUMO"])
    print(f"CCRs-50, {steps} SUMO steps of 10 ms ({steps * 0.01:.2f} s simulated), best of {repeats}")
    print(f"{'run':<16} {'wall s':>8} {'ms/SUMO step':>13} {'x bare SUMO':>12}")
    for name, walls in results.items():
        w = min(walls)
        print(f"{name:<16} {w:>8.3f} {w / steps * 1e3:>13.3f} {w / base:>12.1f}")


if __name__ == "__main__":
    main()
