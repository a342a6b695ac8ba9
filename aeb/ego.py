"""The ego block: plant + AEB controller + integrator, advanced between sensor updates.

This is what a co-simulation talks to. Every outer step (one SUMO step, 10 ms by
default) it receives the leader's rear-bumper position and speed, and advances its
own substeps (``EgoConfig.step_s``, 1 ms by default). Inside the outer step the gap is
propagated the way a tracking filter between radar updates would: the ego's own
motion is known exactly from odometry, and the leader is assumed to keep its
reported speed (error below a millimetre at 8 m/s^2 over 10 ms). That keeps the
supervisor's decisions, sampled every substep, independent of the outer step.

Optional realism, off by default so the paper's case stays exact:

- the controller sees the leader through a :class:`~aeb.sensor.LeadSensor`
  (``EgoConfig.sensor``: noise, latency, dropouts); the log keeps the true gap in
  ``gap_m`` and the measured one in ``measured_gap_m``;
- the brake torque passes a first-order lag (``ActuatorParams.brake_lag_s``,
  :mod:`aeb.actuator`) on its way to the plant; the log's ``brake_torque_*_Nm`` is
  the applied torque and ``brake_torque_cmd_*_Nm`` the commanded one;
- the road is whatever ``EgoConfig.tyre`` says (presets in :mod:`aeb.road`), and
  the controller believes ``EgoConfig.controller_tyre``.

All arrays are over a batch of ``n`` egos; ``position_m`` is the front bumper.

Speed. :meth:`Ego.advance` runs all substeps of an outer step for the whole batch in
one compiled (numba) kernel, :func:`_advance_kernel`: per vehicle and substep it
calls the blocks' own scalar equations (sensor, :func:`aeb.controller.control_one`,
brake lag, :func:`aeb.integrator.newton_solve`) and writes the per-substep log into
a preallocated block that the :class:`~aeb.recorder.Recorder` receives whole. The
controller's, sensor's and lag's state stays in their numpy arrays, which the kernel
updates in place; a random sensor's numbers are drawn before the kernel runs, in
the sensor's own order (:meth:`aeb.sensor.LeadSensor.draw`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._num import fmin
from .actuator import BrakeActuator, actuator_one, feedback_command, feedback_ratio_of, predicted_state
from .controller import AEBController, control_one
from .integrator import newton_solve, trapezoid_position
from .params import EgoConfig
from .recorder import Recorder
from .sensor import LeadSensor, sense_one
from .slip_lqr import GainSchedule, restart_reference
from .switching import CRUISE, EMERGENCY, STOPPING
from .vehicle import EgoState, Plant, front_load_of, tyre_forces_of

#: The per-substep log: column names (as the Recorder keeps them) and their dtypes.
#: ``aeb_target``: the sensor reports a leader and it is an AEB target (Algorithm 1's
#: "braking/slow moving leading vehicle detected"); ``leader_detected``: a leader is
#: there at all (true gap). Accelerations are signed (negative = braking):
#: ``ego_accel_mps2``, ``desired_accel_mps2`` (= -|a_desired| of the supervisor).
LOG_COLUMNS = (
    "time_s", "gap_m", "threshold_m", "ego_position_m", "ego_speed_mps", "lead_speed_mps", "leader_detected",
    "measured_gap_m", "measured_lead_speed_mps", "aeb_target", "desired_speed_mps",
    "desired_accel_mps2", "mode", "ego_accel_mps2", "slip_front", "slip_rear", "slip_ref_front", "slip_ref_rear",
    "wheel_speed_front_radps", "wheel_speed_rear_radps", "brake_torque_front_Nm", "brake_torque_rear_Nm",
    "brake_torque_cmd_front_Nm", "brake_torque_cmd_rear_Nm", "drive_torque_front_Nm", "drive_torque_rear_Nm",
    "normal_load_front_N", "normal_load_rear_N",
)
_LOG_DTYPES = {"leader_detected": bool, "aeb_target": bool, "mode": np.int8}
_N_LOG = len(LOG_COLUMNS)
_PY_SCALARS = {float, int, bool}
_MAX_ITER = 25          # Newton iterations per step (aeb.integrator.backward_euler_step's default)
_TOL_SPEED_MPS = 1e-7   # Newton tolerance on V and omega*R [m/s] (same default)


@njit(cache=True)
def _advance_kernel(K, h, steps0, has_increment, inp, x, v, w, inc_v, inc_w, plant_par, lag_torque,
                    act_held, act_buf, sensor_ideal, count0, sensor_par, z, buf_gap, buf_speed, buf_det, held_gap, held_speed, held_det,
                    has_braked, unconverged, out, record, log,
                    par, desired, integral, derivative, prev_error, pid_active,
                    use_lqr, speed_ref, engaged, gains, slips, speeds, max_design_slip, sup_state, stop_state):
    """``K`` substeps of ``h`` seconds for every vehicle; see :meth:`Ego.advance` for the physics.

    ``inp`` (6, n) holds this outer step's inputs: leader rear bumper [m], speed [m/s],
    acceleration [m/s^2], detected (1/0), AEB target (1/0), driver speed command
    [m/s] (NaN: none). Updates in place the plant state (x, v, w), the Newton
    predictor (inc_v, inc_w), the lag, sensor and controller state, has_braked,
    unconverged, ``out`` (2, n) = (last acceleration [m/s^2], smallest gap [m]) and
    (if ``record``) the log block (columns of LOG_COLUMNS, K, n).
    ``plant_par`` = (m, g, lr, L, h_cg, R, J, B, C, D, floor, rest_speed, m g, lag on,
    lag gain, dead-time steps, rate limit per step [N m], feedback ratio g_c/g, max
    brake torque [N m], r tau [N m], peak torque front, rear [N m]) of the true plant and brake (:mod:`aeb.actuator`; ``act_held``,
    ``act_buf`` its rate-limit and dead-time state); ``sensor_par`` = (gap std, speed std,
    dropout probability, latency steps); ``z`` (3, K, n) the sensor's random numbers.
    """
    m, g, lr, L, hc, R, J = plant_par[0], plant_par[1], plant_par[2], plant_par[3], plant_par[4], plant_par[5], plant_par[6]
    B, C, D, floor, rest, mg = plant_par[7], plant_par[8], plant_par[9], plant_par[10], plant_par[11], plant_par[12]
    lag_gain = plant_par[14] if plant_par[13] != 0.0 else 1.0
    dead_steps, rate_step, fb_ratio, tb_max = int(plant_par[15]), plant_par[16], plant_par[17], plant_par[18]
    rate_tau = plant_par[19]   # r tau [N m] (0: no rate limit)
    gap_std, speed_std, dropout_p, latency_steps = sensor_par[0], sensor_par[1], sensor_par[2], int(sensor_par[3])
    n = v.shape[0]
    for i in range(n):
        lx, lv, la = inp[0, i], inp[1, i], inp[2, i]
        det = inp[3, i] != 0.0
        target = inp[4, i] != 0.0
        driver = inp[5, i]
        # time until the leader would stop at this acceleration (inf if not braking)
        t_stop = lv / max(-la, 1e-12) if la < 0.0 else np.inf
        gap_min = np.inf
        for k in range(K):
            tau = fmin(k * h, t_stop)
            lead_now = lx + lv * tau + 0.5 * la * tau * tau
            gap = lead_now - x[i] if det else np.inf
            gap_min = fmin(gap_min, gap)
            lead_v_now = lv + la * tau
            if sensor_ideal:
                mgap, mv, mdet = gap, lead_v_now, det
            else:
                mgap, mv, mdet = sense_one(i, count0 + k, gap, lead_v_now, det, z[0, k, i], z[1, k, i],
                                           z[2, k, i], gap_std, speed_std, dropout_p, latency_steps, buf_gap,
                                           buf_speed, buf_det, held_gap, held_speed, held_det)
            mdet = mdet and target
            x0, v0, w0f, w0r = x[i], v[i], w[i, 0], w[i, 1]
            (cbf, cbr, cdf, cdr, mode, thr, decel, vd, slip_ref, _, _) = control_one(
                i, v0, w0f, w0r, mgap, mdet, driver, h, par, desired, integral, derivative, prev_error,
                pid_active, use_lqr, speed_ref, engaged, gains, slips, speeds, max_design_slip, sup_state,
                stop_state)
            if mode != CRUISE:
                has_braked[i] = True
            # brake chain (aeb.actuator): dead time -> rate limit -> first-order lag
            slot = (steps0 + k) % dead_steps if dead_steps > 0 else 0
            emergency = mode == EMERGENCY
            upf = upr = 0.0
            # the stopping brake's slip limit, once engaged, is slip control too (aeb.controller.stopping_limit_torque_of)
            limiting = mode == STOPPING and (stop_state[i, 1] != 0.0 or stop_state[i, 2] != 0.0)
            if fb_ratio > 0.0 and (emergency or limiting):   # slip control: actuator-state feedback on the predicted torque
                tpf, upf = predicted_state(i, 0, slot, dead_steps, rate_step, lag_gain, act_buf, act_held, lag_torque)
                tpr, upr = predicted_state(i, 1, slot, dead_steps, rate_step, lag_gain, act_buf, act_held, lag_torque)
                # with a dead time or a rate limit the feedback never aims above the torque the
                # modelled tyre holds at its peak (an overshoot could not be taken back in time); past
                # the peak of a road wetter than believed, control_one's friction estimate has already
                # capped cbf, cbr lower, at the peak of mu_est = max |a_x| / g (aeb.controller, P_EM_SLIP)
                cbf = feedback_command(min(cbf, plant_par[20]), tpf, fb_ratio, tb_max, rate_tau)
                cbr = feedback_command(min(cbr, plant_par[21]), tpr, fb_ratio, tb_max, rate_tau)
            # the LQR's speed reference restarts while the brake still builds up: commanded at its
            # limit, or its input still ramping at the rate limit
            building = False
            if fb_ratio > 0.0 and use_lqr and emergency:
                building = max(cbf, cbr) >= tb_max or (rate_step > 0.0 and max(cbf - upf, cbr - upr) > rate_step)
            tbf = actuator_one(i, 0, cbf, slot, dead_steps, rate_step, lag_gain, act_buf, act_held, lag_torque)
            tbr = actuator_one(i, 1, cbr, slot, dead_steps, rate_step, lag_gain, act_buf, act_held, lag_torque)
            if has_increment or k > 0:   # Newton predictor: last step's increment
                vg, wgf, wgr = v0 + inc_v[i], w0f + inc_w[i, 0], w0r + inc_w[i, 1]
            else:
                vg, wgf, wgr = v0, w0f, w0r
            vn, wfn, wrn, _, conv, _, _, v_dyn = newton_solve(v0, w0f, w0r, vg, wgf, wgr, tbf, tbr, cdf, cdr, h, m, g, lr,
                                                       L, hc, R, J, B, C, D, floor, rest, _MAX_ITER, _TOL_SPEED_MPS)
            if not conv:
                unconverged[i] += 1
            inc_v[i] = vn - v0
            inc_w[i, 0] = wfn - w0f
            inc_w[i, 1] = wrn - w0r
            accel = (v_dyn - v0) / h   # the dynamics' acceleration: the snap to rest is not one
            if record:
                lam_f, lam_r, _, _, fz_f, fz_r, _, _ = tyre_forces_of(v0, w0f, w0r, R, floor, B, C, D, mg, lr, hc, L)
                row = (float(steps0 + k) * h, gap, thr, x0, v0, lead_v_now, 1.0 if det else 0.0, mgap, mv, 1.0 if mdet else 0.0, vd,
                       -decel, float(mode), accel, lam_f, lam_r, slip_ref, slip_ref, w0f, w0r, tbf, tbr, cbf, cbr,
                       cdf, cdr, fz_f, fz_r)
                for c in range(len(row)):
                    log[c, k, i] = row[c]
            if building:
                restart_reference(i, speed_ref, vn)
            x[i] = trapezoid_position(x0, v0, vn, h)
            v[i] = vn
            w[i, 0] = wfn
            w[i, 1] = wrn
            out[0, i] = accel
        out[1, i] = gap_min


def peak_torques_of(config: EgoConfig) -> tuple[float, float]:
    """Brake torque per axle [N m] that holds the controller's tyre at its friction peak while the car
    decelerates at D g: eq. (2.2.2.3) with d lambda/dt = 0, F_i = D F_iz (loads of eq. 2.1.4-2.1.5 at
    mu = D on both axles), dV/dt = -D g, lambda = lambda*:  T_i = D F_iz R + I (1 - lambda*) D g / R.
    More torque than this can only drive the wheel past the peak towards lock."""
    p, t = config.vehicle, config.assumed_tyre
    mg = p.mass_kg * p.g_mps2
    fz_f = front_load_of(t.D, t.D, mg, p.lr_m, p.h_m, p.wheelbase_m)
    wheel = p.wheel_inertia_kgm2 * (1.0 - t.peak_slip) * t.D * p.g_mps2 / p.wheel_radius_m
    return t.D * fz_f * p.wheel_radius_m + wheel, t.D * (mg - fz_f) * p.wheel_radius_m + wheel


def kernel_cached() -> bool:
    """Whether the compiled ego kernel is in numba's disk cache (else the first
    :meth:`Ego.advance` compiles it, about 10 s). A hint for progress messages only."""
    try:
        import os
        return os.path.exists(_advance_kernel._cache._cache_file._index_path)
    except AttributeError:   # another numba version's internals: assume cached, say nothing
        return True


class Ego:
    """A batch of AEB-equipped ego vehicles.

    Parameters
    ----------
    config : vehicle, tyre, controller choice and step size
    initial_speed_mps : (n,) or scalar, speeds at t = 0 with free-rolling wheels [m/s]
    initial_position_m : (n,) or scalar front-bumper positions [m]
    lqr_schedule : optional shared LQR gain schedule
    rng : random generator of the leader sensor; required only if ``config.sensor`` has
        noise or dropouts (ValueError otherwise), unused if not

    Raises
    ------
    ValueError
        if the sensor needs random numbers and ``rng`` is None
    """

    def __init__(self, config: EgoConfig, initial_speed_mps, initial_position_m=0.0,
                 lqr_schedule: GainSchedule | None = None, *, rng: np.random.Generator | None = None) -> None:
        if config.sensor.is_random and rng is None:
            raise ValueError("Ego: EgoConfig.sensor has noise or dropouts, so Ego(..., rng=...) needs a "
                             "numpy.random.Generator")
        self.config = config
        self.plant = Plant(config.vehicle, config.tyre, config.model)
        self.state = EgoState.rolling(initial_speed_mps, initial_position_m, config.vehicle.wheel_radius_m)
        self.controller = AEBController(config, self.state.speed_mps, lqr_schedule)
        self.sensor = LeadSensor(config.sensor, self.state.n, config.step_s, rng)
        act = config.actuator
        self.brake_actuator = BrakeActuator(act.dead_time_s, act.torque_rate_limit_Nmps, act.brake_lag_s,
                                            self.state.n, config.step_s)
        self.brake_lag = self.brake_actuator.lag
        self.time_s = 0.0
        self._steps = 0
        self.last_accel_mps2 = np.zeros(self.state.n)
        self.has_braked = np.zeros(self.state.n, dtype=bool)   # any AEB braking so far
        self.unconverged_steps = np.zeros(self.state.n, dtype=np.int64)  # Newton diagnostics
        self._increment: tuple[np.ndarray, np.ndarray] | None = None  # last step's (dV, domega), Newton predictor
        p, t, mp = config.vehicle, config.tyre, config.model
        self._plant_par = np.array([p.mass_kg, p.g_mps2, p.lr_m, p.wheelbase_m, p.h_m, p.wheel_radius_m,
                                    p.wheel_inertia_kgm2, t.B, t.C, t.D, mp.slip_speed_floor_mps,
                                    mp.rest_speed_mps, p.mass_kg * p.g_mps2])
        lag = self.brake_lag
        ba = self.brake_actuator
        self._plant_par = np.append(self._plant_par, [float(lag.tau_s != 0.0), lag.gain, ba.dead_steps,
                                                      ba.rate_step_Nm,
                                                      feedback_ratio_of(act.brake_lag_s, act.feedback_time_s,
                                                                        config.step_s, act.dead_time_s,
                                                                        act.torque_rate_limit_Nmps),
                                                      act.max_brake_torque_Nm,
                                                      act.torque_rate_limit_Nmps * act.brake_lag_s,
                                                      *(peak_torques_of(config) if ba.dead_steps > 0 or ba.rate_step_Nm > 0
                                                        else (np.inf, np.inf))])
        self._sensor_par = np.array(self.sensor.kernel_params(), dtype=float)
        self._sensor_ideal = config.sensor.is_ideal
        self._inc_v = np.zeros(self.state.n)          # Newton predictor, updated in place by the kernel
        self._inc_w = np.zeros((self.state.n, 2))
        self._inputs = np.empty((6, self.state.n))
        self._no_draws = np.zeros((3, 0, 0))    # the ideal sensor draws nothing
        self._no_log = np.empty((_N_LOG, 0, 0))
        self._last_duration, self._last_K = None, 0

    @property
    def n(self) -> int:
        return self.state.n

    def substeps_for(self, duration_s: float) -> int:
        """Number of ego steps in ``duration_s``; it must be a whole multiple of the step."""
        k = round(duration_s / self.config.step_s)
        if k < 1 or abs(k * self.config.step_s - duration_s) > 1e-9 * max(1.0, duration_s):
            raise ValueError(f"outer step {duration_s} s is not a whole multiple of EgoConfig.step_s = {self.config.step_s} s")
        return k

    def advance(self, duration_s: float, lead_rear_pos_m, lead_speed_mps, leader_detected,
                recorder: Recorder | None = None, lead_accel_mps2=0.0, driver_speed_mps=None,
                target=None) -> np.ndarray:
        """Advance all egos by ``duration_s`` with the leader information of this outer step.

        Parameters
        ----------
        duration_s : outer step [s], a whole multiple of ``config.step_s``
        lead_rear_pos_m, lead_speed_mps : (n,) leader rear bumper [m] and speed [m/s]
            at the start of the outer step (ignored where no leader)
        leader_detected : (n,) bool
        recorder : if given, one sample is recorded per substep
        lead_accel_mps2 : (n,) the leader's last reported acceleration [m/s^2]; the
            leader is extrapolated with it (never below standstill) inside the step
        target : optional (n,) bool, whether the leader is an AEB target (Algorithm 1's
            "braking/slow moving leading vehicle detected"); by default every detected
            leader is one. The gap is computed and logged wherever a leader is detected.
        driver_speed_mps : optional (n,) speed a driver model asks for during this step
            [m/s] (traffic runs; NaN or None: the paper's speed regulator alone)

        Returns
        -------
        (n,) the smallest gap seen at the substeps [m] (<= 0 means contact)
        """
        h = self.config.step_s
        n = self.n
        if duration_s == self._last_duration:
            K = self._last_K
        else:
            K = self.substeps_for(duration_s)
            self._last_duration, self._last_K = duration_s, K
        inp = self._inputs     # (6, n), rewritten every call
        vals = (lead_rear_pos_m, lead_speed_mps, lead_accel_mps2, leader_detected,
                True if target is None else target, np.nan if driver_speed_mps is None else driver_speed_mps)
        if n == 1 and {type(a) for a in vals} <= _PY_SCALARS:   # one vehicle, plain numbers (co-simulation)
            inp[:, 0] = vals
        else:
            for row, a in enumerate(vals):
                inp[row] = a
        s = self.state        # copied: a state handed out stays as it was
        x = np.array(s.position_m, dtype=float, order="C")
        v = np.array(s.speed_mps, dtype=float, order="C")
        w = np.array(s.wheel_speed_radps, dtype=float, order="C")
        sensor = self.sensor
        ideal = self._sensor_ideal
        z = self._no_draws if ideal else sensor.draw(K)
        record = recorder is not None
        log = np.empty((_N_LOG, K, n)) if record else self._no_log
        out = np.empty((2, n))
        _advance_kernel(
            K, h, self._steps, self._increment is not None, inp, x, v, w, self._inc_v, self._inc_w,
            self._plant_par, self.brake_lag.torque_Nm, self.brake_actuator.held_Nm,
            self.brake_actuator.buffer_Nm, ideal, sensor._count, self._sensor_par, z,
            sensor._buf_gap, sensor._buf_speed, sensor._buf_det, sensor._held_gap, sensor._held_speed,
            sensor._held_det, self.has_braked, self.unconverged_steps, out, record, log,
            *self.controller.kernel_args())
        if not ideal:
            sensor._count += K
        if record:
            recorder.record_packed(LOG_COLUMNS, log, _LOG_DTYPES)
        self.state = EgoState(x, v, w)
        self._increment = (self._inc_v, self._inc_w)
        self.last_accel_mps2 = out[0]
        self._steps += K
        self.time_s = self._steps * h
        return out[1]
