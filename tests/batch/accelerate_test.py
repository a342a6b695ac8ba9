"""The accelerated batch (``[accelerate]``): its cross-entropy step, its settings' checks, and a
whole small accelerated batch from the command line that resumes to the same estimate."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import tomli_w

from cosim.batch.accelerate import (
    AccelerateSpec,
    accelerate_spec_from_dict,
    initial_proposal,
    next_proposal,
)
from cosim.batch.config import BatchConfigError, batch_config_from_dict
from cosim.event_proposal import TiltedUniform

SET = {
    "duration_s": 5.0,
    "traffic.warmup_pool": 2,
    "traffic.hard_braking.rate_per_veh_h": 10.0,
    "traffic.cut_ins.rate_per_km": 1.0,
}


def _config(**kw):
    return batch_config_from_dict(
        {"name": "acc", "base": "traffic", "controllers": ["none", "smc"], "n": 4, "seed": 2, "set": dict(SET), **kw}
    )


def _rows(n_elite: int, n_rest: int) -> pd.DataFrame:
    """Rows of a round: the elite with low TTC, many leader brakings and hard ones; the rest calm."""
    rows = []
    for i in range(n_elite + n_rest):
        elite = i < n_elite
        rows.append(
            {
                "collision": elite and i == 0,
                "min_ttc_s": 0.5 + 0.01 * i if elite else 10.0 + i,
                "weight": 0.5 if elite else 1.0,
                "is_leader_braking_events": 6 if elite else 1,
                "is_leader_braking_exposure": 20.0,
                "is_leader_braking_mark_mean": 7.5 if elite else 5.0,
                "is_cut_in_events": 2 if elite else 0,
                "is_cut_in_exposure": 500.0,
                "is_cut_in_mark_mean": math.log(4.0) if elite else math.nan,
            }
        )
    return pd.DataFrame(rows)


def test_the_cross_entropy_step_fits_rate_and_marks_to_the_elite():
    cfg = _config()
    sc = cfg.base_scenario()
    spec = AccelerateSpec(elite_fraction=0.1, smoothing=1.0, max_events=100.0)
    start = initial_proposal(sc, spec)
    # one extra event per run: per 5 s, and per the 5 s at the set speed of 130 km/h
    assert start["hard_braking_boost_per_h"] == pytest.approx(3600 / 5)
    assert start["cut_in_boost_per_km"] == pytest.approx(1000 / (130 / 3.6 * 5))
    assert "distraction_boost_per_h" not in start  # no nominal distraction: nothing to boost
    new, info = next_proposal(_rows(10, 90), start, sc, spec)
    assert info == {
        "rows": 100,
        "events": 1,
        "level": pytest.approx(
            np.quantile([0.0] + [0.51 + 0.01 * i for i in range(9)] + [10.0 + i for i in range(10, 100)], 0.1)
        ),
        "elite": 10,
    }
    # the elite's rate where the boost acts: 6 events per 20 s, less the nominal 10 per hour
    assert new["hard_braking_boost_per_h"] == pytest.approx(6 / 20 * 3600 - 10.0)
    assert new["cut_in_boost_per_km"] == pytest.approx(2 / 500 * 1000 - 1.0)
    assert TiltedUniform(5.0, 9.0, new["hard_braking_decel_tilt"]).mean() == pytest.approx(7.5, rel=1e-6)
    assert new["cut_in_gap_median_m"] == pytest.approx(4.0)
    smoothed, _ = next_proposal(_rows(10, 90), start, sc, AccelerateSpec(smoothing=0.5, max_events=100.0))
    assert smoothed["hard_braking_boost_per_h"] == pytest.approx(0.5 * new["hard_braking_boost_per_h"] + 0.5 * 720.0)
    capped, _ = next_proposal(_rows(10, 90), start, sc, AccelerateSpec(smoothing=1.0, max_events=1.0))
    assert capped["hard_braking_boost_per_h"] == pytest.approx(3600 / 5)  # one event per 5 s run at most


@pytest.mark.parametrize(
    "table, words",
    [
        ({"rel_half_width": 2.0}, r"accelerate.rel_half_width = 2.0: expected a number in \[0.01, 1.0\]"),
        ({"pilot_rounds": 1.5}, "accelerate.pilot_rounds = 1.5: expected an integer"),
        ({"controller": "lqr"}, "accelerate.controller = 'lqr': expected one of the batch's controllers"),
        ({"event": "crash"}, "accelerate.event = 'crash': allowed collision"),
        ({"speed": 1}, "unknown key"),
    ],
)
def test_bad_settings_are_named(table, words):
    with pytest.raises(BatchConfigError, match=words):
        accelerate_spec_from_dict(table, _config())


def test_a_base_without_events_is_refused():
    cfg = batch_config_from_dict(
        {
            "name": "acc",
            "base": "traffic",
            "controllers": ["smc"],
            "n": 4,
            "set": {"traffic.hard_braking.rate_per_veh_h": 0.0},
        }
    )
    with pytest.raises(BatchConfigError, match="no event process to boost"):
        accelerate_spec_from_dict({}, cfg)


def test_an_accelerated_batch_runs_its_rounds_and_resumes_to_the_same_estimate(tmp_path):
    """Two pilot rounds of 2 samples and a final round capped at 2: every round's folder, the
    estimate and the final rows are written; the same command again runs nothing and gives the same."""
    path = tmp_path / "acc.toml"
    path.write_text(
        tomli_w.dumps(
            {
                "name": "acc",
                "base": "traffic",
                "controllers": ["none", "smc"],
                "n": 2,
                "seed": 2,
                "set": SET,
                "accelerate": {"pilot_rounds": 2, "max_samples": 2, "min_events": 1},
            }
        )
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cosim.cli", "batch", str(path), "--out", str(out), "--workers", "1"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    for name in ("pilot-1", "pilot-2", "final-1", "estimate.json", "final.parquet", "accelerate.json"):
        assert (out / name).exists(), name
    assert "accelerate: pilot-1 of 2" in first.stderr and "accelerate: final-1" in first.stderr
    est = json.loads((out / "estimate.json").read_text())
    final = pd.read_parquet(out / "final.parquet")
    assert len(final) == 4 and set(final["controller"]) == {"none", "smc"}
    assert (final["status"] == "ok").all() and (final["weight"] != 1.0).any()
    assert np.allclose(final["weight"], np.exp(final["event_log_weight"]))  # no field proposals: the events' ratio
    state = json.loads((out / "accelerate.json").read_text())
    assert [p["round"] for p in state["pilots"]] == [1, 2] and state["final"][-1]["runs"] == 2
    report = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "report", str(out)], capture_output=True, text=True, timeout=300
    )
    assert report.returncode == 0, report.stderr[-2000:]
    page = (out / "report.html").read_text()
    assert "Rates per million km (importance-sampled)" in page and "pilot rounds" in page
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads((out / "estimate.json").read_text())["estimates"] == est["estimates"]
    assert "0 run now" in again.stdout or "resum" in again.stderr


def test_every_setting_is_in_the_docs():
    from pathlib import Path

    page = (Path(__file__).resolve().parents[2] / "docs" / "rare-events.md").read_text()
    for key in ("controller", "event", *__import__("cosim.batch.accelerate", fromlist=["SETTINGS"]).SETTINGS):
        assert f"| `{key}` |" in page, key


@pytest.mark.parametrize("example", ["naturalistic_none.toml"])
def test_the_naturalistic_examples_load_with_their_accelerate_table(example):
    from pathlib import Path

    from cosim.batch.accelerate import load_accelerate
    from cosim.batch.config import load_batch_config

    path = Path(__file__).resolve().parents[2] / "examples" / example
    cfg = load_batch_config(path)
    spec = load_accelerate(path, cfg)
    assert cfg.base == "naturalistic" and spec is not None and spec.controller == "none"
    assert spec.rel_half_width == 0.3 and spec.confidence == 0.9
    start = initial_proposal(cfg.base_scenario(), spec)  # every event process of the preset is boosted
    assert set(start) >= {
        "hard_braking_boost_per_h",
        "cut_in_boost_per_km",
        "stop_boost_per_km",
        "distraction_boost_per_h",
    }


def test_the_comparison_example_runs_its_controllers_under_a_proposal():
    from pathlib import Path

    from cosim.batch.accelerate import load_accelerate
    from cosim.batch.config import load_batch_config

    path = Path(__file__).resolve().parents[2] / "examples" / "naturalistic_compare.toml"
    cfg = load_batch_config(path, n=2)
    assert load_accelerate(path, cfg) is None and cfg.controllers == ("smc", "lqr", "ttc", "none")
    imp = cfg.base_scenario().importance
    assert imp is not None and imp.active and imp.stop_boost_per_km > 0


@pytest.mark.slow
def test_a_killed_accelerated_batch_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path):
    """SIGKILL to the whole process group once the final round has begun; the same command then
    finishes it, and the final rows equal those of a run that was never interrupted."""
    import os
    import signal
    import time

    path = tmp_path / "acc.toml"
    path.write_text(
        tomli_w.dumps(
            {
                "name": "acc",
                "base": "traffic",
                "controllers": ["none"],
                "n": 3,
                "seed": 4,
                "set": SET,
                "accelerate": {"pilot_rounds": 2, "max_samples": 6, "min_events": 1},
            }
        )
    )

    def cmd(out):
        return [sys.executable, "-m", "cosim.cli", "batch", str(path), "--out", str(out), "--workers", "1"]

    whole = subprocess.run(cmd(tmp_path / "a"), capture_output=True, text=True, timeout=900)
    assert whole.returncode == 0, whole.stderr[-2000:]
    b = tmp_path / "b"
    p = subprocess.Popen(cmd(b), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.time()
    while not (b / "final-1" / "batch.toml").exists() and time.time() - t0 < 600 and p.poll() is None:
        time.sleep(0.2)
    assert p.poll() is None, "the batch ended before the final round could be interrupted"
    time.sleep(2.0)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert not (b / "estimate.json").exists()
    resumed = subprocess.run(cmd(b), capture_output=True, text=True, timeout=900)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    fa, fb = pd.read_parquet(tmp_path / "a" / "final.parquet"), pd.read_parquet(b / "final.parquet")
    cols = [c for c in fa.columns if "wall" not in c]
    pd.testing.assert_frame_equal(fa[cols], fb[cols])
