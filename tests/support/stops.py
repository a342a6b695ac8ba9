"""Shared test helper: a full-braking stop of the ego under permanent full AEB demand."""

from __future__ import annotations

from aeb.ego import Ego
from aeb.params import EgoConfig
from aeb.recorder import Recorder

OUTER_S = 0.01  # outer (sensor/SUMO) step [s]


def full_braking_stop(config: EgoConfig, v0: float, max_time_s: float = 40.0):
    """Stop from ``v0`` [m/s] behind a target that stays 0.5 m ahead (the AEB brakes all the way:
    emergency above 4 m/s, stopping brake below). Returns (distance [m], time [s], log columns, ego).

    A receding target 0.5 m ahead keeps gap <= threshold down to standstill (the threshold
    never falls below the 1 m margin), so the demand never lapses.
    """
    ego = Ego(config, v0)
    rec = Recorder()
    for _ in range(int(round(max_time_s / OUTER_S))):
        s = ego.state
        ego.advance(OUTER_S, s.position_m + 0.5, s.speed_mps, True, recorder=rec)
        if ego.state.speed_mps[0] == 0.0:
            break
    assert ego.state.speed_mps[0] == 0.0, "the ego did not come to rest"
    assert ego.unconverged_steps[0] == 0
    return float(ego.state.position_m[0]), ego.time_s, rec.columns(), ego
