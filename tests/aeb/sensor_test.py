"""Tests of aeb.sensor (noise, latency, dropouts of the leader sensor) and of its wiring into the ego."""

from __future__ import annotations

import re

import numpy as np
import pytest

from aeb.ego import Ego
from aeb.params import EgoConfig
from aeb.recorder import Recorder
from aeb.sensor import LeadSensor, SensorParams
from aeb.switching import EMERGENCY

H = 1e-3
OUTER = 0.01


def test_default_is_the_identity_and_draws_nothing() -> None:
    rng = np.random.default_rng(1)
    before = rng.bit_generator.state
    sensor = LeadSensor(SensorParams(), 3, H, rng)
    gen = np.random.default_rng(7)
    for _ in range(100):
        gap = gen.uniform(-1.0, 100.0, 3)
        speed = gen.uniform(0.0, 40.0, 3)
        det = gen.random(3) < 0.7
        g, v, d = sensor.measure(gap, speed, det)
        assert g is gap and v is speed and d is det  # passed through untouched
    assert rng.bit_generator.state == before
    # no generator needed when nothing is random
    g, v, d = LeadSensor(SensorParams(), 1, H).measure(np.array([5.0]), np.array([3.0]), np.array([True]))
    assert (g[0], v[0], d[0]) == (5.0, 3.0, True)


def test_noise_has_the_asked_standard_deviation() -> None:
    n, steps = 4000, 50
    p = SensorParams(gap_noise_std_m=0.3, speed_noise_std_mps=0.1)
    sensor = LeadSensor(p, n, H, np.random.default_rng(2024))
    gap_err, speed_err = [], []
    for k in range(steps):
        gap = np.full(n, 20.0 + k)
        speed = np.full(n, 10.0)
        g, v, d = sensor.measure(gap, speed, np.ones(n, bool))
        assert np.all(d)
        gap_err.append(g - gap)
        speed_err.append(v - speed)
    ge, se = np.concatenate(gap_err), np.concatenate(speed_err)
    N = ge.size  # 200 000 samples: the std is known to 0.16 % (1 sigma), the mean to 0.22 % of sigma
    assert ge.std() == pytest.approx(0.3, rel=0.01)
    assert se.std() == pytest.approx(0.1, rel=0.01)
    assert abs(ge.mean()) < 4 * 0.3 / np.sqrt(N)
    assert abs(se.mean()) < 4 * 0.1 / np.sqrt(N)
    # gap and speed noise are independent of each other
    assert abs(np.corrcoef(ge, se)[0, 1]) < 4 / np.sqrt(N)
    # white: no correlation between successive steps of one vehicle
    e = np.stack(gap_err)  # (steps, n)
    assert abs(np.corrcoef(e[:-1].ravel(), e[1:].ravel())[0, 1]) < 4 / np.sqrt(N)


def test_noise_only_where_a_leader_is_detected() -> None:
    sensor = LeadSensor(SensorParams(gap_noise_std_m=1.0, speed_noise_std_mps=1.0), 2, H, np.random.default_rng(0))
    g, v, d = sensor.measure(np.array([10.0, np.inf]), np.array([5.0, 7.0]), np.array([True, False]))
    assert g[0] != 10.0 and v[0] != 5.0
    assert g[1] == np.inf and v[1] == 7.0 and not d[1]


@pytest.mark.parametrize("latency_s, steps", [(0.05, 50), (0.0104, 10), (0.0006, 1), (0.0004, 0)])
def test_latency_delays_by_the_rounded_number_of_steps(latency_s: float, steps: int) -> None:
    sensor = LeadSensor(SensorParams(latency_s=latency_s), 2, H)
    assert sensor.latency_steps == steps
    for k in range(200):
        gap = np.array([100.0 + k, 50.0 - 0.1 * k])
        speed = np.array([float(k), 2.0 * k])
        det = np.array([True, k % 3 != 0])
        g, v, d = sensor.measure(gap, speed, det)
        j = max(k - steps, 0)  # before the buffer fills, the oldest sample
        np.testing.assert_array_equal(g, [100.0 + j, 50.0 - 0.1 * j])
        np.testing.assert_array_equal(v, [float(j), 2.0 * j])
        np.testing.assert_array_equal(d, [True, j % 3 != 0])


def test_latency_with_another_step_size() -> None:
    sensor = LeadSensor(SensorParams(latency_s=0.1), 1, 1e-2)
    assert sensor.latency_steps == 10


@pytest.mark.parametrize("p", [0.05, 0.3, 0.8])
def test_dropout_rate_matches_p_and_lost_samples_hold_the_last_delivered(p: float) -> None:
    n, steps = 2000, 100
    sensor = LeadSensor(SensorParams(dropout_probability=p), n, H, np.random.default_rng(11))
    lost = np.zeros((steps, n), bool)
    held = np.full(n, np.inf)
    for k in range(steps):
        gap = np.full(n, float(k))  # a fresh value every step: a repeat means a lost sample
        g, _, d = sensor.measure(gap, np.full(n, 1.0), np.ones(n, bool))
        lost[k] = g != k
        # a lost sample repeats the last delivered one (inf and not detected if there never was one)
        np.testing.assert_array_equal(g[lost[k]], held[lost[k]])
        np.testing.assert_array_equal(d, np.isfinite(g))
        held = g
    rate = lost.mean()
    sigma = np.sqrt(p * (1 - p) / lost.size)
    assert abs(rate - p) < 4 * sigma
    # the first sample: lost ones report no leader at all
    first = LeadSensor(SensorParams(dropout_probability=p), n, H, np.random.default_rng(11))
    g, v, d = first.measure(np.full(n, 5.0), np.full(n, 1.0), np.ones(n, bool))
    gone = g != 5.0
    assert abs(gone.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert np.all(np.isinf(g[gone])) and np.all(np.isnan(v[gone])) and not np.any(d[gone])


def test_all_effects_together_are_reproducible_with_the_same_seed() -> None:
    p = SensorParams(gap_noise_std_m=0.5, speed_noise_std_mps=0.2, latency_s=0.02, dropout_probability=0.1)

    def run(seed: int):
        s = LeadSensor(p, 5, H, np.random.default_rng(seed))
        out = [s.measure(np.arange(5.0) + k, np.full(5, 3.0), np.ones(5, bool)) for k in range(300)]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])

    a, b, c = run(42), run(42), run(43)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_random_sensor_needs_a_generator() -> None:
    for p in (
        SensorParams(gap_noise_std_m=0.1),
        SensorParams(speed_noise_std_mps=0.1),
        SensorParams(dropout_probability=0.1),
    ):
        with pytest.raises(ValueError, match="numpy.random.Generator"):
            LeadSensor(p, 1, H)
        with pytest.raises(ValueError, match=r"rng=.*numpy.random.Generator"):
            Ego(EgoConfig(sensor=p), 20.0)
    # latency alone is deterministic
    Ego(EgoConfig(sensor=SensorParams(latency_s=0.1)), 20.0)


BAD = [
    ("gap_noise_std_m", -0.1, "0.0 <= SensorParams.gap_noise_std_m"),
    ("speed_noise_std_mps", -1.0, "0.0 <= SensorParams.speed_noise_std_mps"),
    ("latency_s", -0.01, "0.0 <= SensorParams.latency_s <= 1.0"),
    ("latency_s", 1.5, "0.0 <= SensorParams.latency_s <= 1.0"),
    ("dropout_probability", 1.0, "0.0 <= SensorParams.dropout_probability < 1.0"),
    ("dropout_probability", -0.1, "0.0 <= SensorParams.dropout_probability < 1.0"),
]


@pytest.mark.parametrize("name, value, allowed", BAD, ids=[f"{n}={v}" for n, v, _ in BAD])
def test_bad_sensor_params_are_refused_by_name(name: str, value: float, allowed: str) -> None:
    with pytest.raises(ValueError, match=re.escape(f"SensorParams.{name} = {value!r} is out of range")) as exc:
        SensorParams(**{name: value})
    assert f"allowed {allowed}" in str(exc.value)
    with pytest.raises(ValueError, match=re.escape(f"SensorParams.{name} must be finite")):
        SensorParams(**{name: float("nan")})


def test_ego_config_refuses_a_sensor_of_the_wrong_type() -> None:
    with pytest.raises(ValueError, match="EgoConfig.sensor must be SensorParams"):
        EgoConfig(sensor=0.1)


# --------------------------------------------------------------------------------------
# in the closed loop


def approach_stopped_leader(sensor: SensorParams, rng=None, v0: float = 20.0, gap0: float = 40.0):
    """Ego at ``v0`` cruising towards a leader standing ``gap0`` ahead; run until at rest."""
    ego = Ego(EgoConfig(sensor=sensor), v0, rng=rng)
    rec = Recorder()
    for _ in range(1000):
        ego.advance(OUTER, gap0, 0.0, True, recorder=rec)
        if ego.state.speed_mps[0] == 0.0:
            break
    assert ego.state.speed_mps[0] == 0.0
    return rec.columns()


def test_ideal_sensor_logs_the_true_gap_as_measured() -> None:
    cols = approach_stopped_leader(SensorParams())
    np.testing.assert_array_equal(cols["measured_gap_m"], cols["gap_m"])
    np.testing.assert_array_equal(cols["measured_lead_speed_mps"], cols["lead_speed_mps"])
    np.testing.assert_array_equal(cols["aeb_target"], cols["leader_detected"])


@pytest.fixture(scope="module")
def ideal_approach():
    return approach_stopped_leader(SensorParams())


@pytest.mark.parametrize("latency_s", [0.03, 0.1])
def test_latency_delays_the_braking_onset_and_eats_v_times_latency_of_the_gap(latency_s: float, ideal_approach) -> None:
    """Approaching a standing leader at 20 m/s: the braking starts exactly L steps later, and the
    car stops v0 * latency closer to the leader (0.6 m and 2 m). The paper's 1 m margin does not
    cover it at 0.1 s: the ego (0.86 m short of the leader with an ideal sensor) runs into it."""
    base = ideal_approach
    late = approach_stopped_leader(SensorParams(latency_s=latency_s))
    L = round(latency_s / H)
    k0 = int(np.argmax(base["mode"][:, 0] == EMERGENCY))
    k1 = int(np.argmax(late["mode"][:, 0] == EMERGENCY))
    assert k0 > L  # the leader is first out of reach: cruise
    assert k1 == k0 + L
    # the log keeps the true gap; the controller saw the one L steps old
    np.testing.assert_array_equal(late["gap_m"][: k0 + 1], base["gap_m"][: k0 + 1])
    np.testing.assert_array_equal(late["measured_gap_m"][L:], late["gap_m"][:-L])
    final_base, final_late = base["gap_m"][-1, 0], late["gap_m"][-1, 0]
    assert final_base == pytest.approx(0.862, abs=0.01)
    assert final_base - final_late == pytest.approx(20.0 * latency_s, rel=0.02)
    assert (final_late > 0) == (20.0 * latency_s < final_base)


@pytest.mark.parametrize("std_m", [0.1, 0.5])
def test_gap_noise_eats_a_few_sigma_of_the_margin(std_m: float, ideal_approach) -> None:
    """Measured over seeds 0-5: from sigma = 0.05 m up the final gap shrinks by 2.1-2.8 sigma
    (0.1 m -> 0.21-0.26 m; 0.5 m -> 1.15-1.26 m, i.e. contact); below 0.02 m it hardly moves.
    After the onset the gap slides along the threshold, which is the full-braking curve itself;
    every sample that the noise lifts above it releases the brake, and that deceleration is
    never made up. The supervisor has no filter and no hysteresis."""
    cols = approach_stopped_leader(SensorParams(gap_noise_std_m=std_m), np.random.default_rng(3))
    err = cols["measured_gap_m"] - cols["gap_m"]
    assert np.std(err) == pytest.approx(std_m, rel=0.05)
    loss = ideal_approach["gap_m"][-1, 0] - cols["gap_m"][-1, 0]
    assert 1.5 * std_m < loss < 3.5 * std_m


def test_noisy_sensor_in_the_loop_is_reproducible() -> None:
    p = SensorParams(gap_noise_std_m=0.1, speed_noise_std_mps=0.2, dropout_probability=0.2)
    a = approach_stopped_leader(p, np.random.default_rng(5))
    b = approach_stopped_leader(p, np.random.default_rng(5))
    c = approach_stopped_leader(p, np.random.default_rng(6))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["measured_gap_m"], c["measured_gap_m"])
