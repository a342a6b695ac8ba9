"""The local executor: chunks on worker processes of this machine, replaced when one dies.

At most one worker per chunk and no more than the available memory holds
(:data:`WORKER_MEMORY_BYTES` each); rows come back through pipes as they finish.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterator

from cosim.batch import allocator
from cosim.batch.chunks import BatchRun, Chunk, retry_or_fail
from cosim.batch.errors import BatchError
from cosim.batch.worker import (
    worker_main,
    worker_variables,
)


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"killed by signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


@dataclass(eq=False)
class _Worker:
    proc: Any
    conn: Any
    ready: bool = False
    chunk: tuple[int, Chunk] | None = None
    got: set = field(default_factory=set)


#: A local worker process's resident memory [bytes] (SUMO, the ego kernel, numba's compiled code,
#: pandas): its largest RSS was 286 MB in a batch of the shipped lead example (400 samples) and
#: 277 MB in one of the traffic example, 2026-12-22; rounded up (docs/batch-internals.md)
WORKER_MEMORY_BYTES = 300e6


def local_worker_count(asked: int, chunks: int, available_bytes: float | None = None) -> tuple[int, str]:
    """How many local worker processes a batch starts, and why fewer than ``asked`` (or ""): at
    most one per chunk of work, and no more than the available memory holds at
    :data:`WORKER_MEMORY_BYTES` each (at least one)."""
    from cosim.run import available_memory_bytes

    n = max(1, min(asked, chunks))
    why = f"{chunks} chunk(s) of work" if n < asked else ""
    avail = available_memory_bytes() if available_bytes is None else available_bytes
    fit = max(1, int(avail // WORKER_MEMORY_BYTES)) if math.isfinite(avail) else n
    if fit < n:
        n, why = fit, (f"{avail / 1e9:.1f} GB available holds {fit} at about {WORKER_MEMORY_BYTES / 1e6:.0f} MB each")
    return n, why


def local_rows(run: BatchRun, chunks: list[Chunk], workers: int, poll_s: float = 0.5) -> Iterator[list[dict]]:
    """Rows from local worker processes, as they finish (an empty list now and then: a tick).

    Chunks go to idle workers one at a time; a dead worker is replaced and its lost
    samples retried once each (:func:`retry_or_fail`).
    """
    pool = _LocalPool(run, chunks, workers)
    try:
        pool.start()
        while pool.has_work():
            pool.hand_out()
            yield pool.collect(poll_s)
    finally:
        pool.close()


class _LocalPool:
    """The worker processes of :func:`local_rows`, the chunks they have not yet been given, and
    what a worker that died leaves behind (its lost samples, retried once)."""

    def __init__(self, run: BatchRun, chunks: list[Chunk], workers: int) -> None:
        self.run = run
        self.workers = workers
        self.ctx = mp.get_context("spawn")
        self.queue: deque[Chunk] = deque(chunks)
        self.pool: list[_Worker] = []
        self.next_id = 0
        self.stillborn = 0  # workers in a row that died before they were ready

    def start(self) -> None:
        """Start the first workers: one per chunk, at most ``workers``."""
        for _ in range(max(1, min(self.workers, len(self.queue)))):
            self.pool.append(self._start())

    def _start(self) -> _Worker:
        run = self.run
        parent, child = self.ctx.Pipe(duplex=True)
        proc = self.ctx.Process(
            target=worker_main,
            args=(child, run.config_dict, run.factory, run.traces, run.trace_dir),
            daemon=True,
            name="aeb-cosim-batch-worker",
        )
        # the child reads these at its start; the parent's own threads and allocator do not change
        with allocator.temporary_environ(worker_variables(os.environ, run.preload)):
            proc.start()
        child.close()
        return _Worker(proc, parent)

    def has_work(self) -> bool:
        """Chunks are left to hand out, or a worker still runs one."""
        return bool(self.queue) or any(w.chunk is not None for w in self.pool)

    def hand_out(self) -> None:
        """Give each ready, idle worker the next chunk."""
        for w in self.pool:
            if w.ready and w.chunk is None and self.queue:
                c = self.queue.popleft()
                w.chunk, w.got = (self.next_id, c), set()
                self.next_id += 1
                w.conn.send((w.chunk[0], list(c.ids), list(c.controllers), self.run.unit_points(c.ids)))

    def collect(self, poll_s: float) -> list[dict]:
        """Wait up to ``poll_s`` [s] for the workers, and return the rows they sent; a worker that died
        is buried (its lost samples requeued or failed) and replaced while there is work for it."""
        from multiprocessing.connection import wait

        pool = self.pool
        wait([w.conn for w in pool] + [w.proc.sentinel for w in pool], timeout=poll_s)
        out: list[dict] = []
        gone: list[_Worker] = []
        for w in pool:
            dead = self._read(w, out)
            if not dead and w.proc.is_alive():
                continue
            w.proc.join(timeout=5)
            if w.proc.is_alive():
                continue  # its pipe broke but it still runs: look again next time
            out += self._bury(w)
            gone.append(w)
        self.pool = pool = [w for w in pool if w not in gone]
        busy = sum(w.chunk is not None for w in pool)
        while len(pool) < min(self.workers, busy + len(self.queue)):
            pool.append(self._start())  # a dead worker's replacement, while there is work for it
        return out

    def _read(self, w: _Worker, out: list[dict]) -> bool:
        """Take in what worker ``w`` sent (rows into ``out``); True if its pipe is broken."""
        run = self.run
        try:
            while w.conn.poll():
                msg = w.conn.recv()
                if msg[0] == "ready":
                    w.ready, self.stillborn = True, 0
                    if len(msg) > 1 and msg[1] is False and run.preload is not None:  # ld.so ignored it
                        run.log(f"a worker runs with the system's allocator: {run.preload} was not preloaded")
                        run.preload = None  # the next workers start without it
                elif msg[0] == "fatal":
                    raise BatchError(f"the worker processes cannot start: {msg[1]}")
                elif msg[0] == "rows":
                    out += msg[2]
                    w.got.update((int(r["sample_id"]), r["controller"]) for r in msg[2])
                elif msg[0] == "done":
                    w.chunk = None
                elif msg[0] == "chunk_error":
                    assert w.chunk is not None  # a worker reports an error only of the chunk it runs
                    c = w.chunk[1]
                    out += run.failed(c.ids, c.controllers, msg[2])
                    w.chunk = None
        except (EOFError, OSError):
            return True
        return False

    def _bury(self, w: _Worker) -> list[dict]:
        """A dead worker's lost samples, retried once each (or their failure rows); three workers in a
        row that die before they are ready end the batch."""
        why = f"WorkerDied: the worker process died ({_death(w.proc.exitcode)}) while running this sample"
        out: list[dict] = []
        if not w.ready:
            self.stillborn += 1
            if self.stillborn >= 3:
                raise BatchError(
                    f"the worker processes cannot start: 3 died before they were ready ({_death(w.proc.exitcode)})"
                )
        if w.chunk is not None:
            c = w.chunk[1]
            missing: dict[int, list[str]] = {}
            for sid in c.ids:
                left = [k for k in c.controllers if (sid, k) not in w.got]
                if left:
                    missing[sid] = left
            self.run.log(
                f"worker {w.proc.pid} died ({_death(w.proc.exitcode)}) running samples "
                f"{c.ids[0]}-{c.ids[-1]}; {'failing' if c.retry else 'retrying'} "
                f"{len(missing)} sample(s)"
            )
            out += retry_or_fail(self.run, c, missing, why, self.queue)
        w.conn.close()
        return out

    def close(self) -> None:
        """Let the idle workers go, stop the busy ones, and wait for all of them."""
        pool = self.pool
        for w in pool:
            try:
                if w.chunk is None and w.proc.is_alive():
                    w.conn.send(None)
            except OSError:
                pass
        for w in pool:
            if w.chunk is not None:
                w.proc.terminate()
        for w in pool:
            w.proc.join(timeout=5)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(timeout=5)
            w.conn.close()
