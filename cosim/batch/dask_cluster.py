"""The Dask executor: chunks as tasks on a Dask cluster (a LocalCluster or a scheduler address).

The address is probed first with a short handshake timeout (:func:`probe_dask_scheduler`), so
that anything that is not a Dask scheduler ends in one line instead of a hang.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from typing import Iterator

from cosim.batch.chunks import BatchRun, Chunk
from cosim.batch.errors import BatchError
from cosim.batch.worker import (
    run_chunk_task,
)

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
    run: BatchRun, chunks: list[Chunk], scheduler: str, workers: int, poll_s: float = 0.05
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
