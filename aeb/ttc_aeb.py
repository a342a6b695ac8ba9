"""The common TTC-staged AEB: a baseline decision layer in place of the paper's RBSC (controller "ttc").

As in a widely used vendor example (MathWorks, "Autonomous Emergency Braking with Sensor
Fusion", Automated Driving Toolbox; the numbers as the project's field notes quote them). With
the measured gap Delta x [m], the ego speed v and the measured lead speed v_l [m/s]:

    headway = Delta x - d_0                     (d_0 = 3.7 m: the sensor-to-bumper offset of the example)
    TTC     = headway / (v - v_l)               (only while closing, v > v_l)
    t_FCW   = t_w + v / a_w                     (t_w = 1.2 s, a_w = 4.0 m/s^2)
    t_PBk   = v / a_k + t_lag                   (a_PB1 = 3.8, a_PB2 = 5.3, a_FB = 9.8 m/s^2; t_lag = 0.08 s)

Stages, in order: none (0) -> FCW (1, a warning only: no braking) -> PB1 (2) -> PB2 (3) ->
FB (4). A stage is entered while closing and TTC < its stopping time; the stages latch (only
go up) and reset to none at an ego speed <= 1 km/h (below it no stage is entered). When TTC
falls below several stopping times in one sample, the highest of them is entered at once (the
example's chart would pass through them one sample each). PB1, PB2 and FB demand their
deceleration a_k; the controller turns it into the slip target (capped at its believed peak
friction, :func:`aeb.controller.control_one` step 4), served by the SMC above 4 m/s and the
stopping brake below, exactly as the paper's RBSC's demand. The rule is evaluated at every ego
step on what the sensor reports (the RBSC's sampling, hysteresis and dwell do not apply).

All parameters are :class:`aeb.params.TTCAEBParams` (fields ``ttc_*`` of
:data:`aeb.controller.CONTROLLER_FIELDS`). SI units throughout.
"""

from __future__ import annotations

from .kernel_cache import njit


#: The stages (``decision_stage`` in the per-step log while the controller is "ttc").
NONE, FCW, PB1, PB2, FB = 0, 1, 2, 3, 4
STAGE_NAMES = {NONE: "none", FCW: "FCW", PB1: "PB1", PB2: "PB2", FB: "FB"}


@njit(cache=True)
def stopping_times_of(v, fcw_time_s, fcw_decel, pb1_decel, pb2_decel, fb_decel, brake_lag_s):
    """(t_FCW, t_PB1, t_PB2, t_FB) [s] at ego speed ``v`` [m/s] (module docstring)."""
    return (
        fcw_time_s + v / fcw_decel,
        v / pb1_decel + brake_lag_s,
        v / pb2_decel + brake_lag_s,
        v / fb_decel + brake_lag_s,
    )


@njit(cache=True)
def ttc_stage_of(
    stage,
    v,
    gap,
    lead_speed,
    detected,
    headway_offset_m,
    fcw_time_s,
    fcw_decel,
    pb1_decel,
    pb2_decel,
    fb_decel,
    brake_lag_s,
    reset_speed_mps,
):
    """The stage after one sample, from the stage before (``stage``, 0-4) and the measurements.

    ``v`` ego speed, ``lead_speed`` measured lead speed [m/s], ``gap`` measured gap [m],
    ``detected``: an AEB target is reported (else the stage is kept). Returns the new stage.
    """
    if v <= reset_speed_mps:
        return NONE
    if not detected:
        return stage
    closing = v - lead_speed
    if not closing > 0.0:
        return stage
    ttc = (gap - headway_offset_m) / closing
    t_fcw, t_pb1, t_pb2, t_fb = stopping_times_of(v, fcw_time_s, fcw_decel, pb1_decel, pb2_decel, fb_decel, brake_lag_s)
    new = NONE
    if ttc < t_fb:
        new = FB
    elif ttc < t_pb2:
        new = PB2
    elif ttc < t_pb1:
        new = PB1
    elif ttc < t_fcw:
        new = FCW
    return max(stage, new)


@njit(cache=True)
def stage_decel_of(stage, pb1_decel, pb2_decel, fb_decel):
    """The deceleration [m/s^2] a stage demands (0 for none and FCW)."""
    if stage == PB1:
        return pb1_decel
    if stage == PB2:
        return pb2_decel
    if stage == FB:
        return fb_decel
    return 0.0


@njit(cache=True, inline="always")  # array argument: inlined, no call and refcount cost
def ttc_decide_one(i, v, gap, detected, lead_speed, par, state):
    """The TTC AEB's decision for vehicle ``i`` (the place of :func:`aeb.supervisor.supervise_held_one`).

    ``par``: the vehicle's record of :data:`aeb.controller.CONTROLLER_FIELDS`; ``state``: the
    supervisor state, whose field ``stage`` holds the stage (updated in place). Returns
    (threshold [m], brake, |a_desired| [m/s^2], slip_control_ok, intervention, halt): the
    threshold is the gap at which PB1 starts at the current closing speed (d_0 + max(closing, 0) t_PB1);
    ``halt`` is True at the sample a braking stage resets (the ego is at rest: the controller
    then sets its desired speed to 0, so the speed regulator holds the car).
    """
    before = int(state[i].stage)
    stage = ttc_stage_of(
        before,
        v,
        gap,
        lead_speed,
        detected,
        par.ttc_headway_offset_m,
        par.ttc_fcw_time_s,
        par.ttc_fcw_decel_mps2,
        par.ttc_pb1_decel_mps2,
        par.ttc_pb2_decel_mps2,
        par.ttc_fb_decel_mps2,
        par.ttc_brake_lag_s,
        par.ttc_reset_speed_mps,
    )
    state[i].stage = stage
    brake = stage >= PB1
    decel = stage_decel_of(stage, par.ttc_pb1_decel_mps2, par.ttc_pb2_decel_mps2, par.ttc_fb_decel_mps2)
    closing = max(v - lead_speed, 0.0) if detected else 0.0
    thr = par.ttc_headway_offset_m + closing * (v / par.ttc_pb1_decel_mps2 + par.ttc_brake_lag_s)
    return thr, brake, decel, v > par.min_speed_mps, brake, before >= PB1 and stage == NONE
