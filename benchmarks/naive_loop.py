"""The naive loop the throughput benchmarks time against: ``run_scenario`` one run after another.

Each run keeps its per-step log and each traffic sample makes its own warm-up, as the single-run
path did before batches. Shared by ``batch_throughput.py`` and ``traffic_ceiling.py`` (which
import it from beside them).
"""

from __future__ import annotations

import time
from dataclasses import replace


def as_before_batches(sc):
    """The scenario as the single-run path ran it before batches: its own traffic warm-up."""
    return replace(sc, traffic=replace(sc.traffic, warmup_pool=0)) if sc.traffic is not None else sc


def time_runs(pairs) -> float:
    """Wall time [s] of ``run_scenario`` over ``pairs`` of (sample, controller), after one untimed
    run of the first (imports, the kernel's load)."""
    from cosim.run import run_scenario

    run_scenario(replace(as_before_batches(pairs[0][0].scenario), controller=pairs[0][1]))
    t = time.perf_counter()
    for s, c in pairs:
        run_scenario(replace(as_before_batches(s.scenario), controller=c))
    return time.perf_counter() - t


def naive(cfg, runs: int) -> tuple[float, int]:
    """(wall time [s], runs) of the naive loop over the first ``runs`` (sample, controller) pairs of ``cfg``."""
    pairs = [(s, c) for s in cfg.samples(range(min(cfg.n, runs))) for c in cfg.controllers][:runs]
    return time_runs(pairs), len(pairs)
