"""The batch's work: chunks of samples, their guided sizes, and what the executors need.

:func:`plan_chunks` cuts the samples still to run into chunks (guided: large first, smaller
towards the end, so that workers finish together); :class:`BatchRun` is what both executors
(:mod:`cosim.batch.local`, :mod:`cosim.batch.dask_cluster`) need of the batch; a chunk lost with
its worker has its samples retried once alone (:func:`retry_or_fail`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from cosim.batch.parts import failed_rows


# -- the work ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Chunk:
    """Samples to run in one go with the same controllers; ``retry``: a sample retried after a worker died."""

    ids: tuple[int, ...]
    controllers: tuple[str, ...]
    retry: bool = False


#: The smallest chunk the guided plan makes (samples): a SUMO of shared roads at about half fill.
MIN_GUIDED_CHUNK = 32


def plan_chunks(todo: dict[int, tuple[str, ...]], chunk_size: int, guided_workers: int | None = None) -> list[Chunk]:
    """Chunks of at most ``chunk_size`` samples, larger first, each with the controllers its samples miss.

    ``guided_workers``: shrink the last chunks (guided scheduling, as OpenMP's): each is at
    most 1 / (2 W) of the samples left after it starts, down to :data:`MIN_GUIDED_CHUNK`,
    so that the W workers run out of work at about the same time instead of one finishing
    a full chunk while the others wait (the last 5 % of a 10,000-run batch took 2 s).
    """
    chunks: list[Chunk] = []
    groups: dict[tuple[str, ...], list[int]] = {}
    for sid in sorted(todo):
        if todo[sid]:
            groups.setdefault(tuple(todo[sid]), []).append(sid)
    left = sum(len(ids) for ids in groups.values())
    for ctrls, ids in groups.items():
        i = 0
        while i < len(ids):
            size = chunk_size
            if guided_workers:
                size = min(chunk_size, max(MIN_GUIDED_CHUNK, math.ceil(left / (2 * guided_workers))))
            chunks.append(Chunk(tuple(ids[i : i + size]), ctrls))
            i += size
            left -= len(chunks[-1].ids)
    # the order they run in: larger first, then by sample. With one controller group that is sample
    # order (guided sizes only shrink); with several (a resumed batch), a group's small chunks
    # would otherwise run among the first, wherever its samples lie
    chunks.sort(key=lambda c: (-len(c.ids), c.ids[0]))
    return chunks


def auto_chunk_size(n_samples: int, workers: int) -> int:
    """About 4 chunks per worker (dynamic balancing), between 1 and 500 samples.

    Rows stream back one by one whatever the chunk, so a chunk's size only sets the
    balancing at the end and the SUMO process's fill: lead-vehicle samples run
    :data:`cosim.batch.shared_roads.DEFAULT_SLOTS` at a time, each finished one replaced by the
    chunk's next, so a chunk should hold several times that many (50 samples, as this
    used to allow, ran as a single wave, waiting for the slowest).
    """
    return max(1, min(500, math.ceil(n_samples / max(1, 4 * workers))))


@dataclass
class BatchRun:
    """What the executors need of the batch."""

    config: Any
    config_dict: dict
    factory: Callable | None
    traces: str
    trace_dir: str | None
    log: Callable[[str], None]
    #: the malloc library the local workers preload (:mod:`cosim.batch.allocator`), or None
    preload: Path | None = None

    def unit_points(self, ids: Iterable[int]):
        """The unit-cube points of the samples ``ids``, sent with their chunk (None: the worker makes them)."""
        points = getattr(self.config, "unit_points", None)
        return points(list(ids)) if points is not None else None

    def failed(self, ids: Iterable[int], controllers: Iterable[str], error: str) -> list[dict]:
        rows = []
        for s in self.config.samples(list(ids)):
            rows += failed_rows(s, controllers, error)
        return rows


def retry_or_fail(run: BatchRun, chunk: Chunk, missing: dict[int, list[str]], why: str, queue: deque) -> list[dict]:
    """After a chunk was lost: each missing sample is retried once alone; a retried one fails."""
    rows: list[dict] = []
    for sid in sorted(missing, reverse=True):
        ctrls = tuple(missing[sid])
        if chunk.retry:
            rows += run.failed([sid], ctrls, why)
        else:
            queue.appendleft(Chunk((sid,), ctrls, retry=True))
    return rows
