"""A point-mass bound on the AEB: the same supervisor and brake chain, an ideal slip controller.

What. The ego is a point mass. Its supervisor is the paper's rule with the realistic timing,
the same compiled function the full ego runs (:func:`aeb.supervisor.supervise_held_one`:
sample time, release hysteresis, minimum dwell, reaction distance), its switching
(:func:`aeb.switching.mode_of`) and its speed regulator (the desired speed of eq. 2.2.1.2.1 and
the PID of eq. 2.2.1.2.2-2.2.1.2.4 in CRUISE, no drive during an intervention, as
:func:`aeb.controller.control_one` runs them). Only the slip control is ideal: in EMERGENCY it
asks each axle for the torque that holds the tyre at its friction peak
(:func:`aeb.ego.peak_torques_of`), in STOPPING for the stopping brake's torque. The brake
torques go through the same brake chain (dead time, rate limit, lag) and actuator-state
feedback as the full ego's (:mod:`aeb.actuator`), and the car decelerates at what they give
with no slip build-up at all,

    a = min(D g, (T_f + T_r) / (R (m + 2 J (1 - lambda*) / R^2)))

(eq. 2.2.2.3 in steady state with both wheels at lambda*: the peak torques give exactly D g).
So it is the best a slip controller could do behind this brake and this supervisor: a full
model that collides where this point mass stops clear by more than the slip build-up's cost
is losing to its slip control, not to physics (the checks of ``tests/point_mass_test.py``).

The lead is given as the ego kernel receives it, per outer step: rear-bumper position, speed
and acceleration, extrapolated the same way inside the step (:func:`aeb.ego._advance_kernel`),
with the AEB-target rule "threat" or "any" applied here (the runner's
:func:`cosim.run.is_threat`, its constants passed in).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .actuator import (
    BRAKE_STATE_DTYPE,
    actuator_one,
    advance_prediction,
    dead_steps_of,
    feedback_command,
    feedback_ratio_of,
)
from .params import EgoConfig
from .speed_regulator import desired_speed_step, load_shares, pid_state, pid_torque_one
from .supervisor import supervisor_state, supervise_held_one
from .switching import CRUISE, EMERGENCY, STOPPING, mode_of
from .vehicle import front_load_of


@dataclass(frozen=True)
class PointMassOutcome:
    """What the point mass did: contact, impact speed [km/h] (NaN: none), smallest gap [m],
    final speed [m/s], the time of its first braking command [s] (NaN: none), and its per-step
    log if asked for (else None)."""

    collision: bool
    impact_speed_kmh: float
    min_gap_m: float
    final_speed_mps: float
    first_brake_s: float
    trace: object = None


#: The point mass's parameters, one named record (SI units), filled by :func:`run_point_mass`.
POINT_MASS_FIELDS: tuple[tuple[str, str], ...] = (
    ("threat_rule", "1: the lead is a target only when it is a threat (cosim.run.is_threat), 0: always"),
    ("closing_tolerance_mps", "a slower lead is a threat when slower by more than this [m/s]"),
    ("braking_leader_mps2", "a lead braking harder than this is a threat [m/s^2]"),
    ("mu", "the road's (and the believed) peak friction D [-]"),
    ("g_mps2", "gravity [m/s^2]"),
    ("margin_m", "the supervisor's margin [m]"),
    ("min_speed_mps", "EMERGENCY's lowest speed [m/s]"),
    ("sample_steps", "the supervisor decides every this many steps [-]"),
    ("hysteresis_m", "release hysteresis [m]"),
    ("dwell_s", "minimum dwell [s]"),
    ("intervention_end_s", "no drive until released this long [s]"),
    ("reaction_s", "reaction distance's time [s]"),
    ("peak_front_Nm", "EMERGENCY's torque, front: the peak torque [N m]"),
    ("peak_rear_Nm", "the same, rear [N m]"),
    ("stop_front_Nm", "STOPPING's torque, front [N m]"),
    ("stop_rear_Nm", "the same, rear [N m]"),
    ("decel_per_Nm", "deceleration per N m of brake torque with both wheels at the peak [m/s^2 / N m]"),
    ("max_decel_mps2", "D g [m/s^2]"),
    ("weight_N", "m g [N]"),
    ("lr_m", "CG to rear axle [m]"),
    ("h_cg_m", "CG height [m]"),
    ("wheelbase_m", "wheelbase [m]"),
    ("kp", "PID gain"),
    ("ki", "PID gain"),
    ("kd", "PID gain"),
    ("pid_filter_N", "PID derivative filter"),
    ("pid_brake_limit_Nm", "PID's braking limit [N m]"),
    ("pid_drive_limit_Nm", "PID's drive limit [N m]"),
    ("max_drive_Nm", "motor torque per axle [N m]"),
    ("dead_steps", "the brake's dead time in steps [-]"),
    ("rate_step_Nm", "rate limit per step [N m]"),
    ("lag_gain", "the lag's gain per step, 1 - exp(-h / tau) (1: no lag) [-]"),
    ("feedback_ratio", "actuator-state feedback ratio (0: off) [-]"),
    ("max_brake_Nm", "brake torque limit [N m]"),
    ("rate_tau_Nm", "rate limit x lag [N m]"),
)
POINT_MASS_DTYPE = np.dtype([(name, np.float64) for name, _ in POINT_MASS_FIELDS])


@njit(cache=True)
def _run(log, st, pid, chain, buf, lead_x, lead_v, lead_a, K, h, x0, v0, P):
    """The point mass behind the lead (per outer step: rear bumper, speed, acceleration), ``K``
    steps of ``h`` [s] per outer step, from (x0, v0); ``P`` a :data:`POINT_MASS_DTYPE` record.
    ``st``, ``pid``, ``chain``, ``buf``: a fresh state of one vehicle of the supervisor, the speed
    regulator, the brake chain and its dead-time buffer (the full ego's records, updated in place).
    Returns (contact, impact speed, smallest gap, final speed, first braking time, steps)."""
    threat_rule, closing_tol, braking_lead = P.threat_rule != 0.0, P.closing_tolerance_mps, P.braking_leader_mps2
    mu, g, margin, min_speed = P.mu, P.g_mps2, P.margin_m, P.min_speed_mps
    sample_steps, hyst, dwell, end_s, reaction_s = (
        P.sample_steps,
        P.hysteresis_m,
        P.dwell_s,
        P.intervention_end_s,
        P.reaction_s,
    )
    tf_peak, tr_peak, tf_stop, tr_stop = P.peak_front_Nm, P.peak_rear_Nm, P.stop_front_Nm, P.stop_rear_Nm
    decel_per_Nm, max_decel, mg, lr, hc, L = (
        P.decel_per_Nm,
        P.max_decel_mps2,
        P.weight_N,
        P.lr_m,
        P.h_cg_m,
        P.wheelbase_m,
    )
    kp, ki, kd, filter_N = P.kp, P.ki, P.kd, P.pid_filter_N
    pid_brake_limit, pid_drive_limit, max_drive = P.pid_brake_limit_Nm, P.pid_drive_limit_Nm, P.max_drive_Nm
    dead_steps = int(P.dead_steps)
    rate_step, lag_gain, fb_ratio, tb_max, rate_tau = (
        P.rate_step_Nm,
        P.lag_gain,
        P.feedback_ratio,
        P.max_brake_Nm,
        P.rate_tau_Nm,
    )
    n_outer = lead_x.shape[0]
    torque = chain[0].torque_Nm
    p_torque = chain[0].pred_torque_Nm
    x = x0
    v = v0
    vd = v0  # the desired speed of eq. (2.2.1.2.1)
    a = 0.0  # the last step's deceleration [m/s^2] (the loads for the PID's allocation)
    min_gap = np.inf
    first = np.nan
    step = 0
    for k in range(n_outer):
        lx, lv, la = lead_x[k], lead_v[k], lead_a[k]
        if threat_rule:
            target = lv < v - closing_tol or (lv <= 0.0 < v) or la < -braking_lead
        else:
            target = True
        t_stop = lv / max(-la, 1e-12) if la < 0.0 else np.inf
        for j in range(K):
            tau = min(j * h, t_stop)
            gap = lx + lv * tau + 0.5 * la * tau * tau - x
            min_gap = min(min_gap, gap)
            if gap <= 0.0:
                return True, v, min_gap, v, first, step
            _, brake, decel, ok, intervention = supervise_held_one(
                0, v, gap, target, mu, margin, min_speed, g, h, sample_steps, hyst, dwell, end_s, st, reaction_s
            )
            mode = mode_of(brake, ok)
            if mode != CRUISE and first != first:
                first = step * h
            vd = desired_speed_step(vd, decel, h)  # eq. (2.2.1.2.1)
            # the speed regulator, as aeb.controller.control_one runs it: active in CRUISE, no drive in an intervention
            limit = pid_drive_limit if vd >= v else pid_brake_limit
            if intervention and vd >= v:
                limit = 0.0
            total = pid_torque_one(0, vd, v, mode == CRUISE, limit, h, kp, ki, kd, filter_N, pid)
            cf = cr = df = dr = 0.0
            if mode == EMERGENCY:  # the ideal slip controller: the peak torques at once
                cf, cr = tf_peak, tr_peak
                if fb_ratio > 0.0:  # the full ego's actuator-state feedback, on the predicted torque
                    tpf, tpr = (p_torque[0], p_torque[1]) if dead_steps > 0 else (torque[0], torque[1])
                    cf = feedback_command(cf, tpf, fb_ratio, tb_max, rate_tau)
                    cr = feedback_command(cr, tpr, fb_ratio, tb_max, rate_tau)
            elif mode == STOPPING:
                cf, cr = tf_stop, tr_stop
            else:  # CRUISE: the PID's torque, allocated by load (eq. 2.2.1.2.4)
                mu_a = a / g
                fz_f = front_load_of(mu_a, mu_a, mg, lr, hc, L)
                k_f, k_r = load_shares(fz_f, mg - fz_f)
                cf = max(-k_f * total, 0.0)
                cr = max(-k_r * total, 0.0)
                if not intervention:
                    df = min(max(k_f * total, 0.0), max_drive)
                    dr = min(max(k_r * total, 0.0), max_drive)
            cf = min(cf, tb_max)
            cr = min(cr, tb_max)
            slot = step % dead_steps if dead_steps > 0 else 0
            af = actuator_one(0, 0, cf, slot, dead_steps, rate_step, lag_gain, buf, chain)
            ar = actuator_one(0, 1, cr, slot, dead_steps, rate_step, lag_gain, buf, chain)
            if dead_steps > 0:
                advance_prediction(0, 0, cf, rate_step, lag_gain, chain)
                advance_prediction(0, 1, cr, rate_step, lag_gain, chain)
            a = min((af + ar) * decel_per_Nm, max_decel)
            a_net = a - (df + dr) * decel_per_Nm  # drive: the motors' force T / R (not through the brake chain)
            if log.shape[0] > step:
                log[step, 0] = step * h
                log[step, 1] = gap
                log[step, 2] = v
                log[step, 3] = a_net
                log[step, 4] = mode
            vn = max(v - a_net * h, 0.0)
            x += 0.5 * (v + vn) * h
            v = vn
            step += 1
    return False, np.nan, min_gap, v, first, step


def run_point_mass(
    config: EgoConfig,
    lead_x: np.ndarray,
    lead_v: np.ndarray,
    lead_a: np.ndarray,
    outer_s: float,
    ego_speed_mps: float,
    ego_x_m: float = 0.0,
    *,
    threat_rule: bool = True,
    closing_tolerance_mps: float = 0.05,
    braking_leader_mps2: float = 2.0,
    trace: bool = False,
) -> PointMassOutcome:
    """The point mass of ``config`` (its supervisor, brake chain and friction) behind a lead given
    per outer step of ``outer_s`` [s]: rear bumper [m], speed [m/s], acceleration [m/s^2] at the
    step's start, in the ego's frame (``ego_x_m`` its front bumper at t = 0). ``trace``: keep
    the per-step log in the outcome's ``trace`` (a DataFrame: time_s, gap_m, speed_mps,
    decel_mps2, mode)."""
    from .ego import peak_torques_of

    h = config.step_s
    K = int(round(outer_s / h))
    if K < 1 or abs(K * h - outer_s) > 1e-9:
        raise ValueError(f"outer_s = {outer_s} is not a whole multiple of EgoConfig.step_s = {h}")
    veh, tyre, act, sup = config.vehicle, config.assumed_tyre, config.actuator, config.supervisor
    if config.tyre != config.assumed_tyre:
        raise ValueError("run_point_mass: the bound needs the controller to believe the road's tyre")
    mg = veh.mass_kg * veh.g_mps2
    R, J = veh.wheel_radius_m, veh.wheel_inertia_kgm2
    tf_peak, tr_peak = peak_torques_of(config)
    mu_stop = sup.stop_decel_fraction * tyre.D
    fz_f = front_load_of(mu_stop, mu_stop, mg, veh.lr_m, veh.h_m, veh.wheelbase_m)
    tf_stop, tr_stop = fz_f * mu_stop * R, (mg - fz_f) * mu_stop * R  # as aeb.controller's stopping brake
    decel_per_Nm = 1.0 / (R * (veh.mass_kg + 2.0 * J * (1.0 - tyre.peak_slip) / R**2))
    fb = feedback_ratio_of(act.brake_lag_s, act.feedback_time_s, h, act.dead_time_s, act.torque_rate_limit_Nmps)
    log = np.full((lead_x.shape[0] * K if trace else 0, 5), np.nan)
    from .controller import controller_params

    c = controller_params(config)
    P = np.zeros(1, dtype=POINT_MASS_DTYPE)[0]
    for name, value in {
        "threat_rule": 1.0 if threat_rule else 0.0,
        "closing_tolerance_mps": closing_tolerance_mps,
        "braking_leader_mps2": braking_leader_mps2,
        "mu": tyre.D,
        "g_mps2": veh.g_mps2,
        "margin_m": sup.margin_m,
        "min_speed_mps": sup.min_speed_mps,
        "sample_steps": sup.sample_steps(h),
        "hysteresis_m": sup.release_hysteresis_m,
        "dwell_s": sup.min_dwell_s,
        "intervention_end_s": sup.intervention_end_s,
        "reaction_s": sup.reaction_time_s,
        "peak_front_Nm": tf_peak,
        "peak_rear_Nm": tr_peak,
        "stop_front_Nm": tf_stop,
        "stop_rear_Nm": tr_stop,
        "decel_per_Nm": decel_per_Nm,
        "max_decel_mps2": tyre.D * veh.g_mps2,
        "weight_N": mg,
        "lr_m": veh.lr_m,
        "h_cg_m": veh.h_m,
        "wheelbase_m": veh.wheelbase_m,
        "kp": c["kp"],
        "ki": c["ki"],
        "kd": c["kd"],
        "pid_filter_N": c["pid_filter_N"],
        "pid_brake_limit_Nm": c["pid_brake_limit_Nm"],
        "pid_drive_limit_Nm": c["pid_drive_limit_Nm"],
        "max_drive_Nm": act.max_drive_torque_Nm,
        "dead_steps": dead_steps_of(act.dead_time_s, h),
        "rate_step_Nm": act.torque_rate_limit_Nmps * h,
        "lag_gain": -math.expm1(-h / act.brake_lag_s) if act.brake_lag_s > 0 else 1.0,
        "feedback_ratio": fb,
        "max_brake_Nm": act.max_brake_torque_Nm,
        "rate_tau_Nm": act.torque_rate_limit_Nmps * act.brake_lag_s,
    }.items():
        P[name] = value
    out = _run(
        log,
        supervisor_state(1),
        pid_state(ego_speed_mps),
        np.zeros(1, dtype=BRAKE_STATE_DTYPE),
        np.zeros((1, max(int(P["dead_steps"]), 1), 2)),
        np.ascontiguousarray(lead_x, dtype=float),
        np.ascontiguousarray(lead_v, dtype=float),
        np.ascontiguousarray(lead_a, dtype=float),
        K,
        h,
        float(ego_x_m),
        float(ego_speed_mps),
        P,
    )
    contact, v_imp, min_gap, v_end, first, steps = out
    frame = None
    if trace:
        import pandas as pd

        frame = pd.DataFrame(log[:steps], columns=["time_s", "gap_m", "speed_mps", "decel_mps2", "mode"])
    return PointMassOutcome(
        bool(contact), float(v_imp) * 3.6 if contact else math.nan, float(min_gap), float(v_end), float(first), frame
    )
