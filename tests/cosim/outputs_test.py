"""Output folders (cosim.outputs and the commands): finished results are never lost, stale ones
never mixed in.

Real processes, signals and file-size limits: a real SIGINT / SIGKILL sent to a real
``aeb-cosim ncap`` subprocess, and a subprocess under ``RLIMIT_FSIZE`` whose writes fail
with EFBIG, as on a full disk. Everything else runs the commands in-process through
``cosim.cli.main``.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from cosim import outputs
from cosim.cli import main
from cosim.ncap import SUBSET_IDS, ncap_subset
from cosim.paper import PaperScenario
from cosim.run import run_ncap_test
from cosim.scenario import scenario_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TIMEOUT_S = 180.0


# -- helpers ------------------------------------------------------------------------------
def _command(*args: str) -> list[str]:
    """The installed console script if it is beside this interpreter, else ``python -m cosim.cli``."""
    script = Path(sys.executable).with_name("aeb-cosim")
    return [str(script), *args] if script.is_file() else [sys.executable, "-m", "cosim.cli", *args]


def _default_sigint() -> None:
    # A shell may start us with SIGINT ignored; Python installs its KeyboardInterrupt
    # handler only over the default disposition.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _file_size_limit(limit_bytes: int):
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write beyond the limit fails with EFBIG

    return preexec


def _chunks(out: Path) -> dict[str, tuple[int, int]]:
    """Chunk file name -> (inode, mtime_ns)."""
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / outputs.PARTS_DIR).glob("*.parquet")}


def _temp_files(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.startswith(outputs.TMP_PREFIX)]


def _start(args: list[str], tmp_path: Path, tag: str) -> tuple[subprocess.Popen, Path, Path]:
    so, se = tmp_path / f"{tag}.out", tmp_path / f"{tag}.err"
    with open(so, "w") as fo, open(se, "w") as fe:
        proc = subprocess.Popen(_command(*args), stdout=fo, stderr=fe, cwd=tmp_path, preexec_fn=_default_sigint)
    return proc, so, se


def _wait_for_first_chunk(proc: subprocess.Popen, out: Path, err: Path) -> None:
    t0 = time.monotonic()
    while not _chunks(out):
        if proc.poll() is not None:
            pytest.fail(f"aeb-cosim ncap exited ({proc.returncode}) before its first chunk: {err.read_text()[-2000:]}")
        if time.monotonic() - t0 > TIMEOUT_S:
            proc.kill()
            pytest.fail("no chunk file appeared")
        time.sleep(0.002)


def _run(args: list[str], tmp_path: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(_command(*args), capture_output=True, text=True, cwd=tmp_path, timeout=TIMEOUT_S, **kw)


@pytest.fixture(scope="module")
def warm_kernel():
    """Run one test in-process first, so the compiled ego kernel is cached before a
    subprocess runs under a file-size limit (numba writes its cache on a first compile)."""
    row = run_ncap_test(ncap_subset()[0], "smc")
    assert row["error"] == ""


# -- Ctrl-C, kill, resume -----------------------------------------------------------------
# --controller both: after the first chunk (smc CCRs-20) seven tests and the LQR gain
# schedule are left, about a second of work, so the signal surely lands mid-grid.
NCAP_ARGS = ["ncap", "--subset", "--controller", "both"]
N_TESTS = 2 * len(SUBSET_IDS)


def _check_resume(out: Path, tmp_path: Path, kept: dict) -> None:
    """Run the same command again: it runs only the missing tests and merges all of them."""
    r = _run([*NCAP_ARGS, "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resuming: {len(kept)} of {N_TESTS} tests done" in r.stdout
    now = _chunks(out)
    assert len(now) == N_TESTS
    for name, stamp in kept.items():
        assert now[name] == stamp, f"{name} was written again"  # a finished test did not run again
    df = pd.read_parquet(out / "ncap.parquet")
    assert list(zip(df["controller"], df["test_id"])) == [(c, t) for c in ("smc", "lqr") for t in SUBSET_IDS]
    assert (df["error"] == "").all()
    assert not _temp_files(out)


def test_ctrl_c_keeps_finished_tests_exits_130_and_the_same_command_resumes(tmp_path):
    out = tmp_path / "ncap"
    proc, _, err = _start([*NCAP_ARGS, "--out", str(out)], tmp_path, "first")
    _wait_for_first_chunk(proc, out, err)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=TIMEOUT_S) == 130
    stderr = err.read_text()
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("aeb-cosim ncap: interrupted;") and str(out / outputs.PARTS_DIR) in last
    kept = _chunks(out)
    assert 1 <= len(kept) < N_TESTS
    assert f"{len(kept)} of {N_TESTS} tests finished" in last
    assert not (out / "ncap.parquet").exists()  # no merged file that looks complete
    assert not _temp_files(out)
    for name in kept:  # every kept chunk is a whole, good row
        row = pd.read_parquet(out / outputs.PARTS_DIR / name).to_dict("records")
        assert len(row) == 1 and row[0]["error"] == "" and f"{row[0]['controller']}__{row[0]['test_id']}" in name
    _check_resume(out, tmp_path, kept)


def test_kill_keeps_finished_tests_and_the_same_command_resumes(tmp_path):
    out = tmp_path / "ncap"
    proc, _, err = _start([*NCAP_ARGS, "--out", str(out)], tmp_path, "first")
    _wait_for_first_chunk(proc, out, err)
    proc.kill()
    assert proc.wait(timeout=TIMEOUT_S) == -signal.SIGKILL
    kept = _chunks(out)
    assert 1 <= len(kept) < N_TESTS
    for name in kept:
        assert len(pd.read_parquet(out / outputs.PARTS_DIR / name)) == 1
    _check_resume(out, tmp_path, kept)  # also removes a temporary file the kill may have left


def test_a_failed_test_runs_again_on_resume(tmp_path, capsys):
    out = tmp_path / "ncap"
    args = ["ncap", "--subset", "--controller", "smc", "--out", str(out)]
    assert main(args) == 0
    store = outputs.ChunkStore(out / outputs.PARTS_DIR)
    failed = store.load("smc", "CCRs-50")
    failed["error"] = "RuntimeError: SUMO went away"  # the row a test that raised leaves
    store.save(failed)
    before = _chunks(out)
    capsys.readouterr()
    assert main(args) == 0
    assert f"resuming: {len(SUBSET_IDS) - 1} of {len(SUBSET_IDS)} tests done" in capsys.readouterr().out
    after = _chunks(out)
    assert after["smc__CCRs-50.parquet"] != before["smc__CCRs-50.parquet"]
    assert {k: v for k, v in after.items() if k != "smc__CCRs-50.parquet"} == {
        k: v for k, v in before.items() if k != "smc__CCRs-50.parquet"
    }
    assert store.load("smc", "CCRs-50")["error"] == ""
    assert (pd.read_parquet(out / "ncap.parquet")["error"] == "").all()


def test_ncap_parquet_carries_end_reason_final_gap_and_the_test_inputs(tmp_path, capsys):
    out = tmp_path / "ncap"
    assert main(["ncap", "--subset", "--controller", "smc", "--out", str(out)]) == 0
    total = [line for line in capsys.readouterr().out.splitlines() if line.startswith("total:")]
    assert len(total) == 1 and "(--subset: 4 of the grid's 30 tests, not a rating)" in total[0]  # said plainly
    df = pd.read_parquet(out / "ncap.parquet")
    assert set(df["end_reason"]) <= {"contact", "at_rest", "slower_than_target", "end_of_road", "duration"}
    assert df.set_index("test_id").loc["CCRm-50", "end_reason"] == "slower_than_target"
    assert (df["final_gap_m"] > 0).all()
    assert {"road_friction", "margin_m", "ego_step_s", "sumo_step_s", "duration_s", "seed"} <= set(df.columns)
    for _, row in df.iterrows():  # the whole resolved scenario of each test, as TOML
        sc = scenario_from_dict(tomllib.loads(row["scenario_toml"]))
        assert (sc.ego_speed_kmh, sc.ncap.family, sc.controller) == (row["ego_speed_kmh"], row["family"], "smc")
        assert sc.ncap_test().test_id == row["test_id"]


# -- stale folders, --force, same inputs -----------------------------------------------------
def test_paper_refuses_a_folder_of_a_different_run_and_force_replaces_only_our_files(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["paper", "--controller", "smc", "--out", str(out)]) == 0
    summary = (out / "summary.json").read_bytes()
    assert len(list((out / "figures").glob("*.png"))) == 5
    (out / "notes.txt").write_text("mine\n")
    (out / "figures" / "sketch.png").write_bytes(b"not ours")
    capsys.readouterr()

    assert main(["paper", "--controller", "lqr", "--no-figures", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "different paper run" in err and "inputs.controllers: ['smc'] -> ['lqr']" in err and "--force" in err
    assert (out / "summary.json").read_bytes() == summary and not (out / "trace_lqr.parquet").exists()

    assert main(["run", "ccrs", "--out", str(out)]) == 2  # another command: refused too
    assert "command: 'paper' -> 'run'" in capsys.readouterr().err

    assert main(["paper", "--controller", "lqr", "--no-figures", "--out", str(out), "--force"]) == 0
    assert [s["controller"] for s in json.loads((out / "summary.json").read_text())] == ["lqr"]
    assert not (out / "trace_smc.parquet").exists()
    assert not list((out / "figures").glob("fig*.png"))  # the first run's figures are gone
    assert (out / "notes.txt").read_text() == "mine\n"  # the user's files are not
    assert (out / "figures" / "sketch.png").read_bytes() == b"not ours"
    assert tomllib.loads((out / "run.toml").read_text())["inputs"]["controllers"] == ["lqr"]


def test_same_inputs_rewrite_and_versions_count_but_times_do_not(tmp_path, capsys):
    out = tmp_path / "r"
    args = ["run", "ccrs", "--set", "ego_speed_kmh=20", "--out", str(out)]
    assert main(args) == 0
    assert main([*args[:4], "--out", str(out), "--set", "ego_speed_kmh=20"]) == 0  # same inputs, other argv
    manifest = (out / "run.toml").read_text()
    data = tomllib.loads(manifest)
    data["started"] = "1999-01-01T00:00:00+00:00"
    outputs.write_manifest(out, data)
    assert main(args) == 0  # the time is not an input
    data = tomllib.loads((out / "run.toml").read_text())
    data["versions"]["sumo"] = "0.1.0"
    outputs.write_manifest(out, data)
    capsys.readouterr()
    assert main(args) == 2  # results of another SUMO are stale
    assert "versions.sumo: '0.1.0' ->" in capsys.readouterr().err
    assert main([*args, "--force"]) == 0


def test_results_without_a_manifest_are_refused(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    pd.DataFrame({"x": [1.0]}).to_parquet(out / "ncap.parquet")  # what an older version left
    assert main(["ncap", "--subset", "--controller", "smc", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "ncap.parquet" in err and "run.toml" in err and "--force" in err
    assert list(pd.read_parquet(out / "ncap.parquet").columns) == ["x"]


def test_run_toml_records_command_inputs_and_versions(tmp_path):
    import libsumo

    out = tmp_path / "paper"
    assert main(["paper", "--controller", "smc", "--no-figures", "--out", str(out)]) == 0
    m = tomllib.loads((out / "run.toml").read_text())
    assert m["command"] == "paper"
    assert m["argv"] == ["aeb-cosim", "paper", "--controller", "smc", "--no-figures", "--out", str(out)]
    assert m["versions"] == {
        "aeb_cosim": importlib.metadata.version("aeb-cosim"),
        "sumo": libsumo.getVersion()[1].removeprefix("SUMO "),
        "python": platform.python_version(),
    }
    assert m["inputs"]["controllers"] == ["smc"]
    assert scenario_from_dict(m["inputs"]["scenarios"]["smc"]) == PaperScenario().scenario("smc")
    assert m["started"] <= m["finished"]

    out = tmp_path / "ncap"
    assert main(["ncap", "--subset", "--controller", "smc", "--out", str(out)]) == 0
    m = tomllib.loads((out / "run.toml").read_text())
    assert m["command"] == "ncap" and m["inputs"]["controllers"] == ["smc"]
    assert [t["test_id"] for t in m["inputs"]["tests"]] == list(SUBSET_IDS)
    ccrb = m["inputs"]["tests"][-1]
    assert (ccrb["family"], ccrb["target_decel_mps2"], ccrb["headway_m"]) == ("CCRb", 6.0, 12.0)
    assert "headway_m" not in m["inputs"]["tests"][0]  # None is left out
    assert sorted(m["inputs"]["presets"]) == ["ccrb", "ccrm", "ccrs"]
    assert scenario_from_dict(m["inputs"]["presets"]["ccrs"]).ncap.family == "CCRs"

    out = tmp_path / "run"
    assert main(["run", "ccrs", "--set", "ego_speed_kmh=30", "--out", str(out)]) == 0
    m = tomllib.loads((out / "run.toml").read_text())
    assert m["command"] == "run" and m["inputs"]["scenario"]["ego_speed_kmh"] == 30.0


# -- bad --out --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "command", [["paper", "--no-figures"], ["run", "ccrs"], ["ncap", "--subset"]], ids=lambda c: c[0]
)
@pytest.mark.parametrize("where", ["file", "under_a_file", "proc", "sys"])
def test_bad_out_is_a_named_error_before_any_run(tmp_path, capsys, command, where):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = {
        "file": a_file,
        "under_a_file": a_file / "results",
        "proc": Path("/proc/self/aeb-out"),
        "sys": Path("/sys/aeb-out"),
    }[where]
    t0 = time.perf_counter()
    assert main([*command, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"aeb-cosim {command[0]}: --out {out}:") and len(err.splitlines()) == 1
    assert {"file": "is a file", "under_a_file": "Not a directory", "proc": "inside /proc", "sys": "inside /sys"}[
        where
    ] in err
    assert time.perf_counter() - t0 < 5.0  # refused up front, nothing was simulated
    assert a_file.read_text() == "x"


def test_check_out_dir_creates_the_folder_and_leaves_no_probe(tmp_path):
    out = outputs.check_out_dir(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []


# -- full disk ----------------------------------------------------------------------------
def test_full_disk_keeps_the_previous_result_and_leaves_no_truncated_file(tmp_path, warm_kernel):
    out = tmp_path / "r"
    args = ["run", "ccrs", "--out", str(out)]
    assert main(args) == 0  # a good result, then the same run on a full disk
    trace, summary = (out / "trace.parquet").read_bytes(), (out / "summary.json").read_bytes()
    assert len(trace) > 64 * 1024
    r = _run(args, tmp_path, preexec_fn=_file_size_limit(64 * 1024))
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr
    assert err[-1] == f"aeb-cosim run: cannot write {out / 'trace.parquet'}: File too large"
    assert (out / "trace.parquet").read_bytes() == trace  # not truncated, not replaced
    assert (out / "summary.json").read_bytes() == summary
    assert not _temp_files(out)


def test_full_disk_during_ncap_then_the_same_command_finishes(tmp_path, warm_kernel):
    out = tmp_path / "n"
    args = ["ncap", "--subset", "--controller", "smc", "--out", str(out)]
    r = _run(args, tmp_path, preexec_fn=_file_size_limit(8 * 1024))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"aeb-cosim ncap: cannot write {out}/") and last.endswith(": File too large")
    assert not list(out.rglob("*.parquet")) and not _temp_files(out)
    assert main(args) == 0
    assert len(pd.read_parquet(out / "ncap.parquet")) == len(SUBSET_IDS)


def test_full_disk_while_drawing_figures_is_reported_and_leaves_no_png(tmp_path):
    src = tmp_path / "src"
    assert main(["paper", "--controller", "smc", "--no-figures", "--out", str(src)]) == 0
    figures = tmp_path / "figures"
    code = textwrap.dedent(f"""
        import json, sys
        import pandas as pd
        from analysis.figures import paper_figures
        from cosim.outputs import OutputError, write_figures
        trace = pd.read_parquet({str(src / "trace_smc.parquet")!r})
        s = json.loads(open({str(src / "summary.json")!r}).read())[0]
        try:
            write_figures(__import__("pathlib").Path({str(figures)!r}),
                          lambda tmp: paper_figures(trace, "smc", tmp, s["t_release_s"], s["t_reengage_s"]))
        except OutputError as exc:
            print(exc, file=sys.stderr)
            sys.exit(exc.exit_code)
    """)
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        preexec_fn=_file_size_limit(16 * 1024),
    )
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip() == f"cannot write {figures / 'fig03_smc_speed_desired_vs_actual.png'}: File too large"
    assert figures.is_dir() and list(figures.iterdir()) == []  # no PNG, no temporary folder


# -- the atomic writers ---------------------------------------------------------------------
def test_a_failing_writer_leaves_the_old_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "x.parquet"
    outputs.write_parquet(path, pd.DataFrame({"a": [1.0, 2.0]}))
    old = path.read_bytes()
    bad = pd.DataFrame({"a": [1.0, "text"]})  # pyarrow cannot store this column
    with pytest.raises((TypeError, ValueError)):
        outputs.write_parquet(path, bad)
    assert path.read_bytes() == old and not _temp_files(tmp_path)


def test_write_json_writes_nan_as_null(tmp_path):
    path = outputs.write_json(tmp_path / "s.json", [{"a": float("nan"), "b": 1.5}])
    assert json.loads(path.read_text()) == [{"a": None, "b": 1.5}]
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~_umask())  # a normal file, not a private temp


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_ncap_progress_in_a_log_is_plain_lines(tmp_path):
    """With stderr redirected, `aeb-cosim ncap` writes one plain line per test, no carriage returns."""
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "ncap", "--subset", "--controller", "smc", "--out", str(tmp_path / "ncap")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr
    lines = [line for line in p.stderr.splitlines() if line.startswith("NCAP smc: ")]
    assert lines[-1].startswith("NCAP smc: 4/4 tests") and len(lines) == 4
