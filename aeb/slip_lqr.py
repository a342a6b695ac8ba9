"""Gain-scheduled LQR for trajectory stabilisation in emergency braking, eq. (2.2.3.1)-(2.2.3.15).

Design model, per axle i (the paper's approximation: each axle carries its own
share m_i of the mass; our signs, brake torque T >= 0), eq. (2.2.3.2):

    dV/dt = -g mu(lambda),      I d omega/dt = m_i g mu(lambda) R - T,    lambda = 1 - omega R / V

Reference trajectory for a constant target slip lambda_ref, eq. (2.2.3.3)-(2.2.3.5):

    dV_ref/dt = -g mu(lambda_ref),      omega_ref = V_ref (1 - lambda_ref) / R
    T_ref = m_i g mu(lambda_ref) R - I d omega_ref/dt
    m_i = m l_r / L + m (g mu(lambda_ref) / g) h / L  (front),  m l_f / L - ...  (rear)

(The paper's (2.2.3.4) omits the 1/R and its (2.2.3.5) writes l_i for the static
share; we use the physically consistent forms.) Linearised about the reference,
eq. (2.2.3.7)-(2.2.3.8), with mu' = d mu / d lambda at lambda_ref:

    A = g mu' [[-(1-lambda)/V, R/V], [(m_i R/I)(1-lambda)/V, -(m_i R/I) R/V]],
    B = [0, -1/I]^T,    C = [(1-lambda)/V, -R/V]

and T = T_ref - K (x - x_ref), eq. (2.2.3.11)-(2.2.3.12), with K = R^-1 B^T P from the
continuous Riccati equation (2.2.3.13)-(2.2.3.14), solved by ``control.lqr``.

Schedule. A depends on (V_ref, lambda_ref) and the axle, so K is computed once, on a
grid of reference speeds and slips for both axles, when the controller is built,
and interpolated bilinearly at run time: no Riccati solve per step.

At the friction peak mu'(lambda*) = 0, so A = 0 and the speed cannot be influenced:
(A, B) is not stabilisable and the Riccati equation has no solution. A target at or
near the peak is therefore linearised at ``max_design_slip_fraction * lambda*``
(0.95 by default), while the feed-forward T_ref and the reference trajectory use the
true target. This is one source of the LQR's slip error, as the paper says of its
"approximation model".
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .numerics import FieldView, as_float, fmax, fmin
from .params import LQRParams, TyreParams, VehicleParams
from .tyre import friction, friction_of, friction_slope


@njit(cache=True)
def axle_masses_of(mu_ref, m, lf, lr, hc, L):
    """m_i of eq. (2.2.3.5), (front, rear) [kg], at the reference deceleration g*mu_ref (scalars or arrays)."""
    shift = m * mu_ref * hc / L
    return m * lr / L + shift, m * lf / L - shift


@njit(cache=True, inline="always")  # array arguments: inlined, no call and refcount cost
def gain_of(gains, slips, speeds, axle, slip, speed_mps):
    """Bilinear interpolation of the scheduled K = (dT/dV, dT/domega) of one axle at (slip, speed)."""
    s = fmin(fmax(slip, slips[0]), slips[-1])
    v = fmin(fmax(speed_mps, speeds[0]), speeds[-1])
    js = min(max(np.searchsorted(slips, s) - 1, 0), slips.size - 2)
    kv = min(max(np.searchsorted(speeds, v) - 1, 0), speeds.size - 2)
    ws = (s - slips[js]) / (slips[js + 1] - slips[js])
    wv = (v - speeds[kv]) / (speeds[kv + 1] - speeds[kv])
    k0 = (
        (1 - ws) * (1 - wv) * gains[axle, js, kv, 0]
        + ws * (1 - wv) * gains[axle, js + 1, kv, 0]
        + (1 - ws) * wv * gains[axle, js, kv + 1, 0]
        + ws * wv * gains[axle, js + 1, kv + 1, 0]
    )
    k1 = (
        (1 - ws) * (1 - wv) * gains[axle, js, kv, 1]
        + ws * (1 - wv) * gains[axle, js + 1, kv, 1]
        + (1 - ws) * wv * gains[axle, js, kv + 1, 1]
        + ws * wv * gains[axle, js + 1, kv + 1, 1]
    )
    return k0, k1


#: The LQR's state per vehicle (one record each, updated in place by the kernels).
LQR_STATE_DTYPE = np.dtype(
    [
        ("speed_ref_mps", np.float64, (2,)),  # V_ref of eq. (2.2.3.3) per axle (front, rear) [m/s]
        ("engaged", np.bool_),  # a reference trajectory is running
    ]
)


@njit(cache=True, inline="always")  # array arguments: inlined, no call and refcount cost
def lqr_torque_one(
    i,
    speed_mps,
    wf,
    wr,
    slip_ref_f,
    slip_ref_r,
    active,
    dt,
    state,
    gains,
    slips,
    speeds,
    max_design_slip,
    B,
    C,
    D,
    m,
    lf,
    lr,
    hc,
    L,
    R,
    J,
    g,
):
    """Brake torque (front, rear) [N m] of vehicle ``i``, zero when inactive, eq. (2.2.3.3)-(2.2.3.12).

    Updates the record ``state[i]`` (:data:`LQR_STATE_DTYPE`: the reference speeds and
    whether they run): a reference trajectory starts at the measured speed when the
    vehicle becomes active, then decelerates at g mu(lambda_ref), never below standstill.
    """
    s = state[i]
    speed_ref = s.speed_ref_mps
    if not active:
        s.engaged = False
        return 0.0, 0.0
    if not s.engaged:
        speed_ref[0] = speed_mps
        speed_ref[1] = speed_mps
    s.engaged = True
    mu_f = friction_of(slip_ref_f, B, C, D)
    mu_r = friction_of(slip_ref_r, B, C, D)
    m_f, m_r = axle_masses_of((mu_f + mu_r) / 2.0, m, lf, lr, hc, L)  # eq. (2.2.3.5)
    tf = 0.0
    tr = 0.0
    for axle in range(2):
        lam = slip_ref_f if axle == 0 else slip_ref_r
        mu = mu_f if axle == 0 else mu_r
        m_i = m_f if axle == 0 else m_r
        w = wf if axle == 0 else wr
        v_ref = speed_ref[axle]
        w_ref = v_ref * (1.0 - lam) / R  # eq. (2.2.3.4)
        dv_ref = -g * mu  # eq. (2.2.3.3)
        t_ref = m_i * g * mu * R - J * dv_ref * (1.0 - lam) / R  # eq. (2.2.3.5)
        k0, k1 = gain_of(gains, slips, speeds, axle, fmin(lam, max_design_slip), v_ref)
        torque = t_ref - (k0 * (speed_mps - v_ref) + k1 * (w - w_ref))  # eq. (2.2.3.11)-(2.2.3.12)
        # advance the reference to the next sample (it never goes below standstill)
        speed_ref[axle] = fmax(v_ref + dv_ref * dt, 0.0)
        if axle == 0:
            tf = torque
        else:
            tr = torque
    return tf, tr


@njit(cache=True, inline="always")
def restart_reference(i, state, speed_mps):
    """Put the reference speeds of vehicle ``i`` back on the measured speed [m/s].

    With a lagged brake (:mod:`aeb.actuator`) the car cannot follow the reference
    trajectory of eq. (2.2.3.3) while the brake is still building up; a reference
    started at the first sample would run ahead by the build-up's lost speed, and the
    speed feedback of eq. (2.2.3.11) would then hold the slip above its target for the
    rest of the stop. The ego kernel calls this at every sample at which the brake is
    commanded at its limit (still building up), so the trajectory starts, at the
    measured speed, when the brake has caught up.
    """
    state[i].speed_ref_mps[0] = speed_mps
    state[i].speed_ref_mps[1] = speed_mps


@njit(cache=True)
def _gain_batch(gains, slips, speeds, slip, speed):
    n = slip.shape[0]
    out = np.empty((n, 2, 2))
    for i in range(n):
        for axle in range(2):
            out[i, axle, 0], out[i, axle, 1] = gain_of(gains, slips, speeds, axle, slip[i, axle], speed[i, axle])
    return out


@njit(cache=True)
def _lqr_batch(
    speed,
    w,
    slip_ref,
    active,
    dt,
    state,
    gains,
    slips,
    speeds,
    max_design_slip,
    B,
    C,
    D,
    m,
    lf,
    lr,
    hc,
    L,
    R,
    J,
    g,
):
    n = speed.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0], out[i, 1] = lqr_torque_one(
            i,
            speed[i],
            w[i, 0],
            w[i, 1],
            slip_ref[i, 0],
            slip_ref[i, 1],
            active[i],
            dt,
            state,
            gains,
            slips,
            speeds,
            max_design_slip,
            B,
            C,
            D,
            m,
            lf,
            lr,
            hc,
            L,
            R,
            J,
            g,
        )
    return out


def axle_mass_kg(mu_ref, vehicle: VehicleParams) -> np.ndarray:
    """m_i of eq. (2.2.3.5): axle load / g at the reference deceleration g*mu_ref, shape (..., 2)."""
    p = vehicle
    front, rear = axle_masses_of(as_float(mu_ref), p.mass_kg, p.lf_m, p.lr_m, p.h_m, p.wheelbase_m)
    return np.stack([front, rear], axis=-1)


def linearisation(
    speed_mps: float, slip: float, axle_mass: float, vehicle: VehicleParams, tyre: TyreParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, C of eq. (2.2.3.7)-(2.2.3.8) about (V_ref, lambda_ref) for one axle."""
    R, J, g = vehicle.wheel_radius_m, vehicle.wheel_inertia_kgm2, vehicle.g_mps2
    V = speed_mps
    c = np.array([(1.0 - slip) / V, -R / V])  # eq. (2.2.3.8): d lambda / d[V, omega]
    dmu = float(friction_slope(slip, tyre))
    A = g * dmu * np.outer([-1.0, axle_mass * R / J], c)  # eq. (2.2.3.7), rank one
    B = np.array([[0.0], [-1.0 / J]])
    return A, B, c[None, :]


def lqr_gain(
    speed_mps: float, slip: float, axle_mass: float, vehicle: VehicleParams, tyre: TyreParams, params: LQRParams
) -> np.ndarray:
    """K (1 x 2) from ``control.lqr`` at one schedule point, eq. (2.2.3.13)-(2.2.3.15)."""
    import control  # imported here: it takes about 2 s, and only the LQR needs it

    A, B, C = linearisation(speed_mps, slip, axle_mass, vehicle, tyre)
    Q = params.q_slip * np.outer(C[0], C[0]) + np.diag([params.q_speed, params.q_omega])
    K, _, _ = control.lqr(A, B, Q, np.array([[params.r_torque]]))
    return np.asarray(K)


class GainSchedule:
    """LQR gains on a (axle, slip, speed) grid, interpolated bilinearly.

    Attributes
    ----------
    slips : (ns,) design slips [-]
    speeds_mps : (nv,) design speeds [m/s]
    gains : (2, ns, nv, 2) K per axle, slip, speed: [dT/dV, dT/domega]
    """

    def __init__(self, vehicle: VehicleParams, tyre: TyreParams, params: LQRParams) -> None:
        self.vehicle, self.tyre, self.params = vehicle, tyre, params
        peak = tyre.peak_slip
        self.max_design_slip = params.max_design_slip_fraction * peak
        self.slips = np.array(params.schedule_slip_fractions) * peak
        self.slips = np.minimum(self.slips, self.max_design_slip)
        self.slips = np.unique(self.slips)
        self.speeds_mps = np.array(params.schedule_speeds_mps, dtype=float)
        self.gains = np.empty((2, self.slips.size, self.speeds_mps.size, 2))
        for j, lam in enumerate(self.slips):
            masses = axle_mass_kg(float(friction(lam, tyre)), vehicle)
            for axle in (0, 1):
                for k, v in enumerate(self.speeds_mps):
                    self.gains[axle, j, k] = lqr_gain(v, lam, masses[axle], vehicle, tyre, params)[0]

    @classmethod
    def from_arrays(cls, vehicle: VehicleParams, tyre: TyreParams, params: LQRParams, arrays: dict) -> "GainSchedule":
        """A schedule of these parameters from the arrays of :meth:`arrays` (made earlier, e.g. read
        from a file), without solving anything: the caller vouches that they belong to the parameters."""
        sch = cls.__new__(cls)
        sch.vehicle, sch.tyre, sch.params = vehicle, tyre, params
        sch.max_design_slip = float(arrays["max_design_slip"])
        sch.slips = np.array(arrays["slips"], dtype=float)
        sch.speeds_mps = np.array(arrays["speeds_mps"], dtype=float)
        sch.gains = np.array(arrays["gains"], dtype=float)
        if sch.gains.shape != (2, sch.slips.size, sch.speeds_mps.size, 2):
            raise ValueError(
                f"gains of shape {sch.gains.shape} do not fit {sch.slips.size} slips and {sch.speeds_mps.size} speeds"
            )
        return sch

    def arrays(self) -> dict[str, np.ndarray]:
        """What :meth:`from_arrays` needs: gains, slips, speeds_mps, max_design_slip."""
        return {
            "gains": self.gains,
            "slips": self.slips,
            "speeds_mps": self.speeds_mps,
            "max_design_slip": np.array(self.max_design_slip),
        }

    def gain(self, slip: np.ndarray, speed_mps: np.ndarray) -> np.ndarray:
        """Interpolated K, shape (n, 2 axles, 2), for design slips (n, 2) and speeds (n, 2)."""
        slip = np.ascontiguousarray(slip, dtype=float)
        speed = np.broadcast_to(np.asarray(speed_mps, dtype=float), slip.shape).copy()
        return _gain_batch(self.gains, self.slips, self.speeds_mps, slip, speed)


class ScheduledLQRSlipControl:
    """Batch gain-scheduled LQR with its reference trajectories.

    Parameters
    ----------
    schedule : precomputed gains (share one between many controllers)
    vehicle, tyre : the controller's model (its tyre is its friction estimate)
    n : batch size
    """

    speed_ref_mps = FieldView("speed_ref_mps", "(n, 2) V_ref per axle [m/s]")
    engaged = FieldView("engaged", "(n,) bool, a reference trajectory runs")

    def __init__(self, schedule: GainSchedule, vehicle: VehicleParams, tyre: TyreParams, n: int) -> None:
        self.schedule = schedule
        self.vehicle = vehicle
        self.tyre = tyre
        self.state = np.zeros(n, dtype=LQR_STATE_DTYPE)  # records, updated in place

    def torque(
        self, speed_mps: np.ndarray, wheel_speed_radps: np.ndarray, slip_ref: np.ndarray, active: np.ndarray, dt: float
    ) -> np.ndarray:
        """Brake torque per axle [N m] (n, 2) for the active vehicles (zero elsewhere).

        A reference trajectory starts at the measured speed when a vehicle becomes
        active and then decelerates at g mu(lambda_ref), eq. (2.2.3.3).
        """
        n = self.state.shape[0]
        return _lqr_batch(
            np.broadcast_to(np.asarray(speed_mps, dtype=float), (n,)).copy(),
            np.ascontiguousarray(wheel_speed_radps, dtype=float),
            np.broadcast_to(np.asarray(slip_ref, dtype=float), (n, 2)).copy(),
            np.broadcast_to(np.asarray(active, dtype=bool), (n,)).copy(),
            float(dt),
            self.state,
            *self.kernel_args(),
        )

    def kernel_args(self) -> tuple:
        """The schedule and model as the compiled kernels take them (after the state arguments)."""
        p, t, sch = self.vehicle, self.tyre, self.schedule
        return (
            sch.gains,
            sch.slips,
            sch.speeds_mps,
            float(sch.max_design_slip),
            t.B,
            t.C,
            t.D,
            p.mass_kg,
            p.lf_m,
            p.lr_m,
            p.h_m,
            p.wheelbase_m,
            p.wheel_radius_m,
            p.wheel_inertia_kgm2,
            p.g_mps2,
        )


#: The schedules of this process by (vehicle, tyre, weights); at most _MAX_SCHEDULES, oldest dropped.
_SCHEDULES: dict[tuple, GainSchedule] = {}
_MAX_SCHEDULES = 32


def gain_schedule(vehicle: VehicleParams, tyre: TyreParams, params: LQRParams) -> GainSchedule:
    """The :class:`GainSchedule` for these (frozen, hashable) parameters, built once per process.

    Building one takes about 0.4 s (some 200 Riccati solves, plus about 1 s to import
    python-control the first time); runs that share the car, the assumed tyre and the
    weights (a Euro NCAP grid, a Monte Carlo batch) share it. The schedule is never
    modified after construction. One made elsewhere (read from a file by
    :mod:`cosim.gain_cache`) can be handed in with :func:`add_schedule`.
    """
    sch = held_schedule(vehicle, tyre, params)
    if sch is None:
        sch = add_schedule(GainSchedule(vehicle, tyre, params))
    return sch


def held_schedule(vehicle: VehicleParams, tyre: TyreParams, params: LQRParams) -> GainSchedule | None:
    """The schedule of these parameters if this process already holds it, else None (nothing is solved)."""
    return _SCHEDULES.get((vehicle, tyre, params))


def add_schedule(schedule: GainSchedule) -> GainSchedule:
    """Keep ``schedule`` as this process's schedule of its parameters (returned)."""
    key = (schedule.vehicle, schedule.tyre, schedule.params)
    _SCHEDULES.pop(key, None)
    while len(_SCHEDULES) >= _MAX_SCHEDULES:
        _SCHEDULES.pop(next(iter(_SCHEDULES)))
    _SCHEDULES[key] = schedule
    return schedule
