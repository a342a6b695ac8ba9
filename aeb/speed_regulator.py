"""PID speed regulator, eq. (2.2.1.2.1)-(2.2.1.2.5).

Between emergency phases the ego holds the speed it had been asked to slow to:

    V_desired(t) = V(0) + int_0^t a_desired dt'                     eq. (2.2.1.2.1)
    e(t) = V_desired(t) - V(t)                                      eq. (2.2.1.2.2)
    T_drv = K * sat(kp e + ki int e dt + kd N s/(s + N) e)          eq. (2.2.1.2.3)
    K = [F_fz, F_rz] / (F_fz + F_rz)                                eq. (2.2.1.2.4)
    T_drv = [T_drv,f, T_drv,r]                                      eq. (2.2.1.2.5)

The derivative term is the filtered derivative kd N s / (s + N) (the paper's
``kd de/dt N/(1 + N int dt')`` is Simulink's form of it), discretised by backward
Euler. ``sat`` clips the total torque to the adhesion limit mu m g R and the
actuators; the integrator does not wind up while the output is saturated
(conditional integration). The regulator is reset whenever it is switched on
(Algorithm 3's isActive = 1 after a phase of 0), so an emergency phase leaves no
stale integral behind.

Sign convention: positive torque drives, negative torque brakes; the caller splits
it into drive and brake torque per axle.

The equations are compiled scalar functions (:func:`desired_speed_step`,
:func:`driver_desired_speed`, :func:`pid_torque_one`, :func:`load_shares`) called per
vehicle by the batch kernels; :class:`SpeedRegulator` keeps its state in one record per
vehicle (:data:`PID_STATE_DTYPE`) that those kernels update in place, and its methods are
batch wrappers.
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .numerics import FieldView, fmax, fmin, vec
from .params import PIDParams


#: The regulator's state per vehicle (one record each, updated in place by the kernels).
PID_STATE_FIELDS: tuple[tuple[str, str, type], ...] = (
    ("desired_speed_mps", "V_desired of eq. (2.2.1.2.1) [m/s]", np.float64),
    ("integral_m", "int e dt [m]", np.float64),
    ("derivative_Nm", "the filtered kd de/dt [N m]", np.float64),
    ("prev_error_mps", "e at the last sample [m/s]", np.float64),
    ("active", "Algorithm 3's isActive at the last sample", np.bool_),
)
PID_STATE_DTYPE = np.dtype([(name, kind) for name, _, kind in PID_STATE_FIELDS])


def pid_state(initial_speed_mps) -> np.ndarray:
    """Fresh regulator records (:data:`PID_STATE_DTYPE`) holding V(0) = ``initial_speed_mps`` [m/s], switched off."""
    v0 = np.atleast_1d(np.asarray(initial_speed_mps, dtype=float))
    st = np.zeros(v0.shape[0], dtype=PID_STATE_DTYPE)
    st["desired_speed_mps"] = v0
    return st


@njit(cache=True)
def desired_speed_step(desired_speed_mps, target_decel_mps2, dt):
    """Eq. (2.2.1.2.1): V_desired -= |a_desired| dt, never below zero (scalars or arrays)."""
    return np.maximum(desired_speed_mps - target_decel_mps2 * dt, 0.0)


@njit(cache=True)
def driver_desired_speed(desired_speed_mps, driver_speed_mps, braking, resume_accel_mps2, dt):
    """One vehicle's desired speed after a driver command (see :meth:`SpeedRegulator.track_driver`)."""
    if np.isfinite(driver_speed_mps) and not braking:
        capped = fmin(driver_speed_mps, desired_speed_mps + resume_accel_mps2 * dt)
        return fmax(capped, 0.0)
    return desired_speed_mps


@njit(cache=True, inline="always")  # array arguments: inlined, no call and refcount cost
def pid_torque_one(i, desired_speed_mps, speed_mps, active, torque_limit_Nm, dt, kp, ki, kd, filter_N, state):
    """Eq. (2.2.1.2.2)-(2.2.1.2.3) for vehicle ``i``: total torque [N m], 0 when inactive.

    Updates the record ``state[i]`` (:data:`PID_STATE_DTYPE`: integral, filtered derivative,
    previous error, isActive): bumpless start on switch-on, backward-Euler derivative
    filter, conditional integration (no wind-up while saturated).
    """
    s = state[i]
    if not active:
        s.active = False
        return 0.0
    e = desired_speed_mps - speed_mps  # eq. (2.2.1.2.2)
    if not s.active:  # bumpless start
        s.integral_m = 0.0
        s.derivative_Nm = 0.0
        s.prev_error_mps = e
    s.derivative_Nm = (s.derivative_Nm + kd * filter_N * (e - s.prev_error_mps)) / (1.0 + filter_N * dt)
    integral_new = s.integral_m + e * dt
    raw = kp * e + ki * integral_new + s.derivative_Nm  # eq. (2.2.1.2.3)
    out = fmin(fmax(raw, -torque_limit_Nm), torque_limit_Nm)
    # conditional integration: keep the new integral only while not saturated
    if out == raw:
        s.integral_m = integral_new
    s.prev_error_mps = e
    s.active = True
    return out


@njit(cache=True)
def load_shares(fz_f, fz_r):
    """K of eq. (2.2.1.2.4): each axle's share of the total normal load, (front, rear)."""
    total = fz_f + fz_r
    return fz_f / total, fz_r / total


@njit(cache=True)
def _driver_batch(desired, driver, braking, resume, dt):
    out = desired.copy()
    for i in range(out.shape[0]):
        out[i] = driver_desired_speed(desired[i], driver[i], braking[i], resume, dt)
    return out


@njit(cache=True)
def _pid_batch(speed, active, limit, dt, kp, ki, kd, filter_N, state):
    out = np.empty(speed.shape[0])
    for i in range(speed.shape[0]):
        out[i] = pid_torque_one(
            i, state[i].desired_speed_mps, speed[i], active[i], limit[i], dt, kp, ki, kd, filter_N, state
        )
    return out


@njit(cache=True)
def _shares_batch(fz):
    out = np.empty_like(fz)
    for i in range(fz.shape[0]):
        out[i, 0], out[i, 1] = load_shares(fz[i, 0], fz[i, 1])
    return out


class SpeedRegulator:
    """Batch PID speed regulator with its desired-speed integrator.

    Parameters
    ----------
    params : gains and derivative filter
    initial_speed_mps : (n,) V(0) of eq. (2.2.1.2.1) [m/s]
    """

    desired_speed_mps = FieldView("desired_speed_mps", "(n,) V_desired [m/s]")
    integral = FieldView("integral_m", "(n,) int e dt [m]")
    derivative = FieldView("derivative_Nm", "(n,) the filtered kd de/dt [N m]")
    prev_error = FieldView("prev_error_mps", "(n,) the last error [m/s]")
    active = FieldView("active", "(n,) bool, isActive at the last sample")

    def __init__(self, params: PIDParams, initial_speed_mps: np.ndarray) -> None:
        self.params = params
        self.state = pid_state(initial_speed_mps)  # records of PID_STATE_DTYPE, updated in place

    def integrate_desired_speed(self, target_decel_mps2: np.ndarray, dt: float) -> None:
        """Eq. (2.2.1.2.1): V_desired -= |a_desired| dt, never below zero."""
        self.desired_speed_mps = desired_speed_step(self.desired_speed_mps, vec(target_decel_mps2, self.n), float(dt))

    def track_driver(self, driver_speed_mps: np.ndarray, braking: np.ndarray, dt: float) -> None:
        """Follow a driver's speed command outside AEB braking (not in the paper).

        In traffic runs a driver model (SUMO's car-following model for the ego) says which
        speed it wants. Where the command is finite and the AEB is not braking, the desired
        speed becomes the command, rising no faster than ``resume_accel_mps2`` after an
        intervention; NaN commands leave eq. (2.2.1.2.1) alone (the paper's case).
        """
        n = self.n
        self.desired_speed_mps = _driver_batch(
            self.desired_speed_mps,
            vec(driver_speed_mps, n),
            vec(braking, n, bool),
            self.params.resume_accel_mps2,
            float(dt),
        )

    def torque(self, speed_mps: np.ndarray, active: np.ndarray, torque_limit_Nm: np.ndarray, dt: float) -> np.ndarray:
        """Total wheel torque [N m] (n,), zero where inactive.

        Parameters
        ----------
        speed_mps : (n,) actual speed [m/s]
        active : (n,) bool, Algorithm 3's isActive
        torque_limit_Nm : (n,) saturation |T| <= limit [N m]
        dt : sample time [s]
        """
        p = self.params
        n = self.n
        return _pid_batch(
            vec(speed_mps, n),
            vec(active, n, bool),
            vec(torque_limit_Nm, n),
            float(dt),
            p.kp,
            p.ki,
            p.kd,
            p.filter_N,
            self.state,
        )

    @property
    def n(self) -> int:
        """Batch size."""
        return self.state.shape[0]


def load_allocation(normal_load_N: np.ndarray) -> np.ndarray:
    """K of eq. (2.2.1.2.4): each axle's share of the total normal load, (n, 2)."""
    return _shares_batch(np.ascontiguousarray(normal_load_N, dtype=float))
