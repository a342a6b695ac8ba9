"""What the ego, the bridge and the hard-braking injection add to SUMO's own step in a traffic run.

Per SUMO step of the run phase (the simulated seconds after the warm-up; warm-up, SUMO's
start and the insertion excluded) of :func:`cosim.run.run_scenario` with ``trace=False`` on
the first ``--samples`` samples of ``examples/traffic_mc.toml`` (the shipped ``traffic``
preset, 30 s, flows 900-2100 veh/h/lane, EIDM/IDM/Krauss, hard braking 0-120 per vehicle
hour), one controller: the ratio

    (run-phase wall) / (time inside SUMO's own step, ``_libsumo.simulation_step``)

= (non-SUMO + SUMO) / SUMO per step, on the very same traffic (the goal: <= 1.20).
The time inside the step is taken with ``time.perf_counter`` around the C++ entry point
``libsumo._libsumo.simulation_step``, which ``libsumo.simulationStep`` calls; so whatever
Python the step's wrapper runs counts as overhead. The run-phase wall is the outcome's
``wall_time_s - warmup_wall_s`` (the ego's construction and the outcome's assembly included).

``--code DIR [DIR ...]``: run the measurement with the package code of each checkout in turn
(a child process per checkout and round, ``PYTHONPATH=DIR``, working folder DIR), alternating
over ``--rounds`` rounds, so that old and new code are compared side by side on a machine
whose load drifts. Each child first runs one short run (imports, the ego kernel's cache load)
that is not timed. The last line is one JSON object.

    python benchmarks/traffic_overhead.py --code /work/main . --rounds 3 [--samples 8] [--controller smc]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def measure(config: Path, samples: int, controller: str) -> dict:
    """Run-phase wall [s], SUMO steps and time inside SUMO's step [s] over the first ``samples`` samples."""
    from dataclasses import replace

    import libsumo

    import cosim.bridge as bridge

    try:
        from cosim.batch.config import load_batch_config
    except ImportError:  # a checkout from before the batch package (compared side by side)
        from cosim.batch_config import load_batch_config
    from cosim.run import run_scenario

    cfg = load_batch_config(config, n=max(samples, 1))
    chosen = list(cfg.samples(range(samples)))
    # not timed: imports, the kernel's cache load, libsumo's first start
    run_scenario(replace(chosen[0].scenario, controller=controller, duration_s=1.0), trace=False)
    lib = libsumo._libsumo
    step = lib.simulation_step
    inside = [0.0]
    on = [False]  # only the run phase's steps (after EgoBridge.start)
    start = bridge.EgoBridge.start

    def timed(*a):
        if not on[0]:
            return step(*a)
        t = time.perf_counter()
        r = step(*a)
        inside[0] += time.perf_counter() - t
        return r

    def started(self, *a, **k):
        r = start(self, *a, **k)
        on[0] = True
        return r

    wall = sumo = 0.0
    steps = 0
    per_sample = []
    lib.simulation_step = timed
    bridge.EgoBridge.start = started
    try:
        for s in chosen:
            inside[0] = 0.0
            on[0] = False
            o = run_scenario(replace(s.scenario, controller=controller), trace=False).outcome
            w = o["wall_time_s"] - o["warmup_wall_s"]
            n = int(round(o["sim_time_s"] / s.scenario.sumo_step_s))
            wall += w
            steps += n
            sumo += inside[0]
            per_sample.append(round(w / inside[0], 4))
    finally:
        lib.simulation_step = step
        bridge.EgoBridge.start = start
    return {"wall_s": wall, "sumo_s": sumo, "steps": steps, "ratio": wall / sumo, "per_sample": per_sample}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--code", nargs="*", default=None, help="checkouts to compare (default: this process's import)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--controller", default="smc")
    ap.add_argument("--config", default=str(HERE.parent.parent / "examples" / "traffic_mc.toml"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child or not args.code:
        r = measure(Path(args.config), args.samples, args.controller)
        if not args.child:
            print(
                f"{r['steps']} steps: {r['wall_s'] / r['steps'] * 1e6:.1f} us per step, SUMO's own "
                f"{r['sumo_s'] / r['steps'] * 1e6:.1f} us: x {r['ratio']:.3f}"
            )
        print(json.dumps(r))
        return 0
    dirs = [str(Path(d).resolve()) for d in args.code]
    results: dict[str, list[dict]] = {d: [] for d in dirs}
    for k in range(args.rounds):
        for d in dirs:
            env = dict(os.environ, PYTHONPATH=d)
            out = subprocess.run(
                [
                    sys.executable,
                    str(HERE),
                    "--child",
                    "--samples",
                    str(args.samples),
                    "--controller",
                    args.controller,
                    "--config",
                    args.config,
                ],
                cwd=d,
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
            r = json.loads(out.stdout.strip().splitlines()[-1])
            results[d].append(r)
            sha = subprocess.run(
                ["git", "-C", d, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
            ).stdout.strip()
            print(
                f"round {k + 1} {d} ({sha}): {r['wall_s'] / r['steps'] * 1e6:.1f} us per step, SUMO's own "
                f"{r['sumo_s'] / r['steps'] * 1e6:.1f} us: x {r['ratio']:.3f}",
                flush=True,
            )
    summary = {
        d: {
            "ratio": [round(r["ratio"], 3) for r in rs],
            "non_sumo_us_per_step": [round((r["wall_s"] - r["sumo_s"]) / r["steps"] * 1e6, 1) for r in rs],
            "sumo_us_per_step": [round(r["sumo_s"] / r["steps"] * 1e6, 1) for r in rs],
        }
        for d, rs in results.items()
    }
    print(
        json.dumps({"samples": args.samples, "controller": args.controller, "rounds": args.rounds, "results": summary})
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
