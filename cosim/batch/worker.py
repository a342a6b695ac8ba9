"""The worker side of ``aeb-cosim batch``: what a local worker process or a Dask task runs.

:mod:`cosim.batch` (the parent: planning, the executors, the results folder) starts local
workers on :func:`worker_main` and submits :func:`run_chunk_task` to Dask. They live here,
apart from it, so that a worker imports only what running scenarios needs: not pandas and
pyarrow, which the parent needs for the results and a worker does not (their import was
0.3 s of the 1.3 s a worker took to its first row).

A Dask task does not run its chunk in the Dask worker's own process but in a *helper*: a
process of ours that the task starts (once per Dask worker thread, then reused), which runs
:func:`worker_main` as a local worker does and which the task talks to over a pipe
(:class:`Helper`). The Dask worker is the user's process, with threads of its own, so a run
could not fork there to share its controllers' start (:func:`cosim.shared_start.can_share_start`), nor
start with mimalloc (:mod:`cosim.batch.allocator`), and two tasks on two threads would have shared
its one libsumo; a helper has all three as a local worker has.
"""

from __future__ import annotations

import atexit
import gc
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from cosim.batch import allocator
from cosim.batch.allocator import is_mapped, restore_preload
from cosim.batch.chunk_runner import run_chunk

#: Test hooks (see :mod:`cosim.batch`'s docstring).
CRASH_ENV = "AEB_COSIM_TEST_CRASH_SAMPLE"
CRASH_ONCE_ENV = "AEB_COSIM_TEST_CRASH_ONCE"
DELAY_ENV = "AEB_COSIM_TEST_SAMPLE_DELAY_S"

#: A local worker sends its finished rows at least this often [s] (with the next row after it; see worker_main).
ROW_BATCH_S = 0.05
#: A worker process uses one core: its BLAS / OpenMP pools get one thread each (unless the
#: user set these); W workers with a pool of W threads each would oversubscribe the cores
#: (Dask's nanny sets the same for its workers).
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: A helper (see :class:`Helper`) that has not said it is ready after this long [s] is given up.
HELPER_START_TIMEOUT_S = 300.0


def worker_variables(env, lib: Path | None) -> dict[str, str]:
    """The variables a worker process (a local worker, a Dask task's helper) starts with on top of
    the environment ``env``: one BLAS / OpenMP thread (:data:`SINGLE_THREAD_ENV`, where ``env``
    does not set them; they are read when the child imports numpy) and ``lib`` preloaded
    (:func:`cosim.batch.allocator.preload_variables`; None: nothing)."""
    out = {k: v for k, v in SINGLE_THREAD_ENV.items() if k not in env}
    if lib is not None:
        out.update(allocator.preload_variables(env, lib))
    return out


def config_api():
    """The module that makes batch configurations (:mod:`cosim.batch.config`), imported when needed.

    It provides ``load_batch_config``, ``batch_config_from_dict`` and ``BatchConfigError``.
    """
    from cosim.batch import config as batch_config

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


def _config_key(config_dict: dict, factory: Callable | None, *more) -> str:
    """A configuration's identity (its factory's name and its dict as JSON), with ``more`` after."""
    name = f"{getattr(factory, '__module__', '')}.{getattr(factory, '__qualname__', '')}" if factory else "default"
    return json.dumps([name, config_dict, *more], sort_keys=True, default=str)


def _rebuild(config_dict: dict, factory: Callable | None):
    """The configuration of ``config_dict`` (cached per process)."""
    _thread_lock_for_tqdm()
    key = _config_key(config_dict, factory)
    if key not in _CONFIG_CACHE:
        _CONFIG_CACHE.clear()
        if factory is None:  # the parent (or the Dask client) checked this configuration's fields already
            _CONFIG_CACHE[key] = config_api().batch_config_from_dict(config_dict, check_fields=False)
        else:
            _CONFIG_CACHE[key] = factory(config_dict)
    return _CONFIG_CACHE[key]


def run_chunk_task(
    config_dict: dict,
    ids: list[int],
    controllers: list[str],
    traces: str = "none",
    trace_dir: str | None = None,
    factory: Callable | None = None,
    unit=None,
) -> list[dict]:
    """The rows of one chunk: the Dask task (runs on any worker that can import aeb-cosim), in a
    helper process of this Dask worker (:class:`Helper`, made on the first task and reused).

    ``unit``: the samples' unit-cube points, made by the client (None: made here). A helper
    that dies running the chunk (libsumo can take its process down) raises :class:`WorkerDied`:
    the task fails, and the client retries it as it retries a task whose worker died; the next
    task starts a new helper."""
    key = _config_key(config_dict, factory, traces, trace_dir)
    helper = _thread_helper(key, config_dict, factory, traces, trace_dir)
    try:
        return helper.run(ids, controllers, unit)
    except ChunkError:
        raise  # the chunk failed in a healthy helper (e.g. its samples could not be made)
    except BaseException:
        _drop_thread_helper()  # dead, or interrupted mid-chunk: not reused
        raise


class WorkerDied(RuntimeError):
    """A Dask task's helper process died while it ran the task's chunk."""


class ChunkError(RuntimeError):
    """A chunk failed in its helper, which goes on (the message: the error's type and text)."""


class Helper:
    """A process of ours that runs a Dask worker's chunks: :func:`worker_main` (what a local
    worker runs) in ``python -c``, started with :func:`subprocess.Popen` (a Dask worker is a
    daemonic process, and multiprocessing starts no children there) with the Dask worker's
    environment, one thread for BLAS (:data:`SINGLE_THREAD_ENV`, unless set) and the batch
    workers' allocator preloaded (:func:`cosim.batch.allocator.worker_preload`; the system's if
    that is not installed on this machine). It talks to the task over a socket pair (a
    :class:`multiprocessing.connection.Connection` on each end, the child's passed as a file
    descriptor). It belongs to the Dask worker thread that started it (one per thread, reused from
    task to task): it stops when told, when a task of another batch comes to its thread, and
    when that thread or its process ends (Linux's parent-death signal; elsewhere at its next
    read or row). Its memory is its own: a Dask nanny's memory limit
    watches the Dask worker's process only.
    """

    def __init__(
        self, key: str, config_dict: dict, factory: Callable | None, traces: str, trace_dir: str | None
    ) -> None:
        import socket
        from multiprocessing.connection import Connection

        self.key = key
        ours, theirs = socket.socketpair()
        try:
            lib = allocator.worker_preload()[1]
        except allocator.AllocatorError:
            lib = None  # a bad AEB_COSIM_WORKER_MALLOC on this machine: the system's allocator
        env = dict(os.environ)
        env.update(worker_variables(env, lib))
        fd = theirs.fileno()
        # the Dask worker's import path, as multiprocessing's spawn gives its children the parent's
        code = f"import sys; sys.path[:] = {sys.path!r}; from cosim.batch.worker import _helper_main; _helper_main({fd}, {os.getpid()})"
        try:
            # its own session: a Ctrl-C on the terminal is the client's to handle, not the helper's
            self.proc = subprocess.Popen(
                [sys.executable, "-c", code], env=env, pass_fds=(fd,), stdin=subprocess.DEVNULL, start_new_session=True
            )
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())
        try:
            self.conn.send((config_dict, factory, traces, trace_dir))
            msg = self._recv(HELPER_START_TIMEOUT_S, "starting")
        except BaseException:
            self.close()
            raise
        if msg[0] == "fatal":
            self.close()
            raise RuntimeError(f"the worker's helper process cannot start: {msg[1]}")

    def _recv(self, timeout_s: float | None, doing: str):
        """The helper's next message; :class:`WorkerDied` if it is gone (or silent for ``timeout_s`` [s])."""
        waited = 0.0
        while True:
            try:
                if self.conn.poll(1.0):
                    return self.conn.recv()
            except (EOFError, OSError):
                break  # its end is closed: it is gone
            if self.proc.poll() is not None:
                break
            waited += 1.0
            if timeout_s is not None and waited >= timeout_s:
                self.close()
                raise WorkerDied(
                    f"the worker's helper process (pid {self.proc.pid}) did not answer in "
                    f"{timeout_s:.0f} s while {doing}"
                )
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:  # its pipe broke but it still runs
            self.proc.kill()
            code = self.proc.wait(timeout=5)
        raise WorkerDied(f"the worker's helper process died ({_exit_text(code)}) while {doing}")

    def run(self, ids, controllers, unit) -> list[dict]:
        """The rows of the chunk ``ids`` x ``controllers``, run in the helper."""
        cid = 0
        self.conn.send((cid, list(ids), list(controllers), unit))
        rows: list[dict] = []
        while True:
            msg = self._recv(None, "running this sample" if len(ids) == 1 else f"running samples {ids[0]}-{ids[-1]}")
            if msg[0] == "rows":
                rows += msg[2]
            elif msg[0] == "done":
                return rows
            elif msg[0] == "chunk_error":
                raise ChunkError(msg[2])

    def close(self) -> None:
        """Stop the helper (told to, else terminated, else killed) and reap it."""
        try:
            if self.proc.poll() is None:
                try:
                    self.conn.send(None)
                except OSError:
                    pass
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.terminate()
                    try:
                        self.proc.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        self.proc.kill()
                        self.proc.wait(timeout=5)
        finally:
            self.conn.close()


def _exit_text(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


#: Each Dask worker thread's helper (it dies with the thread: see _helper_main), and all of them.
_LOCAL = threading.local()
_ALL: set = set()
_ALL_LOCK = threading.Lock()


def _thread_helper(key: str, config_dict: dict, factory: Callable | None, traces: str, trace_dir: str | None) -> Helper:
    """This thread's helper if it runs this batch (``key``), else a new one (the last one stopped)."""
    h = getattr(_LOCAL, "helper", None)
    if h is not None and h.key == key and h.proc.poll() is None:
        return h
    _drop_thread_helper()
    h = Helper(key, config_dict, factory, traces, trace_dir)
    _LOCAL.helper = h
    with _ALL_LOCK:
        _ALL.add(h)
    return h


def _drop_thread_helper() -> None:
    """Stop this thread's helper, if any."""
    h = getattr(_LOCAL, "helper", None)
    _LOCAL.helper = None
    if h is not None:
        with _ALL_LOCK:
            _ALL.discard(h)
        h.close()


@atexit.register
def _close_helpers() -> None:
    """Stop every thread's helper (at the Dask worker's exit)."""
    with _ALL_LOCK:
        helpers = list(_ALL)
        _ALL.clear()
    for h in helpers:
        try:
            h.close()
        except Exception:  # noqa: BLE001 - at exit, nothing more to do
            pass
    _LOCAL.helper = None


def _die_with_parent_thread(parent_pid: int) -> None:
    """Have Linux send us SIGTERM when the thread that started us ends (``PR_SET_PDEATHSIG``: the
    Dask worker thread whose helper we are, or its whole process, killed or not), and exit now if
    our parent is already gone. Elsewhere nothing: we then stop at our next read or row."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:
        os._exit(0)


def _helper_main(fd: int, parent_pid: int) -> None:
    """A helper process (:class:`Helper`): what it runs is told over the connection on ``fd``."""
    from multiprocessing.connection import Connection

    _die_with_parent_thread(parent_pid)
    conn = Connection(fd)
    try:
        config_dict, factory, traces, trace_dir = conn.recv()
    except (EOFError, OSError):
        return
    worker_main(conn, config_dict, factory, traces, trace_dir)


def _chunk_samples(config, ids, unit) -> Iterator:
    """A chunk's samples in a worker, from the unit points its parent sent if any (through the test crash hook)."""
    return _test_crash_hook(config.samples(list(ids), unit=unit) if unit is not None else config.samples(list(ids)))


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def worker_main(conn, config_dict: dict, factory: Callable | None, traces: str, trace_dir: str | None) -> None:
    """A local worker process: rebuild the configuration, then run the chunks the parent sends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, _exit_on_sigterm)  # the parent stops us: exit cleanly
    preloaded = restore_preload()  # the preloaded allocator is in; LD_PRELOAD back as the user had it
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
            return  # the parent is gone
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
            if first:  # the kernel and the modules are loaded: out of the cyclic collector's way
                gc.collect()
                gc.freeze()
                first = False
        except (BrokenPipeError, EOFError):
            return
        except Exception as exc:  # noqa: BLE001 - e.g. samples() raised: the chunk fails, the worker goes on
            conn.send(("chunk_error", cid, f"{type(exc).__name__}: {exc}"))
