"""Throughput of ``aeb-cosim batch`` beside the naive path and beside SUMO alone.

In one run, on the same sampled scenarios of the shipped examples:

(a) batched: :func:`cosim.batch.run_batch` with ``--workers W`` (lead scenarios many per
    SUMO process on shared roads, traffic one sample per process from a reused warm state,
    its controllers sharing the run until their egos part);
(b) naive: today's :func:`cosim.run.run_scenario` in a loop in one process (with its
    per-step log, and each traffic sample with a warm-up of its own, ``warmup_pool = 0``, as
    before batches), on the first ``--naive-*`` runs, timed in two windows, one before the
    batched runs and one after (traffic: those runs in each; lead: the first half of them in
    each), and pooled: the machine's load drifts within a run of this benchmark, and the
    naive rate of one window moved by 15-40 % between runs (``*_naive_windows_per_s``);
(b') the naive loop on ``--workers`` processes at once (``lead_naive_loaded_per_core``,
    ``traffic_naive_loaded_per_core``): its per-core rate with every core busy, as the
    batched path's is (on this machine one busy core runs faster than each of two: the
    lead loop made 29.3 runs/s alone and 18.8 per core on two at once, 2026-12-20);
(b'') the naive traffic loop in a process with the batch workers' allocator preloaded
    (``traffic_naive_same_malloc_per_s``; :mod:`cosim.batch.allocator`): what of the batched
    path's gain is mimalloc's, the rest being the batch's own;
(c) bare SUMO: SUMO alone moving the same vehicles, no ego model and no TraCI call
    beyond ``simulationStep``: for the lead scenarios, each road of the shared-road
    network holds each scenario's two vehicles for the scenario's simulated time
    (SUMO's own car-following drives them); for traffic, each sample's own warm-up and
    run on the motorway with its flow as SUMO ``<flow>``s of the same rate and types, in a
    process with the batch workers' allocator (``worker_malloc``), as the batch's SUMO has.

Rates are (sample, controller) runs per wall second; "per core" divides by the
workers. ``traffic_step_overhead``: the batched traffic run's cost per SUMO step of the
30 simulated seconds (ego, bridge and injection included, warm-up excluded) over bare
SUMO's per step on the same samples (its run phase only; bare SUMO's traffic comes from
``<flow>``s, so it is not the same traffic, and this ratio moves by +-0.3 between runs);
``traffic_step_overhead_same_traffic``: the same run phase over the time spent inside
SUMO's own ``simulationStep`` in those very runs. ``traffic_naive_bound``: the naive run's
wall time over bare SUMO's run phase alone (its 30 s, no warm-up), i.e. the batched/naive
ratio a batch would reach if its ego, bridge, injection and warm-ups cost nothing at all and
its runs shared nothing (a sample's controllers share the SUMO steps before their egos part,
:func:`cosim.run.run_controllers`, so a batch can go beyond it; and bare SUMO's ``<flow>``s are
cheaper traffic than the batch's, with no hard braking). ``traffic_ceiling`` (and ``_sumo``,
``_one_warm_state``): the naive run's wall time over what a batched run cannot avoid paying,
measured on the first ``--ceiling-samples`` samples (16: how long a sample's controllers
agree varies from sample to sample) by ``--workers`` processes at once between the batch and
the second naive window (``benchmarks/traffic_ceiling.py``; its parts per run in
``traffic_floor_s``): SUMO's own steps as the batch shares them between a sample's
controllers, its share of the batch's warm-ups and SUMO's start, the ego model and the TraCI
calls of the bridge and the injection (``_sumo``: SUMO's part alone; ``_one_warm_state``: as
if every traffic configuration had a single warm state).
The last line is one JSON object.

    python benchmarks/batch_throughput.py [--lead-n 5000] [--traffic-n 256] [--workers 2]
                                          [--naive-lead 200] [--naive-traffic 12] [--ceiling-samples 16]

``--traffic-n`` defaults to the shipped traffic example's own ``n`` (256 samples): its pool of
warm states (8 per traffic configuration, 9 configurations) is shared by that many samples,
and a smaller part of it pays nearly as many warm-ups for fewer runs.

With the example's two controllers, ``--lead-n 5000`` is 10,000 lead-scenario runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
EXAMPLES = HERE.parent / "examples"
sys.path.insert(0, str(HERE))  # naive_loop, traffic_ceiling beside this file

from naive_loop import naive, time_runs  # noqa: E402


def batched(
    config_path: Path, n: int, workers: int, out: Path, overrides: dict | None = None
) -> tuple[float, int, object]:
    """Wall time [s] and rows of a fresh ``run_batch`` of the first ``n`` samples."""
    from cosim.batch import run_batch
    from cosim.batch.config import load_batch_config

    cfg = load_batch_config(config_path, n=n)
    t = time.perf_counter()
    summary = run_batch(cfg, out, workers=workers, progress=False, force=True)
    return time.perf_counter() - t, summary, cfg


def naive_in_child(config_path: Path, n: int, runs: int, preload: Path | None) -> tuple[float, int]:
    """:func:`naive` in a child process that starts with ``preload`` in ``LD_PRELOAD`` (the batch
    workers' allocator): (wall time [s], runs)."""
    import subprocess

    from cosim.batch.allocator import worker_environment

    with worker_environment(preload):
        out = subprocess.run(
            [sys.executable, __file__, "--naive-child", str(config_path), str(n), str(runs)],
            capture_output=True,
            text=True,
            check=True,
        )
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return r["wall_s"], r["runs"]


def _naive_share(args) -> tuple[float, int]:
    """One process's share of :func:`naive_loaded`: (wall time [s], runs) of its runs."""
    path, n, start, stop = args
    from cosim.batch.config import load_batch_config

    cfg = load_batch_config(path, n=n)
    pairs = [(s, c) for s in cfg.samples(range(min(cfg.n, stop))) for c in cfg.controllers][start:stop]
    return time_runs(pairs), len(pairs)


def naive_loaded(config_path: Path, n: int, runs: int, workers: int) -> tuple[float, int]:
    """The naive loop on ``workers`` processes at once, each on its own share of the first ``runs``
    (sample, controller) pairs: (the slowest share's wall time [s], runs). The batched path runs
    with every core busy, so its per-core rate shares the machine (caches, memory, the host's
    other tenants); this is the naive loop's per-core rate under the same load."""
    import multiprocessing as mp

    bounds = [(runs * k // workers, runs * (k + 1) // workers) for k in range(workers)]
    with mp.get_context("spawn").Pool(workers) as pool:
        res = pool.map(_naive_share, [(config_path, n, a, b) for a, b in bounds])
    return max(t for t, _ in res), sum(k for _, k in res)


def bare_lead(results, slots: int = 100, step_s: float = 0.01) -> float:
    """Wall time [s] of SUMO stepping the same lead scenarios' vehicles on shared roads (steps only)."""
    import libsumo

    from cosim.batch.shared_roads import roads_network
    from cosim.run import lead_setup

    rows = results
    K = slots
    net = roads_network(K)
    tmp = Path(tempfile.mkdtemp(prefix="aeb-bare-"))
    lines = ["<routes>", '    <vType id="car" length="4.5" minGap="2.5" accel="2.6" decel="9" sigma="0" speedDev="0"/>']
    lines += [f'    <route id="r{j}" edges="road{j}"/>' for j in range(K)]
    t_free = [0.0] * K
    vehicles = []
    for i, (sc, sim_time) in enumerate(rows):
        j = min(range(K), key=t_free.__getitem__)  # the road that frees first, as the batch refills slots
        t0 = round(t_free[j] / step_s) * step_s
        gap, v_lead, _, length = lead_setup(sc)
        v0 = sc.ego_speed_kmh / 3.6
        for vid, pos, v in ((f"l{i}", sc.ego_start_m + gap + length, v_lead), (f"e{i}", sc.ego_start_m, v0)):
            vehicles.append(
                (
                    t0,
                    f'    <vehicle id="{vid}" type="car" route="r{j}" depart="{t0:.2f}" departPos="{pos:.3f}" '
                    f'departSpeed="{v:.3f}" arrivalPos="{min(pos + v * sim_time + 1.0, 2990.0):.3f}" '
                    'insertionChecks="none"/>',
                )
            )
        t_free[j] = t0 + sim_time + step_s
    vehicles.sort(key=lambda x: x[0])
    lines += [v for _, v in vehicles] + ["</routes>"]
    (tmp / "r.rou.xml").write_text("\n".join(lines) + "\n")
    libsumo.start(
        [
            "sumo",
            "-n",
            str(net),
            "-r",
            str(tmp / "r.rou.xml"),
            "--step-length",
            f"{step_s}",
            "--step-method.ballistic",
            "true",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--time-to-teleport",
            "-1",
            "--collision.action",
            "none",
        ]
    )
    n_steps = int(math.ceil(max(t_free) / step_s)) + 1
    t = time.perf_counter()
    for _ in range(n_steps):
        libsumo.simulationStep()
    dt = time.perf_counter() - t
    libsumo.close()
    return dt


def _bare_traffic_child(payload: str) -> None:
    """One sample's SUMO alone (its own warm-up and run), in this process; prints the timings as JSON."""
    import libsumo

    from cosim import bridge as br
    from cosim.network import NETWORKS
    from cosim.scenario import scenario_from_dict

    sc = scenario_from_dict(json.loads(payload))
    tr = sc.traffic
    road = NETWORKS[sc.road]
    tmp = Path(tempfile.mkdtemp(prefix="aeb-bare-tr-"))
    (tmp / "t.add.xml").write_text(br.vtype_xml(tr, 4.5, 4.5))
    rate = tr.flow_veh_per_h_per_lane / 3600.0
    end = tr.warmup_s + sc.duration_s
    flows = [f'    <route id="{br.ROUTE_ID}" edges="road"/>']
    for lane in range(road.lanes):
        share = tr.truck_share if lane == 0 else 0.0
        for vtype, p in (("car", 1.0 - share), ("truck", share)):
            if p > 0 and rate > 0:
                flows.append(
                    f'    <flow id="f{lane}{vtype}" type="{vtype}" route="{br.ROUTE_ID}" begin="0" end="{end}" '
                    f'period="exp({rate * p:.6f})" departLane="{lane}" departPos="base" departSpeed="max"/>'
                )
    (tmp / "t.rou.xml").write_text("<routes>\n" + "\n".join(flows) + "\n</routes>\n")
    libsumo.start(
        [
            "sumo",
            "-n",
            str(road.net),
            "-a",
            str(tmp / "t.add.xml"),
            "-r",
            str(tmp / "t.rou.xml"),
            "--step-length",
            f"{sc.sumo_step_s:.3f}",
            "--step-method.ballistic",
            "true",
            "--seed",
            str(sc.seed),
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--time-to-teleport",
            "-1",
            "--default.speeddev",
            "0",
        ]
    )
    n_warm = int(round(tr.warmup_s / sc.sumo_step_s))
    n_run = int(round(sc.duration_s / sc.sumo_step_s))
    t = time.perf_counter()
    for _ in range(n_warm):
        libsumo.simulationStep()
    t_warm = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(n_run):
        libsumo.simulationStep()
    t_run = time.perf_counter() - t
    libsumo.close()
    print(json.dumps({"warm_s": t_warm, "run_s": t_run, "run_steps": n_run}))


def bare_traffic(scenarios) -> tuple[float, float, int]:
    """(total wall [s], run-phase wall [s], run-phase steps) of SUMO alone for each traffic sample."""
    import subprocess

    from cosim.scenario import scenario_to_dict
    from cosim.batch.allocator import worker_environment, worker_preload

    total = run = 0.0
    steps = 0
    for sc in scenarios:
        with worker_environment(worker_preload()[1]):  # SUMO with the batch workers' allocator
            out = subprocess.run(
                [sys.executable, __file__, "--bare-traffic-child", json.dumps(scenario_to_dict(sc))],
                capture_output=True,
                text=True,
                check=True,
            )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        total += r["warm_s"] + r["run_s"]
        run += r["run_s"]
        steps += r["run_steps"]
    return total, run, steps


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--bare-traffic-child":
        _bare_traffic_child(sys.argv[2])
        return 0
    if len(sys.argv) > 4 and sys.argv[1] == "--naive-child":
        from cosim.batch.config import load_batch_config

        t, k = naive(load_batch_config(Path(sys.argv[2]), n=int(sys.argv[3])), int(sys.argv[4]))
        print(json.dumps({"wall_s": t, "runs": k}))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lead-n", type=int, default=5000, help="lead samples (x the example's 2 controllers)")
    ap.add_argument(
        "--traffic-n", type=int, default=None, help="traffic samples (x 2 controllers; default: the example's n, 256)"
    )
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--naive-lead", type=int, default=200, help="lead runs of the naive path")
    ap.add_argument("--naive-traffic", type=int, default=12, help="traffic runs of the naive path")
    ap.add_argument(
        "--ceiling-samples",
        type=int,
        default=16,
        help="traffic samples the batch's floor is measured on (traffic_ceiling.py)",
    )
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="aeb-batch-bench-"))
    import pandas as pd

    import cosim.batch.shared_roads as multiroad
    from cosim.batch.allocator import worker_preload

    compiled = multiroad.COMPILED_SLOT_CALLS
    print(
        f"lead batches make their per-road libsumo calls "
        f"{'from C++ (cosim.batch._slot_calls)' if compiled else 'from Python (cosim.batch._slot_calls is not built)'}",
        flush=True,
    )
    malloc, preload = worker_preload()
    print(f"the batch workers' allocator: {malloc}" + (f" ({preload}, LD_PRELOAD)" if preload else ""), flush=True)

    # -- lead-vehicle scenarios ------------------------------------------------------------------
    from cosim.batch.config import load_batch_config

    cfg = load_batch_config(EXAMPLES / "lead_braking_mc.toml", n=args.lead_n)
    # the naive loop before and after the batch, half its runs each: the machine's load drifts
    # within a run of this benchmark, and one window of a few seconds would read only its moment
    t_n1, n_n1 = naive(cfg, args.naive_lead // 2)
    t_b, summ, cfg = batched(EXAMPLES / "lead_braking_mc.toml", args.lead_n, args.workers, work / "lead")
    table = pd.read_parquet(work / "lead" / "results.parquet")
    runs = len(table)
    print(
        f"lead batched: {runs} runs ({(table.status == 'ok').sum()} ok) in {t_b:.1f} s with {args.workers} "
        f"workers = {runs / t_b:.1f} runs/s ({runs / t_b / args.workers:.1f} per core); "
        f"collisions {int(table.collision.sum())}",
        flush=True,
    )
    t_n2, n_n2 = naive(cfg, args.naive_lead - args.naive_lead // 2)
    t_n, n_n = t_n1 + t_n2, n_n1 + n_n2
    print(
        f"lead naive:   {n_n} runs in {t_n:.1f} s = {n_n / t_n:.1f} runs/s (one core; {n_n1 / t_n1:.1f} before "
        f"the batch, {n_n2 / t_n2:.1f} after; batched per core / this: {runs / t_b / args.workers / (n_n / t_n):.2f}x)",
        flush=True,
    )
    t_nl, n_nl = naive_loaded(
        EXAMPLES / "lead_braking_mc.toml", args.lead_n, args.naive_lead * args.workers, args.workers
    )
    lead_nl = n_nl / t_nl / args.workers
    print(
        f"lead naive on {args.workers} processes at once: {n_nl} runs in {t_nl:.1f} s = {lead_nl:.1f} runs/s per core "
        f"(batched per core / this: {runs / t_b / args.workers / lead_nl:.2f}x)",
        flush=True,
    )
    by_id = {s.sample_id: s.scenario for s in cfg.samples()}
    rows = [(by_id[int(r.sample_id)], float(r.sim_time_s)) for r in table.itertuples() if r.status == "ok"]
    t_s = bare_lead(rows)
    print(
        f"lead bare SUMO: {len(rows)} runs' vehicles in {t_s:.1f} s = {len(rows) / t_s:.1f} runs/s (one core)",
        flush=True,
    )
    lead_b, lead_n, lead_s = runs / t_b, n_n / t_n, len(rows) / t_s

    # -- traffic ---------------------------------------------------------------------------------
    if args.traffic_n is None:
        args.traffic_n = load_batch_config(EXAMPLES / "traffic_mc.toml").n
    tcfg = load_batch_config(EXAMPLES / "traffic_mc.toml", n=args.traffic_n)
    t_tn1, n_tn1 = naive(tcfg, args.naive_traffic)  # before the batch, and again after it
    t_tb, _, tcfg = batched(EXAMPLES / "traffic_mc.toml", args.traffic_n, args.workers, work / "traffic")
    ttable = pd.read_parquet(work / "traffic" / "results.parquet")
    truns = len(ttable)
    print(
        f"traffic batched: {truns} runs in {t_tb:.1f} s = {truns / t_tb:.2f} runs/s "
        f"({truns / t_tb / args.workers:.2f} per core)",
        flush=True,
    )
    # what the batch cannot avoid paying, on the first --ceiling-samples samples, its workers' number at once
    # (traffic_ceiling.py): SUMO's steps, warm-ups and starts as the batch shares them, the ego, the TraCI calls
    from traffic_ceiling import ceilings, example_warmups, loaded_floor  # beside this file

    n_warm, n_configs = example_warmups(tcfg)
    floor = loaded_floor(
        str(EXAMPLES / "traffic_mc.toml"),
        min(args.ceiling_samples, args.traffic_n),
        args.workers,
        preload,
        n_warm,
        truns,
    )
    t_tn2, n_tn2 = naive(tcfg, args.naive_traffic)
    t_tn, n_tn = t_tn1 + t_tn2, n_tn1 + n_tn2
    tb_core = truns / t_tb / args.workers
    print(
        f"traffic naive:   {n_tn} runs in {t_tn:.1f} s = {n_tn / t_tn:.2f} runs/s (one core; the same "
        f"{n_tn1} runs before the batch and after it: {n_tn1 / t_tn1:.2f} and {n_tn2 / t_tn2:.2f} runs/s; "
        f"batched per core / this: {tb_core / (n_tn / t_tn):.2f}x)",
        flush=True,
    )
    ceil = ceilings(t_tn / n_tn, floor, n_warm, n_configs)
    print(
        f"traffic floor per batched run, {args.workers} processes at once: SUMO's steps {floor['sumo_s']:.3f} s "
        f"(shared by the controllers for {floor['shared_fraction']:.0%} of the run), warm-ups "
        f"{floor['warmup_share_s']:.3f} s ({n_warm} of {floor['warmup_s']:.3f} s), starts {floor['start_s']:.3f} s, "
        f"TraCI calls {floor['traci_s']:.3f} s, ego {floor['ego_s']:.3f} s: the most a batch can be over this naive "
        f"loop is {ceil['ceiling']:.2f}x ({ceil['ceiling_sumo']:.2f}x paying SUMO alone; "
        f"{ceil['ceiling_one_warm_state']:.2f}x with one warm state per traffic configuration); batched: "
        f"{tb_core / (n_tn / t_tn):.2f}x",
        flush=True,
    )
    t_tnl, n_tnl = naive_loaded(
        EXAMPLES / "traffic_mc.toml", args.traffic_n, args.naive_traffic * args.workers, args.workers
    )
    traffic_nl = n_tnl / t_tnl / args.workers
    print(
        f"traffic naive on {args.workers} processes at once: {n_tnl} runs in {t_tnl:.1f} s = {traffic_nl:.2f} runs/s "
        f"per core (batched per core / this: {tb_core / traffic_nl:.2f}x)",
        flush=True,
    )
    t_tnm, n_tnm = naive_in_child(EXAMPLES / "traffic_mc.toml", args.traffic_n, args.naive_traffic, preload)
    print(
        f"traffic naive with the workers' allocator ({malloc}): {n_tnm} runs in {t_tnm:.1f} s = "
        f"{n_tnm / t_tnm:.2f} runs/s (one core; batched per core / this: {tb_core / (n_tnm / t_tnm):.2f}x)",
        flush=True,
    )
    scen = [s.scenario for s in tcfg.samples(range(args.traffic_n))]
    t_ts, t_run_bare, steps_bare = bare_traffic(scen)
    # bare SUMO does each sample once; each sample runs once per controller in the batch
    bare_per_s = len(scen) / t_ts
    print(
        f"traffic bare SUMO: {len(scen)} samples in {t_ts:.1f} s = {bare_per_s:.2f} samples/s (one core); "
        f"run phase {t_run_bare / steps_bare * 1e3:.3f} ms per step",
        flush=True,
    )
    # what a batch of runs that each cost nothing but SUMO's own 30 s (no ego, no bridge, no warm-up)
    # would gain over the naive loop; a batch whose controllers share their runs' start
    # (cosim.run.run_controllers) pays SUMO's steps before their egos part once for all of them
    bound = (t_tn / n_tn) / (t_run_bare / len(scen))
    print(
        f"traffic: a run of bare SUMO's run phase alone ({t_run_bare / len(scen):.3f} s) would be "
        f"{bound:.2f}x the naive run ({t_tn / n_tn:.3f} s): the most runs that share nothing can reach",
        flush=True,
    )
    m = min(args.traffic_n, 8)
    from traffic_overhead import measure  # beside this file: the run phase and SUMO's own step in it

    phase = measure(EXAMPLES / "traffic_mc.toml", m, tcfg.controllers[0])
    t_run_b, steps_b, t_sumo_b = phase["wall_s"], phase["steps"], phase["sumo_s"]
    t_run_bare_m, steps_bare_m = bare_traffic(scen[:m])[1:]
    overhead = (t_run_b / steps_b) / (t_run_bare_m / steps_bare_m)
    same = t_run_b / t_sumo_b
    print(
        f"traffic run phase, first {m} samples: batched {t_run_b / steps_b * 1e3:.3f} ms per step, "
        f"bare SUMO {t_run_bare_m / steps_bare_m * 1e3:.3f} ms per step: x {overhead:.3f}; "
        f"SUMO's own step inside the batched runs {t_sumo_b / steps_b * 1e3:.3f} ms: x {same:.3f} on the same "
        "traffic",
        flush=True,
    )
    print(
        json.dumps(
            {
                "lead_scenarios": runs,
                "lead_batched_per_s": round(lead_b, 2),
                "lead_naive_per_s": round(lead_n, 2),
                "lead_bare_sumo_per_s": round(lead_s, 2),
                "lead_naive_loaded_per_core": round(lead_nl, 2),
                "traffic_scenarios": truns,
                "traffic_batched_per_s": round(truns / t_tb, 3),
                "traffic_naive_per_s": round(n_tn / t_tn, 3),
                "traffic_bare_sumo_per_s": round(bare_per_s, 3),
                "traffic_step_overhead": round(overhead, 3),
                "traffic_step_overhead_same_traffic": round(same, 3),
                "traffic_naive_bound": round(bound, 3),
                "traffic_ceiling": ceil["ceiling"],
                "traffic_ceiling_sumo": ceil["ceiling_sumo"],
                "traffic_ceiling_one_warm_state": ceil["ceiling_one_warm_state"],
                "traffic_floor_s": {k: round(v, 4) for k, v in floor.items()},
                "traffic_naive_loaded_per_core": round(traffic_nl, 3),
                "traffic_naive_same_malloc_per_s": round(n_tnm / t_tnm, 3),
                "lead_naive_windows_per_s": [round(n_n1 / t_n1, 2), round(n_n2 / t_n2, 2)],
                "traffic_naive_windows_per_s": [round(n_tn1 / t_tn1, 3), round(n_tn2 / t_tn2, 3)],
                "workers": args.workers,
                "worker_malloc": malloc,
                "lead_compiled_calls": compiled,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
