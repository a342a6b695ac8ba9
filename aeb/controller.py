"""The composed AEB controller: RBSC -> switching -> SMC | LQR | PID | stopping brake.

One object controls a batch of ``n`` egos. It sees only what an onboard controller
would measure (ego speed, wheel speeds, gap, whether a leader is detected) and its own
model of the car (``EgoConfig.assumed_tyre`` for friction; by default the true tyre,
as in the paper). It returns brake and drive torque per axle, clipped to the
actuators, plus what it decided (for the log).

Per sample, for each vehicle (Figure 2 of the paper):

1. supervisor (Algorithms 1-2): threshold and braking demand; or, for the baselines
   (``decision_kind`` 1, 2 of :data:`CONTROLLER_FIELDS`), the TTC-staged AEB of
   :mod:`aeb.ttc_aeb` (controller "ttc") or the driver model of :mod:`aeb.driver` (controller
   "none", no AEB) in its place: steps 2-5 are the same for every controller (the baselines
   use the SMC);
2. switching (Algorithm 3, plus the STOPPING mode below 4 m/s);
3. desired speed integrator of eq. (2.2.1.2.1);
4. slip target lambda_ref = inverse magic formula of |a_desired| / g per axle;
5. the active low-level block: SMC or LQR (EMERGENCY), the stopping brake
   (STOPPING) or the PID regulator with the load allocation K (CRUISE).

The stopping brake has a slip limit of its own (an ABS's; the slip controllers still stand
down below 4 m/s): once a wheel's slip exceeds ``SupervisorParams.stop_slip_limit_ratio``
times the believed lambda*, its torque is at most the one that holds that slip at the
measured deceleration (:func:`stopping_limit_torque_of`), until STOPPING ends.

The road-friction estimate of EMERGENCY (a road wetter than believed, through a brake with
delay): mu_est is the largest measured deceleration |a_x| / g of the intervention. Once a
wheel's slip exceeds ``SupervisorParams.emergency_slip_limit`` (0.5, past the peak of every
preset) each axle's torque is capped, until the intervention ends, at the torque that holds the
believed tyre at its peak on a road of peak friction mu_est (:func:`peak_torque_at_of`). It
cannot stop the first lock through a dead time, but the next ones are not commanded.

The supervisor's decision is sampled and held, with release hysteresis and a minimum
dwell, as :class:`aeb.params.SupervisorParams` says (all off by default: the paper's rule
at every sample); during an AEB intervention (same place) the PID never drives.

The desired speed at a switch. Eq. (2.2.1.2.1) integrates the *demanded* deceleration
mu g in EMERGENCY and STOPPING and is frozen in CRUISE (unless a driver command moves it);
nothing resets it to the measured speed. At EMERGENCY -> CRUISE the PID restarts
bumpless (integral and derivative 0) on the error V_desired - V it finds: negative when
the ego decelerated less than mu g during the slip build-up (the PID then brakes),
positive when the PID's own braking in the previous CRUISE phase took V below the frozen
V_desired (the PID would drive). At CRUISE -> EMERGENCY V_desired resumes integrating
from its held value. Measured at the releases of the paper scenario with the paper's
rule (``benchmarks/chatter.py``): -0.72 to -0.01 m/s with SMC, -0.005 to +0.54 m/s
with LQR, which drives with up to 1.3 kN m between pulses; with the realistic timing
-0.08 to -0.03 and -0.005 to +0.02 m/s, and no drive at all (the drive limit is 0).

The composition is the compiled scalar :func:`control_one`, which calls each block's
own compiled equations; the ego's batch kernel (:mod:`aeb.ego`) calls it per vehicle
and substep, and :meth:`AEBController.step` is a batch wrapper over it. The
controller's parameters are one record per vehicle of a structured array (fields
:data:`CONTROLLER_FIELDS`, read by name), so a batch may mix vehicles; its state lives in the blocks' numpy arrays, which the kernels update in place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .numerics import fmax, fmin, same_bits, vec
from .actuator import feedback_ratio_of
from .driver import driver_decide_one
from .params import DECISION_KIND, EgoConfig
from .slip_lqr import LQR_STATE_DTYPE, GainSchedule, ScheduledLQRSlipControl, gain_schedule, lqr_torque_one
from .slip_smc import smc_torque_of
from .speed_regulator import SpeedRegulator, desired_speed_step, driver_desired_speed, load_shares, pid_torque_one
from .supervisor import supervise_held_one, supervisor_state
from .ttc_aeb import ttc_decide_one
from .switching import CRUISE, EMERGENCY, STOPPING, mode_of
from .tyre import slip_for_friction_of
from .vehicle import Plant, acceleration_of, front_load_of, tyre_forces_of

#: The controller's parameters as the compiled code takes them: one record per vehicle of a
#: numpy structured array (all float64), read by name (``par.margin_m``). A parameter is
#: added here and in :func:`controller_params`, nowhere else. The vehicle and tyre are the
#: controller's own model: ``tyre_*`` is the *assumed* tyre (its friction estimate).
CONTROLLER_FIELDS: tuple[tuple[str, str], ...] = (
    ("wheel_radius_m", "R [m]"),
    ("wheel_inertia_kgm2", "I [kg m^2]"),
    ("mass_kg", "m [kg]"),
    ("g_mps2", "g [m/s^2]"),
    ("lf_m", "CG to front axle [m]"),
    ("lr_m", "CG to rear axle [m]"),
    ("wheelbase_m", "L [m]"),
    ("h_cg_m", "CG height [m]"),
    ("weight_N", "m g [N]"),
    ("slip_floor_mps", "speed floor of the slip definition [m/s]"),
    ("tyre_B", "assumed magic-formula B"),
    ("tyre_C", "assumed C"),
    ("tyre_D", "assumed peak friction D"),
    ("margin_m", "safety margin of eq. (2.2.1.1.2) [m]"),
    ("min_speed_mps", "slip control below this speed off [m/s]"),
    ("stop_decel_fraction", "stopping brake's fraction of mu g"),
    ("kp", "PID P"),
    ("ki", "PID I"),
    ("kd", "PID D"),
    ("pid_filter_N", "PID derivative filter N [1/s]"),
    ("resume_accel_mps2", "driver command's resume acceleration [m/s^2]"),
    ("smc_eta", "SMC eta"),
    ("smc_a", "SMC a"),
    ("max_brake_Nm", "brake torque limit per axle [N m]"),
    ("max_drive_Nm", "drive torque limit per axle [N m]"),
    ("pid_brake_limit_Nm", "PID sat(.) braking [N m]"),
    ("pid_drive_limit_Nm", "PID sat(.) driving [N m]"),
    ("sample_steps", "supervisor sample time in ego steps (0: every step)"),
    ("release_hysteresis_m", "supervisor release hysteresis [m]"),
    ("min_dwell_s", "supervisor minimum dwell [s]"),
    ("intervention_end_s", "intervention end after release [s]"),
    ("reaction_time_s", "reaction time in the threshold [s]"),
    ("stop_slip_limit", "stopping brake's slip limit (ratio * believed lambda*; 0: off)"),
    ("emergency_slip_limit", "slip that engages the road-friction estimate in EMERGENCY (0: off)"),
    ("use_lqr", "1: gain-scheduled LQR slip control, 0: SMC"),
    ("slip_feedforward", "1: in EMERGENCY at least the torque holding the slip target while below it"),
    ("lqr_schedule", "index of the vehicle's LQR gain schedule in the stacked schedules"),
    ("lqr_max_design_slip", "the schedule's largest design slip [-]"),
    ("decision_kind", "decision layer: 0 the paper's RBSC, 1 the TTC-staged AEB, 2 the driver model (no AEB)"),
    ("ttc_headway_offset_m", "TTC AEB: headway = gap - this [m]"),
    ("ttc_fcw_time_s", "TTC AEB: FCW stopping time's constant [s]"),
    ("ttc_fcw_decel_mps2", "TTC AEB: FCW stopping time's deceleration [m/s^2]"),
    ("ttc_pb1_decel_mps2", "TTC AEB: PB1 deceleration [m/s^2]"),
    ("ttc_pb2_decel_mps2", "TTC AEB: PB2 deceleration [m/s^2]"),
    ("ttc_fb_decel_mps2", "TTC AEB: FB deceleration [m/s^2]"),
    ("ttc_brake_lag_s", "TTC AEB: braking stages' stopping-time constant [s]"),
    ("ttc_reset_speed_mps", "TTC AEB: stages reset at or below this ego speed [m/s]"),
    ("driver_notice_decel_mps2", "driver: notices a lead braking harder than this [m/s^2]"),
    ("driver_notice_ttc_s", "driver: notices a bumper-to-bumper TTC below this [s]"),
    ("driver_reaction_time_s", "driver: from noticing to braking [s]"),
    ("driver_decel_mps2", "driver: braking deceleration [m/s^2]"),
    ("driver_brakes", "driver: 1 brakes after the reaction time, 0 never"),
)
CONTROLLER_DTYPE = np.dtype([(name, np.float64) for name, _ in CONTROLLER_FIELDS])


def delay_compensated(config: EgoConfig) -> bool:
    """Whether the slip controllers compensate the brake's delay beyond the actuator-state feedback:
    the feedback is on (``ActuatorParams.feedback_time_s`` > 0 and some stage of the chain is on) and
    ``ActuatorParams.slip_prediction`` is set. They then start from the feed-forward torque and, behind
    a dead time, act on the predicted wheel state (:mod:`aeb.slip_predictor`)."""
    act = config.actuator
    return (
        act.slip_prediction
        and feedback_ratio_of(
            act.brake_lag_s, act.feedback_time_s, config.step_s, act.dead_time_s, act.torque_rate_limit_Nmps
        )
        > 0.0
    )


def controller_params(
    config: EgoConfig, schedule_index: int = 0, schedule: GainSchedule | None = None
) -> dict[str, float]:
    """The values of :data:`CONTROLLER_FIELDS` for one vehicle with ``config`` (SI units).

    ``schedule_index``/``schedule``: where the vehicle's LQR gain schedule sits among the
    stacked schedules its kernel receives, and the schedule (for its largest design slip).
    """
    tyre, veh, act = config.assumed_tyre, config.vehicle, config.actuator
    sup, pid, smc = config.supervisor, config.pid, config.smc
    ttc, drv = config.ttc_aeb, config.driver
    mg = veh.mass_kg * veh.g_mps2
    mu_peak = tyre.D
    return {
        "wheel_radius_m": veh.wheel_radius_m,
        "wheel_inertia_kgm2": veh.wheel_inertia_kgm2,
        "mass_kg": veh.mass_kg,
        "g_mps2": veh.g_mps2,
        "lf_m": veh.lf_m,
        "lr_m": veh.lr_m,
        "wheelbase_m": veh.wheelbase_m,
        "h_cg_m": veh.h_m,
        "weight_N": mg,
        "slip_floor_mps": config.model.slip_speed_floor_mps,
        "tyre_B": tyre.B,
        "tyre_C": tyre.C,
        "tyre_D": tyre.D,
        "margin_m": sup.margin_m,
        "min_speed_mps": sup.min_speed_mps,
        "stop_decel_fraction": sup.stop_decel_fraction,
        "kp": pid.kp,
        "ki": pid.ki,
        "kd": pid.kd,
        "pid_filter_N": pid.filter_N,
        "resume_accel_mps2": pid.resume_accel_mps2,
        "smc_eta": smc.eta,
        "smc_a": smc.a,
        "max_brake_Nm": act.max_brake_torque_Nm,
        "max_drive_Nm": act.max_drive_torque_Nm,
        # sat(.) of eq. (2.2.1.2.3): adhesion limit mu m g R, and the actuators' total
        "pid_brake_limit_Nm": min(mu_peak * mg * veh.wheel_radius_m, 2 * act.max_brake_torque_Nm),
        "pid_drive_limit_Nm": min(mu_peak * mg * veh.wheel_radius_m, 2 * act.max_drive_torque_Nm),
        "sample_steps": sup.sample_steps(config.step_s),
        "release_hysteresis_m": sup.release_hysteresis_m,
        "min_dwell_s": sup.min_dwell_s,
        "intervention_end_s": sup.intervention_end_s,
        "reaction_time_s": sup.reaction_time_s,  # reaction distance V t_r in the threshold (0: the paper)
        "stop_slip_limit": sup.stop_slip_limit_ratio * tyre.peak_slip,  # the stopping brake's slip limit
        "emergency_slip_limit": sup.emergency_slip_limit,  # the friction estimate's slip trigger (0: off)
        "use_lqr": 1.0 if config.controller == "lqr" else 0.0,
        "slip_feedforward": 1.0 if delay_compensated(config) else 0.0,
        "lqr_schedule": float(schedule_index),
        "lqr_max_design_slip": float(schedule.max_design_slip) if schedule is not None else 0.0,
        "decision_kind": float(DECISION_KIND[config.controller]),
        "ttc_headway_offset_m": ttc.headway_offset_m,
        "ttc_fcw_time_s": ttc.fcw_time_s,
        "ttc_fcw_decel_mps2": ttc.fcw_decel_mps2,
        "ttc_pb1_decel_mps2": ttc.pb1_decel_mps2,
        "ttc_pb2_decel_mps2": ttc.pb2_decel_mps2,
        "ttc_fb_decel_mps2": ttc.fb_decel_mps2,
        "ttc_brake_lag_s": ttc.brake_lag_s,
        "ttc_reset_speed_mps": ttc.reset_speed_mps,
        "driver_notice_decel_mps2": drv.notice_decel_mps2,
        "driver_notice_ttc_s": drv.notice_ttc_s,
        "driver_reaction_time_s": drv.reaction_time_s,
        "driver_decel_mps2": drv.decel_mps2,
        "driver_brakes": 1.0 if drv.brakes else 0.0,
    }


#: The controller's braking state, one record per vehicle (all float64): the stopping brake's
#: limiter, the friction estimate, a cache of the slip target (the supervisor's deceleration is
#: held between its samples, so the inverse magic formula of an unchanged demand is not
#: recomputed; all zero is a valid entry, slip 0 at friction +0), and the feed-forward per axle.
STOPPING_STATE_FIELDS: tuple[tuple[str, str], ...] = (
    ("speed_prev_mps", "the speed at the last step [m/s] (a_x by odometry)"),
    ("limit_front", "1 once the stopping brake's slip limiter engaged, front"),
    ("limit_rear", "the same, rear"),
    ("estimate_on", "1 once the road-friction estimate engaged in this intervention"),
    ("peak_decel_mps2", "the largest measured deceleration of the intervention [m/s^2]"),
    ("mu_target", "the friction the cached slip target was computed for"),
    ("slip_ref", "the cached slip target"),
    (
        "feedforward_done_front",
        "1 once this EMERGENCY engagement's feed-forward is over (the slip reached the target), front",
    ),
    ("feedforward_done_rear", "the same, rear"),
)
STOPPING_STATE_DTYPE = np.dtype([(name, np.float64) for name, _ in STOPPING_STATE_FIELDS])


@dataclass
class ControlOutput:
    """What the controller commands and decided for one sample (arrays over the batch)."""

    brake_torque_Nm: np.ndarray  # (n, 2) >= 0
    drive_torque_Nm: np.ndarray  # (n, 2) >= 0
    mode: np.ndarray  # (n,) int8, see aeb.switching
    threshold_m: np.ndarray  # (n,) Delta x_thres
    target_decel_mps2: np.ndarray  # (n,) |a_desired|
    desired_speed_mps: np.ndarray  # (n,) eq. (2.2.1.2.1)
    slip_ref: np.ndarray  # (n, 2) slip targets (NaN outside EMERGENCY)
    slip_measured: np.ndarray  # (n, 2)


@njit(cache=True)
def stopping_limit_torque_of(slip, slip_limit, speed_mps, load_N, accel_mps2, eta, a, J, R, g):
    """Brake torque [N m] of one axle that holds its slip at ``slip_limit`` whatever the road's friction.

    The stopping brake's slip limit (an ABS's job). The torque the wheel transmits is
    estimated from the measured deceleration, not from the believed tyre: with equal
    friction use on both axles the road gives mu_hat = |a_x| / g (``accel_mps2`` = a_x,
    negative when braking), and this axle's force is F_hat = mu_hat F_z (``load_N`` F_z
    at that deceleration). The torque is then the SMC's law of eq. (2.2.2.11) around the
    limit, in its linear zone, with F_hat in its equivalent control:

        T = F_hat R - I (1 - lambda) a_x / R - eta a I V / R (lambda - lambda_lim)

    so d lambda/dt = -eta a (lambda - lambda_lim) in (2.2.2.3), a first-order decay at
    eta a = 200 1/s (5 ms): resolved by a 1 ms step and not a bang-bang. The gain scales
    with V like the wheel's own slip dynamics, so it stays 200 1/s down to rest.
    """
    mu_hat = max(-accel_mps2, 0.0) / g
    return smc_torque_of(slip, slip_limit, speed_mps, mu_hat * load_N, accel_mps2, eta, a, J, R)


@njit(cache=True)
def holding_torque_of(mu, slip, mg, lr, h, L, R, J, g):
    """Brake torque per axle [N m] that holds a wheel at ``slip`` where the tyre gives friction
    ``mu`` on both axles, while the car decelerates at mu g: eq. (2.2.2.3) with d lambda/dt = 0,
    F_i = mu F_iz (loads of eq. 2.1.4-2.1.5 at mu), T_i = mu F_iz R + J (1 - lambda) mu g / R.
    The LQR's reference torque of eq. (2.2.3.5) is this with the paper's axle masses. Returns
    (front, rear)."""
    fz_f = front_load_of(mu, mu, mg, lr, h, L)
    wheel = J * (1.0 - slip) * mu * g / R
    return mu * fz_f * R + wheel, mu * (mg - fz_f) * R + wheel


@njit(cache=True)
def peak_torque_at_of(mu, mg, lr, h, L, R, J, g, B, C):
    """Brake torque per axle [N m] that holds the believed tyre shape (B, C: peak slip
    lambda* = tan(pi / (2 C)) / B) at its peak on a road whose peak friction is ``mu``
    while the car decelerates at mu g: eq. (2.2.2.3) with d lambda/dt = 0, F_i = mu F_iz
    (loads at mu on both axles), T_i = mu F_iz R + J (1 - lambda*) mu g / R
    (:func:`aeb.ego.peak_torques_of` at D = mu). Returns (front, rear)."""
    return holding_torque_of(mu, math.tan(math.pi / (2.0 * C)) / B, mg, lr, h, L, R, J, g)


@njit(cache=True, inline="always")
def controller_tyre_of(v, wf, wr, par):
    """The controller's tyre model at (v, wf, wr): :func:`aeb.vehicle.tyre_forces_of` with ``par``'s values."""
    return tyre_forces_of(
        v,
        wf,
        wr,
        par.wheel_radius_m,
        par.slip_floor_mps,
        par.tyre_B,
        par.tyre_C,
        par.tyre_D,
        par.weight_N,
        par.lr_m,
        par.h_cg_m,
        par.wheelbase_m,
    )


@njit(cache=True, inline="always")
def _decide(i, v, gap, detected, dt, par, sup_state, pid, lead_speed, lead_accel, attentive):
    """Step 1 of :func:`control_one`: the decision layer, the paper's RBSC (Algorithm 1-2, sampled and held,
    :func:`aeb.supervisor.supervise_held_one`) or a baseline's (``par.decision_kind`` 1: :mod:`aeb.ttc_aeb`,
    2: :mod:`aeb.driver`). Returns (threshold [m], brake, |a_desired| [m/s^2], ok, intervention)."""
    g = par.g_mps2
    mu_peak = par.tyre_D
    kind = par.decision_kind
    if kind == 0.0:  # the paper's RBSC                                                              # 1.
        thr, brake, decel, ok, intervention = supervise_held_one(
            i,
            v,
            gap,
            detected,
            mu_peak,
            par.margin_m,
            par.min_speed_mps,
            g,
            dt,
            par.sample_steps,
            par.release_hysteresis_m,
            par.min_dwell_s,
            par.intervention_end_s,
            sup_state,
            par.reaction_time_s,
        )
    else:  # a baseline's decision layer (aeb.ttc_aeb, aeb.driver)
        if kind == 1.0:
            thr, brake, decel, ok, intervention, halt = ttc_decide_one(i, v, gap, detected, lead_speed, par, sup_state)
        else:
            thr, brake, decel, ok, intervention, halt = driver_decide_one(
                i, v, gap, detected, lead_speed, lead_accel, dt, par, sup_state, attentive
            )
        if halt:  # the baseline let go at rest: the speed regulator holds the car there
            pid[i].desired_speed_mps = 0.0
    return thr, brake, decel, ok, intervention


@njit(cache=True, inline="always")
def _slip_target(i, decel, par, stop_state):
    """Step 4 of :func:`control_one`: the friction the demand ``decel`` [m/s^2] needs and the slip target
    that gives it on the believed tyre (equal friction on both axles gives exactly |a| = mu g with load
    transfer); the inverse magic formula of an unchanged demand is not computed again (``stop_state[i]``
    caches it). Returns (mu_target, slip_ref)."""
    g = par.g_mps2
    mu_peak = par.tyre_D
    mu_target = fmin(decel / g, mu_peak)
    if same_bits(mu_target, stop_state[i].mu_target):  # the same demand as last time, bit for bit
        slip_ref = stop_state[i].slip_ref
    else:
        slip_ref = slip_for_friction_of(mu_target, par.tyre_B, par.tyre_C, par.tyre_D)
        stop_state[i].mu_target = mu_target
        stop_state[i].slip_ref = slip_ref
    return mu_target, slip_ref


@njit(cache=True, inline="always")
def _slip_control(
    i,
    emergency,
    slip_ref,
    mu_target,
    slip_view,
    dt,
    par,
    use_lqr,
    lqr,
    gains,
    slips,
    speeds,
    max_design_slip,
    stop_state,
):
    """Step 5 of :func:`control_one`: the active low-level block's brake torques (front, rear) [N m], the
    LQR (eq. 2.2.3.3-2.2.3.12) or, in EMERGENCY, the SMC (eq. 2.2.2.11), on the wheel state ``slip_view``
    they act on (measured, or predicted over the dead time), with the feed-forward of ``par.slip_feedforward``."""
    R = par.wheel_radius_m
    g = par.g_mps2
    bf = 0.0
    br = 0.0
    vs, wsf, wsr, tyre_s = slip_view
    lam_sf, lam_sr, _, _, _, _, F_sf, F_sr = tyre_s
    if use_lqr:
        tf, tr = lqr_torque_one(
            i,
            vs,
            wsf,
            wsr,
            slip_ref,
            slip_ref,
            emergency,
            dt,
            lqr,
            gains,
            slips,
            speeds,
            max_design_slip,
            par.tyre_B,
            par.tyre_C,
            par.tyre_D,
            par.mass_kg,
            par.lf_m,
            par.lr_m,
            par.h_cg_m,
            par.wheelbase_m,
            R,
            par.wheel_inertia_kgm2,
            g,
        )
        if emergency:
            bf, br = tf, tr
    elif emergency:
        accel = acceleration_of(F_sf, F_sr, par.mass_kg)
        bf = smc_torque_of(lam_sf, slip_ref, vs, F_sf, accel, par.smc_eta, par.smc_a, par.wheel_inertia_kgm2, R)
        br = smc_torque_of(lam_sr, slip_ref, vs, F_sr, accel, par.smc_eta, par.smc_a, par.wheel_inertia_kgm2, R)
    if emergency and par.slip_feedforward != 0.0:
        # feed-forward: from the start of EMERGENCY until an axle's slip first reaches the target, at
        # least the torque that holds the believed tyre there at the deceleration it gives (eq. 2.2.3.5's
        # T_ref, with load transfer); then the slip loop alone (a floor kept on would switch on and off
        # at the target and, on a road wetter than believed, cycle)
        if lam_sf >= slip_ref:
            stop_state[i].feedforward_done_front = 1.0
        if lam_sr >= slip_ref:
            stop_state[i].feedforward_done_rear = 1.0
        ff_f, ff_r = holding_torque_of(
            mu_target, slip_ref, par.weight_N, par.lr_m, par.h_cg_m, par.wheelbase_m, R, par.wheel_inertia_kgm2, g
        )
        if stop_state[i].feedforward_done_front == 0.0:
            bf = fmax(bf, ff_f)
        if stop_state[i].feedforward_done_rear == 0.0:
            br = fmax(br, ff_r)
    elif not emergency:
        stop_state[i].feedforward_done_front = 0.0
        stop_state[i].feedforward_done_rear = 0.0
    return bf, br


@njit(cache=True, inline="always")
def _friction_cap(i, v, mode, intervention, emergency, lam_f, lam_r, dt, par, stop_state, bf, br):
    """The road-friction estimate's cap on the EMERGENCY torques (bf, br) [N m] for a road wetter than
    believed (see the comment inside). Returns the capped (bf, br)."""
    R = par.wheel_radius_m
    g = par.g_mps2
    mu_peak = par.tyre_D
    # road-friction estimate for a road wetter than believed (EMERGENCY): mu_est is the largest
    # measured deceleration |a_x| / g of this intervention. Once a wheel's slip exceeds emergency_slip_limit
    # (0.5: past the peak of every preset) the friction peak has been passed, and from then on to
    # the end of the intervention each axle's torque is capped at the one that holds the believed
    # tyre shape at the peak friction mu_est (peak_torque_at_of), instead of the believed tyre's
    # peak: through a brake with dead time and lag the next lock is then not commanded. With the
    # friction known the slip never reaches 0.5: no effect.
    em_lim = par.emergency_slip_limit
    if em_lim > 0.0:
        if mode == CRUISE and not intervention:
            stop_state[i].estimate_on = 0.0
            stop_state[i].peak_decel_mps2 = 0.0
        elif emergency:
            a_x = (v - stop_state[i].speed_prev_mps) / dt  # measured deceleration (odometry), m/s^2
            stop_state[i].peak_decel_mps2 = fmax(stop_state[i].peak_decel_mps2, -a_x)
            if lam_f > em_lim or lam_r > em_lim:
                stop_state[i].estimate_on = 1.0
            if stop_state[i].estimate_on != 0.0:
                mu_est = fmin(stop_state[i].peak_decel_mps2 / g, mu_peak)
                cap_f, cap_r = peak_torque_at_of(
                    mu_est,
                    par.weight_N,
                    par.lr_m,
                    par.h_cg_m,
                    par.wheelbase_m,
                    R,
                    par.wheel_inertia_kgm2,
                    g,
                    par.tyre_B,
                    par.tyre_C,
                )
                bf = fmin(bf, cap_f)
                br = fmin(br, cap_r)
    return bf, br


@njit(cache=True, inline="always")
def _stopping_brake(i, v, mode, mu_target, lam_f, lam_r, dt, par, stop_state, bf, br):
    """The STOPPING phase's brake torques [N m]: open loop at a fraction of the friction, under the slip
    limit (an ABS's job) once engaged; elsewhere (bf, br) pass through and the limit is released."""
    R = par.wheel_radius_m
    g = par.g_mps2
    em_lim = par.emergency_slip_limit
    if mode == STOPPING:
        # open-loop stopping brake: T_i = F_iz mu_stop R at the loads of that deceleration; once the
        # road-friction estimate has engaged in EMERGENCY (the road is wetter than believed), it asks
        # for a fraction of mu_est instead of the believed friction (with the friction known: no effect)
        mu_base = mu_target
        if em_lim > 0.0 and stop_state[i].estimate_on != 0.0:
            mu_base = fmin(mu_target, stop_state[i].peak_decel_mps2 / g)
        mu_stop = par.stop_decel_fraction * mu_base
        fzs_f = front_load_of(mu_stop, mu_stop, par.weight_N, par.lr_m, par.h_cg_m, par.wheelbase_m)
        bf = fzs_f * mu_stop * R
        br = (par.weight_N - fzs_f) * mu_stop * R
    # the stopping brake's slip limit (an ABS's job; the slip controllers still stand down below 4 m/s):
    # engaged per axle once the measured slip exceeds lim in STOPPING (it stays engaged until the
    # STOPPING phase ends), then T = min(open-loop T, the torque that holds lim at the measured
    # deceleration). With the friction known the slip never reaches lim (2 lambda*): no effect.
    # (Not in EMERGENCY: there a limit from the believed tyre lies below the peak slip of snow and
    # ice, 0.31 and 0.39, and lengthened the dry-believing stop on ice by 16 %; see docs/friction.md.)
    lim = par.stop_slip_limit
    if mode == STOPPING and lim > 0.0:
        if lam_f > lim:
            stop_state[i].limit_front = 1.0
        if lam_r > lim:
            stop_state[i].limit_rear = 1.0
        if stop_state[i].limit_front != 0.0 or stop_state[i].limit_rear != 0.0:
            a_x = (v - stop_state[i].speed_prev_mps) / dt  # measured deceleration (odometry), m/s^2
            mu_hat = max(-a_x, 0.0) / g
            fzh_f = front_load_of(mu_hat, mu_hat, par.weight_N, par.lr_m, par.h_cg_m, par.wheelbase_m)
            if stop_state[i].limit_front != 0.0:
                bf = fmin(
                    bf,
                    stopping_limit_torque_of(
                        lam_f, lim, v, fzh_f, a_x, par.smc_eta, par.smc_a, par.wheel_inertia_kgm2, R, g
                    ),
                )
            if stop_state[i].limit_rear != 0.0:
                br = fmin(
                    br,
                    stopping_limit_torque_of(
                        lam_r, lim, v, par.weight_N - fzh_f, a_x, par.smc_eta, par.smc_a, par.wheel_inertia_kgm2, R, g
                    ),
                )
    else:
        stop_state[i].limit_front = 0.0
        stop_state[i].limit_rear = 0.0
    return bf, br


@njit(cache=True, inline="always")
def _cruise_torques(i, v, vd, mode, intervention, dt, par, pid, fz_f, fz_r, bf, br):
    """The PID speed regulator's torque (eq. 2.2.1.2.2-2.2.1.2.3), split by the adhesion-based allocation
    K (eq. 2.2.1.2.4-2.2.1.2.5) into brake and drive per axle in CRUISE. Returns (bf, br, df, dr) [N m]."""
    df = 0.0
    dr = 0.0
    # PID speed regulator with the adhesion-based allocation K, eq. (2.2.1.2.3)-(2.2.1.2.5)
    limit = par.pid_drive_limit_Nm if vd >= v else par.pid_brake_limit_Nm
    if intervention and vd >= v:
        limit = 0.0  # no drive during an AEB intervention; sat at 0 also stops the integrator winding up
    total = pid_torque_one(
        i,
        vd,
        v,
        mode == CRUISE,
        limit,
        dt,
        par.kp,
        par.ki,
        par.kd,
        par.pid_filter_N,
        pid,
    )
    if mode == CRUISE:
        k_f, k_r = load_shares(fz_f, fz_r)
        per_f = k_f * total
        per_r = k_r * total
        bf = fmax(-per_f, 0.0)
        br = fmax(-per_r, 0.0)
        df = fmax(per_f, 0.0)
        dr = fmax(per_r, 0.0)
        if intervention:  # a braking derivative kick with vd >= v may be negative: never drive anyway
            df = 0.0
            dr = 0.0
    return bf, br, df, dr


@njit(cache=True, inline="always")  # array arguments: inlined, no call and refcount cost
def control_one(
    i,
    v,
    wf,
    wr,
    gap,
    detected,
    driver_speed,
    dt,
    par,
    pid,
    use_lqr,
    lqr,
    gains,
    slips,
    speeds,
    max_design_slip,
    sup_state,
    stop_state,
    tyre,
    slip_view,
    lead_speed=0.0,
    lead_accel=0.0,
    attentive=True,
):
    """One control sample of vehicle ``i`` (Figure 2): steps 1-5 of the module docstring.

    Inputs are what the controller measures: speed ``v`` [m/s], wheel speeds [rad/s],
    gap [m], detection, and the driver's speed command [m/s] (NaN: none). Updates the
    records at ``i`` of the speed regulator ``pid`` (:data:`aeb.speed_regulator.PID_STATE_DTYPE`:
    desired speed and PID), the LQR ``lqr`` (:data:`aeb.slip_lqr.LQR_STATE_DTYPE`), the
    supervisor's timing state ``sup_state`` (:func:`aeb.supervisor.supervise_held_one`) and
    ``stop_state`` (:data:`STOPPING_STATE_DTYPE`). The
    supervisor's decision is sampled and held as ``SupervisorParams`` says; during an
    AEB intervention the PID regulator never drives (drive limit 0). ``stop_state`` holds
    the last sampled speed (for the measured deceleration a_x = (V - V_prev) / dt [m/s^2])
    and whether the stopping brake's slip limit is engaged per axle. Returns
    (brake_f, brake_r, drive_f, drive_r [N m], mode, threshold [m], |a_desired| [m/s^2],
    desired speed [m/s], slip target (NaN outside EMERGENCY), measured slip f, r).

    ``lead_speed`` [m/s], ``lead_accel`` [m/s^2]: the measured lead speed and the lead's
    acceleration, read only by the baselines' decision layers (``par.decision_kind`` 1: the
    TTC AEB of :mod:`aeb.ttc_aeb`, 2: the driver of :mod:`aeb.driver`, in place of step 1;
    their stage is ``sup_state[i].stage``).

    ``tyre``: the measured slip, modelled friction, loads and forces at (v, wf, wr) with the
    controller's own tyre model, :func:`aeb.vehicle.tyre_forces_of` of ``par``'s values (the caller
    computes them, or reuses the identical numbers it already has: see :func:`aeb.ego._advance_kernel`).

    ``slip_view`` = (V, omega_f, omega_r, tyre there): the wheel state the slip controllers act
    on. Behind a dead time it is the state predicted one dead time ahead
    (:mod:`aeb.slip_predictor`); otherwise the measured one, ``(v, wf, wr, tyre)``. With
    ``par.slip_feedforward`` set, neither slip controller asks for less than the torque that holds
    the believed tyre at the slip target (:func:`holding_torque_of`) from the start of EMERGENCY
    until that axle's slip first reaches the target: the brake goes at once to the torque it needs.
    """
    thr, brake, decel, ok, intervention = _decide(
        i, v, gap, detected, dt, par, sup_state, pid, lead_speed, lead_accel, attentive
    )  # 1.
    mode = mode_of(brake, ok)  # 2.
    vd = desired_speed_step(pid[i].desired_speed_mps, decel, dt)  # 3. eq. (2.2.1.2.1)
    vd = driver_desired_speed(vd, driver_speed, brake, par.resume_accel_mps2, dt)
    pid[i].desired_speed_mps = vd
    # measured slip, modelled friction, loads and forces (the controller's own tyre model)
    lam_f, lam_r, mu_f, mu_r, fz_f, fz_r, F_f, F_r = tyre
    mu_target, slip_ref = _slip_target(i, decel, par, stop_state)  # 4.
    emergency = mode == EMERGENCY
    bf, br = _slip_control(  # 5.
        i,
        emergency,
        slip_ref,
        mu_target,
        slip_view,
        dt,
        par,
        use_lqr,
        lqr,
        gains,
        slips,
        speeds,
        max_design_slip,
        stop_state,
    )
    bf, br = _friction_cap(i, v, mode, intervention, emergency, lam_f, lam_r, dt, par, stop_state, bf, br)
    bf, br = _stopping_brake(i, v, mode, mu_target, lam_f, lam_r, dt, par, stop_state, bf, br)
    stop_state[i].speed_prev_mps = v
    bf, br, df, dr = _cruise_torques(i, v, vd, mode, intervention, dt, par, pid, fz_f, fz_r, bf, br)
    bf = fmin(fmax(bf, 0.0), par.max_brake_Nm)
    br = fmin(fmax(br, 0.0), par.max_brake_Nm)
    df = fmin(fmax(df, 0.0), par.max_drive_Nm)
    dr = fmin(fmax(dr, 0.0), par.max_drive_Nm)
    return bf, br, df, dr, mode, thr, decel, vd, (slip_ref if emergency else np.nan), lam_f, lam_r


@njit(cache=True)
def _control_batch(
    v,
    w,
    gap,
    detected,
    driver,
    lead_speed,
    lead_accel,
    dt,
    par,
    pid,
    use_lqr,
    lqr,
    gains,
    slips,
    speeds,
    max_design_slip,
    sup_state,
    stop_state,
):
    n = v.shape[0]
    brake = np.empty((n, 2))
    drive = np.empty((n, 2))
    mode = np.empty(n, dtype=np.int8)
    thr = np.empty(n)
    decel = np.empty(n)
    vd = np.empty(n)
    slip_ref = np.empty((n, 2))
    slip = np.empty((n, 2))
    for i in range(n):
        tyre = controller_tyre_of(v[i], w[i, 0], w[i, 1], par[i])
        (
            brake[i, 0],
            brake[i, 1],
            drive[i, 0],
            drive[i, 1],
            mode[i],
            thr[i],
            decel[i],
            vd[i],
            sr,
            slip[i, 0],
            slip[i, 1],
        ) = control_one(
            i,
            v[i],
            w[i, 0],
            w[i, 1],
            gap[i],
            detected[i],
            driver[i],
            dt,
            par[i],
            pid,
            use_lqr,
            lqr,
            gains,
            slips,
            speeds,
            max_design_slip,
            sup_state,
            stop_state,
            tyre,
            (v[i], w[i, 0], w[i, 1], tyre),
            lead_speed[i],
            lead_accel[i],
        )
        slip_ref[i, 0] = sr
        slip_ref[i, 1] = sr
    return brake, drive, mode, thr, decel, vd, slip_ref, slip


class AEBController:
    """Hierarchical AEB for a batch of egos.

    Parameters
    ----------
    config : the ego's parameters and the choice of slip controller
    initial_speed_mps : (n,) speeds at t = 0, V(0) of eq. (2.2.1.2.1)
    lqr_schedule : a precomputed :class:`GainSchedule` to share between controllers;
        built from ``config`` when omitted and ``config.controller == "lqr"``
    """

    def __init__(self, config: EgoConfig, initial_speed_mps, lqr_schedule: GainSchedule | None = None) -> None:
        self.config = config
        v0 = np.atleast_1d(np.asarray(initial_speed_mps, dtype=float))
        self.n = v0.shape[0]
        tyre = config.assumed_tyre
        self.model = Plant(config.vehicle, tyre, config.model)  # the controller's own model
        self.mu_peak = tyre.D
        self.regulator = SpeedRegulator(config.pid, v0)
        self.lqr: ScheduledLQRSlipControl | None = None
        if config.controller == "lqr":
            schedule = lqr_schedule or gain_schedule(config.vehicle, tyre, config.lqr)
            self.lqr = ScheduledLQRSlipControl(schedule, config.vehicle, tyre, self.n)
        row = controller_params(config, 0, self.lqr.schedule if self.lqr is not None else None)
        self._pid_limit_brake, self._pid_limit_drive = row["pid_brake_limit_Nm"], row["pid_drive_limit_Nm"]
        par = np.empty(self.n, dtype=CONTROLLER_DTYPE)  # one record per vehicle, all alike here
        for name, value in row.items():
            par[name] = value
        self.supervisor_state = supervisor_state(self.n)  # sampled decision, dwell, intervention (in place)
        self.stopping_state = np.zeros(self.n, dtype=STOPPING_STATE_DTYPE)  # records, updated in place
        self.stopping_state["speed_prev_mps"] = v0  # a_x = 0 at the first sample
        self.params = par
        if self.lqr is None:  # placeholders of the right types for the compiled kernel
            self._lqr_dummy = (
                np.zeros(self.n, dtype=LQR_STATE_DTYPE),
                np.zeros((2, 2, 2, 2)),
                np.array([0.0, 1.0]),
                np.array([0.0, 1.0]),
                0.0,
            )

    def kernel_args(self) -> tuple:
        """The parameters and state arrays :func:`control_one` takes after ``par`` (its state is updated in place)."""
        r = self.regulator
        if self.lqr is not None:
            sch = self.lqr.schedule
            lqr = (
                True,
                self.lqr.state,
                sch.gains,
                sch.slips,
                sch.speeds_mps,
                float(sch.max_design_slip),
            )
        else:
            lqr = (False,) + self._lqr_dummy
        return (self.params, r.state) + lqr + (self.supervisor_state, self.stopping_state)

    def step(
        self,
        speed_mps: np.ndarray,
        wheel_speed_radps: np.ndarray,
        gap_m: np.ndarray,
        leader_detected: np.ndarray,
        dt: float,
        driver_speed_mps: np.ndarray | None = None,
        lead_speed_mps: np.ndarray | None = None,
        lead_accel_mps2: np.ndarray | None = None,
    ) -> ControlOutput:
        """One control sample for the batch.

        Parameters
        ----------
        speed_mps : (n,) ego speed [m/s]
        wheel_speed_radps : (n, 2) wheel speeds [rad/s]
        gap_m : (n,) bumper gap to the leader [m] (any value where no leader)
        leader_detected : (n,) bool
        dt : sample time [s]
        driver_speed_mps : optional (n,) speed a driver model asks for [m/s] (NaN: none);
            see :meth:`aeb.speed_regulator.SpeedRegulator.track_driver`
        lead_speed_mps, lead_accel_mps2 : optional (n,) measured lead speed [m/s] and the lead's
            acceleration [m/s^2] (default 0): read only by the baselines "ttc" and "none"
        """
        n = self.n
        w = np.empty((n, 2))
        w[...] = wheel_speed_radps
        driver = vec(np.nan if driver_speed_mps is None else driver_speed_mps, n)
        brake, drive, mode, thr, decel, vd, slip_ref, slip = _control_batch(
            vec(speed_mps, n),
            w,
            vec(gap_m, n),
            vec(leader_detected, n, bool),
            driver,
            vec(0.0 if lead_speed_mps is None else lead_speed_mps, n),
            vec(0.0 if lead_accel_mps2 is None else lead_accel_mps2, n),
            float(dt),
            *self.kernel_args(),
        )
        return ControlOutput(brake, drive, mode, thr, decel, vd, slip_ref, slip)
