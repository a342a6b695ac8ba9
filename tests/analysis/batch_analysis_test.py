"""The analysis functions on a real ``aeb-cosim batch`` table (real runs, real Parquet).

The example's AEB avoids every collision, so the event here is a close call: the smallest
bumper gap below 1 m (both outcomes occur). The functions must read the batch's own columns
(dotted sampled-field names, ``status``, ``sample_id`` pairing) as they are on disk.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from analysis.collision_maps import binned_map, logistic_surface
from analysis.injury import impact_speed_summary, risk_by_group
from analysis.paired import paired_comparison, pairwise_table
from analysis.rates import collision_rates, event_rates
from cosim.cli import main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
X, Y = "lead.time_headway_s", "lead.segments.0.accel_mps2"


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), old or ""])
    try:
        cfg = tomllib.loads((ROOT / "examples" / "lead_braking_mc.toml").read_text())
        cfg.update(name="lead_braking_small", n=64)
        cfg["fields"][X] = {"dist": "uniform", "low": 0.3, "high": 1.2}
        cfg["fields"][Y] = {"dist": "uniform", "low": 4.0, "high": 10.0}
        d = tmp_path_factory.mktemp("batch")
        (d / "c.toml").write_text(tomli_w.dumps(cfg))
        assert main(["batch", str(d / "c.toml"), "--workers", "1", "--out", str(d / "out")]) == 0
        df = pd.read_parquet(d / "out" / "results.parquet")
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old
    return df.assign(close_call=df["min_gap_m"] < 1.0)


def test_rates_and_paired_comparison_on_a_batch(table):
    assert len(table) == 128 and (table["status"] == "ok").all()
    k = table.groupby("controller")["close_call"].sum()
    assert 0 < k.sum() < 128
    r = event_rates(table, events=("collision", "any_collision", "close_call"), by="controller")
    cc = r[r["event"] == "close_call"].set_index("controller")
    assert cc["events"].to_dict() == k.to_dict() and (cc["runs"] == 64).all()
    assert (r.loc[r["event"] == "any_collision", "events"] == 0).all()
    p = paired_comparison(table, "smc", "lqr", event="close_call")
    assert p["n"] == 64 and p["only_a"] + p["both"] == k["smc"] and p["only_b"] + p["both"] == k["lqr"]
    assert p["rd_low"] <= p["risk_difference"] <= p["rd_high"] and 0 <= p["mcnemar_p"] <= 1
    per = pairwise_table(table, event="close_call", by="road_friction")
    assert per["n"].sum() == 64
    rates = collision_rates(table, by=["controller", "road_friction"], event="close_call")
    assert rates["runs"].sum() == 128


def test_maps_and_injury_on_a_batch(table):
    m = binned_map(table, X, Y, event="close_call", bins=3)
    assert m["runs"].sum() == 128
    s = logistic_surface(table, X, Y, event="close_call", terms="linear")
    c = s.coefficients()
    # a longer headway leaves more room: fewer close calls (negative slope, significantly)
    assert c.loc["x", "ci_high"] < 0
    assert np.isfinite(s.grid["p"]).all()
    risk = risk_by_group(table, by="controller")
    assert (risk["mean_risk"] == 0).all() and (risk["collisions"] == 0).all()  # no contact, no injury
    assert impact_speed_summary(table, by="controller")["collisions"].eq(0).all()
