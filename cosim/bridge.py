"""Two-way libsumo bridge: the Python ego is a SUMO vehicle too.

Every SUMO step the bridge

1. puts the Python ego's front-bumper position and speed into SUMO (``moveToXY`` with
   ``keepRoute=2`` plus ``setSpeed``), so SUMO vehicles behind it see it brake;
2. drives the scripted lead (if any) and injects random hard-braking events;
3. advances SUMO one step;
4. reads back what SUMO says is ahead of the ego (``getLeader``): the leader id, the
   bumper gap and the leader's speed and acceleration, and what is behind it
   (``getFollower``): the follower id and its bumper gap.

SUMO's leader gap excludes the ego type's ``minGap`` (2.5 m); the bridge adds it back
and reports bumper gaps. The ego's vehicle type carries SUMO's EIDM car-following model,
which the bridge can ask for the speed a human driver would choose
(:meth:`EgoBridge.driver_speed`); SUMO never moves the ego itself.
A leader change (a cut-in, or the leader leaving the lane) simply shows up as a new id
and a jump in the gap; no leader within the sensor range means no AEB target.

SUMO runs with contact-only collision detection (``--collision.mingap-factor 0``),
collisions reported and not acted on (``--collision.action warn``) and no teleports
(``--time-to-teleport -1``). Our code judges ego-into-lead contact (gap <= 0) and
records follower-into-ego contact from the follower gap; SUMO's own list is kept too.

libsumo holds one simulation per process; open one bridge at a time.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import libsumo
import numpy as np

from cosim.network import NETWORKS
from cosim.scenario import TrafficSpec

EGO_ID = "ego"
LEAD_ID = "lead"
ROUTE_ID = "through"
EGO_TYPE = "ego_type"
LEAD_TYPE = "lead_type"
EGO_MIN_GAP_M = 2.5
# speed mode for a vehicle under a hard-braking event: all checks but "regard max decel" (bit 2)
SPEED_MODE_HARD_BRAKE = 27
SPEED_MODE_DEFAULT = 31
# at most this many arrivals per lane wait for room at the road's start (a queue of about
# 200 m upstream); a further arrival is dropped and counted in ``rejected_arrivals``
MAX_WAITING_PER_LANE = 30
_ACTIVE: "EgoBridge | None" = None   # the bridge that holds this process's libsumo simulation


@dataclass(frozen=True)
class Surroundings:
    """What SUMO says is around the ego after a step (SI units)."""

    time_s: float
    leader_id: str            # "" when there is none within range
    gap_m: float              # bumper gap to the leader (inf without leader)
    leader_speed_mps: float
    leader_accel_mps2: float
    follower_id: str
    follower_gap_m: float     # bumper gap of the follower to the ego's rear (inf without)
    follower_speed_mps: float
    sumo_collisions: tuple[tuple[str, str], ...]  # (collider, victim) pairs SUMO reported this step


def _vtype_xml(traffic: TrafficSpec | None, ego_length_m: float, lead_length_m: float) -> str:
    """Vehicle types: the ego (external), a scripted lead, and the traffic mix."""
    lines = [
        f'    <vType id="{EGO_TYPE}" carFollowModel="EIDM" length="{ego_length_m}" minGap="{EGO_MIN_GAP_M}" '
        f'accel="2.6" decel="4.5" emergencyDecel="10" tau="1.2" maxSpeed="70" speedDev="0" color="1,0,0"/>',
        f'    <vType id="{LEAD_TYPE}" length="{lead_length_m}" minGap="2.5" accel="10" decel="10" '
        f'emergencyDecel="10" maxSpeed="70" speedDev="0" color="0,0,1"/>',
    ]
    if traffic is not None:
        cf = traffic.car_following
        extra = f' sigma="0.5" sigmaStep="{traffic.sigma_step_s or traffic.DEFAULT_SIGMA_STEP_S}"' if cf == "Krauss" else ""
        sf = f'normc({traffic.speed_factor_mean},{traffic.speed_factor_std},0.2,2.0)'
        lc = "" if traffic.lane_changes else ' lcStrategic="-1" lcSpeedGain="0" lcKeepRight="0" lcCooperative="0"'
        lines += [
            f'    <vType id="car" vClass="passenger" carFollowModel="{cf}" length="4.5" minGap="2.5" accel="2.6" '
            f'decel="4.5" emergencyDecel="9" tau="1.0" speedFactor="{sf}"{extra}{lc}/>',
            f'    <vType id="truck" vClass="truck" carFollowModel="{cf}" length="12" minGap="3" accel="1.3" '
            f'decel="4" emergencyDecel="7" tau="1.2" maxSpeed="25" speedFactor="normc(1,0.05,0.5,1.2)"{extra}{lc}/>',
        ]
    return "<additional>\n" + "\n".join(lines) + "\n</additional>\n"


class EgoBridge:
    """A libsumo simulation with the ego mirrored in it.

    Parameters
    ----------
    road : a name of :data:`cosim.network.NETWORKS`
    step_s : SUMO step [s], whole milliseconds
    seed : SUMO's random seed (traffic speed factors, lane-change dawdling)
    rng : numpy Generator for our own randomness (arrivals, hard-braking events)
    ego_lane, ego_front_m, ego_speed_mps : where the ego enters (lane index, front-bumper
        lane position [m]) and at which speed [m/s]
    lead : (rear-bumper position [m], speed [m/s], length [m]) of a scripted lead in the
        ego's lane, or None
    traffic : stochastic traffic, or None; it runs alone for ``traffic.warmup_s`` first
    ego_length_m : the ego's length [m]
    sensor_range_m : leaders farther than this are not reported [m]
    max_waiting_per_lane : arrivals of one lane that may wait for room at the road's start

    A Poisson arrival is added to SUMO at the road's start (``depart="now"``); while the
    lane's entry is occupied it waits there, and SUMO retries it every step. When
    ``max_waiting_per_lane`` earlier arrivals of its lane are still waiting (a queue that
    reaches back to the start, e.g. behind an ego at rest), the arrival is dropped and
    counted in :attr:`rejected_arrivals`; its random draws are made all the same, so the
    numpy stream does not depend on what is rejected. Without a cap the backlog grows
    for ever: at 1800 veh/h a blocked lane adds one waiting vehicle every 2 s.

    The ego and the lead are loaded as route-file vehicles with ``insertionChecks="none"``
    departing at the end of the warm-up: SUMO then puts them exactly where asked at the
    asked speed, even where its own drivers would find the gap too short (a CCRb test
    starts 12 m behind a 50 km/h target). Traffic vehicles overlapping the ego's place
    are removed just before.
    """

    def __init__(self, *, road: str, step_s: float, seed: int, rng: np.random.Generator,
                 ego_lane: int, ego_front_m: float, ego_speed_mps: float,
                 lead: tuple[float, float, float] | None = None,
                 traffic: TrafficSpec | None = None, ego_length_m: float = 4.5,
                 sensor_range_m: float = 200.0, max_waiting_per_lane: int = MAX_WAITING_PER_LANE) -> None:
        self.road = road
        self.net_file, self.lanes, self.length_m = NETWORKS[road][2], NETWORKS[road][3], NETWORKS[road][4]
        self.step_s = step_s
        self.traffic = traffic
        self.rng = rng
        self.sensor_range_m = sensor_range_m
        self.ego_length_m = ego_length_m
        lead_length_m = lead[2] if lead is not None else 4.5
        self._tmp = tempfile.TemporaryDirectory(prefix="aeb-cosim-")
        add = Path(self._tmp.name) / "vtypes.add.xml"
        add.write_text(_vtype_xml(traffic, ego_length_m, lead_length_m))
        self.insert_s = round(traffic.warmup_s / step_s) * step_s if traffic is not None else 0.0
        routes = Path(self._tmp.name) / "ego.rou.xml"
        vehicles = [f'    <route id="{ROUTE_ID}" edges="road"/>']
        if lead is not None:
            vehicles.append(f'    <vehicle id="{LEAD_ID}" type="{LEAD_TYPE}" route="{ROUTE_ID}" depart="{self.insert_s:.3f}" '
                            f'departLane="{ego_lane}" departPos="{float(lead[0] + lead[2])!r}" '
                            f'departSpeed="{float(lead[1])!r}" insertionChecks="none"/>')
        vehicles.append(f'    <vehicle id="{EGO_ID}" type="{EGO_TYPE}" route="{ROUTE_ID}" depart="{self.insert_s:.3f}" '
                        f'departLane="{ego_lane}" departPos="{float(ego_front_m)!r}" departSpeed="{float(ego_speed_mps)!r}" '
                        f'insertionChecks="none"/>')
        routes.write_text("<routes>\n" + "\n".join(vehicles) + "\n</routes>\n")
        self._ego_spec = (ego_lane, ego_front_m, ego_speed_mps)
        args = ["sumo", "-n", str(self.net_file), "-a", str(add), "-r", str(routes),
                "--step-length", f"{step_s:.3f}", "--step-method.ballistic", "true",
                "--collision.action", "warn", "--collision.mingap-factor", "0",
                "--time-to-teleport", "-1", "--seed", str(int(seed)),
                "--no-step-log", "true", "--duration-log.disable", "true", "--no-warnings", "true",
                "--default.speeddev", "0", "--eager-insert", "true"]
        global _ACTIVE
        if _ACTIVE is not None and _ACTIVE._open:
            self._tmp.cleanup()
            raise RuntimeError("libsumo runs one simulation per process: close the open EgoBridge first")
        self._open = False
        try:
            libsumo.start(args)
        except Exception as exc:  # libsumo's own message is terse; SUMO printed the details
            self._tmp.cleanup()
            raise RuntimeError(f"SUMO failed to start: {exc}") from exc
        self._open = True
        _ACTIVE = self
        self._lane_y = [libsumo.lane.getShape(f"road_{i}")[0][1] for i in range(self.lanes)]
        self._next_id = 0
        self._next_arrival = None
        self._braking: dict[str, tuple[float, float]] = {}  # vehicle -> (decel, end time)
        self._waiting: dict[str, int] = {}   # our arrivals added to SUMO and maybe not yet entered -> lane
        self.max_waiting_per_lane = int(max_waiting_per_lane)
        self.ego_lane = ego_lane
        self.lead_present = lead is not None
        self.hard_braking_events = 0
        self.rejected_arrivals = 0           # arrivals dropped because their lane's entry queue was full

    # -- set-up ------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return libsumo.simulation.getTime()

    def start(self) -> Surroundings:
        """Run the traffic warm-up, insert the ego (and lead) and return what the ego sees at t = 0."""
        lane, front, _ = self._ego_spec
        n_warm = int(round(self.insert_s / self.step_s))
        for k in range(n_warm + 1):
            self._spawn_traffic()
            if k == n_warm:
                self._clear_place(lane, front)
            libsumo.simulationStep()
        present = libsumo.vehicle.getIDList()
        for vid in (EGO_ID,) + ((LEAD_ID,) if self.lead_present else ()):
            if vid not in present:
                raise RuntimeError(f"SUMO did not insert {vid!r} at t = {self.insert_s} s")
            libsumo.vehicle.setSpeedMode(vid, 0)
            libsumo.vehicle.setLaneChangeMode(vid, 0)
            libsumo.vehicle.setSpeed(vid, libsumo.vehicle.getSpeed(vid))
        self._t0 = self.time_s
        return self.surroundings(())

    def _clear_place(self, lane: int, front_m: float, behind_m: float = 30.0) -> None:
        """Remove traffic vehicles in the ego's lane from ``behind_m`` behind its rear to 60 m ahead."""
        for vid in libsumo.lane.getLastStepVehicleIDs(f"road_{lane}"):
            pos = libsumo.vehicle.getLanePosition(vid)
            if front_m - self.ego_length_m - behind_m <= pos <= front_m + 60.0:
                libsumo.vehicle.remove(vid)

    # -- per step ----------------------------------------------------------------------
    def step(self, ego_front_m: float, ego_speed_mps: float, lead_speed_next_mps: float | None = None) -> Surroundings:
        """Mirror the ego (state at the END of this step), drive the lead, advance SUMO, read back."""
        v = libsumo.vehicle
        v.moveToXY(EGO_ID, "road", self.ego_lane, float(ego_front_m), self._lane_y[self.ego_lane], 90.0, keepRoute=2)
        v.setSpeed(EGO_ID, float(ego_speed_mps))
        if self.lead_present and lead_speed_next_mps is not None and LEAD_ID in v.getIDList():
            v.setSpeed(LEAD_ID, float(lead_speed_next_mps))
        self._spawn_traffic()
        self._hard_braking(ego_front_m)
        libsumo.simulationStep()
        collisions = tuple((c.collider, c.victim) for c in libsumo.simulation.getCollisions())
        return self.surroundings(collisions)

    def surroundings(self, collisions) -> Surroundings:
        v = libsumo.vehicle
        lead = v.getLeader(EGO_ID, self.sensor_range_m)
        if lead and lead[0] and lead[1] + EGO_MIN_GAP_M <= self.sensor_range_m:
            lid, gap = lead[0], lead[1] + EGO_MIN_GAP_M
            ls, la = v.getSpeed(lid), v.getAcceleration(lid)
        else:
            lid, gap, ls, la = "", math.inf, math.nan, math.nan
        fol = v.getFollower(EGO_ID, self.sensor_range_m)
        if fol and fol[0]:
            fid = fol[0]
            fgap = fol[1] + v.getMinGap(fid)  # SUMO's follower gap excludes the follower's minGap
            fs = v.getSpeed(fid)
        else:
            fid, fgap, fs = "", math.inf, math.nan
        return Surroundings(self.time_s - getattr(self, "_t0", 0.0), lid, gap, ls, la, fid, fgap, fs, collisions)

    def driver_speed(self, set_speed_mps: float, ego_speed_mps: float, gap_m: float, leader_speed_mps: float) -> float:
        """The speed a driver would choose next: the set speed, or less behind a leader.

        Uses the ego type's car-following model (EIDM) through ``getFollowSpeed``; this is
        the driver the AEB supervises in traffic runs (the paper has none).
        """
        if not math.isfinite(gap_m):
            return set_speed_mps
        follow = libsumo.vehicle.getFollowSpeed(EGO_ID, float(ego_speed_mps), float(gap_m - EGO_MIN_GAP_M),
                                                float(leader_speed_mps), 4.5)
        return min(set_speed_mps, max(follow, 0.0))

    # -- traffic -----------------------------------------------------------------------
    def _spawn_traffic(self) -> None:
        """Poisson arrivals per lane at the road's start (numpy Generator: reproducible).

        An arrival whose lane already has ``max_waiting_per_lane`` arrivals waiting to
        enter is dropped (counted in ``rejected_arrivals``); its draws are made anyway.
        """
        tr = self.traffic
        if tr is None or tr.flow_veh_per_h_per_lane <= 0:
            return
        rate = tr.flow_veh_per_h_per_lane / 3600.0
        now = self.time_s
        if self._next_arrival is None:
            self._next_arrival = now + self.rng.exponential(1.0 / rate, self.lanes)
        waiting = None   # per lane, asked of SUMO only in a step with an arrival
        for lane in range(self.lanes):
            while self._next_arrival[lane] <= now + 1e-9:
                vtype = "truck" if (lane == 0 and self.rng.random() < tr.truck_share) else "car"
                vid = f"t{self._next_id}"
                self._next_id += 1
                if waiting is None:
                    waiting = self._waiting_per_lane()
                if waiting[lane] >= self.max_waiting_per_lane:
                    self.rejected_arrivals += 1
                else:
                    libsumo.vehicle.add(vid, ROUTE_ID, typeID=vtype, depart="now", departLane=str(lane),
                                        departPos="base", departSpeed="max")
                    if not tr.lane_changes:
                        libsumo.vehicle.setLaneChangeMode(vid, 0)
                    self._waiting[vid] = lane
                    waiting[lane] += 1
                self._next_arrival[lane] += self.rng.exponential(1.0 / rate)

    def _waiting_per_lane(self) -> list[int]:
        """How many of our arrivals wait to enter, per lane (SUMO's pending insertions)."""
        if self._waiting:
            pending = set(libsumo.simulation.getPendingVehicles())
            self._waiting = {vid: lane for vid, lane in self._waiting.items() if vid in pending}
        counts = [0] * self.lanes
        for lane in self._waiting.values():
            counts[lane] += 1
        return counts

    def _hard_braking(self, ego_front_m: float) -> None:
        """Start, continue and end random hard-braking events of traffic vehicles near the ego."""
        tr = self.traffic
        if tr is None or tr.hard_braking.rate_per_veh_h <= 0:
            return
        hb = tr.hard_braking
        now = self.time_s
        v = libsumo.vehicle
        ids = v.getIDList()   # once per step; its order (by id) is the order of the draws
        present = set(ids) if self._braking else ()
        for vid, (decel, end) in list(self._braking.items()):
            if vid not in present:
                del self._braking[vid]
            elif now >= end or v.getSpeed(vid) <= 0.0:
                v.setSpeed(vid, -1)                    # back to its car-following model
                v.setSpeedMode(vid, SPEED_MODE_DEFAULT)
                del self._braking[vid]
            else:
                v.setSpeed(vid, max(v.getSpeed(vid) - decel * self.step_s, 0.0))
        p = 1.0 - math.exp(-hb.rate_per_veh_h * self.step_s / 3600.0)
        for vid in ids:
            if vid in (EGO_ID, LEAD_ID) or vid in self._braking:
                continue
            if abs(v.getLanePosition(vid) - ego_front_m) > hb.radius_m:
                continue
            if self.rng.random() < p:
                decel = self.rng.uniform(hb.decel_min_mps2, hb.decel_max_mps2)
                duration = self.rng.uniform(hb.duration_min_s, hb.duration_max_s)
                self._braking[vid] = (decel, now + duration)
                v.setSpeedMode(vid, SPEED_MODE_HARD_BRAKE)
                v.setSpeed(vid, max(v.getSpeed(vid) - decel * self.step_s, 0.0))
                self.hard_braking_events += 1

    # -- clean-up ----------------------------------------------------------------------
    def close(self) -> None:
        if self._open:
            libsumo.close()
            self._open = False
            self._tmp.cleanup()

    def __enter__(self) -> "EgoBridge":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
