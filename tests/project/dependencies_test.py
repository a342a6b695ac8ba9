"""Every module the installed packages import is declared in pyproject.toml, for every Python it allows.

A plain ``pip install .`` installs the declared dependencies only; an import of anything
else fails on a fresh machine at the first run. The check reads the import statements of
the installed packages (``aeb``, ``cosim``, ``analysis``, ``sumo_nets``) and maps each
top-level name to its distribution; a standard-library module that is new in a Python the
project allows (``tomllib`` came with 3.11) must be imported with a fallback whose
distribution is declared for the older Pythons.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("aeb", "cosim", "analysis", "sumo_nets")
#: Standard-library modules younger than the oldest Python allowed (requires-python >= 3.10).
NEWER_STDLIB = {"tomllib": "3.11"}


def declared() -> dict[str, str]:
    """Declared distributions (normalised names) -> their environment marker ('' for none)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    out = {}
    for req in project["dependencies"]:
        m = re.match(r"([A-Za-z0-9_.\-]+)(?:\[([^\]]*)\])?", req)
        marker = req.split(";", 1)[1].strip() if ";" in req else ""
        # an extra that names a distribution ("dask[distributed]") declares that one too
        for name in [m.group(1), *(m.group(2) or "").split(",")]:
            if name.strip():
                out[re.sub(r"[-_.]+", "-", name.strip()).lower()] = marker
    return out


def imports() -> dict[str, list[str]]:
    """Top-level names imported by the packages' modules -> where (file:line)."""
    found: dict[str, list[str]] = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                for n in names:
                    found.setdefault(n.split(".")[0], []).append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return found


def test_every_third_party_import_is_a_declared_dependency():
    deps = declared()
    dists = importlib.metadata.packages_distributions()
    missing = {}
    for name, where in sorted(imports().items()):
        if name in sys.stdlib_module_names or name in PACKAGES or name in NEWER_STDLIB:
            continue
        owners = {re.sub(r"[-_.]+", "-", d).lower() for d in dists.get(name, [])}
        if name == "tomli":  # the fallback for tomllib: checked below
            continue
        if not owners & set(deps):
            missing[name] = where[:3]
    assert not missing, f"imported but not declared in pyproject.toml's dependencies: {missing}"


def test_a_stdlib_module_newer_than_the_oldest_python_has_a_declared_fallback():
    deps = declared()
    found = imports()
    assert "tomllib" in found  # the check below checks something
    for module, since in NEWER_STDLIB.items():
        for where in found.get(module, []):
            path, line = where.split(":")
            text = (ROOT / path).read_text().splitlines()
            block = "\n".join(text[int(line) - 3 : int(line) + 3])
            guarded = "except ImportError" in block or "sys.version_info >= (3, 11)" in block
            assert guarded and "import tomli as tomllib" in block, (
                f"{where}: {module} (Python >= {since}) imported without the tomli fallback"
            )
        assert "tomli" in deps, "tomli is not declared"
        assert deps["tomli"].replace(" ", "") in ('python_version<"3.11"', "python_version<'3.11'"), deps["tomli"]
