"""The toolkit installed like any package: a real wheel built by pip runs from an empty folder.

An editable install finds the road networks and the presets in the source checkout, so it
cannot show that they ship. Here pip builds a wheel of a copy of the project (build
isolation on, as ``pip install -e .`` does: pip fetches setuptools and wheel from the
index), and the wheel is installed where the checkout is out of reach:

* default suite: ``pip install --no-deps --target SITE`` and ``PYTHONPATH=SITE``, with the
  dependencies coming from the running venv;
* ``slow``: a fresh venv, ``pip install WHEEL`` with its dependencies, and the ``aeb-cosim``
  entry point.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

import cosim
from cosim.network import NETWORKS
from cosim.presets import PRESET_DIR, preset_names, preset_path

REPO = Path(__file__).resolve().parents[2]

# Top-level entries of the checkout a wheel build has no business reading.
_SKIP_TOP = {".git", ".venv", "venv", "build", "dist", "results", ".pytest_cache", "tests", "benchmarks", ".ci"}
# Build and run artefacts at any depth (compiled bytecode, numba caches, old metadata, the
# extension an editable install built in place: the wheel build must compile its own).
_SKIP_ANY = ("__pycache__", ".egg-info", ".pyc", ".nbi", ".nbc", ".so")

PIP_TIMEOUT_S = 600
RUN_TIMEOUT_S = 300


def _copy_project(dest: Path) -> Path:
    """Copy the project sources to ``dest``, so the build writes nothing into the checkout."""

    def ignore(folder: str, names: list[str]) -> set[str]:
        top = Path(folder).resolve() == REPO
        return {n for n in names if (top and n in _SKIP_TOP) or n.endswith(_SKIP_ANY)}

    shutil.copytree(REPO, dest, ignore=ignore)
    return dest


def _run(cmd: list[str], *, timeout: float, **kwargs) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert proc.returncode == 0, (
        f"{' '.join(map(str, cmd))} exited with {proc.returncode}\n"
        f"--- stdout ---\n{proc.stdout[-4000:]}\n--- stderr ---\n{proc.stderr[-4000:]}"
    )
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A wheel of the project, built by pip from a copy of the checkout."""
    root = tmp_path_factory.mktemp("wheel-build")
    src = _copy_project(root / "src")
    out = root / "wheels"
    _run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--wheel-dir", str(out)],
        timeout=PIP_TIMEOUT_S,
        cwd=root,
        env=dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1"),
    )
    wheels = sorted(out.glob("aeb_cosim-*.whl"))
    assert len(wheels) == 1, f"expected one aeb_cosim wheel in {out}, found {[w.name for w in out.iterdir()]}"
    return wheels[0]


def test_preset_lookup() -> None:
    assert PRESET_DIR == Path(cosim.__file__).resolve().parent / "scenarios"
    assert preset_names() == sorted(f.stem for f in PRESET_DIR.glob("*.toml"))
    assert preset_path("ccrs") == PRESET_DIR / "ccrs.toml" and preset_path("ccrs").is_file()
    for not_a_preset in ("nope", "ccrs.toml", "../scenarios/ccrs", "scenarios/ccrs", "", ".hidden"):
        assert preset_path(not_a_preset) is None, not_a_preset


def test_wheel_ships_presets_and_networks(wheel: Path) -> None:
    presets = preset_names()
    assert {"paper", "ccrs", "ccrm", "ccrb", "traffic"} <= set(presets)
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        for p in presets:
            assert f"cosim/scenarios/{p}.toml" in names, p
        assert {"cosim/presets.py", "sumo_nets/__init__.py", "sumo_nets/README.md"} <= names
        for name, road in NETWORKS.items():
            for f in (road.nodes, road.edges, road.net):
                member = f"sumo_nets/{f.name}"
                assert member in names, (name, member)
                assert zf.read(member) == f.read_bytes(), f"{member} in the wheel differs from {f}"
    assert {"sumo_nets/straight.net.xml", "sumo_nets/multilane.net.xml"} <= names
    # the compiled per-slot libsumo calls of lead batches (cosim/batch/_slot_calls.cpp), built by the wheel build
    assert [n for n in names if n.startswith("cosim/batch/_slot_calls.") and n.endswith(".so")], (
        "no cosim/batch/_slot_calls*.so"
    )
    # Only the packages: no tests, benchmarks or the old top-level preset folder.
    assert not {n for n in names if n.startswith(("tests/", "benchmarks/", "scenarios/"))}


def test_installed_wheel_runs_presets_from_an_empty_folder(wheel: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    _run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(site), str(wheel)],
        timeout=PIP_TIMEOUT_S,
        env=dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1"),
    )
    work = tmp_path / "empty"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))

    # The interpreter started like the run below imports the installed copy, not the checkout.
    probe = _run(
        [
            sys.executable,
            "-c",
            "import json, cosim, cosim.cli, sumo_nets, cosim.network as n, cosim.presets as p, "
            "cosim.batch.shared_roads as m; "
            "print(json.dumps([cosim.__file__, cosim.cli.__file__, sumo_nets.__file__, m._slot_calls.__file__, "
            "str(n.NET_DIR), str(n.NETWORKS['straight'].net), str(p.PRESET_DIR), p.preset_names()]))",
        ],
        timeout=RUN_TIMEOUT_S,
        cwd=work,
        env=env,
    )
    *files, presets = json.loads(probe.stdout)
    for f in files:
        assert Path(f).resolve().is_relative_to(site.resolve()), f"{f} is not in the installed copy {site}"
    assert presets == preset_names()

    out = tmp_path / "out-ccrs"
    run = _run(
        [sys.executable, "-m", "cosim.cli", "run", "ccrs", "--out", str(out)], timeout=RUN_TIMEOUT_S, cwd=work, env=env
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "ccrs" and summary["test_id"] == "CCRs-50", summary
    assert summary["end_reason"] == "at_rest" and summary["sim_time_s"] > 1.0, summary  # a whole test, not one step
    assert (out / "trace.parquet").stat().st_size > 0
    assert "results in" in run.stdout

    # The paper command (the first symptom: "straight.net.xml not accessible").
    paper = tmp_path / "out-paper"
    _run(
        [sys.executable, "-m", "cosim.cli", "paper", "--controller", "smc", "--no-figures", "--out", str(paper)],
        timeout=RUN_TIMEOUT_S,
        cwd=work,
        env=env,
    )
    [smc] = json.loads((paper / "summary.json").read_text())
    assert smc["controller"] == "smc" and smc["collision"] is False and smc["t_stop_s"] > 1.0, smc
    assert list(work.iterdir()) == [], "the runs wrote into the working folder"


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_runs_the_entry_point(wheel: Path, tmp_path: Path) -> None:
    """``pip install WHEEL`` (with dependencies) into a new venv, then ``aeb-cosim`` from an empty folder."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    bindir = env_dir / ("Scripts" if os.name == "nt" else "bin")
    python = bindir / ("python.exe" if os.name == "nt" else "python")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SUMO_HOME", "VIRTUAL_ENV")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    _run([str(python), "-m", "pip", "install", str(wheel)], timeout=3 * PIP_TIMEOUT_S, env=env)

    work = tmp_path / "empty"
    work.mkdir()
    probe = _run(
        [str(python), "-c", "import cosim, sumo_nets; print(cosim.__file__); print(sumo_nets.__file__)"],
        timeout=RUN_TIMEOUT_S,
        cwd=work,
        env=env,
    )
    for f in probe.stdout.split():
        assert Path(f).resolve().is_relative_to(env_dir.resolve()), f

    cli = bindir / ("aeb-cosim.exe" if os.name == "nt" else "aeb-cosim")
    out = tmp_path / "out-ccrs"
    _run([str(cli), "run", "ccrs", "--out", str(out)], timeout=RUN_TIMEOUT_S, cwd=work, env=env)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "ccrs" and summary["end_reason"] == "at_rest" and summary["sim_time_s"] > 1.0, summary

    paper = tmp_path / "out-paper"
    _run([str(cli), "paper", "--out", str(paper)], timeout=RUN_TIMEOUT_S, cwd=work, env=env)
    assert [s["controller"] for s in json.loads((paper / "summary.json").read_text())] == ["smc", "lqr"]
    assert len(list((paper / "figures").glob("*.png"))) == 10
    assert list(work.iterdir()) == [], "the runs wrote into the working folder"
