"""The scenario presets shipped with the package (``cosim/scenarios/*.toml``).

The presets are package data: they are read through
``importlib.resources.files("cosim") / "scenarios"``, so they are found the same
way in a source checkout, an editable install and an installed wheel.

    >>> preset_names()                       # doctest: +SKIP
    ['ccrb', 'ccrm', 'ccrs', 'paper', 'traffic']
    >>> preset_path("ccrs").name             # doctest: +SKIP
    'ccrs.toml'
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["PRESET_DIR", "preset_dir", "preset_names", "preset_path"]


def preset_dir() -> Path:
    """The directory holding the preset TOML files.

    Raises
    ------
    RuntimeError
        If the package is not installed as plain files (e.g. imported from a
        zip archive): the presets are then no file-system directory.
    """
    where = files("cosim") / "scenarios"
    if not isinstance(where, Path):
        raise RuntimeError(
            f"the scenario presets are not a file-system directory ({where!r}): "
            "install aeb-cosim as plain files (pip install), not as a zip archive"
        )
    return where


PRESET_DIR: Path = preset_dir()
"""Directory of the preset TOML files (``cosim/scenarios``)."""


def preset_names() -> list[str]:
    """The preset names (the stems of ``cosim/scenarios/*.toml``), sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml") if p.is_file())


def preset_path(name: str) -> Path | None:
    """The TOML file of the preset ``name``, or None if there is no such preset.

    ``name`` is a bare preset name such as ``"ccrs"``; anything else (a path, a
    name with a suffix or a directory part) is no preset and gives None.
    """
    if not name or name != Path(name).name or name.startswith("."):
        return None
    path = PRESET_DIR / f"{name}.toml"
    return path if path.is_file() else None
