"""Importance sampling in ``aeb-cosim batch``: proposals, weights, the weighted rate estimate.

(a) The estimator ``mean(I w)`` of :mod:`analysis.importance` is unbiased on cases with a
    known answer (a normal tail P(X > 3) with a shifted-normal proposal; a truncated normal's
    tail from a uniform proposal; both through the batch file's own distributions), and its
    interval covers the exact value at about the nominal rate; the batch sampler's weights
    have E_q[w] = 1 and E_q[w 1{x > t}] = P_f(x > t).
(b) A real lead-braking batch (LQR, about 2 % collisions): the weighted estimate from a
    tilted proposal agrees with plain Monte Carlo of the same nominal within their intervals.
(c) A proposal that does not cover the nominal's support (lead deceleration, headway,
    latency, friction) is an error naming the field; so are a proposal's bad parameters,
    one that gives invalid scenarios, and weights that would overflow.
(d) Weights depend only on (seed, sample_id) (alone, in a range, grown n, rebuilt from
    batch.toml's dict) and the table is the same with 1 and 2 workers; a replay reports
    the row's weight.

Real runs (libsumo, the ego kernel), real worker processes, real Parquet.
"""

from __future__ import annotations

import copy
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import cosim
from analysis.importance import (
    effective_runs,
    effective_sample_size,
    is_rate_interval,
    plain_mc_runs_needed,
    relative_half_width,
    runs_needed,
)
from analysis.rates import rate_interval
from cosim.batch import parts as part_files
from cosim import batch
from cosim.batch.config import BatchConfigError, Distribution, batch_config_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(cosim.__file__).resolve().parents[1]
RARE = ROOT / "examples" / "lead_braking_rare.toml"
ACCEL, HEADWAY, LATENCY = "lead.segments.0.accel_mps2", "lead.time_headway_s", "sensor.latency_s"


# subprocesses import this checkout (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("worktree_on_path")


def rare_dict(**changes) -> dict:
    """The shipped rare-event example as a dict, with ``changes`` (field name -> table or None)."""
    with open(RARE, "rb") as f:
        data = tomllib.load(f)
    data["base"] = "paper"
    for name, table in changes.items():
        if table is None:
            data["fields"].pop(name)
        else:
            data["fields"][name] = table
    return data


def draw(dist: Distribution, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """n values from ``dist``'s proposal through its ppf, and their weights f/q."""
    x = np.array([dist.sampler.ppf(u) for u in rng.random(n)])
    w = np.exp([dist.log_weight(v) for v in x])
    return x, w


# -- (a) unbiased, with a known answer ------------------------------------------------------------
@pytest.mark.parametrize(
    "nominal, proposal, t, exact",
    [
        # P(X > 3), X ~ N(0, 1): 1.35e-3; proposal N(3, 1)
        (dict(kind="normal", mean=0.0, std=1.0), dict(kind="normal", mean=3.0, std=1.0), 3.0, stats.norm.sf(3.0)),
        # X ~ N(1, 0.5) truncated to [0.5, 3]: P(X > 2.5); proposal uniform on [0.5, 3] (truncated density normalised)
        (
            dict(kind="normal", mean=1.0, std=0.5, low=0.5, high=3.0),
            dict(kind="uniform", low=0.5, high=3.0),
            2.5,
            stats.truncnorm.sf(2.5, -1.0, 4.0, loc=1.0, scale=0.5),
        ),
    ],
)
def test_the_weighted_estimate_is_unbiased_and_its_interval_covers(nominal, proposal, t, exact):
    kind = nominal.pop("kind")
    dist = Distribution(kind, **nominal, proposal=Distribution(proposal.pop("kind"), **proposal))
    rng = np.random.default_rng(20261213)
    reps, n = 600, 200
    est, cover, cover_normal, events = [], 0, 0, 0
    for _ in range(reps):
        x, w = draw(dist, n, rng)
        ev = x > t
        p, lo, hi = is_rate_interval(ev, w, 0.95)
        est.append(p)
        cover += lo <= exact <= hi
        _, lo_n, hi_n = is_rate_interval(ev, w, 0.95, method="normal")
        cover_normal += lo_n <= exact <= hi_n
        events += int(ev.sum())
    est = np.array(est)
    se = est.std(ddof=1) / math.sqrt(reps)
    assert events > 20 * reps * n * exact  # the proposal made the event frequent
    assert abs(est.mean() - exact) < 4 * se  # unbiased: the mean of the estimates is the tail
    assert se < 0.05 * exact  # ... and that check was sharp
    assert abs(cover / reps - 0.95) < 0.03  # coverage about nominal (SE 0.009)
    assert cover / reps >= cover_normal / reps - 0.01


def test_few_events_wilson_with_effective_runs_covers_better_than_the_normal_interval():
    """20 runs from N(3, 1) for P(N(0,1) > 3): about 10 events a replication, skewed weights."""
    dist = Distribution("normal", mean=0.0, std=1.0, proposal=Distribution("normal", mean=3.0, std=1.0))
    rng = np.random.default_rng(7)
    exact = stats.norm.sf(3.0)
    wil = nor = 0
    reps = 1500
    for _ in range(reps):
        x, w = draw(dist, 20, rng)
        _, lo, hi = is_rate_interval(x > 3.0, w, 0.95)
        wil += lo <= exact <= hi
        _, lo, hi = is_rate_interval(x > 3.0, w, 0.95, method="normal")
        nor += lo <= exact <= hi
    assert wil > nor  # measured 0.90 against 0.89 (and 0.94 / 0.91 at 100 runs, mean 1.5)
    assert wil / reps > 0.87


def test_batch_sampler_weights_have_mean_one_and_give_the_nominal_probability():
    """The rare example's own sampler: E_q[w] = 1 for the whole weight; for one field's factor
    r = f/q, E_q[r 1{accel > 8}] = P_f = 1/7 and E_q[r 1{wet}] = 0.3 (the product's tail is
    heavy, so these are checked field by field; the product is checked against scipy below)."""
    cfg = batch_config_from_dict(rare_dict(), n=4000, seed=5)
    samples = cfg.samples()
    w = np.array([s.weight for s in samples])
    se = w.std(ddof=1) / math.sqrt(len(w))
    assert abs(w.mean() - 1.0) < 4 * se and se < 0.2
    accel = np.array([s.values[ACCEL] for s in samples])
    r_a = np.exp([cfg.fields[ACCEL].log_weight(a) for a in accel])
    q8 = stats.truncnorm.sf(8.0, -2.75, 0.75, loc=7.5, scale=2.0)  # the proposal's P(accel > 8): 0.227
    assert abs(np.mean(accel > 8.0) - q8) < 4 * math.sqrt(q8 * (1 - q8) / len(w))  # drawn from it (nominal 1/7)
    assert abs(r_a.mean() - 1.0) < 4 * r_a.std(ddof=1) / math.sqrt(len(w))
    p, lo, hi = is_rate_interval(accel > 8.0, r_a, 0.999)
    assert lo <= 1.0 / 7.0 <= hi and hi - lo < 0.03
    wet = np.array([s.values["road_friction"] == "wet" for s in samples])
    r_w = np.exp([cfg.fields["road_friction"].log_weight(s.values["road_friction"]) for s in samples])
    p, lo, hi = is_rate_interval(wet, r_w, 0.999)
    assert abs(np.mean(wet) - 0.5) < 0.03 and lo <= 0.3 <= hi


def test_weight_is_the_product_of_the_nominal_over_the_proposal_densities():
    """Against scipy.stats' densities, field by field (truncated ones normalised)."""
    cfg = batch_config_from_dict(rare_dict(), n=20, seed=9)
    tn = stats.truncnorm
    for s in cfg.samples():
        v = s.values
        a = v[ACCEL]
        f_a = 1.0 / 7.0
        q_a = tn.pdf(a, (2.0 - 7.5) / 2.0, (9.0 - 7.5) / 2.0, loc=7.5, scale=2.0)
        sp = v["ego_speed_kmh"]
        f_s = 1.0 / 50.0
        q_s = tn.pdf(sp, -10.0 / 15.0, 40.0 / 15.0, loc=40.0, scale=15.0)
        h = v[HEADWAY]
        f_h = tn.pdf(h, -2.0, 13.0 / 3.0, loc=1.2, scale=0.3)
        q_h = tn.pdf(h, -0.9 / 0.35, 1.0 / 0.35, loc=1.5, scale=0.35)
        lat = v[LATENCY]
        f_l = stats.lognorm.pdf(lat, 0.5, scale=math.exp(-3.5)) / stats.lognorm.cdf(0.2, 0.5, scale=math.exp(-3.5))
        q_l = stats.lognorm.pdf(lat, 0.6, scale=math.exp(-3.3)) / stats.lognorm.cdf(0.2, 0.6, scale=math.exp(-3.3))
        r = {"dry": 0.7 / 0.5, "wet": 0.3 / 0.5}[v["road_friction"]]
        b = {"same": 0.95 / 0.5, "dry": 0.05 / 0.5}[v["assumed_friction"]]
        assert s.weight == pytest.approx(f_s / q_s * f_a / q_a * f_h / q_h * f_l / q_l * r * b, rel=1e-9)


def test_interval_helpers_reduce_to_plain_monte_carlo_and_hand_worked_numbers():
    ev = np.r_[np.ones(7, bool), np.zeros(993, bool)]
    ones = np.ones(1000)
    assert is_rate_interval(ev, ones, 0.95) == pytest.approx(rate_interval(7, 1000, 0.95))
    assert effective_sample_size(ones) == pytest.approx(1000.0)
    assert effective_sample_size([1.0, 0.0, 0.0, 0.0]) == pytest.approx(1.0)
    assert effective_runs(ev, ones) == pytest.approx(1000.0)
    # plain MC at p = 1e-3, l = 0.3, 90 %: 1.645^2 x 0.999 / (1e-3 x 0.09) = 30,036 runs
    assert plain_mc_runs_needed(1e-3, 0.3, 0.90) == pytest.approx(1.6448536**2 * 0.999 / 9e-5, rel=1e-6)
    assert 30000 < plain_mc_runs_needed(1e-3, 0.3, 0.90) < 30100
    need = runs_needed(ev, ones, 0.3, 0.90)  # weights 1: the same need, up to s^2's n / (n - 1)
    assert need["runs_is"] == pytest.approx(need["runs_plain_mc"] * 1000 / 999, rel=1e-9)
    # half the events, each of weight 2: the same estimate, twice the variance per run
    ev2 = np.r_[np.ones(7, bool), np.zeros(1993, bool)]
    w2 = np.r_[np.full(7, 2.0), np.ones(1993)]
    p2 = is_rate_interval(ev2, w2)[0]
    assert p2 == pytest.approx(0.007)
    assert relative_half_width(ev2, w2) > relative_half_width(ev, ones)
    assert math.isinf(relative_half_width(np.zeros(10, bool), np.ones(10)))
    _, lo, hi = is_rate_interval(np.zeros(100, bool), np.ones(100))
    assert lo == 0.0 and hi == pytest.approx(rate_interval(0, 100)[2])  # exactly 0, not a rounding residue
    for n in (7, 142, 1000):
        assert is_rate_interval(np.zeros(n, bool), np.ones(n))[1] == 0.0
    for bad, word in (
        ((ev, ones[:-1]), "same length"),
        ((ev, -ones), "weights"),
        ((ev, ones * np.inf), "weights"),
        ((np.full(1000, 2), ones), "events"),
    ):
        with pytest.raises(ValueError, match=word):
            is_rate_interval(*bad)
    with pytest.raises(ValueError, match="confidence"):
        is_rate_interval(ev, ones, 1.5)
    with pytest.raises(ValueError, match="no event"):
        runs_needed(np.zeros(10, bool), np.ones(10))


# -- (b) a real batch: weighted estimate == plain Monte Carlo ---------------------------------------
def test_lead_braking_weighted_estimate_agrees_with_plain_monte_carlo(tmp_path):
    """LQR, road wet half the time and believed dry half the time: about 2 % collisions
    (nearly all wet believed dry). 400 plain runs against 400 from a proposal that makes
    the wet-believed-dry trips 64 % of the runs and tilts the deceleration and headway."""
    nominal = {
        "road_friction": {"dist": "choice", "values": ["dry", "wet"], "p": [0.5, 0.5]},
        "assumed_friction": {"dist": "choice", "values": ["same", "dry"], "p": [0.5, 0.5]},
    }
    data = rare_dict(**nominal)
    tilted = copy.deepcopy(data)
    tilted["fields"]["road_friction"]["proposal"] = {"dist": "choice", "values": ["dry", "wet"], "p": [0.2, 0.8]}
    tilted["fields"]["assumed_friction"]["proposal"] = {"dist": "choice", "values": ["same", "dry"], "p": [0.2, 0.8]}
    plain_cfg = batch_config_from_dict(data, n=400, seed=11).without_proposals()
    is_cfg = batch_config_from_dict(tilted, n=400, seed=12)
    assert not plain_cfg.has_proposals and is_cfg.has_proposals
    plain = batch.run_batch(plain_cfg, tmp_path / "plain", workers=2, progress=False).table
    tilt = batch.run_batch(is_cfg, tmp_path / "is", workers=2, progress=False).table
    assert (plain["status"] == "ok").all() and (tilt["status"] == "ok").all()
    assert (plain["weight"] == 1.0).all()
    k = int(plain["collision"].sum())
    p_mc, lo_mc, hi_mc = rate_interval(k, len(plain), 0.95)
    p_is, lo_is, hi_is = is_rate_interval(tilt["collision"], tilt["weight"], 0.95)
    assert 3 <= k <= 25  # a rate of about 1-5 %
    assert tilt["collision"].sum() >= 4 * k  # the proposal makes collisions frequent
    assert lo_mc <= p_is <= hi_mc  # agreement within the intervals
    assert lo_is <= hi_mc and lo_mc <= hi_is
    assert hi_is - lo_is < 0.7 * (hi_mc - lo_mc)  # and the weighted interval is the narrower
    # the collisions are the wet roads believed dry, under both samplers
    wd = tilt[tilt["collision"]]
    assert ((wd["road_friction"] == "wet") & (wd["assumed_friction"] == "dry")).mean() > 0.8


# -- (c) validation: the proposal covers the nominal's support ---------------------------------------
@pytest.mark.parametrize(
    "name, table, words",
    [
        (
            ACCEL,
            {"dist": "uniform", "low": 2.0, "high": 9.0, "proposal": {"dist": "uniform", "low": 3.0, "high": 12.0}},
            ["support [3, 12]", "[2, 9]", "low <= 2"],
        ),
        (
            HEADWAY,
            {
                "dist": "normal",
                "mean": 1.2,
                "std": 0.3,
                "low": 0.6,
                "high": 2.5,
                "proposal": {"dist": "normal", "mean": 1.5, "std": 0.3, "low": 0.8, "high": 2.5},
            },
            ["[0.6, 2.5]"],
        ),
        (
            "lead.gap_m",
            {
                "dist": "uniform",
                "low": 10.0,
                "high": 40.0,
                "proposal": {"dist": "normal", "mean": 20.0, "std": 5.0, "low": 10.0, "high": 30.0},
            },
            ["high >= 40"],
        ),
        (
            LATENCY,
            {
                "dist": "lognormal",
                "mu": -3.5,
                "sigma": 0.5,
                "high": 0.2,
                "proposal": {"dist": "lognormal", "mu": -3.0, "sigma": 0.5, "low": 0.01, "high": 0.2},
            },
            ["low <= 0"],
        ),
        (
            LATENCY,
            {
                "dist": "lognormal",
                "mu": -3.5,
                "sigma": 0.5,
                "high": 0.2,
                "proposal": {"dist": "lognormal", "mu": -3.0, "sigma": 0.5, "high": 0.15},
            },
            ["high >= 0.2"],
        ),
        (
            "road_friction",
            {
                "dist": "choice",
                "values": ["dry", "wet"],
                "p": [0.7, 0.3],
                "proposal": {"dist": "choice", "values": ["dry", "wet"], "p": [1.0, 0.0]},
            },
            ["never draws 'wet'"],
        ),
        (
            "road_friction",
            {
                "dist": "choice",
                "values": ["dry", "wet"],
                "p": [0.7, 0.3],
                "proposal": {"dist": "choice", "values": ["dry", "ice"]},
            },
            ["never draws 'wet'"],
        ),
        (
            ACCEL,
            {"dist": "uniform", "low": 2.0, "high": 9.0, "proposal": {"dist": "choice", "values": [2.0, 9.0]}},
            ["must be one of"],
        ),
        (
            "road_friction",
            {"dist": "choice", "values": ["dry", "wet"], "proposal": {"dist": "uniform", "low": 0.1, "high": 1.0}},
            ["must be a choice"],
        ),
        (
            "lead.speed_offset_kmh",
            {"dist": "fixed", "value": 0.0, "proposal": {"dist": "uniform", "low": -1.0, "high": 1.0}},
            ["takes no proposal"],
        ),
        (
            ACCEL,
            {
                "dist": "uniform",
                "low": 2.0,
                "high": 9.0,
                "proposal": {"dist": "normal", "mean": 7.0, "std": -1.0, "low": 2.0, "high": 9.0},
            },
            [".proposal.std = -1", "expected > 0"],
        ),
        (
            ACCEL,
            {"dist": "uniform", "low": 2.0, "high": 9.0, "proposal": {"dist": "uniform", "low": 2.0}},
            [".proposal.high is required"],
        ),
        # covers the support but also draws invalid values: the validation of the drawn values
        (
            LATENCY,
            {
                "dist": "lognormal",
                "mu": -3.5,
                "sigma": 0.5,
                "high": 0.2,
                "proposal": {"dist": "lognormal", "mu": -3.0, "sigma": 0.5, "high": 5.0},
            },
            ["the proposal lognormal", "5.0"],
        ),
        # a far too narrow proposal: the weight at its extremes overflows
        (
            "ego_speed_kmh",
            {
                "dist": "normal",
                "mean": 50.0,
                "std": 10.0,
                "low": 30.0,
                "high": 80.0,
                "proposal": {"dist": "normal", "mean": 50.0, "std": 0.2, "low": 30.0, "high": 80.0},
            },
            ["not finite", "widen the proposal"],
        ),
    ],
)
def test_a_bad_proposal_is_an_error_naming_the_field(name, table, words):
    data = rare_dict(**{name: table})
    if name == "lead.gap_m":
        data["fields"].pop(HEADWAY)
    with pytest.raises(BatchConfigError) as err:
        batch_config_from_dict(data, "rare.toml")
    msg = str(err.value)
    assert msg.startswith("rare.toml: ") and f'fields."{name}"' in msg
    for w in words:
        assert w in msg, msg


def test_proposals_on_the_dangerous_fields_are_accepted_and_drawn():
    """Lead deceleration, gap, friction and latency each with a proposal: the values come from it."""
    data = rare_dict(**{HEADWAY: None})
    data["fields"]["lead.gap_m"] = {
        "dist": "uniform",
        "low": 10.0,
        "high": 40.0,
        "proposal": {"dist": "normal", "mean": 15.0, "std": 4.0, "low": 10.0, "high": 40.0},
    }
    cfg = batch_config_from_dict(data, n=400, seed=2)
    s = cfg.samples()
    gap = np.array([x.values["lead.gap_m"] for x in s])
    lat = np.array([x.values[LATENCY] for x in s])
    assert np.median(gap) < 19.0  # nominal median 25
    assert np.median(lat) > math.exp(-3.5) * 1.1  # nominal median 30 ms, proposal 37 ms
    assert all(x.scenario.lead.gap_m == x.values["lead.gap_m"] for x in s)
    assert all(x.scenario.sensor.latency_s == x.values[LATENCY] for x in s)


# -- (d) reproducible weights ---------------------------------------------------------------------
@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_weights_depend_only_on_seed_and_sample_id(method):
    data = rare_dict()
    data["method"] = method
    a = batch_config_from_dict(data, n=64, seed=3)
    w = [s.weight for s in a.samples()]
    assert len(set(w)) == 64 and min(w) > 0
    assert [a.sample(k).weight for k in (0, 5, 63)] == [w[0], w[5], w[63]]
    assert [s.weight for s in a.samples([40, 2, 2])] == [w[40], w[2], w[2]]
    again = batch_config_from_dict(a.to_dict())  # what batch.toml records rebuilds them
    assert again == a and [s.weight for s in again.samples()] == w
    assert a.to_dict()["fields"][ACCEL]["proposal"] == {
        "dist": "normal",
        "mean": 7.5,
        "std": 2.0,
        "low": 2.0,
        "high": 9.0,
    }
    if method != "lhs":  # (an LHS design depends on n by construction)
        grown = batch_config_from_dict(data, n=128, seed=3)
        assert [s.weight for s in grown.samples(range(64))] == w
    assert [s.weight for s in batch_config_from_dict(data, n=64, seed=4).samples()] != w
    assert all(s.weight == 1.0 for s in a.without_proposals().samples())


def test_weight_column_with_one_and_two_workers_and_in_a_replay(tmp_path):
    cfg = batch_config_from_dict(rare_dict(), n=24, seed=28)
    one = batch.run_batch(cfg, tmp_path / "w1", workers=1, progress=False).table
    two = batch.run_batch(cfg, tmp_path / "w2", workers=2, chunk_size=5, progress=False).table
    pd.testing.assert_frame_equal(one, two)
    assert (one["status"] == "ok").all()
    assert one["weight"].tolist() == [s.weight for s in cfg.samples()]
    assert one["weight"].nunique() == 24
    disk = pd.read_parquet(tmp_path / "w2" / batch.RESULTS_DIR)
    assert disk["weight"].dtype == np.float64 and "weight" in part_files.results_schema(cfg).names
    manifest = batch.read_batch_manifest(tmp_path / "w2")
    assert manifest["inputs"]["config"]["fields"]["assumed_friction"]["proposal"]["p"] == [0.5, 0.5]
    # the same command resumes (nothing to run) with the same table
    again = batch.run_batch(cfg, tmp_path / "w2", workers=2, progress=False)
    assert again.ran_rows == 0
    pd.testing.assert_frame_equal(again.table, two)
    rep = batch.replay(tmp_path / "w1", 7)
    assert rep["weight"] == one.loc[one.sample_id == 7, "weight"].item()
    assert rep["outcomes"][0]["collision"] == one.loc[one.sample_id == 7, "collision"].item()


def test_without_proposals_the_weight_column_is_one(tmp_path):
    cfg = batch_config_from_dict(rare_dict(), n=6, seed=1).without_proposals()
    df = batch.run_batch(cfg, tmp_path / "plain", workers=1, progress=False).table
    assert (df["weight"] == 1.0).all() and len(df) == 6


def test_a_folder_from_before_the_weight_column_resumes_with_weight_one(tmp_path):
    """Parts without ``weight`` (an older aeb-cosim wrote them) get weight 1.0 on resume; the
    missing rows run; the table equals an uninterrupted run."""
    import pyarrow.parquet as pq

    cfg = batch_config_from_dict(rare_dict(), n=8, seed=4).without_proposals()
    full = batch.run_batch(cfg, tmp_path / "ref", workers=1, progress=False).table
    out = tmp_path / "old"
    batch.run_batch(cfg, out, workers=1, chunk_size=2, part_rows=2, progress=False)
    parts = sorted((out / batch.RESULTS_DIR).glob("part-*.parquet"))
    assert len(parts) >= 2
    for p in parts:
        pq.write_table(pq.read_table(p).drop(["weight"]), p)
    parts[-1].unlink()
    again = batch.run_batch(cfg, out, workers=1, progress=False)
    assert 0 < again.ran_rows < 8
    pd.testing.assert_frame_equal(again.table, full)
    assert all("weight" in pq.read_schema(p).names for p in (out / batch.RESULTS_DIR).glob("part-*.parquet"))
    assert "from before the weight column" in (out / batch.LOG_NAME).read_text()


def test_the_cli_runs_the_rare_example_and_prints_the_weighted_rate(tmp_path, capsys):
    """``aeb-cosim batch examples/lead_braking_rare.toml --n 40``: weighted rows, the weighted rate printed."""
    from cosim.cli import main

    assert (
        main(["batch", str(RARE), "--n", "40", "--seed", "2", "--out", str(tmp_path / "rare"), "--workers", "2"]) == 0
    )
    out = capsys.readouterr().out
    df = pd.read_parquet(tmp_path / "rare" / batch.RESULTS_DIR)
    assert len(df) == 40 and (df["status"] == "ok").all() and df["weight"].nunique() == 40
    p, lo, hi = is_rate_interval(df["collision"], df["weight"], 0.95)
    assert df["collision"].sum() >= 1  # the proposal finds collisions in 40 runs
    assert "importance-weighted collision rate" in out and f"{p:.3g}" in out and f"[{lo:.3g}, {hi:.3g}]" in out
    # a field whose proposal adds a value the nominal never draws: rows of weight 0, the right column type
    data = rare_dict(
        road_friction={
            "dist": "choice",
            "values": ["dry", "wet"],
            "p": [0.7, 0.3],
            "proposal": {"dist": "choice", "values": ["dry", "wet", "snow"]},
        }
    )
    cfg = batch_config_from_dict(data, n=30, seed=1)
    snow = [s for s in cfg.samples() if s.values["road_friction"] == "snow"]
    assert snow and all(s.weight == 0.0 for s in snow)
    assert str(part_files.results_schema(cfg).field("road_friction").type) == "string"
