"""The worker side of ``aeb-cosim batch``: what a local worker process or a Dask task runs.

:mod:`cosim.batch` (the parent: planning, the executors, the results folder) starts local
workers on :func:`_worker_main` and submits :func:`run_chunk_task` to Dask. They live here,
apart from it, so that a worker imports only what running scenarios needs: not pandas and
pyarrow, which the parent needs for the results and a worker does not (their import was
0.3 s of the 1.3 s a worker took to its first row).
"""

from __future__ import annotations

import gc
import json
import os
import signal
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from cosim.allocator import is_mapped, restore_preload
from cosim.batch_runner import run_chunk

#: Test hooks (see :mod:`cosim.batch`'s docstring).
CRASH_ENV = "AEB_COSIM_TEST_CRASH_SAMPLE"
CRASH_ONCE_ENV = "AEB_COSIM_TEST_CRASH_ONCE"
DELAY_ENV = "AEB_COSIM_TEST_SAMPLE_DELAY_S"

#: A local worker sends its finished rows at least this often [s] (with the next row after it; see _worker_main).
ROW_BATCH_S = 0.05


def config_api():
    """The module that makes batch configurations (:mod:`cosim.batch_config`), imported when needed.

    It provides ``load_batch_config``, ``batch_config_from_dict`` and ``BatchConfigError``.
    """
    from cosim import batch_config
    return batch_config


def _crash_ids() -> set[int]:
    text = os.environ.get(CRASH_ENV, "")
    return {int(x) for x in text.replace(" ", "").split(",") if x}


def _test_crash_hook(samples: Iterable) -> Iterator:
    """The samples, dying with ``os._exit(3)`` before one named by ``AEB_COSIM_TEST_CRASH_SAMPLE``
    (and sleeping ``AEB_COSIM_TEST_SAMPLE_DELAY_S`` before each)."""
    crash = _crash_ids()
    once = os.environ.get(CRASH_ONCE_ENV, "")
    delay = float(os.environ.get(DELAY_ENV, "") or 0.0)
    for s in samples:
        if delay > 0.0:
            time.sleep(delay)
        if int(s.sample_id) in crash and not (once and Path(once).exists()):
            if once:
                Path(once).write_text(str(s.sample_id))
            os._exit(3)
        yield s


_CONFIG_CACHE: dict[str, Any] = {}


def _thread_lock_for_tqdm() -> None:
    """Give tqdm a thread lock in a worker: else a run's (disabled) bar creates a multiprocessing
    semaphore, which a killed worker leaks (the resource tracker warns at exit)."""
    import threading

    from tqdm import tqdm
    if not getattr(tqdm, "_aeb_thread_lock", False):
        tqdm.set_lock(threading.RLock())
        tqdm._aeb_thread_lock = True


def _rebuild(config_dict: dict, factory: Callable | None):
    """The configuration of ``config_dict`` (cached per process)."""
    _thread_lock_for_tqdm()
    name = f"{getattr(factory, '__module__', '')}.{getattr(factory, '__qualname__', '')}" if factory else "default"
    key = f"{name}:" + json.dumps(config_dict, sort_keys=True, default=str)
    if key not in _CONFIG_CACHE:
        _CONFIG_CACHE.clear()
        if factory is None:   # the parent (or the Dask client) checked this configuration's fields already
            _CONFIG_CACHE[key] = config_api().batch_config_from_dict(config_dict, check_fields=False)
        else:
            _CONFIG_CACHE[key] = factory(config_dict)
    return _CONFIG_CACHE[key]


def run_chunk_task(config_dict: dict, ids: list[int], controllers: list[str], traces: str = "none",
                   trace_dir: str | None = None, factory: Callable | None = None, unit=None) -> list[dict]:
    """The rows of one chunk: the Dask task (runs on any worker that can import aeb-cosim).

    ``unit``: the samples' unit-cube points, made by the client (None: made here)."""
    config = _rebuild(config_dict, factory)
    return list(run_chunk(_chunk_samples(config, ids, unit), controllers, traces, Path(trace_dir) if trace_dir else None))


def _chunk_samples(config, ids, unit) -> Iterator:
    """A chunk's samples in a worker, from the unit points its parent sent if any (through the test crash hook)."""
    return _test_crash_hook(config.samples(list(ids), unit=unit) if unit is not None else config.samples(list(ids)))


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _worker_main(conn, config_dict: dict, factory: Callable | None, traces: str, trace_dir: str | None) -> None:
    """A local worker process: rebuild the configuration, then run the chunks the parent sends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, _exit_on_sigterm)   # the parent stops us: exit cleanly
    preloaded = restore_preload()   # the preloaded allocator is in; LD_PRELOAD back as the user had it
    try:
        config = _rebuild(config_dict, factory)
    except Exception as exc:  # noqa: BLE001 - tell the parent why, then stop
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    # whether the allocator the parent preloaded is really loaded (None: it preloaded none)
    conn.send(("ready", None if preloaded is None else is_mapped(preloaded)))
    tdir = Path(trace_dir) if trace_dir else None
    first = True
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return   # the parent is gone
        if task is None:
            return
        cid, ids, controllers, unit = task
        try:
            # rows go to the parent in small batches: one message per row cost the parent a wake-up and
            # the pipe a write per row (12 % of a core at 650 rows/s). A row waits at most until the next
            # row or the chunk's end, and none waits while a send is ROW_BATCH_S old
            rows, sent = [], time.monotonic()
            for row in run_chunk(_chunk_samples(config, ids, unit), controllers, traces, tdir):
                rows.append(row)
                if time.monotonic() - sent >= ROW_BATCH_S:
                    conn.send(("rows", cid, rows))
                    rows, sent = [], time.monotonic()
            if rows:
                conn.send(("rows", cid, rows))
            conn.send(("done", cid))
            if first:   # the kernel and the modules are loaded: out of the cyclic collector's way
                gc.collect()
                gc.freeze()
                first = False
        except (BrokenPipeError, EOFError):
            return
        except Exception as exc:  # noqa: BLE001 - e.g. samples() raised: the chunk fails, the worker goes on
            conn.send(("chunk_error", cid, f"{type(exc).__name__}: {exc}"))
