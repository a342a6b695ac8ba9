"""The scheduler of ``aeb-cosim batch``: :func:`run_batch` runs (or resumes) a batch into a folder.

It plans the samples still to run into chunks (:mod:`cosim.batch.chunks`), hands them to an
executor (:mod:`cosim.batch.local` or :mod:`cosim.batch.dask_cluster`), writes the rows as they
come (:mod:`cosim.batch.parts`), shows progress, and on Ctrl-C keeps what has finished.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pandas as pd

from cosim import outputs
from cosim.batch import allocator
from cosim.batch.chunk_runner import TRACE_CHOICES
from cosim.batch.chunks import BatchRun, auto_chunk_size, plan_chunks
from cosim.batch.dask_cluster import dask_rows
from cosim.batch.errors import BatchError, BatchInterrupted
from cosim.batch.folder import (
    LOG_NAME,
    RESULTS_DIR,
    TRACE_DIR,
    WARM_DIR,
    BatchLog,
    batch_manifest,
    claim_batch_dir,
    lock_batch_dir,
    now_utc,
    write_batch_manifest,
)
from cosim.batch.local import local_rows, local_worker_count
from cosim.batch.parts import PartStore, results_schema
from cosim.batch.progress import BatchProgress
from cosim.outputs import OutputError

#: A part is flushed at least this often (seconds) while rows come in ...
FLUSH_S = 3.0
#: ... and when it holds this many rows.
PART_ROWS = 5000
#: How many failed / collision samples the end summary offers a replay command for.
REPLAY_HINTS = 5


# -- the batch -------------------------------------------------------------------------------
@dataclass
class BatchSummary:
    """What a finished batch did: the folder, the whole table, counts, and the controllers in the
    configuration's order."""

    folder: Path
    table: pd.DataFrame
    total_rows: int
    ran_rows: int
    resumed_rows: int
    controllers: tuple[str, ...] = ()


def run_batch(
    config,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    chunk_size: int | None = None,
    traces: str = "none",
    force: bool = False,
    argv: list[str] | None = None,
    factory: Callable | None = None,
    progress: bool | None = None,
    flush_s: float | None = None,
    part_rows: int | None = None,
    compact: bool = True,
    label: str = "batch",
) -> BatchSummary:
    """Run (or resume) the batch ``config`` into the folder ``out``; return its summary.

    Parameters
    ----------
    config
        A :class:`cosim.batch.config.BatchConfig` (``n`` and ``seed`` as used).
    out
        The output folder (see the module docstring for what it holds).
    workers
        Local worker processes, or the LocalCluster's with ``scheduler="local"``
        (default: ``os.cpu_count()``).
    scheduler
        None (local processes), "local" (a Dask LocalCluster) or a Dask scheduler address.
    chunk_size
        Samples per chunk (default: :func:`auto_chunk_size`).
    traces
        "none", "collisions" or "all": which traces to keep in ``out/traces``.
    force
        Replace the results of a different batch in ``out``.
    argv
        The command line, recorded in batch.toml.
    factory
        What rebuilds the configuration from ``config.to_dict()`` in a worker (default:
        :func:`cosim.batch.config.batch_config_from_dict`); must be picklable by reference.
    progress
        Show a tqdm bar (True), print log lines (False), or decide by whether stderr is a
        terminal (None).
    flush_s, part_rows
        A part is written when rows have waited this long, or when this many are waiting
        (default: :data:`FLUSH_S`, :data:`PART_ROWS`).
    compact
        At the end (not on Ctrl-C), merge the small parts (:meth:`PartStore.compact`).
    label
        What the progress bar (or line) starts with (the accelerated batch puts its round and
        its estimate so far there).

    Raises
    ------
    BatchInterrupted
        On Ctrl-C, after writing the rows that had finished (the workers are stopped).
    OutputError
        The folder cannot be used, or a part cannot be written (earlier parts stay).
    BatchError
        The workers cannot start, or the Dask scheduler cannot be reached.
    """
    flush_s = FLUSH_S if flush_s is None else flush_s
    part_rows = PART_ROWS if part_rows is None else part_rows
    workers = int(workers or os.cpu_count() or 1)
    if workers < 1:
        raise ValueError(f"workers = {workers}: expected >= 1")
    if traces not in TRACE_CHOICES:
        raise ValueError(f"traces = {traces!r}: expected one of {', '.join(TRACE_CHOICES)}")
    out = Path(out)
    controllers = tuple(config.controllers)
    n = int(config.n)
    total = n * len(controllers)
    schema = results_schema(config)  # before anything is written: a bad sampled value fails here
    settings = {
        "workers": workers,
        "scheduler": scheduler or "processes",
        "chunk_size": chunk_size or "auto",
        "traces": traces,
    }
    preload = None
    if scheduler is None:  # the local workers' allocator (cosim.batch.allocator); Dask's workers are the user's
        try:
            settings["worker_malloc"], preload = allocator.worker_preload()
        except allocator.AllocatorError as exc:
            raise BatchError(str(exc)) from None
    manifest = batch_manifest(config, list(argv or ["aeb-cosim", "batch"]), settings)
    lock = lock_batch_dir(out)  # held to the end of this call (and released by the kernel if killed)
    try:
        return _run_locked(
            config,
            out,
            manifest,
            force=force,
            workers=workers,
            scheduler=scheduler,
            chunk_size=chunk_size,
            traces=traces,
            factory=factory,
            progress=progress,
            flush_s=flush_s,
            part_rows=part_rows,
            controllers=controllers,
            n=n,
            total=total,
            schema=schema,
            settings=settings,
            compact=compact,
            preload=preload,
            label=label,
        )
    finally:
        lock.close()


def _run_locked(
    config,
    out,
    manifest,
    *,
    force,
    workers,
    scheduler,
    chunk_size,
    traces,
    factory,
    progress,
    flush_s,
    part_rows,
    controllers,
    n,
    total,
    schema,
    settings,
    compact,
    preload=None,
    label="batch",
) -> BatchSummary:
    """The body of :func:`run_batch`, with the folder's lock held."""
    same = claim_batch_dir(out, manifest, force)
    log = BatchLog(out / LOG_NAME)
    store = PartStore(out / RESULTS_DIR, schema)
    log(f"start: {' '.join(manifest['argv'])}")
    log(
        f"config: name={config.name} n={n} seed={config.seed} method={getattr(config, 'method', '?')} "
        f"controllers={','.join(controllers)} fields={','.join(config.sampled_columns())}; "
        f"workers={workers} scheduler={settings['scheduler']} traces={traces}"
    )
    if "worker_malloc" in settings:
        log(f"workers' allocator: {settings['worker_malloc']}" + (f" ({preload}, LD_PRELOAD)" if preload else ""))
    done = _resume(store, log, controllers, n, total) if same else set()
    todo = {sid: tuple(c for c in controllers if (sid, c) not in done) for sid in range(n)}
    todo = {s: c for s, c in todo.items() if c}
    size = chunk_size or auto_chunk_size(len(todo), workers)
    chunks = plan_chunks(todo, size, None if chunk_size else workers)  # guided unless the size was given
    # an absolute path: a Dask worker on another machine (or in another folder) writes there too
    trace_dir = str((out / TRACE_DIR).resolve()) if traces != "none" else None
    run = BatchRun(config, config.to_dict(), factory, traces, trace_dir, log, preload)
    if traces != "none":
        try:
            (out / TRACE_DIR).mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(
                f"cannot create the folder {out / TRACE_DIR}: {outputs.os_error_reason(exc)}", 1
            ) from None
    bar = BatchProgress(n, n - len(todo), 0, 0, progress, label)
    sink = _RowSink(store, log, done, todo, total)
    log(
        f"running {len(todo)} samples ({sum(len(c) for c in todo.values())} rows) in {len(chunks)} chunks "
        f"of up to {size}"
    )
    # the local workers share the traffic warm states through a folder of the batch (cosim.bridge)
    from cosim.bridge import WARM_DIR_ENV

    warm_before = os.environ.get(WARM_DIR_ENV)  # set for this batch's workers only (they inherit it)
    os.environ[WARM_DIR_ENV] = warm_before or str((out / WARM_DIR).resolve())
    if scheduler in (None, "local") and chunks:  # processes on this machine: no more than the work and memory
        workers, why = local_worker_count(workers, len(chunks))
        if why:
            msg = f"workers: {workers} of the {settings['workers']} asked ({why})"
            log(msg)
            print(f"batch: {msg}", file=sys.stderr, flush=True)
    rows_iter = (
        (local_rows(run, chunks, workers) if scheduler is None else dask_rows(run, chunks, scheduler, workers))
        if chunks
        else iter(())
    )
    try:
        try:
            for rows in rows_iter:
                bar.update(*sink.take(rows))
                if sink.due(flush_s, part_rows):
                    sink.flush()
            sink.flush()
        finally:
            close = getattr(rows_iter, "close", None)
            if close is not None:
                close()
            bar.close()
            if warm_before is None:
                os.environ.pop(WARM_DIR_ENV, None)
    except KeyboardInterrupt:
        try:
            disk = store.scan()  # a part the interrupt caught just after its rename is not written twice
            sink.buffer = [r for r in sink.buffer if (int(r["sample_id"]), str(r["controller"])) not in disk]
            sink.flush()
        except (OutputError, KeyboardInterrupt):
            pass
        kept = len(store.scan())
        log(f"interrupted: {kept} of {total} rows kept")
        raise BatchInterrupted(kept, total, out) from None
    before, after = store.compact() if compact else (0, 0)
    if after < before:
        log(f"compacted: {before} parts into {after}")
    table = store.read()
    manifest["finished"] = now_utc()
    write_batch_manifest(out, manifest)
    summary = BatchSummary(out, table, total, sink.ran, len(done) - sink.ran, tuple(controllers))
    for line in summary_lines(summary):
        log(f"summary: {line}")
    log("end")
    return summary


def _resume(store: PartStore, log: BatchLog, controllers: tuple, n: int, total: int) -> set[tuple[int, str]]:
    """The (sample, controller) rows of this batch already done in its folder, after finishing a
    compaction that was cut short, giving old parts the weight column and dropping failed rows
    (they run again)."""
    replaced = store.finish_compaction()
    if replaced:
        log(f"resuming: {replaced} part(s) already merged into another removed (a compaction was cut short)")
    upgraded = store.add_unit_weights()
    if upgraded:
        log(f"resuming: {upgraded} part(s) from before the weight column given weight = 1.0")
    purged = store.purge_failed()
    done = {k for k, st in store.scan().items() if st == "ok" and k[1] in controllers and 0 <= k[0] < n}
    msg = f"resuming: {len(done)} of {total} rows done in {store.folder}/"
    if purged:
        msg += f"; {purged} failed row(s) run again"
    log(msg)
    print(msg, file=sys.stderr, flush=True)
    return done


class _RowSink:
    """Where the executors' rows go: at most one row per (sample, controller) (a retried
    sample's second row is dropped), buffered and written as parts (:meth:`flush`); ``done``
    (updated in place) holds the rows on disk."""

    def __init__(self, store: PartStore, log: BatchLog, done: set, todo: dict, total: int) -> None:
        self.store, self.log, self.done, self.total = store, log, done, total
        self.left = {s: len(c) for s, c in todo.items()}  # rows still missing per sample
        self.buffer: list[dict] = []
        self.keys: set[tuple[int, str]] = set()
        self.ran = 0
        self.t_flush = time.monotonic()

    def take(self, rows) -> tuple[int, int, int]:
        """Keep the new rows; (samples finished, rows failed, rows that collided) among them."""
        finished = failed = collisions = 0
        for r in rows:
            k = (int(r["sample_id"]), str(r["controller"]))
            if k in self.done or k in self.keys or k[0] not in self.left:
                continue  # a second row of a pair (a retried sample): the first one stays
            self.keys.add(k)
            self.buffer.append(r)
            self.ran += 1
            if r["status"] != "ok":
                failed += 1
                self.log(f"failed: sample {k[0]} {k[1]}: {r['error']}")
            elif r.get("collision"):
                collisions += 1
            self.left[k[0]] -= 1
            finished += self.left[k[0]] == 0
        return finished, failed, collisions

    def due(self, flush_s: float, part_rows: int) -> bool:
        """Whether the buffered rows should be written: they waited ``flush_s`` or number ``part_rows``."""
        return bool(self.buffer) and (time.monotonic() - self.t_flush >= flush_s or len(self.buffer) >= part_rows)

    def flush(self) -> None:
        """Write the buffered rows as one part (if any)."""
        if self.buffer:
            p = self.store.write(self.buffer)
            self.done.update((int(r["sample_id"]), r["controller"]) for r in self.buffer)
            nf = sum(r["status"] != "ok" for r in self.buffer)
            self.log(
                f"part {p.name}: {len(self.buffer)} rows ({nf} failed); {len(self.done)} of {self.total} rows on disk"
            )
            self.buffer = []
            self.keys.clear()
        self.t_flush = time.monotonic()


# -- the summary -------------------------------------------------------------------------------
def summary_lines(summary: BatchSummary, hints: int = REPLAY_HINTS) -> list[str]:
    """Rows, ok, failed, collision rate per controller (and, with proposals, the importance-weighted
    rate, :func:`analysis.importance.is_rate_interval`), and replay commands for a few samples."""
    df = summary.table
    lines = [
        f"{len(df)} rows ({summary.ran_rows} run now, {len(df) - summary.ran_rows} from before): "
        f"{int((df['status'] == 'ok').sum())} ok, {int((df['status'] != 'ok').sum())} failed"
    ]
    groups = dict(tuple(df.groupby("controller", sort=False)))
    order = [c for c in summary.controllers if c in groups] + [c for c in groups if c not in summary.controllers]
    for c in order:  # the configuration's order
        g = groups[c]
        ok = g[g["status"] == "ok"]
        rate = ok["collision"].astype(bool).mean() if len(ok) else math.nan
        lines.append(
            f"  {c}: {len(g)} rows, {len(ok)} ok, {len(g) - len(ok)} failed, "
            f"collision rate {rate:.1%} ({int(ok['collision'].astype(bool).sum())} of {len(ok)})"
        )
        if len(ok) and "weight" in ok and not (ok["weight"] == 1.0).all():
            from analysis.importance import is_rate_interval

            p, lo, hi = is_rate_interval(ok["collision"].astype(bool), ok["weight"], 0.95)
            lines.append(
                f"  {c}: importance-weighted collision rate (under the nominal distributions) {p:.3g}, "
                f"95 % interval [{lo:.3g}, {hi:.3g}]; the rate above is the proposal's"
            )
    bad = df[(df["status"] != "ok") | df["collision"].astype(bool)]
    ids = list(dict.fromkeys(int(s) for s in bad["sample_id"]))
    if ids:
        lines.append(f"replay a failed or colliding sample (first {min(hints, len(ids))} of {len(ids)}):")
        for sid in ids[:hints]:
            what = ", ".join(
                f"{r.controller} {'failed' if r.status != 'ok' else 'collision'}"
                for r in bad[bad["sample_id"] == sid].itertuples()
            )
            lines.append(f"  aeb-cosim batch {summary.folder} --replay {sid}    # {what}")
    return lines
