"""The range of ego steps in which the ego is shown accurate.

Criterion: a full-braking stop from 100 km/h lies within 1 % of the 0.1 ms answer, with SMC
and with LQR. The stop is the one of ``tests/stops.py`` (target 0.5 m ahead, receding with the
ego, so the AEB demand never lapses); the outer step is 10 ms if the ego step divides it, and
otherwise the smallest whole multiple of the ego step that is a whole number of milliseconds
(the outer step does not change the result: the ego propagates the gap between outer steps).
``benchmarks/step_accuracy.py`` prints the whole table. Measured (distance error vs 0.1 ms):

============  =========  =========
step          SMC        LQR
============  =========  =========
0.01 ms       -0.006 %   +0.001 %
2 ms          +0.136 %   -0.025 %
2.15 ms       +0.147 %   +0.496 %  (LQR stop time +3.5 %: its sampled slip loop goes unstable)
2.5 ms        +0.172 %   +0.760 %  (LQR stop time +4.4 %, slip error 8.6 %; paper final gap 0.76 m)
2.8 ms        +0.195 %   +1.018 %
3 ms          +0.209 %   +0.807 %  (not monotone between 2.1 and 4 ms)
4 ms          +0.284 %   +2.137 %  (the paper scenario collides with LQR)
5 ms          +0.356 %   +4.143 %
10 ms         +2.119 %   +22.15 %  (SMC: 15 Newton solves unconverged, decel above D g)
============  =========  =========

So the largest allowed step is 2 ms, below the LQR's stability edge (2.1-2.15 ms); the steps
just above it (2.1-2.5 ms, 3 ms) still meet the 1 % distance criterion, so "the next larger
step is outside 1 %" is not true of the refined table. It is true, robustly (4.1 %, four times
the tolerance), of the next step of the issue's list, 5 ms, with LQR: that is what
:func:`test_next_larger_step_is_outside_1_percent` checks.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from aeb.ego import LOG_COLUMNS, Ego
from aeb.params import EGO_STEP_MAX_S, EGO_STEP_MIN_S, EgoConfig

G = 9.81
D = 0.9
V0 = 100 / 3.6
BOUND_M = V0**2 / (2 * D * G)  # 43.70 m
REFERENCE_S = 1e-4
TOLERANCE = 0.01
#: the issue's steps [ms]; the "next larger step" is taken from this list
ISSUE_STEPS_MS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100)
CONTROLLERS = ("smc", "lqr")
_SPEED = LOG_COLUMNS.index("ego_speed_mps")


def outer_step_s(step_s: float) -> float:
    """10 ms if the ego step divides it, else the smallest whole multiple of it that is whole ms."""
    h = Fraction(step_s).limit_denominator(10**9) * 1000  # in ms
    if (Fraction(10) / h).denominator == 1:
        return 0.01
    k = 1
    while (k * h).denominator != 1:
        k += 1
    return float(k * h) / 1000


def config(controller: str, step_s: float) -> EgoConfig:
    """EgoConfig at ``step_s``, also for a step that EgoConfig's own validation might reject
    (outside the range, to show what happens there): then built at the default step and set."""
    try:
        return EgoConfig(controller=controller, step_s=step_s)
    except ValueError:
        cfg = EgoConfig(controller=controller)
        object.__setattr__(cfg, "step_s", step_s)
        return cfg


class _Speeds:
    """A stand-in Recorder that keeps only the ego speed at the start of each substep."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []

    def record_packed(self, names, block, dtypes=None) -> None:
        self.blocks.append(block[_SPEED, :, 0].copy())


def stop(controller: str, step_s: float, max_time_s: float = 20.0) -> dict:
    """Full-braking stop from 100 km/h (the physics of tests/stops.py, outer step of :func:`outer_step_s`)."""
    cfg = config(controller, step_s)
    ego = Ego(cfg, V0)
    outer = outer_step_s(step_s)
    speeds = _Speeds()
    for _ in range(int(math.ceil(max_time_s / outer))):
        s = ego.state
        ego.advance(outer, s.position_m + 0.5, s.speed_mps, True, recorder=speeds)
        if ego.state.speed_mps[0] == 0.0:
            break
    v = np.concatenate(speeds.blocks + [ego.state.speed_mps.copy()])
    # peak deceleration; a substep that ends at rest is credited with the rest snap (below
    # rest_speed_mps the state is set to rest), so this is a lower bound on the dynamics' own
    snap = np.where(v[1:] == 0.0, np.minimum(cfg.model.rest_speed_mps, v[:-1]), 0.0)
    peak = float(np.max((v[:-1] - v[1:] - snap) / step_s))
    idx = np.flatnonzero(v == 0.0)
    return {
        "distance_m": float(ego.state.position_m[0]),
        "at_rest": bool(ego.state.speed_mps[0] == 0.0),
        "t_rest_s": float(idx[0] * step_s) if idx.size else math.nan,
        "unconverged": int(ego.unconverged_steps[0]),
        "peak_decel_mps2": peak,
    }


_cache: dict = {}


def cached_stop(controller: str, step_s: float) -> dict:
    key = (controller, step_s)
    if key not in _cache:
        _cache[key] = stop(controller, step_s)
    return _cache[key]


def rel_error(controller: str, step_s: float) -> float:
    ref = cached_stop(controller, REFERENCE_S)["distance_m"]
    return (cached_stop(controller, step_s)["distance_m"] - ref) / ref


def next_larger_step_s() -> float:
    larger = [ms * 1e-3 for ms in ISSUE_STEPS_MS if ms * 1e-3 > EGO_STEP_MAX_S * (1 + 1e-9)]
    if not larger:
        pytest.skip("no step of the issue's list above EGO_STEP_MAX_S")
    return min(larger)


def test_bounds_are_ordered_and_contain_the_reference_and_default() -> None:
    assert 0.0 < EGO_STEP_MIN_S <= REFERENCE_S <= 1e-3 <= EGO_STEP_MAX_S
    # the default SUMO step (10 ms) must be a whole multiple of the largest step
    assert outer_step_s(EGO_STEP_MAX_S) == 0.01


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_reference_stop_is_physical(controller: str) -> None:
    r = cached_stop(controller, REFERENCE_S)
    assert r["at_rest"] and r["unconverged"] == 0
    assert BOUND_M <= r["distance_m"] <= 1.01 * BOUND_M  # 43.80 m SMC, 43.77 m LQR
    assert r["t_rest_s"] == pytest.approx(3.18, abs=0.01)


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("bound", ["min", "max"])
def test_stop_at_the_bounds_is_within_1_percent_and_physical(controller: str, bound: str) -> None:
    step = EGO_STEP_MIN_S if bound == "min" else EGO_STEP_MAX_S
    r = cached_stop(controller, step)
    assert r["at_rest"], f"{controller} at {step * 1e3:g} ms: the ego did not come to rest"
    assert r["unconverged"] == 0
    assert abs(rel_error(controller, step)) <= TOLERANCE  # measured: <= 0.14 % at 2 ms, <= 0.01 % at 0.01 ms
    assert r["distance_m"] >= BOUND_M  # never shorter than v0^2 / (2 D g)
    assert r["peak_decel_mps2"] <= D * G * (1 + 1e-9)  # never harder than D g
    ref = cached_stop(controller, REFERENCE_S)
    assert r["t_rest_s"] == pytest.approx(ref["t_rest_s"], rel=TOLERANCE)


def test_next_larger_step_is_outside_1_percent() -> None:
    """The next step of the issue's list above the largest allowed one (5 ms above 2 ms) fails
    the criterion for at least one controller (LQR: +4.1 %; SMC: +0.36 %)."""
    step = next_larger_step_s()
    errors = {c: rel_error(c, step) for c in CONTROLLERS}
    assert max(abs(e) for e in errors.values()) > TOLERANCE, errors


def test_lqr_just_above_the_largest_step_loses_its_stop_time() -> None:
    """Why 2 ms and not 2.5 ms (the next step that divides 10 ms): at 2.5 ms the LQR still stops
    within 1 % in distance (+0.76 %), but its sampled slip loop chatters and the time at rest
    moves by +4.4 % (at 2 ms: +0.07 %)."""
    ref = cached_stop("lqr", REFERENCE_S)["t_rest_s"]
    assert cached_stop("lqr", 2.5e-3)["t_rest_s"] > (1 + TOLERANCE) * ref
    assert cached_stop("lqr", 2e-3)["t_rest_s"] == pytest.approx(ref, rel=0.002)
