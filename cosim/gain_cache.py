"""LQR gain schedules kept on disk between processes.

A gain schedule (:class:`aeb.slip_lqr.GainSchedule`) costs about 0.4 s of Riccati solves,
and the first one in a process about 1 s more to import python-control (which imports
matplotlib). Every batch worker, every ``aeb-cosim run`` and every Euro NCAP grid needs
the same few schedules (one per assumed tyre), so they are written once to a cache
folder and read back (a few ms) by every later process.

A file is named by a SHA-256 digest of everything the gains depend on: the vehicle, tyre
and LQR parameters (their reprs: floats round-trip exactly), the source of
:mod:`aeb.slip_lqr`, :mod:`aeb.tyre` and :mod:`aeb.params`, and the versions of the
toolkit itself (``aeb-cosim``), python-control, SciPy and NumPy, so that venvs and
versions sharing the folder never read each other's files. A file that does not match its key, or cannot be read,
is made again; one that cannot be written is simply not kept. Files are written atomically
(a temporary file, then ``os.replace``), so processes that make the same one at once do not
clash; both write the same numbers.

The folder is ``$AEB_COSIM_CACHE_DIR`` if set (``none`` or an empty value: no disk cache),
else ``$XDG_CACHE_HOME/aeb-cosim`` or ``~/.cache/aeb-cosim``. The gains read back are the
same float64 bits as those computed (``numpy.savez``), so a run gives the same outcome
with and without the cache (tested).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

from aeb import slip_lqr
from aeb.params import LQRParams, TyreParams, VehicleParams

#: Environment variable naming the cache folder ("none" or empty: no disk cache).
CACHE_DIR_ENV = "AEB_COSIM_CACHE_DIR"
_SOURCES = ("slip_lqr.py", "tyre.py", "params.py")
_FINGERPRINT: str | None = None


def cache_dir() -> Path | None:
    """The folder gain schedules are kept in, or None when the disk cache is off."""
    value = os.environ.get(CACHE_DIR_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "none") else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "aeb-cosim"


def _fingerprint() -> str:
    """The code and library versions a schedule depends on (computed once per process)."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        folder = Path(slip_lqr.__file__).parent
        h = hashlib.sha256()
        for name in _SOURCES:
            h.update((folder / name).read_bytes())
        for dist in ("aeb-cosim", "control", "scipy", "numpy"):
            try:
                h.update(f"{dist}={metadata.version(dist)}".encode())
            except metadata.PackageNotFoundError:
                h.update(f"{dist}=?".encode())
        _FINGERPRINT = h.hexdigest()
    return _FINGERPRINT


def schedule_key(vehicle: VehicleParams, tyre: TyreParams, params: LQRParams) -> str:
    """The digest that names the file of this schedule."""
    text = json.dumps({"vehicle": repr(vehicle), "tyre": repr(tyre), "lqr": repr(params), "code": _fingerprint()})
    return hashlib.sha256(text.encode()).hexdigest()


def _read(path: Path, key: str, vehicle, tyre, params) -> slip_lqr.GainSchedule | None:
    try:
        with np.load(path, allow_pickle=False) as f:
            if str(f["key"]) != key:
                return None
            return slip_lqr.GainSchedule.from_arrays(vehicle, tyre, params, {k: f[k] for k in f.files})
    except (OSError, ValueError, KeyError):
        return None


def _write(folder: Path, path: Path, key: str, schedule: slip_lqr.GainSchedule) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".lqr-", suffix=".npz", dir=folder)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, key=np.array(key), **schedule.arrays())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass  # a read-only or full disk: the schedule is just not kept


def gain_schedule(vehicle: VehicleParams, tyre: TyreParams, params: LQRParams) -> slip_lqr.GainSchedule:
    """:func:`aeb.slip_lqr.gain_schedule`, read from the cache folder when it is there (and kept
    there when it was not). The schedule is also this process's from then on, so an
    :class:`aeb.ego.Ego` built with these parameters uses it without solving anything."""
    sch = slip_lqr.held_schedule(vehicle, tyre, params)
    if sch is not None:
        return sch
    folder = cache_dir()
    if folder is None:
        return slip_lqr.gain_schedule(vehicle, tyre, params)
    key = schedule_key(vehicle, tyre, params)
    path = folder / f"lqr-{key[:40]}.npz"
    sch = _read(path, key, vehicle, tyre, params) if path.is_file() else None
    if sch is not None:
        return slip_lqr.add_schedule(sch)
    sch = slip_lqr.gain_schedule(vehicle, tyre, params)
    _write(folder, path, key, sch)
    return sch
