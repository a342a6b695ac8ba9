"""Brake actuator lag: a first-order lag between the commanded and the applied brake torque.

The paper neglects brake actuation delays (its assumption g), and so does the default
ego (``ActuatorParams.brake_lag_s = 0``). A hydraulic friction brake builds pressure
with a time constant of some tens of milliseconds; this module models it as

    tau dT/dt = T_cmd - T

per axle, with the command held constant over each ego step (the controller is
sampled). For a constant input over a step h the ODE has the exact solution

    T(t + h) = T(t) + (1 - exp(-h / tau)) (T_cmd - T(t)),

which is what :meth:`BrakeLag.apply` does: no discretisation error at any step size,
and a unit step reaches 1 - exp(-1) = 63.2 % after tau exactly (when tau is a whole
number of steps). The plant receives T(t + h), the torque at the end of the step;
this fits the backward-Euler integrator, which evaluates every force at the end of
the step (:mod:`aeb.integrator`), and makes tau -> 0 the unlagged plant.

tau = 0 is a pass-through: the command is returned as is (bit-identical to a plant
without the lag). Drive torque (the electric motors) is not lagged.
"""

from __future__ import annotations

import math

import numpy as np
from .kernel_cache import njit
from .numerics import FieldView
from .params import REALISTIC, ActuatorParams


@njit(cache=True)
def lag_update(torque_Nm, command_Nm, gain):
    """T(t + h) = T(t) + (1 - exp(-h / tau)) (T_cmd - T(t)), ``gain`` = 1 - exp(-h / tau) (scalars or arrays)."""
    return torque_Nm + gain * (command_Nm - torque_Nm)


class BrakeLag:
    """First-order brake torque lag for a batch of egos, exact for a piecewise-constant command.

    Parameters
    ----------
    tau_s : time constant [s], >= 0 (0: no lag)
    n : batch size
    step_s : ego step h [s], > 0
    initial_torque_Nm : (n, 2) or scalar applied torque at t = 0 [N m]; default 0
        (brakes released)
    """

    def __init__(self, tau_s: float, n: int, step_s: float, initial_torque_Nm=0.0) -> None:
        if not (math.isfinite(tau_s) and tau_s >= 0.0):
            raise ValueError(f"BrakeLag tau_s = {tau_s!r} is out of range: allowed 0.0 <= tau_s")
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"BrakeLag step_s = {step_s!r} is out of range: allowed 0.0 < step_s")
        self.tau_s = float(tau_s)
        self.step_s = float(step_s)
        # fraction of the remaining error closed per step: 1 - exp(-h / tau)
        self.gain = 1.0 if tau_s == 0.0 else -math.expm1(-step_s / tau_s)
        self.torque_Nm = np.broadcast_to(np.asarray(initial_torque_Nm, dtype=float), (n, 2)).copy()

    def apply(self, command_Nm: np.ndarray) -> np.ndarray:
        """Advance one ego step with ``command_Nm`` (n, 2) held; return the applied torque (n, 2) [N m].

        The returned array is the lag's state after the step, T(t + h); it is a copy,
        safe to keep.
        """
        if self.tau_s == 0.0:
            self.torque_Nm = np.array(command_Nm, dtype=float, copy=True)
        else:
            self.torque_Nm = lag_update(self.torque_Nm, np.asarray(command_Nm, dtype=float), self.gain)
        return self.torque_Nm.copy()


# --------------------------------------------------------------------------------------
# The brake as a chain: command -> dead time -> rate limit -> first-order lag -> applied torque
#
# A real friction brake does not act at once (field notes, "Brake actuator dynamics"):
# EEC 71/320 (Bosch, Automotive Brake Systems, 1995, p. 18) allows a passenger car
# 0.36 s from the pedal to 75 % of full braking, response time (the force starts to
# act) plus build-up time; a hydraulic system usually applies in under 0.1 s
# (Limpert); a vendor AEB example models the brake as a first-order lag of 0.07 s.
# The model, per axle, with u the lag's input:
#
#     c(t)  = T_cmd(t - Td)                          dead time (ring buffer of whole steps)
#     |du/dt| <= r,  u -> c                         rate limit (per step: |u_k - u_k-1| <= r h)
#     tau dT/dt = u - T                             first-order lag, exact for u held over a step
#
# Order: the dead time first (nothing moves before the valves open and the pump
# runs); the rate limit on the lag's input, so that the applied torque's slope is
# bounded by r too (the lag's increments are a first-order filter of u's increments,
# d_k+1 = (1 - g) d_k + g (u_k+1 - u_k), so |d| <= r h); the lag last, as the
# pressure build-up in the calipers. Each stage is a bit-identical pass-through at 0.

#: Realistic hydraulic brake (not the default; the default is the paper's instantaneous
#: brake). Dead time 20 ms (response before the pressure rises; with the lag below the
#: brake reaches 75 % at 20 + 70 ln 4 = 117 ms, inside EEC 71/320's 0.36 s and near
#: Limpert's "below 0.1 s" application time); first-order lag 70 ms (the vendor AEB
#: example); rate limit 30 kN m/s (the 3.0 kN m front-axle peak torque of Table 1's car
#: in 0.1 s, Limpert's application time). Keyword arguments of ActuatorParams.
HYDRAULIC_BRAKE = {k: REALISTIC[ActuatorParams][k] for k in ("dead_time_s", "brake_lag_s", "torque_rate_limit_Nmps")}


def dead_steps_of(dead_time_s: float, step_s: float) -> int:
    """Dead time as whole ego steps, round(Td / h) [-]."""
    return int(round(dead_time_s / step_s))


def feedback_ratio_of(
    lag_s: float, feedback_time_s: float, step_s: float, dead_time_s: float = 0.0, rate_limit_Nmps: float = 0.0
) -> float:
    """g_c / g = (1 - exp(-h / tau_c)) / (1 - exp(-h / tau)) [-], at least 1; 0 when the feedback is off.

    Off when tau_c = 0 or the brake is instantaneous (no lag, dead time or rate limit).
    When the lag is already as fast as tau_c (tau <= tau_c) the ratio is 1: the command is
    the slip controller's torque, through the predictor, the no-overshoot rule and the
    peak-torque cap of the ego kernel.
    """
    if feedback_time_s <= 0.0 or (lag_s <= 0.0 and dead_time_s <= 0.0 and rate_limit_Nmps <= 0.0):
        return 0.0
    if lag_s <= feedback_time_s:
        return 1.0
    return math.expm1(-step_s / feedback_time_s) / math.expm1(-step_s / lag_s)


def equivalent_delay_s(dead_time_s: float, lag_s: float, rate_limit_Nmps: float, full_torque_Nm: float) -> float:
    """Delay [s] by which the chain's response to a step to ``full_torque_Nm`` lags an ideal brake
    (the time shift of its centroid): Td + tau + T_full / (2 r) (a ramp of T_full / r seconds
    lags by half its length; no rate limit: no term). The braking distance an ideal brake
    would not lose is about V times this: a value for SupervisorParams.reaction_time_s."""
    ramp = full_torque_Nm / (2.0 * rate_limit_Nmps) if rate_limit_Nmps > 0.0 else 0.0
    return dead_time_s + lag_s + ramp


#: The brake chain's state per vehicle (one record each, updated in place by the kernels); the
#: commands inside the dead time are a separate ring buffer (n, N, 2) of N = dead-time steps.
BRAKE_STATE_DTYPE = np.dtype(
    [
        ("torque_Nm", np.float64, (2,)),  # applied torque T per axle (front, rear) [N m]
        ("held_Nm", np.float64, (2,)),  # the lag's input u (after the rate limit) [N m]
        ("pred_torque_Nm", np.float64, (2,)),  # T once every buffered command has acted [N m]
        ("pred_held_Nm", np.float64, (2,)),  # u then [N m] (all zero: at rest)
    ]
)


@njit(cache=True, inline="always")
def actuator_one(i, axle, command_Nm, slot, dead_steps, rate_step_Nm, lag_gain, buf, chain):
    """One ego step of one axle's brake chain; returns the applied torque T(t + h) [N m].

    ``slot`` = (step count) % dead_steps is the ring-buffer cell of the oldest command;
    ``rate_step_Nm`` = r h (0: no limit); ``lag_gain`` = 1 - exp(-h / tau) (1: no lag).
    Updates ``buf`` (n, N, 2) and the record ``chain[i]`` (:data:`BRAKE_STATE_DTYPE`: the
    lag's input u and the applied torque).
    """
    held = chain[i].held_Nm
    torque = chain[i].torque_Nm
    if dead_steps > 0:  # dead time: the command of Td ago comes out
        c = buf[i, slot, axle]
        buf[i, slot, axle] = command_Nm
    else:
        c = command_Nm
    if rate_step_Nm > 0.0:  # rate limit on the lag's input
        u0 = held[axle]
        c = u0 + min(max(c - u0, -rate_step_Nm), rate_step_Nm)
    held[axle] = c
    if lag_gain < 1.0:  # exact first-order lag, u held over the step
        torque[axle] = lag_update(torque[axle], c, lag_gain)
    else:
        torque[axle] = c
    return torque[axle]


@njit(cache=True, inline="always")
def advance_prediction(i, axle, command_Nm, rate_step_Nm, lag_gain, chain):
    """Carry the dead-time prediction of :func:`predicted_state` one step on, with the command
    just put into the dead-time buffer: the chain's rate limit and lag applied to it from the
    last prediction. The prediction is the chain run over the buffered commands from the
    present state; one step later the present state has taken the oldest of them, and the
    newest has joined: the same commands in the same order, so the same floating-point
    operations as :func:`predicted_state`, at one step per ego step instead of ``dead_steps``.
    Updates ``chain[i]``'s ``pred_held_Nm`` and ``pred_torque_Nm``.
    """
    pred_held = chain[i].pred_held_Nm
    pred_torque = chain[i].pred_torque_Nm
    c = command_Nm
    if rate_step_Nm > 0.0:
        u0 = pred_held[axle]
        c = u0 + min(max(c - u0, -rate_step_Nm), rate_step_Nm)
    pred_held[axle] = c
    if lag_gain < 1.0:
        pred_torque[axle] = lag_update(pred_torque[axle], c, lag_gain)
    else:
        pred_torque[axle] = c


@njit(cache=True, inline="always")
def predicted_state(i, axle, slot, dead_steps, rate_step_Nm, lag_gain, buf, chain):
    """(T, u) [N m] when a command issued now starts to act: the chain run over the
    ``dead_steps`` commands already in the buffer (a Smith-type predictor with the exact
    actuator model); the present state when there is no dead time."""
    T = chain[i].torque_Nm[axle]
    u = chain[i].held_Nm[axle]
    for j in range(dead_steps):
        c = buf[i, (slot + j) % dead_steps, axle]
        if rate_step_Nm > 0.0:
            c = u + min(max(c - u, -rate_step_Nm), rate_step_Nm)
        u = c
        T = lag_update(T, u, lag_gain) if lag_gain < 1.0 else u
    return T, u


@njit(cache=True)
def _y_minus_log_root(c):
    """The root y >= 1 of y - ln y = c (c >= 1) [-], to the last bits.

    Newton from above: y - ln y is convex and increasing for y > 1, so iterates from a
    start above the root fall monotonically onto it. Near c = 1 (a double root at y = 1)
    the start is 1 + sqrt(2 (c - 1)) + (c - 1), just above the root (its series is 1 + s + s^2 / 3 + ...,
    s = sqrt(2 (c - 1))).
    """
    d = c - 1.0
    if d <= 0.0:
        return 1.0
    y = 1.0 + math.sqrt(2.0 * d) + d if d < 0.5 else 2.0 * c
    for _ in range(60):
        step = (y - math.log(y) - c) / (1.0 - 1.0 / y)
        if not step > 0.0:  # at the root (or the rounding below it): done
            break
        y -= step
        if step <= 1e-16 * y:
            break
    return y


@njit(cache=True, inline="always")
def feedback_command(desired_Nm, predicted_Nm, ratio, max_Nm, rate_tau_Nm=0.0):
    """Actuator-state feedback: command T_p + (g_c / g) (T_des - T_p), clipped to [0, max] [N m].

    Unsaturated, the lag then closes g_c of the error T_des - T_p per step, the exact
    step response of a first-order loop with time constant tau_c (any step size).

    With a rate limit r (``rate_tau_Nm`` = r tau > 0) the lag's input u cannot jump back,
    and a u far above T keeps raising T after the command turns: a lag at T driven by
    a u that then ramps at r towards T_des peaks at u - r tau ln(1 + (u - T) / (r tau))
    (where dT/dt = 0, i.e. u = T, solving tau dT/dt = u - T for the ramp). The command
    is therefore also kept where that peak stays at T_des (and mirrored for release):
    the brake builds (and releases) at the fastest rate that does not overshoot.
    With y = 1 + |u - T| / (r tau) both conditions read y - ln y = 1 + |T_des - T| / (r tau),
    solved by :func:`_y_minus_log_root`.
    """
    u = predicted_Nm + ratio * (desired_Nm - predicted_Nm)
    if rate_tau_Nm > 0.0:
        rt = rate_tau_Nm
        if desired_Nm > predicted_Nm:  # building: largest u with peak(u) <= T_des
            hi = max(max_Nm, desired_Nm)
            if hi - rt * math.log1p((hi - predicted_Nm) / rt) > desired_Nm:
                y = _y_minus_log_root(1.0 + (desired_Nm - predicted_Nm) / rt)
                u = min(u, max(predicted_Nm + rt * (y - 1.0), desired_Nm))
        elif desired_Nm < predicted_Nm:  # releasing: smallest u with trough(u) >= T_des
            lo = min(0.0, desired_Nm)
            if lo + rt * math.log1p((predicted_Nm - lo) / rt) < desired_Nm:
                y = _y_minus_log_root(1.0 + (predicted_Nm - desired_Nm) / rt)
                u = max(u, min(predicted_Nm - rt * (y - 1.0), desired_Nm))
    return min(max(u, 0.0), max_Nm)


class BrakeActuator:
    """The brake chain (dead time, rate limit, first-order lag) for a batch of egos.

    Parameters
    ----------
    dead_time_s : Td [s], >= 0, rounded to whole steps
    rate_limit_Nmps : r [N m/s], >= 0 (0: no limit)
    lag_s : tau [s], >= 0 (0: no lag)
    n : batch size
    step_s : ego step h [s], > 0

    State (updated in place by the ego kernel): :attr:`state`, one record per vehicle
    (:data:`BRAKE_STATE_DTYPE`), with the views ``torque_Nm`` (n, 2) applied torque, ``held_Nm``
    (n, 2) the lag's input u, ``pred_torque_Nm``, ``pred_held_Nm`` (n, 2) their prediction once
    the dead time has passed; ``buffer_Nm`` (n, N, 2) the commands in the dead time; ``count``
    the steps taken (the ring index).
    """

    torque_Nm = FieldView("torque_Nm", "(n, 2) applied torque [N m]")
    held_Nm = FieldView("held_Nm", "(n, 2) the lag's input u [N m]")
    pred_torque_Nm = FieldView("pred_torque_Nm", "(n, 2) T once every buffered command has acted [N m]")
    pred_held_Nm = FieldView("pred_held_Nm", "(n, 2) u then [N m]")

    def __init__(self, dead_time_s: float, rate_limit_Nmps: float, lag_s: float, n: int, step_s: float) -> None:
        for name, val in (("dead_time_s", dead_time_s), ("rate_limit_Nmps", rate_limit_Nmps)):
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"BrakeActuator {name} = {val!r} is out of range: allowed 0.0 <= {name}")
        self.lag = BrakeLag(lag_s, n, step_s)
        self.step_s = float(step_s)
        self.dead_steps = dead_steps_of(dead_time_s, step_s)
        self.rate_step_Nm = float(rate_limit_Nmps) * self.step_s
        self.state = np.zeros(n, dtype=BRAKE_STATE_DTYPE)
        self.lag.torque_Nm = self.torque_Nm  # the chain's lag works on the chain's torque
        self.buffer_Nm = np.zeros((n, max(self.dead_steps, 1), 2))
        self.count = 0

    @property
    def lag_gain(self) -> float:
        return self.lag.gain

    def apply(self, command_Nm: np.ndarray) -> np.ndarray:
        """Advance one ego step with ``command_Nm`` (n, 2); return the applied torque (n, 2) [N m] (a copy)."""
        cmd = np.asarray(command_Nm, dtype=float)
        _apply_batch(
            cmd,
            self.count % max(self.dead_steps, 1),
            self.dead_steps,
            self.rate_step_Nm,
            self.lag.gain,
            self.buffer_Nm,
            self.state,
        )
        self.count += 1
        return self.torque_Nm.copy()


@njit(cache=True)
def _apply_batch(cmd, slot, dead_steps, rate_step, gain, buf, chain):
    for i in range(cmd.shape[0]):
        for axle in range(2):
            actuator_one(i, axle, cmd[i, axle], slot, dead_steps, rate_step, gain, buf, chain)
