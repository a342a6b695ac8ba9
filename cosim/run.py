"""Run one scenario: SUMO traffic and lead through the two-way bridge, the AEB ego in Python.

Per SUMO step: the ego advances its substeps on what its sensor sees of the leader
SUMO reports (gap, speed, acceleration), then the bridge puts the ego's new position
and speed into SUMO, drives the scripted lead, injects hard braking and steps SUMO.

What counts as a target (Algorithm 1's "a braking/slow moving leading vehicle is
detected"): a leader within sensor range that is slower than the ego or braking
harder than ``BRAKING_LEADER_MPS2``. A leader at the ego's speed that is not braking
is no threat, whatever the gap.

The run ends at contact (ego into leader, judged on our gap), when the ego has been at
rest for ``SETTLE_S`` behind a stopped leader, ``END_OF_ROAD_M`` before the road ends,
or at ``duration_s``. A Euro NCAP test also ends as the protocol says when the ego,
after braking, is slower than a moving target. The outcome's ``end_reason`` says which:
"contact", "at_rest", "slower_than_target", "end_of_road" or "duration".

:func:`run_controllers` runs one scenario with several controllers at the cost of their
differences: their egos share one SUMO until they first part, and the process forks there
(a batch's traffic samples run this way; the outcomes are those of :func:`run_scenario`).
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from tqdm import tqdm

from aeb.driver import attentive_at, distraction_episodes
from aeb.ego import LOG_COLUMNS, Ego, kernel_cached
from aeb.params import (
    ActuatorParams,
    DriverParams,
    EgoConfig,
    LQRParams,
    ModelParams,
    PIDParams,
    SensorParams,
    SMCParams,
    SupervisorParams,
    TTCAEBParams,
    TyreParams,
    VehicleParams,
)
from aeb.recorder import Recorder
from aeb.slip_lqr import GainSchedule
from analysis.outcomes import REARM_S, outcome_record
from cosim import bridge as bridge_module
from cosim.bridge import EgoBridge
from cosim.event_proposal import (
    TiltedUniform,
    boost_episodes,
    empty_stats,
    episodes_process,
    importance_rng,
)
from cosim.gain_cache import gain_schedule
from aeb.switching import MODE_NAMES
from cosim.shared_start import ForkedCopies, can_share_start
from cosim.scenario import Scenario, ScenarioError, aeb_values

if TYPE_CHECKING:  # imported where a trace is made: a batch worker never needs pandas (0.25 s of its start)
    import pandas as pd

KMH = 1.0 / 3.6  # km/h -> m/s

BRAKING_LEADER_MPS2 = 2.0  # a leader decelerating harder than this is a threat [m/s^2]
#: A leader is "slower than the ego" only when the closing speed exceeds this [m/s]
#: (0.18 km/h): a leader at the ego's speed, up to SUMO's rounding of it, is no threat.
CLOSING_TOLERANCE_MPS = 0.05
SETTLE_S = 0.5  # end once ego (and leader) have been at rest this long [s]
END_OF_ROAD_M = 20.0  # end the run this far before the end of the road [m]
#: Gravity for the lead's friction limit: a scripted lead brakes and accelerates at most
#: at D * g, D the road's peak friction (the ego's plant uses VehicleParams.g_mps2, also 9.81).
LEAD_G_MPS2 = 9.81
#: Columns the runner adds per SUMO step (repeated over the ego substeps of the step).
#: ``sumo_ego_speed_mps``: the ego's speed in SUMO when SUMO reported this step's surroundings
#: (the ego's at the step's start, as the bridge mirrored it) [m/s]; the follower closes in on
#: the ego at ``follower_speed_mps - sumo_ego_speed_mps``.
SUMO_COLUMNS = (
    "leader_id",
    "lead_accel_mps2",
    "follower_id",
    "follower_gap_m",
    "follower_speed_mps",
    "sumo_ego_speed_mps",
    "sumo_collision",
)


def follower_record(min_ttc_s: float, max_drac_mps2: float, min_thw_s: float) -> dict:
    """The follower's surrogate safety measures toward the ego, as the outcome keeps them (NaN:
    none qualified), from the extremes :func:`run_scenario` accumulates online per SUMO step.

    Those are the same expressions, on the same numbers, as
    :func:`analysis.outcomes.follower_measures` over a trace's ``follower_gap_m``,
    ``follower_speed_mps - sumo_ego_speed_mps`` and ``follower_speed_mps`` (so the online outcome
    equals the trace's bit for bit): min TTC = max(gap, 0) / closing while closing, max DRAC =
    closing^2 / (2 gap) while closing with gap > 0 [m/s^2], min THW = max(gap, 0) / follower
    speed while it moves [s]. Gap [m]: bumper to bumper (inf: no follower).
    """

    def finite(x):
        return x if math.isfinite(x) else math.nan

    return {
        "follower_min_ttc_s": finite(min_ttc_s),
        "follower_max_drac_mps2": finite(max_drac_mps2),
        "follower_min_thw_s": finite(min_thw_s),
    }


#: The spawn key of a run's distraction episodes in its seed's SeedSequence (a stream apart from the traffic's).
DISTRACTION_STREAM = 7
#: A contact counts as a crash after a cut-in when the last cut-in (``[traffic.cut_ins]``) was at most
#: this long before it [s]: the ego's reaction to the new leader is then what decided it.
CUT_IN_WINDOW_S = 5.0


@dataclass
class RunResult:
    """A finished run: the per-step log and the outcome record."""

    scenario: Scenario
    trace: pd.DataFrame
    outcome: dict
    #: simulated time [s] up to which this run shared its SUMO with other controllers' runs
    #: (:func:`run_controllers`; 0 for a run alone)
    shared_until_s: float = 0.0


def trace_frame(recorder: Recorder, vehicle: int = 0) -> pd.DataFrame:
    """The per-step log of one ego of a batch as a DataFrame (SI units in column names).

    Conventions: a quantity of a vehicle that is not there (no leader, no follower, or a
    leader the sensor does not report) is NaN, never inf; an absent vehicle's id is "".
    Accelerations are signed, negative when braking.
    """
    import pandas as pd

    cols = {k: v[:, vehicle] for k, v in recorder.columns().items()}
    df = pd.DataFrame(cols)
    df["mode"] = pd.Categorical(df["mode"].map(MODE_NAMES), categories=list(MODE_NAMES.values()))
    absent = ~df["leader_detected"].to_numpy(dtype=bool)
    for c in ("gap_m", "lead_speed_mps"):
        df.loc[absent, c] = np.nan
    unseen = ~np.isfinite(df["measured_gap_m"].to_numpy())
    for c in ("measured_gap_m", "measured_lead_speed_mps"):
        df.loc[unseen, c] = np.nan
    df["lead_position_m"] = df["ego_position_m"] + df["gap_m"]
    return df


def log_bytes_estimate(sc: Scenario) -> float:
    """Memory the per-step log of ``sc`` needs at its peak [bytes] (an upper estimate).

    Rows: one per ego step, or per SUMO step with a decimated trace. Each row holds the
    ego's log columns plus the SUMO columns as 8-byte values; building the DataFrame
    holds about three copies at once (packed blocks, columns, frame).
    """
    step = sc.ego_step_s if sc.effective_trace_resolution() == "ego_step" else sc.sumo_step_s
    rows = sc.duration_s / step
    columns = len(LOG_COLUMNS) + len(SUMO_COLUMNS) + 1
    return 3.0 * rows * columns * 8.0


def available_memory_bytes() -> float:
    """Memory available to a new allocation [bytes]: MemAvailable on Linux, else physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def check_log_fits(sc: Scenario, available_bytes: float | None = None) -> None:
    """Refuse, before the run, a log that would take more than half the available memory."""
    need = log_bytes_estimate(sc)
    have = available_memory_bytes() if available_bytes is None else available_bytes
    if need > 0.5 * have:
        res = sc.effective_trace_resolution()
        raise ScenarioError(
            f"duration_s = {sc.duration_s:g} with ego_step_s = {sc.ego_step_s:g} and trace_resolution = "
            f"{res!r} needs a log of about {need / 1e9:.1f} GB, more than half of the {have / 1e9:.1f} GB available; "
            'use trace_resolution = "sumo_step", a larger ego_step_s or a shorter duration_s'
        )


def friction_tyre(value) -> TyreParams:
    """A road friction preset name or a peak friction D (with the paper's B, C)."""
    if isinstance(value, str):
        from aeb.road import friction_preset

        return friction_preset(value)
    return TyreParams(D=float(value))


@functools.lru_cache(maxsize=1)
def _table1_parts() -> dict:
    """EgoConfig's default vehicle, PID, SMC, LQR and model parameters (Table 1), built and validated
    once: they are frozen, so every scenario's config can share them (a batch builds one per scenario)."""
    return {
        "vehicle": VehicleParams(),
        "pid": PIDParams(),
        "smc": SMCParams(),
        "lqr": LQRParams(),
        "model": ModelParams(),
    }


def ego_config(sc: Scenario, controller: str | None = None) -> EgoConfig:
    """The ego of Table 1 with the scenario's friction, estimate, steps and the :mod:`aeb`
    parameters its keys set (:func:`cosim.scenario.aeb_values`: margin, sensor, brake chain,
    supervisor, and the baselines' ``[ttc_aeb]`` and ``[driver]``, which are in every config and
    read only by the controller that uses them)."""
    tyre = friction_tyre(sc.road_friction)
    assumed = None if sc.assumed_friction == "same" else friction_tyre(sc.assumed_friction)
    values: dict[type, dict] = {}
    for part in (sc, sc.sensor, sc.actuator, sc.supervisor, sc.ttc_aeb, sc.driver):
        for record, kw in (aeb_values(part) if part is sc else _section_values(part)).items():
            values.setdefault(record, {}).update(kw)
    return EgoConfig(
        tyre=tyre,
        controller_tyre=assumed,
        **_table1_parts(),
        supervisor=_record(SupervisorParams, values[SupervisorParams]),
        controller=controller or sc.controller,
        step_s=sc.ego_step_s,
        actuator=_record(ActuatorParams, values[ActuatorParams]),
        sensor=_record(SensorParams, values[SensorParams]),
        ttc_aeb=_record(TTCAEBParams, values[TTCAEBParams]),
        driver=_record(DriverParams, values[DriverParams]),
    )


@functools.lru_cache(maxsize=256)
def _section_values(section) -> dict:
    """:func:`cosim.scenario.aeb_values` of a frozen section (a batch's samples share most of theirs)."""
    return aeb_values(section)


def _record(record: type, kw: dict):
    """``record(**kw)``, built and checked once per distinct set of values (records are frozen)."""
    # repr in the key: 0.0 and -0.0 (or 1 and True) are equal as keys but not the same value
    return _record_of(record, tuple((k, v, repr(v)) for k, v in kw.items()))


@functools.lru_cache(maxsize=1024)
def _record_of(record: type, items: tuple):
    return record(**{k: v for k, v, _ in items})


def lead_setup(sc: Scenario):
    """(initial gap [m], initial speed [m/s], speed profile, length [m]) of the scripted lead, or None."""
    from cosim import manoeuvre as mv

    if sc.ncap is not None:
        test = sc.ncap_test()
        return test.initial_gap_m, test.target_profile().speed(0.0), test.target_profile(), 4.5
    if sc.lead is None:
        return None
    L = sc.lead
    if L.csv:
        profile = L.recorded_trace()
        v0 = profile.speed(0.0)
    else:
        v0 = L.initial_speed_kmh * KMH
        segs = [
            mv.Hold(s.hold_s)
            if s.hold_s is not None
            else mv.ChangeSpeed(s.change_to_kmh * KMH, s.accel_mps2, ramp_s=s.ramp_s)
            for s in L.segments
        ]
        profile = mv.PiecewiseProfile(v0, tuple(segs), t_start_s=L.start_delay_s or 0.0)
    return L.gap_m, v0, profile, L.length_m


def is_threat(leader_id: str, leader_speed: float, leader_accel: float, ego_speed: float) -> bool:
    """Algorithm 1's condition on the leader: present and slower than the ego (by more than
    :data:`CLOSING_TOLERANCE_MPS`), standing while the ego moves, or braking harder than
    :data:`BRAKING_LEADER_MPS2`. (A standing leader stays a target down to the ego's own
    standstill, so the AEB holds the ego behind it instead of letting go at 0.05 m/s.)"""
    return bool(leader_id) and (
        leader_speed < ego_speed - CLOSING_TOLERANCE_MPS
        or (leader_speed <= 0.0 < ego_speed)
        or leader_accel < -BRAKING_LEADER_MPS2
    )


_ANNOUNCED = False


def announce_kernel_compile() -> bool:
    """Say on stderr, once per process, that the ego kernel is about to be compiled when it is
    not in numba's disk cache (after installing or editing ``aeb/``), so that a first command
    does not sit silent. Returns whether it said so."""
    global _ANNOUNCED
    if _ANNOUNCED or kernel_cached():
        return False
    _ANNOUNCED = True
    print("aeb-cosim: compiling the ego kernel (once after install, about 15 s) ...", file=sys.stderr, flush=True)
    return True


def run_scenario(
    sc: Scenario,
    controller: str | None = None,
    lqr_schedule: GainSchedule | None = None,
    progress: bool = False,
    trace: bool = True,
    extra_sumo_args: tuple[str, ...] = (),
) -> RunResult:
    """Run ``sc`` (optionally with another controller) and return trace and outcome.

    ``trace=False``: keep no per-step log (the result's ``trace`` is None) and compute
    the outcome online, from the ego kernel's accumulators and per-step bookkeeping of
    the follower and the leader id (what a Monte Carlo batch does); the outcome's keys
    are then those of :data:`cosim.batch.chunk_runner.OUTCOME_COLUMNS` plus the run's own (no
    paper summary), with the same values as from the full log.

    ``progress``: show simulated and wall time on a terminal (tqdm; nothing when stderr
    is not a terminal), and say so when the ego kernel is about to be compiled.
    Raises :class:`cosim.scenario.ScenarioError` before starting SUMO if the log would
    not fit in memory (:func:`check_log_fits`).

    ``extra_sumo_args``: further SUMO command-line tokens for this run
    (:class:`cosim.bridge.EgoBridge`), e.g. SUMO's SSM device for a cross-check of the
    surrogate safety measures (tests/surrogate_test.py).
    """
    return _run(sc, (controller,), lqr_schedule, progress, trace, extra_sumo_args)[0]


#: run_scenario's progress bar when it shows none
_NO_BAR = contextlib.nullcontext()


def run_controllers(sc: Scenario, controllers, share_start: bool | None = None) -> list[RunResult]:
    """:func:`run_scenario` of ``sc`` with each of ``controllers``, without traces, in order;
    the same outcomes as one run per controller, bit for bit (tested), at less cost.

    With common random numbers every controller's run is the same, to the bit, until its
    ego does something another's does not: in traffic the AEB's first emergency braking,
    which the controllers' slip control tracks differently, came 4.5-16.4 s into 11 of 12
    sampled 30 s runs of ``examples/traffic_mc.toml`` (never in one). So the controllers'
    egos run side by side on one SUMO while every one of them puts the same position and
    speed (the same bits) into SUMO and ends the step alike; at the first step where they
    differ the process forks (:func:`os.fork`, so SUMO, the traffic and its random streams
    are copied as they are), each copy goes on with the egos that still agree, and the
    copies' outcomes come back through a pipe. What is shared is SUMO's start, the warm
    state's load and every SUMO step before that point.

    ``share_start``: None decides by :func:`can_share_start`; False runs one after the
    other. A copy that fails (or dies) has its controllers run again alone. The outcome's
    ``wall_time_s`` of a run that shared its start counts that start in full.
    """
    controllers = tuple(controllers)
    if share_start is None:
        share_start = can_share_start()
    if len(controllers) < 2 or not share_start:
        return [run_scenario(sc, c, trace=False) for c in controllers]
    copies = ForkedCopies(len(controllers))
    try:
        got = _run(sc, controllers, None, False, False, (), copies)
        got.update(copies.collect())
    except BaseException as exc:
        if copies.is_copy:
            copies.exit(None, exc)  # never returns: a copy must not go on into its caller's code
        copies.abandon()
        raise
    if copies.is_copy:
        copies.exit(got)
    return [got[i] if got.get(i) is not None else run_scenario(sc, c, trace=False) for i, c in enumerate(controllers)]


class _ScriptedLead:
    """The scripted lead's commanded speed [m/s] step by step: its profile, capped by the road's
    friction (it is on the same road: it cannot brake or speed up harder than mu g), and what
    it really did (capped at some step, its largest deceleration, its manoeuvre over)."""

    def __init__(self, profile, speed_mps: float, limit_mps2: float) -> None:
        self.profile = profile
        self.cmd = speed_mps
        self.limit_mps2 = limit_mps2
        self.capped = False
        self.peak_decel_mps2 = 0.0
        #: the profile has ended and the (friction-capped) lead has caught up with it
        self.over = False
        #: when the scripted manoeuvre is over [s] (0 for a constant speed)
        self.end_s = getattr(profile, "t_end_s", 0.0)

    def next(self, t_next: float, dt: float) -> float:
        """The command for the step that ends at ``t_next`` [s]."""
        wanted = self.profile.speed(t_next)
        cmd = min(max(wanted, self.cmd - self.limit_mps2 * dt), self.cmd + self.limit_mps2 * dt)
        self.capped |= abs(cmd - wanted) > 1e-9
        self.peak_decel_mps2 = max(self.peak_decel_mps2, (self.cmd - cmd) / dt)
        self.cmd = cmd
        self.over = t_next >= self.end_s and abs(cmd - wanted) <= 1e-9
        return cmd


class _FollowerWatch:
    """The outcome's follower and leader-id parts, online (a run without a trace): contact and
    smallest gap of the follower, its measures toward the ego (:func:`follower_record`), and how
    often the leader changed."""

    __slots__ = ("contact", "min_gap_m", "min_ttc_s", "max_drac_mps2", "min_thw_s", "leader_changes", "prev_leader")

    def __init__(self) -> None:
        self.contact, self.min_gap_m = False, math.inf
        self.min_ttc_s, self.max_drac_mps2, self.min_thw_s = math.inf, -math.inf, math.inf
        self.leader_changes, self.prev_leader = 0, None

    def update(self, leader_id, gap_m: float, speed_mps: float, ego_speed_mps: float) -> None:
        """One SUMO step: the follower's gap and speed, the ego's speed SUMO has (the step's start)."""
        self.contact |= gap_m <= 0.0
        self.min_gap_m = min(self.min_gap_m, gap_m)
        if math.isfinite(gap_m):  # it closes in on the ego at the speed SUMO has for the ego
            closing = speed_mps - ego_speed_mps
            if closing > 0.0:
                self.min_ttc_s = min(self.min_ttc_s, max(gap_m, 0.0) / closing)
                if gap_m > 0.0:
                    self.max_drac_mps2 = max(self.max_drac_mps2, closing * closing / (2.0 * gap_m))
            if speed_mps > 0.0:
                self.min_thw_s = min(self.min_thw_s, max(gap_m, 0.0) / speed_mps)
        self.leader_changes += self.prev_leader is not None and leader_id != self.prev_leader
        self.prev_leader = leader_id

    def record(self) -> dict:
        return {
            "follower_collision": bool(self.contact),
            "min_follower_gap_m": self.min_gap_m if math.isfinite(self.min_gap_m) else math.nan,
            "leader_changes": int(self.leader_changes),
            **follower_record(self.min_ttc_s, self.max_drac_mps2, self.min_thw_s),
        }


class _SumoColumns:
    """What SUMO reports per step, kept for a trace (:data:`SUMO_COLUMNS`), and how many log rows
    each SUMO step wrote."""

    def __init__(self) -> None:
        self.cols: dict[str, list] = {k: [] for k in SUMO_COLUMNS}
        self.rows_per_step: list[int] = []

    def add(self, rec: Recorder, contact: bool, lid, s_la, fid, s_fgap, s_fs, ego_v, s_col) -> None:
        c = self.cols
        c["leader_id"].append(lid)
        c["lead_accel_mps2"].append(s_la)
        c["follower_id"].append(fid)
        c["follower_gap_m"].append(s_fgap)
        c["follower_speed_mps"].append(s_fs)
        c["sumo_ego_speed_mps"].append(ego_v)
        c["sumo_collision"].append(bool(s_col))
        if contact:
            rec.expand_last()  # the contact step's log is kept at full resolution
        self.rows_per_step.append(rec.last_block_rows)

    def trace(self, rec: Recorder):
        """The trace: the ego's log with SUMO's columns repeated onto its rows."""
        log = trace_frame(rec)
        repeats = np.asarray(self.rows_per_step, dtype=np.int64)
        for key, vals in self.cols.items():  # per SUMO step -> per logged row
            dtype = object if key.endswith("_id") else (bool if key == "sumo_collision" else float)
            col = np.repeat(np.asarray(vals, dtype=dtype), repeats)
            if key == "follower_gap_m":
                col[~np.isfinite(col)] = np.nan  # no follower: NaN, as every absent vehicle's quantity
            log[key] = col
        return log


def _progress_bar(sc: Scenario, controller: str, n_steps: int, dt: float, progress: bool):
    """A tqdm bar of simulated seconds, or none at all (even a disabled tqdm bar starts tqdm's
    monitor thread)."""
    if not progress:
        return _NO_BAR
    announce_kernel_compile()
    return tqdm(
        total=round(n_steps * dt, 3),
        unit="s",
        unit_scale=False,
        desc=f"{sc.name} {controller} (sim s)",
        disable=None,
        leave=False,
        bar_format="{desc}: {n:.1f}/{total:.1f} [{elapsed} wall, {rate_fmt}]",
    )


def _egos(sc: Scenario, cfgs: list, rng, v0: float, lqr_schedule: GainSchedule | None) -> tuple:
    """(the first controller's ego, the other controllers' egos); each other ego gets the sensor
    streams this one gets (the children its generator's seed sequence spawns next)."""
    cfg = cfgs[0]
    if lqr_schedule is None and cfg.controller == "lqr":  # read from the disk cache if there (cosim.gain_cache)
        lqr_schedule = gain_schedule(cfg.vehicle, cfg.assumed_tyre, cfg.lqr)
    ss = rng.bit_generator.seed_seq
    others = [
        Ego(
            c,
            v0,
            sc.ego_start_m,
            lqr_schedule=gain_schedule(c.vehicle, c.assumed_tyre, c.lqr) if c.controller == "lqr" else None,
            rng=np.random.default_rng(
                np.random.SeedSequence(ss.entropy, spawn_key=ss.spawn_key, n_children_spawned=ss.n_children_spawned)
            ),
        )
        for c in cfgs[1:]
    ]
    ego = Ego(cfg, v0, sc.ego_start_m, lqr_schedule=lqr_schedule, rng=rng)
    for e in (ego, *others):
        e.rearm_s = REARM_S
    return ego, others


def _bridge_stepper(bridge: EgoBridge):
    """The bridge's step as a function of (x, v, lead_next, collisions) returning what SUMO
    reports (the fields of :class:`cosim.bridge.Surroundings`), bound once per run."""
    if type(bridge).step is bridge_module.EgoBridge.step:
        return bridge.advance

    # a bridge with a step of its own (a subclass that watches it, an older bridge): through it
    def bridge_advance(x, v, lead_next, collisions, _step=bridge.step):
        s = _step(x, v, lead_next)
        return (
            s.leader_id,
            s.gap_m,
            s.leader_speed_mps,
            s.leader_accel_mps2,
            s.follower_id,
            s.follower_gap_m,
            s.follower_speed_mps,
            s.sumo_collisions,
        )

    return bridge_advance


def _distraction_marks(sc: Scenario) -> tuple[TiltedUniform, TiltedUniform]:
    """The episodes' durations: nominal (uniform) and under the proposal's tilt."""
    d, imp = sc.driver, sc.importance
    tilt = imp.distraction_duration_tilt if imp is not None else 0.0
    return TiltedUniform(d.distraction_min_s, d.distraction_max_s), TiltedUniform(
        d.distraction_min_s, d.distraction_max_s, tilt
    )


def _distraction_boosted(sc: Scenario) -> bool:
    return sc.importance is not None and sc.importance.distraction_boost_per_h > 0


def distraction_schedule(sc: Scenario) -> np.ndarray:
    """The driver's distraction episodes of a run of ``sc`` ((k, 2) rows of start, end [s]; none without
    them), from a stream of the seed's own (:data:`DISTRACTION_STREAM`): the same for every controller;
    under a distraction boost the proposal's extra episodes too, from a stream of their own."""
    d = sc.driver
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(DISTRACTION_STREAM,)))
    episodes = distraction_episodes(
        d.distraction_rate_per_h, d.distraction_min_s, d.distraction_max_s, sc.duration_s, rng
    )
    if _distraction_boosted(sc):
        boosted = _distraction_marks(sc)[1]
        extra = boost_episodes(sc.importance.distraction_boost_per_h, boosted, sc.duration_s, importance_rng(sc.seed))
        episodes = np.concatenate([episodes, extra])
    return episodes


def distraction_columns(sc: Scenario, episodes: np.ndarray, controller: str, t_end_s: float) -> tuple[float, dict]:
    """Under a distraction boost: the log f/q of a run's episodes over [0, ``t_end_s``) and the
    process's statistics columns (else 0.0 and none). Only the ``none`` driver looks away: for the
    other controllers the episodes change nothing, so their ratio is replaced by its expectation, 1
    (no added variance)."""
    if not _distraction_boosted(sc):
        return 0.0, {}
    nominal, boosted = _distraction_marks(sc)
    p = episodes_process(
        episodes, sc.driver.distraction_rate_per_h, sc.importance.distraction_boost_per_h, nominal, boosted, t_end_s
    )
    return (p.log_weight if controller == "none" else 0.0), p.stats("distraction")


def _bridge_of(sc: Scenario, rng, v0: float, lead, ego_length_m: float, extra_sumo_args: tuple[str, ...]) -> EgoBridge:
    """The :class:`EgoBridge` of a run of ``sc`` (not started): its road, traffic and lead (``lead``:
    :func:`lead_setup`'s), the ego at ``v0`` [m/s] and ``ego_length_m`` [m] long."""
    return EgoBridge(
        road=sc.road,
        step_s=sc.sumo_step_s,
        seed=sc.seed,
        rng=rng,
        ego_lane=sc.ego_lane,
        ego_front_m=sc.ego_start_m,
        ego_speed_mps=v0,
        lead=(sc.ego_start_m + lead[0], lead[1], lead[3]) if lead is not None else None,
        traffic=sc.traffic,
        ego_length_m=ego_length_m,
        sensor_range_m=sc.sensor.range_m,
        extra_sumo_args=extra_sumo_args,
        importance=sc.importance,
    )


class _EndRules:
    """When a run ends before its duration, checked after each step (in this order): an Euro NCAP
    test once the braked ego no longer closes in on the target after its manoeuvre
    (``slower_than_target``), the end of the road (``end_of_road``), and the ego at rest behind a
    standing or no leader for ``SETTLE_S`` without a driver (``at_rest``). A contact ends the run
    where it is found."""

    def __init__(self, is_ncap: bool, end_of_road_m: float, no_driver: bool) -> None:
        self.is_ncap = is_ncap
        self.end_of_road_m = end_of_road_m
        self.no_driver = no_driver
        self.rest_since: float | None = None  # since when the ego has been at rest [s]

    def check(self, t_next: float, ego_x: float, ego_v: float, lid: str, lead_v: float, scripted, ego) -> str | None:
        """The end reason at ``t_next`` [s] (the ego at ``ego_x`` [m], ``ego_v`` [m/s]; leader ``lid`` at
        ``lead_v`` [m/s]; ``scripted`` the scripted lead or None), or None to go on."""
        if (
            self.is_ncap
            and lid
            and lead_v > 0.0
            and scripted.over
            and ego_v < lead_v + CLOSING_TOLERANCE_MPS
            and ego.has_braked[0]
        ):
            # Euro NCAP: the test ends when the ego, having braked, no longer closes in (within the
            # threat rule's tolerance), once the target's manoeuvre is over
            return "slower_than_target"
        if ego_x >= self.end_of_road_m:
            return "end_of_road"
        lead_still = (not lid) or lead_v == 0.0
        if ego_v == 0.0 and lead_still and self.no_driver:
            self.rest_since = t_next if self.rest_since is None else self.rest_since
            if t_next - self.rest_since >= SETTLE_S - 1e-9:
                return "at_rest"
        else:
            self.rest_since = None
        return None


def _run(
    sc: Scenario,
    controllers: tuple,
    lqr_schedule: GainSchedule | None,
    progress: bool,
    trace: bool,
    extra_sumo_args: tuple[str, ...],
    copies: ForkedCopies | None = None,
) -> dict:
    """The run of :func:`run_scenario`, with the egos of one or more controllers (several only
    without a trace and with ``copies``: see :func:`run_controllers`): {controller position:
    RunResult} of the egos this process ran."""
    if trace:
        check_log_fits(sc)
    t_wall = time.perf_counter()
    rng = np.random.default_rng(sc.seed)
    cfgs = [ego_config(sc, c) for c in controllers]
    if len(cfgs) > 1 and (trace or copies is None):
        raise ValueError("_run: several controllers only without a trace, with copies")
    lead = lead_setup(sc)
    dt = sc.sumo_step_s
    v0 = sc.ego_speed_kmh * KMH
    sub = int(round(dt / sc.ego_step_s))
    rec = Recorder(every=sub if sc.effective_trace_resolution() == "sumo_step" else 1) if trace else None
    sumo = _SumoColumns() if rec is not None else None
    watch = _FollowerWatch()
    scripted = _ScriptedLead(lead[2], lead[1], friction_tyre(sc.road_friction).D * LEAD_G_MPS2) if lead else None
    n_steps = int(round(sc.duration_s / dt))
    bar = _progress_bar(sc, cfgs[0].controller, n_steps, dt, progress)
    with _bridge_of(sc, rng, v0, lead, cfgs[0].vehicle.length_m, extra_sumo_args) as bridge, bar:
        sur = bridge.start()
        # what SUMO reports around the ego, per step (the fields of cosim.bridge.Surroundings; EgoBridge.advance)
        lid, s_gap, s_ls, s_la, fid, s_fgap, s_fs, s_col = (
            sur.leader_id,
            sur.gap_m,
            sur.leader_speed_mps,
            sur.leader_accel_mps2,
            sur.follower_id,
            sur.follower_gap_m,
            sur.follower_speed_mps,
            sur.sumo_collisions,
        )
        # SUMO's start, the traffic warm-up (made or loaded) and the insertion [s of wall time]
        warmup_wall_s = time.perf_counter() - t_wall
        ego, others = _egos(sc, cfgs, rng, v0, lqr_schedule)
        if copies is not None:
            copies.bridge = bridge
        driver = sc.ego_set_speed_kmh * KMH if sc.ego_set_speed_kmh is not None else None
        end_reason = "duration"
        steps_done = 0
        threat_rule = sc.sensor.target_rule == "threat"
        is_ncap = sc.ncap is not None
        ends = _EndRules(is_ncap, bridge.length_m - END_OF_ROAD_M, driver is None)
        # per step, bound once: the bridge's step and the ego's (with a log: Ego.advance; without: advance_one)
        bridge_advance = _bridge_stepper(bridge)
        driver_speed = bridge.driver_speed
        bar_update = bar.update if bar is not _NO_BAR and not bar.disable else None
        ego_advance = ego.advance
        ego_advance_one = ego.advance_one
        watch_update = watch.update
        st = ego.state
        ego_x, ego_v = float(st.position_m[0]), float(st.speed_mps[0])
        # the driver's distraction episodes (controller "none"), from a stream of their own: the same for
        # every controller of a sample, and no draw at all without them (aeb.driver.distraction_episodes)
        episodes = distraction_schedule(sc)
        attentive = True
        for k in range(n_steps):
            if len(episodes):
                attentive = attentive_at(episodes, k * dt)
            # ego_x, ego_v: the ego's state at this step's start (its state after the last step)
            if threat_rule:  # is_threat, inline
                threat = bool(lid) and (
                    s_ls < ego_v - CLOSING_TOLERANCE_MPS or (s_ls <= 0.0 < ego_v) or s_la < -BRAKING_LEADER_MPS2
                )
            else:
                threat = bool(lid)
            if lid:
                gap, lead_x, lead_v, lead_a = s_gap, ego_x + s_gap, s_ls, s_la
            else:
                gap, lead_x, lead_v, lead_a = math.inf, ego_x + 1e9, 0.0, 0.0
            if rec is not None:
                driver_cmd = driver_speed(driver, ego_v, gap, lead_v) if driver is not None else None
                min_gap = ego_advance(
                    dt,
                    lead_x,
                    lead_v,
                    bool(lid),
                    rec,
                    lead_accel_mps2=lead_a,
                    driver_speed_mps=driver_cmd,
                    target=threat,
                    attentive=attentive,
                )[0]
            else:
                driver_cmd = driver_speed(driver, ego_v, gap, lead_v) if driver is not None else math.nan
                min_gap = ego_advance_one(dt, lead_x, lead_v, bool(lid), lead_a, driver_cmd, threat, attentive)
                if others:  # the other controllers' egos, on the same inputs; a fork where they part
                    gaps = [min_gap] + [
                        e.advance_one(dt, lead_x, lead_v, bool(lid), lead_a, driver_cmd, threat, attentive)
                        for e in others
                    ]
                    ego, others, min_gap = copies.split([ego, *others], gaps, bool(lid), is_ncap, (k + 1) * dt)
                    ego_advance_one = ego.advance_one
            steps_done = k + 1
            contact = bool(lid) and min_gap <= 0.0  # judged on our gap
            if sumo is not None:
                sumo.add(rec, contact, lid, s_la, fid, s_fgap, s_fs, ego_v, s_col)
            else:
                watch_update(lid, s_fgap, s_fs, ego_v)
            if contact:
                end_reason = "contact"
                break
            t_next = (k + 1) * dt
            if bar_update is not None:
                bar_update(dt)
            lead_next = scripted.next(t_next, dt) if scripted is not None else None
            st = ego.state
            ego_x, ego_v = float(st.position_m[0]), float(st.speed_mps[0])
            lid, s_gap, s_ls, s_la, fid, s_fgap, s_fs, s_col = bridge_advance(ego_x, ego_v, lead_next, rec is not None)
            ended = ends.check(t_next, ego_x, ego_v, lid, s_ls, scripted, ego)
            if ended is not None:
                end_reason = ended
                break
        events = {
            "hard_braking_events": bridge.hard_braking_events,
            "rejected_arrivals": bridge.rejected_arrivals,
            "cut_ins": bridge.cut_ins,
            "cut_ins_skipped": bridge.cut_ins_skipped,
            "stops": bridge.stops,
            "stops_skipped": bridge.stops_skipped,
            # the ego struck a leader that had cut in within CUT_IN_WINDOW_S before the contact
            "cut_in_collision": end_reason == "contact"
            and steps_done * dt - bridge.last_cut_in_s <= CUT_IN_WINDOW_S + 1e-9,
            # log f/q of the traffic's events under the proposal of [importance] (0.0 without one)
            "event_log_weight": bridge.event_log_weight,
            **empty_stats(),  # the boosted processes' statistics (empty without a proposal)
            **bridge.event_stats(),
        }
    shared_s = (
        0.0 if copies is None else (copies.alone_since_s if copies.alone_since_s is not None else steps_done * dt)
    )
    run = {
        "end_reason": end_reason,
        "sim_time_s": steps_done * dt,
        "trace_resolution": sc.effective_trace_resolution(),
        "lead_peak_decel_mps2": scripted.peak_decel_mps2 if scripted is not None else math.nan,
        "lead_decel_capped": scripted.capped if scripted is not None else False,
        **events,
    }
    complete = end_reason == "contact" or (scripted is not None and scripted.over)
    results = {}
    for index, e in zip(copies.index if copies is not None else (0,), [ego, *others]):
        log = sumo.trace(rec) if sumo is not None else None
        outcome = _outcome(sc, e, cfgs[index].controller, log, watch, run, complete, t_wall, warmup_wall_s)
        log_weight, stats = distraction_columns(sc, episodes, cfgs[index].controller, run["sim_time_s"])
        outcome["event_log_weight"] = run["event_log_weight"] + log_weight
        outcome.update(stats)
        results[index] = RunResult(sc, log, outcome, shared_s)
    return results


def _outcome(sc, ego, controller, log, watch, run, complete, t_wall, warmup_wall_s) -> dict:
    """One ego's outcome record: from its trace, or from its accumulators and the follower's
    watch; then the run's facts (``run``: how it ended, the scripted lead, SUMO's events), and
    an NCAP test's score if it played out (``complete``: contact, or the target's manoeuvre over)."""
    if log is not None:
        outcome = outcome_record(log)
    else:
        outcome = ego.outcome_record(0)
        outcome.pop("ego_steps")
        outcome.update(watch.record())
    outcome.update(
        {
            "scenario": sc.name,
            "controller": controller,
            **run,
            "distance_m": ego.distance_m(0),
            "unconverged_steps": int(ego.unconverged_steps[0]),
            "wall_time_s": time.perf_counter() - t_wall,
            "warmup_wall_s": warmup_wall_s,
        }
    )
    if sc.ncap is not None:
        from cosim.ncap import impact_score

        test = sc.ncap_test()
        outcome.update(
            {
                "family": test.family,
                "test_id": test.test_id,
                "manoeuvre_complete": complete,
                "score": impact_score(test.family, outcome["impact_relative_speed_kmh"]) if complete else math.nan,
            }
        )
    return outcome


def run_ncap_test(test, controller: str) -> dict:
    """One Euro NCAP test as a results row; an exception becomes the row's ``error``.

    The row holds the test's inputs (the test fields, and the scenario's as
    :func:`cosim.outputs.scenario_record` gives them, ``scenario_toml`` included) and its
    outcome, ``end_reason`` and ``final_gap_m`` among them.
    """
    from cosim.outputs import scenario_record
    from cosim.scenario import load_scenario

    row = {
        "controller": controller,
        "family": test.family,
        "test_id": test.test_id,
        "ego_speed_kmh": test.ego_speed_kmh,
        "target_speed_kmh": test.target_speed_kmh,
        "target_decel_mps2": test.target_decel_mps2,
        "headway_m": test.headway_m,
        "error": "",
    }
    try:
        overrides = [f"ego_speed_kmh={test.ego_speed_kmh}", f"ncap.target_speed_kmh={test.target_speed_kmh}"]
        if test.family == "CCRb":
            overrides += [f"ncap.target_decel_mps2={test.target_decel_mps2}", f"ncap.headway_m={test.headway_m}"]
        sc = replace(load_scenario(test.family.lower(), overrides), controller=controller)
        row.update(scenario_record(sc))
        o = run_scenario(sc).outcome
        row.update(
            {
                k: o[k]
                for k in (
                    "collision",
                    "impact_speed_kmh",
                    "impact_relative_speed_kmh",
                    "min_gap_m",
                    "final_gap_m",
                    "min_ttc_s",
                    "t_first_activation_s",
                    "peak_decel_mps2",
                    "end_reason",
                    "sim_time_s",
                    "wall_time_s",
                )
            }
        )
        row["score"] = o["score"]
        if not o["manoeuvre_complete"]:  # ended before the target's manoeuvre played out: a failed test, not a pass
            row["error"] = (
                f"IncompleteTest: the run ended ({o['end_reason']}) at t = {o['sim_time_s']:g} s, "
                "before the target's manoeuvre was over"
            )
    except Exception as exc:  # noqa: BLE001 - one failed test must not lose the others' results
        row["error"] = f"{type(exc).__name__}: {exc}"
    return row
