"""End to end: ``aeb-cosim batch`` of the real example configurations, real runs throughout.

* The same configuration and seed give the identical table (every column; sorted by
  sample_id, controller) with one worker, two workers and two chunk sizes, for the lead
  braking example (lead samples share one SUMO on many roads, :mod:`cosim.batch.shared_roads`)
  and for the traffic example (traffic samples run one at a time through
  :func:`cosim.run.run_scenario`), and with a Dask LocalCluster of two worker processes.
* A sample gives the same outcome alone (``run_scenario``), through ``aeb-cosim run``
  of the replayed ``scenario.toml`` and inside a batch (its results.parquet row). In the
  traffic batches, sample 1's controllers share its run's start and the worker forks where
  they part (3.45 s in; :func:`cosim.run.run_controllers`): their rows are compared too.
* The batch's ``batch.toml`` round-trips: its config table rebuilds the same samples.

The lead example runs with ``--n 16 --seed 28`` (seed 28: sample 3 collides with both
controllers, so colliding rows are compared too; the file's seed 1 has no collision in
its first 256 samples). The traffic example runs ``--n 3`` from a copy with
``duration_s = 5`` and the controllers SMC and TTC (SMC and LQR brake alike in this traffic's
short interventions, from the same feed-forward torque, and part only 11.6 s into sample 1;
its warm-up stays the preset's 60 s: a 10 s warm-up saved no time,
about 9 s for the 6 runs either way, and left the ego without any vehicle ahead in all of
them, so nothing would have been compared but NaN).

The CLI runs in this process (``cosim.cli.main``); its worker processes import this
checkout (PYTHONPATH).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
import tomli_w

import cosim
from cosim import batch
from cosim.batch import allocator
from cosim.batch.config import batch_config_from_dict, load_batch_config
from cosim.batch.chunk_runner import OUTCOME_COLUMNS
from cosim.cli import main
from cosim.run import run_scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(cosim.__file__).resolve().parents[1]
LEAD = ROOT / "examples" / "lead_braking_mc.toml"
TRAFFIC = ROOT / "examples" / "traffic_mc.toml"
LEAD_N, LEAD_SEED = 16, 28
LEAD_COLLIDES = 3  # with --seed 28, sample 3 collides (both controllers)
TRAFFIC_N = 3
KEYS = ["sample_id", "controller"]


# subprocesses import this checkout (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("worktree_on_path")


def _table(out: Path) -> pd.DataFrame:
    df = pd.read_parquet(out / batch.RESULTS_DIR)
    return df.sort_values(KEYS).reset_index(drop=True)


def _batch(config: Path, out: Path, *args: str) -> pd.DataFrame:
    assert main(["batch", str(config), "--out", str(out), *args]) == 0
    return _table(out)


def _chunking(out: Path) -> str:
    """What batch.log says of the chunks ("in K chunks of up to C")."""
    line = next(x for x in (out / batch.LOG_NAME).read_text().splitlines() if " chunks of up to " in x)
    return line.split(" rows) in ")[1]


@pytest.fixture(scope="module")
def traffic_config(tmp_path_factory) -> Path:
    """A copy of the traffic example with 5 s runs and SMC beside TTC (the same base, fields, pool
    and seed)."""
    data = tomllib.loads(TRAFFIC.read_text())
    data["set"]["duration_s"] = 5.0
    data["controllers"] = ["smc", "ttc"]
    p = tmp_path_factory.mktemp("cfg") / "traffic_small.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def _runs(root: Path, config: Path, common: list[str], variants: dict[str, list[str]]) -> dict[str, Path]:
    outs = {}
    for name, args in variants.items():
        outs[name] = root / name
        _batch(config, outs[name], *common, *args)
    return outs


@pytest.fixture(scope="module")
def lead_runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("lead")
    return _runs(
        root,
        LEAD,
        ["--n", str(LEAD_N), "--seed", str(LEAD_SEED)],
        {
            "w1": ["--workers", "1"],
            "w2c3": ["--workers", "2", "--chunk-size", "3"],
            "w2c7": ["--workers", "2", "--chunk-size", "7"],
        },
    )


@pytest.fixture(scope="module")
def traffic_runs(tmp_path_factory, traffic_config) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("traffic")
    return _runs(
        root,
        traffic_config,
        ["--n", str(TRAFFIC_N)],
        {
            "w1": ["--workers", "1", "--chunk-size", "3"],
            "w2c1": ["--workers", "2", "--chunk-size", "1"],
            "w2c2": ["--workers", "2", "--chunk-size", "2"],
        },
    )


def _check_played_out(df: pd.DataFrame, config, n: int) -> None:
    """The expected rows, all ok, runs that lasted, columns as documented, the sampled values drawn."""
    ctl = list(config.controllers)
    assert len(df) == n * len(ctl) and not df.duplicated(KEYS).any()
    assert sorted(set(df["sample_id"])) == list(range(n)) and sorted(set(df["controller"])) == sorted(ctl)
    assert (df["status"] == "ok").all() and (df["error"] == "").all(), df["error"].unique()
    assert list(df.columns) == [*KEYS, *config.sampled_columns(), "weight", *OUTCOME_COLUMNS, "status", "error"]
    assert (df["weight"] == 1.0).all()  # no proposals: plain Monte Carlo
    assert not [c for c in df.columns if "wall" in c]  # nothing that differs from run to run
    assert (df["sim_time_s"] > 1.0).mean() >= 0.9 and (df["sim_time_s"] > 0.0).all()
    for s in config.samples():
        rows = df[df["sample_id"] == s.sample_id]
        for k, v in s.values.items():
            assert (rows[k] == v).all(), (s.sample_id, k)


# -- the same table whatever the workers and chunks ---------------------------------------------
def test_lead_example_same_table_with_any_workers_and_chunk_size(lead_runs):
    ref = _table(lead_runs["w1"])
    config = load_batch_config(LEAD, n=LEAD_N, seed=LEAD_SEED)
    _check_played_out(ref, config, LEAD_N)
    assert (ref["sim_time_s"] > 1.0).all()
    hit = ref[ref["collision"]]
    assert set(zip(hit["sample_id"], hit["controller"])) >= {(LEAD_COLLIDES, "smc"), (LEAD_COLLIDES, "lqr")}
    assert len(hit) < len(ref) and (ref["n_activations"] > 0).mean() > 0.5  # the AEB acted in most runs
    assert (hit["impact_speed_kmh"] > 0).all() and ref.loc[~ref["collision"], "impact_speed_kmh"].isna().all()
    chunking = {name: _chunking(out) for name, out in lead_runs.items()}
    assert chunking["w2c3"] == "6 chunks of up to 3" and chunking["w2c7"] == "3 chunks of up to 7"
    assert len(set(chunking.values())) == 3
    for name in ("w2c3", "w2c7"):
        pd.testing.assert_frame_equal(_table(lead_runs[name]), ref, check_exact=True)


def test_traffic_example_same_table_with_any_workers_and_chunk_size(traffic_runs, traffic_config):
    ref = _table(traffic_runs["w1"])
    config = load_batch_config(traffic_config, n=TRAFFIC_N)
    _check_played_out(ref, config, TRAFFIC_N)
    assert (ref["sim_time_s"] == 5.0).all() and (ref["end_reason"] == "duration").all()
    assert ref["min_gap_m"].notna().all() and (ref["min_follower_gap_m"] > 0).all()  # traffic around the ego
    assert (ref["n_activations"] > 0).any()
    chunking = {name: _chunking(out) for name, out in traffic_runs.items()}
    assert chunking["w1"] == "1 chunks of up to 3"
    assert chunking["w2c1"] == "3 chunks of up to 1" and chunking["w2c2"] == "2 chunks of up to 2"
    assert len(set(chunking.values())) == 3
    for name in ("w2c1", "w2c2"):
        pd.testing.assert_frame_equal(_table(traffic_runs[name]), ref, check_exact=True)


def test_tables_do_not_depend_on_the_workers_allocator(tmp_path, monkeypatch, lead_runs, traffic_runs, traffic_config):
    """The fixtures' workers ran with mimalloc preloaded (cosim.batch.allocator, the default); with the
    system's malloc the same batches give the same tables, bit for bit (SUMO, the kernel, the
    forks where a traffic sample's controllers part)."""
    for runs in (lead_runs, traffic_runs):
        for out in runs.values():
            log = (out / batch.LOG_NAME).read_text()
            assert "workers' allocator: mimalloc (" in log and "was not preloaded" not in log
    monkeypatch.setenv(allocator.ENV, "system")
    lead = _batch(LEAD, tmp_path / "lead", "--n", str(LEAD_N), "--seed", str(LEAD_SEED), "--workers", "1")
    traffic = _batch(traffic_config, tmp_path / "traffic", "--n", str(TRAFFIC_N), "--workers", "1")
    for out in (tmp_path / "lead", tmp_path / "traffic"):
        assert "workers' allocator: system" in (out / batch.LOG_NAME).read_text()
    pd.testing.assert_frame_equal(lead, _table(lead_runs["w1"]), check_exact=True)
    pd.testing.assert_frame_equal(traffic, _table(traffic_runs["w1"]), check_exact=True)
    assert lead["collision"].any() and (traffic["sim_time_s"] == 5.0).all()  # runs that played out


def test_dask_local_cluster_gives_the_local_table(tmp_path, lead_runs):
    out = tmp_path / "dask"
    df = _batch(
        LEAD,
        out,
        "--n",
        str(LEAD_N),
        "--seed",
        str(LEAD_SEED),
        "--scheduler",
        "local",
        "--workers",
        "2",
        "--chunk-size",
        "3",
    )
    man = tomllib.loads((out / batch.BATCH_MANIFEST).read_text())
    assert man["settings"]["scheduler"] == "local" and man["settings"]["workers"] == 2
    assert len(df) == 2 * LEAD_N
    pd.testing.assert_frame_equal(df, _table(lead_runs["w2c3"]), check_exact=True)


# -- batch.toml -----------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["lead", "traffic"])
def test_batch_toml_round_trips_to_the_same_samples(which, lead_runs, traffic_runs, traffic_config):
    if which == "lead":
        out, original = lead_runs["w1"], load_batch_config(LEAD, n=LEAD_N, seed=LEAD_SEED)
    else:
        out, original = traffic_runs["w1"], load_batch_config(traffic_config, n=TRAFFIC_N)
    table = tomllib.loads((out / batch.BATCH_MANIFEST).read_text())["inputs"]["config"]
    rebuilt = batch_config_from_dict(table)
    assert rebuilt.to_dict() == original.to_dict() and rebuilt == original
    assert (rebuilt.n, rebuilt.seed) == (original.n, original.seed)
    a, b = rebuilt.samples(), original.samples()
    assert len(a) == original.n and a == b
    assert [s.scenario for s in a] == [s.scenario for s in b] and len({s.scenario.seed for s in a}) == original.n


# -- one sample: alone, aeb-cosim run of its replay, in the batch ---------------------------------
def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        a = math.nan if a is None else float(a)
        b = math.nan if b is None else float(b)
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=0.0, abs_tol=1e-9)
    return a == b


def _differences(expected: dict, got: dict, keys) -> list[str]:
    return [f"{k}: {expected[k]!r} != {got[k]!r}" for k in keys if not _same(expected[k], got[k])]


def _row(df: pd.DataFrame, sid: int, controller: str) -> dict:
    rows = df[(df["sample_id"] == sid) & (df["controller"] == controller)]
    assert len(rows) == 1
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in rows.iloc[0].items()}


def _check_sample(folder: Path, config, sid: int, tmp_path: Path) -> list[dict]:
    """The sample's outcome alone, via its replay's scenario.toml and in the batch's table: all the same."""
    df = _table(folder)
    sample = config.sample(sid)
    assert main(["batch", str(folder), "--replay", str(sid)]) == 0
    rdir = folder / batch.REPLAY_DIR / str(sid)
    replayed = {r["controller"]: r for r in json.loads((rdir / "summary.json").read_text())}
    assert sorted(replayed) == sorted(config.controllers)
    alone_outcomes = []
    for c in config.controllers:
        alone = run_scenario(replace(sample.scenario, controller=c), trace=False).outcome
        assert set(OUTCOME_COLUMNS) <= set(alone), set(OUTCOME_COLUMNS) - set(alone)
        row = _row(df, sid, c)
        assert row["status"] == "ok"
        assert not _differences(alone, row, OUTCOME_COLUMNS), (sid, c, _differences(alone, row, OUTCOME_COLUMNS))
        # aeb-cosim run of the replayed scenario.toml, this controller
        out = tmp_path / f"run-{sid}-{c}"
        assert main(["run", str(rdir / "scenario.toml"), "--controller", c, "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        common = [k for k in OUTCOME_COLUMNS if k in summary]
        assert {"collision", "min_gap_m", "min_ttc_s", "sim_time_s", "end_reason", "n_activations"} <= set(common)
        assert len(common) >= len(OUTCOME_COLUMNS) - 2, set(OUTCOME_COLUMNS) - set(common)
        assert not _differences(alone, summary, common), (sid, c, _differences(alone, summary, common))
        # and the replay's own summary.json (the replay ran it with its trace)
        assert not _differences(alone, replayed[c], common), (sid, c, _differences(alone, replayed[c], common))
        assert (rdir / f"trace_{c}.parquet").is_file()
        alone_outcomes.append(alone)
    return alone_outcomes


def test_lead_samples_same_outcome_alone_via_run_and_in_the_batch(tmp_path, lead_runs):
    config = load_batch_config(LEAD, n=LEAD_N, seed=LEAD_SEED)
    seen = []
    for sid in (0, LEAD_COLLIDES, 11):
        outcomes = _check_sample(lead_runs["w2c3"], config, sid, tmp_path)
        assert all(o["sim_time_s"] > 1.0 for o in outcomes)
        seen += [o["collision"] for o in outcomes]
    assert seen.count(True) >= 2 and seen.count(False) >= 2  # colliding and non-colliding samples compared


def test_traffic_sample_same_outcome_alone_via_run_and_in_the_batch(tmp_path, traffic_runs, traffic_config):
    config = load_batch_config(traffic_config, n=TRAFFIC_N)
    df = _table(traffic_runs["w2c1"])
    sid = int(df.loc[df["n_activations"] > 0, "sample_id"].iloc[0])  # one where the AEB acted
    outcomes = _check_sample(traffic_runs["w2c1"], config, sid, tmp_path)
    assert all(o["sim_time_s"] == 5.0 and o["n_activations"] > 0 for o in outcomes)


def test_traffic_batch_forked_where_a_samples_controllers_parted(traffic_runs, traffic_config):
    """The traffic batches above ran sample 1 with its controllers sharing the run's start and
    forking 3.45 s in (cosim.run.run_controllers, in the spawned workers): their rows are those of
    one run_scenario per controller, to the bit."""
    from cosim.run import run_controllers

    config = load_batch_config(traffic_config, n=TRAFFIC_N)
    s = config.sample(1)
    shared = run_controllers(s.scenario, config.controllers, share_start=True)
    assert all(0.0 < r.shared_until_s < 5.0 for r in shared)  # they parted mid-run
    df = _table(traffic_runs["w2c1"])
    for c in config.controllers:
        row = df[(df["sample_id"] == 1) & (df["controller"] == c)].iloc[0]
        alone = run_scenario(s.scenario, c, trace=False).outcome
        assert row["end_reason"] == "duration" and row["sim_time_s"] == 5.0  # it played out
        for k in OUTCOME_COLUMNS:
            a, b = alone[k], row[k]
            assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), (c, k, a, b)
