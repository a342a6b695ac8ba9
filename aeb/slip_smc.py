"""Sliding-mode wheel-slip control, eq. (2.2.2.3)-(2.2.2.12).

Slip dynamics (our signs: brake torque T >= 0 raises the slip), eq. (2.2.2.3):

    d lambda/dt = R / (I V) (T - F R) + (1 - lambda) dV/dt / V

Sliding surface s = lambda - lambda_ref (2.2.2.4) with d lambda_ref/dt = 0 (2.2.2.5).
The equivalent control sets d lambda/dt = 0 in (2.2.2.3):

    T_eq = F R - I (1 - lambda) dV/dt / R

and the switching torque of eq. (2.2.2.12) pushes the state back to the surface:

    T_s(s) = (eta I V / R) * { -1 if s <= -1;  a s if |s| <= 1;  1 if s >= 1 }
    T = T_eq - T_s(s)                                        eq. (2.2.2.11)

(The paper's T = T_eq + T_s sign(s) is the same law in its sign convention, in
which braking torque is negative; its piecewise T_s already carries the sign of s.)
In the linear zone the closed loop is ds/dt = -eta a s, a first-order decay at the
rate eta*a, and the Lyapunov condition (2.2.2.8) holds with rate eta outside it.

F and dV/dt come from the controller's own tyre model evaluated at the measured slip
(the paper designs the SMC "in the actual non-linear vehicle model"); with a wrong
friction estimate the equivalent control is wrong and the switching term absorbs it.
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .params import SMCParams, VehicleParams


@njit(cache=True)
def switching_torque_of(s, speed_mps, eta, a, J, R):
    """T_s of eq. (2.2.2.12) for one axle [N m]."""
    gain = eta * J * speed_mps / R
    if s >= 1.0:
        shape = 1.0
    elif s <= -1.0:
        shape = -1.0
    else:
        shape = a * s
    return gain * shape


@njit(cache=True)
def smc_torque_of(slip, slip_ref, speed_mps, force_N, accel_mps2, eta, a, J, R):
    """Brake torque of one axle [N m], eq. (2.2.2.11), before actuator limits."""
    t_eq = force_N * R - J * (1.0 - slip) * accel_mps2 / R  # d lambda/dt = 0 in (2.2.2.3)
    s = slip - slip_ref  # eq. (2.2.2.4)
    return t_eq - switching_torque_of(s, speed_mps, eta, a, J, R)  # eq. (2.2.2.11)


@njit(cache=True)
def _switching_batch(s, speed, eta, a, J, R):
    out = np.empty_like(s)
    for i in range(s.shape[0]):
        for j in range(s.shape[1]):
            out[i, j] = switching_torque_of(s[i, j], speed[i], eta, a, J, R)
    return out


@njit(cache=True)
def _smc_batch(slip, slip_ref, speed, force, accel, eta, a, J, R):
    out = np.empty_like(slip)
    for i in range(slip.shape[0]):
        for j in range(2):
            out[i, j] = smc_torque_of(slip[i, j], slip_ref[i, j], speed[i], force[i, j], accel[i], eta, a, J, R)
    return out


def _c(x):
    return np.ascontiguousarray(x, dtype=float)


def switching_term(s: np.ndarray, speed_mps: np.ndarray, params: SMCParams, vehicle: VehicleParams) -> np.ndarray:
    """T_s of eq. (2.2.2.12) [N m], shape of ``s`` (n, 2); speed (n,) broadcast over the axle axis."""
    s = _c(s)
    speed = np.broadcast_to(_c(speed_mps), s.shape[:1]).copy()
    return _switching_batch(
        s, speed, float(params.eta), float(params.a), vehicle.wheel_inertia_kgm2, vehicle.wheel_radius_m
    )


def smc_brake_torque(
    slip: np.ndarray,
    slip_ref: np.ndarray,
    speed_mps: np.ndarray,
    force_N: np.ndarray,
    accel_mps2: np.ndarray,
    params: SMCParams,
    vehicle: VehicleParams,
) -> np.ndarray:
    """Brake torque per axle [N m], eq. (2.2.2.11), before actuator limits.

    Parameters
    ----------
    slip, slip_ref : (n, 2) measured and target slip [-]
    speed_mps : (n,) vehicle speed [m/s]
    force_N : (n, 2) tyre braking force per axle from the controller's model [N]
    accel_mps2 : (n,) dV/dt from the same model [m/s^2] (negative when braking)
    """
    slip = _c(slip)
    n = slip.shape[0]
    return _smc_batch(
        slip,
        np.broadcast_to(_c(slip_ref), slip.shape).copy(),
        np.broadcast_to(_c(speed_mps), (n,)).copy(),
        np.broadcast_to(_c(force_N), slip.shape).copy(),
        np.broadcast_to(_c(accel_mps2), (n,)).copy(),
        float(params.eta),
        float(params.a),
        vehicle.wheel_inertia_kgm2,
        vehicle.wheel_radius_m,
    )
