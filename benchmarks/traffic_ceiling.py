"""The most a traffic batch could gain over the naive loop, from what its runs must pay.

A batched traffic run (``aeb-cosim batch examples/traffic_mc.toml``) cannot avoid:

- SUMO's own steps of its 30 simulated seconds, paid once for all of a sample's controllers
  while their egos agree (:func:`cosim.run.run_controllers`) and once per controller after;
- its share of the warm-ups its batch makes (one per traffic configuration and pool index,
  ``traffic.warmup_pool``; for the whole example, not only the samples measured here) and
  of its sample's SUMO start from a warm state (paid once for the sample's controllers);
- the ego model at its 1 ms substeps (``Ego.advance_one``) and the TraCI calls of the
  two-way bridge and the hard-braking injection (move the ego, read its leader and follower,
  insert arrivals, brake vehicles), shared as SUMO's steps are.

This script measures each of these on the same sampled scenarios, in one process, beside the
naive loop (``run_scenario`` in a loop, each run with its own warm-up and its per-step log,
as ``benchmarks/batch_throughput.py`` times it, in two windows, before and after), and gives
the batched/naive ratio a batch would reach if it paid nothing else: no Python between the
calls, no row writing, no idle core, and every core as fast as one core alone
(``ceiling_sumo``: SUMO's part alone; ``ceiling``: with the ego and the TraCI calls).

How: the C++ entry points of libsumo (``libsumo._libsumo``: ``simulation_step`` and every
``vehicle_*``, ``simulation_*``, ``lane_*`` call) and ``Ego.advance_one`` are wrapped with
``time.perf_counter`` during the run phase (after ``EgoBridge.start``) of each (sample,
controller) run alone, from the example's pool of warm states; the warm-ups
(``cosim.bridge.make_warm_state``) are timed apart. The wrappers' own cost lands in the
part this script leaves out. Which steps a sample's controllers share comes from
:func:`cosim.run.run_controllers` on the same samples (its ``shared_until_s``), without wrappers.
The last line is one JSON object.

    python benchmarks/traffic_ceiling.py [--samples 16] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
EXAMPLES = HERE.parent / "examples"


class _Clock:
    """Time inside the wrapped calls of a run's run phase, per SUMO step (cumulative)."""

    def __init__(self) -> None:
        self.warmups: list[float] = []  # each warm-up's wall time [s]
        self.reset()

    def reset(self) -> None:
        """Before a run: nothing timed yet, and not in its run phase."""
        self.on = False
        self.sumo = self.traci = self.ego = 0.0
        self.at_step: list[tuple[float, float]] = []  # (SUMO, TraCI) totals after each step


def _install(clock: _Clock):
    """Wrap libsumo's C++ calls, Ego.advance_one and make_warm_state; returns an undo function."""
    import libsumo

    import aeb.ego as ego_mod
    import cosim.bridge as bridge

    lib = libsumo._libsumo
    saved: list[tuple[object, str, object]] = []
    perf = time.perf_counter

    def patch(owner, name, new):
        saved.append((owner, name, getattr(owner, name)))
        setattr(owner, name, new)

    step = lib.simulation_step

    def timed_step(*a):
        if not clock.on:
            return step(*a)
        t = perf()
        r = step(*a)
        clock.sumo += perf() - t
        clock.at_step.append((clock.sumo, clock.traci))
        return r

    patch(lib, "simulation_step", timed_step)

    def traci(f):
        def timed(*a, **kw):
            if not clock.on:
                return f(*a, **kw)
            t = perf()
            r = f(*a, **kw)
            clock.traci += perf() - t
            return r

        return timed

    for name in dir(lib):
        if (
            name.startswith(("vehicle_", "simulation_", "lane_"))
            and name != "simulation_step"
            and callable(getattr(lib, name))
            and not name.startswith(("simulation_start", "simulation_close", "simulation_load"))
        ):
            patch(lib, name, traci(getattr(lib, name)))

    advance_one = ego_mod.Ego.advance_one

    def timed_advance(self, *a):
        t = perf()
        r = advance_one(self, *a)
        clock.ego += perf() - t
        return r

    patch(ego_mod.Ego, "advance_one", timed_advance)
    make = bridge.make_warm_state

    def timed_make(*a, **k):
        was, clock.on = clock.on, False
        t = perf()
        try:
            return make(*a, **k)
        finally:
            clock.warmups.append(perf() - t)
            clock.on = was

    patch(bridge, "make_warm_state", timed_make)
    start = bridge.EgoBridge.start

    def started(self, *a, **k):
        r = start(self, *a, **k)
        clock.on = True
        return r

    patch(bridge.EgoBridge, "start", started)

    def undo():
        for owner, name, old in reversed(saved):
            setattr(owner, name, old)

    return undo


def measure(config: Path, start: int, stop: int) -> dict:
    """The batch's parts [s], summed over the runs of samples ``start`` .. ``stop`` - 1 of ``config``
    (see the module's text), and the warm-ups' times."""
    import cosim.bridge as bridge
    from cosim.batch.config import load_batch_config
    from cosim.run import run_controllers, run_scenario

    cfg = load_batch_config(config, n=max(stop, 1))
    scens = [s.scenario for s in cfg.samples(range(start, stop))]
    ctrls = tuple(cfg.controllers)
    # which SUMO steps a sample's controllers share (no wrappers: a fork inside)
    shared_steps = []
    for sc in scens:
        res = run_controllers(sc, ctrls)
        shared_steps.append(int(round(min(r.shared_until_s for r in res) / sc.sumo_step_s)))

    clock = _Clock()
    undo = _install(clock)
    sums = {"sumo_s": 0.0, "traci_s": 0.0, "ego_s": 0.0, "start_s": 0.0}
    try:
        run_scenario(replace(scens[0], controller=ctrls[0], duration_s=1.0), trace=False)  # not timed: imports
        bridge.clear_warm_cache()
        clock.warmups.clear()
        for sc, n_shared in zip(scens, shared_steps):
            starts = []
            for i, c in enumerate(ctrls):
                clock.reset()
                n_made = len(clock.warmups)
                o = run_scenario(replace(sc, controller=c), trace=False).outcome
                starts.append(o["warmup_wall_s"] - sum(clock.warmups[n_made:]))
                sumo, traci = clock.sumo, clock.traci
                if i > 0 and n_shared > 0:  # the steps this run shared with the first controller's
                    s_sh, t_sh = clock.at_step[min(n_shared, len(clock.at_step)) - 1]
                    sumo, traci = sumo - s_sh, traci - t_sh
                sums["sumo_s"] += sumo
                sums["traci_s"] += traci
                sums["ego_s"] += clock.ego
            sums["start_s"] += min(starts)  # one start per sample
    finally:
        undo()
    return {
        **sums,
        "runs": len(scens) * len(ctrls),
        "controllers": len(ctrls),
        "shared": [n / round(sc.duration_s / sc.sumo_step_s) for n, sc in zip(shared_steps, scens)],
        "warmups": list(clock.warmups),
    }


def _children(config: str, bounds: list[tuple[int, int]], preload) -> list[dict]:
    """:func:`measure` of each (start, stop) in a child process of its own, all at once, with ``preload``."""
    import subprocess

    from cosim.batch.allocator import worker_environment

    with worker_environment(preload):
        procs = [
            subprocess.Popen(
                [sys.executable, __file__, "--measure-child", str(a), str(b), "--config", config],
                stdout=subprocess.PIPE,
                text=True,
            )
            for a, b in bounds
        ]
    outs = []
    for p in procs:
        out, _ = p.communicate()
        if p.returncode:
            raise RuntimeError(f"a measuring child failed (exit code {p.returncode})")
        outs.append(json.loads(out.strip().splitlines()[-1]))
    return outs


def _floor(parts: list[dict], warmups: int, batch_runs: int) -> dict:
    """Per batched run [s]: each part, and the floors (SUMO's; with the ego and TraCI calls)."""
    runs = sum(p["runs"] for p in parts)
    per = {key: sum(p[key] for p in parts) / runs for key in ("sumo_s", "traci_s", "ego_s", "start_s")}
    made = [w for p in parts for w in p["warmups"]]
    per["warmup_s"] = statistics.mean(made)
    per["warmup_share_s"] = warmups * per["warmup_s"] / batch_runs
    per["floor_sumo_s"] = per["sumo_s"] + per["warmup_share_s"] + per["start_s"]
    per["floor_s"] = per["floor_sumo_s"] + per["traci_s"] + per["ego_s"]
    per["shared_fraction"] = statistics.mean(x for p in parts for x in p["shared"])
    return per


def example_warmups(full) -> tuple[int, int]:
    """(warm-ups, traffic configurations) of the batch ``full``: one warm-up per (configuration,
    pool index) its samples start from (``cosim.bridge.warmup_seed``'s cache key)."""
    import cosim.bridge as bridge

    def keys(pool=None):
        out = set()
        for s in full.samples():
            t = s.scenario.traffic if pool is None else replace(s.scenario.traffic, warmup_pool=pool)
            out.add(bridge.warmup_seed(s.scenario.road, t, s.scenario.sumo_step_s, s.scenario.seed)[2])
        return len(out)

    return keys(), keys(1)


def loaded_floor(config: str, samples: int, workers: int, preload, warmups: int, batch_runs: int) -> dict:
    """:func:`_floor` of the first ``samples`` samples measured by ``workers`` processes at once."""
    w = max(1, min(workers, samples))
    bounds = [(samples * j // w, samples * (j + 1) // w) for j in range(w)]
    return _floor(_children(config, bounds, preload), warmups, batch_runs)


def ceilings(naive_run_s: float, f: dict, warmups: int, configurations: int) -> dict:
    """The batched/naive ratios of a batch paying only the floor ``f`` (:func:`_floor`): SUMO's part;
    with the ego and the TraCI calls; and the latter with one warm state per traffic configuration."""
    pool1 = f["floor_s"] - f["warmup_share_s"] * (1.0 - configurations / warmups)
    return {
        "ceiling_sumo": round(naive_run_s / f["floor_sumo_s"], 3),
        "ceiling": round(naive_run_s / f["floor_s"], 3),
        "ceiling_one_warm_state": round(naive_run_s / pool1, 3),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=16, help="samples measured (x the example's controllers)")
    ap.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="measuring processes at once for the loaded figures, as the batch's workers",
    )
    ap.add_argument("--config", default=str(EXAMPLES / "traffic_mc.toml"))
    ap.add_argument("--measure-child", nargs=2, type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure_child:
        print(json.dumps(measure(Path(args.config), *args.measure_child)))
        return 0

    from naive_loop import naive  # beside this file: the naive loop as the throughput benchmark times it

    from cosim.batch.allocator import worker_preload
    from cosim.batch.config import load_batch_config

    full = load_batch_config(Path(args.config))
    cfg = load_batch_config(Path(args.config), n=args.samples)
    n_runs = args.samples * len(cfg.controllers)
    # the warm-ups the whole example makes: one per (traffic configuration, pool index)
    warmups, configurations = example_warmups(full)
    batch_runs = full.n * len(full.controllers)
    malloc, preload = worker_preload()

    t_n1, _ = naive(cfg, n_runs)
    print(f"naive, window 1: {n_runs} runs in {t_n1:.1f} s ({t_n1 / n_runs:.3f} s a run)", flush=True)
    alone = _floor(_children(args.config, [(0, args.samples)], preload), warmups, batch_runs)
    w = max(1, args.workers)
    loaded = loaded_floor(args.config, args.samples, w, preload, warmups, batch_runs)
    t_n2, _ = naive(cfg, n_runs)
    print(f"naive, window 2: {n_runs} runs in {t_n2:.1f} s ({t_n2 / n_runs:.3f} s a run)", flush=True)
    naive_run = (t_n1 + t_n2) / (2 * n_runs)
    print(
        f"{args.samples} samples x {len(cfg.controllers)} controllers (allocator: {malloc}); their egos agreed "
        f"for {alone['shared_fraction']:.0%} of the run on average; the example's {batch_runs} runs make "
        f"{warmups} warm-ups"
    )
    for name, f in (("one process alone", alone), (f"{w} processes at once", loaded)):
        print(
            f"{name}, per batched run [s]: SUMO's steps {f['sumo_s']:.3f}, warm-ups {f['warmup_share_s']:.3f} "
            f"(of {f['warmup_s']:.3f} s each), SUMO's start {f['start_s']:.3f}; TraCI calls {f['traci_s']:.3f}, "
            f"ego {f['ego_s']:.3f}: a batch paying SUMO alone would be {naive_run / f['floor_sumo_s']:.2f}x "
            f"the naive run ({naive_run:.3f} s), {naive_run / f['floor_s']:.2f}x with the ego and the TraCI calls",
            flush=True,
        )
    r4 = lambda d: {key: round(v, 4) for key, v in d.items()}  # noqa: E731
    c_alone, c_loaded = (
        ceilings(naive_run, alone, warmups, configurations),
        ceilings(naive_run, loaded, warmups, configurations),
    )
    print(
        f"with one warm state per traffic configuration ({configurations} warm-ups), the ego and the TraCI calls: "
        f"{c_alone['ceiling_one_warm_state']:.2f}x alone, {c_loaded['ceiling_one_warm_state']:.2f}x loaded"
    )
    print(
        json.dumps(
            {
                "samples": args.samples,
                "controllers": len(cfg.controllers),
                "warmups": warmups,
                "configurations": configurations,
                "batch_runs": batch_runs,
                "naive_run_s": round(naive_run, 4),
                "naive_windows_s": [round(t_n1 / n_runs, 4), round(t_n2 / n_runs, 4)],
                "alone": r4(alone),
                "loaded": r4(loaded),
                "workers": w,
                "worker_malloc": malloc,
                **c_alone,
                **{f"{key}_loaded": v for key, v in c_loaded.items()},
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
