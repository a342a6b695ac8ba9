"""The ego plant: single-track longitudinal model with Pacejka tyres and load transfer.

Equations (paper section 2.1), for a batch of ``n`` independent vehicles at once
(a single vehicle is a batch of one). Axis 1 of every wheel array is [front, rear].

    m dV/dt = -(F_f + F_r)                           eq. (2.1.1)
    lambda_i = (V - omega_i R) / max(|V|, V_floor)    eq. (2.1.2), floored (below)
    mu_i = D sin(C atan(B lambda_i))                 eq. (2.1.3)
    F_fz = m g (l_r + h mu_r) / (l_f + l_r - h (mu_f - mu_r)),  F_rz = m g - F_fz
                                                     eq. (2.1.4)-(2.1.5)
    F_i = mu_i F_iz                                  eq. (2.1.6)
    I d omega_i/dt = F_i R - T_brake,i + T_drive,i    eq. (2.1.7)-(2.1.8)

Sign convention: braking slip and braking forces are positive (the paper writes the
same equations with SAE signs, where braking forces are negative; substituting
mu -> -mu in its (2.1.4) gives the form above). Brake torque ``T_brake >= 0`` is a
friction torque: it opposes rotation and can hold a wheel at omega = 0, never turn
it backwards (see :mod:`aeb.integrator`). The vehicle speed V never goes negative:
there is no reverse gear and no slope.

Low speed. Eq. (2.1.2) divides by |V|, which vanishes at standstill. The denominator
is floored at ``ModelParams.slip_speed_floor_mps`` (0.5 m/s): above the floor the model
is exactly the paper's; below it the tyre force becomes proportional to the sliding
speed V - omega R, a viscous-like friction that brings the car smoothly to rest. A
car with locked wheels then decays as dV/dt = -g B C D V / V_floor (time constant
1.6 ms), so the extra distance below the floor is micrometres. Once V is below
``rest_speed_mps`` with the wheels not turning faster than the road and no drive
torque, the state is set exactly to rest, where every force is zero: the car stays
at rest, never rolls backwards and never produces NaN or inf.

The equations are the scalar compiled functions :func:`slip_of`, :func:`front_load_of`,
:func:`tyre_forces_of` and :func:`acceleration_of`, called per vehicle by the batch
kernels (:mod:`aeb.ego`); :class:`Plant`'s array methods are wrappers over them.
(The integrator's residual, :mod:`aeb.integrator`, evaluates the same equations
together with their derivatives.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .numerics import fmax
from .params import ModelParams, TyreParams, VehicleParams, check_no_wheel_lift
from .tyre import friction_of


@njit(cache=True)
def slip_of(v, w, R, floor):
    """Practical slip (V - omega R) / max(|V|, V_floor), eq. (2.1.2), one wheel [-]."""
    return (v - w * R) / fmax(abs(v), floor)


@njit(cache=True)
def front_load_of(mu_f, mu_r, mg, lr, hc, L):
    """F_fz = m g (l_r + h mu_r) / (L - h (mu_f - mu_r)), eq. (2.1.4) [N]; F_rz = m g - F_fz (2.1.5)."""
    return mg * (lr + hc * mu_r) / (L - hc * (mu_f - mu_r))


@njit(cache=True)
def tyre_forces_of(v, wf, wr, R, floor, B, C, D, mg, lr, hc, L):
    """Eq. (2.1.2)-(2.1.6) for one vehicle: (slip_f, slip_r, mu_f, mu_r, F_fz, F_rz, F_f, F_r)."""
    lam_f = slip_of(v, wf, R, floor)
    lam_r = slip_of(v, wr, R, floor)
    mu_f = friction_of(lam_f, B, C, D)
    mu_r = friction_of(lam_r, B, C, D)
    fz_f = front_load_of(mu_f, mu_r, mg, lr, hc, L)
    fz_r = mg - fz_f
    return lam_f, lam_r, mu_f, mu_r, fz_f, fz_r, mu_f * fz_f, mu_r * fz_r  # eq. (2.1.6)


@njit(cache=True)
def acceleration_of(F_f, F_r, m):
    """dV/dt = -(F_f + F_r) / m, eq. (2.1.1) [m/s^2]."""
    return -(F_f + F_r) / m


@njit(cache=True)
def _slip_batch(v, w, R, floor):
    n = v.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = slip_of(v[i], w[i, 0], R, floor)
        out[i, 1] = slip_of(v[i], w[i, 1], R, floor)
    return out


@njit(cache=True)
def _loads_batch(mu, mg, lr, hc, L):
    n = mu.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = front_load_of(mu[i, 0], mu[i, 1], mg, lr, hc, L)
        out[i, 1] = mg - out[i, 0]
    return out


@njit(cache=True)
def _tyres_batch(v, w, R, floor, B, C, D, mg, lr, hc, L):
    n = v.shape[0]
    lam = np.empty((n, 2))
    mu = np.empty((n, 2))
    fz = np.empty((n, 2))
    force = np.empty((n, 2))
    for i in range(n):
        (lam[i, 0], lam[i, 1], mu[i, 0], mu[i, 1], fz[i, 0], fz[i, 1], force[i, 0], force[i, 1]) = tyre_forces_of(
            v[i], w[i, 0], w[i, 1], R, floor, B, C, D, mg, lr, hc, L
        )
    return lam, mu, fz, force


@dataclass
class EgoState:
    """State of a batch of ego vehicles (arrays, SI units).

    Attributes
    ----------
    position_m : (n,) front-bumper position along the road [m]
    speed_mps : (n,) longitudinal speed V >= 0 [m/s]
    wheel_speed_radps : (n, 2) front and rear equivalent wheel speeds omega >= 0 [rad/s]
    """

    position_m: np.ndarray
    speed_mps: np.ndarray
    wheel_speed_radps: np.ndarray

    @classmethod
    def rolling(cls, speed_mps, position_m=0.0, wheel_radius_m: float = 0.3) -> "EgoState":
        """Vehicles cruising with free-rolling wheels (zero slip) at ``speed_mps``."""
        v = np.atleast_1d(np.asarray(speed_mps, dtype=float)).copy()
        x = np.broadcast_to(np.asarray(position_m, dtype=float), v.shape).copy()
        w = np.repeat((v / wheel_radius_m)[:, None], 2, axis=1)
        return cls(x, v, w)

    @property
    def n(self) -> int:
        return self.speed_mps.shape[0]

    def copy(self) -> "EgoState":
        return EgoState(self.position_m.copy(), self.speed_mps.copy(), self.wheel_speed_radps.copy())


@dataclass
class TyreState:
    """Tyre quantities of a batch at one instant (arrays of shape (n, 2), SI)."""

    slip: np.ndarray  # lambda_i [-], eq. (2.1.2)
    mu: np.ndarray  # mu_i [-], eq. (2.1.3)
    normal_load_N: np.ndarray  # F_iz [N], eq. (2.1.4)-(2.1.5)
    force_N: np.ndarray  # F_i = mu_i F_iz [N], braking positive, eq. (2.1.6)


class Plant:
    """The ego vehicle's physics, composed from its parameter blocks (no controller inside).

    Parameters
    ----------
    vehicle, tyre, model : parameter blocks (Table 1 and the low-speed handling)
    """

    def __init__(self, vehicle: VehicleParams, tyre: TyreParams, model: ModelParams) -> None:
        check_no_wheel_lift(vehicle, tyre)
        self.vehicle = vehicle
        self.tyre = tyre
        self.model = model

    # -- eq. (2.1.2) ------------------------------------------------------------------
    def slip_denominator(self, speed_mps: np.ndarray) -> np.ndarray:
        """max(|V|, V_floor) [m/s], shape (n,)."""
        return np.maximum(np.abs(speed_mps), self.model.slip_speed_floor_mps)

    def slip(self, speed_mps: np.ndarray, wheel_speed_radps: np.ndarray) -> np.ndarray:
        """Practical slip lambda_i = (V - omega_i R) / max(|V|, V_floor), eq. (2.1.2), shape (n, 2)."""
        return _slip_batch(
            np.ascontiguousarray(speed_mps, dtype=float),
            np.ascontiguousarray(wheel_speed_radps, dtype=float),
            self.vehicle.wheel_radius_m,
            self.model.slip_speed_floor_mps,
        )

    # -- eq. (2.1.4)-(2.1.5) ----------------------------------------------------------
    def normal_loads(self, mu: np.ndarray) -> np.ndarray:
        """Axle loads with longitudinal load transfer, eq. (2.1.4)-(2.1.5) [N], shape (n, 2)."""
        p = self.vehicle
        return _loads_batch(np.ascontiguousarray(mu, dtype=float), p.mass_kg * p.g_mps2, p.lr_m, p.h_m, p.wheelbase_m)

    def tyres(self, speed_mps: np.ndarray, wheel_speed_radps: np.ndarray) -> TyreState:
        """Slip, friction, loads and forces for the given speeds, eq. (2.1.2)-(2.1.6)."""
        p, t = self.vehicle, self.tyre
        lam, mu, fz, force = _tyres_batch(
            np.ascontiguousarray(speed_mps, dtype=float),
            np.ascontiguousarray(wheel_speed_radps, dtype=float),
            p.wheel_radius_m,
            self.model.slip_speed_floor_mps,
            t.B,
            t.C,
            t.D,
            p.mass_kg * p.g_mps2,
            p.lr_m,
            p.h_m,
            p.wheelbase_m,
        )
        return TyreState(lam, mu, fz, force)

    def acceleration(self, force_N: np.ndarray) -> np.ndarray:
        """dV/dt = -(F_f + F_r) / m, eq. (2.1.1) [m/s^2], shape (n,)."""
        return acceleration_of(force_N[:, 0], force_N[:, 1], self.vehicle.mass_kg)
