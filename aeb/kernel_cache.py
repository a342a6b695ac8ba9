"""Where the compiled kernels are cached: a folder per version of ``aeb``'s sources.

Numba caches a ``@njit(cache=True)`` function on disk and invalidates it only when the file
that defines it changes, not when a function it calls changes in another file: after an
edit of ``aeb/tyre.py`` the ego's kernel in ``aeb/ego.py`` would keep running the old tyre
equations. :func:`njit` is numba's decorator with the cache placed in a folder named by the
SHA-256 of all of ``aeb``'s sources (``aeb/__pycache__/numba-<digest>``, or under
``NUMBA_CACHE_DIR`` when that is set), so that any edit gives every kernel a fresh cache.
Nothing is deleted: a folder of older sources stays until ``__pycache__`` is cleaned.
Where the folder cannot be written (a read-only install, whose sources cannot change),
numba falls back to its own cache locations.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numba
from numba.core import config as numba_config

PACKAGE_DIR = Path(__file__).resolve().parent


def sources_digest(folder: Path = PACKAGE_DIR) -> str:
    """SHA-256 (hex) over the names and bytes of the ``*.py`` files in ``folder``."""
    digest = hashlib.sha256()
    for src in sorted(folder.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    return digest.hexdigest()


@functools.cache
def cache_dir() -> Path:
    """The kernels' cache folder for the sources as they are now (computed once per process)."""
    # numba.core.config defines its settings at runtime (its _EnvReloader writes them into globals()),
    # so mypy cannot see CACHE_DIR: read it by name, typed as what it is (NUMBA_CACHE_DIR, "" if unset)
    setting: str = getattr(numba_config, "CACHE_DIR")
    base = Path(setting) if setting else PACKAGE_DIR / "__pycache__"
    return base / f"numba-{sources_digest()[:16]}"


def njit(*args, **kwargs):
    """``numba.njit``; with ``cache=True`` the cache lives in :func:`cache_dir`.

    Numba fixes a function's cache folder when it is decorated, from ``numba.config.CACHE_DIR``;
    that setting is changed only for the decoration and restored at once, so other packages'
    numba caches are untouched.
    """
    if not kwargs.get("cache"):
        return numba.njit(*args, **kwargs)
    if args and callable(args[0]):  # bare use: @njit(cache=True) is the usual form
        return njit(**kwargs)(args[0])

    def decorate(fn):
        saved = numba_config.CACHE_DIR
        numba_config.CACHE_DIR = str(cache_dir())
        try:
            return numba.njit(*args, **kwargs)(fn)
        finally:
            numba_config.CACHE_DIR = saved

    return decorate
