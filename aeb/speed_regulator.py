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
vehicle by the batch kernels; :class:`SpeedRegulator` keeps its state in numpy arrays
that those kernels update in place, and its methods are batch wrappers.
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .numerics import fmax, fmin, vec
from .params import PIDParams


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
def pid_torque_one(
    i,
    desired_speed_mps,
    speed_mps,
    active,
    torque_limit_Nm,
    dt,
    kp,
    ki,
    kd,
    filter_N,
    integral,
    derivative,
    prev_error,
    was_active,
):
    """Eq. (2.2.1.2.2)-(2.2.1.2.3) for vehicle ``i``: total torque [N m], 0 when inactive.

    Updates the PID state arrays at ``i`` (integral [m], filtered derivative [N m],
    previous error [m/s], isActive): bumpless start on switch-on, backward-Euler
    derivative filter, conditional integration (no wind-up while saturated).
    """
    if not active:
        was_active[i] = False
        return 0.0
    e = desired_speed_mps - speed_mps  # eq. (2.2.1.2.2)
    if not was_active[i]:  # bumpless start
        integral[i] = 0.0
        derivative[i] = 0.0
        prev_error[i] = e
    derivative[i] = (derivative[i] + kd * filter_N * (e - prev_error[i])) / (1.0 + filter_N * dt)
    integral_new = integral[i] + e * dt
    raw = kp * e + ki * integral_new + derivative[i]  # eq. (2.2.1.2.3)
    out = fmin(fmax(raw, -torque_limit_Nm), torque_limit_Nm)
    # conditional integration: keep the new integral only while not saturated
    if out == raw:
        integral[i] = integral_new
    prev_error[i] = e
    was_active[i] = True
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
def _pid_batch(desired, speed, active, limit, dt, kp, ki, kd, filter_N, integral, derivative, prev_error, was_active):
    out = np.empty(speed.shape[0])
    for i in range(speed.shape[0]):
        out[i] = pid_torque_one(
            i,
            desired[i],
            speed[i],
            active[i],
            limit[i],
            dt,
            kp,
            ki,
            kd,
            filter_N,
            integral,
            derivative,
            prev_error,
            was_active,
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

    def __init__(self, params: PIDParams, initial_speed_mps: np.ndarray) -> None:
        self.params = params
        v0 = np.atleast_1d(np.asarray(initial_speed_mps, dtype=float))
        self.desired_speed_mps = v0.copy()
        self.integral = np.zeros_like(v0)  # int e dt [m]
        self.derivative = np.zeros_like(v0)  # filtered kd de/dt [N m]
        self.prev_error = np.zeros_like(v0)  # [m/s]
        self.active = np.zeros(v0.shape, dtype=bool)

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
            self.desired_speed_mps,
            vec(speed_mps, n),
            vec(active, n, bool),
            vec(torque_limit_Nm, n),
            float(dt),
            p.kp,
            p.ki,
            p.kd,
            p.filter_N,
            self.integral,
            self.derivative,
            self.prev_error,
            self.active,
        )

    @property
    def n(self) -> int:
        """Batch size."""
        return self.desired_speed_mps.shape[0]


def load_allocation(normal_load_N: np.ndarray) -> np.ndarray:
    """K of eq. (2.2.1.2.4): each axle's share of the total normal load, (n, 2)."""
    return _shares_batch(np.ascontiguousarray(normal_load_N, dtype=float))
