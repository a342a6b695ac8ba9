"""Output folders: finished results are never lost, stale results are never mixed in.

What the commands (``aeb-cosim paper``, ``run``, ``ncap``) write goes through this module:

- :func:`check_out_dir` makes sure ``--out`` is a folder we can write to *before* any run
  starts (it creates the folder and writes and removes a probe file), and refuses the
  kernel's virtual file systems (``/proc``, ``/sys``).
- Every result file is written atomically: into a temporary file in the same folder
  (named ``.aeb-tmp-*``), flushed to disk, then moved over the final name with
  :func:`os.replace`. A full disk, a kill or Ctrl-C therefore never leaves a truncated
  file under a result's name; a temporary file is removed when a write fails, and any
  that a killed process left behind is removed when the folder is next used.
  :func:`write_parquet`, :func:`write_json`, :func:`write_text` and
  :func:`write_figures` are the writers; any :class:`OSError` becomes an
  :class:`OutputError` whose one-line message names the file.
- Each output folder records its inputs in ``run.toml`` (:func:`make_manifest`): the
  command, its argv, the resolved scenario(s), the package, SUMO and Python versions,
  and when it started and finished. :func:`claim_out_dir` compares a folder's recorded
  inputs with a new run's (ignoring argv and the times, see :data:`COMPARED_KEYS`): the
  same inputs may reuse the folder (``ncap`` resumes, ``paper`` and ``run`` rewrite the
  same results); other inputs, or results without a ``run.toml``, are refused unless
  the user asks for ``--force``, which first removes the files this tool writes
  (:func:`tool_outputs`) and nothing else.
- :class:`ChunkStore` keeps one finished result row per (controller, test) in its own
  Parquet file, so an interrupted grid keeps every finished test and continues where it
  stopped.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import re
import secrets
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import tomli_w

if TYPE_CHECKING:  # imported where used: the CLI (and so every batch worker it spawns) starts without it
    import pandas as pd

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Name of the manifest every output folder holds.
MANIFEST_NAME = "run.toml"
#: Temporary files and folders of this module start with this (never a result).
TMP_PREFIX = ".aeb-tmp-"
#: Result files the commands write at the top of an output folder (glob patterns).
RESULT_PATTERNS: tuple[str, ...] = ("summary.json", "trace.parquet", "trace_*.parquet", "ncap.parquet")
#: Sub-folder of the paper's figures, and the figures' names in it.
FIGURE_DIR = "figures"
FIGURE_PATTERN = "fig[0-9][0-9]_*.png"
#: Sub-folder of the per-test result chunks of ``aeb-cosim ncap``.
PARTS_DIR = "ncap.parts"
#: Top-level manifest keys that decide whether two runs have the same inputs.
COMPARED_KEYS: tuple[str, ...] = ("command", "versions", "inputs")
#: Virtual file systems of the kernel: never an output folder.
VIRTUAL_ROOTS: tuple[str, ...] = ("/proc", "/sys")


class OutputError(Exception):
    """The output folder cannot be used, or a result could not be written.

    ``str(error)`` is one line for the user, naming the folder or file. ``exit_code``
    is 2 for a problem with the command's input (a bad or stale ``--out``) and 1 for a
    failure of the environment (a full disk, an I/O error).
    """

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(" ".join(message.split()))  # one line, whatever the OS said
        self.exit_code = exit_code


def os_error_reason(exc: OSError) -> str:
    """What went wrong, in the OS's words ("File too large", "No space left on device")."""
    if exc.errno:
        return os.strerror(exc.errno)
    return str(exc) or type(exc).__name__


# -- the output folder ------------------------------------------------------------------
def check_out_dir(folder: Path, option: str = "--out") -> Path:
    """Create ``folder`` if needed and prove that we can write in it; return it.

    Raises :class:`OutputError` (exit code 2) naming ``option`` and the folder if it is
    a file, lies inside ``/proc`` or ``/sys``, cannot be created (e.g. a parent is a
    regular file) or a probe file cannot be written and removed in it.
    """
    folder = Path(folder)
    where = f"{option} {folder}"
    resolved = Path(os.path.abspath(folder))
    try:
        resolved = folder.resolve()
    except OSError:
        pass
    for root in VIRTUAL_ROOTS:
        if resolved == Path(root) or Path(root) in resolved.parents:
            raise OutputError(
                f"{where}: is inside {root}, a virtual file system of the kernel; choose a folder on a disk", 2
            )
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{where}: is a file, not a folder", 2)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{where}: cannot create the folder: {os_error_reason(exc)}", 2) from None
    probe = folder / f"{TMP_PREFIX}probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        probe.write_bytes(b"aeb-cosim write probe\n")
        probe.unlink()
    except OSError as exc:
        try:
            probe.unlink(missing_ok=True)
        except OSError:
            pass
        raise OutputError(f"{where}: cannot write in the folder: {os_error_reason(exc)}", 2) from None
    return folder


def tool_outputs(folder: Path) -> list[Path]:
    """The files in ``folder`` that the commands write (results, figures, chunks, run.toml).

    Only these names count (:data:`RESULT_PATTERNS`, ``figures/fig??_*.png``,
    ``ncap.parts/*.parquet``, ``run.toml``); any other file is the user's.
    """
    folder = Path(folder)
    found: list[Path] = []
    if not folder.is_dir():
        return found
    for pattern in RESULT_PATTERNS:
        found += [p for p in folder.glob(pattern) if p.is_file()]
    found += [p for p in (folder / FIGURE_DIR).glob(FIGURE_PATTERN) if p.is_file()]
    found += [p for p in (folder / PARTS_DIR).glob("*.parquet") if p.is_file()]
    if (folder / MANIFEST_NAME).is_file():
        found.append(folder / MANIFEST_NAME)
    return sorted(set(found))


def remove_temp_files(folder: Path) -> None:
    """Remove the temporary files (and figure folders) a killed run may have left behind."""
    folder = Path(folder)
    for where in (folder, folder / FIGURE_DIR, folder / PARTS_DIR):
        if not where.is_dir():
            continue
        for p in where.glob(f"{TMP_PREFIX}*"):
            if p.is_dir() and not p.is_symlink():
                for q in p.iterdir():
                    if q.is_file():
                        q.unlink(missing_ok=True)
                try:
                    p.rmdir()
                except OSError:
                    pass  # not ours after all: it holds more than our files
            else:
                p.unlink(missing_ok=True)


def remove_outputs(folder: Path) -> list[Path]:
    """Remove the files :func:`tool_outputs` finds and our temporary files; return what went.

    The ``figures`` and ``ncap.parts`` sub-folders are removed too if that leaves them
    empty. Files of any other name are left alone.
    """
    folder = Path(folder)
    gone = tool_outputs(folder)
    try:
        remove_temp_files(folder)
        for p in gone:
            p.unlink(missing_ok=True)
        for sub in (FIGURE_DIR, PARTS_DIR):
            d = folder / sub
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
    except OSError as exc:
        raise OutputError(f"cannot remove the previous results in {folder}: {os_error_reason(exc)}", 1) from None
    return gone


# -- atomic writing ---------------------------------------------------------------------
def _temp_name(path: Path) -> Path:
    return path.parent / f"{TMP_PREFIX}{path.name}-{os.getpid()}-{secrets.token_hex(4)}"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[Path], object]) -> Path:
    """Write ``path`` atomically: ``write(tmp)`` fills a temporary file beside it, then it
    is flushed to disk and moved over ``path``.

    On any :class:`OSError` (a full disk, EFBIG, an I/O error), and on Ctrl-C, the
    temporary file is removed and ``path`` is left as it was. Raises
    :class:`OutputError` naming ``path``.
    """
    path = Path(path)
    tmp = _temp_name(path)
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {os_error_reason(exc)}", 1) from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
    return path


def write_parquet(path: Path, df: pd.DataFrame) -> Path:
    """``df`` as a Parquet file at ``path`` (no index), written atomically."""
    return atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))


def write_text(path: Path, text: str) -> Path:
    """``text`` (UTF-8) at ``path``, written atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def write_json(path: Path, obj: dict | list[dict]) -> Path:
    """A record (dict) or a list of them as JSON at ``path``, NaN written as ``null``, atomically."""
    import json

    if isinstance(obj, list):
        obj = [{k: _json_value(v) for k, v in o.items()} for o in obj]
    else:
        obj = {k: _json_value(v) for k, v in obj.items()}
    return write_text(path, json.dumps(obj, indent=2, default=str) + "\n")


def _failed_file(exc: OSError, tmp: Path) -> str:
    """The name of the file in ``tmp`` whose writing raised ``exc`` ("" if unknown).

    The error's own ``filename`` if it has one; else, since a plotting library that
    fails mid-write often removes its half-written file and raises an OSError without a
    name (Pillow does), the innermost frame of the traceback that holds a path inside
    ``tmp`` in a local variable.
    """
    if exc.filename:
        return Path(os.fsdecode(exc.filename)).name
    name = ""
    tb = exc.__traceback__
    while tb is not None:
        for value in list(tb.tb_frame.f_locals.values()):
            if isinstance(value, (str, os.PathLike)) and not isinstance(value, bytes):
                try:
                    p = Path(value)
                except (TypeError, ValueError):
                    continue
                if p.parent == tmp:
                    name = p.name
        tb = tb.tb_next
    return name


def write_figures(folder: Path, draw: Callable[[Path], Iterable[Path]]) -> list[Path]:
    """Figures, each moved into ``folder`` only once it is complete.

    ``draw(tmp_dir)`` writes the figure files into a temporary folder inside ``folder``
    and returns their paths (as :func:`analysis.figures.paper_figures` does); each is
    flushed and moved to ``folder/<name>``. On an :class:`OSError` the temporary folder
    is removed and :class:`OutputError` names the figure that failed.
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the folder {folder}: {os_error_reason(exc)}", 1) from None
    tmp = _temp_name(folder / "figures")
    done: list[Path] = []
    try:
        tmp.mkdir()
        for p in draw(tmp):
            p = Path(p)
            final = folder / p.name
            try:
                _fsync(p)
                os.replace(p, final)
            except OSError as exc:
                raise OutputError(f"cannot write {final}: {os_error_reason(exc)}", 1) from None
            done.append(final)
    except OSError as exc:
        name = _failed_file(exc, tmp)
        raise OutputError(f"cannot write {folder / name if name else folder}: {os_error_reason(exc)}", 1) from None
    finally:
        try:
            if tmp.is_dir():
                for q in tmp.iterdir():
                    q.unlink(missing_ok=True)
                tmp.rmdir()
        except OSError:
            pass  # removed by remove_temp_files when the folder is next used
    return done


# -- the manifest (run.toml) ------------------------------------------------------------
def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def versions() -> dict[str, str]:
    """The versions that can change a result: this package, SUMO, Python."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        ours = version("aeb-cosim")
    except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
        ours = "unknown"
    import libsumo

    sumo = str(libsumo.getVersion()[1]).removeprefix("SUMO ").strip()
    return {"aeb_cosim": ours, "sumo": sumo, "python": platform.python_version()}


def toml_data(value: Any) -> Any:
    """Plain data TOML can hold: None dropped (in tables and lists), tuples as lists, paths as text."""
    if isinstance(value, dict):
        return {str(k): toml_data(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [toml_data(v) for v in value if v is not None]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars
        return value.item()
    return value


def make_manifest(command: str, argv: list[str], inputs: dict) -> dict:
    """What ``run.toml`` records: command, argv, start time, versions and the resolved inputs."""
    return toml_data(
        {"command": command, "argv": list(argv), "started": _now(), "versions": versions(), "inputs": inputs}
    )


def write_manifest(folder: Path, manifest: dict, name: str = MANIFEST_NAME) -> Path:
    """``manifest`` as ``folder/<name>`` (default ``run.toml``), written atomically."""
    return write_text(Path(folder) / name, tomli_w.dumps(toml_data(manifest)))


def finish_manifest(folder: Path, manifest: dict) -> Path:
    """Record in ``run.toml`` that the run finished (adds ``finished``, the time)."""
    manifest["finished"] = _now()
    return write_manifest(folder, manifest)


def read_manifest(folder: Path, name: str = MANIFEST_NAME) -> dict | None:
    """``folder/<name>`` (default ``run.toml``) as a dict; None if there is none.

    Raises :class:`OutputError` (exit code 2) if it exists but is not valid TOML.
    """
    path = Path(folder) / name
    if not path.is_file():
        return None
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise OutputError(
            f"{path}: cannot read it ({exc}); add --force to replace this folder's results, or choose another --out", 2
        ) from None


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_DOTTED_PART = re.compile(r'"(?:[^"\\]|\\.)*"|[^."]+')


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _key_part(k: str) -> str:
    """A table key as a part of a dotted key: bare, or quoted (as TOML does) if it has a dot or
    another character a bare key cannot hold (a batch's ``[set]`` key ``"sensor.range_m"``)."""
    return k if _BARE_KEY.fullmatch(k) else json.dumps(k)


def _differences(a: Any, b: Any, path: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            part = _key_part(str(k))
            out += _differences(a.get(k), b.get(k), f"{path}.{part}" if path else part)
        return out
    return [] if _same(a, b) else [path]


def manifest_differences(old: dict, new: dict) -> list[str]:
    """Dotted keys in which two manifests' inputs differ (only :data:`COMPARED_KEYS`).

    ``new`` is compared as it will read back from ``run.toml`` (TOML round trip), so a
    tuple and a list, or a dropped None, do not count as a difference.
    """
    new = tomllib.loads(tomli_w.dumps(toml_data(new)))
    return _differences({k: old.get(k) for k in COMPARED_KEYS}, {k: new.get(k) for k in COMPARED_KEYS}, "")


def same_inputs(old: dict, new: dict) -> bool:
    """True if two manifests record the same command, versions and inputs."""
    return not manifest_differences(old, new)


def _lookup(d: dict | None, dotted: str) -> Any:
    """The value at a dotted key of :func:`_differences` (quoted parts may hold dots)."""
    for part in _DOTTED_PART.findall(dotted):
        if not isinstance(d, dict):
            return None
        d = d.get(json.loads(part) if part.startswith('"') else part)
    return d


def _short(v: Any, width: int = 40) -> str:
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list) and any(isinstance(x, dict) for x in v):
        return f"{len(v)} tables"
    text = "(none)" if v is None else repr(v)
    return text if len(text) <= width else text[: width - 3] + "..."


def claim_out_dir(folder: Path, manifest: dict, force: bool = False) -> bool:
    """Make ``folder`` this run's output folder and record ``manifest`` in its ``run.toml``.

    Checks the folder (:func:`check_out_dir`) and removes temporary files a killed run
    left behind. Then:

    - ``force``: removes the previous results (:func:`remove_outputs`); returns False;
    - no results of ours in the folder (a ``run.toml`` alone does not count): returns
      False (a fresh folder);
    - a ``run.toml`` with the same inputs (:func:`same_inputs`): returns True, the
      previous results stay (to be resumed or rewritten);
    - otherwise raises :class:`OutputError` (exit code 2) naming the first differing
      inputs and ``--force``.
    """
    return claim_folder(
        folder,
        manifest,
        force,
        name=MANIFEST_NAME,
        results=lambda f: [p for p in tool_outputs(f) if p.name != MANIFEST_NAME],
        remove_results=remove_outputs,
        remove_temp=remove_temp_files,
    )


def claim_folder(
    folder: Path,
    manifest: dict,
    force: bool,
    *,
    name: str,
    results: Callable[[Path], list[Path]],
    remove_results: Callable[[Path], object],
    remove_temp: Callable[[Path], object],
    on_resume: Callable[[dict, dict], object] | None = None,
) -> bool:
    """:func:`claim_out_dir` for any manifest file ``name`` and any set of result files.

    ``results(folder)``: the result files of ours there (the manifest not included);
    ``remove_results`` / ``remove_temp``: remove them / a killed run's temporary files;
    ``on_resume(old, new)``: called before the new manifest is written over a resumed one
    (``aeb-cosim batch`` keeps the first start time).
    """
    folder = check_out_dir(folder)
    remove_temp(folder)
    if force:
        remove_results(folder)
        write_manifest(folder, manifest, name)
        return False
    ours = results(folder)
    if not ours:  # no results (at most the manifest of a run that wrote none): a fresh folder
        write_manifest(folder, manifest, name)
        return False
    old = read_manifest(folder, name)
    hint = "add --force to replace them, or choose another --out"
    if old is None:
        names = ", ".join(str(p.relative_to(folder)) for p in ours[:3]) + (", ..." if len(ours) > 3 else "")
        raise OutputError(
            f"--out {folder} already holds results ({names}) without a {name} recording their inputs; {hint}", 2
        )
    diff = manifest_differences(old, manifest)
    if diff:
        new = tomllib.loads(tomli_w.dumps(toml_data(manifest)))
        shown = "; ".join(f"{k}: {_short(_lookup(old, k))} -> {_short(_lookup(new, k))}" for k in diff[:3])
        more = f" (and {len(diff) - 3} more)" if len(diff) > 3 else ""
        raise OutputError(
            f"--out {folder} holds the results of a different {old.get('command', '?')} run ({shown}{more}); {hint}", 2
        )
    if on_resume is not None:
        on_resume(old, manifest)
    write_manifest(folder, manifest, name)
    return True


# -- per-test result chunks ---------------------------------------------------------------
def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in str(name))


class ChunkStore:
    """Finished result rows, one Parquet file each: ``folder/<controller>__<test_id>.parquet``.

    A row is saved atomically as soon as its test ends (:meth:`save`), so a kill or
    Ctrl-C keeps every finished test. :meth:`load` reads one back (None if it is
    missing, unreadable or not the row of that key); :meth:`finished` gives the rows
    without an ``error`` (a failed test is not finished: it runs again on resume).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    def path(self, controller: str, test_id: str) -> Path:
        """The chunk file of one (controller, test)."""
        return self.folder / f"{_safe(controller)}__{_safe(test_id)}.parquet"

    def save(self, row: dict) -> Path:
        """Write ``row`` (with ``controller`` and ``test_id``) as its chunk file."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the folder {self.folder}: {os_error_reason(exc)}", 1) from None
        import pandas as pd

        return write_parquet(self.path(row["controller"], row["test_id"]), pd.DataFrame([row]))

    def load(self, controller: str, test_id: str) -> dict | None:
        """The saved row of (controller, test_id), or None."""
        p = self.path(controller, test_id)
        if not p.is_file():
            return None
        try:
            import pandas as pd

            rows = pd.read_parquet(p).to_dict("records")
        except Exception:  # noqa: BLE001 - an unreadable chunk is simply not finished
            return None
        if len(rows) != 1 or rows[0].get("controller") != controller or rows[0].get("test_id") != test_id:
            return None
        return rows[0]

    def finished(self, keys: Iterable[tuple[str, str]]) -> dict[tuple[str, str], dict]:
        """The saved rows without an error among ``keys`` ((controller, test_id) pairs)."""
        out = {}
        for key in keys:
            row = self.load(*key)
            if row is not None and not row.get("error"):
                out[key] = row
        return out


# -- what an NCAP row records of its scenario ------------------------------------------------
def scenario_record(sc) -> dict:
    """The inputs of one scenario as flat result columns, plus the whole scenario as TOML.

    ``scenario`` (name), ``road``, ``road_friction`` and ``assumed_friction`` (as text:
    a preset name or a number), ``margin_m``, ``ego_step_s``, ``sumo_step_s``,
    ``duration_s``, ``seed``, and ``scenario_toml``: the resolved scenario, which
    ``cosim.scenario.scenario_from_dict(tomllib.loads(...))`` turns back into it.
    """
    from cosim.scenario import scenario_to_dict

    return {
        "scenario": sc.name,
        "road": sc.road,
        "road_friction": str(sc.road_friction),
        "assumed_friction": str(sc.assumed_friction),
        "margin_m": float(sc.margin_m),
        "ego_step_s": float(sc.ego_step_s),
        "sumo_step_s": float(sc.sumo_step_s),
        "duration_s": float(sc.duration_s),
        "seed": int(sc.seed),
        "scenario_toml": tomli_w.dumps(toml_data(scenario_to_dict(sc))),
    }
