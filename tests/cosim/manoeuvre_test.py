"""Tests of the lead speed profiles in cosim.manoeuvre (pure Python, no SUMO)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

from cosim.manoeuvre import (
    ChangeSpeed,
    ConstantDecelerationToStop,
    Hold,
    PiecewiseProfile,
    RecordedSpeedTrace,
    SpeedProfile,
)

V50_MPS = 50.0 / 3.6


def _grid(t_end_s: float, n: int = 20_001) -> np.ndarray:
    return np.linspace(-0.5, t_end_s, n)


# ------------------------------------------------------------ piecewise profile


def test_empty_piecewise_profile_is_constant_speed() -> None:
    p = PiecewiseProfile(12.0)
    assert isinstance(p, SpeedProfile)
    for t in (-1.0, 0.0, 3.0, 1e6):
        assert p.speed(t) == 12.0
        assert p.accel(t) == 0.0
    assert p.distance(2.5) == pytest.approx(30.0, rel=1e-15)
    assert p.t_end_s == 0.0
    assert p.final_speed_mps == 12.0


@pytest.mark.parametrize(("v0", "a", "t0"), [(20.0, 4.0, 1.0), (100 / 3.6, 8.0, 0.0), (7.3, 0.9, 2.25)])
def test_single_change_to_standstill_matches_constant_deceleration(v0: float, a: float, t0: float) -> None:
    ref = ConstantDecelerationToStop(initial_speed_mps=v0, decel_mps2=a, t_start_s=t0)
    p = PiecewiseProfile(v0, [ChangeSpeed(0.0, a)], t_start_s=t0)
    for t in np.linspace(-0.5, ref.t_stop_s + 2.0, 997):
        assert p.speed(t) == pytest.approx(ref.speed(t), abs=1e-12)
        if abs(t - ref.t_stop_s) > 1e-9:
            assert p.accel(t) == ref.accel(t)
    assert p.t_end_s == pytest.approx(ref.t_stop_s, rel=1e-15)
    assert p.distance(ref.t_stop_s + 5.0) == pytest.approx(v0 * t0 + ref.stopping_distance_m, rel=1e-12)


def test_leading_delay_equals_a_leading_hold() -> None:
    a = PiecewiseProfile(15.0, [ChangeSpeed(5.0, 2.0)], t_start_s=1.5)
    b = PiecewiseProfile(15.0, [Hold(1.5), ChangeSpeed(5.0, 2.0)])
    for t in np.linspace(0.0, 8.0, 161):
        assert a.speed(t) == b.speed(t)
        assert a.accel(t) == b.accel(t)
        assert a.distance(t) == b.distance(t)


# Brake 20 -> 10 m/s at 5 m/s^2 (0..2 s), hold 2 s (2..4 s), accelerate to 15 m/s at 2.5 (4..6 s).
STOP_AND_GO = PiecewiseProfile(20.0, [ChangeSpeed(10.0, 5.0), Hold(2.0), ChangeSpeed(15.0, 2.5)])


@pytest.mark.parametrize(
    ("t", "v", "a", "x"),
    [
        (-1.0, 20.0, 0.0, -20.0),
        (0.0, 20.0, -5.0, 0.0),
        (1.0, 15.0, -5.0, 17.5),
        (2.0, 10.0, 0.0, 30.0),
        (3.0, 10.0, 0.0, 40.0),
        (4.0, 10.0, 2.5, 50.0),
        (5.0, 12.5, 2.5, 61.25),
        (6.0, 15.0, 0.0, 75.0),
        (10.0, 15.0, 0.0, 135.0),
    ],
)
def test_stop_and_go_analytic(t: float, v: float, a: float, x: float) -> None:
    assert STOP_AND_GO.speed(t) == pytest.approx(v, abs=1e-12)
    assert STOP_AND_GO.accel(t) == a
    assert STOP_AND_GO.distance(t) == pytest.approx(x, abs=1e-12)


def test_stop_and_go_timing() -> None:
    assert STOP_AND_GO.t_end_s == 6.0
    assert STOP_AND_GO.final_speed_mps == 15.0
    assert STOP_AND_GO.segments == (ChangeSpeed(10.0, 5.0), Hold(2.0), ChangeSpeed(15.0, 2.5))


# (initial speed, segments): profiles with awkward numbers, ramps, cut-short ramps, stops, acceleration.
PROFILES = {
    "ccrb-6": (V50_MPS, (Hold(1.0), ChangeSpeed(0.0, 6.0, ramp_s=1.0))),
    "ccrb-2": (V50_MPS, (Hold(1.0), ChangeSpeed(0.0, 2.0, ramp_s=1.0))),
    "awkward": (13.7, (ChangeSpeed(3.3, 0.7, ramp_s=0.3), Hold(0.1), ChangeSpeed(9.1, 1.3, ramp_s=0.45))),
    "cut-short-stop": (1.0, (ChangeSpeed(0.0, 6.0, ramp_s=1.0),)),
    "cut-short-up": (10.0, (ChangeSpeed(10.2, 3.0, ramp_s=0.5),)),
    "brake-go-brake": (
        27.7,
        (ChangeSpeed(0.0, 8.0), Hold(0.7), ChangeSpeed(5.5, 1.1, ramp_s=0.2), ChangeSpeed(0.0, 9.81, ramp_s=0.05)),
    ),
}


@pytest.fixture(params=sorted(PROFILES))
def profile(request: pytest.FixtureRequest) -> PiecewiseProfile:
    v0, segs = PROFILES[request.param]
    return PiecewiseProfile(v0, segs)


def test_profile_speed_is_never_negative(profile: PiecewiseProfile) -> None:
    v = np.array([profile.speed(t) for t in _grid(profile.t_end_s + 3.0)])
    assert v.min() >= 0.0


def test_profile_is_continuous(profile: PiecewiseProfile) -> None:
    t = _grid(profile.t_end_s + 1.0)
    v = np.array([profile.speed(x) for x in t])
    dt = t[1] - t[0]
    a_max = max(s.accel_mps2 for s in profile.segments if isinstance(s, ChangeSpeed))
    assert np.abs(np.diff(v)).max() <= a_max * dt * (1 + 1e-9)


def test_distance_is_the_integral_of_speed(profile: PiecewiseProfile) -> None:
    breaks = sorted(p.t0_s for p in profile._pieces)
    t_end = profile.t_end_s + 2.0
    for t in (0.37, profile.t_end_s / 2.0, profile.t_end_s, t_end):
        pts = [b for b in breaks if 0.0 < b < t]
        integral, _ = quad(profile.speed, 0.0, t, points=pts or None, epsabs=1e-12, epsrel=1e-12, limit=200)
        assert profile.distance(t) == pytest.approx(integral, rel=1e-10, abs=1e-10)


def test_accel_is_the_derivative_of_speed(profile: PiecewiseProfile) -> None:
    h = 1e-6
    breaks = [p.t0_s for p in profile._pieces]
    for t in np.linspace(0.01, profile.t_end_s + 0.5, 301):
        if min(abs(t - b) for b in breaks) < 10 * h:
            continue
        numeric = (profile.speed(t + h) - profile.speed(t - h)) / (2 * h)
        assert profile.accel(t) == pytest.approx(numeric, abs=1e-6)


def test_targets_are_hit_exactly_and_never_overshot(profile: PiecewiseProfile) -> None:
    v = profile.initial_speed_mps
    # Walk through the segments, checking each change over its own time span.
    starts = {p.t0_s for p in profile._pieces}
    t = 0.0
    for seg in profile.segments:
        if isinstance(seg, Hold):
            t += seg.duration_s
            continue
        target = seg.target_speed_mps
        # End of this change: the first piece start after t whose speed is the target.
        ends = sorted(s for s in starts if s > t and profile.speed(s) == target)
        assert ends, f"target {target} never reached exactly"
        t_end = ends[0]
        lo, hi = min(v, target), max(v, target)
        for x in np.linspace(t, t_end, 2001):
            assert lo <= profile.speed(x) <= hi
        assert profile.speed(t_end) == target  # exact, not approximate
        t, v = t_end, target
    assert profile.final_speed_mps == v
    assert profile.speed(profile.t_end_s + 100.0) == v


@pytest.mark.parametrize(("a", "ramp"), [(6.0, 1.0), (2.0, 1.0), (8.0, 0.25)])
def test_jerk_ramp_reaches_the_decel_at_ramp_s(a: float, ramp: float) -> None:
    t0, v0 = 1.0, V50_MPS
    p = PiecewiseProfile(v0, [Hold(t0), ChangeSpeed(0.0, a, ramp_s=ramp)])
    jerk = a / ramp
    assert p.accel(t0 - 1e-9) == 0.0
    assert p.accel(t0) == 0.0
    assert p.accel(t0 + ramp / 2) == pytest.approx(-a / 2, rel=1e-12)
    assert p.accel(t0 + ramp) == pytest.approx(-a, rel=1e-12)
    assert p.accel(t0 + ramp + 0.1) == pytest.approx(-a, rel=1e-12)
    for tau in np.linspace(0.0, ramp, 11):
        assert p.speed(t0 + tau) == pytest.approx(v0 - jerk * tau**2 / 2, rel=1e-12)
    # After the ramp: v0 - a ramp / 2 - a (tau - ramp); at rest at t0 + ramp/2 + v0/a.
    assert p.speed(t0 + ramp + 0.5) == pytest.approx(v0 - a * ramp / 2 - a * 0.5, rel=1e-12)
    assert p.t_end_s == pytest.approx(t0 + ramp / 2 + v0 / a, rel=1e-12)
    assert p.speed(p.t_end_s) == 0.0
    assert p.accel(p.t_end_s) == 0.0
    # Distance to standstill: v0 ramp - jerk ramp^3 / 6 + (v0 - a ramp / 2)^2 / (2 a).
    brake_m = v0 * ramp - jerk * ramp**3 / 6 + (v0 - a * ramp / 2) ** 2 / (2 * a)
    assert p.distance(p.t_end_s + 1.0) == pytest.approx(v0 * t0 + brake_m, rel=1e-12)


def test_jerk_ramp_cut_short_when_the_change_is_small() -> None:
    # 1 m/s to stop with a 6 m/s^2, 1 s ramp: the full ramp alone would take 3 m/s.
    p = PiecewiseProfile(1.0, [ChangeSpeed(0.0, 6.0, ramp_s=1.0)])
    t_stop = math.sqrt(2 * 1.0 / 6.0)  # jerk 6 m/s^3: 1 = 6 T^2 / 2
    assert p.t_end_s == pytest.approx(t_stop, rel=1e-12)
    assert p.accel(t_stop / 2) == pytest.approx(-3.0 * t_stop, rel=1e-12)
    assert min(p.accel(t) for t in np.linspace(0, 2, 2001)) > -6.0
    assert p.speed(t_stop) == 0.0
    assert p.speed(5.0) == 0.0


def test_accelerating_ramp_mirrors_braking() -> None:
    up = PiecewiseProfile(10.0, [ChangeSpeed(20.0, 2.0, ramp_s=0.5)])
    down = PiecewiseProfile(20.0, [ChangeSpeed(10.0, 2.0, ramp_s=0.5)])
    assert up.t_end_s == down.t_end_s
    for t in np.linspace(0.0, up.t_end_s + 1.0, 101):
        assert up.speed(t) - 10.0 == pytest.approx(20.0 - down.speed(t), abs=1e-12)
        assert up.accel(t) == -down.accel(t)
    assert up.speed(up.t_end_s) == 20.0


def test_zero_length_segments_are_harmless() -> None:
    p = PiecewiseProfile(10.0, [Hold(0.0), ChangeSpeed(10.0, 3.0), ChangeSpeed(4.0, 3.0), Hold(0.0)])
    assert p.t_end_s == 2.0
    assert p.speed(1.0) == 7.0
    assert p.speed(2.0) == 4.0


def test_piecewise_profile_is_frozen_and_hashable() -> None:
    p = PiecewiseProfile(10.0, [Hold(1.0), ChangeSpeed(0.0, 2.0)])
    assert isinstance(p.segments, tuple)
    assert p == PiecewiseProfile(10.0, (Hold(1.0), ChangeSpeed(0.0, 2.0)))
    assert hash(p) == hash(PiecewiseProfile(10.0, (Hold(1.0), ChangeSpeed(0.0, 2.0))))
    with pytest.raises(AttributeError):
        p.initial_speed_mps = 1.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        ChangeSpeed(1.0, 1.0).ramp_s = 2.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("make", "field", "value"),
    [
        (lambda: Hold(-1.0), "duration_s", "-1.0"),
        (lambda: Hold(float("nan")), "duration_s", "nan"),
        (lambda: ChangeSpeed(-1.0, 1.0), "target_speed_mps", "-1.0"),
        (lambda: ChangeSpeed(float("inf"), 1.0), "target_speed_mps", "inf"),
        (lambda: ChangeSpeed(1.0, 0.0), "accel_mps2", "0.0"),
        (lambda: ChangeSpeed(1.0, -2.0), "accel_mps2", "-2.0"),
        (lambda: ChangeSpeed(1.0, 1.0, ramp_s=-0.1), "ramp_s", "-0.1"),
        (lambda: PiecewiseProfile(-1.0), "initial_speed_mps", "-1.0"),
        (lambda: PiecewiseProfile(True), "initial_speed_mps", "True"),  # type: ignore[arg-type]
        (lambda: PiecewiseProfile(1.0, t_start_s=-2.0), "t_start_s", "-2.0"),
        (lambda: PiecewiseProfile(1.0, [Hold(1.0), 3.0]), "segments[1]", "3.0"),  # type: ignore[list-item]
        (lambda: PiecewiseProfile(1.0, "hold"), "segments", "'hold'"),  # type: ignore[arg-type]
    ],
)
def test_bad_segment_input_names_field_value_and_range(make, field: str, value: str) -> None:
    with pytest.raises(ValueError) as info:
        make()
    msg = str(info.value)
    assert msg.startswith(f"{field} must be ")
    assert msg.endswith(f"got {value}")


# ------------------------------------------------------------ recorded trace

TRACE = RecordedSpeedTrace([0.0, 1.0, 3.0, 3.5], [10.0, 10.0, 0.0, 2.0])


@pytest.mark.parametrize(
    ("t", "v", "a", "x"),
    [
        (-1.0, 10.0, 0.0, -10.0),
        (0.0, 10.0, 0.0, 0.0),
        (0.5, 10.0, 0.0, 5.0),
        (1.0, 10.0, -5.0, 10.0),
        (2.0, 5.0, -5.0, 17.5),
        (3.0, 0.0, 4.0, 20.0),
        (3.25, 1.0, 4.0, 20.125),
        (3.5, 2.0, 0.0, 20.5),
        (10.0, 2.0, 0.0, 33.5),
    ],
)
def test_trace_interpolates_and_holds(t: float, v: float, a: float, x: float) -> None:
    assert isinstance(TRACE, SpeedProfile)
    assert TRACE.speed(t) == pytest.approx(v, abs=1e-12)
    assert TRACE.accel(t) == a
    assert TRACE.distance(t) == pytest.approx(x, abs=1e-12)


def test_trace_matches_numpy_interp_and_its_integral() -> None:
    rng = np.random.default_rng(3)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.3, 60))])
    v = rng.uniform(0.0, 30.0, t.size)
    v[10:15] = 0.0
    tr = RecordedSpeedTrace(t, v)  # numpy arrays accepted
    assert tr.times_s == tuple(t.tolist())
    q = np.linspace(-0.2, t[-1] + 1.0, 5001)
    got = np.array([tr.speed(x) for x in q])
    np.testing.assert_allclose(got, np.interp(q, t, v), rtol=0, atol=1e-12)
    assert got.min() >= 0.0
    for x in (t[7], 0.5 * (t[20] + t[21]), t[-1], t[-1] + 1.0):
        integral, _ = quad(tr.speed, 0.0, x, points=[s for s in t if 0 < s < x], limit=200, epsabs=1e-11)
        assert tr.distance(x) == pytest.approx(integral, rel=1e-9, abs=1e-9)


def test_single_sample_trace_is_constant() -> None:
    tr = RecordedSpeedTrace([0.0], [4.0])
    assert tr.speed(0.0) == tr.speed(9.0) == 4.0
    assert tr.accel(3.0) == 0.0
    assert tr.distance(2.0) == 8.0


@pytest.mark.parametrize(
    ("times", "speeds", "match"),
    [
        ([0.5, 1.0], [1.0, 1.0], r"^times_s\[0\] must be 0 .*got 0\.5$"),
        ([0.0, 1.0, 1.0], [1.0, 1.0, 1.0], r"^times_s\[2\] must be > the previous time 1\.0 .*got 1\.0$"),
        ([0.0, 2.0, 1.0], [1.0, 1.0, 1.0], r"^times_s\[2\] must be > .*got 1\.0$"),
        ([0.0, float("nan")], [1.0, 1.0], r"^times_s\[1\] must be a finite number .*got nan$"),
        ([0.0, 1.0], [1.0, -0.1], r"^speeds_mps\[1\] must be a finite number >= 0 .*got -0\.1$"),
        ([0.0, 1.0], [float("inf"), 1.0], r"^speeds_mps\[0\] must be .*got inf$"),
        ([0.0, 1.0], [1.0, "2"], r"^speeds_mps\[1\] must be .*got '2'$"),
        ([0.0, 1.0], [1.0], r"same length, got 2 and 1"),
        ([], [], r"at least one sample"),
        ("01", [1.0, 1.0], r"^times_s must be a sequence"),
    ],
)
def test_bad_trace_input_names_the_sample(times: object, speeds: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RecordedSpeedTrace(times, speeds)  # type: ignore[arg-type]


def test_trace_is_frozen_and_stores_tuples() -> None:
    tr = RecordedSpeedTrace(np.array([0.0, 1.0]), [np.float32(2.0), 3])
    assert tr.times_s == (0.0, 1.0) and tr.speeds_mps == (2.0, 3.0)
    assert all(type(x) is float for x in tr.times_s + tr.speeds_mps)
    with pytest.raises(AttributeError):
        tr.times_s = (0.0,)  # type: ignore[misc]


# ------------------------------------------------------------------ CSV


def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.001, 0.2, 200))])
    tr = RecordedSpeedTrace(t, rng.uniform(0.0, 40.0, t.size))
    path = tr.to_csv(tmp_path / "trace.csv")
    back = RecordedSpeedTrace.from_csv(path)
    assert back == tr
    assert path.read_text().splitlines()[0] == "time_s,speed_mps"


def test_csv_custom_columns_extra_columns_spaces_blank_lines_bom(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text(
        "\ufeffframe, t ,gap_m, v \n1, 0 ,3.0, 12.5\n\n   \n2, 0.5,2.0,11.0 \n3,1.0,1.0,0\n", encoding="utf-8"
    )
    tr = RecordedSpeedTrace.from_csv(str(path), time_column="t", speed_column="v")
    assert tr.times_s == (0.0, 0.5, 1.0)
    assert tr.speeds_mps == (12.5, 11.0, 0.0)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "pieces"),
    [
        # non-increasing time: the 3rd data row (file line 4)
        ("time_s,speed_mps\n0,1\n1,1\n1,2\n", ["row 3 (line 4)", "column 'time_s'", "strictly increasing", "got 1.0"]),
        ("time_s,speed_mps\n0,1\n2,1\n1.5,2\n", ["row 3 (line 4)", "column 'time_s'", "got 1.5"]),
        ("time_s,speed_mps\n0.1,1\n", ["row 1 (line 2)", "column 'time_s'", "must be 0"]),
        # negative speed, after a blank line (the row number counts data rows, the line number counts lines)
        ("time_s,speed_mps\n0,1\n\n1,-2\n", ["row 2 (line 4)", "column 'speed_mps'", ">= 0", "got -2.0"]),
        ("time_s,speed_mps\n0,nan\n", ["row 1 (line 2)", "column 'speed_mps'", "finite", "got nan"]),
        # non-numeric cells
        ("time_s,speed_mps\n0,1\n1,fast\n", ["row 2 (line 3)", "column 'speed_mps'", "'fast' is not a number"]),
        ("time_s,speed_mps\n0,1\n,1\n", ["row 2 (line 3)", "column 'time_s'", "'' is not a number"]),
        ("time_s,speed_mps\n0,1\n1\n", ["row 2 (line 3)", "column 'speed_mps'", "missing cell"]),
        # missing column, empty file, header only
        ("time,speed_mps\n0,1\n", ["missing column 'time_s'", "['time', 'speed_mps']"]),
        ("time_s,v\n0,1\n", ["missing column 'speed_mps'"]),
        ("", ["empty file"]),
        ("time_s,speed_mps\n", ["no data rows"]),
    ],
)
def test_bad_csv_names_file_row_and_column(tmp_path: Path, text: str, pieces: list[str]) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        RecordedSpeedTrace.from_csv(path)
    msg = str(info.value)
    assert msg.startswith(str(path))
    for piece in pieces:
        assert piece in msg


def test_missing_csv_file_raises_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        RecordedSpeedTrace.from_csv(tmp_path / "nope.csv")


def test_no_overshoot_from_rounding_just_before_the_target() -> None:
    # Random changes, probed just before each piece end where rounding of the polynomial could overshoot.
    rng = np.random.default_rng(5)
    for _ in range(2000):
        v0, target = rng.uniform(0.0, 40.0, 2)
        a, ramp = rng.uniform(0.1, 10.0), rng.choice([0.0, rng.uniform(0.0, 2.0)])
        p = PiecewiseProfile(v0, [ChangeSpeed(target, a, ramp_s=ramp)])
        lo, hi = min(v0, target), max(v0, target)
        for end in [p.t_end_s] + [b for b in p._starts[1:]]:
            for t in (math.nextafter(end, -math.inf), end * (1 - 1e-15), end * (1 - 1e-9)):
                assert lo <= p.speed(t) <= hi
        assert p.speed(p.t_end_s) == target
