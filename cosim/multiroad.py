"""Many lead-vehicle scenarios in one SUMO process: one scenario per road of K disconnected roads.

libsumo runs one simulation per process, and a lead-vehicle scenario (a scripted lead
and the ego, no traffic) keeps SUMO almost idle: the per-scenario cost is Python and
TraCI overhead. So a batch puts K scenarios side by side, each on its own copy of the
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
  SUMO step they stand exactly where the scenario starts, at its speeds;
- the outcome is computed online, from the ego kernel's accumulators
  (:meth:`aeb.ego.Ego.outcome_record`) and per-step Python bookkeeping; no trace.

Randomness stays per scenario: the sensor streams come from the scenario's own seed
(``numpy.random.default_rng(seed)``, spawned exactly as in ``run_scenario``), and
nothing else here is random, so neighbours cannot change a scenario's run.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import libsumo
import numpy as np

from aeb.ego import Ego
from aeb.slip_lqr import gain_schedule
from analysis.outcomes import REARM_S
from cosim import bridge as br
from cosim.network import NETWORKS, build_network
from cosim.run import (CLOSING_TOLERANCE_MPS, END_OF_ROAD_M, KMH, LEAD_G_MPS2, SETTLE_S, ego_config, friction_tyre,
                       is_threat, lead_setup)
from cosim.scenario import Scenario

#: Lateral spacing of the road copies [m].
ROAD_SPACING_M = 50.0
#: Scenarios per SUMO process by default (the per-scenario cost is lowest around 100).
DEFAULT_SLOTS = 100


def can_share(sc: Scenario) -> str:
    """"" if ``sc`` can run on a shared road of this module, else why not (it then runs alone)."""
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
    return ""


def roads_network(k: int, folder: Path | None = None) -> Path:
    """A SUMO network of ``k`` copies of the straight test road (``road_0`` ... ``road_{k-1}``), built once.

    Same length and speed limit as :data:`cosim.network.NETWORKS` ``["straight"]``;
    cached in ``folder`` (default: a per-user folder under the temp directory), written
    atomically so that processes building it at once do not clash.
    """
    ref = NETWORKS["straight"]
    folder = Path(folder or Path(tempfile.gettempdir()) / f"aeb-cosim-nets-{os.getuid() if hasattr(os, 'getuid') else 0}")
    folder.mkdir(parents=True, exist_ok=True)
    net = folder / f"roads-{k}-{int(ref.length_m)}-{ref.speed_limit_mps:.2f}.net.xml"
    if net.is_file():
        return net
    tmp = Path(tempfile.mkdtemp(dir=folder))
    nodes = ["<nodes>"] + [f'    <node id="s{j}" x="0.00" y="{j * ROAD_SPACING_M:.2f}" type="priority"/>\n'
                           f'    <node id="e{j}" x="{ref.length_m:.2f}" y="{j * ROAD_SPACING_M:.2f}" type="priority"/>'
                           for j in range(k)] + ["</nodes>"]
    edges = ["<edges>"] + [f'    <edge id="road{j}" from="s{j}" to="e{j}" priority="1" numLanes="1" '
                           f'speed="{ref.speed_limit_mps:.2f}"/>' for j in range(k)] + ["</edges>"]
    (tmp / "r.nod.xml").write_text("\n".join(nodes) + "\n")
    (tmp / "r.edg.xml").write_text("\n".join(edges) + "\n")
    out = build_network(tmp / "r.nod.xml", tmp / "r.edg.xml", tmp / "r.net.xml")
    os.replace(out, net)
    for p in tmp.iterdir():
        p.unlink()
    tmp.rmdir()
    return net


@dataclass
class _Slot:
    """One scenario in progress on road ``j`` (Python-side bookkeeping of run_scenario's loop)."""

    key: object
    sc: Scenario
    controller: str
    j: int
    ego_id: str
    lead_id: str
    profile: object
    lead_cmd: float
    lead_limit: float
    manoeuvre_end_s: float
    n_steps: int
    sensor_range_m: float
    threat_rule: bool
    ncap: bool
    steps_done: int = 0
    lead_capped: bool = False
    lead_peak_decel: float = 0.0
    manoeuvre_over: bool = False
    rest_since: float | None = None
    leader_changes: int = 0
    prev_leader: str | None = None
    end_reason: str = ""
    sur: tuple = ("", math.inf, math.nan, math.nan)
    starting: bool = True      # added this step; runs from the next one
    extra: dict = field(default_factory=dict)


class SharedRoads:
    """K lead-vehicle scenarios at a time in this process's SUMO (see the module docstring).

    Parameters
    ----------
    slots : roads, i.e. scenarios at a time
    sumo_step_s, ego_step_s : the steps every scenario of this runner uses [s]
    """

    def __init__(self, slots: int, sumo_step_s: float, ego_step_s: float) -> None:
        self.K = int(slots)
        self.dt = float(sumo_step_s)
        self.h = float(ego_step_s)
        self.length_m = NETWORKS["straight"].length_m
        self._tmp = tempfile.TemporaryDirectory(prefix="aeb-cosim-roads-")
        add = Path(self._tmp.name) / "vtypes.add.xml"
        add.write_text(br._vtype_xml(None, 4.5, 4.5))
        args = ["sumo", "-n", str(roads_network(self.K)), "-a", str(add),
                "--step-length", f"{self.dt:.3f}", "--step-method.ballistic", "true",
                "--collision.action", "warn", "--collision.mingap-factor", "0",
                "--time-to-teleport", "-1", "--seed", "0",
                "--no-step-log", "true", "--duration-log.disable", "true", "--no-warnings", "true",
                "--default.speeddev", "0"]
        if br._ACTIVE is not None and br._ACTIVE._open:
            raise RuntimeError("libsumo runs one simulation per process: close the open EgoBridge first")
        libsumo.start(args)
        self._open = True
        for j in range(self.K):
            libsumo.route.add(f"r{j}", [f"road{j}"])
        self._lead_types: dict[float, str] = {}
        self._ego_types: dict[float, str] = {}
        self._n_added = 0
        self.ego: Ego | None = None
        self.slots: list[_Slot | None] = [None] * self.K

    # -- vehicle types of a given length ------------------------------------------------
    def _vtype(self, base: str, length_m: float, cache: dict) -> str:
        if length_m not in cache:
            name = f"{base}_{len(cache)}"
            libsumo.vehicletype.copy(base, name)
            libsumo.vehicletype.setLength(name, float(length_m))
            cache[length_m] = name
        return cache[length_m]

    # -- a scenario into a slot ----------------------------------------------------------
    def _start(self, j: int, key, sc: Scenario, controller: str) -> None:
        cfg = ego_config(sc, controller)
        rng = np.random.default_rng(sc.seed)
        v0 = sc.ego_speed_kmh * KMH
        lead = lead_setup(sc)
        gap0, lead_v0, profile, lead_len = lead
        if self.ego is None:
            self.ego = Ego(cfg, np.full(self.K, v0), np.zeros(self.K), rng=rng if cfg.sensor.is_random else None)
            self.ego.rearm_s = REARM_S
            self.ego.active[:] = False
        sched = gain_schedule(cfg.vehicle, cfg.assumed_tyre, cfg.lqr) if cfg.controller == "lqr" else None
        self.ego.reset_vehicle(j, cfg, v0, sc.ego_start_m, sched, rng=rng)
        self.ego.active[j] = False   # from the next step
        n = self._n_added
        self._n_added += 1
        ego_id, lead_id = f"e{n}", f"l{n}"
        lane = f"road{j}_0"
        vmod = libsumo.vehicle
        # put both one step's travel behind the start: after the next SUMO step they stand there
        for vid, vtype, front, speed in ((lead_id, self._vtype(br.LEAD_TYPE, lead_len, self._lead_types),
                                          sc.ego_start_m + gap0 + lead_len, lead_v0),
                                         (ego_id, self._vtype(br.EGO_TYPE, cfg.vehicle.length_m, self._ego_types),
                                          sc.ego_start_m, v0)):
            vmod.add(vid, f"r{j}", typeID=vtype, depart="now", departLane="0", departPos=repr(float(front)),
                     departSpeed=repr(float(speed)))
            vmod.moveTo(vid, lane, float(front) - self.dt * float(speed))
            vmod.setSpeedMode(vid, 0)
            vmod.setLaneChangeMode(vid, 0)
            vmod.setSpeed(vid, float(speed))
        self.slots[j] = _Slot(key=key, sc=sc, controller=cfg.controller, j=j, ego_id=ego_id, lead_id=lead_id,
                              profile=profile, lead_cmd=lead_v0,
                              lead_limit=friction_tyre(sc.road_friction).D * LEAD_G_MPS2,
                              manoeuvre_end_s=getattr(profile, "t_end_s", 0.0),
                              n_steps=int(round(sc.duration_s / self.dt)), sensor_range_m=sc.sensor.range_m,
                              threat_rule=sc.sensor.target_rule == "threat", ncap=sc.ncap is not None)

    def _surroundings(self, s: _Slot) -> tuple:
        v = libsumo.vehicle
        lead = v.getLeader(s.ego_id, s.sensor_range_m)
        if lead and lead[0] and lead[1] + br.EGO_MIN_GAP_M <= s.sensor_range_m:
            lid = lead[0]
            return lid, lead[1] + br.EGO_MIN_GAP_M, v.getSpeed(lid), v.getAcceleration(lid)
        return "", math.inf, math.nan, math.nan

    def _finish(self, s: _Slot) -> tuple:
        """(key, controller, outcome) of a finished slot; its vehicles leave SUMO."""
        j = s.j
        o = self.ego.outcome_record(j)
        o.pop("ego_steps")
        o.update({"follower_collision": False, "min_follower_gap_m": math.nan, "leader_changes": s.leader_changes,
                  "sim_time_s": s.steps_done * self.dt, "end_reason": s.end_reason,
                  "lead_peak_decel_mps2": s.lead_peak_decel, "lead_decel_capped": s.lead_capped,
                  "hard_braking_events": 0, "rejected_arrivals": 0,
                  "manoeuvre_complete": s.end_reason == "contact" or s.manoeuvre_over,
                  "unconverged_steps": int(self.ego.unconverged_steps[j])})
        for vid in (s.ego_id, s.lead_id):
            try:
                libsumo.vehicle.remove(vid)
            except libsumo.TraCIException:
                pass
        self.ego.active[j] = False
        self.slots[j] = None
        return s.key, s.controller, o

    # -- the loop ---------------------------------------------------------------------------
    def run(self, jobs: Iterable[tuple[object, Scenario, str]],
            on_error: Callable[[object, str, Exception], None] | None = None) -> Iterator[tuple]:
        """Run ``jobs`` ((key, scenario, controller), all with this runner's steps) and yield
        (key, controller, outcome dict) as each scenario ends (not in job order).

        A job that fails to start (bad input that got this far) is passed to ``on_error``
        (key, controller, exception) if given, else raised; the others go on.
        """
        jobs = iter(jobs)
        dt = self.dt
        pending = True

        def refill() -> None:
            nonlocal pending
            for j in range(self.K):
                while pending and self.slots[j] is None:
                    try:
                        key, sc, controller = next(jobs)
                    except StopIteration:
                        pending = False
                        break
                    if sc.sumo_step_s != self.dt or sc.ego_step_s != self.h or can_share(sc):
                        raise ValueError(f"{sc.name}: cannot run on this SharedRoads "
                                         f"({can_share(sc) or 'its steps differ'})")
                    try:
                        self._start(j, key, sc, controller)
                    except Exception as exc:  # noqa: BLE001 - one bad scenario must not stop the others
                        if on_error is None:
                            raise
                        on_error(key, controller, exc)
                        self.slots[j] = None

        refill()
        vmod = libsumo.vehicle
        K = self.K
        lead_x, lead_v, lead_a = np.zeros(K), np.zeros(K), np.zeros(K)
        det, target = np.zeros(K, dtype=bool), np.zeros(K, dtype=bool)
        while any(s is not None for s in self.slots):
            ego = self.ego
            # 1. the egos advance on what SUMO reported after the last step (run_scenario's loop body)
            running = [s for s in self.slots if s is not None and not s.starting]
            for s in running:
                j = s.j
                lid, gap, ls, la = s.sur
                ev = float(ego.state.speed_mps[j])
                ex = float(ego.state.position_m[j])
                threat = is_threat(lid, ls, la, ev) if s.threat_rule else bool(lid)
                lead_x[j] = ex + gap if lid else ex + 1e9
                lead_v[j] = ls if lid else 0.0
                lead_a[j] = la if lid else 0.0
                det[j] = bool(lid)
                target[j] = threat
                if lid != s.prev_leader and s.prev_leader is not None:
                    s.leader_changes += 1
                s.prev_leader = lid
            v_start = ego.state.speed_mps.copy()
            x_start = ego.state.position_m.copy()
            min_gap = ego.advance(dt, lead_x, lead_v, det, None, lead_accel_mps2=lead_a, target=target)
            x_end, v_end = ego.state.position_m, ego.state.speed_mps
            ended = []
            for s in running:
                j = s.j
                s.steps_done += 1
                if det[j] and min_gap[j] <= 0.0:   # contact, judged on our gap
                    s.end_reason = "contact"
                    ended.append(s)
                    continue
                t_next = s.steps_done * dt
                wanted = s.profile.speed(t_next)
                nxt = min(max(wanted, s.lead_cmd - s.lead_limit * dt), s.lead_cmd + s.lead_limit * dt)
                s.lead_capped |= abs(nxt - wanted) > 1e-9
                s.lead_peak_decel = max(s.lead_peak_decel, (s.lead_cmd - nxt) / dt)
                s.lead_cmd = nxt
                s.manoeuvre_over = t_next >= s.manoeuvre_end_s and abs(nxt - wanted) <= 1e-9
                # 2. mirror the ego (SUMO then moves it by dt (v_prev + v_new) / 2 in the step) and drive the lead
                vmod.moveTo(s.ego_id, f"road{j}_0", float(x_end[j]) - dt * 0.5 * (float(v_start[j]) + float(v_end[j])))
                vmod.setSpeed(s.ego_id, float(v_end[j]))
                vmod.setSpeed(s.lead_id, float(nxt))
            for s in ended:
                yield self._finish(s)
            # 3. SUMO steps every road at once
            libsumo.simulationStep()
            for j, s in enumerate(self.slots):
                if s is None:
                    continue
                if s.starting:   # its vehicles stand at their start now: it runs from this step
                    s.starting = False
                    ego.active[j] = True
                    s.sur = self._surroundings(s)
                    continue
                s.sur = lid, gap, ls, la = self._surroundings(s)
                ev, exj = float(ego.state.speed_mps[j]), float(ego.state.position_m[j])
                t_next = s.steps_done * dt
                lead_still = (not lid) or ls == 0.0
                if (s.ncap and lid and ls > 0.0 and s.manoeuvre_over and ev < ls + CLOSING_TOLERANCE_MPS
                        and ego.has_braked[j]):
                    s.end_reason = "slower_than_target"
                elif exj >= self.length_m - END_OF_ROAD_M:
                    s.end_reason = "end_of_road"
                else:
                    if ev == 0.0 and lead_still:
                        s.rest_since = t_next if s.rest_since is None else s.rest_since
                        if t_next - s.rest_since >= SETTLE_S - 1e-9:
                            s.end_reason = "at_rest"
                    else:
                        s.rest_since = None
                    if not s.end_reason and s.steps_done >= s.n_steps:
                        s.end_reason = "duration"
                if s.end_reason:
                    yield self._finish(s)
            refill()

    def close(self) -> None:
        if self._open:
            libsumo.close()
            self._open = False
            self._tmp.cleanup()

    def __enter__(self) -> "SharedRoads":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
