"""The batch output folder ``DIR``: what it holds, its manifest, its lock and its log.

``DIR/batch.toml`` records the resolved configuration and versions (a resume checks that it is
the same batch), ``DIR/.aeb-batch.lock`` lets one batch at a time write the folder, and
``DIR/batch.log`` collects time-stamped lines. The rows themselves are in :mod:`cosim.batch.parts`.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

from cosim import outputs
from cosim.batch.errors import BatchError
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


def now_utc() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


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
                f.write(f"{now_utc()} {message}\n")
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {outputs.os_error_reason(exc)}", 1) from None
