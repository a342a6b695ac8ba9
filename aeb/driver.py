"""A human driver and no AEB: a baseline decision layer in place of the paper's RBSC (controller "none").

The driver notices a threat, reacts, then brakes hard until the car is at rest:

1. notice (stage 1): an AEB target is reported (the sensor's leader, a threat by the run's
   target rule) and either it brakes harder than ``notice_decel_mps2`` (its brake lights;
   the lead's acceleration as SUMO reports it, input row 2 of the ego kernel) or the
   bumper-to-bumper time to collision gap / (v - v_l) (no offset) is below ``notice_ttc_s``
   while closing;
2. ``reaction_time_s`` later (counted in ego steps: the brake comes at the first step at least
   reaction_time_s - dt/2 after the notice), the driver brakes (stage 2) at ``decel_mps2``:
   the controller turns it into the slip target (capped at its believed peak friction), served
   by the SMC above 4 m/s and the stopping brake below, as the paper's RBSC's demand;
3. the brake is held until the ego is at rest (speed 0), or until the threat is over: the
   leader is no longer reported, or the ego no longer closes in on it (v <= v_l) while its
   brake lights are off (in traffic a leader's braking ends and the driver lets go, instead of
   stopping the car on a motorway behind a leader that drives on). Then the driver model is
   reset (stage 0, a new threat is noticed afresh); released at rest, the desired speed is set
   to 0, so the speed regulator holds the car (in traffic, with a set speed, it resumes as
   after an AEB intervention).

Distraction: while the driver looks away (the kernel's input ``driver_attentive`` is 0, during
the episodes of :func:`distraction_episodes`), no new threat is noticed (stage 0 stays 0); a
driver who has noticed already goes on reacting and braking.

With ``brakes = False`` the driver notices (stage 1 is logged) but never brakes. While
noticing and reacting the speed regulator keeps the speed as before (no AEB, no coasting).
Parameters: :class:`aeb.params.DriverParams` (fields ``driver_*`` of
:data:`aeb.controller.CONTROLLER_FIELDS`). SI units throughout.
"""

from __future__ import annotations

import numpy as np

from .kernel_cache import njit


#: The stages (``decision_stage`` in the per-step log while the controller is "none").
UNAWARE, REACTING, BRAKING = 0, 1, 2
STAGE_NAMES = {UNAWARE: "unaware", REACTING: "reacting", BRAKING: "braking"}


@njit(cache=True)
def notices(v, gap, detected, lead_speed, lead_accel, notice_decel_mps2, notice_ttc_s):
    """Whether the driver notices a threat now (module docstring, 1.)."""
    if not detected:
        return False
    if lead_accel < -notice_decel_mps2:
        return True
    closing = v - lead_speed
    return closing > 0.0 and gap < notice_ttc_s * closing


@njit(cache=True)
def over(v, detected, lead_speed, lead_accel, notice_decel_mps2):
    """Whether a braking driver sees the threat over (module docstring, 3.): no leader reported any
    more, or the ego no longer closes in (v <= v_l) while the leader's brake lights are off."""
    if not detected:
        return True
    return v <= lead_speed and not lead_accel < -notice_decel_mps2


@njit(cache=True)
def driver_stage_of(
    stage,
    timer,
    v,
    gap,
    detected,
    lead_speed,
    lead_accel,
    dt,
    brakes,
    notice_decel_mps2,
    notice_ttc_s,
    reaction_time_s,
    attentive=True,
):
    """(stage, timer [s]) after one sample of ``dt`` [s] from (stage, timer) before (module docstring);
    a driver who is not ``attentive`` notices nothing new."""
    if stage == BRAKING:
        if v <= 0.0 or over(v, detected, lead_speed, lead_accel, notice_decel_mps2):
            return UNAWARE, 0.0
        return BRAKING, timer + dt
    if stage == UNAWARE:
        if not attentive or not notices(v, gap, detected, lead_speed, lead_accel, notice_decel_mps2, notice_ttc_s):
            return UNAWARE, 0.0
        stage, timer = REACTING, 0.0
    else:
        timer += dt
    # times are sums of dt: compared half a step early so rounding cannot add a step
    if brakes and timer >= reaction_time_s - 0.5 * dt:
        return BRAKING, timer
    return REACTING, timer


@njit(cache=True, inline="always")  # array argument: inlined, no call and refcount cost
def driver_decide_one(i, v, gap, detected, lead_speed, lead_accel, dt, par, state, attentive=True):
    """The driver's decision for vehicle ``i`` (the place of :func:`aeb.supervisor.supervise_held_one`).

    ``par``: the vehicle's record of :data:`aeb.controller.CONTROLLER_FIELDS`; ``state``: the
    supervisor state (its fields ``stage`` and ``timer_s``, updated in place). Returns (threshold
    [m], brake, |a_desired| [m/s^2], slip_control_ok, intervention, halt): the threshold is the
    gap at which the driver notices by TTC (notice_ttc_s max(closing, 0)); ``halt`` is True at
    the sample the brake is released at rest (the controller then sets its desired speed to 0).
    """
    before = int(state[i].stage)
    stage, timer = driver_stage_of(
        before,
        state[i].timer_s,
        v,
        gap,
        detected,
        lead_speed,
        lead_accel,
        dt,
        par.driver_brakes != 0.0,
        par.driver_notice_decel_mps2,
        par.driver_notice_ttc_s,
        par.driver_reaction_time_s,
        attentive,
    )
    state[i].stage = stage
    state[i].timer_s = timer
    brake = stage == BRAKING
    decel = par.driver_decel_mps2 if brake else 0.0
    closing = max(v - lead_speed, 0.0) if detected else 0.0
    return (
        par.driver_notice_ttc_s * closing,
        brake,
        decel,
        v > par.min_speed_mps,
        brake,
        before == BRAKING and stage == UNAWARE and v <= 0.0,
    )


def distraction_episodes(
    rate_per_h: float, min_s: float, max_s: float, duration_s: float, rng: np.random.Generator
) -> np.ndarray:
    """The driver's distraction episodes over a run of ``duration_s`` [s]: starts of a Poisson process
    of ``rate_per_h`` per hour of driving, each lasting a time drawn uniformly from [``min_s``,
    ``max_s``] [s]. Returns (k, 2) rows of (start, end) [s]; no draws at all for a rate of 0."""
    if rate_per_h <= 0.0:
        return np.zeros((0, 2))
    rows = []
    t = rng.exponential(3600.0 / rate_per_h)
    while t < duration_s:
        rows.append((t, t + rng.uniform(min_s, max_s)))
        t += rng.exponential(3600.0 / rate_per_h)
    return np.array(rows, dtype=float).reshape(-1, 2)


def attentive_at(episodes: np.ndarray, t_s: float) -> bool:
    """Whether the driver looks at the road at ``t_s`` [s] (outside every episode [start, end))."""
    for start, end in episodes:
        if start <= t_s < end:
            return False
    return True
