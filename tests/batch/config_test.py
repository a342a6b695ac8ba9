"""The batch definition file (cosim.batch.config): sampling, reproducibility, validation."""

from __future__ import annotations

import math
import pickle
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from scipy import stats
from scipy.stats import qmc

from cosim.batch.config import (
    CONTROLLERS,
    BatchConfig,
    BatchConfigError,
    Distribution,
    batch_config_from_dict,
    load_batch_config,
    scenario_seed,
)
from cosim.scenario import KMH, ScenarioError, apply_overrides, load_scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def write(
    tmp_path: Path, fields: str = "", *, base="paper", n=40, seed=3, method="random", head: str = "", name="b.toml"
) -> Path:
    """A batch file in tmp_path: the top keys, then ``head`` (e.g. [set]), then [fields]."""
    f = tmp_path / name
    f.write_text(
        f'name = "t"\nbase = "{base}"\ncontrollers = ["smc", "lqr"]\nn = {n}\nseed = {seed}\n'
        f'method = "{method}"\n{head}\n[fields]\n{fields}\n'
    )
    return f


THREE = (
    '"ego_speed_kmh" = { dist = "uniform", low = 30.0, high = 80.0 }\n'
    '"road_friction" = { dist = "choice", values = ["dry", "wet"], p = [0.7, 0.3] }\n'
    '"lead.time_headway_s" = { dist = "normal", mean = 1.2, std = 0.3, low = 0.5, high = 3.0 }\n'
    '"actuator.brake_lag_s" = { dist = "fixed", value = 0.07 }\n'
)


# -- reproducibility ------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_same_config_and_seed_give_identical_samples_and_alone_equals_in_a_batch(tmp_path, method):
    f = write(tmp_path, THREE, method=method)
    a, b = load_batch_config(f), load_batch_config(f)
    sa, sb = a.samples(), b.samples()
    assert [s.values for s in sa] == [s.values for s in sb]
    assert [s.scenario for s in sa] == [s.scenario for s in sb]
    fresh = load_batch_config(f)
    for k in (0, 1, 17, 39):
        assert fresh.sample(k) == sa[k]
    # out of order and with repeats: still each sample's own values
    assert [s.sample_id for s in fresh.samples([7, 3, 4, 5, 3, 30])] == [7, 3, 4, 5, 3, 30]
    assert [s.values for s in fresh.samples([7, 3, 4, 5, 3, 30])] == [sa[k].values for k in (7, 3, 4, 5, 3, 30)]
    other = load_batch_config(f, seed=4).samples()
    assert [s.values for s in other] != [s.values for s in sa]
    assert all(s.values["actuator.brake_lag_s"] == 0.07 for s in sa)
    assert all(type(v) in (float, str) for s in sa for v in s.values.values())


@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_samples_from_unit_points_made_elsewhere_are_the_same(tmp_path, method):
    """A batch's parent sends each chunk's unit points; a worker's samples from them are its own."""
    f = write(tmp_path, THREE, method=method)
    parent, worker = load_batch_config(f), load_batch_config(f)
    ids = [9, 2, 3, 31]
    unit = parent.unit_points(ids)
    assert unit.shape == (4, 3)
    assert worker.samples(ids, unit=unit) == worker.samples(ids) == parent.samples(ids)
    assert worker.samples(ids, unit=unit[::-1]) != worker.samples(ids)  # the points are used, not remade


@pytest.mark.parametrize("method", ["random", "sobol"])
def test_random_and_sobol_depend_only_on_seed_and_id_so_growing_n_keeps_the_samples(tmp_path, method):
    f = write(tmp_path, THREE, method=method)
    small, big = load_batch_config(f, n=10), load_batch_config(f, n=1000)
    assert small.samples() == big.samples(range(10))


def test_lhs_depends_on_n(tmp_path):
    f = write(tmp_path, THREE, method="lhs")
    assert load_batch_config(f, n=10).sample(0) != load_batch_config(f, n=20).sample(0)


def test_the_unit_points_are_the_documented_streams(tmp_path):
    fields = (
        '"sensor.gap_noise_std_m" = { dist = "uniform", low = 0.0, high = 1.0 }\n'
        '"margin_m" = { dist = "uniform", low = 0.0, high = 1.0 }\n'
    )
    rnd = load_batch_config(write(tmp_path, fields, seed=11))
    for k in (0, 5):
        ss = np.random.SeedSequence(11, spawn_key=(k,))
        u = np.random.default_rng(ss.spawn(1)[0]).random(2)
        assert list(rnd.sample(k).values.values()) == pytest.approx(list(u), abs=1e-15)
    sob = load_batch_config(write(tmp_path, fields, seed=11, method="sobol", n=16))
    eng = qmc.Sobol(2, scramble=True, rng=np.random.default_rng(np.random.SeedSequence(11, spawn_key=(2**32,))))
    pts = eng.random(16)
    got = np.array([list(s.values.values()) for s in sob.samples()])
    assert np.abs(got - pts).max() <= 1e-15
    assert sob.sample(9).values == sob.samples()[9].values


def test_scenario_seed_name_and_common_scenario(tmp_path):
    cfg = load_batch_config(write(tmp_path, THREE, seed=5))
    seeds = []
    for s in cfg.samples():
        expected = int(np.random.SeedSequence(5, spawn_key=(s.sample_id,)).generate_state(1, np.uint32)[0]) >> 1
        assert s.scenario.seed == expected == scenario_seed(5, s.sample_id)
        assert 0 <= s.scenario.seed <= 2**31 - 1
        assert s.scenario.name == f"paper-{s.sample_id}"
        seeds.append(s.scenario.seed)
    assert len(set(seeds)) == len(seeds)


def test_long_base_name_is_truncated_keeping_the_id(tmp_path):
    (tmp_path / "s.toml").write_text(f'name = "{"x" * 100}"\n[lead]\ngap_m = 20.0\n')
    cfg = batch_config_from_dict(
        {"name": "t", "base": "s.toml", "controllers": ["smc"], "n": 12000}, base_dir=tmp_path
    )  # (load_batch_config would build all 12000)
    name = cfg.sample(11999).scenario.name
    assert len(name) == 100 and name.endswith("-11999")


# -- marginals ------------------------------------------------------------------------------
U = np.random.default_rng(20240601).random(2000)


def draws(d: Distribution) -> np.ndarray:
    return np.array([d.ppf(u) for u in U])


def test_uniform_marginal():
    x = draws(Distribution("uniform", low=30.0, high=80.0))
    assert stats.kstest(x, stats.uniform(30, 50).cdf).pvalue > 1e-3
    assert x.min() >= 30 and x.max() < 80


def test_normal_marginal_and_truncation():
    x = draws(Distribution("normal", mean=1.2, std=0.3))
    assert stats.kstest(x, stats.norm(1.2, 0.3).cdf).pvalue > 1e-3
    d = Distribution("normal", mean=1.2, std=0.3, low=1.0, high=2.0)
    x = draws(d)
    assert x.min() >= 1.0 and x.max() <= 2.0
    ref = stats.truncnorm((1.0 - 1.2) / 0.3, (2.0 - 1.2) / 0.3, loc=1.2, scale=0.3)
    assert stats.kstest(x, ref.cdf).pvalue > 1e-3
    # truncated far in the upper tail (the mirrored branch) and one-sided
    tail = draws(Distribution("normal", mean=0.0, std=1.0, low=5.0, high=6.0))
    assert tail.min() >= 5.0 and tail.max() <= 6.0
    assert stats.kstest(tail, stats.truncnorm(5.0, 6.0).cdf).pvalue > 1e-3
    one = draws(Distribution("normal", mean=0.0, std=1.0, high=0.5))
    assert np.isfinite(one).all() and one.max() <= 0.5
    assert Distribution("normal", mean=0.0, std=1.0, high=0.5).support() == [-math.inf, 0.5]


def test_lognormal_marginal_and_truncation():
    x = draws(Distribution("lognormal", mu=-3.5, sigma=0.5))
    assert stats.kstest(x, stats.lognorm(s=0.5, scale=math.exp(-3.5)).cdf).pvalue > 1e-3
    assert Distribution("lognormal", mu=-3.5, sigma=0.5).support() == [0.0, math.inf]
    x = draws(Distribution("lognormal", mu=-3.5, sigma=0.5, low=0.02, high=0.05))
    assert x.min() >= 0.02 and x.max() <= 0.05
    ref = stats.truncnorm((math.log(0.02) + 3.5) / 0.5, (math.log(0.05) + 3.5) / 0.5, loc=-3.5, scale=0.5)
    assert stats.kstest(np.log(x), ref.cdf).pvalue > 1e-3


def test_choice_frequencies_and_fixed():
    d = Distribution("choice", values=("dry", "wet", 0.5), p=(0.5, 0.3, 0.2))
    x = [d.ppf(u) for u in U]
    for v, p in zip(d.values, d.p):
        freq = sum(1 for y in x if y == v) / len(x)
        assert abs(freq - p) < 4 * math.sqrt(p * (1 - p) / len(x))
    assert Distribution("choice", values=("a", "b")).ppf(0.49) == "a"
    assert Distribution("choice", values=("a", "b")).ppf(0.5) == "b"
    assert Distribution("choice", values=("a", "b", "c"), p=(0.5, 0.0, 0.5)).support() == ["a", "c"]
    assert {Distribution("choice", values=("a", "b", "c"), p=(0.5, 0.0, 0.5)).ppf(u) for u in U} == {"a", "c"}
    assert Distribution("fixed", value=0.07).ppf(0.9) == 0.07 and Distribution("fixed", value=3).support() == [3]


def test_marginals_through_the_batch(tmp_path):
    cfg = load_batch_config(write(tmp_path, THREE, n=2000))
    vals = [s.values for s in cfg.samples()]
    speeds = np.array([v["ego_speed_kmh"] for v in vals])
    assert stats.kstest(speeds, stats.uniform(30, 50).cdf).pvalue > 1e-3
    wet = sum(v["road_friction"] == "wet" for v in vals) / len(vals)
    assert abs(wet - 0.3) < 4 * math.sqrt(0.3 * 0.7 / len(vals))
    h = np.array([v["lead.time_headway_s"] for v in vals])
    assert h.min() >= 0.5 and h.max() <= 3.0


@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_sobol_and_lhs_are_in_range_and_stratified(tmp_path, method):
    n = 64
    fields = "".join(
        f'"{k}" = {{ dist = "uniform", low = 0.0, high = 1.0 }}\n'
        for k in ("sensor.gap_noise_std_m", "sensor.speed_noise_std_mps", "margin_m")
    )
    cfg = load_batch_config(write(tmp_path, fields, n=n, method=method))
    pts = np.array([list(s.values.values()) for s in cfg.samples()])
    assert pts.min() >= 0.0 and pts.max() < 1.0
    for j in range(3):  # one point in each of the n strata of every dimension
        assert sorted(np.floor(pts[:, j] * n).astype(int)) == list(range(n))


# -- sampleable fields ------------------------------------------------------------------------
SAMPLEABLE = [
    ("paper", "ego_speed_kmh", "uniform, low = 30.0, high = 80.0", lambda sc, v: sc.ego_speed_kmh == v),
    ("paper", "lead.gap_m", "uniform, low = 5.0, high = 50.0", lambda sc, v: sc.lead.gap_m == v),
    (
        "paper",
        "lead.time_headway_s",
        "uniform, low = 0.5, high = 2.0",
        lambda sc, v: sc.lead.gap_m == pytest.approx(v * sc.ego_speed_kmh * KMH),
    ),
    (
        "paper",
        "lead.speed_offset_kmh",
        "uniform, low = -30.0, high = 0.0",
        lambda sc, v: sc.lead.speed_kmh == pytest.approx(sc.ego_speed_kmh + v),
    ),
    (
        "paper",
        "lead.segments.0.accel_mps2",
        "uniform, low = 2.0, high = 9.0",
        lambda sc, v: sc.lead.segments[0].accel_mps2 == v,
    ),
    (
        "paper",
        "lead.segments.0.ramp_s",
        "uniform, low = 0.0, high = 1.0",
        lambda sc, v: sc.lead.segments[0].ramp_s == v,
    ),
    ("paper", "lead.start_delay_s", "uniform, low = 0.0, high = 3.0", lambda sc, v: sc.lead.start_delay_s == v),
    ("ccrb", "ncap.target_decel_mps2", "choice, values = [2.0, 6.0]", lambda sc, v: sc.ncap.target_decel_mps2 == v),
    ("ccrb", "ncap.headway_m", "choice, values = [12.0, 40.0]", lambda sc, v: sc.ncap_test().initial_gap_m == v),
    ("paper", "road_friction", 'choice, values = ["dry", "wet", "snow", 0.5]', lambda sc, v: sc.road_friction == v),
    ("paper", "assumed_friction", 'choice, values = ["same", "dry", 0.6]', lambda sc, v: sc.assumed_friction == v),
    ("paper", "margin_m", "uniform, low = 0.5, high = 2.0", lambda sc, v: sc.margin_m == v),
    ("paper", "sensor.gap_noise_std_m", "uniform, low = 0.0, high = 0.5", lambda sc, v: sc.sensor.gap_noise_std_m == v),
    (
        "paper",
        "sensor.latency_s",
        "lognormal, mu = -3.5, sigma = 0.5, high = 0.2",
        lambda sc, v: sc.sensor.latency_s == v,
    ),
    (
        "paper",
        "actuator.brake_lag_s",
        "normal, mean = 0.07, std = 0.02, low = 0.0, high = 0.2",
        lambda sc, v: sc.actuator.brake_lag_s == v,
    ),
    (
        "traffic",
        "traffic.flow_veh_per_h_per_lane",
        "uniform, low = 600.0, high = 2400.0",
        lambda sc, v: sc.traffic.flow_veh_per_h_per_lane == v,
    ),
    (
        "traffic",
        "traffic.car_following",
        'choice, values = ["EIDM", "IDM", "Krauss"]',
        lambda sc, v: sc.traffic.car_following == v,
    ),
    (
        "traffic",
        "traffic.hard_braking.rate_per_veh_h",
        "uniform, low = 0.0, high = 120.0",
        lambda sc, v: sc.traffic.hard_braking.rate_per_veh_h == v,
    ),
    ("traffic", "traffic.lane_changes", "choice, values = [true, false]", lambda sc, v: sc.traffic.lane_changes is v),
    ("paper", "ego_lane", "choice, values = [0]", lambda sc, v: sc.ego_lane == v),
]


@pytest.mark.parametrize("base, key, dist, check", SAMPLEABLE, ids=[s[1] for s in SAMPLEABLE])
def test_every_listed_field_can_be_sampled(tmp_path, base, key, dist, check):
    kind, _, params = dist.partition(", ")
    lines = f'"{key}" = {{ dist = "{kind}", {params} }}\n'
    if base == "paper" and key != "ego_speed_kmh":  # with the ego speed sampled too (derived fields use it)
        lines += '"ego_speed_kmh" = { dist = "uniform", low = 40.0, high = 60.0 }\n'
    cfg = load_batch_config(write(tmp_path, lines, base=base, n=12))
    seen = set()
    for s in cfg.samples():
        assert check(s.scenario, s.values[key]), (key, s.values)
        seen.add(s.values[key])
    assert len(seen) > 1 or dist.startswith("choice, values = [0]")


def test_nested_table_syntax_for_fields_and_set(tmp_path):
    f = tmp_path / "b.toml"
    f.write_text(
        'name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\n'
        "[set.actuator]\nbrake_lag_s = 0.1\n[set.lead]\nstart_delay_s = 1.0\n"
        '[fields.lead.gap_m]\ndist = "uniform"\nlow = 10.0\nhigh = 20.0\n'
    )
    cfg = load_batch_config(f)
    assert cfg.base_overrides == ("actuator.brake_lag_s=0.1", "lead.start_delay_s=1.0")
    assert cfg.method == "random" and cfg.seed == 0 and cfg.controllers == ("smc",)
    s = cfg.sample(2).scenario
    assert s.actuator.brake_lag_s == 0.1 and s.lead.start_delay_s == 1.0 and 10.0 <= s.lead.gap_m <= 20.0


def test_base_preset_with_suffix(tmp_path):
    assert load_batch_config(write(tmp_path, base="ccrb.toml", n=2)).base == "ccrb"


def test_no_fields_is_a_seed_only_batch(tmp_path):
    cfg = load_batch_config(write(tmp_path, "", base="traffic", method="sobol", n=5))
    assert cfg.sampled_columns() == []
    assert len({s.scenario.seed for s in cfg.samples()}) == 5


def test_sampled_columns_are_all_fields_in_order(tmp_path):
    cfg = load_batch_config(write(tmp_path, THREE))
    assert cfg.sampled_columns() == ["ego_speed_kmh", "road_friction", "lead.time_headway_s", "actuator.brake_lag_s"]
    assert list(cfg.sample(0).values) == cfg.sampled_columns()


# -- validation -------------------------------------------------------------------------------
BAD_FIELDS = [
    (
        '"lead.gap_m" = { dist = "normal", mean = 10.0, std = -1, low = 5.0, high = 20.0 }',
        'b.toml: fields."lead.gap_m".std = -1: expected > 0',
    ),
    (
        '"ego_speed_kmh" = { dist = "uniform", low = 80.0, high = 30.0 }',
        'b.toml: fields."ego_speed_kmh".high = 30: expected > low = 80',
    ),
    ('"ego_speed_kmh" = { dist = "uniform", low = 30.0 }', 'fields."ego_speed_kmh".high is required'),
    ('"ego_speed_kmh" = { dist = "uniform", low = 30.0, high = "fast" }', "fields.\"ego_speed_kmh\".high = 'fast'"),
    (
        '"ego_speed_kmh" = { dist = "uniform", low = 30.0, high = 80.0, mean = 3 }',
        'fields."ego_speed_kmh": unknown key(s) mean',
    ),
    ('"ego_speed_kmh" = { dist = "beta", a = 1 }', "fields.\"ego_speed_kmh\".dist = 'beta'"),
    ('"ego_speed_kmh" = { low = 1.0, high = 2.0 }', 'fields."ego_speed_kmh".dist is required'),
    ('"ego_speed_kmh" = 50.0', 'fields."ego_speed_kmh" = 50.0: expected a table'),
    (
        '"road_friction" = { dist = "choice", values = ["dry", "wet"], p = [0.7, 0.4] }',
        'fields."road_friction".p = [0.7, 0.4]: the probabilities sum to',
    ),
    (
        '"road_friction" = { dist = "choice", values = ["dry", "wet"], p = [1.5, -0.5] }',
        'fields."road_friction".p = [1.5, -0.5]: -0.5 is not a probability',
    ),
    (
        '"road_friction" = { dist = "choice", values = ["dry", "wet"], p = [1.0] }',
        'fields."road_friction".p = [1.0]: expected a list of 2',
    ),
    ('"road_friction" = { dist = "choice", values = [] }', 'fields."road_friction".values = []'),
    (
        '"road_friction" = { dist = "choice", values = ["mud", "dry"] }',
        "fields.\"road_friction\": choice on road_friction can produce 'mud'",
    ),
    (
        '"sensor.latency_s" = { dist = "lognormal", mu = -3.5, sigma = 0.0 }',
        'fields."sensor.latency_s".sigma = 0: expected > 0',
    ),
    (
        '"sensor.latency_s" = { dist = "lognormal", mu = -3.5, sigma = 0.5, low = -1.0, high = 0.1 }',
        'fields."sensor.latency_s".low = -1: expected >= 0',
    ),
    (
        '"sensor.latency_s" = { dist = "normal", mean = 0.0, std = 1.0, low = 30.0, high = 40.0 }',
        'fields."sensor.latency_s".low = 30.0, high = 40.0: the truncation interval holds no probability',
    ),
    (
        '"sensor.latency_s" = { dist = "normal", mean = 0.03, std = 0.01 }',
        'fields."sensor.latency_s": normal on sensor.latency_s can produce values below 0; give low/high to truncate',
    ),
    (
        '"sensor.latency_s" = { dist = "lognormal", mu = -3.5, sigma = 0.5 }',
        'fields."sensor.latency_s": lognormal on sensor.latency_s can produce values above 1; give low/high',
    ),
    (
        '"ego_speed_kmh" = { dist = "uniform", low = 30.0, high = 300.0 }',
        'fields."ego_speed_kmh": uniform on ego_speed_kmh can produce 300.0',
    ),
    (
        '"lead.segments.0.accel_mps2" = { dist = "uniform", low = 0.0, high = 5.0 }',
        'fields."lead.segments.0.accel_mps2": uniform on lead.segments.0.accel_mps2 can produce 0.0',
    ),
    (
        '"lead.segments.1.accel_mps2" = { dist = "uniform", low = 1.0, high = 5.0 }',
        'fields."lead.segments.1.accel_mps2": index 1 is out of range: lead.segments has 1 item(s), 0..0',
    ),
    (
        '"lead.nosuch" = { dist = "uniform", low = 1.0, high = 5.0 }',
        "fields.\"lead.nosuch\": the base scenario 'paper' has no such field: lead: unknown key(s) nosuch",
    ),
    (
        '"nosuch" = { dist = "fixed", value = 1 }',
        "fields.\"nosuch\": the base scenario 'paper' has no such field: scenario: unknown key(s) nosuch",
    ),
    ('"ego_speed_kmh.x" = { dist = "fixed", value = 1 }', 'fields."ego_speed_kmh.x": ego_speed_kmh is not a section'),
    (
        '"traffic.flow_veh_per_h_per_lane" = { dist = "fixed", value = 1000.0 }',
        "fields.\"traffic.flow_veh_per_h_per_lane\": the base scenario 'paper' has no [traffic]",
    ),
    (
        '"ego_lane" = { dist = "uniform", low = 0.0, high = 1.0 }',
        'fields."ego_lane": uniform gives fractional values but ego_lane is an integer; use dist = "choice"',
    ),
    ('"ego_lane" = { dist = "choice", values = [0, 1] }', 'fields."ego_lane": choice on ego_lane can produce 1'),
    ('"seed" = { dist = "fixed", value = 1 }', 'fields."seed": the batch owns'),
    ('"controller" = { dist = "choice", values = ["smc", "lqr"] }', 'fields."controller": the batch owns'),
    (
        '"lead.gap_m" = { dist = "fixed", value = 10.0 }\n"lead.time_headway_s" = { dist = "fixed", value = 1.0 }',
        'fields."lead.time_headway_s" and fields."lead.gap_m" both set lead.gap_m',
    ),
    (
        '"lead.speed_offset_kmh" = { dist = "uniform", low = -150.0, high = 0.0 }',
        'fields."lead.speed_offset_kmh": uniform on lead.speed_offset_kmh can produce -150.0',
    ),
    (
        '"ego_speed_kmh" = { dist = "uniform", low = 10.0, high = 250.0 }\n'
        '"lead.time_headway_s" = { dist = "uniform", low = 1.0, high = 25.0 }',
        "fields: a corner of the fields' supports (ego_speed_kmh = 250.0, lead.time_headway_s = 25.0) is no valid "
        "scenario: lead.gap_m",
    ),
]


@pytest.mark.parametrize("fields, message", BAD_FIELDS, ids=range(len(BAD_FIELDS)))
def test_field_errors_name_the_field(tmp_path, fields, message):
    with pytest.raises(BatchConfigError) as exc:
        load_batch_config(write(tmp_path, fields + "\n"))
    assert str(exc.value).startswith("b.toml: ")
    assert message in str(exc.value)


def test_time_headway_needs_a_lead(tmp_path):
    with pytest.raises(
        BatchConfigError,
        match=r'fields."lead.time_headway_s": the base scenario has no \[lead\].*'
        r"ncap.headway_m",
    ):
        load_batch_config(write(tmp_path, '"lead.time_headway_s" = { dist = "fixed", value = 1.0 }', base="ccrb"))


def test_more_than_ten_fields_check_all_low_and_all_high(tmp_path):
    harmless = "".join(
        f'"{k}" = {{ dist = "uniform", low = 0.0, high = 0.1 }}\n'
        for k in (
            "margin_m",
            "sensor.gap_noise_std_m",
            "sensor.speed_noise_std_mps",
            "sensor.latency_s",
            "supervisor.intervention_end_s",
            "actuator.dead_time_s",
            "actuator.feedback_time_s",
            "supervisor.min_dwell_s",
            "supervisor.release_hysteresis_m",
        )
    )
    ok = load_batch_config(write(tmp_path, harmless + THREE, n=20))
    assert len(ok.sampled_columns()) == 13
    bad = harmless + (
        '"ego_speed_kmh" = { dist = "uniform", low = 10.0, high = 250.0 }\n'
        '"lead.time_headway_s" = { dist = "uniform", low = 1.0, high = 25.0 }\n'
    )
    with pytest.raises(BatchConfigError, match="the fields all at the low / all at the high end of their supports"):
        load_batch_config(write(tmp_path, bad))


@pytest.mark.parametrize(
    "text, message",
    [
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\nbogus = 1\n', "unknown key(s) bogus; allowed"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\n', "n is required"),
        ('name = "t t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\n', "name = 't t'"),
        (
            'name = "t"\nbase = "paper"\ncontrollers = ["smc", "mpc"]\nn = 4\n',
            "'mpc' is not a controller; allowed 'smc', 'lqr', 'ttc', 'none'",
        ),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc", "smc"]\nn = 4\n', "each controller once"),
        ('name = "t"\nbase = "paper"\ncontrollers = []\nn = 4\n', "controllers = []"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 0\n', "n = 0: expected an integer in [1, 10000000]"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 2.5\n', "n = 2.5: expected an integer"),
        (
            'name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\nseed = -1\n',
            "seed = -1: expected an integer in [0, ",
        ),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\nmethod = "halton"\n', "method = 'halton': allowed"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 2000000\nmethod = "lhs"\n', 'use method = "sobol"'),
        ('name = "t"\nbase = "nosuch"\ncontrollers = ["smc"]\nn = 4\n', "base = 'nosuch': no scenario file"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\n[set]\nnosuch = 1\n', "unknown key(s) nosuch"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\n[set]\nduration_s = -1.0\n', "duration_s = -1.0"),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\n[set]\nseed = 3\n', 'set."seed": the batch owns'),
        (
            'name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\n[set]\n"lead.time_headway_s" = 1.0\n',
            'set."lead.time_headway_s": a derived field',
        ),
        ('name = "t"\nbase = "paper"\ncontrollers = ["smc"]\nn = 4\nfields = 3\n', "fields = 3: expected a table"),
        ('name = "t"\nbase = "paper"\nn = = 4\n', "not valid TOML"),
    ],
)
def test_top_level_errors(tmp_path, text, message):
    f = tmp_path / "b.toml"
    f.write_text(text)
    with pytest.raises(BatchConfigError) as exc:
        load_batch_config(f)
    assert str(exc.value).startswith("b.toml: ") and message in str(exc.value)
    assert isinstance(exc.value, ScenarioError)


def test_a_missing_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(BatchConfigError, match="^nope.toml: cannot read"):
        load_batch_config(tmp_path / "nope.toml")


def test_distribution_errors_from_python():
    with pytest.raises(BatchConfigError, match="std = -1: expected > 0"):
        Distribution("normal", mean=0.0, std=-1.0)
    with pytest.raises(BatchConfigError, match="std = 1.0 is not a parameter of dist = 'uniform'"):
        Distribution("uniform", low=0.0, high=1.0, std=1.0)
    with pytest.raises(BatchConfigError, match="dist = 'gamma'"):
        Distribution("gamma")


def test_controllers_constant():
    assert CONTROLLERS == ("smc", "lqr", "ttc", "none")  # the paper's two and the baselines


# -- overrides of n and seed, round trips ----------------------------------------------------------
def test_n_and_seed_overrides(tmp_path):
    f = write(tmp_path, THREE, n=40, seed=3)
    cfg = load_batch_config(f, n=7, seed=9)
    assert (cfg.n, cfg.seed) == (7, 9)
    assert len(cfg.samples()) == 7
    g = write(tmp_path, THREE, n=7, seed=9, name="c.toml")
    assert load_batch_config(g).samples() == cfg.samples()
    with pytest.raises(BatchConfigError, match=r"^b.toml: n = 0 \(--n\): expected"):
        load_batch_config(f, n=0)
    with pytest.raises(BatchConfigError, match=r"^b.toml: seed = -2 \(--seed\): expected"):
        load_batch_config(f, seed=-2)
    with pytest.raises(ValueError, match="sample id 7"):
        cfg.sample(7)


@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_to_dict_round_trip_through_toml(tmp_path, method, monkeypatch):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text(
        'name = "mine"\nduration_s = 4.0\n[lead]\ngap_m = 20.0\n'
        "segments = [{ change_to_kmh = 0.0, accel_mps2 = 6.0 }]\n"
    )
    head = '[set]\n"lead.segments.0.ramp_s" = 0.5\n"road_friction" = 0.7\n"sensor.target_rule" = "any"\n'
    f = write(
        tmp_path,
        THREE + '"lead.segments.0.accel_mps2" = { dist = "choice", values = [2.0, 6.0] }\n',
        base="sub/base.toml",
        method=method,
        head=head,
    )
    cfg = load_batch_config(f)
    assert cfg.base == str((tmp_path / "sub" / "base.toml").resolve())
    d = cfg.to_dict()
    assert batch_config_from_dict(d) == cfg
    out = tmp_path / "elsewhere"
    out.mkdir()
    (out / "copy.toml").write_text(tomli_w.dumps(d))
    monkeypatch.chdir(out)
    again = load_batch_config(out / "copy.toml")
    assert again == cfg and again.samples() == cfg.samples()
    assert cfg.sample(0).scenario.name == "mine-0" and cfg.sample(0).scenario.lead.segments[0].ramp_s == 0.5
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert pickle.loads(pickle.dumps(cfg)).samples([3, 4]) == cfg.samples([3, 4])
    assert isinstance(cfg, BatchConfig)


def test_batch_config_from_dict_names_its_source():
    with pytest.raises(BatchConfigError, match=r"^<dict>: n is required"):
        batch_config_from_dict({"name": "t", "base": "paper", "controllers": ["smc"]})


# -- apply_overrides with list indices --------------------------------------------------------------
def test_apply_overrides_indexes_lists():
    sc = apply_overrides(load_scenario("paper"), ["lead.segments.0.accel_mps2=6", "lead.start_delay_s=1.5"])
    assert sc.lead.segments[0].accel_mps2 == 6.0 and sc.lead.start_delay_s == 1.5
    assert load_scenario("paper", ["lead.segments.0={ hold_s = 2.0 }"]).lead.segments[0].hold_s == 2.0
    with pytest.raises(
        ScenarioError,
        match=r"^--set lead.segments.3.accel_mps2: index 3 is out of range: "
        r"lead.segments has 1 item\(s\), 0..0",
    ):
        apply_overrides(load_scenario("paper"), ["lead.segments.3.accel_mps2=6"])
    with pytest.raises(ScenarioError, match="lead.segments is a list; index it with a number 0..0, not 'first'"):
        apply_overrides(load_scenario("paper"), ["lead.segments.first.accel_mps2=6"])
    with pytest.raises(ScenarioError, match="out of range"):
        apply_overrides(load_scenario("paper"), ["lead.segments.0.accel_mps2=-1"])
    with pytest.raises(ScenarioError, match="ego_speed_kmh is not a section"):
        apply_overrides(load_scenario("paper"), ["ego_speed_kmh.x=1"])


# -- the examples ------------------------------------------------------------------------------------
@pytest.mark.parametrize("example, base", [("lead_braking_mc.toml", "paper"), ("traffic_mc.toml", "traffic")])
def test_examples_load_and_their_first_samples_build(example, base):
    cfg = load_batch_config(EXAMPLES / example, n=16)
    assert cfg.controllers == ("smc", "lqr") and cfg.base == base
    full = load_batch_config(EXAMPLES / example)
    assert full.samples(range(8)) == cfg.samples(range(8))  # sobol: the first samples do not depend on n


def test_lead_braking_example_samples_what_the_issue_asks():
    cfg = load_batch_config(EXAMPLES / "lead_braking_mc.toml", n=4)
    for key in (
        "ego_speed_kmh",
        "lead.time_headway_s",
        "lead.segments.0.accel_mps2",
        "lead.start_delay_s",
        "road_friction",
        "assumed_friction",
        "sensor.gap_noise_std_m",
        "sensor.latency_s",
        "actuator.brake_lag_s",
    ):
        assert cfg.fields[key].kind != "fixed", key
    sc = cfg.sample(1).scenario
    assert sc.traffic is None and sc.duration_s == 5.0 and sc.lead.speed_kmh == sc.ego_speed_kmh
    traffic = load_batch_config(EXAMPLES / "traffic_mc.toml", n=4)
    assert traffic.sample(0).scenario.duration_s == 30.0
    assert traffic.fields["traffic.car_following"].values == ("EIDM", "IDM", "Krauss")


@pytest.mark.parametrize("example", ["lead_braking_mc.toml", "traffic_mc.toml"])
def test_one_sample_of_each_example_runs(example):
    from cosim.run import run_scenario

    cfg = load_batch_config(EXAMPLES / example, n=1)
    sample = cfg.sample(0)
    res = run_scenario(replace(sample.scenario, controller=cfg.controllers[0]))
    assert res.outcome["sim_time_s"] > 0 and isinstance(res.outcome["end_reason"], str)
    assert len(res.trace) > 0


@pytest.mark.slow
def test_building_10000_samples_is_quick(tmp_path):
    f = write(
        tmp_path,
        THREE + '"sensor.latency_s" = { dist = "lognormal", mu = -3.5, sigma = 0.5, high = 0.2 }\n'
        '"lead.segments.0.accel_mps2" = { dist = "uniform", low = 2.0, high = 9.0 }\n',
        n=10_000,
    )
    t = time.perf_counter()
    load_batch_config(f)
    assert time.perf_counter() - t < 10.0


def test_large_batches_check_only_the_first_samples_and_a_bad_sample_is_named():
    from cosim.batch.config import CHECK_FIRST, check_samples

    big = batch_config_from_dict(
        {
            "name": "t",
            "base": "paper",
            "controllers": ["smc"],
            "n": 200_000,
            "fields": {"margin_m": {"dist": "uniform", "low": 0.5, "high": 2.0}},
        }
    )
    assert check_samples(big) == CHECK_FIRST
    # built directly, nothing is checked until a sample is made; then the sample is named
    raw = BatchConfig(
        "raw", "paper", ("smc",), 3, 0, "random", {"ego_speed_kmh": Distribution("uniform", low=300.0, high=400.0)}
    )
    with pytest.raises(BatchConfigError, match=r"^raw: sample 1 \(ego_speed_kmh = 3\d\d\.\d+\): ego_speed_kmh = "):
        raw.sample(1)
    with pytest.raises(BatchConfigError, match=r"^x.toml: sample 0 \(ego_speed_kmh = "):
        check_samples(raw, "x.toml")
