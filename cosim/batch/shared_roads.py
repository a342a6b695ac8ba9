"""Many lead-vehicle scenarios in one SUMO process: one scenario per road of K disconnected roads.

libsumo runs one simulation per process, and a lead-vehicle scenario (a scripted lead
and the ego, no traffic) keeps SUMO almost idle: the per-scenario cost is the ego model,
Python and TraCI overhead. So a batch puts K scenarios side by side, each on its own copy of the
straight test road (3000 m, one lane, 250 km/h; the copies are 50 m apart and not
connected, so SUMO's leader search never crosses from one to another), and advances
all K egos together in one :meth:`aeb.ego.Ego.advance` call per SUMO step, each with
its own parameter record (friction, sensor, brake, margin, SMC or LQR). When a
scenario ends its slot is refilled with the next one at once: no waiting for the
slowest of a wave.

Each slot does what :func:`cosim.run.run_scenario` does for one scenario, step for
step and in the same order (threat rule, ego advance, contact, the lead's friction cap,
the end conditions), so a scenario gives the same outcome here as alone (tested to
1e-9). Differences of the mechanics, none of them visible in the outcome:

- the ego is mirrored with ``vehicle.moveTo`` (lane position, no map matching) to the
  position from which SUMO's ballistic update, dt (v_prev + v_new) / 2, ends exactly
  where the ego model is;
- a slot's vehicles are added with ``vehicle.add`` and put in place with ``moveTo``
  (which inserts them at once, with no insertion check, like the route file's
  ``insertionChecks="none"``) one step's travel behind their start, so that after one
  SUMO step they stand exactly where the scenario starts, at its speeds; the slot keeps
  them for its next scenarios, moved back the same way (:meth:`SharedRoads._place`);
- the per-slot calls of a step (mirror, command, leader read) are made from C++ by
  :mod:`cosim.batch._slot_calls` where it is built (the same calls in the same order; the
  Python loops below otherwise);
- the outcome is computed online, from the ego kernel's accumulators
  (:meth:`aeb.ego.Ego.outcome_record`) and per-step Python bookkeeping; no trace.

Randomness stays per scenario: the sensor streams come from the scenario's own seed
(``numpy.random.default_rng(seed)``, spawned exactly as in ``run_scenario``), and
nothing else here is random, so neighbours cannot change a scenario's run.
"""

from __future__ import annotations

import math
import importlib.metadata
import logging
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

import libsumo
from libsumo import _libsumo as _ls
import numpy as np
from aeb.kernel_cache import njit

from aeb.numerics import fmax, fmin
from aeb.ego import Ego
from analysis.outcomes import REARM_S
from cosim import bridge as br
from cosim.event_proposal import empty_stats
from cosim.gain_cache import gain_schedule
from cosim.network import NETWORKS, build_network
from cosim.run import (
    BRAKING_LEADER_MPS2,
    CLOSING_TOLERANCE_MPS,
    END_OF_ROAD_M,
    KMH,
    LEAD_G_MPS2,
    SETTLE_S,
    ego_config,
    friction_tyre,
    lead_setup,
)
from cosim.scenario import Scenario

#: The libsumo release whose C++ symbols cosim/batch/_slot_calls.cpp looks up; any other runs the Python loops.
SLOT_CALLS_LIBSUMO = "1.28"


def libsumo_release() -> str:
    """The installed libsumo wheel's version ("unknown" when its metadata is missing)."""
    try:
        return importlib.metadata.version("libsumo")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def slot_calls_fit(release: str) -> bool:
    """Whether the compiled calls were written for libsumo ``release`` (same major.minor)."""
    return ".".join(release.split(".")[:2]) == SLOT_CALLS_LIBSUMO


try:  # the per-slot libsumo calls in C++ (cosim/batch/_slot_calls.cpp); the Python loops below otherwise
    from cosim.batch import _slot_calls

    if not slot_calls_fit(libsumo_release()):
        logging.getLogger(__name__).warning(
            "libsumo %s is not %s.*, the release cosim.batch._slot_calls was written for: lead batches make their "
            "libsumo calls from Python (the same outcomes, slower)",
            libsumo_release(),
            SLOT_CALLS_LIBSUMO,
        )
        _slot_calls = None
    elif not _slot_calls.load(_ls.__file__):
        _slot_calls = None
except ImportError:
    _slot_calls = None
#: True where the per-slot libsumo calls run from C++ (cosim/batch/_slot_calls.cpp is built and loads).
COMPILED_SLOT_CALLS = _slot_calls is not None

#: Lateral spacing of the road copies [m].
ROAD_SPACING_M = 50.0
#: Scenarios per SUMO process by default (the per-scenario cost is lowest around 100).
DEFAULT_SLOTS = 100


def can_share(sc: Scenario) -> str:
    """ "" if ``sc`` can run on a shared road of this module, else why not (it then runs alone)."""
    if sc.traffic is not None:
        return "it has traffic"
    if sc.road != "straight":
        return f"its road is {sc.road!r}"
    if sc.lead is None and sc.ncap is None:
        return "it has no lead"
    if sc.ego_set_speed_kmh is not None:
        return "it has a driver set speed"
    if sc.ego_lane != 0:
        return "its ego lane is not 0"
    if sc.driver.distraction_rate_per_h > 0:
        return "its driver has distraction episodes"
    if sc.importance is not None and sc.importance.active:
        return "it has a proposal over its events ([importance])"
    return ""


def roads_network(k: int, folder: Path | None = None) -> Path:
    """A SUMO network of ``k`` copies of the straight test road (``road_0`` ... ``road_{k-1}``), built once.

    Same length and speed limit as :data:`cosim.network.NETWORKS` ``["straight"]``;
    cached in ``folder`` (default: a per-user folder under the temp directory), written
    atomically so that processes building it at once do not clash.
    """
    ref = NETWORKS["straight"]
    folder = Path(
        folder or Path(tempfile.gettempdir()) / f"aeb-cosim-nets-{os.getuid() if hasattr(os, 'getuid') else 0}"
    )
    folder.mkdir(parents=True, exist_ok=True)
    net = folder / f"roads-{k}-{int(ref.length_m)}-{ref.speed_limit_mps:.2f}.net.xml"
    if net.is_file():
        return net
    tmp = Path(tempfile.mkdtemp(dir=folder))
    nodes = (
        ["<nodes>"]
        + [
            f'    <node id="s{j}" x="0.00" y="{j * ROAD_SPACING_M:.2f}" type="priority"/>\n'
            f'    <node id="e{j}" x="{ref.length_m:.2f}" y="{j * ROAD_SPACING_M:.2f}" type="priority"/>'
            for j in range(k)
        ]
        + ["</nodes>"]
    )
    edges = (
        ["<edges>"]
        + [
            f'    <edge id="road{j}" from="s{j}" to="e{j}" priority="1" numLanes="1" '
            f'speed="{ref.speed_limit_mps:.2f}"/>'
            for j in range(k)
        ]
        + ["</edges>"]
    )
    (tmp / "r.nod.xml").write_text("\n".join(nodes) + "\n")
    (tmp / "r.edg.xml").write_text("\n".join(edges) + "\n")
    out = build_network(tmp / "r.nod.xml", tmp / "r.edg.xml", tmp / "r.net.xml")
    os.replace(out, net)
    for p in tmp.iterdir():
        p.unlink()
    tmp.rmdir()
    return net


@njit(cache=True)
def _lead_commands(wanted, v0, limit_step, t_end, dt):
    """The scripted lead's commands with its friction cap, as run_scenario makes them step by step.

    ``wanted`` (N + 1,): the profile's speed at k dt (k = 0 unused); ``limit_step``: D g dt
    [m/s]. Returns, per step k: the command [m/s], whether any command so far was capped,
    the largest commanded deceleration so far [m/s^2], whether the manoeuvre is over.
    """
    n = wanted.shape[0]
    cmd = np.empty(n)
    capped = np.zeros(n, dtype=np.bool_)
    peak = np.zeros(n)
    over = np.zeros(n, dtype=np.bool_)
    cmd[0] = v0
    c, cap, pk = v0, False, 0.0
    for k in range(1, n):
        w = wanted[k]
        nxt = min(max(w, c - limit_step), c + limit_step)
        cap = cap or abs(nxt - w) > 1e-9
        pk = max(pk, (c - nxt) / dt)
        c = nxt
        cmd[k] = nxt
        capped[k] = cap
        peak[k] = pk
        over[k] = k * dt >= t_end and abs(nxt - w) <= 1e-9
    return cmd, capped, peak, over


def profile_speeds(profile, times_s: np.ndarray) -> np.ndarray:
    """``profile.speed(t)`` at every time of ``times_s``, the same floats as the scalar calls.

    Compiled for :class:`cosim.manoeuvre.PiecewiseProfile` (:func:`_piecewise_speeds`: same
    expression, same order of operations); any other profile is called per time.
    """
    from cosim.manoeuvre import PiecewiseProfile

    t = np.asarray(times_s, dtype=float)
    if isinstance(profile, PiecewiseProfile):
        table = np.array(
            [(p.t0_s, p.v0_mps, p.a0_mps2, p.jerk_mps3, p.v_lo_mps, p.v_hi_mps) for p in profile._pieces], dtype=float
        ).reshape(-1, 6)
        return _piecewise_speeds(t, table, float(profile.initial_speed_mps))
    return np.array([profile.speed(float(x)) for x in t])


@njit(cache=True)
def _piecewise_speeds(t, table, initial_mps):
    """Speeds [m/s] at the times ``t`` [s] of a piecewise profile whose pieces are the rows of ``table``
    (start [s], v0 [m/s], a0 [m/s^2], jerk [m/s^3], lowest and highest speed [m/s]) in time order;
    ``initial_mps`` before the first piece. What ``_Piece.speed`` computes, operation for operation."""
    out = np.empty(t.shape[0])
    piece = np.searchsorted(table[:, 0].copy(), t, side="right") - 1
    for k in range(t.shape[0]):
        i = piece[k]
        if i < 0:
            out[k] = initial_mps
            continue
        tau = t[k] - table[i, 0]
        v = table[i, 1] + tau * (table[i, 2] + 0.5 * table[i, 3] * tau)
        out[k] = fmin(fmax(v, table[i, 4]), table[i, 5])
    return out


# -- the per-step bookkeeping over the K slots, compiled ----------------------------------------
# One small loop over the slots instead of some forty numpy operations on K-sized arrays per
# SUMO step (their call overhead, not the arithmetic, was the cost). Each helper computes the
# same expressions, operand for operand, as run_scenario's scalar code, so the floats are the same.


@njit(cache=True)
def _ego_inputs(lid_ok, gap, ls, la, ev, ex, threat_rule, lead_x, lead_v, lead_a, target):
    """The ego's leader inputs from what SUMO reported (``lid_ok``, ``gap`` [m], ``ls`` [m/s], ``la``
    [m/s^2]): the leader's rear bumper, speed and acceleration (x + 1e9, 0, 0 without one) and whether it
    is an AEB target (:func:`cosim.run.is_threat` where the slot's sensor uses the threat rule)."""
    for j in range(lid_ok.shape[0]):
        ok = lid_ok[j]
        if ok and threat_rule[j]:
            target[j] = (
                (ls[j] < ev[j] - CLOSING_TOLERANCE_MPS)
                or (ls[j] <= 0.0 and ev[j] > 0.0)
                or la[j] < -BRAKING_LEADER_MPS2
            )
        else:
            target[j] = ok
        lead_x[j] = ex[j] + gap[j] if ok else ex[j] + 1e9
        lead_v[j] = ls[j] if ok else 0.0
        lead_a[j] = la[j] if ok else 0.0


@njit(cache=True)
def _after_advance(
    running,
    lid_ok,
    min_gap,
    steps_done,
    end,
    contact_code,
    x_end,
    v_start,
    v_end,
    dt,
    cmd,
    contact,
    mirror,
    cmd_pos,
    lead_next,
    changed,
    acc_next,
):
    """After the egos' advance: count the step of the running slots, mark contacts (on our gap; end code
    ``contact_code``), and per slot the ego's moveTo position (SUMO then moves it by dt (v_prev + v_new) / 2),
    the lead's next command ``cmd[j, step]`` [m/s], whether it differs from the last one, and the
    acceleration SUMO will report for it, (command - previous command) / dt [m/s^2] (0 at the first
    step). ``mirror``: the running slots without contact, whose vehicles SUMO moves."""
    last = cmd.shape[1] - 1
    for j in range(running.shape[0]):
        if running[j]:
            steps_done[j] += 1
        c = running[j] and lid_ok[j] and min_gap[j] <= 0.0
        contact[j] = c
        if c:
            end[j] = contact_code
        mirror[j] = running[j] and not c
        cmd_pos[j] = x_end[j] - dt * 0.5 * (v_start[j] + v_end[j])
        kk = min(steps_done[j], last)
        lead_next[j] = cmd[j, kk]
        changed[j] = cmd[j, kk] != cmd[j, max(kk - 1, 0)]
        acc_next[j] = (cmd[j, kk] - cmd[j, max(kk - 1, 0)]) / dt if kk > 0 else 0.0


@njit(cache=True)
def _end_conditions(
    running,
    contact,
    ncap,
    lid_ok,
    ls,
    over,
    steps_done,
    n_steps,
    ev,
    ex,
    has_braked,
    length_m,
    dt,
    rest_since,
    end,
    ending,
):
    """run_scenario's end conditions, in its order, for the running slots without contact: the ego slower
    than a Euro NCAP target after its manoeuvre, the end of the road, at rest (behind a standing leader or
    none) for SETTLE_S, the duration. Sets ``end`` (END_CODE) and ``ending``; updates ``rest_since``
    (NaN where not at rest)."""
    last = over.shape[1] - 1
    for j in range(running.shape[0]):
        ending[j] = False
        live = running[j] and not contact[j]
        k = steps_done[j]
        t_next = k * dt
        slower = (
            live
            and ncap[j]
            and lid_ok[j]
            and ls[j] > 0.0
            and over[j, min(k, last)]
            and ev[j] < ls[j] + CLOSING_TOLERANCE_MPS
            and has_braked[j]
        )
        road_end = live and not slower and ex[j] >= length_m - END_OF_ROAD_M
        rest_ok = live and not slower and not road_end and ev[j] == 0.0 and (not lid_ok[j] or ls[j] == 0.0)
        if rest_ok:
            if math.isnan(rest_since[j]):
                rest_since[j] = t_next
        else:
            rest_since[j] = math.nan
        at_rest = rest_ok and t_next - rest_since[j] >= SETTLE_S - 1e-9
        duration = live and not slower and not road_end and not at_rest and k >= n_steps[j]
        code = 0
        if slower:
            code = _END_SLOWER
        elif road_end:
            code = _END_ROAD
        elif at_rest:
            code = _END_REST
        elif duration:
            code = _END_DURATION
        if code:
            end[j] = code
        ending[j] = live and end[j] > 0


@dataclass
class _Slot:
    """One scenario in progress on road ``j``: what run_scenario's loop keeps in Python."""

    key: object
    controller: str
    j: int
    ego_id: str
    lead_id: str
    capped: np.ndarray  # any lead command capped at D g up to this step
    peak: np.ndarray  # largest commanded lead deceleration up to this step [m/s^2]
    over: np.ndarray  # the lead's manoeuvre is over at this step
    sensor_range_m: float
    lead_id_now: str = ""  # the ego's leader after the last step (the Python loop's; _slot_calls keeps its own)


class SharedRoads:
    """K lead-vehicle scenarios at a time in this process's SUMO (see the module docstring).

    Parameters
    ----------
    slots : roads, i.e. scenarios at a time
    sumo_step_s, ego_step_s : the steps every scenario of this runner uses [s]
    compiled_calls : make the per-slot libsumo calls of each step from C++ (:mod:`cosim.batch._slot_calls`:
        the same calls, in the same order, so the same outcomes, bit for bit; tested). ``None``
        (default): where that module is built and finds its functions in the loaded libsumo;
        ``False``: the Python loops.
    """

    def __init__(self, slots: int, sumo_step_s: float, ego_step_s: float, compiled_calls: bool | None = None) -> None:
        if compiled_calls and _slot_calls is None:
            raise RuntimeError("cosim.batch._slot_calls is not built, or the loaded libsumo lacks its functions")
        self._calls = None if compiled_calls is False else _slot_calls
        self.K = int(slots)
        self.dt = float(sumo_step_s)
        self.h = float(ego_step_s)
        self.length_m = NETWORKS["straight"].length_m
        self._tmp = tempfile.TemporaryDirectory(prefix="aeb-cosim-roads-")
        add = Path(self._tmp.name) / "vtypes.add.xml"
        add.write_text(br.vtype_xml(None, 4.5, 4.5, mirrored=True))
        args = [
            "sumo",
            "-n",
            str(roads_network(self.K)),
            "-a",
            str(add),
            "--step-length",
            f"{self.dt:.3f}",
            "--step-method.ballistic",
            "true",
            "--collision.action",
            "warn",
            "--collision.mingap-factor",
            "0",
            "--time-to-teleport",
            "-1",
            "--seed",
            "0",
            "--no-step-log",
            "true",
            "--duration-log.disable",
            "true",
            "--no-warnings",
            "true",
            "--default.speeddev",
            "0",
        ]
        if br.simulation_open():
            raise RuntimeError("libsumo runs one simulation per process: close the open EgoBridge first")
        libsumo.start(args)
        self._open = True
        for j in range(self.K):
            libsumo.route.add(f"r{j}", [f"road{j}"])
        self._lead_types: dict[float, str] = {}
        self._ego_types: dict[float, str] = {}
        self._n_added = 0
        self._lanes = [f"road{j}_0" for j in range(self.K)]
        self.ego: Ego | None = None
        self.slots: list[_Slot | None] = [None] * self.K
        K = self.K
        self.starting = np.zeros(K, dtype=bool)  # added, runs from the next step
        self.steps_done = np.zeros(K, dtype=np.int64)
        self.n_steps = np.zeros(K, dtype=np.int64)
        self.rest_since = np.full(K, np.nan)  # at rest behind a standing leader since [s]
        self.threat_rule = np.zeros(K, dtype=bool)
        self.ncap = np.zeros(K, dtype=bool)
        self.end = np.zeros(K, dtype=np.int64)  # END_REASONS code, 0 while running
        self.busy = np.zeros(K, dtype=bool)  # the slot holds a scenario (started or starting)
        self._n_busy = 0
        # the jobs of the running :meth:`run`, whether more may come, and where a failed start goes
        self._jobs: Iterator[tuple[object, Scenario, str]] = iter(())
        self._pending = False
        self._on_error: Callable[[object, str, Exception], None] | None = None
        self.sensor_range_m = np.zeros(K)
        self.leader_changes = np.zeros(K, dtype=np.int64)
        if self._calls is not None:
            self._calls.resize(K)
        self._cmd = np.zeros((K, 1))  # the lead's command per slot and step [m/s]
        self._over = np.zeros((K, 1), dtype=bool)  # the lead's manoeuvre is over, per slot and step
        self._rows = np.arange(K)
        self._slot_vehicles: list = [None] * K  # ((ego id, type), (lead id, type)) of each slot's scenario
        self._kept: list = [None] * K  # those of a finished scenario, kept for the slot's next
        self._last_setup: tuple | None = None  # (scenario, what _setup made of it)

    # -- vehicle types of a given length ------------------------------------------------
    def _vtype(self, base: str, length_m: float, cache: dict) -> str:
        if length_m not in cache:
            name = f"{base}_{len(cache)}"
            libsumo.vehicletype.copy(base, name)
            libsumo.vehicletype.setLength(name, float(length_m))
            cache[length_m] = name
        return cache[length_m]

    # -- a scenario into a slot ----------------------------------------------------------
    def _setup(self, sc: Scenario, controller: str) -> tuple:
        """What a start of ``sc`` with ``controller`` needs that depends on the scenario alone: its ego
        config, the lead's setup and its commands (:func:`_lead_commands`) for ``n_steps`` steps.

        A batch runs each sample with every controller one after another: the last scenario's are
        reused for the next controller (its config with that ``controller``, otherwise the same; the
        arrays are only read).
        """
        last = self._last_setup
        if last is not None and last[0] is sc:
            cfg = last[1] if last[1].controller == controller else replace(last[1], controller=controller)
            return (cfg,) + last[2:]
        cfg = ego_config(sc, controller)
        gap0, lead_v0, profile, lead_len = lead_setup(sc)
        n_steps = int(round(sc.duration_s / self.dt))
        wanted = profile_speeds(profile, np.arange(n_steps + 1) * self.dt)
        limit = friction_tyre(sc.road_friction).D * LEAD_G_MPS2
        commands = _lead_commands(
            wanted, float(lead_v0), limit * self.dt, float(getattr(profile, "t_end_s", 0.0)), self.dt
        )
        self._last_setup = (sc, cfg, gap0, lead_v0, lead_len, n_steps, commands)
        return self._last_setup[1:]

    def _start(self, j: int, key, sc: Scenario, controller: str) -> None:
        cfg, gap0, lead_v0, lead_len, n_steps, (cmd, capped, peak, over) = self._setup(sc, controller)
        rng = np.random.default_rng(sc.seed)
        v0 = sc.ego_speed_kmh * KMH
        if self.ego is None:
            # built with a throw-away generator: every slot gets its scenario's own in reset_vehicle
            self.ego = Ego(cfg, np.full(self.K, v0), np.zeros(self.K), rng=np.random.default_rng(0))
            self.ego.rearm_s = REARM_S
            self.ego.active[:] = False
        sched = gain_schedule(cfg.vehicle, cfg.assumed_tyre, cfg.lqr) if cfg.controller == "lqr" else None
        self.ego.reset_vehicle(j, cfg, v0, sc.ego_start_m, sched, rng=rng)
        self.ego.active[j] = False  # from the next step
        lane = f"road{j}_0"
        # put both one step's travel behind the start: after the next SUMO step they stand there at
        # their speeds. The vehicles of the slot's last scenario, if kept, are moved there (the ego
        # first: it goes back behind where the lead will stand), else new ones are added
        places = (
            (self._vtype(br.EGO_TYPE, cfg.vehicle.length_m, self._ego_types), sc.ego_start_m, v0),
            (self._vtype(br.LEAD_TYPE, lead_len, self._lead_types), sc.ego_start_m + gap0 + lead_len, lead_v0),
        )
        ego_id, lead_id = self._place(j, lane, places)
        self.slots[j] = _Slot(
            key=key,
            controller=cfg.controller,
            j=j,
            ego_id=ego_id,
            lead_id=lead_id,
            capped=capped,
            peak=peak,
            over=over,
            sensor_range_m=sc.sensor.range_m,
        )
        if n_steps + 1 > self._cmd.shape[1]:  # a longer scenario than any so far: room for its steps
            width = max(n_steps + 1, 2 * self._cmd.shape[1])
            self._cmd = np.pad(self._cmd, ((0, 0), (0, width - self._cmd.shape[1])))
            self._over = np.pad(self._over, ((0, 0), (0, width - self._over.shape[1])))
        self._cmd[j, : n_steps + 1] = cmd
        self._over[j, : n_steps + 1] = over
        if self._calls is not None:
            self._calls.bind(j, ego_id, lead_id, lane)
        self.busy[j] = True
        self._n_busy += 1
        self.sensor_range_m[j] = sc.sensor.range_m
        self.leader_changes[j] = 0
        self.starting[j] = True
        self.steps_done[j] = 0
        self.n_steps[j] = n_steps
        self.rest_since[j] = np.nan
        self.threat_rule[j] = sc.sensor.target_rule == "threat"
        self.ncap[j] = sc.ncap is not None
        self.end[j] = 0

    def _place(self, j: int, lane: str, places) -> tuple[str, str]:
        """The ids of slot ``j``'s ego and lead, each of ``places`` ((type, front [m], speed [m/s]) of the
        ego, then of the lead) standing one step's travel behind its front at its speed.

        A vehicle the slot kept from its last scenario (:meth:`_finish`) is moved there with
        ``moveTo``, given the speed with ``setSpeed`` and, as the speed its coming step starts from,
        ``setPreviousSpeed``: SUMO's ballistic update then moves it by dt (v + v) / 2, as it moves a
        vehicle just added at that speed, so the next step leaves it at the same position and speed
        (the outcomes are the same, bit for bit: tested). Adding vehicles cost SUMO twenty times
        more than moving them. A kept vehicle SUMO no longer has is replaced by a new one.
        """
        vmod = libsumo.vehicle
        kept = self._kept[j] or ((None, None), (None, None))
        self._kept[j] = None
        ids = []
        for (vtype, front, speed), (vid, old_type) in zip(places, kept):
            start = float(front) - self.dt * float(speed)
            if vid is not None:
                try:
                    if old_type != vtype:
                        vmod.setType(vid, vtype)
                    vmod.moveTo(vid, lane, start)
                    vmod.setSpeed(vid, float(speed))
                    vmod.setPreviousSpeed(vid, float(speed))
                    ids.append((vid, vtype))
                    continue
                except libsumo.TraCIException:
                    pass
            n = self._n_added
            self._n_added += 1
            vid = f"v{n}"
            vmod.add(
                vid,
                f"r{j}",
                typeID=vtype,
                depart="now",
                departLane="0",
                departPos=repr(float(front)),
                departSpeed=repr(float(speed)),
            )
            vmod.moveTo(vid, lane, start)
            vmod.setSpeedMode(vid, 0)
            vmod.setLaneChangeMode(vid, 0)
            vmod.setSpeed(vid, float(speed))
            ids.append((vid, vtype))
        self._slot_vehicles[j] = tuple(ids)
        return ids[0][0], ids[1][0]

    def _drop_kept(self, j: int) -> None:
        """Remove the vehicles slot ``j`` kept (no scenario is coming for it)."""
        for vid, _ in self._kept[j] or ():
            try:
                libsumo.vehicle.remove(vid)
            except libsumo.TraCIException:
                pass
        self._kept[j] = None

    def _finish(self, j: int, keep: bool = True) -> tuple:
        """(key, controller, outcome) of the finished slot ``j``. Its vehicles stay in SUMO for the slot's
        next scenario if ``keep`` (they are placed anew before SUMO's next step), else leave."""
        s = self.slots[j]
        k = int(self.steps_done[j])
        o = self.ego.outcome_record(j)
        o.pop("ego_steps")
        reason = END_REASONS[int(self.end[j])]
        o.update(
            {
                "follower_collision": False,
                "min_follower_gap_m": math.nan,
                "follower_min_ttc_s": math.nan,
                "follower_max_drac_mps2": math.nan,
                "follower_min_thw_s": math.nan,
                "leader_changes": int(self.leader_changes[j]),
                "sim_time_s": k * self.dt,
                "distance_m": self.ego.distance_m(j),
                "end_reason": reason,
                "lead_peak_decel_mps2": float(s.peak[k]),
                "lead_decel_capped": bool(s.capped[k]),
                "hard_braking_events": 0,
                "rejected_arrivals": 0,
                "cut_ins": 0,
                "cut_ins_skipped": 0,
                "stops": 0,
                "stops_skipped": 0,
                "cut_in_collision": False,
                "event_log_weight": 0.0,
                **empty_stats(),
                "manoeuvre_complete": reason == "contact" or bool(s.over[k]),
                "unconverged_steps": int(self.ego.unconverged_steps[j]),
            }
        )
        self._release(j)
        if not keep:
            self._drop_kept(j)
        self.ego.active[j] = False
        return s.key, s.controller, o

    def _release(self, j: int) -> None:
        """Slot ``j`` is free; the vehicles placed for it, if any, are kept for its next scenario."""
        self.slots[j] = None
        self._n_busy -= int(self.busy[j])
        self.busy[j] = False
        if self._slot_vehicles[j] is not None:
            self._kept[j], self._slot_vehicles[j] = self._slot_vehicles[j], None

    # -- the loop ---------------------------------------------------------------------------
    def run(
        self,
        jobs: Iterable[tuple[object, Scenario, str]],
        on_error: Callable[[object, str, Exception], None] | None = None,
    ) -> Iterator[tuple]:
        """Run ``jobs`` ((key, scenario, controller), all with this runner's steps) and yield
        (key, controller, outcome dict) as each scenario ends (not in job order).

        A job that fails to start (bad input that got this far) is passed to ``on_error``
        (key, controller, exception) if given, else raised; the others go on.
        """
        self._jobs, self._pending, self._on_error = iter(jobs), True, on_error
        dt, K = self.dt, self.K
        lid_ok = np.zeros(K, dtype=bool)  # what each ego sees: a leader, its gap [m], speed [m/s], accel [m/s^2]
        gap, ls, la = np.full(K, math.inf), np.full(K, math.nan), np.full(K, math.nan)
        # per-step work arrays, rewritten by the numba helpers below every step
        lead_x, lead_v, lead_a, target = np.empty(K), np.empty(K), np.empty(K), np.empty(K, dtype=bool)
        contact, mirror, changed = np.empty(K, dtype=bool), np.empty(K, dtype=bool), np.empty(K, dtype=bool)
        cmd_pos, lead_next, acc_next = np.empty(K), np.empty(K), np.empty(K)
        ending = np.empty(K, dtype=bool)
        ego_min_gap = br.EGO_MIN_GAP_M
        self.slots[:] = [None] * K
        self.busy[:] = False
        self._n_busy = 0
        calls = self._calls
        self._refill()
        while self._n_busy:  # any slot busy (self.busy.any(), counted)
            ego = self.ego
            running = ego.active.copy()  # started and not finished
            # 1. the egos advance on what SUMO reported after the last step (run_scenario's loop body)
            v_start = ego.state.speed_mps  # advance hands out a new state: this array stays as it is
            _ego_inputs(
                lid_ok, gap, ls, la, v_start, ego.state.position_m, self.threat_rule, lead_x, lead_v, lead_a, target
            )
            min_gap = ego.advance(dt, lead_x, lead_v, lid_ok, None, lead_accel_mps2=lead_a, target=target)
            _after_advance(
                running,
                lid_ok,
                min_gap,
                self.steps_done,
                self.end,
                END_CODE["contact"],
                ego.state.position_m,
                v_start,
                ego.state.speed_mps,
                dt,
                self._cmd,
                contact,
                mirror,
                cmd_pos,
                lead_next,
                changed,
                acc_next,
            )
            # 2. mirror the egos (SUMO then moves each by dt (v_prev + v_new) / 2 in the step), drive the leads;
            #    a lead's setSpeed holds until changed (speed mode 0): tell SUMO only a new command
            if calls is not None:
                calls.mirror(mirror, cmd_pos, ego.state.speed_mps, changed, lead_next)
            else:
                self._mirror_through_python(mirror, cmd_pos, changed, lead_next)
            for j in np.flatnonzero(contact).tolist():
                yield self._finish(j, keep=False)  # SUMO's step comes before a refill: they leave now
            # 3. SUMO steps every road at once
            libsumo.simulationStep()
            # 4. what each ego sees now; a slot added before the step starts running. The lead's speed
            #    and acceleration are what SUMO reports for a vehicle under setSpeed with speed mode 0:
            #    the command and (command - previous command) / dt, bit for bit (tested): lead_next and
            #    acc_next of _after_advance (nothing between changes a slot's step count or commands)
            if calls is not None:
                calls.leaders(
                    self.busy,
                    self.sensor_range_m,
                    ego_min_gap,
                    lead_next,
                    acc_next,
                    lid_ok,
                    gap,
                    ls,
                    la,
                    self.starting,
                    ego.active,
                    self.leader_changes,
                )
            else:
                self._leaders_through_python(lead_next, acc_next, lid_ok, gap, ls, la)
            # 5. the end conditions of run_scenario, in its order
            _end_conditions(
                running,
                contact,
                self.ncap,
                lid_ok,
                ls,
                self._over,
                self.steps_done,
                self.n_steps,
                ego.state.speed_mps,
                ego.state.position_m,
                ego.has_braked,
                self.length_m,
                dt,
                self.rest_since,
                self.end,
                ending,
            )
            for j in np.flatnonzero(ending).tolist():
                yield self._finish(j, keep=self._pending)
            self._refill()

    def _refill(self) -> None:
        """Start the next jobs of :meth:`run` in the free slots while there are jobs; once there are
        none, the vehicles kept for a free slot leave. A job that fails to start goes to ``on_error``."""
        if not self._pending:
            return
        for j in np.flatnonzero(~self.busy).tolist():
            while self._pending and self.slots[j] is None:
                try:
                    key, sc, controller = next(self._jobs)
                except StopIteration:
                    self._pending = False
                    for i in range(self.K):  # no scenario is coming for a free slot: its kept vehicles leave
                        if self.slots[i] is None:
                            self._drop_kept(i)
                    break
                if sc.sumo_step_s != self.dt or sc.ego_step_s != self.h or can_share(sc):
                    raise ValueError(
                        f"{sc.name}: cannot run on this SharedRoads ({can_share(sc) or 'its steps differ'})"
                    )
                try:
                    self._start(j, key, sc, controller)
                except Exception as exc:  # noqa: BLE001 - one bad scenario must not stop the others
                    if self._on_error is None:
                        raise
                    self._on_error(key, controller, exc)
                    self._release(j)  # vehicles placed before it failed serve the next one

    def _mirror_through_python(self, mirror, cmd_pos, changed, lead_next) -> None:
        """Step 2 of :meth:`run` through libsumo's Python calls (where the compiled calls do not load):
        each ``mirror`` ego moved to ``cmd_pos`` at its new speed, its lead's command where ``changed``."""
        move_to, set_speed = _ls.vehicle_moveTo, _ls.vehicle_setSpeed
        cmd_pos_l, v_new, changed_l, lead_next_l = (
            cmd_pos.tolist(),
            self.ego.state.speed_mps.tolist(),
            changed.tolist(),
            lead_next.tolist(),
        )
        slots, lanes = self.slots, self._lanes
        for j in np.flatnonzero(mirror).tolist():
            s = slots[j]
            move_to(s.ego_id, lanes[j], cmd_pos_l[j], 0)
            set_speed(s.ego_id, v_new[j])
            if changed_l[j]:
                set_speed(s.lead_id, lead_next_l[j])

    def _leaders_through_python(self, lead_next, acc_next, lid_ok, gap, ls, la) -> None:
        """Step 4 of :meth:`run` through libsumo's Python calls: what each ego sees after SUMO's step
        (written into ``lid_ok``, ``gap``, ``ls``, ``la``); a slot added before the step starts running."""
        get_leader, get_speed, get_accel = _ls.vehicle_getLeader, _ls.vehicle_getSpeed, _ls.vehicle_getAcceleration
        ego_min_gap = br.EGO_MIN_GAP_M
        starting = self.starting.tolist()
        ok_l, gap_l, ls_l, la_l = lid_ok.tolist(), gap.tolist(), ls.tolist(), la.tolist()
        lead_next_l, acc_next_l = lead_next.tolist(), acc_next.tolist()
        for j, s in enumerate(self.slots):
            if s is None:
                continue
            lid, g = get_leader(s.ego_id, s.sensor_range_m)
            rng = s.sensor_range_m
            if lid and g + ego_min_gap <= rng:
                ok_l[j] = True
                gap_l[j] = g + ego_min_gap
                if lid == s.lead_id:
                    ls_l[j] = lead_next_l[j]
                    la_l[j] = acc_next_l[j]
                else:  # not this road's lead (cannot happen on a road of its own): ask SUMO
                    ls_l[j] = get_speed(lid)
                    la_l[j] = get_accel(lid)
            else:
                lid, ok_l[j], gap_l[j], ls_l[j], la_l[j] = "", False, math.inf, math.nan, math.nan
            if starting[j]:
                self.starting[j] = False
                self.ego.active[j] = True
            elif lid != s.lead_id_now:
                self.leader_changes[j] += 1
            s.lead_id_now = lid
        lid_ok[:], gap[:], ls[:], la[:] = ok_l, gap_l, ls_l, la_l

    def close(self) -> None:
        if self._open:
            libsumo.close()
            self._open = False
            self._tmp.cleanup()

    def __enter__(self) -> "SharedRoads":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: How a scenario ended (``end_reason``), as the runner codes it.
END_REASONS = ("", "contact", "slower_than_target", "end_of_road", "at_rest", "duration")
END_CODE = {name: i for i, name in enumerate(END_REASONS)}
_END_SLOWER, _END_ROAD, _END_REST, _END_DURATION = (
    END_CODE[name] for name in ("slower_than_target", "end_of_road", "at_rest", "duration")
)
