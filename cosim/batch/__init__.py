"""The Monte Carlo machinery of ``aeb-cosim batch``: many sampled scenarios, resumable, local or on Dask.

A batch file (:mod:`cosim.batch.config`, its distributions in :mod:`cosim.batch.distributions`)
names a base scenario, the controllers and the sampled fields. :func:`run_batch`
(:mod:`cosim.batch.scheduler`) plans the samples into chunks (:mod:`cosim.batch.chunks`), runs
them on local worker processes (:mod:`cosim.batch.local`) or a Dask cluster
(:mod:`cosim.batch.dask_cluster`), and keeps the rows in a resumable folder
(:mod:`cosim.batch.folder`, :mod:`cosim.batch.parts`). In a worker
(:mod:`cosim.batch.worker`, its allocator in :mod:`cosim.batch.allocator`) a chunk runs in
:mod:`cosim.batch.chunk_runner`: lead-vehicle samples many to one SUMO on shared roads
(:mod:`cosim.batch.shared_roads`, with the compiled calls of ``_slot_calls.cpp``), traffic
samples with their controllers sharing the run's start (:mod:`cosim.shared_start`).
:func:`replay` (:mod:`cosim.batch.sample_replay`) runs one sample again with its traces.

The names below are importable from ``cosim.batch`` itself; each is loaded on first use, so that
a worker importing one module does not pay for the rest. See docs/batches.md and
docs/batch-internals.md.
"""

from __future__ import annotations

import importlib

#: name -> the module of this package that defines it
_EXPORTS = {
    "run_batch": "scheduler",
    "summary_lines": "scheduler",
    "BatchSummary": "scheduler",
    "FLUSH_S": "scheduler",
    "PART_ROWS": "scheduler",
    "replay": "sample_replay",
    "BatchError": "errors",
    "BatchInterrupted": "errors",
    "BATCH_MANIFEST": "folder",
    "RESULTS_DIR": "folder",
    "TRACE_DIR": "folder",
    "REPLAY_DIR": "folder",
    "LOG_NAME": "folder",
    "read_batch_manifest": "folder",
    "config_api": "worker",
    "BatchConfig": "config",
    "BatchConfigError": "config",
    "batch_config_from_dict": "config",
    "load_batch_config": "config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
