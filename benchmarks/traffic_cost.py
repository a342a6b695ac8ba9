"""What a long traffic run costs per simulated second, with the ego at rest in the middle lane.

The long-run command:  ``aeb-cosim run traffic --set duration_s=D --set ego_set_speed_kmh=0``
(the ``traffic`` preset: 3 lanes, 1800 veh/h per lane, ego stopped at 1000 m in lane 1).
Traffic queues behind the ego back to the road's start; the arrivals that then cannot
enter wait at the start (SUMO's pending insertions) unless the bridge drops them.

Each run is a fresh process (its own libsumo and its own peak memory). For every
duration it prints: the wall and CPU time per simulated second, the wall time per
simulated second in the first and in the last 60 s of the run (flat = it does not grow
with simulated time), the vehicles in SUMO and the pending insertions at the end, the
arrivals the bridge dropped, and the peak resident memory; under each row, the wall time
per simulated second in each sixth of the run.

    python benchmarks/traffic_cost.py [DURATION ...] [--baseline OLD_BRIDGE.py] [--repeats N] [--set key=value ...]

``--baseline`` runs the same durations, interleaved, with another ``cosim/bridge.py``
(for instance ``git show <commit>:cosim/bridge.py > /tmp/old_bridge.py``), so that
before and after are measured side by side on the same machine state. ``--set`` adds
scenario overrides (e.g. ``trace_resolution=ego_step``). ``--repeats N`` runs each case
N times and shows the fastest (a shared machine only ever adds time). Defaults: 60 150 300,
one repeat.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import subprocess
import sys
import time

SEGMENT_S = 10.0  # per-segment timing resolution [s of simulated time]
EDGE_S = 60.0  # "first" and "last" windows [s of simulated time]


def child(duration: float, bridge_file: str | None, overrides: list[str]) -> dict:
    """One run, in this process; returns its measurements."""
    import libsumo

    import cosim.run as run
    from cosim.scenario import load_scenario

    base = run.EgoBridge
    if bridge_file:
        spec = importlib.util.spec_from_file_location("baseline_bridge", bridge_file)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["baseline_bridge"] = mod
        spec.loader.exec_module(mod)
        base = mod.EgoBridge
    marks: list[tuple[float, float]] = []  # (simulated s, wall s) at 0 and every SEGMENT_S
    final: dict = {}
    every = None

    class Timed(base):
        def step(self, *a, **kw):
            nonlocal every
            if not marks:
                marks.append((0.0, time.perf_counter()))  # simulated time 0: the loop's first step
            sur = super().step(*a, **kw)
            every = every or int(round(SEGMENT_S / self.step_s))
            self._k = getattr(self, "_k", 0) + 1
            if self._k % every == 0:
                marks.append((self._k * self.step_s, time.perf_counter()))
                final.update(
                    vehicles=libsumo.vehicle.getIDCount(),
                    pending=len(libsumo.simulation.getPendingVehicles()),
                    rejected=getattr(self, "rejected_arrivals", None),
                )
            return sur

    run.EgoBridge = Timed
    sc = load_scenario("traffic", [f"duration_s={duration}", "ego_set_speed_kmh=0", *overrides])
    t_cpu, t_wall = time.process_time(), time.perf_counter()
    result = run.run_scenario(sc)
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu

    def per_s(t0: float, t1: float) -> float:
        pts = [(s, w) for s, w in marks if t0 - 1e-9 <= s <= t1 + 1e-9]
        return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]) if len(pts) >= 2 else float("nan")

    sim = result.outcome["sim_time_s"]
    edges = [sim * i / 6 for i in range(7)]
    blocks = [per_s(a, b) for a, b in zip(edges, edges[1:])]
    return {
        "blocks": blocks,
        "duration_s": duration,
        "sim_s": sim,
        "wall_s": wall,
        "cpu_s": cpu,
        "first_wall_per_s": per_s(0.0, EDGE_S),
        "last_wall_per_s": per_s(sim - EDGE_S, sim),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "trace_resolution": sc.effective_trace_resolution(),
        **final,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("durations", nargs="*", type=float, default=[60.0, 150.0, 300.0])
    ap.add_argument("--baseline", help="another cosim/bridge.py to measure side by side")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--child", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--bridge", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child, args.bridge, args.overrides)))
        return

    def spawn(duration: float, bridge: str | None) -> dict:
        cmd = [sys.executable, __file__, "--child", str(duration)]
        cmd += ["--bridge", bridge] if bridge else []
        for o in args.overrides:
            cmd += ["--set", o]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        return json.loads(out.strip().splitlines()[-1])

    spawn(0.1, None)  # compiles / loads the ego kernel once, outside the measurements
    variants = [("current", None)] + ([("baseline", args.baseline)] if args.baseline else [])
    print(f"traffic preset, ego_set_speed_kmh=0 {' '.join(args.overrides)}")
    print(
        f"{'sim s':>6} {'bridge':>9} {'wall s':>7} {'wall/sim':>9} {'cpu/sim':>8} {'first 60':>9} {'last 60':>8} "
        f"{'vehicles':>9} {'pending':>8} {'rejected':>9} {'peak MB':>8}  trace"
    )
    for i, d in enumerate(args.durations):
        for name, bridge in variants if i % 2 == 0 else variants[::-1]:  # alternate who goes first
            r = min((spawn(d, bridge) for _ in range(args.repeats)), key=lambda x: x["wall_s"])
            rej = r.get("rejected")
            print(
                f"{r['sim_s']:>6.0f} {name:>9} {r['wall_s']:>7.1f} {r['wall_s'] / r['sim_s']:>9.4f} "
                f"{r['cpu_s'] / r['sim_s']:>8.4f} {r['first_wall_per_s']:>9.4f} {r['last_wall_per_s']:>8.4f} "
                f"{r.get('vehicles', 0):>9d} {r.get('pending', 0):>8d} {'-' if rej is None else rej:>9} "
                f"{r['peak_rss_mb']:>8.0f}  {r['trace_resolution']}"
            )
            print(f"{'':>17}by sixths of the run: " + " ".join(f"{b:.4f}" for b in r["blocks"]), flush=True)


if __name__ == "__main__":
    main()
