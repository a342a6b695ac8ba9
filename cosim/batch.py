"""The executor of ``aeb-cosim batch``: many sampled scenarios on worker processes or a Dask cluster.

A batch configuration (:mod:`cosim.batch_config`) names a base scenario, the controllers and
the sampled fields; :func:`run_batch` plans the samples into chunks, runs every (sample,
controller) pair on local worker processes (:mod:`cosim.batch_worker`, one per core by
default) or as Dask tasks in helper processes, and keeps the rows in a resumable output folder
``DIR``: ``batch.toml`` (the resolved configuration and versions), ``results.parquet/`` (atomic
part files, at most one row per pair, compacted at the end), ``batch.log``, and ``traces/``,
``warm_states/`` and ``replay/`` where used. Failed rows run again on resume; a worker that dies
is replaced and its samples retried once; one batch at a time holds the folder's lock.

See docs/batches.md (the folder, resume, a cluster) and docs/batch-internals.md (workers,
chunks, Dask helpers, the rules for rows and resume, the test hooks).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import multiprocessing as mp
import os
import secrets
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import tomli_w

from cosim import allocator, outputs
from cosim.batch_runner import KEY_COLUMNS, OUTCOME_COLUMNS, TRACE_CHOICES, failed_outcome

# the worker side; the test hooks' variables are read there (and named here for the tests)
from cosim.batch_worker import (
    CRASH_ENV,  # noqa: F401
    CRASH_ONCE_ENV,  # noqa: F401
    DELAY_ENV,  # noqa: F401
    worker_main,
    config_api,
    run_chunk_task,
    worker_variables,
)
from cosim.outputs import OutputError

#: The manifest of a batch folder.
BATCH_MANIFEST = "batch.toml"
#: The Parquet dataset folder of the rows.
RESULTS_DIR = "results.parquet"
#: Kept traces, and replays.
TRACE_DIR = "traces"
REPLAY_DIR = "replay"
WARM_DIR = "warm_states"  # traffic warm states shared by the local workers (cosim.bridge.WARM_DIR_ENV)
#: The appended log.
LOG_NAME = "batch.log"
#: A part is flushed at least this often (seconds) while rows come in ...
FLUSH_S = 3.0
#: ... and when it holds this many rows.
PART_ROWS = 5000
#: At the end of a batch, parts of fewer than COMPACT_ROWS / 4 rows are merged (in name order)
#: into parts of up to COMPACT_ROWS rows, when there are more than COMPACT_MIN_PARTS of them:
#: a long batch flushes a part every few seconds, and a reader opens every file.
COMPACT_ROWS = 200_000
COMPACT_MIN_PARTS = 8
#: Parquet schema metadata key of a merged part: the JSON list of the part names it replaces.
REPLACES_KEY = b"aeb_cosim.replaces"
#: How many failed / collision samples the end summary offers a replay command for.
REPLAY_HINTS = 5

_ARROW_TYPES = {"bool": pa.bool_(), "float64": pa.float64(), "int64": pa.int64(), "string": pa.string()}


class BatchError(Exception):
    """The batch cannot go on (e.g. the worker processes cannot start); one line, exit code 1."""

    exit_code = 1


class BatchInterrupted(Exception):
    """Ctrl-C: ``kept`` of ``total`` rows are on disk in ``folder``."""

    def __init__(self, kept: int, total: int, folder: Path) -> None:
        super().__init__(f"interrupted: {kept} of {total} rows kept in {folder}/; run the same command to resume")
        self.kept, self.total, self.folder = kept, total, folder


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# -- schema and rows -------------------------------------------------------------------------
def arrow_type(values: Iterable[Any], name: str) -> pa.DataType:
    """The Arrow type of a sampled column from some of its values (bool, int64, float64 or string)."""
    kinds = set()
    for v in values:
        if v is None:
            continue  # a null
        if isinstance(v, bool) or type(v).__name__ == "bool_":
            kinds.add("bool")
        elif isinstance(v, int) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") in "iu"):
            kinds.add("int")
        elif isinstance(v, float) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") == "f"):
            kinds.add("float")
        elif isinstance(v, str):
            kinds.add("str")
        else:
            raise BatchError(f"sampled field {name}: a value of type {type(v).__name__} ({v!r}) cannot be a column")
    if kinds == {"bool"}:
        return pa.bool_()
    if kinds == {"int"}:
        return pa.int64()
    if kinds <= {"int", "float"} and kinds:
        return pa.float64()
    if "str" in kinds and not kinds & {"bool"}:
        return pa.string()  # text, or text and numbers (road_friction "dry" or 0.5): as text
    if not kinds:
        return pa.float64()  # no value yet: nulls
    raise BatchError(f"sampled field {name}: values of mixed types ({', '.join(sorted(kinds))})")


def results_schema(config, probe: int = 16) -> pa.Schema:
    """The Arrow schema of every part: sample_id, controller, the sampled columns, weight, the outcome, status, error.

    A sampled column's type comes from the values of the first ``probe`` samples and,
    for a field of :attr:`BatchConfig.fields` with a ``kind``, from its distribution (a
    continuous one is float64; a choice adds its ``support()``): whole numbers only are
    int64, numbers float64, text (or text and numbers) string, booleans bool.
    """
    names = list(config.sampled_columns())
    taken = [n for n in names if n in OUTCOME_COLUMNS or n in KEY_COLUMNS]
    if taken:
        raise BatchError(f"sampled field(s) {', '.join(taken)}: the name of a result column; rename the field")
    samples = config.samples(list(range(min(int(config.n), probe))))
    fields = [pa.field("sample_id", pa.int64()), pa.field("controller", pa.string())]
    dists = getattr(config, "fields", None) or {}
    for name in names:
        values = [s.values[name] for s in samples]
        dist = dists.get(name) if isinstance(dists, dict) else None
        dist = getattr(dist, "sampler", dist)  # what is drawn: the proposal where there is one
        if getattr(dist, "kind", None) in ("uniform", "normal", "lognormal"):
            values.append(0.5)  # a continuous field: float64 even if a draw was whole
        elif callable(getattr(dist, "support", None)):
            try:
                values += list(dist.support())  # every value a choice (or fixed) field can take
            except Exception:  # noqa: BLE001 - the probe alone decides then
                pass
        fields.append(pa.field(name, arrow_type(values, name)))
    fields.append(pa.field("weight", pa.float64()))  # the importance weight f/q (1.0 without proposals)
    fields += [pa.field(k, _ARROW_TYPES[t]) for k, t in OUTCOME_COLUMNS.items()]
    fields += [pa.field(k, _ARROW_TYPES[KEY_COLUMNS[k]]) for k in ("status", "error")]
    return pa.schema(fields)


def rows_table(rows: list[dict], schema: pa.Schema) -> pa.Table:
    """``rows`` as a table of ``schema``, sorted by (sample_id, controller)."""
    rows = sorted(rows, key=lambda r: (int(r["sample_id"]), str(r["controller"])))
    cols = {}
    for f in schema:
        vals = [r.get(f.name) for r in rows]
        if pa.types.is_floating(f.type):
            vals = [None if v is None else float(v) for v in vals]
        elif pa.types.is_integer(f.type):
            vals = [None if v is None else int(v) for v in vals]
        elif pa.types.is_boolean(f.type):
            vals = [None if v is None else bool(v) for v in vals]
        elif pa.types.is_string(f.type):
            vals = [None if v is None else str(v) for v in vals]
        cols[f.name] = pa.array(vals, type=f.type)
    return pa.Table.from_pydict(cols, schema=schema)


def failed_rows(sample, controllers: Iterable[str], error: str) -> list[dict]:
    """Failed rows of ``sample`` for ``controllers`` (the sampled values, an empty outcome, ``error``)."""
    return [
        {
            "sample_id": int(sample.sample_id),
            "controller": c,
            **dict(sample.values),
            "weight": float(getattr(sample, "weight", 1.0)),
            **failed_outcome(),
            "status": "failed",
            "error": error,
        }
        for c in controllers
    ]


# -- the parts of results.parquet -----------------------------------------------------------
class PartStore:
    """The part files of ``DIR/results.parquet`` (see the module docstring for the rules)."""

    def __init__(self, folder: Path, schema: pa.Schema) -> None:
        self.folder = Path(folder)
        self.schema = schema

    def parts(self) -> list[Path]:
        """The part files, by name."""
        return sorted(self.folder.glob("part-*.parquet")) if self.folder.is_dir() else []

    def _read(self, path: Path, columns: list[str] | None = None) -> pa.Table:
        try:
            return pq.read_table(path, columns=columns)
        except Exception as exc:  # noqa: BLE001 - an atomic writer leaves no half file: not ours
            raise OutputError(
                f"{path}: cannot read this part ({type(exc).__name__}: {exc}); add --force to "
                "replace the folder's results, or choose another --out",
                2,
            ) from None

    def scan(self) -> dict[tuple[int, str], str]:
        """(sample_id, controller) -> status of every row on disk."""
        found: dict[tuple[int, str], str] = {}
        for p in self.parts():
            t = self._read(p, ["sample_id", "controller", "status"]).to_pydict()
            for s, c, st in zip(t["sample_id"], t["controller"], t["status"]):
                found[(int(s), str(c))] = str(st)
        return found

    def add_unit_weights(self) -> int:
        """Give every part written before rows had a ``weight`` column (an older aeb-cosim) that
        column, 1.0 on every row (a batch without proposals: what those rows were), atomically;
        return how many parts were rewritten. Else the dataset's parts would differ in schema."""
        done = 0
        for p in self.parts():
            t = self._read(p)
            if "weight" in t.column_names or "weight" not in self.schema.names:
                continue
            t = t.append_column("weight", pa.array([1.0] * t.num_rows, pa.float64()))
            t = t.select([n for n in self.schema.names if n in t.column_names])
            outputs.atomic_write(p, lambda tmp, t=t: pq.write_table(t, tmp))
            done += 1
        return done

    def purge_failed(self) -> int:
        """Rewrite every part that holds failed rows without them (remove it if none is left); return how many went."""
        gone = 0
        for p in self.parts():
            t = self._read(p)
            failed = pc.equal(t["status"], "failed")
            n = pc.sum(failed).as_py() or 0
            if not n:
                continue
            keep = t.filter(pc.invert(failed))
            if keep.num_rows:
                outputs.atomic_write(p, lambda tmp, keep=keep: pq.write_table(keep, tmp))
            else:
                try:
                    p.unlink()
                except OSError as exc:
                    raise OutputError(f"cannot remove {p}: {outputs.os_error_reason(exc)}", 1) from None
            gone += n
        return gone

    def finish_compaction(self) -> int:
        """Remove the parts a merged part replaces that are still there (a kill between the
        merged part's rename and the removal of its sources left them: their rows are in it);
        return how many went. Run before the parts are read."""
        gone = 0
        names = {p.name: p for p in self.parts()}
        for p in list(names.values()):
            if p.name not in names:  # itself replaced by a merged part seen before
                continue
            meta = pq.read_schema(p).metadata or {}
            for name in json.loads(meta.get(REPLACES_KEY, b"[]")):
                if name in names and name != p.name:
                    try:
                        names.pop(name).unlink()
                    except OSError as exc:
                        raise OutputError(
                            f"cannot remove {self.folder / name}: {outputs.os_error_reason(exc)}", 1
                        ) from None
                    gone += 1
        return gone

    def compact(self, max_rows: int | None = None, min_parts: int | None = None) -> tuple[int, int]:
        """Merge the small parts (fewer than ``max_rows // 4`` rows), in name order, into parts of
        at most ``max_rows`` rows (default :data:`COMPACT_ROWS`), if there are more than
        ``min_parts`` of them (default :data:`COMPACT_MIN_PARTS`); return (parts before, parts after).

        Each merged part is written atomically like any part, and records the names of the
        parts it replaces (:data:`REPLACES_KEY`); only then are they removed. A kill in
        between leaves rows twice on disk until :meth:`finish_compaction` (which every
        ``aeb-cosim batch`` of the folder runs first) removes the replaced parts: no row is
        ever only in a file that is not yet complete.
        """
        max_rows = COMPACT_ROWS if max_rows is None else int(max_rows)
        min_parts = COMPACT_MIN_PARTS if min_parts is None else int(min_parts)
        parts = self.parts()
        small = [(p, pq.read_metadata(p).num_rows) for p in parts]
        small = [(p, k) for p, k in small if k < max_rows // 4]
        if len(small) <= min_parts:
            return len(parts), len(parts)
        groups: list[list[Path]] = [[]]
        rows = 0
        for p, k in small:
            if groups[-1] and rows + k > max_rows:
                groups.append([])
                rows = 0
            groups[-1].append(p)
            rows += k
        for group in groups:
            if len(group) < 2:
                continue
            table = pa.concat_tables([self._read(p).select(self.schema.names).cast(self.schema) for p in group])
            table = table.replace_schema_metadata({REPLACES_KEY: json.dumps([p.name for p in group]).encode()})
            ids = table["sample_id"].to_pylist()
            path = self.folder / f"part-{min(ids):06d}-{max(ids):06d}-{secrets.token_hex(4)}.parquet"
            outputs.atomic_write(path, lambda tmp, table=table: pq.write_table(table, tmp))
            for p in group:
                try:
                    p.unlink()
                except OSError as exc:
                    raise OutputError(f"cannot remove {p}: {outputs.os_error_reason(exc)}", 1) from None
        return len(parts), len(self.parts())

    def write(self, rows: list[dict]) -> Path:
        """``rows`` as a new part, atomically; return its path."""
        table = rows_table(rows, self.schema)
        ids = table["sample_id"].to_pylist()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the folder {self.folder}: {outputs.os_error_reason(exc)}", 1) from None
        path = self.folder / f"part-{min(ids):06d}-{max(ids):06d}-{secrets.token_hex(4)}.parquet"
        return outputs.atomic_write(path, lambda tmp: pq.write_table(table, tmp))

    def read(self) -> pd.DataFrame:
        """All rows (as ``pandas.read_parquet`` of the folder reads them), sorted by sample and controller."""
        if not self.parts():
            return pd.DataFrame({f.name: pd.Series(dtype=object) for f in self.schema})
        df = pd.read_parquet(self.folder)
        return df.sort_values(["sample_id", "controller"], kind="stable").reset_index(drop=True)


# -- the folder: manifest, claim, force ----------------------------------------------------------
def batch_outputs(folder: Path) -> list[Path]:
    """The result files of a batch folder (parts, traces, replays); batch.toml and batch.log not included."""
    folder = Path(folder)
    found = list((folder / RESULTS_DIR).glob("part-*.parquet"))
    found += list((folder / TRACE_DIR).glob("*_*.parquet"))
    found += list((folder / WARM_DIR).glob("*.xml")) + list((folder / WARM_DIR).glob("*.json"))
    for d in (folder / REPLAY_DIR).glob("*"):
        if d.is_dir() and d.name.isdigit():
            found += [p for pat in ("trace_*.parquet", "summary.json", "scenario.toml") for p in d.glob(pat)]
    return sorted(p for p in found if p.is_file())


def _remove_temp_files(folder: Path) -> None:
    for d in (folder, folder / RESULTS_DIR, folder / TRACE_DIR, *(folder / REPLAY_DIR).glob("*")):
        if d.is_dir():
            for p in d.glob(f"{outputs.TMP_PREFIX}*"):
                if p.is_file():
                    p.unlink(missing_ok=True)


def _remove_outputs(folder: Path) -> None:
    try:
        for p in batch_outputs(folder):
            p.unlink()
        for name in (BATCH_MANIFEST, LOG_NAME):
            (folder / name).unlink(missing_ok=True)
        dirs = [*(folder / REPLAY_DIR).glob("*"), folder / REPLAY_DIR, folder / RESULTS_DIR, folder / TRACE_DIR]
        for d in dirs:
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
    except OSError as exc:
        raise OutputError(
            f"cannot remove the previous results in {folder}: {outputs.os_error_reason(exc)}", 1
        ) from None


def read_batch_manifest(folder: Path) -> dict | None:
    """``folder/batch.toml`` as a dict; None if there is none (OutputError, exit 2, if unreadable)."""
    return outputs.read_manifest(folder, BATCH_MANIFEST)


def write_batch_manifest(folder: Path, manifest: dict) -> Path:
    """``manifest`` as ``folder/batch.toml``, atomically."""
    return outputs.write_manifest(folder, manifest, BATCH_MANIFEST)


def batch_manifest(config, argv: list[str], settings: dict) -> dict:
    """What batch.toml records; only command, versions and inputs (the resolved config) are compared."""
    manifest = outputs.make_manifest("batch", argv, {"config": config.to_dict()})
    manifest["settings"] = outputs.toml_data(settings)
    return manifest


def claim_batch_dir(folder: Path, manifest: dict, force: bool = False) -> bool:
    """Make ``folder`` this batch's output folder and write ``batch.toml``; True if it resumes.

    Like :func:`cosim.outputs.claim_out_dir`, for ``batch.toml``: the folder is checked
    (and created); temporary files of a killed run are removed; ``force`` removes the
    previous batch files; a folder without results is fresh; results with the same
    resolved configuration and versions resume; other results are refused
    (:class:`OutputError`, exit 2) naming the first differences.
    """

    def keep_first_start(old: dict, new: dict) -> None:
        new["first_started"] = old.get("first_started", old.get("started"))

    return outputs.claim_folder(
        folder,
        manifest,
        force,
        name=BATCH_MANIFEST,
        results=batch_outputs,
        remove_results=_remove_outputs,
        remove_temp=_remove_temp_files,
        on_resume=keep_first_start,
    )


#: The lock file of a batch folder: one ``aeb-cosim batch`` at a time writes into a folder.
LOCK_NAME = ".aeb-batch.lock"


def lock_batch_dir(folder: Path):
    """Take ``folder``'s batch lock (an exclusive ``flock`` on ``folder/.aeb-batch.lock``), or raise
    :class:`BatchError` naming the process that holds it: two batches writing into one folder
    would both run the missing rows and write each of them twice. The lock goes with the
    returned file (closed, or the process ending, even by SIGKILL, releases it)."""
    folder = outputs.check_out_dir(folder)
    path = folder / LOCK_NAME
    try:
        f = open(path, "a+")
    except OSError as exc:
        raise OutputError(f"cannot create {path}: {outputs.os_error_reason(exc)}", 1) from None
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock (Windows): no lock
        return f
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        raise BatchError(
            f"{folder} is in use by another aeb-cosim batch ({holder}); wait for it to end, or choose another --out"
        ) from None
    f.seek(0)
    f.truncate()
    f.write(f"pid {os.getpid()}\n")
    f.flush()
    return f


class BatchLog:
    """Lines appended to ``DIR/batch.log`` (UTC time stamp first), flushed at once."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def __call__(self, message: str) -> None:
        try:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(f"{_now()} {message}\n")
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {outputs.os_error_reason(exc)}", 1) from None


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
    :data:`cosim.multiroad.DEFAULT_SLOTS` at a time, each finished one replaced by the
    chunk's next, so a chunk should hold several times that many (50 samples, as this
    used to allow, ran as a single wave, waiting for the slowest).
    """
    return max(1, min(500, math.ceil(n_samples / max(1, 4 * workers))))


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


@dataclass
class _Run:
    """What the executors need of the batch."""

    config: Any
    config_dict: dict
    factory: Callable | None
    traces: str
    trace_dir: str | None
    log: Callable[[str], None]
    #: the malloc library the local workers preload (:mod:`cosim.allocator`), or None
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


def _retry_or_fail(run: _Run, chunk: Chunk, missing: dict[int, list[str]], why: str, queue: deque) -> list[dict]:
    """After a chunk was lost: each missing sample is retried once alone; a retried one fails."""
    rows: list[dict] = []
    for sid in sorted(missing, reverse=True):
        ctrls = tuple(missing[sid])
        if chunk.retry:
            rows += run.failed([sid], ctrls, why)
        else:
            queue.appendleft(Chunk((sid,), ctrls, retry=True))
    return rows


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


def local_rows(run: _Run, chunks: list[Chunk], workers: int, poll_s: float = 0.5) -> Iterator[list[dict]]:
    """Rows from local worker processes, as they finish (an empty list now and then: a tick).

    Chunks go to idle workers one at a time; a dead worker is replaced and its lost
    samples retried once each (:func:`_retry_or_fail`).
    """
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    queue: deque[Chunk] = deque(chunks)
    pool: list[_Worker] = []
    next_id = 0
    stillborn = 0  # workers in a row that died before they were ready
    gone: list[_Worker] = []

    def start() -> _Worker:
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(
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

    try:
        for _ in range(max(1, min(workers, len(queue)))):
            pool.append(start())
        while queue or any(w.chunk is not None for w in pool):
            for w in pool:
                if w.ready and w.chunk is None and queue:
                    c = queue.popleft()
                    w.chunk, w.got = (next_id, c), set()
                    next_id += 1
                    w.conn.send((w.chunk[0], list(c.ids), list(c.controllers), run.unit_points(c.ids)))
            wait([w.conn for w in pool] + [w.proc.sentinel for w in pool], timeout=poll_s)
            out: list[dict] = []
            for w in pool:
                dead = False
                try:
                    while w.conn.poll():
                        msg = w.conn.recv()
                        if msg[0] == "ready":
                            w.ready, stillborn = True, 0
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
                            c = w.chunk[1]
                            out += run.failed(c.ids, c.controllers, msg[2])
                            w.chunk = None
                except (EOFError, OSError):
                    dead = True
                if not dead and w.proc.is_alive():
                    continue
                w.proc.join(timeout=5)
                if w.proc.is_alive():
                    continue  # its pipe broke but it still runs: look again next time
                why = f"WorkerDied: the worker process died ({_death(w.proc.exitcode)}) while running this sample"
                if not w.ready:
                    stillborn += 1
                    if stillborn >= 3:
                        raise BatchError(
                            f"the worker processes cannot start: 3 died before they were ready "
                            f"({_death(w.proc.exitcode)})"
                        )
                if w.chunk is not None:
                    c = w.chunk[1]
                    missing: dict[int, list[str]] = {}
                    for sid in c.ids:
                        left = [k for k in c.controllers if (sid, k) not in w.got]
                        if left:
                            missing[sid] = left
                    run.log(
                        f"worker {w.proc.pid} died ({_death(w.proc.exitcode)}) running samples "
                        f"{c.ids[0]}-{c.ids[-1]}; {'failing' if c.retry else 'retrying'} "
                        f"{len(missing)} sample(s)"
                    )
                    out += _retry_or_fail(run, c, missing, why, queue)
                w.conn.close()
                gone.append(w)
            pool = [w for w in pool if w not in gone]
            gone.clear()
            busy = sum(w.chunk is not None for w in pool)
            while len(pool) < min(workers, busy + len(queue)):
                pool.append(start())  # a dead worker's replacement, while there is work for it
            yield out
    finally:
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


#: How long the scheduler probe waits for a connection and for the scheduler's handshake [s]
PROBE_TIMEOUT_S = 3.0
#: A Dask handshake message is a few hundred bytes; a first length field above this is another protocol
_MAX_HANDSHAKE_BYTES = 1 << 20


def probe_dask_scheduler(address: str, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Check that a Dask scheduler answers at ``address`` ("tcp://HOST:PORT" or "HOST:PORT")
    before the Dask client is made: the scheduler speaks first on a new connection (its
    handshake, a length-prefixed message), so a refused port, a silent service (an HTTP server
    waits for a request) or one that answers with other bytes is a one-line
    :class:`BatchError` within ``timeout_s``. Other schemes (tls://, inproc://) are not probed."""
    import socket
    import struct

    text = address[len("tcp://") :] if address.startswith("tcp://") else address
    if "://" in text:
        return
    host, sep, port_text = text.rpartition(":")
    if not sep or not port_text.isdigit() or not host:
        raise BatchError(f"--scheduler {address}: expected tcp://HOST:PORT (or local)")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port_text)), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            head = b""
            while len(head) < 8:
                part = sock.recv(8 - len(head))
                if not part:
                    raise BatchError(
                        f"--scheduler {address}: the service closed the connection without a Dask "
                        "handshake: not a Dask scheduler"
                    )
                head += part
    except socket.timeout:
        raise BatchError(
            f"--scheduler {address}: no Dask handshake within {timeout_s:g} s (a service that waits "
            "for the client to speak first, such as an HTTP server, is not a Dask scheduler)"
        ) from None
    except OSError as exc:
        raise BatchError(f"--scheduler {address}: cannot connect ({exc.strerror or exc})") from None
    (size,) = struct.unpack("<Q", head)
    if not 0 < size <= _MAX_HANDSHAKE_BYTES:
        raise BatchError(
            f"--scheduler {address}: the service answered with bytes that are not a Dask handshake "
            "(not a Dask scheduler)"
        )


def dask_rows(
    run: _Run, chunks: list[Chunk], scheduler: str, workers: int, poll_s: float = 0.05
) -> Iterator[list[dict]]:
    """Rows from a Dask cluster, chunk by chunk as the tasks complete (an empty list: a tick).

    ``scheduler``: "local" (a LocalCluster of ``workers`` processes, one thread each) or
    the address of a scheduler. A failed task is split into one task per sample; a
    failed single-sample task becomes failed rows.
    """
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler == "local":
        # a task fails (KilledWorker) once 2 workers died while running it
        with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
            # its processes log only what is critical: rows and failures reach us through the futures,
            # and at the cluster's close (Ctrl-C too) a worker's heartbeat can still race the closing
            # scheduler and log a CommClosedError traceback at ERROR, noise on the user's terminal
            # (seen once in a CI run of test_ctrl_c_on_a_dask_cluster_keeps_the_rows_and_resumes)
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.CRITICAL,
            )
        client = Client(cluster)
    else:
        probe_dask_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise BatchError(f"--scheduler {scheduler}: cannot connect ({type(exc).__name__}: {exc})") from None
    queue: deque[Chunk] = deque(chunks)
    futures: dict = {}
    t_threads, threads = -math.inf, 1

    def submit(c: Chunk):
        f = client.submit(
            run_chunk_task,
            run.config_dict,
            list(c.ids),
            list(c.controllers),
            run.traces,
            run.trace_dir,
            run.factory,
            run.unit_points(c.ids),
            pure=False,
            retries=1,
        )
        futures[f] = c
        return f

    try:
        ac = as_completed()
        while queue or futures:
            # no more tasks out than the cluster has threads: a worker holds only the task it
            # runs, so a dying worker makes no other task suspicious (KilledWorker)
            if time.monotonic() - t_threads > 2.0:
                threads, t_threads = max(1, sum(client.nthreads().values())), time.monotonic()
            while queue and len(futures) < threads:
                ac.add(submit(queue.popleft()))
            out: list[dict] = []
            for f in ac.next_batch(block=False) if ac.count() else []:
                c = futures.pop(f)
                if f.status == "finished":
                    out += f.result()
                    continue
                try:
                    exc = f.exception()
                except Exception as e:  # noqa: BLE001 - a cancelled future
                    exc = e
                why = f"{type(exc).__name__}: {exc}"
                if type(exc).__name__ == "KilledWorker":  # its first sentence says it all
                    why = "WorkerDied: " + why.split(". ")[0]
                if c.retry or len(c.ids) == 1:
                    out += run.failed(c.ids, c.controllers, why)
                else:
                    run.log(f"task of samples {c.ids[0]}-{c.ids[-1]} failed ({why}); retrying each sample alone")
                    queue.extendleft(Chunk((sid,), c.controllers, retry=True) for sid in reversed(c.ids))
            if not out:
                time.sleep(poll_s)
            yield out
    finally:
        for f in list(futures):
            f.cancel()
        client.close()
        if cluster is not None:
            cluster.close()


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


class _Progress:
    """A tqdm bar on a terminal (samples done / total, failed and collisions in the postfix), else log lines."""

    def __init__(self, total: int, done: int, failed: int, collisions: int, enabled: bool | None) -> None:
        from tqdm import tqdm

        self.total, self.done, self.failed, self.collisions = total, done, failed, collisions
        tty = sys.stderr.isatty() if enabled is None else enabled
        self.bar = tqdm(total=total, initial=done, unit="sample", desc="batch", dynamic_ncols=True) if tty else None
        self.t0 = self.t_last = time.monotonic()
        self.start_done = done
        self.next_frac = (math.floor(10 * done / total) + 1) / 10 if total else 1.0
        self._postfix()

    def _postfix(self) -> None:
        if self.bar is not None:
            self.bar.set_postfix(failed=self.failed, collisions=self.collisions, refresh=False)

    def update(self, samples: int, failed: int, collisions: int) -> None:
        self.done += samples
        self.failed += failed
        self.collisions += collisions
        if self.bar is not None:
            self._postfix()
            self.bar.update(samples)
            return
        now = time.monotonic()
        if self.total and (self.done / self.total >= self.next_frac - 1e-12 or now - self.t_last >= 30.0):
            while self.next_frac <= self.done / self.total + 1e-12:
                self.next_frac += 0.1
            self.t_last = now
            rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
            left = (self.total - self.done) / rate if rate > 0 else math.inf
            eta = f"{left:.0f} s left" if math.isfinite(left) else "time left unknown"
            print(
                f"batch: {self.done}/{self.total} samples ({100 * self.done / self.total:.0f} %), "
                f"{self.failed} failed, {self.collisions} collisions, {rate:.2f} samples/s, {eta}",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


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
) -> BatchSummary:
    """Run (or resume) the batch ``config`` into the folder ``out``; return its summary.

    Parameters
    ----------
    config
        A :class:`cosim.batch_config.BatchConfig` (``n`` and ``seed`` as used).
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
        :func:`cosim.batch_config.batch_config_from_dict`); must be picklable by reference.
    progress
        Show a tqdm bar (True), print log lines (False), or decide by whether stderr is a
        terminal (None).
    flush_s, part_rows
        A part is written when rows have waited this long, or when this many are waiting
        (default: :data:`FLUSH_S`, :data:`PART_ROWS`).
    compact
        At the end (not on Ctrl-C), merge the small parts (:meth:`PartStore.compact`).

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
    if scheduler is None:  # the local workers' allocator (cosim.allocator); Dask's workers are the user's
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
    done: set[tuple[int, str]] = set()
    if same:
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
    todo = {sid: tuple(c for c in controllers if (sid, c) not in done) for sid in range(n)}
    todo = {s: c for s, c in todo.items() if c}
    size = chunk_size or auto_chunk_size(len(todo), workers)
    chunks = plan_chunks(todo, size, None if chunk_size else workers)  # guided unless the size was given
    # an absolute path: a Dask worker on another machine (or in another folder) writes there too
    trace_dir = str((out / TRACE_DIR).resolve()) if traces != "none" else None
    run = _Run(config, config.to_dict(), factory, traces, trace_dir, log, preload)
    if traces != "none":
        try:
            (out / TRACE_DIR).mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(
                f"cannot create the folder {out / TRACE_DIR}: {outputs.os_error_reason(exc)}", 1
            ) from None
    left = {s: len(c) for s, c in todo.items()}  # rows still missing per sample
    bar = _Progress(n, n - len(todo), 0, 0, progress)
    buffer: list[dict] = []
    keys: set[tuple[int, str]] = set()
    ran = 0
    t_flush = time.monotonic()

    def flush() -> None:
        nonlocal buffer, t_flush
        if buffer:
            p = store.write(buffer)
            done.update((int(r["sample_id"]), r["controller"]) for r in buffer)
            nf = sum(r["status"] != "ok" for r in buffer)
            log(f"part {p.name}: {len(buffer)} rows ({nf} failed); {len(done)} of {total} rows on disk")
            buffer = []
            keys.clear()
        t_flush = time.monotonic()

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
                finished = failed = collisions = 0
                for r in rows:
                    k = (int(r["sample_id"]), str(r["controller"]))
                    if k in done or k in keys or k[0] not in left:
                        continue  # a second row of a pair (a retried sample): the first one stays
                    keys.add(k)
                    buffer.append(r)
                    ran += 1
                    if r["status"] != "ok":
                        failed += 1
                        log(f"failed: sample {k[0]} {k[1]}: {r['error']}")
                    elif r.get("collision"):
                        collisions += 1
                    left[k[0]] -= 1
                    finished += left[k[0]] == 0
                bar.update(finished, failed, collisions)
                if buffer and (time.monotonic() - t_flush >= flush_s or len(buffer) >= part_rows):
                    flush()
            flush()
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
            buffer = [r for r in buffer if (int(r["sample_id"]), str(r["controller"])) not in disk]
            flush()
        except (OutputError, KeyboardInterrupt):
            pass
        kept = len(store.scan())
        log(f"interrupted: {kept} of {total} rows kept")
        raise BatchInterrupted(kept, total, out) from None
    before, after = store.compact() if compact else (0, 0)
    if after < before:
        log(f"compacted: {before} parts into {after}")
    table = store.read()
    manifest["finished"] = _now()
    write_batch_manifest(out, manifest)
    summary = BatchSummary(out, table, total, ran, len(done) - ran, tuple(controllers))
    for line in summary_lines(summary):
        log(f"summary: {line}")
    log("end")
    return summary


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


# -- replay ------------------------------------------------------------------------------------
def replay(folder: Path, sample_id: int, controller: str | None = None, factory: Callable | None = None) -> dict:
    """Run one sample of the batch in ``folder`` again, with its traces; return what was written.

    Reads ``folder/batch.toml``, rebuilds the configuration, runs
    :func:`cosim.run.run_scenario` for each controller (or ``controller``) and writes
    ``folder/replay/<ID>/trace_<controller>.parquet``, ``summary.json`` (the outcomes)
    and ``scenario.toml`` (the resolved scenario: ``aeb-cosim run`` reproduces it).

    Raises
    ------
    OutputError
        (exit code 2) no batch.toml, or a sample id outside the batch; (1) a write failed.
    """
    from dataclasses import replace

    from cosim.run import run_scenario
    from cosim.scenario import ScenarioError, scenario_to_dict

    folder = Path(folder)
    manifest = read_batch_manifest(folder)
    if manifest is None or "config" not in manifest.get("inputs", {}):
        raise OutputError(f"{folder}: not a batch folder (no {BATCH_MANIFEST} with the batch's configuration)", 2)
    try:
        config = (factory or config_api().batch_config_from_dict)(manifest["inputs"]["config"])
    except ScenarioError as exc:
        raise OutputError(f"{folder / BATCH_MANIFEST}: {exc}", 2) from None
    if not 0 <= sample_id < int(config.n):
        raise OutputError(f"--replay {sample_id}: the batch in {folder} has samples 0 to {int(config.n) - 1}", 2)
    controllers = [controller] if controller else list(config.controllers)
    sample = config.sample(sample_id)
    rdir = outputs.check_out_dir(folder / REPLAY_DIR / str(sample_id))
    scenario = replace(sample.scenario, controller=controllers[0])
    outputs.write_text(rdir / "scenario.toml", tomli_w.dumps(outputs.toml_data(scenario_to_dict(scenario))))
    records, traces = [], {}
    for c in controllers:
        res = run_scenario(replace(sample.scenario, controller=c))
        traces[c] = outputs.write_parquet(rdir / f"trace_{c}.parquet", res.trace)
        records.append(
            {"sample_id": int(sample_id), **dict(sample.values), "weight": float(sample.weight), **res.outcome}
        )
        outputs.write_json(rdir / "summary.json", records)
    return {
        "folder": rdir,
        "scenario": rdir / "scenario.toml",
        "summary": rdir / "summary.json",
        "traces": traces,
        "outcomes": records,
        "values": dict(sample.values),
        "weight": float(sample.weight),
        "controllers": controllers,
    }
