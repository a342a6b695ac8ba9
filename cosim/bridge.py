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

Traffic randomness is ours, drawn from numpy Generators, never SUMO's shared vType RNG:
each arrival's lane-0 truck choice and its speed factor (SUMO's ``normc`` truncated normal,
:func:`truncated_normal`) are drawn by the bridge and set with ``vehicle.setSpeedFactor``
(the vTypes carry ``speedFactor="1"``, so SUMO draws nothing at insertion).

Warm-up (see :func:`warm_state`): the traffic's warm-up runs in its own libsumo session with
its own numpy stream and SUMO seed, ends with ``simulation.saveState``, and every run with
traffic starts a fresh session that loads that state (``--load-state``); the ego and the lead
then enter from the route file one step later. A pool of warm states
(``TrafficSpec.warmup_pool`` = P >= 1) is made once per traffic configuration and process and
reused: sample ``seed`` starts from state j = :func:`warmup_index` (seed, P). A loaded state
does NOT reproduce exactly a warm-up that went on without save/load (SUMO 1.28, precision 17,
even with ``--save-state.rng``: positions differ by ~1e-4 m after 5 s, EIDM's internal
driver state is not in the file), so every traffic run goes through save -> load, pooled or
not, the first run or a later one: a sample's outcome depends only on its scenario.

Hard braking is event driven (see :meth:`EgoBridge._hard_braking`).

libsumo holds one simulation per process; open one bridge at a time.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import heapq
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import libsumo
import numpy as np
from libsumo import _libsumo as _lib  # libsumo's C functions (the wrappers in libsumo.vehicle call these)

from cosim.event_proposal import BoostedProcess, TiltedUniform, TruncatedLognormal, importance_rng
from cosim.network import NETWORKS
from cosim.scenario import ImportanceSpec, TrafficSpec

EGO_ID = "ego"
LEAD_ID = "lead"
ROUTE_ID = "through"
EGO_TYPE = "ego_type"
LEAD_TYPE = "lead_type"
EGO_MIN_GAP_M = 2.5
# speed mode for a vehicle under a hard-braking event: all checks but "regard max decel" (bit 2)
SPEED_MODE_HARD_BRAKE = 27
SPEED_MODE_DEFAULT = 31
#: SUMO's default lane-change mode (``setLaneChangeMode``); 0: no lane changes of its own.
LANE_CHANGE_MODE_DEFAULT = 1621
# at most this many arrivals per lane wait for room at the road's start (a queue of about
# 200 m upstream); a further arrival is dropped and counted in ``rejected_arrivals``
MAX_WAITING_PER_LANE = 30
_ACTIVE: "EgoBridge | None" = None  # the bridge that holds this process's libsumo simulation


def simulation_open() -> bool:
    """True while an :class:`EgoBridge` holds this process's libsumo simulation (libsumo runs one)."""
    return _ACTIVE is not None and _ACTIVE._open


#: Cars' speed factors: SUMO's ``normc(mean, std, 0.2, 2.0)`` (its passenger default is
#: normc(1, 0.1, 0.2, 2)), bounds [-] of the truncated normal drawn by :func:`truncated_normal`.
CAR_SPEED_FACTOR_BOUNDS = (0.2, 2.0)
#: Trucks' speed factor: normc(mean, std, min, max) [-], as the truck vType had it.
TRUCK_SPEED_FACTOR = (1.0, 0.05, 0.5, 1.2)
#: Bump when the warm-up procedure changes: it is part of every warm state's cache key.
WARMUP_VERSION = 1
#: SeedSequence spawn keys of the streams derived from a scenario seed.
_WARMUP_STREAM = 0x5741524D  # pool 0: the run's own warm-up
_POOL_INDEX_STREAM = 0x504F4F4C  # pool P >= 1: which warm state the sample starts from
#: SUMO writes a state's positions, speeds and speed factors with this many digits.
STATE_PRECISION = 17


@dataclass(frozen=True)
class Surroundings:
    """What SUMO says is around the ego after a step (SI units)."""

    time_s: float
    leader_id: str  # "" when there is none within range
    gap_m: float  # bumper gap to the leader (inf without leader)
    leader_speed_mps: float
    leader_accel_mps2: float
    follower_id: str
    follower_gap_m: float  # bumper gap of the follower to the ego's rear (inf without)
    follower_speed_mps: float
    sumo_collisions: tuple[tuple[str, str], ...]  # (collider, victim) pairs SUMO reported this step


def truncated_normal(rng: np.random.Generator, mean: float, std: float, lo: float, hi: float) -> float:
    """A normal draw truncated to [lo, hi] by rejection, as SUMO's ``normc(mean, std, lo, hi)``.

    SUMO's ``Distribution_Parameterized::sample`` draws again while the value lies
    outside [lo, hi]; with ``std <= 0`` it returns ``mean`` without drawing. Same here.
    """
    if std <= 0.0:
        return float(mean)
    while True:
        x = mean + std * rng.standard_normal()
        if lo <= x <= hi:
            return float(x)


def _traffic_vtype_lines(traffic: TrafficSpec) -> list[str]:
    """The traffic mix's vTypes ("car", "truck"); speed factors are set per vehicle. The drivers'
    reaction time (``actionStepLength``), time headway (``tau``) and hardest braking
    (``emergencyDecel``) are the types' own unless ``traffic`` sets them."""
    cf = traffic.car_following
    extra = f' sigma="0.5" sigmaStep="{traffic.sigma_step_s or traffic.DEFAULT_SIGMA_STEP_S}"' if cf == "Krauss" else ""
    if traffic.reaction_time_s is not None:
        extra += f' actionStepLength="{float(traffic.reaction_time_s)!r}"'
    lc = "" if traffic.lane_changes else ' lcStrategic="-1" lcSpeedGain="0" lcKeepRight="0" lcCooperative="0"'

    def given(value, default: str) -> str:
        return default if value is None else repr(float(value))

    tau, ed = traffic.tau_s, traffic.emergency_decel_mps2
    return [
        f'    <vType id="car" vClass="passenger" carFollowModel="{cf}" length="4.5" minGap="2.5" accel="2.6" '
        f'decel="4.5" emergencyDecel="{given(ed, "9")}" tau="{given(tau, "1.0")}" speedFactor="1"{extra}{lc}/>',
        f'    <vType id="truck" vClass="truck" carFollowModel="{cf}" length="12" minGap="3" accel="1.3" '
        f'decel="4" emergencyDecel="{given(ed, "7")}" tau="{given(tau, "1.2")}" maxSpeed="25" speedFactor="1"'
        f"{extra}{lc}/>",
    ]


def vtype_xml(traffic: TrafficSpec | None, ego_length_m: float, lead_length_m: float, mirrored: bool = False) -> str:
    """Vehicle types: the ego (external), a scripted lead, and the traffic mix.

    ``mirrored``: the ego and the lead are only moved and commanded, with no other vehicle
    on their road (:class:`cosim.batch.shared_roads.SharedRoads`): both get Krauss without dawdling.
    Their car-following speed is computed every step and never used, and EIDM's (and the
    lead's default sigma of 0.5, a draw from SUMO's one random number generator per step)
    cost SUMO's step about a tenth more; no outcome changes (tested).
    """
    ego_cf = 'carFollowModel="Krauss" sigma="0"' if mirrored else 'carFollowModel="EIDM"'
    lead_cf = ' carFollowModel="Krauss" sigma="0"' if mirrored else ""
    lines = [
        f'    <vType id="{EGO_TYPE}" {ego_cf} length="{ego_length_m}" minGap="{EGO_MIN_GAP_M}" '
        f'accel="2.6" decel="4.5" emergencyDecel="10" tau="1.2" maxSpeed="70" speedDev="0" color="1,0,0"/>',
        f'    <vType id="{LEAD_TYPE}"{lead_cf} length="{lead_length_m}" minGap="2.5" accel="10" decel="10" '
        f'emergencyDecel="10" maxSpeed="70" speedDev="0" color="0,0,1"/>',
    ]
    if traffic is not None:
        lines += _traffic_vtype_lines(traffic)
    return "<additional>\n" + "\n".join(lines) + "\n</additional>\n"


def _sumo_args(net_file: Path, add: Path, routes: Path, step_s: float, seed: int) -> list[str]:
    """The SUMO command line of every session (warm-up and run)."""
    return [
        "sumo",
        "-n",
        str(net_file),
        "-a",
        str(add),
        "-r",
        str(routes),
        "--step-length",
        f"{step_s:.3f}",
        "--step-method.ballistic",
        "true",
        "--collision.action",
        "warn",
        "--collision.mingap-factor",
        "0",
        "--time-to-teleport",
        "-1",
        "--seed",
        str(int(seed)),
        "--no-step-log",
        "true",
        "--duration-log.disable",
        "true",
        "--no-warnings",
        "true",
        "--default.speeddev",
        "0",
        "--eager-insert",
        "true",
    ]


class _Arrivals:
    """Poisson arrivals per lane at the road's start, drawn from a numpy Generator.

    Per arrival, in this order: the vehicle type (lane 0 only: a truck with probability
    ``truck_share``), its speed factor (:func:`truncated_normal`), then the next arrival
    time of its lane. The draws are made whether the arrival is added or dropped (its
    lane's entry queue full), so the stream does not depend on what is rejected.
    ``on_add(vid, rng)`` is called after a vehicle is added (the bridge draws its first
    hard-braking event time there).
    """

    def __init__(
        self,
        traffic: TrafficSpec,
        lanes: int,
        max_waiting_per_lane: int,
        next_id: int = 0,
        waiting: dict[str, int] | None = None,
        rejected: int = 0,
    ) -> None:
        self.traffic = traffic
        self.lanes = lanes
        self.max_waiting_per_lane = int(max_waiting_per_lane)
        self.next_id = next_id
        self.next_arrival: np.ndarray | None = None
        self.waiting: dict[str, int] = dict(waiting or {})  # added to SUMO, maybe not yet entered -> lane
        self.rejected = rejected
        #: the earliest next arrival of any lane [s] (-inf: not drawn yet; inf: no flow), so that a step
        #: with no arrival due costs one comparison (``spawn`` does nothing before it)
        self.next_due_s = -math.inf if traffic.flow_veh_per_h_per_lane > 0 else math.inf

    def spawn(self, rng: np.random.Generator, now: float, on_add=None) -> None:
        tr = self.traffic
        if tr.flow_veh_per_h_per_lane <= 0:
            return
        rate = tr.flow_veh_per_h_per_lane / 3600.0
        if self.next_arrival is None:
            self.next_arrival = now + rng.exponential(1.0 / rate, self.lanes)
        waiting = None  # per lane, asked of SUMO only in a step with an arrival
        lo, hi = CAR_SPEED_FACTOR_BOUNDS
        for lane in range(self.lanes):
            while self.next_arrival[lane] <= now + 1e-9:
                truck = lane == 0 and rng.random() < tr.truck_share
                if truck:
                    speed_factor = truncated_normal(rng, *TRUCK_SPEED_FACTOR)
                else:
                    speed_factor = truncated_normal(rng, tr.speed_factor_mean, tr.speed_factor_std, lo, hi)
                vid = f"t{self.next_id}"
                self.next_id += 1
                if waiting is None:
                    waiting = self.waiting_per_lane()
                if waiting[lane] >= self.max_waiting_per_lane:
                    self.rejected += 1
                else:
                    libsumo.vehicle.add(
                        vid,
                        ROUTE_ID,
                        typeID="truck" if truck else "car",
                        depart="now",
                        departLane=str(lane),
                        departPos="base",
                        departSpeed="max",
                    )
                    libsumo.vehicle.setSpeedFactor(vid, speed_factor)
                    if not tr.lane_changes:
                        libsumo.vehicle.setLaneChangeMode(vid, 0)
                    self.waiting[vid] = lane
                    waiting[lane] += 1
                    if on_add is not None:
                        on_add(vid, rng)
                self.next_arrival[lane] += rng.exponential(1.0 / rate)
        self.next_due_s = float(self.next_arrival.min())

    def waiting_per_lane(self) -> list[int]:
        """How many of our arrivals wait to enter, per lane (SUMO's pending insertions)."""
        if self.waiting:
            pending = set(libsumo.simulation.getPendingVehicles())
            self.waiting = {vid: lane for vid, lane in self.waiting.items() if vid in pending}
        counts = [0] * self.lanes
        for lane in self.waiting.values():
            counts[lane] += 1
        return counts


# -- warm states -----------------------------------------------------------------------
@dataclass(frozen=True)
class WarmState:
    """A saved warm-up: SUMO's state file and the bridge's own bookkeeping at its time.

    ``time_s`` is the state's simulation time [s]; ``next_id`` the next traffic id;
    ``waiting`` the arrivals still waiting to enter, as (id, lane) pairs; ``rejected``
    the arrivals dropped during the warm-up; ``index`` the pool index (None: the run's
    own warm-up, pool 0); ``key`` the hex digest it is cached under.
    """

    path: Path
    time_s: float
    next_id: int
    waiting: tuple[tuple[str, int], ...]
    rejected: int
    index: int | None
    key: str


#: Traffic fields left out of a warm state's key while unset (None), so that a configuration that does
#: not set them has the key, and so the pooled warm-up seeds, it had before they existed.
UNSET_OUT_OF_KEY = ("reaction_time_s", "tau_s", "emergency_decel_mps2")
#: Traffic fields that act only after the warm-up (not part of a warm state's key).
POST_WARMUP_FIELDS = ("hard_braking", "cut_ins", "stops", "warmup_pool")
_NET_DIGEST: dict[str, str] = {}
_WARM_CACHE: dict[str, WarmState] = {}
_CACHE_DIR: Path | None = None


def _cache_dir() -> Path:
    """This process's warm-state directory (removed at exit)."""
    global _CACHE_DIR
    if _CACHE_DIR is None or not _CACHE_DIR.exists():
        _CACHE_DIR = Path(tempfile.mkdtemp(prefix="aeb-warm-"))
        atexit.register(shutil.rmtree, _CACHE_DIR, True)
    return _CACHE_DIR


def warm_states_made() -> int:
    """How many warm states this process holds (made or loaded since the last clear)."""
    return len(_WARM_CACHE)


def clear_warm_cache() -> None:
    """Forget (and delete) this process's cached warm states."""
    for ws in _WARM_CACHE.values():
        if _CACHE_DIR is not None and ws.path.parent == _CACHE_DIR:  # never a shared folder's (WARM_DIR_ENV)
            ws.path.unlink(missing_ok=True)
    _WARM_CACHE.clear()


def warmup_config(road: str, traffic: TrafficSpec, step_s: float, max_waiting_per_lane: int) -> dict:
    """Everything a warm-up's outcome depends on, but its seed (JSON-able).

    The road (name and network file digest), the traffic fields the warm-up uses (all
    but :data:`POST_WARMUP_FIELDS`), the traffic vTypes as written, the SUMO step [s],
    the entry-queue cap, SUMO's version and :data:`WARMUP_VERSION`.
    """
    net_file = Path(NETWORKS[road][2])
    if road not in _NET_DIGEST:
        _NET_DIGEST[road] = hashlib.sha256(net_file.read_bytes()).hexdigest()
    spec = {
        f.name: getattr(traffic, f.name)
        for f in fields(traffic)
        if f.name not in POST_WARMUP_FIELDS and not (f.name in UNSET_OUT_OF_KEY and getattr(traffic, f.name) is None)
    }
    return {
        "version": WARMUP_VERSION,
        "sumo": libsumo.getVersion()[1],
        "road": road,
        "net": _NET_DIGEST[road],
        "traffic": spec,
        "vtypes": _traffic_vtype_lines(traffic),
        "step_s": round(float(step_s), 9),
        "max_waiting_per_lane": int(max_waiting_per_lane),
        "state_precision": STATE_PRECISION,
    }


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def warmup_index(seed: int, pool: int) -> int:
    """Which of the ``pool`` warm states sample ``seed`` starts from: a hash of the seed mod pool."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(_POOL_INDEX_STREAM,))
    return int(ss.generate_state(1, np.uint64)[0] % np.uint64(pool))


def warmup_seed(
    road: str, traffic: TrafficSpec, step_s: float, seed: int, max_waiting_per_lane: int = MAX_WAITING_PER_LANE
) -> tuple[np.random.SeedSequence, int | None, str]:
    """(SeedSequence of the warm-up, pool index or None, cache key) for a sample ``seed``.

    ``traffic.warmup_pool`` = 0: the warm-up is seeded by the sample seed alone (its
    own stream, not the sample's). P >= 1: by (the configuration's digest, j) with
    j = :func:`warmup_index` (seed, P), never by the sample.
    """
    config = warmup_config(road, traffic, step_s, max_waiting_per_lane)
    pool = traffic.warmup_pool
    if pool == 0:
        ss, index = np.random.SeedSequence(int(seed), spawn_key=(_WARMUP_STREAM,)), None
    else:
        index = warmup_index(seed, pool)
        ss = np.random.SeedSequence(int(_digest(config), 16), spawn_key=(index,))
    return ss, index, _digest({"config": config, "entropy": str(ss.entropy), "spawn_key": list(ss.spawn_key)})


def make_warm_state(
    road: str,
    traffic: TrafficSpec,
    step_s: float,
    ss: np.random.SeedSequence,
    path: Path,
    max_waiting_per_lane: int = MAX_WAITING_PER_LANE,
    index: int | None = None,
    key: str = "",
) -> WarmState:
    """Run a warm-up in its own libsumo session and save its state to ``path``.

    The session has the traffic only (no ego, no lead), SUMO seed and numpy Generator
    both from ``ss`` (streams 0 and 1), no hard braking, and runs
    round(warmup_s / step_s) - 1 steps: the run's session then makes one more traffic
    step and the step in which the ego enters, as a run without a state did. The state
    is written with :data:`STATE_PRECISION` digits and without SUMO's RNG states (the
    run's SUMO randomness comes from the run's own seed).
    """
    n_warm = int(round(traffic.warmup_s / step_s))
    sumo_seed = int(np.random.SeedSequence(ss.entropy, spawn_key=ss.spawn_key + (0,)).generate_state(1)[0] & 0x7FFFFFFF)
    rng = np.random.default_rng(np.random.SeedSequence(ss.entropy, spawn_key=ss.spawn_key + (1,)))
    lanes = NETWORKS[road][3]
    with tempfile.TemporaryDirectory(prefix="aeb-warmup-") as tmp:
        add, routes = Path(tmp) / "traffic.add.xml", Path(tmp) / "road.rou.xml"
        add.write_text("<additional>\n" + "\n".join(_traffic_vtype_lines(traffic)) + "\n</additional>\n")
        routes.write_text(f'<routes>\n    <route id="{ROUTE_ID}" edges="road"/>\n</routes>\n')
        args = _sumo_args(NETWORKS[road][2], add, routes, step_s, sumo_seed)
        args += ["--save-state.precision", str(STATE_PRECISION)]
        try:
            libsumo.start(args)
        except Exception as exc:
            raise RuntimeError(f"SUMO failed to start the warm-up: {exc}") from exc
        try:
            arrivals = _Arrivals(traffic, lanes, max_waiting_per_lane)
            for _ in range(n_warm - 1):
                arrivals.spawn(rng, libsumo.simulation.getTime())
                libsumo.simulationStep()
            arrivals.waiting_per_lane()  # prune the entered ones
            libsumo.simulation.saveState(str(path))
            time_s = libsumo.simulation.getTime()
        finally:
            libsumo.close()
    return WarmState(
        Path(path), time_s, arrivals.next_id, tuple(arrivals.waiting.items()), arrivals.rejected, index, key
    )


def warm_state(
    road: str,
    traffic: TrafficSpec,
    step_s: float,
    seed: int,
    workdir: Path,
    max_waiting_per_lane: int = MAX_WAITING_PER_LANE,
) -> WarmState:
    """The warm state a run with sample ``seed`` starts from (made now, or cached).

    Pool 0: made in ``workdir`` (the bridge's own directory) for this run only. Pool
    P >= 1: looked up in this process's cache by :func:`warmup_seed`'s key, made and
    cached there on a miss.
    """
    ss, index, key = warmup_seed(road, traffic, step_s, seed, max_waiting_per_lane)
    if index is None:
        return make_warm_state(road, traffic, step_s, ss, Path(workdir) / "warm.xml", max_waiting_per_lane, None, key)
    ws = _WARM_CACHE.get(key)
    if ws is not None and ws.path.exists():
        return ws
    shared = os.environ.get(WARM_DIR_ENV)
    if shared:
        ws = _shared_warm_state(Path(shared), road, traffic, step_s, ss, max_waiting_per_lane, index, key)
    else:
        ws = make_warm_state(
            road, traffic, step_s, ss, _cache_dir() / f"{key[:32]}.xml", max_waiting_per_lane, index, key
        )
    _WARM_CACHE[key] = ws
    return ws


#: A folder named by this environment variable holds warm states shared by processes (the
#: workers of one batch: ``aeb-cosim batch`` sets it to ``DIR/warm_states``). A state there is
#: made by whichever process needs it first and then loaded by all; it depends only on its key,
#: so any process makes the same one. Files are named by the key and a digest of this module's
#: source (a state made by other code is never loaded), written atomically.
WARM_DIR_ENV = "AEB_COSIM_WARM_DIR"
_SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:12]


def _read_shared(state: Path, meta: Path, index: int, key: str) -> WarmState | None:
    """The shared warm state at ``state`` / ``meta`` if both are there and readable, else None."""
    if not (state.is_file() and meta.is_file()):
        return None
    try:
        m = json.loads(meta.read_text())
        return WarmState(
            state,
            float(m["time_s"]),
            int(m["next_id"]),
            tuple((str(a), int(b)) for a, b in m["waiting"]),
            int(m["rejected"]),
            index,
            key,
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None  # unreadable: make it again


@contextlib.contextmanager
def _exclusive(lock_path: Path):
    """An exclusive ``flock`` on ``lock_path`` while in the block (released when the process ends, even
    killed); no lock where ``fcntl`` is missing (then two processes may both make a state: same file)."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    with open(lock_path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _shared_warm_state(
    folder: Path, road: str, traffic: TrafficSpec, step_s: float, ss, max_waiting_per_lane: int, index: int, key: str
) -> WarmState:
    folder.mkdir(parents=True, exist_ok=True)
    name = f"{key[:32]}-{_SOURCE_DIGEST}"
    state, meta = folder / f"{name}.xml", folder / f"{name}.json"
    found = _read_shared(state, meta, index, key)
    if found is not None:
        return found
    # one process makes it while the others that need it wait, then load it (two workers needing the
    # same state at once both made it before: 2 of 39 warm-ups in a batch of 48 traffic samples)
    with _exclusive(folder / f".{name}.lock"):
        found = _read_shared(state, meta, index, key)  # made while we waited
        if found is not None:
            return found
        tmp = folder / f".{name}.{os.getpid()}.xml"
        ws = make_warm_state(road, traffic, step_s, ss, tmp, max_waiting_per_lane, index, key)
        os.replace(tmp, state)
        tmp_meta = folder / f".{name}.{os.getpid()}.json"
        tmp_meta.write_text(
            json.dumps(
                {"time_s": ws.time_s, "next_id": ws.next_id, "waiting": list(ws.waiting), "rejected": ws.rejected}
            )
        )
        os.replace(tmp_meta, meta)
    return WarmState(state, ws.time_s, ws.next_id, ws.waiting, ws.rejected, index, key)


class EgoBridge:
    """A libsumo simulation with the ego mirrored in it.

    Parameters
    ----------
    road : a name of :data:`cosim.network.NETWORKS`
    step_s : SUMO step [s], whole milliseconds
    seed : the sample seed: SUMO's random seed of the run (car-following noise,
        lane-change dawdling), and what the warm-up seed / pool index derive from
    rng : numpy Generator of the sample (arrivals after the warm-up, hard-braking events)
    ego_lane, ego_front_m, ego_speed_mps : where the ego enters (lane index, front-bumper
        lane position [m]) and at which speed [m/s]
    lead : (rear-bumper position [m], speed [m/s], length [m]) of a scripted lead in the
        ego's lane, or None
    traffic : stochastic traffic, or None; it runs alone for ``traffic.warmup_s`` first
        (a warm state, :func:`warm_state`)
    ego_length_m : the ego's length [m]
    sensor_range_m : leaders farther than this are not reported [m]
    max_waiting_per_lane : arrivals of one lane that may wait for room at the road's start

    A Poisson arrival is added to SUMO at the road's start (``depart="now"``); while the
    lane's entry is occupied it waits there, and SUMO retries it every step. When
    ``max_waiting_per_lane`` earlier arrivals of its lane are still waiting (a queue that
    reaches back to the start, e.g. behind an ego at rest), the arrival is dropped and
    counted in :attr:`rejected_arrivals` (warm-up included); its random draws are made all
    the same, so the numpy stream does not depend on what is rejected. Without a cap the
    backlog grows for ever: at 1800 veh/h a blocked lane adds one waiting vehicle every 2 s.

    With traffic and ``warmup_s`` >= one step, the run's session starts from a warm state
    (``--load-state``) at ``insert_s - step_s``; the sample's arrivals start there (fresh
    exponential inter-arrival times from ``rng``: the same Poisson process), the hard-braking
    clocks of the loaded vehicles are drawn (in id order), and the ego enters in the
    second step. Ids of new arrivals continue the warm-up's.

    The ego and the lead are loaded as route-file vehicles with ``insertionChecks="none"``
    departing at ``insert_s``: SUMO then puts them exactly where asked at the asked speed,
    even where its own drivers would find the gap too short (a CCRb test starts 12 m
    behind a 50 km/h target). Traffic vehicles overlapping the ego's place are removed
    just before.

    ``extra_sumo_args``: further SUMO command-line tokens for the run's session (not the
    warm-up's), appended after the bridge's own, e.g. SUMO's SSM device
    (``["--device.ssm.probability", "1", "--device.ssm.file", "ssm.xml"]``) for a
    cross-check; options that change the dynamics are the caller's responsibility.
    """

    def __init__(
        self,
        *,
        road: str,
        step_s: float,
        seed: int,
        rng: np.random.Generator,
        ego_lane: int,
        ego_front_m: float,
        ego_speed_mps: float,
        lead: tuple[float, float, float] | None = None,
        traffic: TrafficSpec | None = None,
        ego_length_m: float = 4.5,
        sensor_range_m: float = 200.0,
        max_waiting_per_lane: int = MAX_WAITING_PER_LANE,
        extra_sumo_args: tuple[str, ...] | list[str] = (),
        importance: ImportanceSpec | None = None,
    ) -> None:
        global _ACTIVE
        if simulation_open():
            raise RuntimeError("libsumo runs one simulation per process: close the open EgoBridge first")
        self.road = road
        self.net_file, self.lanes, self.length_m = NETWORKS[road][2], NETWORKS[road][3], NETWORKS[road][4]
        self.step_s = step_s
        self.traffic = traffic
        self.rng = rng
        self.sensor_range_m = sensor_range_m
        self.ego_length_m = ego_length_m
        self._open = False
        self._forked = False  # forked_copy()
        lead_length_m = lead[2] if lead is not None else 4.5
        self._tmp = tempfile.TemporaryDirectory(prefix="aeb-cosim-")
        add = Path(self._tmp.name) / "vtypes.add.xml"
        add.write_text(vtype_xml(traffic, ego_length_m, lead_length_m))
        n_warm = int(round(traffic.warmup_s / step_s)) if traffic is not None else 0
        self.insert_s = n_warm * step_s
        self.warm_state: WarmState | None = None
        try:
            if n_warm >= 1:
                self.warm_state = warm_state(road, traffic, step_s, seed, Path(self._tmp.name), max_waiting_per_lane)
        except Exception:
            self._tmp.cleanup()
            raise
        # steps of the run's session before the ego's first surroundings (the ego enters in the last)
        self._pre_steps = 2 if self.warm_state is not None else n_warm + 1
        routes = Path(self._tmp.name) / "ego.rou.xml"
        vehicles = [f'    <route id="{ROUTE_ID}" edges="road"/>']
        if lead is not None:
            vehicles.append(
                f'    <vehicle id="{LEAD_ID}" type="{LEAD_TYPE}" route="{ROUTE_ID}" depart="{self.insert_s:.3f}" '
                f'departLane="{ego_lane}" departPos="{float(lead[0] + lead[2])!r}" '
                f'departSpeed="{float(lead[1])!r}" insertionChecks="none"/>'
            )
        vehicles.append(
            f'    <vehicle id="{EGO_ID}" type="{EGO_TYPE}" route="{ROUTE_ID}" depart="{self.insert_s:.3f}" '
            f'departLane="{ego_lane}" departPos="{float(ego_front_m)!r}" departSpeed="{float(ego_speed_mps)!r}" '
            f'insertionChecks="none"/>'
        )
        routes.write_text("<routes>\n" + "\n".join(vehicles) + "\n</routes>\n")
        self._ego_spec = (ego_lane, ego_front_m, ego_speed_mps)
        args = _sumo_args(self.net_file, add, routes, step_s, seed)
        # extra SUMO options for this run's session only (never the warm-up's), appended after ours:
        # e.g. SUMO's SSM device, ("--device.ssm.probability", "1", "--device.ssm.file", path)
        if isinstance(extra_sumo_args, str) or not all(isinstance(a, str) for a in extra_sumo_args):
            self._tmp.cleanup()
            raise ValueError(
                "EgoBridge: extra_sumo_args must be a sequence of strings (SUMO command-line "
                f"tokens), got {extra_sumo_args!r}"
            )
        args += list(extra_sumo_args)
        if self.warm_state is not None:
            args += ["--load-state", str(self.warm_state.path)]
        try:
            libsumo.start(args)
        except Exception as exc:  # libsumo's own message is terse; SUMO printed the details
            self._tmp.cleanup()
            raise RuntimeError(f"SUMO failed to start: {exc}") from exc
        self._open = True
        _ACTIVE = self
        self._lane_y = [libsumo.lane.getShape(f"road_{i}")[0][1] for i in range(self.lanes)]
        ws = self.warm_state
        self._arrivals = (
            _Arrivals(
                traffic,
                self.lanes,
                max_waiting_per_lane,
                *((ws.next_id, dict(ws.waiting), ws.rejected) if ws is not None else ()),
            )
            if traffic is not None
            else None
        )
        self._braking: dict[str, tuple[float, float]] = {}  # vehicle -> (decel, end time)
        self._events: list[tuple[float, int, str]] = []  # (time [s], sequence number, vehicle): a heap
        self._event_seq = 0
        hb = traffic.hard_braking if traffic is not None else None
        self._hb_rate_per_s = hb.rate_per_veh_h / 3600.0 if hb is not None else 0.0
        self.max_waiting_per_lane = int(max_waiting_per_lane)
        self.ego_lane = ego_lane
        self.lead_present = lead is not None
        self.hard_braking_events = 0
        ci = traffic.cut_ins if traffic is not None else None
        self._ci_rate_per_m = ci.rate_per_km / 1000.0 if ci is not None else 0.0
        self._ci_next_m = math.inf  # the ego's distance [m] at the next cut-in (drawn at the start)
        self._cutting: dict[str, float] = {}  # cutter -> the end of its hold [s]
        #: cut-ins made and skipped (no vehicle to move, or the ego's leader nearer), and the time of
        #: the last one [s of the run] (NaN: none)
        self.cut_ins = 0
        self.cut_ins_skipped = 0
        self.last_cut_in_s = math.nan
        st = traffic.stops if traffic is not None else None
        self._st_rate_per_m = st.rate_per_km / 1000.0 if st is not None else 0.0
        self._st_next_m = math.inf  # the ego's distance [m] at the next stop (drawn at the start)
        # stopping or stopped vehicle -> [when it is at rest and held there, when it drives on, held] [s]
        self._stopped: dict[str, list] = {}
        #: stops made and skipped (no vehicle near the drawn place)
        self.stops = 0
        self.stops_skipped = 0
        self._ego_y = self._lane_y[ego_lane]
        self._follower_id, self._follower_min_gap_m = "", math.nan  # the last follower seen and its minGap [m]
        self._sumo_step = libsumo.simulationStep  # start() takes the C++ step itself when no step listeners
        self._boosts(importance, seed)

    def _boosts(self, imp: ImportanceSpec | None, seed: int) -> None:
        """The proposal's boost processes and their likelihood ratios (:mod:`cosim.event_proposal`):
        hard braking of the ego's leader (in time), cut-ins and stops (in the ego's distance)."""
        self._hb_is = self._ci_is = self._st_is = None
        self._leader = ""  # the ego's leader at the end of the last step ("" none)
        self._front_seen_m = math.nan  # the ego's front at the last step the distance processes saw [m]
        self._ci_boost_next_m = self._st_boost_next_m = math.inf  # the ego's distance at the next boost event
        self._hb_boost_next_s = math.inf  # the time of the next boost hard braking [s]
        self._distance_boosts = False
        if imp is None or not imp.active or self.traffic is None:
            return
        self._is_rng = importance_rng(seed)
        tr = self.traffic
        if imp.hard_braking_boost_per_h > 0:
            hb = tr.hard_braking
            nominal = TiltedUniform(hb.decel_min_mps2, hb.decel_max_mps2)
            self._hb_boost_marks = TiltedUniform(hb.decel_min_mps2, hb.decel_max_mps2, imp.hard_braking_decel_tilt)
            self._hb_is = BoostedProcess(
                self._hb_rate_per_s, imp.hard_braking_boost_per_h / 3600.0, nominal, self._hb_boost_marks
            )
        if imp.cut_in_boost_per_km > 0:
            ci = tr.cut_ins
            nominal = TruncatedLognormal(ci.gap_median_m, ci.gap_log_sd, ci.gap_min_m, ci.gap_max_m)
            median = imp.cut_in_gap_median_m if imp.cut_in_gap_median_m is not None else ci.gap_median_m
            self._ci_boost_marks = TruncatedLognormal(median, ci.gap_log_sd, ci.gap_min_m, ci.gap_max_m)
            self._ci_is = BoostedProcess(
                self._ci_rate_per_m, imp.cut_in_boost_per_km / 1000.0, nominal, self._ci_boost_marks, math.log
            )
        if imp.stop_boost_per_km > 0:
            st = tr.stops
            nominal = TiltedUniform(st.decel_min_mps2, st.decel_max_mps2)
            self._st_boost_marks = TiltedUniform(st.decel_min_mps2, st.decel_max_mps2, imp.stop_decel_tilt)
            self._st_is = BoostedProcess(
                self._st_rate_per_m, imp.stop_boost_per_km / 1000.0, nominal, self._st_boost_marks
            )
        self._distance_boosts = self._ci_is is not None or self._st_is is not None

    @property
    def event_log_weight(self) -> float:
        """log f/q of the traffic events so far under the proposal (0.0 without one)."""
        return sum((p.log_weight for _, p in self._boosted()), 0.0)

    def event_stats(self) -> dict:
        """The boosted traffic processes' statistics columns (:data:`cosim.event_proposal.STATS_COLUMNS`;
        those of a process without a boost are empty)."""
        out: dict = {}
        for name, p in self._boosted():
            out.update(p.stats(name))
        return out

    def _boosted(self):
        """(name, process) of each boost; the distance processes observed up to the ego's front at
        the last step that checked them (their exposure)."""
        seen = self._front_seen_m - self._ego_spec[1] if math.isfinite(self._front_seen_m) else 0.0
        for name, p in (("leader_braking", self._hb_is), ("cut_in", self._ci_is), ("stop", self._st_is)):
            if p is not None:
                if p is not self._hb_is:
                    p.exposure = seen
                yield name, p

    # bookkeeping of the arrivals (names the tests and benchmarks use)
    @property
    def rejected_arrivals(self) -> int:
        """Arrivals dropped because their lane's entry queue was full (warm-up included)."""
        return self._arrivals.rejected if self._arrivals is not None else 0

    @property
    def _next_id(self) -> int:
        return self._arrivals.next_id if self._arrivals is not None else 0

    @property
    def _next_arrival(self):
        return self._arrivals.next_arrival if self._arrivals is not None else None

    @property
    def warmup_index(self) -> int | None:
        """The pool index of the warm state this run started from (None: own warm-up or none)."""
        return self.warm_state.index if self.warm_state is not None else None

    # -- set-up ------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return libsumo.simulation.getTime()

    def start(self) -> Surroundings:
        """Run the traffic warm-up (or load it), insert the ego (and lead) and return what the ego sees at t = 0."""
        lane, front, _ = self._ego_spec
        if self.warm_state is not None and self._hb_rate_per_s > 0:
            # the loaded traffic's hard-braking clocks, drawn in insertion (id) order
            ours = [
                vid
                for vid in libsumo.vehicle.getIDList() + libsumo.simulation.getPendingVehicles()
                if vid[:1] == "t" and vid[1:].isdigit()
            ]
            for vid in sorted(set(ours), key=lambda x: int(x[1:])):
                self._schedule(vid, self.time_s, self.rng)
        for k in range(self._pre_steps):
            self._spawn_traffic()
            if k == self._pre_steps - 1:
                self._clear_place(lane, front)
            libsumo.simulationStep()
        # a traffic vehicle that changed into the ego's lane during the insertion step (SUMO's
        # lane changes are instantaneous; the more likely the longer the step): removed too
        self._clear_place(lane, front)
        present = libsumo.vehicle.getIDList()
        for vid in (EGO_ID,) + ((LEAD_ID,) if self.lead_present else ()):
            if vid not in present:
                raise RuntimeError(f"SUMO did not insert {vid!r} at t = {self.insert_s} s")
            libsumo.vehicle.setSpeedMode(vid, 0)
            libsumo.vehicle.setLaneChangeMode(vid, 0)
            libsumo.vehicle.setSpeed(vid, libsumo.vehicle.getSpeed(vid))
        self._t0 = self.time_s
        if self._ci_rate_per_m > 0:  # the first cut-in's distance (drawn only where there are cut-ins)
            self._ci_next_m = self.rng.exponential(1.0 / self._ci_rate_per_m)
        if self._st_rate_per_m > 0:  # the first stop's distance (drawn only where there are stops)
            self._st_next_m = self.rng.exponential(1.0 / self._st_rate_per_m)
        self._start_boosts()
        # the step of every run-phase step: SUMO's own C++ step, without libsumo.simulationStep's Python
        # wrapper, when no TraCI step listener is registered (the wrapper then does nothing more)
        listeners = getattr(getattr(libsumo, "_stepManager", None), "_stepListeners", None)
        step = getattr(getattr(libsumo, "_libsumo", None), "simulation_step", None)
        self._sumo_step = (
            step
            if (
                isinstance(listeners, dict)
                and not listeners
                and step is not None
                and libsumo.simulationStep.__module__ == "libsumo"
            )
            else libsumo.simulationStep
        )
        return self.surroundings(())

    def _start_boosts(self) -> None:
        """The boost processes' first events (from their own stream), at the run's start."""
        if self._hb_is is not None:
            self._hb_boost_next_s = self._t0 + self._is_rng.exponential(1.0 / self._hb_is.boost)
            self._hb_checked_s = self._t0
        if self._ci_is is not None:
            self._ci_boost_next_m = self._is_rng.exponential(1.0 / self._ci_is.boost)
        if self._st_is is not None:
            self._st_boost_next_m = self._is_rng.exponential(1.0 / self._st_is.boost)
        if self._distance_boosts:
            self._front_seen_m = self._ego_spec[1]

    def _clear_place(self, lane: int, front_m: float, behind_m: float = 30.0) -> None:
        """Remove traffic vehicles in the ego's lane from ``behind_m`` behind its rear to 60 m ahead
        (never the ego or the lead)."""
        for vid in libsumo.lane.getLastStepVehicleIDs(f"road_{lane}"):
            if vid in (EGO_ID, LEAD_ID):
                continue
            pos = libsumo.vehicle.getLanePosition(vid)
            if front_m - self.ego_length_m - behind_m <= pos <= front_m + 60.0:
                libsumo.vehicle.remove(vid)

    # -- per step ----------------------------------------------------------------------
    def step(self, ego_front_m: float, ego_speed_mps: float, lead_speed_next_mps: float | None = None) -> Surroundings:
        """Mirror the ego (state at the END of this step), drive the lead, advance SUMO, read back."""
        lid, gap, ls, la, fid, fgap, fs, collisions = self.advance(
            ego_front_m, ego_speed_mps, lead_speed_next_mps, collisions=True
        )
        return Surroundings(self.time_s - getattr(self, "_t0", 0.0), lid, gap, ls, la, fid, fgap, fs, collisions)

    def advance(
        self,
        ego_front_m: float,
        ego_speed_mps: float,
        lead_speed_next_mps: float | None = None,
        collisions: bool = False,
    ) -> tuple:
        """:meth:`step` as a plain tuple, what a run's loop reads every SUMO step:
        (leader id, gap [m], leader speed [m/s], leader acceleration [m/s^2], follower id,
        follower gap [m], follower speed [m/s], SUMO's collisions), the fields of
        :class:`Surroundings` but its time; the collisions (SUMO's list, a pure read) only
        with ``collisions=True``, else None.

        The same TraCI calls on the same values as :meth:`step` (through libsumo's C
        functions, ``libsumo._libsumo``, without the Python wrappers around them), so SUMO
        and the run go exactly the same way.
        """
        lib = _lib
        lib.vehicle_moveToXY(EGO_ID, "road", self.ego_lane, float(ego_front_m), self._ego_y, 90.0, 2)
        lib.vehicle_setSpeed(EGO_ID, float(ego_speed_mps))
        if self.lead_present and lead_speed_next_mps is not None and LEAD_ID in lib.vehicle_getIDList():
            lib.vehicle_setSpeed(LEAD_ID, float(lead_speed_next_mps))
        arrivals = self._arrivals
        if arrivals is not None or self._hb_rate_per_s > 0:
            now = lib.simulation_getTime()
            if arrivals is not None and now + 1e-9 >= arrivals.next_due_s:
                arrivals.spawn(self.rng, now, self._schedule_new if self._hb_rate_per_s > 0 else None)
            if self._hb_rate_per_s > 0 and (
                self._braking or (self._events and self._events[0][0] <= now) or self._hb_is is not None
            ):
                self._hard_braking(ego_front_m, now)
        if self._ci_rate_per_m > 0 and (
            self._cutting
            or ego_front_m - self._ego_spec[1] >= self._ci_next_m
            or ego_front_m - self._ego_spec[1] >= self._ci_boost_next_m
        ):
            self._cut_ins(ego_front_m, ego_speed_mps)
        if self._st_rate_per_m > 0 and (
            self._stopped
            or ego_front_m - self._ego_spec[1] >= self._st_next_m
            or ego_front_m - self._ego_spec[1] >= self._st_boost_next_m
        ):
            self._stops(ego_front_m)
        if self._distance_boosts:
            self._front_seen_m = ego_front_m
        self._sumo_step()
        col = tuple((c.collider, c.victim) for c in lib.simulation_getCollisions()) if collisions else None
        rng_m = self.sensor_range_m
        lid, d = lib.vehicle_getLeader(EGO_ID, rng_m)  # ('', -1): none
        if lid and d + EGO_MIN_GAP_M <= rng_m:
            gap = d + EGO_MIN_GAP_M
            ls, la = lib.vehicle_getSpeed(lid), lib.vehicle_getAcceleration(lid)
        else:
            lid, gap, ls, la = "", math.inf, math.nan, math.nan
        self._leader = lid
        fid, d = lib.vehicle_getFollower(EGO_ID, rng_m)
        if fid:
            if fid != self._follower_id:  # a vehicle's minGap is its type's: asked once per follower
                self._follower_id, self._follower_min_gap_m = fid, lib.vehicle_getMinGap(fid)
            fgap = d + self._follower_min_gap_m  # SUMO's follower gap excludes the follower's minGap
            fs = lib.vehicle_getSpeed(fid)
        else:
            fid, fgap, fs = "", math.inf, math.nan
        return lid, gap, ls, la, fid, fgap, fs, col

    def surroundings(self, collisions) -> Surroundings:
        v = libsumo.vehicle
        lead = v.getLeader(EGO_ID, self.sensor_range_m)
        if lead and lead[0] and lead[1] + EGO_MIN_GAP_M <= self.sensor_range_m:
            lid, gap = lead[0], lead[1] + EGO_MIN_GAP_M
            ls, la = v.getSpeed(lid), v.getAcceleration(lid)
        else:
            lid, gap, ls, la = "", math.inf, math.nan, math.nan
        self._leader = lid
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
        follow = _lib.vehicle_getFollowSpeed(
            EGO_ID, float(ego_speed_mps), float(gap_m - EGO_MIN_GAP_M), float(leader_speed_mps), 4.5
        )
        return min(set_speed_mps, max(follow, 0.0))

    # -- traffic -----------------------------------------------------------------------
    def _spawn_traffic(self) -> None:
        """The sample's Poisson arrivals (see :class:`_Arrivals`), each with its hard-braking clock."""
        if self._arrivals is None:
            return
        self._arrivals.spawn(self.rng, self.time_s, self._schedule_new if self._hb_rate_per_s > 0 else None)

    def _schedule_new(self, vid: str, rng: np.random.Generator) -> None:
        self._schedule(vid, self.time_s, rng)

    def _schedule(self, vid: str, after_s: float, rng: np.random.Generator) -> None:
        """Draw ``vid``'s next hard-braking event time: ``after_s`` + Exp(rate) [s]."""
        t = after_s + rng.exponential(1.0 / self._hb_rate_per_s)
        heapq.heappush(self._events, (t, self._event_seq, vid))
        self._event_seq += 1

    def _hard_braking(self, ego_front_m: float, now: float | None = None) -> None:
        """Continue and end ongoing hard-braking events, start those whose time has come.

        Event driven: each traffic vehicle carries the time of its next event, drawn
        when it is added (or, for a loaded warm state, at the load, in id order) as an
        exponential with rate ``rate_per_veh_h``; a heap holds them. In a step at time t
        every event with time <= t is handled: a vehicle on the road, not braking and
        within ``radius_m`` of the ego's front brakes (deceleration and duration drawn
        now), any other just draws its next time; a vehicle that left the road is
        dropped. This is the per-step Bernoulli of probability 1 - exp(-rate * step)
        for each eligible vehicle that the bridge used before (the probability of at
        least one event of a Poisson process within a step), thinned by eligibility: the
        same process in distribution, at a cost per event instead of per vehicle and step.
        """
        if self._hb_rate_per_s <= 0:
            return
        hb = self.traffic.hard_braking
        now = self.time_s if now is None else now  # SUMO's time at this step's start [s]
        v = libsumo.vehicle
        get_speed, set_speed, step_s = _lib.vehicle_getSpeed, _lib.vehicle_setSpeed, self.step_s
        for vid, (decel, end) in list(self._braking.items()):
            try:
                speed = get_speed(vid)
            except libsumo.TraCIException:  # it left the road
                del self._braking[vid]
                continue
            if now >= end or speed <= 0.0:
                set_speed(vid, -1)  # back to its car-following model
                v.setSpeedMode(vid, SPEED_MODE_DEFAULT)
                del self._braking[vid]
            else:
                set_speed(vid, max(speed - decel * step_s, 0.0))
        boost, lid = self._hb_is, self._leader
        lead_ok = boost is not None and self._leader_can_brake(lid, ego_front_m, now)
        events = self._events
        while events and events[0][0] <= now:
            t, _, vid = heapq.heappop(events)
            if vid not in self._braking:
                try:
                    pos = v.getLanePosition(vid)  # a vehicle still waiting to enter: -2^30
                except libsumo.TraCIException:  # it left the road (or was removed): no more events
                    continue
                if abs(pos - ego_front_m) <= hb.radius_m:
                    decel = self.rng.uniform(hb.decel_min_mps2, hb.decel_max_mps2)
                    duration = self.rng.uniform(hb.duration_min_s, hb.duration_max_s)
                    if lead_ok and vid == lid:
                        boost.event(decel)
                    self._brake(vid, decel, now + duration)
            elif lead_ok and vid == lid:  # it began braking in this step: the event's mark is never drawn
                boost.event(None)
            self._schedule(vid, t, self.rng)
        if boost is not None:
            rng = self._is_rng
            while self._hb_boost_next_s <= now:
                self._hb_boost_next_s += rng.exponential(1.0 / boost.boost)
                if not lead_ok:  # no leader that could brake: the boost does not act
                    continue
                if lid in self._braking:
                    boost.event(None)
                    continue
                decel = self._hb_boost_marks.sample(rng)
                duration = rng.uniform(hb.duration_min_s, hb.duration_max_s)
                boost.event(decel)
                self._brake(lid, decel, now + duration)

    def _brake(self, vid: str, decel: float, end_s: float) -> None:
        """Start a hard braking of ``vid`` at ``decel`` [m/s^2] until ``end_s`` [s] (or to rest)."""
        v = libsumo.vehicle
        self._braking[vid] = (decel, end_s)
        v.setSpeedMode(vid, SPEED_MODE_HARD_BRAKE)
        v.setSpeed(vid, max(v.getSpeed(vid) - decel * self.step_s, 0.0))
        self.hard_braking_events += 1

    def _leader_can_brake(self, lid: str, ego_front_m: float, now: float) -> bool:
        """Whether the boost acts in this step: the ego's leader is a traffic vehicle, not braking, within
        the hard-braking radius (the nominal's rule); the exposure of the step counts then."""
        ok = False
        if lid[:1] == "t" and lid not in self._braking:
            try:
                ok = abs(libsumo.vehicle.getLanePosition(lid) - ego_front_m) <= self.traffic.hard_braking.radius_m
            except libsumo.TraCIException:
                ok = False
        if ok:
            self._hb_is.observe(now - self._hb_checked_s)
        self._hb_checked_s = now
        return ok

    def _cut_ins(self, ego_front_m: float, ego_speed_mps: float) -> None:
        """End the holds that are over, and make the cut-ins whose distance the ego has reached
        (:class:`cosim.scenario.CutInSpec`). Event driven: the next cut-in's distance is drawn at the
        last one, so a step without one costs a comparison."""
        now = libsumo.simulation.getTime()
        v = libsumo.vehicle
        for vid, end in list(self._cutting.items()):
            if now >= end or vid not in v.getIDList():
                if vid in v.getIDList():
                    v.setSpeed(vid, -1)  # back to its car-following model and lane changes
                    v.setLaneChangeMode(vid, LANE_CHANGE_MODE_DEFAULT if self.traffic.lane_changes else 0)
                del self._cutting[vid]
        ci = self.traffic.cut_ins
        rng = self.rng
        while ego_front_m - self._ego_spec[1] >= self._ci_next_m:
            self._ci_next_m += rng.exponential(1.0 / self._ci_rate_per_m)
            while True:  # the gap: a lognormal truncated by rejection
                gap = float(ci.gap_median_m * math.exp(ci.gap_log_sd * rng.standard_normal()))
                if ci.gap_min_m <= gap <= ci.gap_max_m:
                    break
            speed = max(ego_speed_mps + rng.uniform(ci.rel_speed_min_mps, ci.rel_speed_max_mps), 0.0)
            if self._ci_is is not None:
                self._ci_is.event(gap)
            self._cut_in(ego_front_m, gap, speed, now)
        if self._ci_is is not None:
            rng = self._is_rng
            while ego_front_m - self._ego_spec[1] >= self._ci_boost_next_m:
                self._ci_boost_next_m += rng.exponential(1.0 / self._ci_is.boost)
                gap = self._ci_boost_marks.sample(rng)
                speed = max(ego_speed_mps + rng.uniform(ci.rel_speed_min_mps, ci.rel_speed_max_mps), 0.0)
                self._ci_is.event(gap)
                self._cut_in(ego_front_m, gap, speed, now)

    def _cut_in(self, ego_front_m: float, gap_m: float, speed_mps: float, now: float) -> None:
        """Move the adjacent lanes' traffic vehicle whose rear is nearest to ``gap_m`` ahead of the ego's
        front into the ego's lane there, at ``speed_mps``; skipped when none is within ``search_m`` or
        the ego's own leader is nearer than the cut-in's place."""
        ci = self.traffic.cut_ins
        v = libsumo.vehicle
        rear_target = ego_front_m + gap_m
        lead = v.getLeader(EGO_ID, gap_m + 50.0)
        best: tuple[float, str, float] | None = None
        for lane in (self.ego_lane - 1, self.ego_lane + 1):
            if not 0 <= lane < self.lanes:
                continue
            for vid in libsumo.lane.getLastStepVehicleIDs(f"road_{lane}"):
                if vid[:1] != "t" or vid in self._braking or vid in self._cutting:
                    continue
                length = v.getLength(vid)
                d = abs(v.getLanePosition(vid) - length - rear_target)
                if d <= ci.search_m and (best is None or d < best[0]):
                    best = (d, vid, length)
        if best is None or (lead and lead[0] and lead[1] + EGO_MIN_GAP_M < gap_m + best[2] + 2.5):
            self.cut_ins_skipped += 1
            return
        _, vid, length = best
        v.setLaneChangeMode(vid, 0)
        # placed so that SUMO's step, which moves it by its speed times the step (ballistic, the speed
        # held), ends with it at the gap ahead of the ego's mirrored front (where the ego is after the step)
        v.moveTo(vid, f"road_{self.ego_lane}", rear_target + length - speed_mps * self.step_s)
        v.setPreviousSpeed(vid, speed_mps)
        v.setSpeed(vid, speed_mps)
        self._cutting[vid] = now + ci.hold_s
        self.cut_ins += 1
        self.last_cut_in_s = now - getattr(self, "_t0", 0.0)

    def _stops(self, ego_front_m: float) -> None:
        """Let the stopped vehicles whose time is over drive on, and make the stops whose distance the
        ego has reached (:class:`cosim.scenario.StopSpec`); event driven like :meth:`_cut_ins`."""
        now = libsumo.simulation.getTime()
        v = libsumo.vehicle
        present = None
        for vid, phase in list(self._stopped.items()):
            present = present if present is not None else set(v.getIDList())
            hold_from, end, held = phase
            if vid not in present:
                del self._stopped[vid]
            elif now >= end:
                v.setSpeed(vid, -1)  # drives on by its car-following model
                v.setLaneChangeMode(vid, LANE_CHANGE_MODE_DEFAULT if self.traffic.lane_changes else 0)
                del self._stopped[vid]
            elif not held and now >= hold_from:
                v.setSpeed(vid, 0.0)  # at rest (slowDown's end): held there
                phase[2] = True
        st = self.traffic.stops
        rng = self.rng
        while ego_front_m - self._ego_spec[1] >= self._st_next_m:
            self._st_next_m += rng.exponential(1.0 / self._st_rate_per_m)
            ahead = rng.uniform(st.ahead_min_m, st.ahead_max_m)
            decel = rng.uniform(st.decel_min_mps2, st.decel_max_mps2)
            duration = rng.uniform(st.duration_min_s, st.duration_max_s)
            if self._st_is is not None:
                self._st_is.event(decel)
            self._stop_at(ego_front_m + ahead, decel, duration, now)
        if self._st_is is not None:
            rng = self._is_rng
            while ego_front_m - self._ego_spec[1] >= self._st_boost_next_m:
                self._st_boost_next_m += rng.exponential(1.0 / self._st_is.boost)
                ahead = rng.uniform(st.ahead_min_m, st.ahead_max_m)
                decel = self._st_boost_marks.sample(rng)
                duration = rng.uniform(st.duration_min_s, st.duration_max_s)
                self._st_is.event(decel)
                self._stop_at(ego_front_m + ahead, decel, duration, now)

    def _stop_at(self, place_m: float, decel: float, duration: float, now: float) -> None:
        """Stop the ego lane's traffic vehicle whose rear is nearest ``place_m`` (within ``search_m``) at
        ``decel`` [m/s^2], held ``duration`` [s]; skipped (counted) when there is none."""
        st = self.traffic.stops
        v = libsumo.vehicle
        best: tuple[float, str] | None = None
        for vid in libsumo.lane.getLastStepVehicleIDs(f"road_{self.ego_lane}"):
            if vid[:1] != "t" or vid in self._braking or vid in self._cutting or vid in self._stopped:
                continue
            d = abs(v.getLanePosition(vid) - v.getLength(vid) - place_m)
            if d <= st.search_m and (best is None or d < best[0]):
                best = (d, vid)
        if best is None:
            self.stops_skipped += 1
            return
        vid = best[1]
        speed = v.getSpeed(vid)
        v.setLaneChangeMode(vid, 0)
        v.slowDown(vid, 0.0, speed / decel)  # to a stop at decel, then held there (above)
        self._stopped[vid] = [now + speed / decel, now + speed / decel + duration, False]
        self.stops += 1

    # -- clean-up ----------------------------------------------------------------------
    def close(self) -> None:
        if self._open:
            self._open = False
            if self._forked:  # a forked copy: its SUMO goes with the process; the files are the original's
                return
            libsumo.close()
            self._tmp.cleanup()

    def forked_copy(self) -> None:
        """Say that this process is a forked copy of the one that opened the bridge
        (:func:`cosim.run.run_controllers`): closing it then leaves the temporary folder
        (SUMO's input files, which the original still cleans up) alone, here and at this
        copy's garbage collection."""
        self._forked = True
        finalizer = getattr(self._tmp, "_finalizer", None)
        if finalizer is not None:
            finalizer.detach()

    def __enter__(self) -> "EgoBridge":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
