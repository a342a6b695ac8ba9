"""Fixed-step integration of the ego plant: backward Euler with damped Newton, brake stiction.

Why this scheme. The wheel-slip dynamics are stiff: the open-loop slip pole is about
-F_z mu'(lambda) R^2 / (I V), some -2e3 1/s at 30 m/s and -1.3e4 1/s at 4 m/s, and
larger still below the slip floor. An explicit scheme would need steps of 0.2 ms or
less near the end of a stop and its error changes stopping distances. Backward
(implicit) Euler is L-stable: the fast slip mode is damped at any step, so the step is
chosen for the slow dynamics and the controller's sample rate (1 ms by default). The
states V, omega_f, omega_r are solved together by Newton's method with the analytic
Jacobian (load transfer couples the axles), for the whole batch at once. The position
is a pure quadrature of V and uses the trapezoidal rule, exact for constant
deceleration, so the gap carries no first-order error.

Speed. The step runs in a numba-compiled kernel that loops over the batch with scalar
maths: per vehicle it costs about a microsecond, where the same Newton iteration in
numpy costs ~2 us per array operation at small batch sizes.

Brake stiction. A friction brake holds a wheel at rest if the torque needed to hold
it is within its capacity; it cannot spin it backwards. Each wheel is treated as a
complementarity condition inside the Newton iteration: a wheel whose iterate reaches
omega <= 0 while T_brake >= F R + T_drive + I omega_0 / h is locked (omega = 0 exactly);
otherwise it obeys eq. (2.1.7)-(2.1.8). V is projected on V >= 0 in the same way.

The torques are held constant over the step (zero-order hold), as a sampled controller
applies them.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .vehicle import EgoState, Plant, TyreState


#: The car as the Newton solve sees it (SI units): mass [kg], g [m/s^2], CG to rear axle ``lr``,
#: ``wheelbase`` and CG height ``h_cg`` [m], wheel radius ``R`` [m] and inertia ``J`` [kg m^2], the
#: magic formula's ``B``, ``C``, ``D``, the slip definition's speed floor and the snap-to-rest speed
#: [m/s]. Built by :func:`plant_model` from a :class:`~aeb.vehicle.Plant`, or in compiled code from
#: a vehicle's record (:func:`aeb.ego.plant_model_of`, the controller's own model in
#: :mod:`aeb.slip_predictor`).
PlantModel = namedtuple("PlantModel", "mass g lr wheelbase h_cg R J B C D slip_floor rest_speed")


def plant_model(plant: Plant) -> PlantModel:
    """The :data:`PlantModel` of ``plant`` (its vehicle, tyre and model settings)."""
    p, t, mp = plant.vehicle, plant.tyre, plant.model
    return PlantModel(
        float(p.mass_kg),
        float(p.g_mps2),
        float(p.lr_m),
        float(p.wheelbase_m),
        float(p.h_m),
        float(p.wheel_radius_m),
        float(p.wheel_inertia_kgm2),
        float(t.B),
        float(t.C),
        float(t.D),
        float(mp.slip_speed_floor_mps),
        float(mp.rest_speed_mps),
    )


@dataclass
class StepInfo:
    """Diagnostics of one integration step."""

    iterations: int
    converged: np.ndarray  # (n,) bool
    locked: np.ndarray  # (n, 2) bool: wheel held at rest by its brake


def backward_euler_step(
    plant: Plant,
    state: EgoState,
    brake_torque_Nm: np.ndarray,
    drive_torque_Nm: np.ndarray,
    h: float,
    *,
    guess: EgoState | None = None,
    max_iter: int = 25,
    tol_speed_mps: float = 1e-7,
) -> tuple[EgoState, StepInfo]:
    """Advance ``state`` by ``h`` seconds with torques held constant.

    Parameters
    ----------
    plant : the vehicle model
    state : state at the start of the step (not modified)
    brake_torque_Nm, drive_torque_Nm : (n, 2) torques per axle [N m], both >= 0
        (the caller clips them to the actuator limits)
    h : step [s]
    guess : optional first Newton iterate (e.g. the state extrapolated from the last
        step); by default the state at the start of the step
    tol_speed_mps : Newton stops once no update moves V or omega*R by more than this
        [m/s]; with quadratic convergence the remaining error is then far smaller

    Returns
    -------
    new_state, info
    """
    src = state if guess is None else guess
    v, w, iters, conv, locked = _backward_euler_kernel(
        state.speed_mps,
        state.wheel_speed_radps,
        src.speed_mps,
        src.wheel_speed_radps,
        np.ascontiguousarray(brake_torque_Nm, dtype=float),
        np.ascontiguousarray(drive_torque_Nm, dtype=float),
        float(h),
        plant_model(plant),
        int(max_iter),
        float(tol_speed_mps),
    )
    x = trapezoid_position(state.position_m, state.speed_mps, v, float(h))
    return EgoState(x, v, w), StepInfo(int(iters.max(initial=0)), conv, locked)


@njit(cache=True)
def _forces(v, wf, wr, m, g, lr, L, hc, R, B, C, D, floor):
    """Slip, friction, loads and forces of one vehicle at (V, omega_f, omega_r), eq. (2.1.2)-(2.1.6)."""
    mg = m * g
    den = max(v, floor)
    lam_f = (v - wf * R) / den  # eq. (2.1.2)
    lam_r = (v - wr * R) / den
    af = np.arctan(B * lam_f)
    ar = np.arctan(B * lam_r)
    muf = D * np.sin(C * af)  # eq. (2.1.3)
    mur = D * np.sin(C * ar)
    dn = L - hc * (muf - mur)
    ffz = mg * (lr + hc * mur) / dn  # eq. (2.1.4)
    frz = mg - ffz  # eq. (2.1.5)
    Ff = muf * ffz  # eq. (2.1.6)
    Fr = mur * frz
    return den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, Ff, Fr


@njit(cache=True)
def _residual_rows(v, wf, wr, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, R, J, Ff, Fr):
    """Backward-Euler residuals of eq. (2.1.1), (2.1.7)-(2.1.8) and the stiction test per wheel."""
    r0 = v - v0 + h / m * (Ff + Fr)  # eq. (2.1.1)
    r1 = wf - w0f - h / J * (Ff * R - tbf + tdf)  # eq. (2.1.7)
    r2 = wr - w0r - h / J * (Fr * R - tbr + tdr)  # eq. (2.1.8)
    # brake stiction: a wheel at rest whose brake can hold it stays at rest (row: omega = 0)
    lock_f = wf <= 0.0 and tbf >= Ff * R + tdf + J * w0f / h
    lock_r = wr <= 0.0 and tbr >= Fr * R + tdr + J * w0r / h
    if lock_f:
        r1 = wf
    if lock_r:
        r2 = wr
    return r0, r1, r2, lock_f, lock_r


@njit(cache=True)
def _merit(v, wf, wr, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, g, lr, L, hc, R, J, B, C, D, floor):
    """The line search's merit |r|^2 (omega rows scaled by R) at a trial point, without the Jacobian."""
    Ff, Fr = _forces(v, wf, wr, m, g, lr, L, hc, R, B, C, D, floor)[10:]
    r0, r1, r2, _, _ = _residual_rows(v, wf, wr, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, R, J, Ff, Fr)
    return r0 * r0 + (R * r1) ** 2 + (R * r2) ** 2


@njit(cache=True)
def _jacobian(
    v, wf, wr, h, m, hc, R, J, B, C, D, floor, den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, lock_f, lock_r
):
    """The Jacobian I - h df/dy of the backward-Euler residuals at (V, omega_f, omega_r), from that point's
    :func:`_forces` (``den`` ... ``frz``) and :func:`_residual_rows` (``lock_f``, ``lock_r``)."""
    dmuf = D * C * B * np.cos(C * af) / (1.0 + (B * lam_f) ** 2)
    dmur = D * C * B * np.cos(C * ar) / (1.0 + (B * lam_r) ** 2)
    # dF_i / dlambda_j (load transfer couples the axles)
    a_ff = (ffz + muf * ffz * hc / dn) * dmuf
    a_fr = (muf * frz * hc / dn) * dmur
    a_rf = (-mur * ffz * hc / dn) * dmuf
    a_rr = (frz - mur * frz * hc / dn) * dmur
    if v > floor:
        dlf_dv = wf * R / (den * den)
        dlr_dv = wr * R / (den * den)
    else:
        dlf_dv = 1.0 / den
        dlr_dv = 1.0 / den
    dl_dw = -R / den
    dFf_dv = a_ff * dlf_dv + a_fr * dlr_dv
    dFr_dv = a_rf * dlf_dv + a_rr * dlr_dv
    j00 = 1.0 + h / m * (dFf_dv + dFr_dv)
    j01 = h / m * (a_ff + a_rf) * dl_dw
    j02 = h / m * (a_fr + a_rr) * dl_dw
    j10 = -h * R / J * dFf_dv
    j11 = 1.0 - h * R / J * a_ff * dl_dw
    j12 = -h * R / J * a_fr * dl_dw
    j20 = -h * R / J * dFr_dv
    j21 = -h * R / J * a_rf * dl_dw
    j22 = 1.0 - h * R / J * a_rr * dl_dw
    if lock_f:
        j10, j11, j12 = 0.0, 1.0, 0.0
    if lock_r:
        j20, j21, j22 = 0.0, 0.0, 1.0
    return j00, j01, j02, j10, j11, j12, j20, j21, j22, dmuf, dmur


@njit(cache=True)
def residual(v, wf, wr, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, g, lr, L, hc, R, J, B, C, D, floor):
    """Backward-Euler residuals and Jacobian I - h df/dy of one vehicle at (V, omega_f, omega_r)."""
    den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, Ff, Fr = _forces(v, wf, wr, m, g, lr, L, hc, R, B, C, D, floor)
    r0, r1, r2, lock_f, lock_r = _residual_rows(v, wf, wr, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, R, J, Ff, Fr)
    j00, j01, j02, j10, j11, j12, j20, j21, j22, _, _ = _jacobian(
        v, wf, wr, h, m, hc, R, J, B, C, D, floor, den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, lock_f, lock_r
    )
    return r0, r1, r2, j00, j01, j02, j10, j11, j12, j20, j21, j22, lock_f, lock_r


@njit(cache=True)
def newton_solve(start, guess, brake, drive, h, car, max_iter, tol):
    """:func:`newton_solve_forces` without the forces: (V, omega_f, omega_r, iterations, converged, locked_f,
    locked_r, V_dynamics)."""
    out = newton_solve_forces(start, guess, brake, drive, h, car, max_iter, tol)
    return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7]


@njit(cache=True, inline="always")
def _extrapolated_forces(v, wf, wr, lam_f, lam_r, muf, mur, dmuf, dmur, car):
    """The forces at the end of a converged Newton step, (V, omega_f, omega_r), from those at its start
    (slips ``lam_*``, friction ``mu*`` and its slope ``dmu*`` = dmu/dlambda) to first order in the step,
    instead of a magic-formula evaluation there: the slips exactly, each mu by its slope (the error,
    |mu''| dlambda^2 / 2 with dlambda <= 3 tol / max(V, floor), is below 2e-10 at the 0.5 m/s slip floor
    and 2e-12 at 5 m/s for the friction presets, whose |mu''| <= 870), the loads and forces from those
    mu exactly as :func:`_forces` computes them. Returns (slip f, r, mu f, r, F_fz, F_rz, F_f, F_r)."""
    m, g, lr, L, hc, R = car.mass, car.g, car.lr, car.wheelbase, car.h_cg, car.R
    den = max(v, car.slip_floor)
    lam_f_new = (v - wf * R) / den  # eq. (2.1.2)
    lam_r_new = (v - wr * R) / den
    muf = muf + dmuf * (lam_f_new - lam_f)  # eq. (2.1.3), to first order
    mur = mur + dmur * (lam_r_new - lam_r)
    dn = L - hc * (muf - mur)
    ffz = m * g * (lr + hc * mur) / dn  # eq. (2.1.4)
    frz = m * g - ffz  # eq. (2.1.5)
    Ff = muf * ffz  # eq. (2.1.6)
    Fr = mur * frz
    return lam_f_new, lam_r_new, muf, mur, ffz, frz, Ff, Fr


@njit(cache=True, inline="always")
def _line_search(v, wf, wr, d0, d1, d2, merit, start, brake, drive, h, car):
    """Backtracking line search along the Newton step (d0, d1, d2) from (v, wf, wr), whose merit is
    ``merit``: the full step's residual is computed first (usually accepted), shorter trial steps are
    judged on the merit alone. Returns the accepted point, its :func:`_forces` and
    :func:`_residual_rows`, its merit, and ``stalled``: no step moves the point (it stays)."""
    v0, w0f, w0r = start
    tbf, tbr = brake
    tdf, tdr = drive
    m, g, lr, L, hc, R, J = car.mass, car.g, car.lr, car.wheelbase, car.h_cg, car.R, car.J
    B, C, D, floor = car.B, car.C, car.D, car.slip_floor
    alpha = 1.0
    v_new = max(v - d0, 0.0)
    wf_new = max(wf - d1, 0.0)
    wr_new = max(wr - d2, 0.0)
    fo = _forces(v_new, wf_new, wr_new, m, g, lr, L, hc, R, B, C, D, floor)
    rows = _residual_rows(v_new, wf_new, wr_new, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, R, J, fo[10], fo[11])
    merit_new = rows[0] * rows[0] + (R * rows[1]) ** 2 + (R * rows[2]) ** 2
    stalled = False
    if not (merit_new <= (1.0 - 1e-4 * alpha) * merit or merit_new == 0.0):
        for _ in range(29):
            alpha *= 0.5
            v_new = max(v - alpha * d0, 0.0)
            wf_new = max(wf - alpha * d1, 0.0)
            wr_new = max(wr - alpha * d2, 0.0)
            if v_new == v and wf_new == wf and wr_new == wr:
                # the step rounds to no move: so do all shorter ones (rounding is monotone),
                # and the current point fails the test at every remaining alpha
                stalled = True
                break
            merit_new = _merit(
                v_new, wf_new, wr_new, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, g, lr, L, hc, R, J, B, C, D, floor
            )
            if merit_new <= (1.0 - 1e-4 * alpha) * merit or merit_new == 0.0:
                break
        if stalled:  # stay: the current point's residual and Jacobian go on
            merit_new = merit
        else:
            fo = _forces(v_new, wf_new, wr_new, m, g, lr, L, hc, R, B, C, D, floor)
            rows = _residual_rows(v_new, wf_new, wr_new, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, R, J, fo[10], fo[11])
    return v_new, wf_new, wr_new, fo, rows, merit_new, stalled


@njit(cache=True)
def newton_solve_forces(start, guess, brake, drive, h, car, max_iter, tol):
    """Backward Euler + damped Newton for one vehicle ``car`` (a :data:`PlantModel`; compiled, scalar maths).

    Unknowns: V, omega_f, omega_r, from the ``start`` state (V [m/s], omega_f, omega_r [rad/s])
    and the first iterate ``guess`` (the same), under the ``brake`` and ``drive`` torques
    (front, rear) [N m] held over the step of ``h`` [s]; at most ``max_iter`` iterations to the
    tolerance ``tol`` [m/s]. The Newton step is damped by a backtracking line search on
    the residual norm (omega scaled by R): near the friction peak mu' -> 0 and a full
    Newton step from there can jump across the slip curve and cycle; the line search
    makes every accepted step reduce the error. A Newton step that moves V and omega R by
    no more than ``tol`` ends the iteration: it is taken in full, and the forces at its end
    are extrapolated to first order from the point it starts from (see the comment there),
    which saves one magic-formula evaluation per solve.

    The Jacobian at an accepted point is computed only when another iteration follows
    (the converged point's, which the iteration never uses, is not), from the forces
    its residual was computed with: the same numbers as :func:`residual` at that point.

    Returns (V, omega_f, omega_r, iterations, converged, locked_f, locked_r, V_dynamics):
    ``V_dynamics`` is the speed the equations give, before the snap to exact rest (below
    ``rest_speed``, see the module docstring); the vehicle's acceleration is judged on it, since
    removing the last millimetre per second is numerics, not a deceleration (at a 0.1 ms step it
    would read as 10 m/s^2 more than the friction allows).

    Also returned: ``forces_at`` = (V, omega_f, omega_r) of the last point whose forces were
    computed (the final iterate, before the snap to rest) and ``forces`` there, in the order of
    :func:`aeb.vehicle.tyre_forces_of` (slip f, r, mu f, r, F_fz, F_rz, F_f, F_r) and by the
    same expressions (mu extrapolated after a step within ``tol``, to within 2e-10): a caller
    whose next step starts at exactly that point can reuse them.
    """
    v0, w0f, w0r = start
    vg, wgf, wgr = guess
    tbf, tbr = brake
    tdf, tdr = drive
    m, g, lr, L, hc, R, J = car.mass, car.g, car.lr, car.wheelbase, car.h_cg, car.R, car.J
    B, C, D, floor, rest_speed = car.B, car.C, car.D, car.slip_floor, car.rest_speed
    v = max(vg, 0.0)
    wf = max(wgf, 0.0)
    wr = max(wgr, 0.0)
    den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, Ff, Fr = _forces(v, wf, wr, m, g, lr, L, hc, R, B, C, D, floor)
    fv, fwf, fwr = v, wf, wr  # where the forces above were computed
    r0, r1, r2, lock_f, lock_r = _residual_rows(v, wf, wr, v0, w0f, w0r, tbf, tbr, tdf, tdr, h, m, R, J, Ff, Fr)
    j00, j01, j02, j10, j11, j12, j20, j21, j22, dmuf, dmur = _jacobian(
        v, wf, wr, h, m, hc, R, J, B, C, D, floor, den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, lock_f, lock_r
    )
    merit = r0 * r0 + (R * r1) ** 2 + (R * r2) ** 2
    iters = 0
    conv = False
    for it in range(max_iter):
        # Newton direction: 3x3 solve by Cramer's rule
        c00 = j11 * j22 - j12 * j21
        c01 = j12 * j20 - j10 * j22
        c02 = j10 * j21 - j11 * j20
        det = j00 * c00 + j01 * c01 + j02 * c02
        d0 = (r0 * c00 + r1 * (j02 * j21 - j01 * j22) + r2 * (j01 * j12 - j02 * j11)) / det
        d1 = (r0 * c01 + r1 * (j00 * j22 - j02 * j20) + r2 * (j02 * j10 - j00 * j12)) / det
        d2 = (r0 * c02 + r1 * (j01 * j20 - j00 * j21) + r2 * (j00 * j11 - j01 * j10)) / det
        if (
            max(abs(d0), abs(d1) * R, abs(d2) * R) <= tol
            and not lock_f
            and not lock_r
            and v - d0 > 0.0
            and wf - d1 > 0.0
            and wr - d2 > 0.0
        ):
            # Converged: the full step moves V and omega R by no more than tol. It is taken without the
            # line search (a step this short always passes it), its forces extrapolated to first order
            v, wf, wr = v - d0, wf - d1, wr - d2
            lam_f, lam_r, muf, mur, ffz, frz, Ff, Fr = _extrapolated_forces(
                v, wf, wr, lam_f, lam_r, muf, mur, dmuf, dmur, car
            )
            fv, fwf, fwr = v, wf, wr
            iters = it + 1
            conv = True
            break
        v_new, wf_new, wr_new, fo, rows, merit_new, stalled = _line_search(
            v, wf, wr, d0, d1, d2, merit, start, brake, drive, h, car
        )
        change = max(abs(v_new - v), abs(wf_new - wf) * R, abs(wr_new - wr) * R)
        v, wf, wr = v_new, wf_new, wr_new
        if not stalled:
            den, lam_f, lam_r, af, ar, muf, mur, dn, ffz, frz, Ff, Fr = fo
            r0, r1, r2, lock_f, lock_r = rows
            fv, fwf, fwr = v, wf, wr
        merit = merit_new
        iters = it + 1
        if change <= tol or merit <= 1e-24:
            conv = True
            break
        if not stalled and it + 1 < max_iter:  # the next iteration's Jacobian, at the accepted point
            j00, j01, j02, j10, j11, j12, j20, j21, j22, dmuf, dmur = _jacobian(
                v,
                wf,
                wr,
                h,
                m,
                hc,
                R,
                J,
                B,
                C,
                D,
                floor,
                den,
                lam_f,
                lam_r,
                af,
                ar,
                muf,
                mur,
                dn,
                ffz,
                frz,
                lock_f,
                lock_r,
            )
    # exact rest: slow, wheels not spinning faster than the road, nothing driving
    v_dynamics = v
    if v < rest_speed and wf * R <= rest_speed and wr * R <= rest_speed and tdf <= 0.0 and tdr <= 0.0:
        v, wf, wr = 0.0, 0.0, 0.0
    return (
        v,
        wf,
        wr,
        iters,
        conv,
        lock_f,
        lock_r,
        v_dynamics,
        (fv, fwf, fwr),
        (lam_f, lam_r, muf, mur, ffz, frz, Ff, Fr),
    )


@njit(cache=True)
def trapezoid_position(x0, v0, v, h):
    """Front-bumper position after the step: trapezoidal quadrature of V [m]."""
    return x0 + 0.5 * h * (v0 + v)


@njit(cache=True)
def _backward_euler_kernel(v0s, w0s, vgs, wgs, tb, td, h, car, max_iter, tol):
    """:func:`newton_solve` for each vehicle of the batch (all alike: ``car``, a :data:`PlantModel`)."""
    n = v0s.shape[0]
    v_out = np.empty(n)
    w_out = np.empty((n, 2))
    iters = np.zeros(n, dtype=np.int64)
    conv = np.zeros(n, dtype=np.bool_)
    locked = np.zeros((n, 2), dtype=np.bool_)
    for i in range(n):
        (v_out[i], w_out[i, 0], w_out[i, 1], iters[i], conv[i], locked[i, 0], locked[i, 1], _) = newton_solve(
            (v0s[i], w0s[i, 0], w0s[i, 1]),
            (vgs[i], wgs[i, 0], wgs[i, 1]),
            (tb[i, 0], tb[i, 1]),
            (td[i, 0], td[i, 1]),
            h,
            car,
            max_iter,
            tol,
        )
    return v_out, w_out, iters, conv, locked


def tyre_state(plant: Plant, state: EgoState) -> TyreState:
    """Tyre quantities at ``state`` (for logging and for the controllers' measurements)."""
    return plant.tyres(state.speed_mps, state.wheel_speed_radps)
