"""The ego block: plant + AEB controller + integrator, advanced between sensor updates.

This is what a co-simulation talks to. Every outer step (one SUMO step, 10 ms by
default) it receives the leader's rear-bumper position and speed, and advances its
own substeps (``EgoConfig.step_s``, 1 ms by default). Inside the outer step the gap is
propagated the way a tracking filter between radar updates would: the ego's own
motion is known exactly from odometry, and the leader is assumed to keep its
reported speed (error below a millimetre at 8 m/s^2 over 10 ms). That keeps the
supervisor's decisions, sampled every substep, independent of the outer step.

Optional realism, off by default so the paper's case stays exact:

- the controller sees the leader through a :class:`~aeb.sensor.LeadSensor`
  (``EgoConfig.sensor``: noise, latency, dropouts); the log keeps the true gap in
  ``gap_m`` and the measured one in ``measured_gap_m``;
- the brake torque passes a first-order lag (``ActuatorParams.brake_lag_s``,
  :mod:`aeb.actuator`) on its way to the plant; the log's ``brake_torque_*_Nm`` is
  the applied torque and ``brake_torque_cmd_*_Nm`` the commanded one;
- the road is whatever ``EgoConfig.tyre`` says (presets in :mod:`aeb.road`), and
  the controller believes ``EgoConfig.controller_tyre``.

All arrays are over a batch of ``n`` egos; ``position_m`` is the front bumper.

Speed. :meth:`Ego.advance` runs all substeps of an outer step for the whole batch in
one compiled (numba) kernel, :func:`_advance_kernel`: per vehicle and substep it
calls the blocks' own scalar equations (sensor, :func:`aeb.controller.control_one`,
brake chain, :func:`aeb.integrator.newton_solve_forces`) and writes the per-substep log
into a preallocated block that the :class:`~aeb.recorder.Recorder` receives whole. Each
block's state is one record per vehicle, kept by the block's own object and updated in
place by the kernel (:data:`KernelState`; docs/kernel.md); a random sensor's numbers are
drawn before the kernel runs, in the sensor's own order (:meth:`aeb.sensor.LeadSensor.reserve`).
"""

from __future__ import annotations

import math
from collections import namedtuple
from collections.abc import Callable

import numpy as np
from .kernel_cache import njit

from .numerics import FieldView, borrowed, fmin, same_bits
from .actuator import (
    BRAKE_STATE_DTYPE,
    BrakeActuator,
    actuator_one,
    advance_prediction,
    dead_steps_of,
    feedback_command,
    feedback_ratio_of,
)
from .controller import CONTROLLER_FIELDS, AEBController, control_one, controller_params, controller_tyre_of
from .integrator import PlantModel, newton_solve_forces, trapezoid_position
from .params import EgoConfig
from .recorder import Recorder
from .sensor import LeadSensor, sense_one
from .supervisor import supervisor_state
from .slip_lqr import LQR_STATE_DTYPE, GainSchedule, gain_schedule, restart_reference
from .slip_predictor import (
    advance_beside,
    advance_predicted,
    chain_quiet,
    fresh_predictor,
    predicted_view,
    start_prediction,
)
from .switching import CRUISE, EMERGENCY, STOPPING
from .vehicle import EgoState, Plant, front_load_of, tyre_forces_of

#: The per-substep log: column names (as the Recorder keeps them) and their dtypes.
#: ``aeb_target``: the sensor reports a leader and it is an AEB target (Algorithm 1's
#: "braking/slow moving leading vehicle detected"); ``leader_detected``: a leader is
#: there at all (true gap). Accelerations are signed (negative = braking):
#: ``ego_accel_mps2``, ``desired_accel_mps2`` (= -|a_desired| of the supervisor). ``decision_stage``:
#: the baselines' stage after the step's decision (controller "ttc": 0 none, 1 FCW, 2 PB1, 3 PB2,
#: 4 FB, :mod:`aeb.ttc_aeb`; "none": 0 unaware, 1 reacting, 2 braking, :mod:`aeb.driver`);
#: always 0 for the paper's RBSC ("smc", "lqr").
LOG_COLUMNS = (
    "time_s",
    "gap_m",
    "threshold_m",
    "ego_position_m",
    "ego_speed_mps",
    "lead_speed_mps",
    "leader_detected",
    "measured_gap_m",
    "measured_lead_speed_mps",
    "aeb_target",
    "desired_speed_mps",
    "desired_accel_mps2",
    "mode",
    "ego_accel_mps2",
    "slip_front",
    "slip_rear",
    "slip_ref_front",
    "slip_ref_rear",
    "wheel_speed_front_radps",
    "wheel_speed_rear_radps",
    "brake_torque_front_Nm",
    "brake_torque_rear_Nm",
    "brake_torque_cmd_front_Nm",
    "brake_torque_cmd_rear_Nm",
    "drive_torque_front_Nm",
    "drive_torque_rear_Nm",
    "normal_load_front_N",
    "normal_load_rear_N",
    "decision_stage",
)
#: The inputs of one outer step, one record per vehicle (all float64), written by :meth:`Ego.advance`
#: and :meth:`Ego.advance_one` and read by name in the kernel.
INPUT_FIELDS: tuple[tuple[str, str], ...] = (
    ("lead_rear_m", "the leader's rear bumper [m] (on the ego's axis)"),
    ("lead_speed_mps", "the leader's speed [m/s]"),
    ("lead_accel_mps2", "the leader's acceleration [m/s^2]"),
    ("leader_detected", "1 if there is a leader"),
    ("aeb_target", "1 if it is an AEB target"),
    ("driver_speed_mps", "the driver's speed command [m/s] (NaN: none)"),
    ("driver_attentive", "1 while the driver of controller 'none' looks at the road (aeb.driver)"),
)
INPUT_NAMES = tuple(name for name, _ in INPUT_FIELDS)
INPUT_DTYPE = np.dtype([(name, np.float64) for name in INPUT_NAMES])
_LOG_DTYPES = {"leader_detected": bool, "aeb_target": bool, "mode": np.int8, "decision_stage": np.int8}
#: One row of the log per substep and vehicle: the fields of LOG_COLUMNS, all float64 (the kernel
#: writes them by name; :meth:`Ego.advance` hands the block to the Recorder column by column).
LOG_DTYPE = np.dtype([(name, np.float64) for name in LOG_COLUMNS])
_PY_SCALARS = {float, int, bool}
_MAX_ITER = 25  # Newton iterations per step (aeb.integrator.backward_euler_step's default)
_MAX_SPLIT = 8  # a step whose Newton solve does not converge is retried in 2, 4, 8 equal parts
_TOL_SPEED_MPS = 1e-7  # Newton tolerance on V and omega*R [m/s] (same default)


#: The true plant's and brake chain's parameters per vehicle, after :data:`CONTROLLER_FIELDS`
#: in :data:`EGO_DTYPE` (one record per vehicle, read by name in the kernel). ``road_*`` is
#: the real tyre-road friction (the controller's belief is ``tyre_*``).
PLANT_FIELDS: tuple[tuple[str, str], ...] = (
    ("plant_mass_kg", "m [kg]"),
    ("plant_g_mps2", "g [m/s^2]"),
    ("plant_lr_m", "CG to rear axle [m]"),
    ("plant_wheelbase_m", "L [m]"),
    ("plant_h_cg_m", "CG height [m]"),
    ("plant_wheel_radius_m", "R [m]"),
    ("plant_wheel_inertia_kgm2", "I [kg m^2]"),
    ("road_B", "magic-formula B"),
    ("road_C", "C"),
    ("road_D", "peak friction D"),
    ("plant_slip_floor_mps", "slip definition's speed floor [m/s]"),
    ("plant_rest_speed_mps", "snap to rest below [m/s]"),
    ("plant_weight_N", "m g [N]"),
    ("brake_lag_gain", "1 - exp(-h / tau) (1: no lag)"),
    ("brake_dead_steps", "dead time in ego steps"),
    ("brake_rate_step_Nm", "rate limit per ego step [N m] (0: none)"),
    ("brake_feedback_ratio", "actuator-state feedback g_c / g (0: off)"),
    ("brake_max_Nm", "largest brake torque [N m]"),
    ("brake_rate_tau_Nm", "r tau [N m] (0: no rate limit)"),
    ("brake_peak_front_Nm", "torque holding the believed tyre at its peak, front [N m]"),
    ("brake_peak_rear_Nm", "the same, rear [N m]"),
    ("sensor_ideal", "1: the sensor passes the true leader through"),
)
EGO_DTYPE = np.dtype([(name, np.float64) for name, _ in CONTROLLER_FIELDS + PLANT_FIELDS])

#: What the kernel accumulates per vehicle over a run, substep by substep (the outcome
#: computed online, with no log): see :meth:`Ego.outcome_record`. All float64.
OUTCOME_FIELDS: tuple[tuple[str, str], ...] = (
    ("rows", "ego steps taken"),
    ("min_gap_m", "smallest gap to a detected leader [m] (inf: none)"),
    ("final_gap_m", "gap at the last step [m] (inf: no leader)"),
    ("min_ttc_s", "smallest TTC [s] (inf: never closing)"),
    ("contact", "1 once gap <= 0"),
    ("impact_speed_mps", "ego speed at the first contact [m/s]"),
    ("impact_closing_mps", "closing speed at the first contact [m/s]"),
    ("first_brake_s", "first AEB braking (EMERGENCY or STOPPING) [s]"),
    ("n_activations", "AEB interventions"),
    ("braking", "1 while the AEB brakes"),
    ("last_release_s", "time of the last release [s]"),
    ("peak_decel_mps2", "largest deceleration [m/s^2]"),
    ("max_drac_mps2", "largest DRAC = closing^2 / (2 gap) while closing, gap > 0 [m/s^2] (-inf: never)"),
    ("min_thw_s", "smallest time headway max(gap, 0) / ego speed while moving [s] (inf: never)"),
)
OUTCOME_DTYPE = np.dtype([(name, np.float64) for name, _ in OUTCOME_FIELDS])


def fresh_outcome(acc: np.ndarray) -> None:
    """Reset outcome accumulators (records of :data:`OUTCOME_DTYPE`) to "nothing seen yet"."""
    acc["rows"] = 0.0
    acc["min_gap_m"] = np.inf
    acc["final_gap_m"] = np.inf
    acc["min_ttc_s"] = np.inf
    acc["contact"] = 0.0
    acc["impact_speed_mps"] = np.nan
    acc["impact_closing_mps"] = np.nan
    acc["first_brake_s"] = np.nan
    acc["n_activations"] = 0.0
    acc["braking"] = 0.0
    acc["last_release_s"] = -np.inf
    acc["peak_decel_mps2"] = 0.0
    acc["max_drac_mps2"] = -np.inf
    acc["min_thw_s"] = np.inf


#: The plant's state per vehicle (one record each, updated in place by the kernel), with the
#: vehicle's clock and diagnostics and the outputs of the last kernel call.
PLANT_STATE_DTYPE = np.dtype(
    [
        ("position_m", np.float64),  # front bumper [m]
        ("speed_mps", np.float64),  # V [m/s]
        ("wheel_speed_radps", np.float64, (2,)),  # omega (front, rear) [rad/s]
        ("newton_step_known", np.bool_),  # the Newton predictor has the last step's increment
        ("newton_step_speed_mps", np.float64),  # that increment of V [m/s]
        ("newton_step_wheel_radps", np.float64, (2,)),  # and of omega [rad/s]
        ("steps", np.int64),  # ego steps taken (the vehicle's own clock)
        ("has_braked", np.bool_),  # any AEB braking so far
        ("unconverged_steps", np.int64),  # Newton diagnostics: steps that did not converge
        ("accel_mps2", np.float64),  # the last step's acceleration (dynamics, before a snap to rest) [m/s^2]
        ("min_gap_m", np.float64),  # the smallest gap at the substeps of the last call [m]
    ]
)

#: Every block's state, as the kernel takes it: records per vehicle (plant: :data:`PLANT_STATE_DTYPE`;
#: brake: :data:`aeb.actuator.BRAKE_STATE_DTYPE`; sensor: :data:`aeb.sensor.SENSOR_STATE_DTYPE`; pid:
#: :data:`aeb.speed_regulator.PID_STATE_DTYPE`; lqr: :data:`aeb.slip_lqr.LQR_STATE_DTYPE`; supervisor,
#: stopping, predictor: :data:`aeb.supervisor.SUPERVISOR_STATE_DTYPE`, :data:`aeb.controller.STOPPING_STATE_DTYPE`,
#: :data:`aeb.slip_predictor.PREDICTOR_DTYPE`; outcome: :data:`OUTCOME_DTYPE`) and the buffers that are
#: not one record per vehicle: the dead-time commands (n, N, 2), the sensor's latency ring (L + 1, n) and
#: its random pools (3, n, POOL).
KernelState = namedtuple(
    "KernelState",
    "plant brake brake_buffer sensor sensor_ring sensor_pool pid lqr supervisor stopping predictor outcome",
)
#: The stacked LQR gain schedules (:class:`aeb.slip_lqr.GainSchedule`'s arrays); vehicle i uses number
#: ``par[i].lqr_schedule``.
GainTables = namedtuple("GainTables", "gains slips speeds")


@njit(cache=True, inline="always")
def plant_model_of(p):
    """The true plant of a vehicle's record ``p`` (:data:`EGO_DTYPE`) as :data:`aeb.integrator.PlantModel`."""
    return PlantModel(
        p.plant_mass_kg,
        p.plant_g_mps2,
        p.plant_lr_m,
        p.plant_wheelbase_m,
        p.plant_h_cg_m,
        p.plant_wheel_radius_m,
        p.plant_wheel_inertia_kgm2,
        p.road_B,
        p.road_C,
        p.road_D,
        p.plant_slip_floor_mps,
        p.plant_rest_speed_mps,
    )


@njit(cache=True, inline="always")
def _controller_knows_plant(p):
    """(same_tyre, model_is_plant) of a vehicle's record ``p`` (:data:`EGO_DTYPE`).

    ``same_tyre``: the controller's tyre model is the plant's (the friction is known); then its
    measured slip, friction, loads and forces at a substep's start are the Newton solve's at the
    point it ended on (:func:`aeb.integrator.newton_solve_forces`) and need not be computed again.
    ``model_is_plant``: the controller's whole model is the plant, so the Smith correction of the
    slip predictor is zero (:mod:`aeb.slip_predictor`).
    """
    R, floor = p.plant_wheel_radius_m, p.plant_slip_floor_mps
    m, g, lr, L, hc = p.plant_mass_kg, p.plant_g_mps2, p.plant_lr_m, p.plant_wheelbase_m, p.plant_h_cg_m
    tyre = p.tyre_B == p.road_B and p.tyre_C == p.road_C and p.tyre_D == p.road_D
    shape = p.wheel_radius_m == R and p.slip_floor_mps == floor and p.lr_m == lr and p.h_cg_m == hc
    same_tyre = shape and floor > 0.0 and tyre and p.weight_N == m * g and p.wheelbase_m == L
    model_is_plant = (
        shape
        and tyre
        and p.mass_kg == m
        and p.g_mps2 == g
        and p.wheelbase_m == L
        and p.wheel_inertia_kgm2 == p.plant_wheel_inertia_kgm2
    )
    return same_tyre, model_is_plant


@njit(cache=True, inline="always")
def _measure(i, k, sensor, ring, pool, gap, lead_speed, detected):
    """What vehicle ``i``'s sensor delivers at substep ``k`` of a call (:func:`aeb.sensor.sense_one`), its
    random numbers read from ``pool`` at its cursor (:meth:`aeb.sensor.LeadSensor.reserve` keeps those
    within the pool; a stream is read only where it is drawn). Returns (gap [m], speed [m/s], detected)."""
    sens = sensor[i]
    c = sens.cursor + k
    z_gap = pool[0, i, c] if sens.gap_std_m > 0.0 else 0.0
    z_speed = pool[1, i, c] if sens.speed_std_mps > 0.0 else 0.0
    u = pool[2, i, c] if sens.dropout_p > 0.0 else 1.0
    return sense_one(i, sens.count + k, gap, lead_speed, detected, z_gap, z_speed, u, sensor, ring)


@njit(cache=True, inline="always")
def _brake_chain_step(i, p, chain, buf, slot, emergency, limiting, use_lqr, cbf, cbr):
    """One ego step of vehicle ``i``'s brake chain (:mod:`aeb.actuator`: dead time -> rate limit -> lag)
    for the commands (cbf, cbr) [N m], after the actuator-state feedback where slip control acts
    (EMERGENCY, or the stopping brake's slip limit: ``limiting``). Updates ``chain[i]`` and ``buf``.
    Returns (command front, rear, applied torque front, rear [N m], building): ``building`` says the
    brake still builds up (commanded at its limit, or its input ramping at the rate limit), when the
    LQR's speed reference restarts (:func:`aeb.slip_lqr.restart_reference`)."""
    lag_gain, dead_steps, rate_step = p.brake_lag_gain, int(p.brake_dead_steps), p.brake_rate_step_Nm
    fb_ratio, tb_max, rate_tau = p.brake_feedback_ratio, p.brake_max_Nm, p.brake_rate_tau_Nm
    upf = upr = 0.0
    if fb_ratio > 0.0 and (emergency or limiting):  # slip control: actuator-state feedback on the predicted torque
        b = chain[i]
        if dead_steps > 0:  # the dead time's prediction, carried along (aeb.actuator.advance_prediction)
            tpf, upf = b.pred_torque_Nm[0], b.pred_held_Nm[0]
            tpr, upr = b.pred_torque_Nm[1], b.pred_held_Nm[1]
        else:
            tpf, upf = b.torque_Nm[0], b.held_Nm[0]
            tpr, upr = b.torque_Nm[1], b.held_Nm[1]
        # with a dead time or a rate limit the feedback never aims above the torque the
        # modelled tyre holds at its peak (an overshoot could not be taken back in time); past
        # the peak of a road wetter than believed, control_one's friction estimate has already
        # capped cbf, cbr lower, at the peak of mu_est = max |a_x| / g (aeb.controller)
        cbf = feedback_command(min(cbf, p.brake_peak_front_Nm), tpf, fb_ratio, tb_max, rate_tau)
        cbr = feedback_command(min(cbr, p.brake_peak_rear_Nm), tpr, fb_ratio, tb_max, rate_tau)
    building = False
    if fb_ratio > 0.0 and use_lqr and emergency:
        building = max(cbf, cbr) >= tb_max or (rate_step > 0.0 and max(cbf - upf, cbr - upr) > rate_step)
    tbf = actuator_one(i, 0, cbf, slot, dead_steps, rate_step, lag_gain, buf, chain)
    tbr = actuator_one(i, 1, cbr, slot, dead_steps, rate_step, lag_gain, buf, chain)
    if dead_steps > 0:
        advance_prediction(i, 0, cbf, rate_step, lag_gain, chain)
        advance_prediction(i, 1, cbr, rate_step, lag_gain, chain)
    return cbf, cbr, tbf, tbr, building


@njit(cache=True, inline="always")
def _plant_step(car, v0, w0f, w0r, vg, wgf, wgr, tbf, tbr, tdf, tdr, h):
    """One backward-Euler step of the true plant ``car`` (:class:`aeb.integrator.PlantModel`) from
    (v0, w0f, w0r), Newton started at (vg, wgf, wgr), under brake and drive torques [N m].

    Near a fold of the implicit equation (a wheel past its friction peak below the slip floor's
    speed: dF/domega * h R / J ~ 1) Newton may not converge; the same step in 2, 4, 8 equal parts
    moves away from the fold (a converged step is never split). Returns (V, omega_f, omega_r,
    converged, V_dynamics, forces_at, forces) as :func:`aeb.integrator.newton_solve_forces`.
    """
    brake, drive = (tbf, tbr), (tdf, tdr)
    vn, wfn, wrn, _, conv, _, _, v_dyn, forces_at, forces = newton_solve_forces(
        (v0, w0f, w0r), (vg, wgf, wgr), brake, drive, h, car, _MAX_ITER, _TOL_SPEED_MPS
    )
    nsub = 2
    while not conv and nsub <= _MAX_SPLIT:
        sv, swf, swr, sok = v0, w0f, w0r, True
        for _ in range(nsub):
            sv, swf, swr, _, sc, _, _, v_dyn, forces_at, forces = newton_solve_forces(
                (sv, swf, swr), (sv, swf, swr), brake, drive, h / nsub, car, _MAX_ITER, _TOL_SPEED_MPS
            )
            sok = sok and sc
        if sok:
            vn, wfn, wrn, conv = sv, swf, swr, True
        nsub *= 2
    return vn, wfn, wrn, conv, v_dyn, forces_at, forces


@njit(cache=True, inline="always")
def _accumulate_outcome(a, t_row, detected, gap, speed, lead_speed, braking, accel, rearm_s):
    """Add one ego step to the outcome record ``a`` (:data:`OUTCOME_DTYPE`): the gap [m], speeds [m/s]
    and acceleration [m/s^2] at ``t_row`` [s], and whether the AEB brakes (an intervention counts as
    new after ``rearm_s`` [s] off). :func:`analysis.outcomes.outcome_record` on the same rows gives the same."""
    a.rows += 1.0
    if detected:
        a.min_gap_m = fmin(a.min_gap_m, gap)
        closing = speed - lead_speed
        if closing > 0.0:
            a.min_ttc_s = fmin(a.min_ttc_s, max(gap, 0.0) / closing)
            if gap > 0.0:  # DRAC (Cooper & Ferguson 1976): the deceleration that just avoids contact
                a.max_drac_mps2 = max(a.max_drac_mps2, closing * closing / (2.0 * gap))
        if speed > 0.0:
            a.min_thw_s = fmin(a.min_thw_s, max(gap, 0.0) / speed)
        if gap <= 0.0 and a.contact == 0.0:
            a.contact = 1.0
            a.impact_speed_mps = speed
            a.impact_closing_mps = closing
    a.final_gap_m = gap
    if braking and a.braking == 0.0:
        if a.n_activations == 0.0 or t_row - a.last_release_s >= rearm_s:
            a.n_activations += 1.0
        if a.first_brake_s != a.first_brake_s:  # NaN: the first braking of the run
            a.first_brake_s = t_row
    elif a.braking != 0.0 and not braking:
        a.last_release_s = t_row
    a.braking = 1.0 if braking else 0.0
    a.peak_decel_mps2 = max(a.peak_decel_mps2, -accel)


@njit(cache=True, inline="always")
def _carry_prediction(i, p, pred, chain, buf, slot, emergency, model_is_plant, now, torques, h):
    """Carry vehicle ``i``'s prediction one dead time ahead (:mod:`aeb.slip_predictor`) over the step just
    taken, for the next step's slip controllers: started at the first EMERGENCY sample from the car's
    state ``now`` = (V, omega_f, omega_r) through the commands in the dead time, stopped once the brake is
    at rest outside EMERGENCY. ``torques`` = (brake f, r, drive f, r) [N m] applied in the step."""
    dead_steps = int(p.brake_dead_steps)
    q = pred[i]
    tbf, tbr, tdf, tdr = torques
    if q.running != 0.0:
        if not emergency and chain_quiet(i, q.zero_commands, dead_steps, chain):
            q.running = 0.0  # the brake is at rest: the prediction is the measured state again
        else:
            if not model_is_plant:  # the Smith predictor's model beside the car
                advance_beside(i, p, tbf, tbr, tdf, tdr, h, pred)
            advance_predicted(i, p, chain[i].pred_torque_Nm[0], chain[i].pred_torque_Nm[1], tdf, tdr, h, pred)
    elif emergency:  # the first EMERGENCY sample: from the car through the commands in the dead time
        v, wf, wr = now
        start_prediction(
            i,
            p,
            v,
            wf,
            wr,
            (slot + 1) % dead_steps,
            dead_steps,
            p.brake_rate_step_Nm,
            p.brake_lag_gain,
            buf,
            chain,
            h,
            pred,
        )


@njit(cache=True)
def _advance_kernel(K, h, rearm_s, record, active, inp, par, state, tables, log):
    """``K`` substeps of ``h`` seconds for every ``active`` vehicle; see :meth:`Ego.advance` for the physics.

    ``inp`` (n,) records of :data:`INPUT_DTYPE`: this outer step's inputs (leader rear bumper [m],
    speed [m/s], acceleration [m/s^2], detected (1/0), AEB target (1/0), driver speed command
    [m/s] (NaN: none)). ``par`` (n,) records of :data:`EGO_DTYPE`: each vehicle's controller,
    plant, brake and sensor parameters. ``state``: a :data:`KernelState`, every block's state,
    updated in place (the plant's outputs ``accel_mps2`` and ``min_gap_m`` included), and the
    outcome accumulators. ``tables``: the :data:`GainTables`. If ``record``, the log block
    ``log`` (K, n) of :data:`LOG_DTYPE` gets one row per substep. The sensor's random numbers
    are read from its pools at the vehicle's cursor; a vehicle whose sensor is not ideal moves
    its sample count and cursor on by K (:meth:`aeb.sensor.LeadSensor.reserve` must have made K
    numbers available beforehand). ``rearm_s`` [s]: see :attr:`Ego.rearm_s`.
    """
    # borrowed views (aeb.numerics.borrowed): the blocks inlined below bind these arrays at every
    # substep, and counting references to them was 40 % of this kernel; the caller holds them
    active, inp, par, log = borrowed(active), borrowed(inp), borrowed(par), borrowed(log)
    plant, chain, act_buf = borrowed(state.plant), borrowed(state.brake), borrowed(state.brake_buffer)
    sensor, ring, s_pool = borrowed(state.sensor), borrowed(state.sensor_ring), borrowed(state.sensor_pool)
    pid, lqr, sup_state = borrowed(state.pid), borrowed(state.lqr), borrowed(state.supervisor)
    stop_state, pred, acc = borrowed(state.stopping), borrowed(state.predictor), borrowed(state.outcome)
    gains, slips, speeds = borrowed(tables.gains), borrowed(tables.slips), borrowed(tables.speeds)
    n = plant.shape[0]
    for i in range(n):
        if not active[i]:
            continue
        p = par[i]
        st = plant[i]
        wheel, inc_w = st.wheel_speed_radps, st.newton_step_wheel_radps
        car = plant_model_of(p)  # the true plant (aeb.integrator.PlantModel)
        R, floor, B, C, D, mg = car.R, car.slip_floor, car.B, car.C, car.D, p.plant_weight_N
        lr, hc, L = car.lr, car.h_cg, car.wheelbase
        dead_steps = int(p.brake_dead_steps)
        ideal = p.sensor_ideal != 0.0
        use_lqr = p.use_lqr != 0.0
        sch = int(p.lqr_schedule)
        gains_i, slips_i, speeds_i = gains[sch], slips[sch], speeds[sch]
        steps0 = st.steps
        lx, lv, la = inp[i].lead_rear_m, inp[i].lead_speed_mps, inp[i].lead_accel_mps2
        det = inp[i].leader_detected != 0.0
        target = inp[i].aeb_target != 0.0
        driver = inp[i].driver_speed_mps
        attentive = inp[i].driver_attentive != 0.0
        # time until the leader would stop at this acceleration (inf if not braking)
        t_stop = lv / max(-la, 1e-12) if la < 0.0 else np.inf
        gap_min = np.inf
        # with the controller's tyre the plant's, its tyre numbers at a substep's start are those the
        # Newton solve ended on (fv, fwf, fwr: that point; NaN: none yet; a snap to rest or a differing
        # zero sign moves the point: computed again)
        same_tyre, model_is_plant = _controller_knows_plant(p)
        # behind a dead time the slip controllers act on the wheel state one dead time ahead (aeb.slip_predictor)
        predict = dead_steps > 0 and p.slip_feedforward != 0.0
        q = pred[i]
        fv, fwf, fwr = np.nan, np.nan, np.nan
        forces = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        for k in range(K):
            tau = fmin(k * h, t_stop)
            lead_now = lx + lv * tau + 0.5 * la * tau * tau
            gap = lead_now - st.position_m if det else np.inf
            gap_min = fmin(gap_min, gap)
            lead_v_now = lv + la * tau
            if ideal:
                mgap, mv, mdet = gap, lead_v_now, det
            else:
                mgap, mv, mdet = _measure(i, k, sensor, ring, s_pool, gap, lead_v_now, det)
            mdet = mdet and target
            x0, v0, w0f, w0r = st.position_m, st.speed_mps, wheel[0], wheel[1]
            if same_tyre and same_bits(v0, fv) and same_bits(w0f, fwf) and same_bits(w0r, fwr):
                tyre = forces
            else:
                tyre = controller_tyre_of(v0, w0f, w0r, p)
            if predict and q.running != 0.0:
                vs, wsf, wsr = predicted_view(q, v0, w0f, w0r, model_is_plant)
                slip_view = (vs, wsf, wsr, controller_tyre_of(vs, wsf, wsr, p))
            else:
                slip_view = (v0, w0f, w0r, tyre)
            (cbf, cbr, cdf, cdr, mode, thr, decel, vd, slip_ref, _, _) = control_one(
                i,
                v0,
                w0f,
                w0r,
                mgap,
                mdet,
                driver,
                h,
                p,
                pid,
                use_lqr,
                lqr,
                gains_i,
                slips_i,
                speeds_i,
                p.lqr_max_design_slip,
                sup_state,
                stop_state,
                tyre,
                slip_view,
                mv,
                la,
                attentive,
            )
            if mode != CRUISE:
                st.has_braked = True
            # brake chain (aeb.actuator): dead time -> rate limit -> first-order lag
            slot = (steps0 + k) % dead_steps if dead_steps > 0 else 0
            emergency = mode == EMERGENCY
            # the stopping brake's slip limit, once engaged, is slip control too (aeb.controller.stopping_limit_torque_of)
            limiting = mode == STOPPING and (stop_state[i].limit_front != 0.0 or stop_state[i].limit_rear != 0.0)
            cbf, cbr, tbf, tbr, building = _brake_chain_step(
                i, p, chain, act_buf, slot, emergency, limiting, use_lqr, cbf, cbr
            )
            if predict:
                q.zero_commands = q.zero_commands + 1.0 if (cbf == 0.0 and cbr == 0.0) else 0.0
            if st.newton_step_known or k > 0:  # Newton predictor: last step's increment
                vg, wgf, wgr = v0 + st.newton_step_speed_mps, w0f + inc_w[0], w0r + inc_w[1]
            else:
                vg, wgf, wgr = v0, w0f, w0r
            vn, wfn, wrn, conv, v_dyn, forces_at, forces = _plant_step(
                car, v0, w0f, w0r, vg, wgf, wgr, tbf, tbr, cdf, cdr, h
            )
            fv, fwf, fwr = forces_at
            if not conv:
                st.unconverged_steps += 1
            st.newton_step_speed_mps = vn - v0
            inc_w[0] = wfn - w0f
            inc_w[1] = wrn - w0r
            accel = (v_dyn - v0) / h  # the dynamics' acceleration: the snap to rest is not one
            t_row = float(steps0 + k) * h
            _accumulate_outcome(acc[i], t_row, det, gap, v0, lead_v_now, mode != CRUISE, accel, rearm_s)
            if record:
                lam_f, lam_r, _, _, fz_f, fz_r, _, _ = tyre_forces_of(v0, w0f, w0r, R, floor, B, C, D, mg, lr, hc, L)
                r = log[k, i]  # the row of LOG_COLUMNS
                r.time_s = t_row
                r.gap_m = gap
                r.threshold_m = thr
                r.ego_position_m = x0
                r.ego_speed_mps = v0
                r.lead_speed_mps = lead_v_now
                r.leader_detected = 1.0 if det else 0.0
                r.measured_gap_m = mgap
                r.measured_lead_speed_mps = mv
                r.aeb_target = 1.0 if mdet else 0.0
                r.desired_speed_mps = vd
                r.desired_accel_mps2 = -decel
                r.mode = float(mode)
                r.ego_accel_mps2 = accel
                r.slip_front = lam_f
                r.slip_rear = lam_r
                r.slip_ref_front = slip_ref
                r.slip_ref_rear = slip_ref
                r.wheel_speed_front_radps = w0f
                r.wheel_speed_rear_radps = w0r
                r.brake_torque_front_Nm = tbf
                r.brake_torque_rear_Nm = tbr
                r.brake_torque_cmd_front_Nm = cbf
                r.brake_torque_cmd_rear_Nm = cbr
                r.drive_torque_front_Nm = cdf
                r.drive_torque_rear_Nm = cdr
                r.normal_load_front_N = fz_f
                r.normal_load_rear_N = fz_r
                r.decision_stage = sup_state[i].stage
            if predict:  # the prediction one dead time ahead, for the next step's slip controllers
                _carry_prediction(
                    i, p, pred, chain, act_buf, slot, emergency, model_is_plant, (vn, wfn, wrn), (tbf, tbr, cdf, cdr), h
                )
            if building:
                restart_reference(
                    i,
                    lqr,
                    predicted_view(q, vn, wfn, wrn, model_is_plant)[0] if predict and q.running != 0.0 else vn,
                )
            st.position_m = trapezoid_position(x0, v0, vn, h)
            st.speed_mps = vn
            wheel[0] = wfn
            wheel[1] = wrn
            st.accel_mps2 = accel
        st.min_gap_m = gap_min
        st.steps = steps0 + K
        st.newton_step_known = True
        if not ideal:  # the sensor's sample count and its streams' cursor (LeadSensor.reserve drew these K)
            sensor[i].count += K
            sensor[i].cursor += K


def peak_torques_of(config: EgoConfig) -> tuple[float, float]:
    """Brake torque per axle [N m] that holds the controller's tyre at its friction peak while the car
    decelerates at D g: eq. (2.2.2.3) with d lambda/dt = 0, F_i = D F_iz (loads of eq. 2.1.4-2.1.5 at
    mu = D on both axles), dV/dt = -D g, lambda = lambda*:  T_i = D F_iz R + I (1 - lambda*) D g / R.
    More torque than this can only drive the wheel past the peak towards lock."""
    p, t = config.vehicle, config.assumed_tyre
    mg = p.mass_kg * p.g_mps2
    fz_f = front_load_of(t.D, t.D, mg, p.lr_m, p.h_m, p.wheelbase_m)
    wheel = p.wheel_inertia_kgm2 * (1.0 - t.peak_slip) * t.D * p.g_mps2 / p.wheel_radius_m
    return t.D * fz_f * p.wheel_radius_m + wheel, t.D * (mg - fz_f) * p.wheel_radius_m + wheel


def kernel_cached() -> bool:
    """Whether the compiled ego kernel is in numba's disk cache (else the first
    :meth:`Ego.advance` compiles it, about 10 s). A hint for progress messages only."""
    try:
        import os

        return os.path.exists(_advance_kernel._cache._cache_file._index_path)
    except AttributeError:  # another numba version's internals: assume cached, say nothing
        return True


def ego_params(config: EgoConfig, schedule_index: int = 0, schedule: GainSchedule | None = None) -> dict[str, float]:
    """The values of :data:`EGO_DTYPE` for one vehicle with ``config`` (SI units)."""
    p, t, mp, act = config.vehicle, config.tyre, config.model, config.actuator
    row = controller_params(config, schedule_index, schedule)
    dead_steps = dead_steps_of(act.dead_time_s, config.step_s)  # as BrakeActuator has them
    rate_step = float(act.torque_rate_limit_Nmps) * float(config.step_s)
    lag_gain = -math.expm1(-config.step_s / act.brake_lag_s) if act.brake_lag_s != 0.0 else 1.0  # BrakeLag.gain
    delayed = dead_steps > 0 or rate_step > 0
    peak_f, peak_r = peak_torques_of(config) if delayed else (np.inf, np.inf)
    row.update(
        {
            "plant_mass_kg": p.mass_kg,
            "plant_g_mps2": p.g_mps2,
            "plant_lr_m": p.lr_m,
            "plant_wheelbase_m": p.wheelbase_m,
            "plant_h_cg_m": p.h_m,
            "plant_wheel_radius_m": p.wheel_radius_m,
            "plant_wheel_inertia_kgm2": p.wheel_inertia_kgm2,
            "road_B": t.B,
            "road_C": t.C,
            "road_D": t.D,
            "plant_slip_floor_mps": mp.slip_speed_floor_mps,
            "plant_rest_speed_mps": mp.rest_speed_mps,
            "plant_weight_N": p.mass_kg * p.g_mps2,
            "brake_lag_gain": lag_gain,
            "brake_dead_steps": float(dead_steps),
            "brake_rate_step_Nm": rate_step,
            "brake_feedback_ratio": feedback_ratio_of(
                act.brake_lag_s, act.feedback_time_s, config.step_s, act.dead_time_s, act.torque_rate_limit_Nmps
            ),
            "brake_max_Nm": act.max_brake_torque_Nm,
            "brake_rate_tau_Nm": act.torque_rate_limit_Nmps * act.brake_lag_s,
            "brake_peak_front_Nm": peak_f,
            "brake_peak_rear_Nm": peak_r,
            "sensor_ideal": 1.0 if config.sensor.is_ideal else 0.0,
        }
    )
    return row


def _compiled_entry(dispatcher, args: tuple):
    """The compiled function numba's ``dispatcher`` runs for ``args`` (its ``entry_point``), or None.

    Calling it skips the dispatcher's typing of every argument and its search for the
    overload (about 1 us of the 4 us that a call of :func:`_advance_kernel` with its 49
    arguments costs before any work); it unboxes the arguments as the dispatcher would, so
    it may only be called with arguments of exactly these types (:meth:`Ego.advance_one`
    does so only with the arrays it gathered and the state it made itself).
    """
    try:
        from numba import typeof

        cres = dispatcher.overloads.get(tuple(typeof(a) for a in args))
        return getattr(cres, "entry_point", None)
    except Exception:  # noqa: BLE001 - another numba's internals: use the dispatcher
        return None


class _Schedules:
    """The LQR gain schedules of a batch, stacked for the kernel; vehicles refer to them by index."""

    def __init__(self) -> None:
        self._index: dict[int, int] = {}
        self._items: list[GainSchedule] = []
        self.gains = np.zeros((1, 2, 2, 2, 2))  # a placeholder for an SMC-only batch
        self.slips = np.array([[0.0, 1.0]])
        self.speeds = np.array([[0.0, 1.0]])

    def index_of(self, schedule: GainSchedule | None) -> int:
        if schedule is None:
            return 0
        key = id(schedule)
        if key in self._index:
            return self._index[key]
        if self._items and (schedule.gains.shape != self._items[0].gains.shape):
            raise ValueError(
                "Ego: LQR gain schedules of one batch must have the same grid sizes "
                f"({schedule.gains.shape} vs {self._items[0].gains.shape})"
            )
        self._items.append(schedule)
        self._index[key] = len(self._items) - 1
        self.gains = np.stack([sc.gains for sc in self._items])
        self.slips = np.stack([sc.slips for sc in self._items])
        self.speeds = np.stack([sc.speeds_mps for sc in self._items])
        return self._index[key]


class Ego:
    """A batch of AEB-equipped ego vehicles.

    Parameters
    ----------
    config : vehicle, tyre, controller choice and step size (of every vehicle; one
        vehicle can be given another with :meth:`reset_vehicle`, as long as the step is the same)
    initial_speed_mps : (n,) or scalar, speeds at t = 0 with free-rolling wheels [m/s]
    initial_position_m : (n,) or scalar front-bumper positions [m]
    lqr_schedule : optional shared LQR gain schedule
    rng : random generator of the leader sensor; required only if ``config.sensor`` has
        noise or dropouts (ValueError otherwise), unused if not. Vehicle i's sensor streams
        are spawned from it (:class:`aeb.sensor.LeadSensor`).

    A batch may mix vehicles: each has its own record of parameters (:attr:`params`,
    fields :data:`EGO_DTYPE`), its own state, step counter, sensor streams and outcome
    accumulators (:attr:`outcome`), so a vehicle's run is the same alone or inside a
    batch. :meth:`reset_vehicle` puts a new vehicle in a slot (a Monte Carlo batch
    refills the slot of a finished scenario); :attr:`active` says which slots advance.

    Raises
    ------
    ValueError
        if the sensor needs random numbers and ``rng`` is None
    """

    steps = FieldView("steps", "(n,) ego steps each vehicle has taken (its own clock)", "plant_state")
    has_braked = FieldView("has_braked", "(n,) bool, whether each vehicle's AEB has braked so far", "plant_state")
    unconverged_steps = FieldView(
        "unconverged_steps", "(n,) steps whose Newton solve did not converge (diagnostics)", "plant_state"
    )

    #: An AEB intervention counts as new only after the AEB was off this long [s]
    #: (:data:`analysis.outcomes.REARM_S`; the co-simulation sets it from there).
    rearm_s = 1.0

    def __init__(
        self,
        config: EgoConfig,
        initial_speed_mps,
        initial_position_m=0.0,
        lqr_schedule: GainSchedule | None = None,
        *,
        rng: np.random.Generator | None = None,
    ) -> None:
        if config.sensor.is_random and rng is None:
            raise ValueError(
                "Ego: EgoConfig.sensor has noise or dropouts, so Ego(..., rng=...) needs a numpy.random.Generator"
            )
        self.config = config
        self.plant = Plant(config.vehicle, config.tyre, config.model)
        self.state = EgoState.rolling(initial_speed_mps, initial_position_m, config.vehicle.wheel_radius_m)
        n = self.state.n
        #: (n,) where each vehicle started [m] (front bumper): :meth:`distance_m` is measured from here
        self.start_position_m = self.state.position_m.copy()
        self.configs: list[EgoConfig] = [config] * n
        self.controller = AEBController(config, self.state.speed_mps, lqr_schedule)
        self.sensor = LeadSensor(config.sensor, n, config.step_s, rng)
        act = config.actuator
        self.brake_actuator = BrakeActuator(
            act.dead_time_s, act.torque_rate_limit_Nmps, act.brake_lag_s, n, config.step_s
        )
        self.brake_lag = self.brake_actuator.lag
        self.time_s = 0.0
        self._steps = 0
        #: the plant's records (PLANT_STATE_DTYPE), updated in place by the kernel; :attr:`state` is
        #: loaded into them before a call and taken out after it (advance_one: views of them)
        self.plant_state = np.zeros(n, dtype=PLANT_STATE_DTYPE)
        self.active = np.ones(n, dtype=bool)  # slots that advance (a C-contiguous mask: SUMO's C++ calls read it)
        self.last_accel_mps2 = np.zeros(n)
        self._schedules = _Schedules()
        lqr = self.controller.lqr
        self._lqr_state = lqr.state if lqr is not None else np.zeros(n, dtype=LQR_STATE_DTYPE)
        schedule = lqr.schedule if lqr is not None else None
        self.params = np.empty(n, dtype=EGO_DTYPE)
        for name, value in ego_params(config, self._schedules.index_of(schedule), schedule).items():
            self.params[name] = value
        self.outcome = np.empty(n, dtype=OUTCOME_DTYPE)
        fresh_outcome(self.outcome)
        self.predictor = fresh_predictor(n)  # the slip controllers' view one dead time ahead (aeb.slip_predictor)
        self._inputs = np.empty(n, dtype=INPUT_DTYPE)
        self._no_log = np.empty((0, 0), dtype=LOG_DTYPE)
        self._last_duration: float | None = None
        self._last_K = 0
        # advance_one: its kernel argument list (the same objects every call), the state it advances in
        # place, its inputs' and outputs' arrays, and the kernel's compiled entry point for those types
        # (all set together by _one_gather)
        self._one_call: tuple | None = None
        self._one_state: EgoState | None = None
        self._one_inputs: memoryview[float] | None = None
        self._one_gap: np.ndarray | None = None
        self._one_accel: np.ndarray | None = None
        self._one_entry: Callable[..., object] | None = None
        self._one_rearm: float | None = None

    @property
    def n(self) -> int:
        return self.state.n

    def reset_vehicle(
        self,
        i: int,
        config: EgoConfig,
        initial_speed_mps: float,
        initial_position_m: float,
        lqr_schedule: GainSchedule | None = None,
        *,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Put a new vehicle with ``config`` into slot ``i``: at rest in every state, rolling at
        ``initial_speed_mps`` [m/s] from ``initial_position_m`` [m], its clock and outcome at 0.

        ``config.step_s`` must be the batch's. ``lqr_schedule``: the vehicle's gain schedule
        (built from ``config`` when it uses the LQR and none is given). ``rng``: as in the
        constructor, for this vehicle alone (its sensor streams are ``rng.spawn(3)``). The
        vehicle then runs exactly as it would alone in a batch of one.
        """
        if config.step_s != self.config.step_s:
            raise ValueError(
                f"Ego.reset_vehicle: step_s = {config.step_s} differs from the batch's {self.config.step_s}"
            )
        if config.sensor.is_random and rng is None:
            raise ValueError("Ego.reset_vehicle: EgoConfig.sensor has noise or dropouts, so it needs rng=...")
        i = int(i)
        r = config.vehicle.wheel_radius_m
        st = EgoState(self.state.position_m.copy(), self.state.speed_mps.copy(), self.state.wheel_speed_radps.copy())
        st.position_m[i] = initial_position_m
        self.start_position_m[i] = initial_position_m
        st.speed_mps[i] = initial_speed_mps
        st.wheel_speed_radps[i] = initial_speed_mps / r
        self.state = st
        schedule = None
        if config.controller == "lqr":
            schedule = lqr_schedule or gain_schedule(config.vehicle, config.assumed_tyre, config.lqr)
        row = ego_params(config, self._schedules.index_of(schedule), schedule)
        assert EGO_DTYPE.names is not None  # a structured dtype: its fields' names
        self.params[i] = tuple(row[name] for name in EGO_DTYPE.names)
        ctl = self.controller
        reg = ctl.regulator
        reg.desired_speed_mps[i] = initial_speed_mps
        reg.integral[i] = reg.derivative[i] = reg.prev_error[i] = 0.0
        reg.active[i] = False
        ctl.supervisor_state[i] = supervisor_state(1)[0]
        ctl.stopping_state[i] = 0.0
        ctl.stopping_state["speed_prev_mps"][i] = initial_speed_mps
        self._lqr_state[i : i + 1] = np.zeros(1, dtype=LQR_STATE_DTYPE)
        self.sensor.reset_vehicle(i, config.sensor, rng)
        ba = self.brake_actuator
        dead = int(row["brake_dead_steps"])
        if dead > ba.buffer_Nm.shape[1]:  # a longer dead time than the batch had: grow the ring buffers
            grown = np.zeros((self.n, dead, 2))
            grown[:, : ba.buffer_Nm.shape[1]] = ba.buffer_Nm
            ba.buffer_Nm = grown
        ba.buffer_Nm[i] = 0.0
        ba.state[i : i + 1] = np.zeros(1, dtype=BRAKE_STATE_DTYPE)
        self.predictor[i] = fresh_predictor(1)[0]
        self.plant_state[i : i + 1] = np.zeros(1, dtype=PLANT_STATE_DTYPE)  # loaded from self.state when it runs
        self.last_accel_mps2[i] = 0.0
        fresh_outcome(self.outcome[i : i + 1])
        self.configs[i] = config
        self.active[i] = True
        self._one_call = self._one_entry = None  # the brake and sensor buffers may have grown: new arrays

    def outcome_record(self, i: int = 0) -> dict:
        """Vehicle ``i``'s outcome so far, computed online (the kernel's accumulators).

        The same numbers :func:`analysis.outcomes.outcome_record` computes from a full
        (ego-step) trace of the same run: ``collision``, ``impact_speed_kmh``,
        ``impact_relative_speed_kmh``, ``min_gap_m``, ``final_gap_m``, ``min_ttc_s``,
        ``t_first_activation_s``, ``n_activations``, ``peak_decel_mps2``, the surrogate safety
        measures toward the leader ``max_drac_mps2`` and ``min_thw_s``, and ``ego_steps``.
        """
        a = self.outcome[i]

        def finite(x):
            return float(x) if np.isfinite(x) else math.nan

        contact = bool(a["contact"])
        return {
            "collision": contact,
            "impact_speed_kmh": float(a["impact_speed_mps"]) * 3.6 if contact else math.nan,
            "impact_relative_speed_kmh": float(a["impact_closing_mps"]) * 3.6 if contact else math.nan,
            "min_gap_m": finite(a["min_gap_m"]),
            "final_gap_m": finite(a["final_gap_m"]),
            "min_ttc_s": finite(a["min_ttc_s"]),
            "t_first_activation_s": float(a["first_brake_s"]),
            "n_activations": int(a["n_activations"]),
            "peak_decel_mps2": float(a["peak_decel_mps2"]),
            "max_drac_mps2": finite(a["max_drac_mps2"]),
            "min_thw_s": finite(a["min_thw_s"]),
            "ego_steps": int(a["rows"]),
        }

    def distance_m(self, i: int = 0) -> float:
        """The distance vehicle ``i`` has driven since it started [m] (its exposure, with its time)."""
        return float(self.state.position_m[i] - self.start_position_m[i])

    def substeps_for(self, duration_s: float) -> int:
        """Number of ego steps in ``duration_s``; it must be a whole multiple of the step."""
        k = round(duration_s / self.config.step_s)
        if k < 1 or abs(k * self.config.step_s - duration_s) > 1e-9 * max(1.0, duration_s):
            raise ValueError(
                f"outer step {duration_s} s is not a whole multiple of EgoConfig.step_s = {self.config.step_s} s"
            )
        return k

    def _kernel_state(self) -> tuple[KernelState, GainTables]:
        """The kernel's :data:`KernelState` and :data:`GainTables`: the blocks' own arrays, updated in place."""
        ctl = self.controller
        sensor = self.sensor
        ba = self.brake_actuator
        sch = self._schedules
        state = KernelState(
            self.plant_state,
            ba.state,
            ba.buffer_Nm,
            sensor.state,
            sensor.ring,
            sensor.pool,
            ctl.regulator.state,
            self._lqr_state,
            ctl.supervisor_state,
            ctl.stopping_state,
            self.predictor,
            self.outcome,
        )
        return state, GainTables(sch.gains, sch.slips, sch.speeds)

    def _load_state(self) -> None:
        """Put :attr:`state` (position, speed, wheel speeds) into :attr:`plant_state`."""
        s, p = self.state, self.plant_state
        p["position_m"] = s.position_m
        p["speed_mps"] = s.speed_mps
        p["wheel_speed_radps"] = s.wheel_speed_radps

    def advance_one(
        self,
        duration_s: float,
        lead_rear_pos_m: float,
        lead_speed_mps: float,
        leader_detected: bool,
        lead_accel_mps2: float = 0.0,
        driver_speed_mps: float = math.nan,
        target: bool = True,
        attentive: bool = True,
    ) -> float:
        """:meth:`advance` for a batch of one vehicle, with plain numbers and no log (a co-simulation
        without a trace calls this once per SUMO step): the same kernel on the same numbers, so the
        same state, outcome and result bit for bit, at less Python per call.

        ``driver_speed_mps``: NaN for none (where :meth:`advance` takes None). Returns the
        smallest gap seen at the substeps [m] as a float (<= 0 means contact).

        Unlike :meth:`advance`, it updates :attr:`state` (and :attr:`last_accel_mps2`) IN PLACE:
        the first call (or the first after :attr:`state` was replaced) loads the state it finds
        into :attr:`plant_state` and replaces :attr:`state` by views of it, which the kernel then
        advances; a state object read before a call changes with it (copy it to keep it). The kernel's whole argument list
        (parameters, the brake chain's, sensor's and controller's state, accumulators, the state)
        is then the same objects every call and is gathered once (:meth:`reset_vehicle`, a new
        state, step or ``rearm_s`` gather it again).
        """
        if self.n != 1:
            raise ValueError(f"Ego.advance_one: a batch of one vehicle only (this one has {self.n}); use advance")
        if duration_s == self._last_duration:
            K = self._last_K
        else:
            K = self.substeps_for(duration_s)
            self._last_duration, self._last_K = duration_s, K
        call = self._one_call
        if call is None or self.state is not self._one_state or call[0] != K or self._one_rearm != self.rearm_s:
            call = self._one_gather(K)
        inp = self._one_inputs  # float64 stores, as numpy's (a bool is 1.0 or 0.0)
        assert inp is not None  # gathered with call
        inp[0] = lead_rear_pos_m
        inp[1] = lead_speed_mps
        inp[2] = lead_accel_mps2
        inp[3] = 1.0 if leader_detected else 0.0
        inp[4] = 1.0 if target else 0.0
        inp[5] = driver_speed_mps
        inp[6] = 1.0 if attentive else 0.0
        sensor = self.sensor
        ideal = sensor.all_ideal
        if not ideal:
            sensor.reserve(K)  # the kernel moves the counts and cursors
        min_gap = self._one_gap
        assert min_gap is not None  # gathered with call
        min_gap[0] = np.inf
        entry = self._one_entry
        if entry is not None:
            entry(*call)
        else:
            _advance_kernel(*call)
            self._one_entry = _compiled_entry(_advance_kernel, call)
        assert self._one_accel is not None  # gathered with call
        self.last_accel_mps2 = self._one_accel
        self._steps += K
        self.time_s = self._steps * self.config.step_s
        return float(min_gap[0])

    def _one_gather(self, K: int) -> tuple:
        """advance_one's kernel arguments for ``K`` substeps, on a copy of the current state (float64, C order)."""
        if self.state is not self._one_state:
            self._load_state()
            p = self.plant_state
            self.state = self._one_state = EgoState(p["position_m"], p["speed_mps"], p["wheel_speed_radps"])
        self._one_gap, self._one_accel = self.plant_state["min_gap_m"], self.plant_state["accel_mps2"]
        # the one vehicle's input record as its float64s, in INPUT_FIELDS order; the ignore: an
        # ndarray has the buffer protocol, but numpy's stubs declare its __buffer__ (PEP 688) only
        # for Python >= 3.12, so for 3.10 it is no "Buffer"
        self._one_inputs = memoryview(self._inputs.view(np.float64))  # type: ignore[arg-type]
        self._one_rearm = self.rearm_s
        state, tables = self._kernel_state()
        self._one_call = (
            K,
            self.config.step_s,
            float(self.rearm_s),
            False,
            self.active,
            self._inputs,
            self.params,
            state,
            tables,
            self._no_log,
        )
        self._one_entry = None
        return self._one_call

    def advance(
        self,
        duration_s: float,
        lead_rear_pos_m,
        lead_speed_mps,
        leader_detected,
        recorder: Recorder | None = None,
        lead_accel_mps2=0.0,
        driver_speed_mps=None,
        target=None,
        attentive=None,
    ) -> np.ndarray:
        """Advance all active egos by ``duration_s`` with the leader information of this outer step.

        Parameters
        ----------
        duration_s : outer step [s], a whole multiple of ``config.step_s``
        lead_rear_pos_m, lead_speed_mps : (n,) leader rear bumper [m] and speed [m/s]
            at the start of the outer step (ignored where no leader)
        leader_detected : (n,) bool
        recorder : if given, one sample is recorded per substep
        lead_accel_mps2 : (n,) the leader's last reported acceleration [m/s^2]; the
            leader is extrapolated with it (never below standstill) inside the step
        target : optional (n,) bool, whether the leader is an AEB target (Algorithm 1's
            "braking/slow moving leading vehicle detected"); by default every detected
            leader is one. The gap is computed and logged wherever a leader is detected.
        driver_speed_mps : optional (n,) speed a driver model asks for during this step
            [m/s] (traffic runs; NaN or None: the paper's speed regulator alone)

        Returns
        -------
        (n,) the smallest gap seen at the substeps [m] (<= 0 means contact; inf for an
        inactive slot)
        """
        h = self.config.step_s
        n = self.n
        if duration_s == self._last_duration:
            K = self._last_K
        else:
            K = self.substeps_for(duration_s)
            self._last_duration, self._last_K = duration_s, K
        inp = self._inputs  # records of INPUT_DTYPE, rewritten every call
        vals = (
            lead_rear_pos_m,
            lead_speed_mps,
            lead_accel_mps2,
            leader_detected,
            True if target is None else target,
            np.nan if driver_speed_mps is None else driver_speed_mps,
            True if attentive is None else attentive,
        )
        if n == 1 and {type(a) for a in vals} <= _PY_SCALARS:  # one vehicle, plain numbers (co-simulation)
            inp[0] = vals
        else:
            for name, a in zip(INPUT_NAMES, vals):
                inp[name] = a
        self._load_state()
        plant = self.plant_state
        plant["min_gap_m"] = np.inf
        sensor = self.sensor
        ideal = sensor.all_ideal  # then nothing to draw or count (the kernel never calls the sensor)
        if not ideal:
            sensor.reserve(K)  # the kernel moves the counts and cursors
        record = recorder is not None
        log = np.empty((K, n), dtype=LOG_DTYPE) if record else self._no_log
        state, tables = self._kernel_state()
        _advance_kernel(K, h, float(self.rearm_s), record, self.active, inp, self.params, state, tables, log)
        if recorder is not None:  # the block as (column, substep, vehicle), column c named LOG_COLUMNS[c]
            block = log.view(np.float64).reshape(K, n, len(LOG_COLUMNS)).transpose(2, 0, 1)
            recorder.record_packed(LOG_COLUMNS, block, _LOG_DTYPES)
        # copies: a state handed out stays as it was
        self.state = EgoState(plant["position_m"].copy(), plant["speed_mps"].copy(), plant["wheel_speed_radps"].copy())
        self.last_accel_mps2 = plant["accel_mps2"].copy()
        self._steps += K
        self.time_s = self._steps * h
        return plant["min_gap_m"].copy()
