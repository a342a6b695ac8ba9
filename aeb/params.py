"""Parameters of the ego vehicle and of every block of the AEB hierarchy.

All values are SI (m, s, kg, N, N m, rad/s). Every dataclass is frozen and checks
itself on construction: an impossible value raises ``ValueError`` naming the field,
the value and the allowed range, so bad input is stopped where it enters.

Table 1 of the paper (Gounis & Bassiliades) gives the defaults of
:class:`VehicleParams` and :class:`TyreParams`. The controller gains are ours
(the paper does not publish them); how they were chosen is said next to each one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from aeb.declared import check_declared, check_range, flag, param


def _positive(obj, *names: str) -> None:
    for n in names:
        check_range(f"{type(obj).__name__}.{n}", getattr(obj, n), lo=0.0, lo_open=True)


def _non_negative(obj, *names: str) -> None:
    for n in names:
        check_range(f"{type(obj).__name__}.{n}", getattr(obj, n), lo=0.0)


@dataclass(frozen=True)
class TyreParams:
    """Pacejka magic formula coefficients, eq. (2.1.3): mu = D sin(C atan(B lambda)).

    Attributes
    ----------
    B : stiffness factor [-] (Table 1: 24)
    C : shape factor [-] (Table 1: 1.5); 1 < C < 2 gives a peak followed by a falling branch
    D : peak friction coefficient [-] (Table 1: 0.9, dry asphalt)
    """

    B: float = 24.0
    C: float = 1.5
    D: float = 0.9

    def __post_init__(self) -> None:
        _positive(self, "B", "D")
        # C in (1, 2): the curve has an interior peak at tan(pi/2C)/B and stays positive up to lambda = 1.
        check_range("TyreParams.C", self.C, lo=1.0, hi=2.0, lo_open=True, hi_open=True)
        check_range("TyreParams.D", self.D, hi=2.0)

    @property
    def peak_slip(self) -> float:
        """Slip of the friction peak, lambda* = tan(pi / 2C) / B [-] (0.0722 for Table 1)."""
        return math.tan(math.pi / (2.0 * self.C)) / self.B


@dataclass(frozen=True)
class VehicleParams:
    """Single-track ego vehicle of Table 1 (one equivalent wheel per axle).

    Attributes
    ----------
    mass_kg : total mass m_veh [kg]
    g_mps2 : gravitational acceleration [m/s^2]
    lf_m, lr_m : distances of the front and rear axle from the centre of gravity [m]
    h_m : height of the centre of gravity [m]
    wheel_radius_m : rolling radius R [m]
    wheel_inertia_kgm2 : inertia I (J in section 2.2.2) of one equivalent axle wheel [kg m^2]
    yaw_inertia_kgm2 : Iz [kg m^2]; kept for completeness, unused in straight-line braking
    length_m : bumper-to-bumper length [m] (not in Table 1; a C-segment car)
    """

    mass_kg: float = 1420.0
    g_mps2: float = 9.81
    lf_m: float = 1.01
    lr_m: float = 1.452
    h_m: float = 0.55
    wheel_radius_m: float = 0.3
    wheel_inertia_kgm2: float = 0.6
    yaw_inertia_kgm2: float = 1027.8
    length_m: float = 4.5

    def __post_init__(self) -> None:
        _positive(self, "mass_kg", "g_mps2", "lf_m", "lr_m", "wheel_radius_m", "wheel_inertia_kgm2", "length_m")
        _non_negative(self, "h_m", "yaw_inertia_kgm2")

    @property
    def wheelbase_m(self) -> float:
        """lf + lr [m]."""
        return self.lf_m + self.lr_m


def check_no_wheel_lift(vehicle: VehicleParams, tyre: TyreParams) -> None:
    """Reject a car and tyre that would lift the rear axle when braking at the peak.

    With both axles at friction D the rear load is m g (l_f - h D) / L (eq. 2.1.5); the
    model has no wheel lift, so h D must stay below l_f.
    """
    if vehicle.h_m * tyre.D >= vehicle.lf_m:
        raise ValueError(
            f"VehicleParams.h_m * TyreParams.D = {vehicle.h_m} * {tyre.D} = {vehicle.h_m * tyre.D:.3f} "
            f"must be < VehicleParams.lf_m = {vehicle.lf_m}: the rear axle would lift when braking at the peak"
        )


@dataclass(frozen=True)
class ActuatorParams:
    """Torque limits of the wheel actuators, per axle.

    Brake torque is a friction torque: it is never negative, never exceeds
    ``max_brake_torque_Nm`` and can hold a wheel at rest but never spins it backwards.
    Drive torque (the electric motors of assumption d) is never negative either
    (no reverse gear) and is limited by ``max_drive_torque_Nm``.
    The default brake limit, 4000 N m per axle, is above the 2.97 kN m the front axle
    needs at the friction peak with load transfer (0.9 * 11.0 kN * 0.3 m).

    ``brake_lag_s`` [s] is the time constant tau of a first-order lag between the
    brake torque the controller commands and the torque the brakes apply (hydraulic
    pressure build-up), see :mod:`aeb.actuator`. The default 0 is the paper's
    assumption g ("brake actuation delays are neglected"): no lag, bit-identical to a
    plant without the lag. Allowed 0 <= tau <= 1 s. The drive motors are not lagged.

    The brake is a chain, per axle (:mod:`aeb.actuator`): command -> dead time
    ``dead_time_s`` -> torque rate limit ``torque_rate_limit_Nmps`` -> first-order lag
    ``brake_lag_s`` -> applied torque. Every stage is off at 0 (the default, the
    paper's assumption g), and the chain is then a bit-identical pass-through.

    dead_time_s : pure delay of the command [s], 0 <= Td <= 1 s (valves, pump start,
        clearance); applied as round(Td / step) whole ego steps
    torque_rate_limit_Nmps : largest |dT/dt| of the lag's input [N m/s], >= 0, 0 = no
        limit; the lag's output then never changes faster than this either
    feedback_time_s : time constant tau_c [s] of the slip controllers' actuator-state
        feedback (0 = off, today's controllers; acts in EMERGENCY only, and only if some
        stage of the chain is on): the brake command is T_p + (g_c / g) (T_des - T_p),
        with T_p the applied torque predicted at the end of the dead time,
        g = 1 - exp(-h / tau), g_c = 1 - exp(-h / tau_c) (ratio 1 if tau <= tau_c), so
        the applied torque follows the slip controller's T_des with tau_c instead of
        tau while the command stays within [0, max_brake_torque_Nm]; under a rate limit
        it builds without overshoot, and with a dead time or rate limit T_des is capped
        at the modelled peak-friction torque (:func:`aeb.actuator.feedback_command`,
        :func:`aeb.ego.peak_torques_of`). Allowed 0 <= tau_c <= 1 s.
    slip_prediction : with the feedback on, the slip controllers also compensate the delay
        itself (default True): in EMERGENCY they ask at once for the torque that holds the
        believed tyre at the slip target (the feed-forward, while the slip is below it), and
        behind a dead time they act on the wheel state predicted one dead time ahead, a Smith
        predictor on their own model (:mod:`aeb.slip_predictor`). False: they act on the
        measured wheel state (the design before the predictor, kept for comparison).

    Realistic values (:data:`aeb.actuator.HYDRAULIC_BRAKE`, not the default):
    Td = 20 ms, tau = 70 ms, 30 kN m/s, see :mod:`aeb.actuator` for their sources.
    """

    max_brake_torque_Nm: float = param(4000.0, "N m", "largest brake torque per axle", 0.0, lo_open=True)
    max_drive_torque_Nm: float = param(2000.0, "N m", "largest drive torque per axle", 0.0)
    brake_lag_s: float = param(0.0, "s", "time constant of the brake's first-order lag (0: none)", 0.0, 1.0)
    dead_time_s: float = param(0.0, "s", "pure delay of the brake command, whole ego steps (0: none)", 0.0, 1.0)
    torque_rate_limit_Nmps: float = param(0.0, "N m/s", "largest slope of the brake torque (0: no limit)", 0.0, 1.0e7)
    feedback_time_s: float = param(
        0.0, "s", "time constant of the slip controllers' actuator-state feedback (0: off)", 0.0, 1.0
    )
    slip_prediction: bool = flag(
        True, "with the feedback: feed-forward torque and the wheel state one dead time ahead (Smith predictor)"
    )

    def __post_init__(self) -> None:
        check_declared(self)


@dataclass(frozen=True)
class SensorParams:
    """The leader sensor (radar or lidar track) between the road and the controller.

    The paper assumes the leader "is precisely tracked by the exteroceptive sensors"
    (section 2.2.1.1); the defaults (all zero) keep that: the sensor then passes the
    true gap and lead speed through unchanged. See :class:`aeb.sensor.LeadSensor`.
    (Defined here with the other parameter blocks; :mod:`aeb.sensor` re-exports it.)

    Attributes
    ----------
    gap_noise_std_m : standard deviation of white Gaussian noise on the gap [m], >= 0
    speed_noise_std_mps : standard deviation of white Gaussian noise on the lead speed
        [m/s], >= 0
    latency_s : delay from measurement to delivery [s], 0 <= latency <= 1; applied as a
        whole number of ego steps, round(latency_s / step_s)
    dropout_probability : probability that a sample is lost [-], 0 <= p < 1; the sensor
        then holds its last delivered measurement (a tracker coasting)
    """

    gap_noise_std_m: float = param(0.0, "m", "standard deviation of white Gaussian noise on the gap", 0.0, 10.0)
    speed_noise_std_mps: float = param(
        0.0, "m/s", "standard deviation of white Gaussian noise on the lead speed", 0.0, 10.0
    )
    latency_s: float = param(0.0, "s", "delay from measurement to delivery, whole ego steps", 0.0, 1.0)
    dropout_probability: float = param(
        0.0, "-", "probability that a sample is lost (the last one is held)", 0.0, 1.0, hi_open=True
    )

    def __post_init__(self) -> None:
        check_declared(self)

    @property
    def is_random(self) -> bool:
        """True if the sensor draws random numbers (noise or dropouts), so needs a Generator."""
        return self.gap_noise_std_m > 0.0 or self.speed_noise_std_mps > 0.0 or self.dropout_probability > 0.0

    @property
    def is_ideal(self) -> bool:
        """True if the sensor passes its inputs through unchanged (the paper's assumption)."""
        return not self.is_random and self.latency_s == 0.0


@dataclass(frozen=True)
class SupervisorParams:
    """Rule-based supervisory control, Algorithms 1-2 and eq. (2.2.1.1.1)-(2.2.1.1.3).

    Attributes
    ----------
    margin_m : static safety margin added to the minimum braking distance [m] (paper: 1 m)
    min_speed_mps : the supervisor's slip-controlled braking runs only above this speed,
        Algorithm 1 (paper: 4 m/s). Below it the ego finishes the stop with the
        stopping brake (see :mod:`aeb.switching`).
    stop_decel_fraction : fraction of mu*g the stopping brake asks for below
        ``min_speed_mps`` [-]. Below 1 so that its open-loop torque stays on the stable
        side of the friction peak; 0.95 costs 5 cm of stopping distance from 4 m/s.
    stop_slip_limit_ratio : the stopping brake's own slip limit (an ABS's, below
        ``min_speed_mps`` only), as a multiple
        of the believed tyre's peak slip lambda* [-]; 0 = off (the open-loop brake alone).
        A wheel of a stopping brake whose slip exceeds ratio * lambda* has its torque
        limited from then on until the STOPPING phase ends (see
        :func:`aeb.controller.stopping_limit_torque_of`). Default 2: 0.144 on the believed
        dry tyre. The slip controllers aim at lambda* and the open-loop torque (0.95 mu)
        keeps the slip below it, so with the friction known and an instantaneous brake it
        does not engage (the paper scenario is bit-identical); through a lagged brake without
        feedback, or on a road slipperier than believed, it does.
    emergency_slip_limit : the trigger of the road-friction estimate in EMERGENCY [-]
        (absolute slip; 0 = off). The estimate mu_est is the largest measured deceleration
        |a_x| / g of the intervention; once a wheel's slip exceeds this limit (past the peak
        of every road preset, peak slips 0.07-0.39) each axle's brake torque is capped until
        the intervention ends at the torque that holds the believed tyre at its peak on a road
        of peak friction mu_est (:func:`aeb.controller.peak_torque_at_of`). Default 0.5.

    Timing of the decision (not in the paper; the defaults, all 0, are the paper's rule
    evaluated at every ego step, bit-identical to the code before these fields existed):

    sample_time_s : the supervisor decides every ``sample_time_s`` [s] and its whole
        output (threshold, brake, |a_desired|, slip_control_ok) is held between samples
        (zero-order hold on the ego's own clock: a whole number of ego steps, see
        :meth:`sample_steps`); 0 = every ego step. A real AEB decides at its sensor
        cycle, 10-50 ms.
    release_hysteresis_m : a braking decision is released only when the gap exceeds the
        threshold of eq. (2.2.1.1.2) by more than this [m]; braking still starts at the
        threshold itself.
    min_dwell_s : a braking decision is held at least this long [s] before it may be
        released. Only the release waits: a braking decision is never delayed.
    intervention_end_s : an AEB intervention starts at a braking decision and ends
        once the supervisor has let go for at least ``intervention_end_s`` [s] while
        no AEB target is reported (no leader, or a leader that is no threat: not
        slower than the ego and not braking hard). An ego at rest behind a stopped
        leader thus stays in it until the leader is gone or no threat. During an
        intervention the PID regulator may brake but never drive (its drive limit is
        0, so its integrator does not wind up either). 0 = no intervention beyond the
        braking decisions themselves (the paper: the PID drives as soon as the rule
        lets go).
    reaction_time_s : brake reaction time t_r [s] the threshold of eq. (2.2.1.1.2) allows
        for: it adds the reaction distance V * t_r (0 = the paper). Set it to the brake's
        delay (e.g. ActuatorParams.dead_time_s + brake_lag_s) when the brake is not
        instantaneous. Allowed 0 <= t_r <= 2 s.
    """

    margin_m: float = param(
        1.0, "m", "static safety margin added to the minimum braking distance, eq. (2.2.1.1.2)", 0.0, 1000.0
    )
    min_speed_mps: float = param(4.0, "m/s", "slip-controlled braking only above this speed (Algorithm 1)", 0.0)
    stop_decel_fraction: float = param(
        0.95, "-", "fraction of mu g the stopping brake asks for below min_speed_mps", 0.0, 1.0, lo_open=True
    )
    stop_slip_limit_ratio: float = param(
        2.0, "-", "the stopping brake's slip limit, a multiple of the believed peak slip (0: off)", 0.0, 100.0
    )
    emergency_slip_limit: float = param(
        0.5, "-", "slip that starts the road-friction estimate's torque cap in EMERGENCY (0: off)", 0.0, 1.0
    )
    sample_time_s: float = param(
        0.0, "s", "the supervisor decides this often and holds its output between (0: every ego step)", 0.0, 0.1
    )
    release_hysteresis_m: float = param(
        0.0, "m", "a braking decision is released only this far beyond the threshold", 0.0, 10.0
    )
    min_dwell_s: float = param(0.0, "s", "a braking decision is held at least this long", 0.0, 2.0)
    intervention_end_s: float = param(
        0.0, "s", "an intervention (no drive torque) ends once released this long with no AEB target", 0.0, 60.0
    )
    reaction_time_s: float = param(
        0.0, "s", "brake reaction time of the threshold: it adds V * t_r, eq. (2.2.1.1.2)", 0.0, 2.0
    )

    def __post_init__(self) -> None:
        check_declared(self)

    def sample_steps(self, step_s: float) -> int:
        """The supervisor's sample period as a whole number of ego steps (>= 1).

        ``sample_time_s = 0`` is every ego step (the paper). Otherwise it must be a whole
        multiple of ``step_s`` (within 1e-6 of a step); ValueError if not.
        """
        if self.sample_time_s == 0.0:
            return 1
        k = round(self.sample_time_s / step_s)
        if k < 1 or abs(k * step_s - self.sample_time_s) > 1e-6 * step_s:
            raise ValueError(
                f"SupervisorParams.sample_time_s = {self.sample_time_s!r} must be a whole multiple "
                f"of the ego step {step_s!r} s"
            )
        return k


@dataclass(frozen=True)
class PIDParams:
    """PID speed regulator, eq. (2.2.1.2.1)-(2.2.1.2.5).

    Output is a total wheel torque [N m] (positive drives, negative brakes) for a speed
    error in m/s. Gains: the vehicle's torque-to-speed gain is 1/(m R) = 2.3e-3
    (m/s^2)/(N m), so kp = 3000 N m/(m/s) closes the speed loop at about 7 rad/s,
    ki = kp * 1 1/s removes steady error within a second, and a small kd with a
    filter N = 50 1/s damps without amplifying the 10 ms sensor steps.
    """

    kp: float = 3000.0
    ki: float = 3000.0
    kd: float = 50.0
    filter_N: float = 50.0
    #: with a driver command (traffic runs), how fast the desired speed may rise again
    #: after an intervention [m/s^2]; unused in the paper's scenario
    resume_accel_mps2: float = 2.0

    def __post_init__(self) -> None:
        _non_negative(self, "kp", "ki", "kd")
        _positive(self, "filter_N", "resume_accel_mps2")


@dataclass(frozen=True)
class SMCParams:
    """Sliding-mode slip control, eq. (2.2.2.11)-(2.2.2.12).

    ``eta`` [1/s] is the reaching rate of the Lyapunov condition (2.2.2.8) and ``a`` [-]
    the slope of the linear middle part of the switching function. In the linear zone
    the closed loop is ds/dt = -eta*a*s; eta*a = 200 1/s (a 5 ms time constant) is well
    inside what a 1 kHz controller can realise (eta*a*dt = 0.2) and fast against the
    braking manoeuvre, and the continuous middle part avoids chattering.
    """

    eta: float = 200.0
    a: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "eta", "a")


@dataclass(frozen=True)
class LQRParams:
    """Gain-scheduled LQR, eq. (2.2.3.13)-(2.2.3.15), on the per-axle state [V, omega].

    Q = q_slip * C^T C + diag(q_speed, q_omega), with C the slip output map
    (2.2.3.8): the regulator mainly weights the slip error, and the small direct
    weight on the speed keeps the zero eigenvalue of A (det A = 0, the braking mode)
    detectable so that the Riccati equation has a stabilising solution.

    Tuning: the gains are continuous-time but applied every ``EgoConfig.step_s``
    (1 ms). q_slip = 100 with r = 1e-6 puts the fast closed-loop pole at about
    -190 1/s at 27 m/s and -1.3e3 1/s at 4 m/s (|pole| * dt <= 1.3, inside the
    sampled loop's stability limit of about 2); q_slip = 1e4 gives -1.3e4 1/s at 4 m/s
    and the sampled loop chatters at the sample rate from about 15 m/s down.

    Attributes
    ----------
    q_slip : weight on the slip error [1/(-)^2]
    q_speed : weight on the speed error [1/(m/s)^2]
    q_omega : weight on the wheel speed error [1/(rad/s)^2]
    r_torque : weight on the torque deviation [1/(N m)^2]
    schedule_speeds_mps : speeds of the gain schedule (interpolated linearly between)
    schedule_slip_fractions : reference slips of the schedule, as fractions of lambda*
    max_design_slip_fraction : linearisation slip cap (fraction of lambda*). At the peak
        mu'(lambda*) = 0, so A = 0 and the speed is uncontrollable; a peak target is
        linearised at this fraction instead (a documented approximation of the design model).
    """

    q_slip: float = 1.0e2
    q_speed: float = 1.0e-2
    q_omega: float = 0.0
    r_torque: float = 1.0e-6
    schedule_speeds_mps: tuple[float, ...] = tuple(
        float(v) for v in (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 18, 22, 26, 30, 35, 40, 50, 60, 70)
    )
    schedule_slip_fractions: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 0.9, 0.95)
    max_design_slip_fraction: float = 0.95

    def __post_init__(self) -> None:
        _positive(self, "q_slip", "r_torque")
        _non_negative(self, "q_speed", "q_omega")
        check_range(
            "LQRParams.max_design_slip_fraction",
            self.max_design_slip_fraction,
            lo=0.0,
            hi=1.0,
            lo_open=True,
            hi_open=True,
        )
        for name in ("schedule_speeds_mps", "schedule_slip_fractions"):
            vals = getattr(self, name)
            if len(vals) < 2 or any(b <= a for a, b in zip(vals, vals[1:])) or vals[0] <= 0:
                raise ValueError(
                    f"LQRParams.{name} must hold at least two positive, strictly increasing values, got {vals!r}"
                )


@dataclass(frozen=True)
class ModelParams:
    """Low-speed handling of the plant (see :mod:`aeb.vehicle`).

    Attributes
    ----------
    slip_speed_floor_mps : the slip denominator |V| of eq. (2.1.2) is floored at this
        speed [m/s] so the slip stays finite at standstill; only matters below it.
    rest_speed_mps : below this speed, with both wheels locked or rolling at the
        vehicle speed and no drive torque, the vehicle is put exactly at rest [m/s].
    """

    slip_speed_floor_mps: float = 0.5
    rest_speed_mps: float = 1e-3

    def __post_init__(self) -> None:
        _positive(self, "slip_speed_floor_mps", "rest_speed_mps")


def ttc_stages_error(pb1_decel_mps2: float, pb2_decel_mps2: float, fb_decel_mps2: float) -> str | None:
    """Why the TTC AEB's braking stages are wrong (a later stage weaker than an earlier one), or
    None: the one check of :class:`TTCAEBParams` and of a scenario's ``[ttc_aeb]`` section."""
    if pb1_decel_mps2 <= pb2_decel_mps2 <= fb_decel_mps2:
        return None
    return (
        "the braking stages must not weaken: allowed pb1_decel_mps2 <= pb2_decel_mps2 <= fb_decel_mps2, "
        f"got {pb1_decel_mps2:g}, {pb2_decel_mps2:g}, {fb_decel_mps2:g}"
    )


@dataclass(frozen=True)
class TTCAEBParams:
    """The common TTC-staged AEB, a baseline decision layer (controller "ttc", :mod:`aeb.ttc_aeb`).

    headway = measured gap - ``headway_offset_m``; TTC = headway / closing speed (ego speed
    minus the measured lead speed, > 0 only). With v the ego speed [m/s], a stage's
    stopping time is ``fcw_time_s + v / fcw_decel_mps2`` (FCW), ``v / d + brake_lag_s``
    for PB1, PB2, FB with d = ``pb1_decel_mps2``, ``pb2_decel_mps2``, ``fb_decel_mps2``.
    A stage is entered while closing and TTC < its stopping time; stages only go up
    (FCW: a warning, no braking; PB1, PB2, FB demand their deceleration d) and reset to
    none at an ego speed <= ``reset_speed_mps``. Defaults: the widely used vendor example
    (MathWorks, "Autonomous Emergency Braking with Sensor Fusion", Automated Driving
    Toolbox): 3.7 m, 1.2 s, 4.0, 3.8, 5.3, 9.8 m/s^2, 0.08 s, 1 km/h.
    """

    headway_offset_m: float = param(3.7, "m", "headway = measured gap - this", 0.0, 50.0)
    fcw_time_s: float = param(1.2, "s", "FCW (a warning) while TTC < fcw_time_s + v / fcw_decel_mps2", 0.0, 10.0)
    fcw_decel_mps2: float = param(4.0, "m/s^2", "the deceleration of the FCW's stopping time", 0.0, 20.0, lo_open=True)
    pb1_decel_mps2: float = param(
        3.8, "m/s^2", "PB1 brakes at this while TTC < v / pb1_decel_mps2 + brake_lag_s", 0.0, 20.0, lo_open=True
    )
    pb2_decel_mps2: float = param(5.3, "m/s^2", "PB2's deceleration, likewise", 0.0, 20.0, lo_open=True)
    fb_decel_mps2: float = param(9.8, "m/s^2", "full braking's deceleration, likewise", 0.0, 20.0, lo_open=True)
    brake_lag_s: float = param(0.08, "s", "the brake lag each braking stage's stopping time allows for", 0.0, 2.0)
    reset_speed_mps: float = param(1.0 / 3.6, "m/s", "the stages latch and reset at an ego speed <= this", 0.0, 10.0)

    def __post_init__(self) -> None:
        check_declared(self)
        weaker = ttc_stages_error(self.pb1_decel_mps2, self.pb2_decel_mps2, self.fb_decel_mps2)
        if weaker:
            raise ValueError(f"TTCAEBParams: {weaker}")


@dataclass(frozen=True)
class DriverParams:
    """A human driver and no AEB, a baseline decision layer (controller "none", :mod:`aeb.driver`).

    The driver notices a threat when the leader (an AEB target, as the sensor reports it)
    brakes harder than ``notice_decel_mps2`` (its brake lights; the lead's acceleration as
    SUMO reports it) or when the bumper-to-bumper TTC, gap / closing speed (no offset), falls
    below ``notice_ttc_s``. ``reaction_time_s`` after noticing, the driver brakes at
    ``decel_mps2`` (the slip target caps it at the believed friction) and holds the brake
    until the ego is at rest; ``brakes = False``: the driver notices but never brakes.

    Defaults: 1.0 m/s^2 (brake lights come on with any real braking), 3.0 s, 1.25 s (the
    middle of the 1.0-1.5 s usually cited), 8.0 m/s^2: a committed emergency stop of an ABS car on a
    dry road, just below its friction limit (0.9 g = 8.83 m/s^2), so that on dry asphalt the
    driver's stop is about as hard as the AEB's and the baseline differs in the decision only.
    """

    notice_decel_mps2: float = param(
        1.0, "m/s^2", "notices a target braking harder than this (its brake lights)", 0.0, 20.0, lo_open=True
    )
    notice_ttc_s: float = param(3.0, "s", "... or a bumper-to-bumper TTC below this", 0.0, 30.0)
    reaction_time_s: float = param(1.25, "s", "brakes this long after noticing", 0.0, 10.0)
    decel_mps2: float = param(
        8.0, "m/s^2", "at this deceleration (capped by the believed friction) until at rest", 0.0, 20.0, lo_open=True
    )
    brakes: bool = flag(True, "false: the driver notices but never brakes")
    distraction_rate_per_h: float = param(
        0.0, "1/h", "distraction episodes per hour of driving (a Poisson process; 0: always attentive)", 0.0, 3600.0
    )
    distraction_min_s: float = param(1.0, "s", "an episode lasts from this ...", 0.0, 60.0)
    distraction_max_s: float = param(3.0, "s", "... to this (uniform); no new threat is noticed meanwhile", 0.0, 60.0)

    def __post_init__(self) -> None:
        check_declared(self)
        if self.distraction_max_s < self.distraction_min_s:
            raise ValueError(
                f"DriverParams distraction_max_s = {self.distraction_max_s} must be >= "
                f"distraction_min_s = {self.distraction_min_s}"
            )


#: The realistic AEB, by record: a hydraulic brake (20 ms dead time, 30 kN m/s rate limit, 70 ms
#: lag; 75 % of full braking after 117 ms, where EEC 71/320 allows 0.36 s; sources in
#: :mod:`aeb.actuator`) with the controllers' actuator-state feedback (2 ms), the brake's
#: equivalent delay as the threshold's reaction time (0.02 + 0.07 + 3000 / (2 * 3e4) = 0.14 s,
#: :func:`aeb.actuator.equivalent_delay_s`), and a supervisor that decides at a 10 ms sensor
#: cycle, releases 0.5 m beyond the threshold, holds a decision 0.1 s and ends an intervention
#: 1 s after letting go. It is the default of every scenario preset but ``paper``; the
#: declared defaults of the records are the paper's (instantaneous brake, the rule at every step).
REALISTIC: dict[type, dict[str, float]] = {
    ActuatorParams: {
        "dead_time_s": 0.02,
        "brake_lag_s": 0.07,
        "torque_rate_limit_Nmps": 3.0e4,
        "feedback_time_s": 0.002,
    },
    SupervisorParams: {
        "reaction_time_s": 0.14,
        "sample_time_s": 0.01,
        "release_hysteresis_m": 0.5,
        "min_dwell_s": 0.1,
        "intervention_end_s": 1.0,
    },
}

#: The controllers an ego may have: the paper's slip controllers under the paper's RBSC
#: ("smc", "lqr"), and two baselines with the SMC under another decision layer: the
#: TTC-staged AEB ("ttc", :class:`TTCAEBParams`) and a human driver without AEB ("none",
#: :class:`DriverParams`).
CONTROLLERS = ("smc", "lqr", "ttc", "none")
#: The decision layer of each controller (``decision_kind`` of aeb.controller.CONTROLLER_FIELDS):
#: 0 the paper's RBSC, 1 the TTC-staged AEB, 2 the driver model.
DECISION_KIND = {"smc": 0, "lqr": 0, "ttc": 1, "none": 2}


#: The range of ego steps in which the integrator and controllers are shown accurate [s]:
#: a full-braking stop from 100 km/h within 1 % of the 0.1 ms answer, with SMC and with LQR
#: (measured by ``benchmarks/step_accuracy.py``, checked by ``tests/step_range_test.py``).
#: Scenario files and the command line accept only ego steps in this range; ``EgoConfig``
#: itself accepts any step in (0, 0.1] s, for studies of the numerics.
EGO_STEP_MIN_S = 1e-5
EGO_STEP_MAX_S = 2e-3


@dataclass(frozen=True)
class EgoConfig:
    """Everything that defines one ego vehicle and its AEB.

    ``controller_tyre`` is the tyre the controller believes in (its friction estimate);
    by default the true tyre, as in the paper. ``controller`` picks the low-level slip
    controller under the paper's RBSC, "smc" or "lqr", or a baseline (:data:`CONTROLLERS`):
    "ttc" (the TTC-staged AEB of ``ttc_aeb``) or "none" (no AEB, the driver of ``driver``),
    both with the SMC. ``step_s`` is the ego's control and integration step [s].
    ``sensor`` is the leader sensor between the true gap and the controller; by default
    ideal, as in the paper (see :class:`SensorParams`).
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    tyre: TyreParams = field(default_factory=TyreParams)
    controller_tyre: TyreParams | None = None
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    supervisor: SupervisorParams = field(default_factory=SupervisorParams)
    pid: PIDParams = field(default_factory=PIDParams)
    smc: SMCParams = field(default_factory=SMCParams)
    lqr: LQRParams = field(default_factory=LQRParams)
    model: ModelParams = field(default_factory=ModelParams)
    controller: str = "smc"
    step_s: float = 1e-3
    sensor: SensorParams = field(default_factory=SensorParams)
    ttc_aeb: TTCAEBParams = field(default_factory=TTCAEBParams)
    driver: DriverParams = field(default_factory=DriverParams)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"EgoConfig.controller = {self.controller!r}: allowed {', '.join(map(repr, CONTROLLERS))}")
        check_range("EgoConfig.step_s", self.step_s, lo=0.0, hi=0.1, lo_open=True)
        check_no_wheel_lift(self.vehicle, self.tyre)
        if self.controller_tyre is not None and isinstance(self.controller_tyre, TyreParams):
            check_no_wheel_lift(self.vehicle, self.controller_tyre)
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "controller_tyre" and v is not None and not isinstance(v, TyreParams):
                raise ValueError(f"EgoConfig.controller_tyre must be TyreParams or None, got {type(v).__name__}")
        if not isinstance(self.sensor, SensorParams):
            raise ValueError(f"EgoConfig.sensor must be SensorParams, got {type(self.sensor).__name__}")
        if not isinstance(self.ttc_aeb, TTCAEBParams):
            raise ValueError(f"EgoConfig.ttc_aeb must be TTCAEBParams, got {type(self.ttc_aeb).__name__}")
        if not isinstance(self.driver, DriverParams):
            raise ValueError(f"EgoConfig.driver must be DriverParams, got {type(self.driver).__name__}")

    @property
    def assumed_tyre(self) -> TyreParams:
        """The tyre model the controller uses (its peak friction is mu_peak of Algorithm 2)."""
        return self.controller_tyre if self.controller_tyre is not None else self.tyre
