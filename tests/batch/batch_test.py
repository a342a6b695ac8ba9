"""The executor of ``aeb-cosim batch`` (cosim.batch): workers, atomic parts, resume, failures, Dask, CLI.

Real runs (libsumo, the ego kernel), real worker processes, real Parquet, real signals
(SIGKILL and SIGINT to an ``aeb-cosim batch`` subprocess) and a real dying worker (the
``AEB_COSIM_TEST_CRASH_SAMPLE`` hook makes it ``os._exit(3)``).

The batch configurations are real :mod:`cosim.batch.config` ones: batch TOML files in the
real format (a ``ccrs`` base, ``[set]`` overrides, a uniform ``ego_speed_kmh``), read by
:func:`cosim.batch.config.load_batch_config` in the CLI and built with
:func:`cosim.batch.config.batch_config_from_dict` here; the workers rebuild them from
``config.to_dict()`` with the default factory. A CLI subprocess only flushes parts more
often (``FLUSH_S = 0.2``, see :func:`_cli_command`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
import tomli_w

import cosim
from cosim import batch
from cosim.batch import chunks as chunk_plan
from cosim.batch import folder, worker
from cosim.batch import parts as part_files
from cosim.batch.config import BatchConfig, batch_config_from_dict, load_batch_config
from cosim.batch.chunk_runner import OUTCOME_COLUMNS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TIMEOUT_S = 180.0
ROOT = Path(cosim.__file__).resolve().parents[1]


# subprocesses import this checkout (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("worktree_on_path")


# Short CCRs runs: a 12 m sensor and 4.5 s, so the faster samples collide (about 30-60 ms a run;
# the ego meets the stationary target at about 4 s, so a shorter duration would end before it).
BASE_SET = {"duration_s": 4.5, "ego_step_s": 0.002, "sensor.range_m": 12}


def config_dict(
    n: int = 8, controllers=("smc", "lqr"), seed: int = 3, name: str = "tiny", low: float = 30.0, high: float = 60.0
) -> dict:
    """A batch file's content in the real format of cosim.batch.config."""
    return {
        "name": name,
        "base": "ccrs",
        "controllers": list(controllers),
        "n": n,
        "seed": seed,
        "set": dict(BASE_SET),
        "fields": {"ego_speed_kmh": {"dist": "uniform", "low": low, "high": high}},
    }


def config(**kw) -> BatchConfig:
    return batch_config_from_dict(config_dict(**kw))


def write_config(tmp_path: Path, **kw) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(tomli_w.dumps(config_dict(**kw)))
    return p


def _cli_command(*args: str) -> list[str]:
    """``aeb-cosim ARGS`` in a subprocess, flushing parts every 0.2 s (so a kill finds some)."""
    code = (
        "import sys; from cosim.batch import scheduler; scheduler.FLUSH_S = 0.2; from cosim.cli import main; "
        "sys.exit(main(sys.argv[1:]))"
    )
    return [sys.executable, "-c", code, *args]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _parts(out: Path) -> list[Path]:
    return sorted((out / batch.RESULTS_DIR).glob("part-*.parquet"))


def _table(out: Path) -> pd.DataFrame:
    df = pd.read_parquet(out / batch.RESULTS_DIR)
    return df.sort_values(["sample_id", "controller"]).reset_index(drop=True)


def _temp_files(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.startswith(".aeb-tmp-")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of 24 samples x 2 controllers, one worker: the table the others must equal."""
    out = tmp_path_factory.mktemp("ref") / "ref"
    s = batch.run_batch(config(n=24), out, workers=1, chunk_size=24, progress=False)
    return s.table


@pytest.fixture(scope="module")
def reference_smc(reference):
    """The SMC rows of the reference: what a batch of the same samples with SMC alone must give."""
    return reference[reference["controller"] == "smc"].reset_index(drop=True)


# -- the table ------------------------------------------------------------------------------
def test_workers_and_chunk_sizes_give_the_same_table(tmp_path, reference):
    df = reference
    assert len(df) == 48 and not df.duplicated(["sample_id", "controller"]).any()
    assert (df["status"] == "ok").all(), df["error"].unique()
    assert 0 < df["collision"].sum() < 48  # both outcomes occur
    assert list(df.columns) == [
        "sample_id",
        "controller",
        "ego_speed_kmh",
        "weight",
        *OUTCOME_COLUMNS,
        "status",
        "error",
    ]
    cfg = config(n=24)
    drawn = {s.sample_id: s.values["ego_speed_kmh"] for s in cfg.samples()}  # the real config's draws
    assert list(df["ego_speed_kmh"]) == [drawn[i] for i in df["sample_id"]] and len(set(drawn.values())) == 24
    assert (df["sim_time_s"] > 4.0).all()  # the runs played out
    s = batch.run_batch(cfg, tmp_path / "w2", workers=2, chunk_size=5, progress=False)
    pd.testing.assert_frame_equal(s.table, reference)
    pd.testing.assert_frame_equal(_table(tmp_path / "w2"), reference)
    assert len(_parts(tmp_path / "w2")) >= 1
    man = tomllib.loads((tmp_path / "w2" / "batch.toml").read_text())
    assert man["command"] == "batch" and man["inputs"]["config"] == cfg.to_dict()
    assert batch_config_from_dict(man["inputs"]["config"]).samples() == cfg.samples()  # what a worker rebuilds
    assert {"aeb_cosim", "sumo", "python"} <= set(man["versions"]) and "started" in man and "finished" in man
    log = (tmp_path / "w2" / "batch.log").read_text()
    assert "start:" in log and "part part-" in log and "summary:" in log


def test_guided_chunks_cover_every_sample_once_and_shrink_towards_the_end():
    todo = {i: ("smc", "lqr") for i in range(5000)}
    todo.update({i: ("lqr",) for i in range(100, 140)})  # a resumed batch: some samples miss one controller
    size = chunk_plan.auto_chunk_size(len(todo), 2)
    chunks = chunk_plan.plan_chunks(todo, size, guided_workers=2)
    ids = sorted(i for c in chunks for i in c.ids)
    assert ids == list(range(5000))
    assert all(todo[i] == c.controllers for c in chunks for i in c.ids)
    sizes = [len(c.ids) for c in chunks]
    assert max(sizes) == size == 500 and sizes[-1] <= chunk_plan.MIN_GUIDED_CHUNK
    tail = [len(c.ids) for c in chunks if c.ids[0] >= 2500]
    assert tail == sorted(tail, reverse=True) and sum(tail[-4:]) < size  # the last four: less than one full chunk
    # in the order they run, whatever their controllers: the resumed samples' small chunks come at
    # the end too (before, ordered by first sample id, their 8-sample chunk ran among the first)
    assert sizes == sorted(sizes, reverse=True)
    fixed = chunk_plan.plan_chunks(todo, 700)  # a size given: no guiding (4960 samples with both, 40 with one)
    assert sorted(len(c.ids) for c in fixed) == [40, 60] + [700] * 7


def test_every_part_has_the_same_schema_even_all_failed(tmp_path):
    cfg = config(n=3, controllers=("smc",))
    schema = part_files.results_schema(cfg)
    store = part_files.PartStore(tmp_path / "r.parquet", schema)
    s = cfg.sample(0)
    store.write(part_files.failed_rows(s, ["smc"], "RuntimeError: boom"))
    ok = {
        "sample_id": 1,
        "controller": "smc",
        **cfg.sample(1).values,
        **{k: 1 for k in OUTCOME_COLUMNS},
        "end_reason": "duration",
        "status": "ok",
        "error": "",
    }
    store.write([ok])
    for p in store.parts():
        assert pq.read_schema(p).equals(schema, check_metadata=False)
    df = pd.read_parquet(tmp_path / "r.parquet")
    assert sorted(df["status"]) == ["failed", "ok"] and df["impact_speed_kmh"].isna().sum() == 1


def test_sampled_column_types():
    import pyarrow as pa

    assert part_files.arrow_type([1, 2], "ego_lane") == pa.int64()
    assert part_files.arrow_type([1, 2.5], "x") == pa.float64()
    assert part_files.arrow_type(["dry", 0.5], "road_friction") == pa.string()  # a preset name or a number
    assert part_files.arrow_type([True, False], "b") == pa.bool_()
    with pytest.raises(batch.BatchError, match="sampled field x"):
        part_files.arrow_type([object()], "x")


# -- resume after a real SIGKILL, Ctrl-C ----------------------------------------------------------
def _start(tmp_path: Path, args: list[str], env: dict | None = None) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / "stderr.txt"
    with open(tmp_path / "stdout.txt", "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen(
            _cli_command(*args), stdout=fo, stderr=fe, cwd=tmp_path, preexec_fn=_default_sigint, env=env
        )
    return proc, err


def _wait_for_parts(proc, out: Path, err: Path, rows: int) -> None:
    t0 = time.monotonic()
    while sum(pq.read_metadata(p).num_rows for p in _parts(out)) < rows:
        if proc.poll() is not None:
            pytest.fail(f"batch exited ({proc.returncode}) early: {err.read_text()[-2000:]}")
        if time.monotonic() - t0 > TIMEOUT_S:
            proc.kill()
            pytest.fail("no part appeared")
        time.sleep(0.01)


def _slow_env() -> dict:
    return dict(os.environ, **{worker.DELAY_ENV: "0.1"})


def test_sigkill_then_the_same_command_resumes_to_the_same_table(tmp_path, reference_smc):
    cfg = write_config(tmp_path, n=24, controllers=("smc",))
    out = tmp_path / "out"
    args = [str(cfg), "--out", str(out), "--workers", "2", "--chunk-size", "2"]
    proc, err = _start(tmp_path, ["batch", *args], env=_slow_env())
    _wait_for_parts(proc, out, err, 4)
    proc.kill()
    assert proc.wait(timeout=TIMEOUT_S) == -signal.SIGKILL
    kept = {p.name: p.stat().st_mtime_ns for p in _parts(out)}
    n_kept = len(_table(out))
    assert 4 <= n_kept < 24
    r = subprocess.run(_cli_command("batch", *args), capture_output=True, text=True, cwd=tmp_path, timeout=TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resuming: {n_kept} of 24 rows done" in r.stderr
    for name, stamp in kept.items():  # finished parts were not rewritten
        assert (out / batch.RESULTS_DIR / name).stat().st_mtime_ns == stamp
    pd.testing.assert_frame_equal(_table(out), reference_smc)
    assert not _temp_files(out)
    assert "aeb-cosim batch" in r.stdout and "--replay" in r.stdout and "collision rate" in r.stdout


def test_ctrl_c_exits_130_keeps_the_rows_and_resumes(tmp_path, reference_smc):
    cfg = write_config(tmp_path, n=24, controllers=("smc",))
    out = tmp_path / "out"
    args = [str(cfg), "--out", str(out), "--workers", "2", "--chunk-size", "3"]
    proc, err = _start(tmp_path, ["batch", *args], env=_slow_env())
    _wait_for_parts(proc, out, err, 2)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    text = err.read_text()
    assert "Traceback" not in text
    last = text.strip().splitlines()[-1]
    n_kept = len(_table(out))
    assert last == f"aeb-cosim batch: interrupted: {n_kept} of 24 rows kept in {out}/; run the same command to resume"
    assert 2 <= n_kept < 24 and not _temp_files(out)
    # the CLI's config (load_batch_config of the file) and a dict-built one are the same batch: it resumes
    assert batch.run_batch(config(n=24, controllers=("smc",)), out, workers=2, progress=False).resumed_rows == n_kept
    assert load_batch_config(cfg).to_dict() == config(n=24, controllers=("smc",)).to_dict()
    pd.testing.assert_frame_equal(_table(out), reference_smc)


def test_ctrl_c_on_a_dask_cluster_keeps_the_rows_and_resumes(tmp_path, reference_smc):
    """The same Ctrl-C on ``--scheduler local`` (a real LocalCluster with worker processes): the
    client exits 130 with the rows that came back on disk, the cluster is shut down, and the same
    command resumes to the uninterrupted table."""
    cfg = write_config(tmp_path, n=24, controllers=("smc",))
    out = tmp_path / "out"
    args = [str(cfg), "--out", str(out), "--workers", "2", "--chunk-size", "2", "--scheduler", "local"]
    proc, err = _start(tmp_path, ["batch", *args], env=_slow_env())
    _wait_for_parts(proc, out, err, 2)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=90) == 130, err.read_text()[-2000:]
    text = err.read_text()
    assert "Traceback" not in text, text[-2000:]
    n_kept = len(_table(out))
    assert f"aeb-cosim batch: interrupted: {n_kept} of 24 rows kept in {out}/" in text
    assert 2 <= n_kept < 24 and not _temp_files(out)
    r = subprocess.run(_cli_command("batch", *args), capture_output=True, text=True, cwd=tmp_path, timeout=TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resuming: {n_kept} of 24 rows done" in r.stderr
    pd.testing.assert_frame_equal(_table(out), reference_smc)


# -- failures ---------------------------------------------------------------------------------
def test_a_dying_worker_is_replaced_retried_once_then_failed(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(worker.CRASH_ENV, "2")
    cfg = config(n=6, controllers=("smc",))
    out = tmp_path / "out"
    s = batch.run_batch(cfg, out, workers=2, chunk_size=3, progress=False)
    df = s.table
    assert list(df["sample_id"]) == list(range(6))
    bad = df[df["status"] != "ok"]
    assert list(bad["sample_id"]) == [2]
    assert bad["error"].iloc[0].startswith("WorkerDied: the worker process died (exit code 3)")
    log = (out / "batch.log").read_text()
    assert "died (exit code 3)" in log and "retrying" in log and "failing" in log
    # the same command again, the worker healthy: only the failed row runs again, no duplicate
    monkeypatch.delenv(worker.CRASH_ENV)
    capsys.readouterr()
    s = batch.run_batch(cfg, out, workers=1, progress=True)  # a tqdm bar
    assert s.ran_rows == 1 and (s.table["status"] == "ok").all() and len(_table(out)) == 6
    err = capsys.readouterr().err
    assert "resuming: 5 of 6 rows done" in err and "1 failed row(s) run again" in err
    assert "6/6" in err and "failed=0" in err and "collisions=" in err


def test_a_worker_that_dies_once_is_retried_and_the_sample_succeeds(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(worker.CRASH_ENV, "1")
    monkeypatch.setenv(worker.CRASH_ONCE_ENV, str(tmp_path / "crashed"))
    cfg = config(n=4, controllers=("smc",))
    s = batch.run_batch(cfg, tmp_path / "out", workers=1, chunk_size=4, progress=False)
    assert (tmp_path / "crashed").exists()
    assert (s.table["status"] == "ok").all() and list(s.table["sample_id"]) == [0, 1, 2, 3]
    err = capsys.readouterr().err  # not a terminal: plain progress lines
    assert "batch: 4/4 samples (100 %), 0 failed," in err and "collisions" in err and "samples/s" in err


def test_full_disk_is_one_line_exit_1_and_earlier_parts_stay(tmp_path, monkeypatch, capsys):
    cfg = write_config(tmp_path, n=6, controllers=("smc",))
    out = tmp_path / "out"
    calls = {"n": 0}
    real = pq.write_table

    def full(table, where, *a, **kw):
        calls["n"] += 1
        if calls["n"] >= 2:
            raise OSError(28, "No space left on device")
        return real(table, where, *a, **kw)

    monkeypatch.setattr(pq, "write_table", full)
    from cosim.cli import main

    monkeypatch.setattr(batch, "run_batch", _with(batch.run_batch, flush_s=0.0))
    rc = main(["batch", str(cfg), "--out", str(out), "--workers", "1", "--chunk-size", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert err[-1].startswith(f"aeb-cosim batch: cannot write {out / batch.RESULTS_DIR}/part-")
    assert err[-1].endswith("No space left on device")
    parts = _parts(out)
    assert len(parts) == 1 and not _temp_files(out)
    monkeypatch.setattr(pq, "write_table", real)
    assert main(["batch", str(cfg), "--out", str(out), "--workers", "1"]) == 0
    assert len(_table(out)) == 6


def _with(func, **fixed):
    def call(*a, **kw):
        return func(*a, **{**kw, **fixed})

    return call


# -- the folder ---------------------------------------------------------------------------------
def test_a_different_config_is_refused_naming_it_and_force_replaces(tmp_path, capsys):
    from cosim.cli import main

    cfg = write_config(tmp_path, n=2, controllers=("smc",))
    out = tmp_path / "out"
    assert main(["batch", str(cfg), "--out", str(out), "--workers", "1"]) == 0
    (out / "mine.txt").write_text("user file")
    capsys.readouterr()
    assert main(["batch", str(cfg), "--out", str(out), "--workers", "1", "--seed", "9"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "inputs.config.seed: 3 -> 9" in err and "--force" in err
    # a changed [set] key with dots in its name, and a changed distribution, are named with their values
    d = config_dict(n=2, controllers=("smc",))
    d["set"]["sensor.range_m"] = 13
    d["fields"]["ego_speed_kmh"]["high"] = 61.0
    other = tmp_path / "other.toml"
    other.write_text(tomli_w.dumps(d))
    assert main(["batch", str(other), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err
    assert "inputs.config.fields.ego_speed_kmh.high: 60.0 -> 61.0" in err
    assert 'inputs.config.set."sensor.range_m": 12 -> 13' in err
    assert main(["batch", str(cfg), "--out", str(out), "--workers", "1", "--seed", "9", "--force"]) == 0
    assert (out / "mine.txt").read_text() == "user file"
    assert tomllib.loads((out / "batch.toml").read_text())["inputs"]["config"]["seed"] == 9
    assert len(_table(out)) == 2


def test_a_bad_config_or_argument_fails_before_anything_is_written(tmp_path, capsys):
    from cosim.cli import main

    bad = tmp_path / "bad.toml"
    d = config_dict()
    d["n"] = 0
    bad.write_text(tomli_w.dumps(d))
    out = tmp_path / "out"
    assert main(["batch", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "n = 0" in err[0]
    assert not out.exists()
    good = write_config(tmp_path)
    for argv, what in (
        (["--workers", "0"], "--workers"),
        (["--n", "0"], "--n"),
        (["--chunk-size", "x"], "--chunk-size"),
        (["--controller", "smc"], "--controller"),
    ):
        with pytest.raises(SystemExit) if what != "--controller" else _nothing():
            rc = main(["batch", str(good), "--out", str(out), *argv])
            assert rc == 2
        assert what in capsys.readouterr().err
    assert not out.exists()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_default_out_is_results_config_name(tmp_path, monkeypatch):
    from cosim.cli import main

    cfg = write_config(tmp_path, n=1, controllers=("smc",), name="named")
    monkeypatch.chdir(tmp_path)
    assert main(["batch", str(cfg), "--workers", "1"]) == 0
    assert len(pd.read_parquet(tmp_path / "results" / "named" / batch.RESULTS_DIR)) == 1


# -- traces and replay -------------------------------------------------------------------------
def test_traces_and_replay_reproduce_a_sample(tmp_path, capsys):
    from cosim.cli import main

    cfg = write_config(tmp_path, n=3, controllers=("smc",), low=45.0, high=65.0)
    out = tmp_path / "out"
    assert main(["batch", str(cfg), "--out", str(out), "--workers", "2", "--traces", "collisions"]) == 0
    df = _table(out)
    hits = df[df["collision"]]
    assert len(hits) and sorted(p.name for p in (out / "traces").glob("*.parquet")) == sorted(
        f"{s}_{c}.parquet" for s, c in zip(hits["sample_id"], hits["controller"])
    )
    sid = int(hits["sample_id"].iloc[0])
    capsys.readouterr()
    assert main(["batch", str(out), "--replay", str(sid)]) == 0
    text = capsys.readouterr().out
    rdir = out / "replay" / str(sid)
    assert str(rdir / "scenario.toml") in text and "collision True" in text
    import json

    summary = json.loads((rdir / "summary.json").read_text())
    for rec in summary:
        row = df[(df["sample_id"] == sid) & (df["controller"] == rec["controller"])].iloc[0]
        assert rec["collision"] == row["collision"] and rec["min_gap_m"] == pytest.approx(row["min_gap_m"], abs=1e-12)
        assert (rdir / f"trace_{rec['controller']}.parquet").is_file()
    # aeb-cosim run reproduces it from scenario.toml
    assert main(["run", str(rdir / "scenario.toml"), "--out", str(tmp_path / "run")]) == 0
    run = json.loads((tmp_path / "run" / "summary.json").read_text())
    first = df[(df["sample_id"] == sid) & (df["controller"] == summary[0]["controller"])].iloc[0]
    assert run["min_gap_m"] == pytest.approx(first["min_gap_m"], abs=1e-12)
    assert main(["batch", str(out), "--replay", "99"]) == 2
    assert "samples 0 to 2" in capsys.readouterr().err


# -- Dask -----------------------------------------------------------------------------------------
def test_dask_local_cluster_gives_the_same_table(tmp_path, reference_smc):
    # SMC alone: the same rows as the local run's SMC rows (and no LQR gain schedule to build per worker)
    s = batch.run_batch(
        config(n=24, controllers=("smc",)),
        tmp_path / "dask",
        workers=2,
        scheduler="local",
        chunk_size=4,
        progress=False,
    )
    pd.testing.assert_frame_equal(s.table, reference_smc)
    pd.testing.assert_frame_equal(_table(tmp_path / "dask"), reference_smc)
    assert tomllib.loads((tmp_path / "dask" / "batch.toml").read_text())["settings"]["scheduler"] == "local"


@pytest.mark.slow
def test_dask_worker_death_becomes_a_failed_row(tmp_path, monkeypatch):
    monkeypatch.setenv(worker.CRASH_ENV, "2")
    s = batch.run_batch(
        config(n=6, controllers=("smc",)), tmp_path / "dask", workers=2, scheduler="local", chunk_size=3, progress=False
    )
    df = s.table
    assert list(df["sample_id"]) == list(range(6)) and list(df.loc[df["status"] != "ok", "sample_id"]) == [2]
    # the task's helper process died, not the Dask worker (cosim.batch.worker.Helper)
    assert df.loc[2, "error"].startswith("WorkerDied: the worker's helper process died (exit code 3)")
    assert "retrying each sample alone" in (tmp_path / "dask" / "batch.log").read_text()


def test_a_dask_task_runs_its_chunk_in_a_helper_process(monkeypatch, reference):
    """run_chunk_task (the Dask task), on a long-lived thread as a Dask worker runs tasks, runs the
    chunk in a helper process that the thread reuses for the next task of the same batch: the rows
    are the local batch's; the helper has the workers' allocator; a helper that dies raises
    WorkerDied and the next task gets a new one; another batch's task stops the thread's helper
    of the last; the helper ends with its thread."""
    from concurrent.futures import ThreadPoolExecutor

    from cosim.batch import allocator, worker as batch_worker

    def on_thread(*args):
        try:
            return batch_worker.run_chunk_task(*args)
        except Exception as exc:  # noqa: BLE001 - handed to the test
            return exc

    def helper_of_thread():
        return batch_worker._LOCAL.helper

    cfg = config(n=24)
    d = cfg.to_dict()
    ids = [3, 4, 5]
    with ThreadPoolExecutor(max_workers=1) as pool:  # one Dask worker thread
        task = lambda *a: pool.submit(on_thread, *a).result(timeout=TIMEOUT_S)  # noqa: E731
        rows = task(d, ids, ["smc", "lqr"], "none", None, None, cfg.unit_points(ids))
        assert isinstance(rows, list), rows
        got = pd.DataFrame(rows)
        want = reference[reference["sample_id"].isin(ids)]
        assert len(got) == 6 and (got["status"] == "ok").all()
        assert (got["sim_time_s"] > 3.0).all()  # the runs played out (the ego meets the target at about 4 s)
        for col in ("sample_id", "controller", "collision", "min_gap_m", "sim_time_s", "end_reason"):
            assert got.sort_values(["sample_id", "controller"])[col].tolist() == want[col].tolist(), col
        helper = pool.submit(helper_of_thread).result()
        pid = helper.proc.pid
        lib = allocator.worker_preload()[1]
        if lib is not None:  # the helper started with it, as local workers do
            assert str(lib) in Path(f"/proc/{pid}/maps").read_text()
        assert task(d, [6], ["smc"], "none", None, None, None)[0]["sample_id"] == 6
        assert pool.submit(helper_of_thread).result() is helper and helper.proc.poll() is None  # reused
        monkeypatch.setenv(worker.CRASH_ENV, "7")  # the next helper dies at sample 7 (it reads this at its start)
        other = config(n=24, seed=4).to_dict()
        err = task(other, [7], ["smc"], "none", None, None, None)
        assert isinstance(err, batch_worker.WorkerDied) and "died (exit code 3)" in str(err), err
        assert helper.proc.poll() is not None  # the last batch's helper was stopped
        assert pool.submit(helper_of_thread).result() is None  # the dead one is not kept
        monkeypatch.delenv(worker.CRASH_ENV)
        rows = task(other, [7], ["smc"], "none", None, None, None)
        assert isinstance(rows, list) and rows[0]["status"] == "ok" and rows[0]["sim_time_s"] > 3.0
        last = pool.submit(helper_of_thread).result()
        assert last.proc.poll() is None
    # the thread has ended: its helper gets the parent-death signal and stops
    assert last.proc.wait(timeout=30) is not None
    batch_worker._close_helpers()
    assert batch_worker._ALL == set()


def test_a_folder_in_use_by_another_batch_is_refused(tmp_path):
    """Two batches into one folder would both run its missing rows: the second is refused while the
    first holds the folder's lock, and the folder is free again once the first has ended."""
    out = tmp_path / "busy"
    held = folder.lock_batch_dir(out)
    try:
        with pytest.raises(batch.BatchError, match=r"in use by another aeb-cosim batch \(pid \d+\)"):
            folder.lock_batch_dir(out)
    finally:
        held.close()
    folder.lock_batch_dir(out).close()


# -- compaction ------------------------------------------------------------------------------
def test_small_parts_are_merged_at_the_end_and_the_table_is_unchanged(tmp_path, reference, monkeypatch):
    # a part per batch of rows the worker sends (flush_s = 0), more than 2 of them: merged
    monkeypatch.setattr(part_files, "COMPACT_MIN_PARTS", 2)
    cfg = config(n=24)
    s = batch.run_batch(cfg, tmp_path / "c", workers=1, chunk_size=3, flush_s=0.0, progress=False)
    pd.testing.assert_frame_equal(s.table, reference)
    pd.testing.assert_frame_equal(_table(tmp_path / "c"), reference)
    parts = _parts(tmp_path / "c")
    assert len(parts) == 1 and pq.read_metadata(parts[0]).num_rows == 48
    assert pq.read_schema(parts[0]).equals(part_files.results_schema(cfg), check_metadata=False)
    log = (tmp_path / "c" / "batch.log").read_text()
    merged = int(log.split("compacted: ")[1].split()[0])
    assert merged >= 3 and log.count("part part-") == merged  # every flushed part went into it
    # without compaction, the same batch keeps its parts
    batch.run_batch(cfg, tmp_path / "k", workers=1, chunk_size=3, flush_s=0.0, progress=False, compact=False)
    assert len(_parts(tmp_path / "k")) >= 3
    pd.testing.assert_frame_equal(_table(tmp_path / "k"), reference)


def test_a_compaction_cut_short_is_finished_by_the_next_command(tmp_path, reference, monkeypatch):
    monkeypatch.setattr(part_files, "COMPACT_MIN_PARTS", 2)
    cfg = config(n=24)
    out = tmp_path / "c"
    batch.run_batch(cfg, out, workers=1, chunk_size=3, flush_s=0.0, progress=False, compact=False)
    before = _parts(out)
    assert len(before) >= 3
    # a kill right after the merged part's rename: its sources are still there
    real_unlink = Path.unlink

    def killed(self, *a, **k):
        if self.name.startswith("part-"):
            raise KeyboardInterrupt
        return real_unlink(self, *a, **k)

    monkeypatch.setattr(Path, "unlink", killed)
    with pytest.raises(KeyboardInterrupt):
        part_files.PartStore(out / batch.RESULTS_DIR, part_files.results_schema(cfg)).compact()
    monkeypatch.setattr(Path, "unlink", real_unlink)
    assert len(_parts(out)) == len(before) + 1
    assert len(pd.read_parquet(out / batch.RESULTS_DIR)) == 96  # every row twice, for now
    s = batch.run_batch(cfg, out, workers=1, progress=False)  # the same command again
    assert s.ran_rows == 0 and s.resumed_rows == 48
    pd.testing.assert_frame_equal(_table(out), reference)
    assert len(_parts(out)) == 1
    assert "already merged into another removed" in (out / "batch.log").read_text()


# --------------------------------------------------------------------------------------
# the scheduler address is checked before the Dask client waits on it


def _serve(handler) -> tuple[int, "object"]:
    """A TCP service on a free local port running ``handler(conn)`` per connection, in a thread."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def loop():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            with conn:
                handler(conn)

    threading.Thread(target=loop, daemon=True).start()
    return srv.getsockname()[1], srv


def test_scheduler_probe_names_what_is_not_a_dask_scheduler():
    """A refused port, a service that waits for the client (an HTTP server) and one that answers
    with other bytes each end in one line within the probe's timeout; a real scheduler passes."""
    import socket
    import time as _time

    from distributed import LocalCluster

    from cosim.batch import BatchError
    from cosim.batch.dask_cluster import probe_dask_scheduler

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    closed_port = s.getsockname()[1]
    s.close()
    t0 = _time.monotonic()
    with pytest.raises(BatchError, match="cannot connect"):
        probe_dask_scheduler(f"tcp://127.0.0.1:{closed_port}")
    assert _time.monotonic() - t0 < 2.0

    silent_port, srv1 = _serve(lambda conn: conn.recv(100))  # waits for a request, as HTTP does
    t0 = _time.monotonic()
    with pytest.raises(BatchError, match="no Dask handshake within 0.5 s"):
        probe_dask_scheduler(f"tcp://127.0.0.1:{silent_port}", timeout_s=0.5)
    assert _time.monotonic() - t0 < 3.0
    chatty_port, srv2 = _serve(lambda conn: conn.sendall(b"SSH-2.0-OpenSSH_9.6\r\n"))
    with pytest.raises(BatchError, match="not a Dask handshake"):
        probe_dask_scheduler(f"127.0.0.1:{chatty_port}")
    srv1.close()
    srv2.close()
    with pytest.raises(BatchError, match="expected tcp://HOST:PORT"):
        probe_dask_scheduler("tcp://nohostport")
    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster:
        probe_dask_scheduler(cluster.scheduler_address)  # no error


def test_local_workers_are_capped_by_the_work_and_the_memory():
    """No more worker processes than chunks of work, nor than the memory holds."""
    from cosim.batch.local import WORKER_MEMORY_BYTES, local_worker_count

    assert local_worker_count(6, 2, 100e9) == (2, "2 chunk(s) of work")
    assert local_worker_count(2, 16, 100e9) == (2, "")
    n, why = local_worker_count(1000, 640, 24e9)
    assert n == int(24e9 // WORKER_MEMORY_BYTES) and "24.0 GB available" in why
    assert local_worker_count(4, 8, 1e6)[0] == 1  # always at least one


def test_a_batch_with_more_workers_than_samples_starts_one_per_chunk(tmp_path, capsys):
    """--workers 6 for 2 samples starts 2 worker processes and says so in one line."""
    from cosim.cli import main

    cfg = write_config(tmp_path, n=2)
    assert main(["batch", str(cfg), "--n", "2", "--workers", "6", "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "workers: 2 of the 6 asked (2 chunk(s) of work)" in err
    log = (tmp_path / "out" / "batch.log").read_text()
    assert "workers: 2 of the 6 asked" in log
    assert len(pd.read_parquet(tmp_path / "out" / "results.parquet")) == 2 * len(("smc", "lqr"))


def test_out_must_not_be_empty(tmp_path, capsys, monkeypatch):
    """`--out ''` would write into the working folder: refused, naming the option."""
    from cosim.cli import main

    monkeypatch.chdir(tmp_path)
    cfg = write_config(tmp_path, n=2)
    with pytest.raises(SystemExit) as exc:
        main(["batch", str(cfg), "--n", "2", "--out", ""])
    assert exc.value.code == 2
    assert "argument --out: empty path" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]


def test_the_summary_lists_the_controllers_in_the_files_order(tmp_path, capsys):
    """A file that says smc, lqr gets its summary lines in that order (the table is sorted by name)."""
    from cosim.cli import main

    cfg = write_config(tmp_path, n=2, controllers=("smc", "lqr"))
    assert main(["batch", str(cfg), "--workers", "1", "--out", str(tmp_path / "out")]) == 0
    lines = [
        line.split(":")[0].strip()
        for line in capsys.readouterr().out.splitlines()
        if line.startswith("  ") and "rows" in line
    ]
    assert lines == ["smc", "lqr"]
