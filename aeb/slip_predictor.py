"""Smith predictor of the wheel state over the brake's dead time, for the slip controllers.

Why. Behind a dead time Td a command acts Td after it is issued (:mod:`aeb.actuator`).
A slip controller that reads the measured slip then waits, at every command, for the
slip the last one produced: through 165 ms the SMC's torque climbed in steps of one dead
time and reached D g some 0.8 s after the first command. The slip controllers instead act
on the state the wheels will have when the command starts to act.

What. Per vehicle, a copy of the controller's own plant model (the believed tyre, load
transfer, the backward-Euler integrator of :mod:`aeb.integrator`) runs one dead time
ahead of the car: it is driven, step by step, by the torque the chain will apply one
dead time later (the chain's rate limit and lag applied to the command as it enters the
dead-time buffer, :func:`aeb.actuator.advance_prediction`). When the controller believes
the road's tyre the model is the plant and that copy is the car one dead time ahead,

    x_hat(t) = x(t + Td | commands up to t),    x = (V, omega_f, omega_r).

Otherwise (a road wetter than believed) the slip controllers act on the Smith predictor
x(t) + x_ahead(t) - x_beside(t): a second copy of the model runs beside the car with the
torque applied now, so the model's own error cancels and what is added to the measured
state is the change the model predicts over the dead time. (Correcting the copy ahead
step by step with the car's deviation from the model instead gave a limit cycle on a wet
road believed dry at 0.1 ms steps and not at 1 ms: an impact at 22.5 against 11.0 km/h.)

When. It starts at the first EMERGENCY sample, from the measured state run through the
commands already in the dead time (``dead_steps`` model steps, once), and runs until
the brake chain is quiet again outside EMERGENCY (no command in the buffer, the lag's
input at 0, the applied torque below :data:`QUIET_TORQUE_NM`); a supervisor that lets go
and takes hold again does not restart it. Not running, the prediction is the measured
state. Only the slip controllers read it; the supervisor, the speed regulator and the
friction estimate read the measured car.
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .actuator import lag_update
from .integrator import PlantModel, newton_solve_forces

#: Applied torque [N m] below which a released brake counts as quiet (the lag's output
#: decays exponentially and reaches 0 only by underflow): 1 mN m decelerates the car by
#: 2e-6 m/s^2, so the prediction that the car will coast is then exact to that.
QUIET_TORQUE_NM = 1e-3

#: The predictor's state per vehicle (float64 records, read by name in the kernel).
PREDICTOR_FIELDS: tuple[tuple[str, str], ...] = (
    ("running", "1 while the prediction runs"),
    ("speed_mps", "predicted V one dead time ahead [m/s]"),
    ("wheel_front_radps", "predicted omega_f [rad/s]"),
    ("wheel_rear_radps", "predicted omega_r [rad/s]"),
    ("inc_speed_mps", "last model step's increment of V (Newton's first iterate) [m/s]"),
    ("inc_front_radps", "the same, omega_f [rad/s]"),
    ("inc_rear_radps", "the same, omega_r [rad/s]"),
    ("zero_commands", "commands in a row that were 0 on both axles [-]"),
    ("now_speed_mps", "the model beside the car, driven by the applied torque: V [m/s]"),
    ("now_front_radps", "the same, omega_f [rad/s]"),
    ("now_rear_radps", "the same, omega_r [rad/s]"),
    ("now_inc_speed_mps", "its last step's increment of V [m/s]"),
    ("now_inc_front_radps", "the same, omega_f [rad/s]"),
    ("now_inc_rear_radps", "the same, omega_r [rad/s]"),
)
PREDICTOR_DTYPE = np.dtype([(name, np.float64) for name, _ in PREDICTOR_FIELDS])

_MAX_ITER = 25  # as aeb.ego's Newton solves
_TOL_SPEED_MPS = 1e-7


def fresh_predictor(n: int) -> np.ndarray:
    """A predictor state for ``n`` vehicles: not running."""
    return np.zeros(n, dtype=PREDICTOR_DTYPE)


@njit(cache=True, inline="always")
def model_step(p, v0, w0f, w0r, vg, wgf, wgr, tbf, tbr, tdf, tdr, h):
    """One backward-Euler step of the controller's model (record ``p`` of aeb.ego.EGO_DTYPE:
    its believed tyre and car) from (v0, w0f, w0r) with brake and drive torques held [N m].
    Returns (V, omega_f, omega_r) at the end of the step."""
    car = PlantModel(
        p.mass_kg,
        p.g_mps2,
        p.lr_m,
        p.wheelbase_m,
        p.h_cg_m,
        p.wheel_radius_m,
        p.wheel_inertia_kgm2,
        p.tyre_B,
        p.tyre_C,
        p.tyre_D,
        p.slip_floor_mps,
        p.plant_rest_speed_mps,
    )
    vn, wfn, wrn, _, _, _, _, _, _, _ = newton_solve_forces(
        (v0, w0f, w0r), (vg, wgf, wgr), (tbf, tbr), (tdf, tdr), h, car, _MAX_ITER, _TOL_SPEED_MPS
    )
    return vn, wfn, wrn


@njit(cache=True, inline="always")
def start_prediction(i, p, v, wf, wr, oldest_slot, dead_steps, rate_step_Nm, lag_gain, buf, chain, h, pred):
    """Start vehicle ``i``'s prediction from the measured state (v, wf, wr): the model run
    through the ``dead_steps`` commands in the dead-time buffer (``oldest_slot`` the cell of
    the one that acts next), with the chain's rate limit and lag from its present state
    (``chain[i]``, :data:`aeb.actuator.BRAKE_STATE_DTYPE`), no drive. Writes ``pred[i]``."""
    tf = chain[i].torque_Nm[0]
    tr = chain[i].torque_Nm[1]
    uf = chain[i].held_Nm[0]
    ur = chain[i].held_Nm[1]
    x0, x1, x2 = v, wf, wr
    d0 = d1 = d2 = 0.0
    for j in range(dead_steps):
        s = (oldest_slot + j) % dead_steps
        cf = buf[i, s, 0]
        cr = buf[i, s, 1]
        if rate_step_Nm > 0.0:
            cf = uf + min(max(cf - uf, -rate_step_Nm), rate_step_Nm)
            cr = ur + min(max(cr - ur, -rate_step_Nm), rate_step_Nm)
        uf = cf
        ur = cr
        if lag_gain < 1.0:
            tf = lag_update(tf, uf, lag_gain)
            tr = lag_update(tr, ur, lag_gain)
        else:
            tf = uf
            tr = ur
        x0, x1, x2, d0, d1, d2 = _model_advance(p, x0, x1, x2, d0, d1, d2, tf, tr, 0.0, 0.0, h)
    q = pred[i]
    q.running = 1.0
    q.speed_mps = x0
    q.wheel_front_radps = x1
    q.wheel_rear_radps = x2
    q.inc_speed_mps = d0
    q.inc_front_radps = d1
    q.inc_rear_radps = d2
    q.now_speed_mps = v
    q.now_front_radps = wf
    q.now_rear_radps = wr
    q.now_inc_speed_mps = q.now_inc_front_radps = q.now_inc_rear_radps = 0.0


@njit(cache=True, inline="always")
def _model_advance(p, v0, w0f, w0r, d0, d1, d2, tbf, tbr, tdf, tdr, h):
    """One model step from (v0, w0f, w0r), Newton started from the last step's increment
    (d0, d1, d2). Returns the new state and its increment."""
    vn, wfn, wrn = model_step(p, v0, w0f, w0r, v0 + d0, w0f + d1, w0r + d2, tbf, tbr, tdf, tdr, h)
    return vn, wfn, wrn, vn - v0, wfn - w0f, wrn - w0r


@njit(cache=True, inline="always")
def advance_predicted(i, p, tpf, tpr, tdf, tdr, h, pred):
    """Advance vehicle ``i``'s model one dead time ahead by one step with the torque the chain
    will apply one dead time from now (tpf, tpr) and the drive (tdf, tdr) [N m]."""
    q = pred[i]
    (q.speed_mps, q.wheel_front_radps, q.wheel_rear_radps, q.inc_speed_mps, q.inc_front_radps, q.inc_rear_radps) = (
        _model_advance(
            p,
            q.speed_mps,
            q.wheel_front_radps,
            q.wheel_rear_radps,
            q.inc_speed_mps,
            q.inc_front_radps,
            q.inc_rear_radps,
            tpf,
            tpr,
            tdf,
            tdr,
            h,
        )
    )


@njit(cache=True, inline="always")
def advance_beside(i, p, tbf, tbr, tdf, tdr, h, pred):
    """Advance vehicle ``i``'s model beside the car by one step with the torque applied now
    (tbf, tbr) and the drive (tdf, tdr) [N m] (only needed when the model is not the plant)."""
    q = pred[i]
    (
        q.now_speed_mps,
        q.now_front_radps,
        q.now_rear_radps,
        q.now_inc_speed_mps,
        q.now_inc_front_radps,
        q.now_inc_rear_radps,
    ) = _model_advance(
        p,
        q.now_speed_mps,
        q.now_front_radps,
        q.now_rear_radps,
        q.now_inc_speed_mps,
        q.now_inc_front_radps,
        q.now_inc_rear_radps,
        tbf,
        tbr,
        tdf,
        tdr,
        h,
    )


@njit(cache=True, inline="always")
def predicted_view(q, v, wf, wr, model_is_plant):
    """The wheel state one dead time ahead that the slip controllers act on: the model ahead
    itself when it is the plant, else the Smith predictor's x(t) + x_ahead - x_beside."""
    if model_is_plant:
        return q.speed_mps, q.wheel_front_radps, q.wheel_rear_radps
    return (
        max(v + q.speed_mps - q.now_speed_mps, 0.0),
        max(wf + q.wheel_front_radps - q.now_front_radps, 0.0),
        max(wr + q.wheel_rear_radps - q.now_rear_radps, 0.0),
    )


@njit(cache=True, inline="always")
def chain_quiet(i, zero_commands, dead_steps, chain):
    """Whether vehicle ``i``'s brake chain (``chain[i]``) is at rest: its last ``dead_steps`` commands
    were 0, the lag's input is 0 and the applied torque below :data:`QUIET_TORQUE_NM` on both axles."""
    c = chain[i]
    return (
        zero_commands >= dead_steps
        and c.held_Nm[0] == 0.0
        and c.held_Nm[1] == 0.0
        and c.torque_Nm[0] < QUIET_TORQUE_NM
        and c.torque_Nm[1] < QUIET_TORQUE_NM
    )
