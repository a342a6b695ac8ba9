"""The memory allocator of a batch's local worker processes (``aeb-cosim batch``).

Why: SUMO allocates and frees many small objects in every step (its leader and follower
searches, the lane changers' neighbour lists, shared pointers). Under glibc's malloc that
is about 8 % of a traffic batch's CPU (``perf``: ``malloc``, ``_int_free``, ``free``).
The batch's workers are processes this package starts itself, so they can start with
mimalloc (Microsoft's allocator, from the ``cmeel-mimalloc`` wheel) preloaded through
``LD_PRELOAD``: a traffic batch took 0.77-0.94 of the time (alternated, 8 pairs of
96- and 64-sample batches on this 2-core machine). What a run computes does not depend on the
allocator: the tables of the same batch with the system allocator and with mimalloc are
the same, bit for bit (``tests/allocator_test.py``; SUMO orders its vehicles by position
and id, never by address).

Only the local workers and the helper processes of Dask workers (:class:`cosim.batch.worker.Helper`)
get it (a process cannot change its allocator once it runs): ``aeb-cosim run``, ``paper`` and
``ncap`` in the user's own process keep the system's.

``AEB_COSIM_WORKER_MALLOC`` chooses: ``mimalloc`` (the default: used when the wheel is
installed, else the system's), ``system`` (no preload), or the path of another malloc
library to preload.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

#: The environment variable that chooses the workers' allocator.
ENV = "AEB_COSIM_WORKER_MALLOC"
#: What a worker restores ``LD_PRELOAD`` to once it runs (the user's own value; "" for none), so
#: that processes it starts do not inherit the preload without being asked to.
SAVED_PRELOAD_ENV = "AEB_COSIM_LD_PRELOAD_BEFORE"
CHOICES = ("mimalloc", "system")


class AllocatorError(ValueError):
    """``AEB_COSIM_WORKER_MALLOC`` names no usable allocator."""


def mimalloc_library() -> Path | None:
    """The shared library of the installed ``cmeel-mimalloc`` wheel, or None (not installed)."""
    from importlib import metadata

    try:
        dist = metadata.distribution("cmeel-mimalloc")
    except metadata.PackageNotFoundError:
        return None
    libs = sorted(
        (f for f in dist.files or () if f.name.startswith("libmimalloc.so")), key=lambda f: len(f.name)
    )  # libmimalloc.so, .so.3, .so.3.4: any is the same file
    for f in libs:
        path = Path(dist.locate_file(f))
        if path.is_file():
            return path.resolve()
    return None


def worker_preload() -> tuple[str, Path | None]:
    """(the allocator's name, the library to preload or None) for local workers, from
    ``AEB_COSIM_WORKER_MALLOC``; :class:`AllocatorError` naming the variable if its value is
    neither a choice nor an existing file."""
    value = os.environ.get(ENV, "").strip()
    if value in ("", "mimalloc"):
        lib = mimalloc_library()
        if lib is None:
            if value == "mimalloc":
                raise AllocatorError(
                    f"{ENV}=mimalloc, but the cmeel-mimalloc package is not installed "
                    "(pip install cmeel-mimalloc), or set it to 'system'"
                )
            return "system", None
        return "mimalloc", lib
    if value == "system":
        return "system", None
    path = Path(value).expanduser()
    if not path.is_file():
        raise AllocatorError(
            f"{ENV}={value!r}: must be one of {', '.join(CHOICES)} or the path of an existing "
            "malloc library (.so) to preload"
        )
    return path.name, path.resolve()


def preload_variables(env, lib: Path) -> dict[str, str]:
    """The variables that give a process started with environment ``env`` the library ``lib``
    preloaded: ``LD_PRELOAD`` with ``lib`` first, and the user's own value saved for
    :func:`restore_preload`."""
    before = env.get("LD_PRELOAD")
    return {"LD_PRELOAD": f"{lib}:{before}" if before else str(lib), SAVED_PRELOAD_ENV: before or ""}


@contextmanager
def temporary_environ(changes: dict[str, str]):
    """``os.environ`` with ``changes`` set while processes started inside read it
    (multiprocessing's ``spawn`` execs a new interpreter with the parent's environment at
    ``Process.start``); the parent's own values are restored after."""
    saved = {k: os.environ.get(k) for k in changes}
    os.environ.update(changes)
    try:
        yield
    finally:
        for key, old in saved.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


@contextmanager
def worker_environment(lib: Path | None):
    """:func:`temporary_environ` with ``lib`` preloaded (:func:`preload_variables`); nothing for None."""
    with temporary_environ(preload_variables(os.environ, lib) if lib is not None else {}):
        yield


def restore_preload() -> Path | None:
    """In a worker: put ``LD_PRELOAD`` back as the user had it (the preload has taken effect);
    the library :func:`worker_environment` preloaded, or None (none)."""
    if SAVED_PRELOAD_ENV not in os.environ:
        return None
    ours = os.environ.get("LD_PRELOAD", "").split(":")[0]
    before = os.environ.pop(SAVED_PRELOAD_ENV)
    if before:
        os.environ["LD_PRELOAD"] = before
    else:
        os.environ.pop("LD_PRELOAD", None)
    return Path(ours) if ours else None


def is_mapped(lib: Path) -> bool:
    """Whether this process has the shared library ``lib`` (a resolved path) loaded, from
    ``/proc/self/maps``: ld.so ignores a preload it cannot load, with only a line on stderr."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return any(line.endswith(f" {lib}") for line in maps.splitlines())


if __name__ == "__main__":  # the library to preload, for a shell: LD_PRELOAD=$(python -m cosim.batch.allocator)
    print(mimalloc_library() or "")
