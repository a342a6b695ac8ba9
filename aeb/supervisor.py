"""Rule-based supervisory control (RBSC): Algorithms 1-2, eq. (2.2.1.1.1)-(2.2.1.1.3).

The rule: ON driving with leading traffic, IF the gap Delta x <= Delta x_thres THEN
apply the target deceleration ELSE apply zero deceleration, with

    x_br,min = V^2 / (2 mu g)                 eq. (2.2.1.1.1)
    Delta x_thres = x_br,min + margin         eq. (2.2.1.1.2)
    a_desired = -V^2 / (2 x_br,min) = -mu g   eq. (2.2.1.1.3)

``mu`` is the controller's peak friction estimate (mu_peak of Algorithm 2), ``V`` the
ego speed. Algorithm 1 runs the generator while V > 4 m/s and a leader is detected.

Decision (the paper is silent below 4 m/s): the threat rule itself is evaluated at
every speed, and :attr:`SupervisorOutput.slip_control_ok` says whether the speed is
above Algorithm 1's limit. The switching layer (:mod:`aeb.switching`) serves a braking
demand below the limit with the stopping brake instead of the slip controller, so that
the ego ends at rest behind a stopped lead instead of rolling into it with its AEB off.

All functions are element-wise over a batch; decelerations are returned as positive
magnitudes [m/s^2]. The rule itself is the compiled scalar :func:`supervise_one`
(called per vehicle by the batch kernels); :func:`supervise` is its batch wrapper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .numerics import as_float, vec
from .params import SupervisorParams


@dataclass
class SupervisorOutput:
    """Decision of the RBSC for a batch (arrays of shape (n,))."""

    threshold_m: np.ndarray  # Delta x_thres, eq. (2.2.1.1.2) [m]
    brake: np.ndarray  # bool: leader detected and gap <= threshold
    target_decel_mps2: np.ndarray  # |a_desired|, eq. (2.2.1.1.3), 0 when not braking [m/s^2]
    slip_control_ok: np.ndarray  # bool: V above Algorithm 1's limit (4 m/s)


@njit(cache=True)
def threshold_of(v, mu_peak, margin_m, g_mps2, reaction_time_s=0.0):
    """Delta x_thres = V^2 / (2 mu g) + margin [+ V t_r] [m], eq. (2.2.1.1.1)-(2.2.1.1.2) (scalars or arrays).

    ``reaction_time_s`` t_r [s] (SupervisorParams.reaction_time_s; 0 = the paper) adds the
    distance V t_r covered before a delayed brake acts.
    """
    thr = v * v / (2.0 * mu_peak * g_mps2) + margin_m
    if reaction_time_s != 0.0:
        thr = thr + v * reaction_time_s
    return thr


@njit(cache=True)
def supervise_one(v, gap, detected, mu_peak, margin_m, min_speed_mps, g_mps2, reaction_time_s=0.0):
    """Algorithms 1-2 for one vehicle: (threshold [m], brake, |a_desired| [m/s^2], slip_control_ok)."""
    thr = threshold_of(v, mu_peak, margin_m, g_mps2, reaction_time_s)
    brake = detected and gap <= thr
    # eq. (2.2.1.1.3): V^2 / (2 x_br,min) with x_br,min = V^2/(2 mu g) is exactly mu g
    decel = mu_peak * g_mps2 if brake else 0.0
    return thr, brake, decel, v > min_speed_mps


#: The supervisor's timing state, one record per vehicle (all float64), see
#: :func:`supervise_held_one` and :class:`aeb.params.SupervisorParams`. The last two are the
#: baseline decision layers' (unused by the paper's rule).
SUPERVISOR_STATE_FIELDS: tuple[tuple[str, str], ...] = (
    ("countdown", "ego steps to the next sample (<= 0: a sample is due)"),
    ("threshold_m", "the held threshold of eq. (2.2.1.1.2) [m]"),
    ("brake", "1 while the held decision is to brake"),
    ("decel_mps2", "the held |a_desired| [m/s^2]"),
    ("slip_control_ok", "1 while slip control may act (above min_speed_mps)"),
    ("brake_time_s", "how long the braking decision has lasted [s]"),
    ("release_time_s", "how long since the supervisor let go [s] (inf: never braked)"),
    ("intervention", "1 during an AEB intervention (no drive torque)"),
    ("stage", "the baselines' stage (the TTC AEB's, aeb.ttc_aeb, or the driver's, aeb.driver; 0 = none)"),
    ("timer_s", "the driver's time since noticing the threat [s]"),
)
SUPERVISOR_STATE_DTYPE = np.dtype([(name, np.float64) for name, _ in SUPERVISOR_STATE_FIELDS])


def supervisor_state(n: int) -> np.ndarray:
    """A fresh timing state for ``n`` vehicles (records of :data:`SUPERVISOR_STATE_DTYPE`): a
    sample is due, no braking, no intervention."""
    st = np.zeros(n, dtype=SUPERVISOR_STATE_DTYPE)
    st["release_time_s"] = np.inf
    return st


@njit(cache=True, inline="always")  # array argument: inlined, no call and refcount cost
def supervise_held_one(
    i,
    v,
    gap,
    detected,
    mu_peak,
    margin_m,
    min_speed_mps,
    g_mps2,
    dt,
    sample_steps,
    hysteresis_m,
    min_dwell_s,
    intervention_end_s,
    state,
    reaction_time_s=0.0,
):
    """The rule of :func:`supervise_one` sampled, with release hysteresis and minimum dwell.

    Every ``sample_steps`` calls (ego steps of ``dt`` [s]) the rule is evaluated on the
    current measurements; in between, the last decision is held (zero-order hold). A
    braking decision that the rule would drop is kept while the gap is still within
    ``hysteresis_m`` of the threshold (eq. 2.2.1.1.2 plus the hysteresis) or while it
    has lasted less than ``min_dwell_s``; the rule's start of braking is never delayed.
    With sample_steps = 1 and hysteresis = dwell = 0 this is :func:`supervise_one`
    exactly (the paper).

    Updates the record ``state[i]`` (:data:`SUPERVISOR_STATE_DTYPE`). Returns (threshold [m], brake, |a_desired|
    [m/s^2], slip_control_ok, intervention): ``intervention`` is True from a braking
    decision until the rule has let go for at least ``intervention_end_s`` with no AEB
    target reported (``detected`` False: no leader, or one that is no threat, e.g.
    slower than the ego no more). With intervention_end_s = 0 it is True only while
    braking (the paper: nothing outlasts the braking decision).
    """
    if state[i].countdown <= 0.0:
        thr, brake, decel, ok = supervise_one(
            v, gap, detected, mu_peak, margin_m, min_speed_mps, g_mps2, reaction_time_s
        )
        held = state[i].brake != 0.0
        if held and not brake:
            # times are sums of dt: compared half a step early so rounding cannot add a step
            keep = (detected and gap <= thr + hysteresis_m) or state[i].brake_time_s < min_dwell_s - 0.5 * dt
            if keep:
                brake = True
                decel = mu_peak * g_mps2  # eq. (2.2.1.1.3), as when braking
        if brake and not held:
            state[i].brake_time_s = 0.0
        state[i].threshold_m = thr
        state[i].brake = 1.0 if brake else 0.0
        state[i].decel_mps2 = decel
        state[i].slip_control_ok = 1.0 if ok else 0.0
        state[i].countdown = sample_steps
    state[i].countdown -= 1.0
    brake = state[i].brake != 0.0
    if brake:
        state[i].brake_time_s += dt
        state[i].release_time_s = 0.0
        state[i].intervention = 1.0
    else:  # release_time_s: time let go before this step
        if intervention_end_s == 0.0 or (state[i].release_time_s >= intervention_end_s - 0.5 * dt and not detected):
            state[i].intervention = 0.0
        state[i].release_time_s += dt
    return (
        state[i].threshold_m,
        brake,
        state[i].decel_mps2,
        state[i].slip_control_ok != 0.0,
        state[i].intervention != 0.0,
    )


@njit(cache=True)
def _supervise_batch(v, gap, detected, mu_peak, margin_m, min_speed_mps, g_mps2, reaction_time_s):
    n = v.shape[0]
    thr = np.empty(n)
    brake = np.empty(n, dtype=np.bool_)
    decel = np.empty(n)
    ok = np.empty(n, dtype=np.bool_)
    for i in range(n):
        thr[i], brake[i], decel[i], ok[i] = supervise_one(
            v[i], gap[i], detected[i], mu_peak[i], margin_m, min_speed_mps, g_mps2, reaction_time_s
        )
    return thr, brake, decel, ok


def braking_threshold(speed_mps, mu_peak, margin_m: float, g_mps2: float = 9.81):
    """Delta x_thres = V^2 / (2 mu g) + margin [m], eq. (2.2.1.1.1)-(2.2.1.1.2)."""
    return threshold_of(as_float(speed_mps), as_float(mu_peak), float(margin_m), float(g_mps2))


def supervise(
    speed_mps: np.ndarray,
    gap_m: np.ndarray,
    leader_detected: np.ndarray,
    mu_peak,
    params: SupervisorParams,
    g_mps2: float = 9.81,
) -> SupervisorOutput:
    """Algorithms 1-2 for a batch.

    Parameters
    ----------
    speed_mps : (n,) ego speed V [m/s]
    gap_m : (n,) bumper-to-bumper gap to the leader [m] (ignored where no leader)
    leader_detected : (n,) bool
    mu_peak : peak friction the controller assumes [-] (scalar or (n,))
    params : margin and speed limit
    """
    v = np.atleast_1d(np.asarray(speed_mps, dtype=float))
    n = v.shape[0]
    thr, brake, decel, ok = _supervise_batch(
        vec(v, n),
        vec(gap_m, n),
        vec(leader_detected, n, bool),
        vec(mu_peak, n),
        float(params.margin_m),
        float(params.min_speed_mps),
        float(g_mps2),
        float(params.reaction_time_s),
    )
    return SupervisorOutput(thr, brake, decel, ok)
