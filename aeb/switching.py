"""Switching algorithm, Algorithm 3, extended below Algorithm 1's speed limit.

Algorithm 3: if |a_desired| > 0 the wheel-slip controllers are active and the PID
speed regulator is off; otherwise the PID regulator drives and the slip controllers
are off. The paper stops its supervisor at 4 m/s and says nothing of what follows;
we add one mode so the ego comes to rest behind a stopped lead (the user's
expectation, and the paper's own Figures 4 and 9 that end at the 1 m margin):

* ``EMERGENCY``: braking demand and V > 4 m/s: slip control (SMC or LQR).
* ``STOPPING``: braking demand and V <= 4 m/s: the stopping brake, an open-loop torque
  F_iz * mu_stop * R per axle for a deceleration of ``stop_decel_fraction * mu g``.
  At these speeds the open-loop slip pole is above 1e4 1/s, so the torque sets the
  friction directly; slip feedback would only add sample-rate chatter.
* ``CRUISE``: no demand: the PID speed regulator.

The modes are small integers so a batch can hold them in one array.
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .numerics import vec

CRUISE = 0
EMERGENCY = 1
STOPPING = 2
MODE_NAMES = {CRUISE: "cruise", EMERGENCY: "emergency", STOPPING: "stopping"}


@njit(cache=True)
def mode_of(brake, slip_control_ok):
    """Mode of one vehicle from the supervisor's decision (Algorithm 3 plus STOPPING)."""
    if brake:
        return EMERGENCY if slip_control_ok else STOPPING
    return CRUISE


@njit(cache=True)
def _select_batch(brake, ok):
    out = np.empty(brake.shape[0], dtype=np.int8)
    for i in range(brake.shape[0]):
        out[i] = mode_of(brake[i], ok[i])
    return out


def select_mode(brake: np.ndarray, slip_control_ok: np.ndarray) -> np.ndarray:
    """Mode per vehicle from the supervisor's decision (Algorithm 3 plus STOPPING), int8."""
    b = np.asarray(brake, dtype=bool)
    shape = np.broadcast_shapes(b.shape, np.shape(slip_control_ok))
    n = int(np.prod(shape))
    out = _select_batch(
        vec(np.broadcast_to(b, shape).ravel(), n, bool),
        vec(np.broadcast_to(np.asarray(slip_control_ok, dtype=bool), shape).ravel(), n, bool),
    )
    return out.reshape(shape)
