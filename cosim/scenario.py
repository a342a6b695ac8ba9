"""Scenarios as data: a TOML file, or the same structure in Python, validated on entry.

A scenario names the road, the traffic, the lead's behaviour, the ego's initial state,
the road friction and the friction the controller assumes, the controller, the step
sizes, the duration and the seed. Every field is checked where it enters (loading a
file, ``--set key=value``, or constructing the dataclasses): a bad value raises
:class:`ScenarioError` naming the field, the value and what is allowed, and an
unknown key is an error, never silently ignored.

A file (all keys optional except ``name``; units in the key names)::

    name = "ccrs"
    road = "straight"
    controller = "smc"
    ego_speed_kmh = 50.0

    [ncap]
    family = "CCRs"

    [actuator]
    dead_time_s = 0.02

Every key, its unit, default, range and meaning: ``docs/scenario-reference.md``, generated from
the declarations (:mod:`cosim.scenario_reference`). The keys of the scenario itself are declared
here (:func:`num`, :func:`choice`, :func:`text`, :func:`boolean`); a key that sets a controller
parameter takes that parameter's declaration in :mod:`aeb.params` (:func:`sets`), so its bounds,
unit and meaning are written once, and :func:`aeb_values` hands the values to the ego
(:func:`cosim.run.ego_config`). Every speed must be within the road's speed limit
(:data:`SPEED_LIMIT_KMH`); an NCAP table is checked by building its :class:`cosim.ncap.NcapTest`,
and a lead CSV is read and checked when the scenario is built.

The dataclasses below are the file's tables; :func:`load_scenario` reads a file,
:func:`scenario_from_dict` a dict, :func:`apply_overrides` applies ``--set`` pairs.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from aeb.declared import declarations, defaults
from aeb.params import (
    CONTROLLERS,
    EGO_STEP_MAX_S,
    EGO_STEP_MIN_S,
    REALISTIC,
    ActuatorParams,
    DriverParams,
    SensorParams,
    SupervisorParams,
    TTCAEBParams,
    ttc_stages_error,
)
from cosim.network import NETWORKS

ROADS = tuple(NETWORKS)
LANES = {name: net[3] for name, net in NETWORKS.items()}
ROAD_LENGTH_M = {name: net[4] for name, net in NETWORKS.items()}
#: Each road's speed limit [m/s], as its committed network says (SUMO refuses faster vehicles).
SPEED_LIMIT_MPS = {name: net[5] for name, net in NETWORKS.items()}
#: The same in km/h, rounded down to 0.1 km/h for messages and the schema.
SPEED_LIMIT_KMH = {name: math.floor(v * 3.6 * 10 + 1e-9) / 10 for name, v in SPEED_LIMIT_MPS.items()}
FRICTION_NAMES = ("dry", "wet", "snow", "ice")
CAR_FOLLOWING = ("EIDM", "IDM", "Krauss")
NCAP_FAMILIES = ("CCRs", "CCRm", "CCRb")
TRACE_RESOLUTIONS = ("auto", "ego_step", "sumo_step")
#: ``trace_resolution = "auto"`` logs every ego step up to this much simulated time [s]
#: and one row per SUMO step beyond (an hour at 1 ms would be 3.6 million rows).
LONG_RUN_S = 120.0
#: A recorded lead trace may not accelerate or brake harder than this [m/s^2]
#: (the bound of a scripted segment's ``accel_mps2``; a car brakes at about 10).
MAX_TRACE_ACCEL_MPS2 = 15.0
#: What a scenario name may look like: it names the default output folder.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
KMH = 1.0 / 3.6


class ScenarioError(ValueError):
    """A scenario field is missing, unknown or out of range; the message names it."""


# -- field helpers ---------------------------------------------------------------------
def num(default, lo=None, hi=None, *, lo_open=False, hi_open=False, integer=False, optional=False, unit="", meaning=""):
    """A numeric field of the scenario itself with its allowed range (checked by :func:`_validate`)."""
    return field(
        default=default,
        metadata={
            "kind": "int" if integer else "float",
            "lo": lo,
            "hi": hi,
            "lo_open": lo_open,
            "hi_open": hi_open,
            "optional": optional,
            "unit": unit,
            "meaning": meaning,
        },
    )


def choice(default, options, *, allow_number=False, meaning=""):
    return field(
        default=default,
        metadata={"kind": "choice", "options": tuple(options), "allow_number": allow_number, "meaning": meaning},
    )


def text(default="", meaning=""):
    return field(default=default, metadata={"kind": "str", "meaning": meaning})


def boolean(default: bool, meaning=""):
    return field(default=default, metadata={"kind": "bool", "meaning": meaning})


def sets(record: type, name: str, *, to_si: float | None = None, unit: str | None = None):
    """A scenario key that sets the :mod:`aeb` parameter ``record.name``: its bounds, unit and
    meaning are that parameter's declaration (:mod:`aeb.declared`), its default the parameter's
    realistic value (:data:`aeb.params.REALISTIC`) where it has one, else its declared default.
    ``to_si``: a key in other units than the parameter's (km/h for m/s) is multiplied by this,
    and its bounds and default divided."""
    d = declarations(record)[name]
    default = REALISTIC.get(record, {}).get(name, defaults(record)[name])

    def scaled(v):
        return v if v is None or to_si is None else round(v / to_si, 9)

    meta = {
        "kind": d.kind,
        "lo": scaled(d.lo),
        "hi": scaled(d.hi),
        "lo_open": d.lo_open,
        "hi_open": d.hi_open,
        "optional": False,
        "unit": unit or d.unit,
        "meaning": d.meaning,
        "sets": (record, name, to_si),
    }
    return field(default=scaled(default), metadata=meta)


def aeb_values(section) -> dict[type, dict[str, Any]]:
    """{aeb record class: {parameter: value}} of the keys of ``section`` (a scenario or one of
    its sections) that set :mod:`aeb` parameters (:func:`sets`), in SI units."""
    out: dict[type, dict[str, Any]] = {}
    for f in fields(section):
        target = f.metadata.get("sets")
        if target is not None:
            record, name, to_si = target
            value = getattr(section, f.name)
            out.setdefault(record, {})[name] = value if to_si is None else value * to_si
    return out


def paper_values(section: type) -> dict[str, Any]:
    """The keys of a section class whose realistic default differs from the paper's, at the
    paper's value (the parameter's declared default): what the ``paper`` preset sets."""
    out = {}
    for f in fields(section):
        target = f.metadata.get("sets")
        if target is not None and target[1] in REALISTIC.get(target[0], {}):
            out[f.name] = defaults(target[0])[target[1]]
    return out


def _range_text(m) -> str:
    lo, hi = m["lo"], m["hi"]
    parts = []
    if lo is not None:
        parts.append(f"{'>' if m['lo_open'] else '>='} {lo}")
    if hi is not None:
        parts.append(f"{'<' if m['hi_open'] else '<='} {hi}")
    kind = "an integer" if m["kind"] == "int" else "a number"
    return f"{kind} {' and '.join(parts)}".strip()


def _check_value(path: str, value, m):
    kind = m["kind"]
    if kind in ("float", "int"):
        if value is None and m.get("optional"):
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{path} = {value!r}: expected {_range_text(m)}")
        if kind == "int" and not float(value).is_integer():
            raise ScenarioError(f"{path} = {value!r}: expected {_range_text(m)}")
        v = int(value) if kind == "int" else float(value)
        bad = not math.isfinite(float(v))
        lo, hi = m["lo"], m["hi"]
        if lo is not None:
            bad |= v <= lo if m["lo_open"] else v < lo
        if hi is not None:
            bad |= v >= hi if m["hi_open"] else v > hi
        if bad:
            raise ScenarioError(f"{path} = {value!r} is out of range: expected {_range_text(m)}")
        return v
    if kind == "choice":
        if m["allow_number"] and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not (0.0 < float(value) <= 1.5) or not math.isfinite(float(value)):
                raise ScenarioError(f"{path} = {value!r}: a peak friction must be in (0, 1.5]")
            return float(value)
        if value not in m["options"]:
            extra = " or a peak friction in (0, 1.5]" if m["allow_number"] else ""
            raise ScenarioError(f"{path} = {value!r}: allowed {', '.join(map(repr, m['options']))}{extra}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{path} = {value!r}: expected a string")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{path} = {value!r}: expected true or false")
        return value
    return value


def _validate(obj, prefix: str) -> None:
    for f in fields(obj):
        if "kind" in f.metadata:
            v = _check_value(f"{prefix}{f.name}", getattr(obj, f.name), f.metadata)
            object.__setattr__(obj, f.name, v)


# -- sections --------------------------------------------------------------------------
@dataclass(frozen=True)
class LeadSegment:
    """One piece of a scripted lead profile: hold a speed, or change speed at a rate."""

    hold_s: float | None = num(None, 0.0, 3600.0, optional=True, meaning="hold the current speed this long")
    change_to_kmh: float | None = num(None, 0.0, 250.0, optional=True, meaning="change speed to this (with accel_mps2)")
    accel_mps2: float | None = num(
        None, 0.0, 15.0, lo_open=True, optional=True, meaning="at this rate (braking or speeding up)"
    )
    ramp_s: float = num(0.0, 0.0, 10.0, meaning="the rate builds up linearly over this long (0: at once)")

    def __post_init__(self) -> None:
        _validate(self, "lead.segments[].")
        if (self.hold_s is None) == (self.change_to_kmh is None):
            raise ScenarioError("lead.segments[]: give either hold_s, or change_to_kmh with accel_mps2")
        if self.change_to_kmh is not None and self.accel_mps2 is None:
            raise ScenarioError("lead.segments[].accel_mps2 is required with change_to_kmh (a rate > 0 in m/s^2)")


@dataclass(frozen=True)
class LeadSpec:
    """A scripted lead vehicle in the ego's lane, ``gap_m`` ahead at t = 0."""

    gap_m: float = num(10.0, 0.0, 1000.0, lo_open=True, meaning="bumper-to-bumper gap to the ego at t = 0")
    speed_kmh: float | None = num(
        None, 0.0, 250.0, optional=True, meaning="initial speed (default 100 km/h; not with csv)"
    )
    start_delay_s: float | None = num(
        None, 0.0, 600.0, optional=True, meaning="the segments start after this (not with csv)"
    )
    segments: tuple[LeadSegment, ...] = ()
    csv: str = text("", meaning="a recorded speed trace (columns time_s, speed_mps), relative to the scenario file")
    length_m: float = num(4.5, 1.0, 20.0, meaning="the lead vehicle's length")

    #: Initial speed when ``speed_kmh`` is not given and there is no CSV trace [km/h].
    DEFAULT_SPEED_KMH = 100.0

    def __post_init__(self) -> None:
        _validate(self, "lead.")
        if self.csv and self.segments:
            raise ScenarioError("lead: give either segments or csv, not both")
        if self.csv:
            for key in ("speed_kmh", "start_delay_s"):
                if getattr(self, key) is not None:
                    raise ScenarioError(
                        f"lead.{key} = {getattr(self, key)!r} cannot be used with lead.csv: the trace "
                        "starts at t = 0 with its own first speed; remove one of them"
                    )
            self.recorded_trace()  # read and checked now: what loads must run

    @property
    def initial_speed_kmh(self) -> float:
        """The lead's speed at t = 0 [km/h]: the CSV trace's first sample, ``speed_kmh``, or 100."""
        if self.csv:
            return self.recorded_trace().speeds_mps[0] / KMH
        return self.DEFAULT_SPEED_KMH if self.speed_kmh is None else self.speed_kmh

    def max_speed_kmh(self) -> float:
        """The highest speed the lead's profile reaches [km/h] (for the road's speed limit)."""
        if self.csv:
            return max(self.recorded_trace().speeds_mps) / KMH
        return max([self.initial_speed_kmh] + [g.change_to_kmh for g in self.segments if g.change_to_kmh is not None])

    def recorded_trace(self):
        """The CSV speed trace as a :class:`cosim.manoeuvre.RecordedSpeedTrace`, checked.

        Raises :class:`ScenarioError` naming ``lead.csv`` for a missing or unreadable file,
        a file that is not UTF-8, a bad row (the trace's own checks: columns, numbers,
        NaN/inf, negative speed, times from 0 and strictly rising) and an acceleration
        beyond :data:`MAX_TRACE_ACCEL_MPS2` between two samples.
        """
        from cosim.manoeuvre import RecordedSpeedTrace

        where = f"lead.csv = {self.csv!r}"
        path = Path(self.csv)
        if not path.is_file():
            raise ScenarioError(f"{where}: no such file" + (" (it is a folder)" if path.is_dir() else ""))
        try:
            trace = RecordedSpeedTrace.from_csv(path)
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{where}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
        except OSError as exc:
            raise ScenarioError(f"{where}: cannot read it: {exc.strerror or exc}") from None
        except ValueError as exc:
            raise ScenarioError(f"{where}: {str(exc).removeprefix(f'{path}: ')}") from None
        t, v = trace.times_s, trace.speeds_mps
        for i in range(len(t) - 1):
            a = (v[i + 1] - v[i]) / (t[i + 1] - t[i])
            if abs(a) > MAX_TRACE_ACCEL_MPS2:
                raise ScenarioError(
                    f"{where}: rows {i + 1}-{i + 2} (t = {t[i]:g}-{t[i + 1]:g} s) imply an acceleration "
                    f"of {a:.4g} m/s^2; allowed |a| <= {MAX_TRACE_ACCEL_MPS2:g} m/s^2"
                )
        return trace


@dataclass(frozen=True)
class NcapSpec:
    """A Euro NCAP car-to-car rear test; the ego speed is the scenario's ego_speed_kmh."""

    family: str = choice("CCRs", NCAP_FAMILIES, meaning="the Euro NCAP car-to-car rear test")
    target_speed_kmh: float | None = num(
        None, 0.0, 250.0, optional=True, meaning="target speed (CCRs: 0; CCRm: default 20; CCRb: default 50)"
    )
    target_decel_mps2: float | None = num(
        None, 0.0, 10.0, lo_open=True, optional=True, meaning="CCRb only: the target's deceleration (default 6)"
    )
    headway_m: float | None = num(
        None, 1.0, 200.0, optional=True, meaning="CCRb only: the initial headway (default 12)"
    )

    #: Defaults per family when a field is not given (the protocol's values).
    DEFAULT_TARGET_SPEED_KMH = {"CCRs": 0.0, "CCRm": 20.0, "CCRb": 50.0}
    CCRB_DEFAULT_DECEL_MPS2 = 6.0
    CCRB_DEFAULT_HEADWAY_M = 12.0

    def __post_init__(self) -> None:
        _validate(self, "ncap.")
        if self.family != "CCRb":
            for key, why in (
                ("headway_m", "its gap follows from TTC = 4 s"),
                ("target_decel_mps2", "its target does not brake"),
            ):
                if getattr(self, key) is not None:
                    raise ScenarioError(
                        f"ncap.{key} = {getattr(self, key)!r} is only for CCRb; {self.family} does not use it ({why})"
                    )

    def test(self, ego_speed_kmh: float):
        """The :class:`cosim.ncap.NcapTest` this table describes at ``ego_speed_kmh``.

        Raises :class:`ScenarioError` for a combination the protocol does not define
        (an ego at rest, a moving CCRs target, a CCRm target not slower than the ego).
        """
        from cosim.ncap import NcapTest

        target = self.DEFAULT_TARGET_SPEED_KMH[self.family] if self.target_speed_kmh is None else self.target_speed_kmh
        try:
            if self.family == "CCRb":
                decel = self.CCRB_DEFAULT_DECEL_MPS2 if self.target_decel_mps2 is None else self.target_decel_mps2
                headway = self.CCRB_DEFAULT_HEADWAY_M if self.headway_m is None else self.headway_m
                return NcapTest("CCRb", ego_speed_kmh, target, decel, headway)
            return NcapTest(self.family, ego_speed_kmh, target)
        except ValueError as exc:
            msg = str(exc)
            msg = msg if msg.startswith("ego_speed_kmh") else "ncap." + msg
            raise ScenarioError(f"{self.family} test: {msg}") from None


@dataclass(frozen=True)
class HardBrakingSpec:
    """Random hard-braking events injected into SUMO vehicles (a Poisson process per vehicle).

    Each traffic vehicle brakes at the events of a Poisson process of rate
    ``rate_per_veh_h`` [1/h] that fall while it is on the road, within ``radius_m`` [m] of
    the ego's front and not already braking; an event brakes it at a deceleration drawn
    uniformly from [``decel_min_mps2``, ``decel_max_mps2``] for a duration drawn from
    [``duration_min_s``, ``duration_max_s``] (or to rest). No events during the warm-up.
    The bridge draws the event times per vehicle (:meth:`cosim.bridge.EgoBridge._hard_braking`).
    """

    rate_per_veh_h: float = num(
        0.0, 0.0, 3600.0, meaning="hard-braking events per vehicle and hour (a Poisson process)"
    )
    decel_min_mps2: float = num(
        4.0, 0.0, 12.0, lo_open=True, meaning="an event's deceleration is drawn uniformly from this ..."
    )
    decel_max_mps2: float = num(8.0, 0.0, 12.0, lo_open=True, meaning="... to this")
    duration_min_s: float = num(1.0, 0.0, 60.0, lo_open=True, meaning="an event lasts from this ...")
    duration_max_s: float = num(3.0, 0.0, 60.0, lo_open=True, meaning="... to this (or to rest)")
    radius_m: float = num(
        300.0, 0.0, 5000.0, lo_open=True, meaning="only vehicles within this distance of the ego's front brake"
    )

    def __post_init__(self) -> None:
        _validate(self, "traffic.hard_braking.")
        if self.decel_max_mps2 < self.decel_min_mps2:
            raise ScenarioError("traffic.hard_braking.decel_max_mps2 must be >= decel_min_mps2")
        if self.duration_max_s < self.duration_min_s:
            raise ScenarioError("traffic.hard_braking.duration_max_s must be >= duration_min_s")


@dataclass(frozen=True)
class CutInSpec:
    """Cut-ins: a traffic vehicle from an adjacent lane forced into the ego's lane just ahead of it.

    Events come at the points of a Poisson process in the distance the ego drives,
    ``rate_per_km`` per km (none during the warm-up). At an event the gap (the cutter's rear to
    the ego's front) is drawn from a lognormal of median ``gap_median_m`` and log standard
    deviation ``gap_log_sd``, truncated to [``gap_min_m``, ``gap_max_m``] by rejection (the field
    notes: cut-ins ahead of human drivers accept a median gap of 9.6 m, 52 % below 10 m), and the
    cutter's speed relative to the ego's from [``rel_speed_min_mps``, ``rel_speed_max_mps``]. The
    traffic vehicle on an adjacent lane whose rear is nearest to the cut-in place, within
    ``search_m``, is moved there through TraCI (where SUMO's lane changer would not go), at that
    speed, which it then holds for ``hold_s`` (as far as its own leader lets it) before it drives
    on by its car-following model. No such vehicle, or the ego's leader nearer than the cut-in
    place: the event is skipped (counted). The bridge draws every number from the run's
    generator (:meth:`cosim.bridge.EgoBridge._cut_in`).
    """

    rate_per_km: float = num(0.0, 0.0, 100.0, meaning="cut-ins per km the ego drives (a Poisson process)")
    gap_median_m: float = num(9.6, 0.5, 100.0, meaning="median gap of a cut-in, its rear to the ego's front [m]")
    gap_log_sd: float = num(0.6, 0.0, 3.0, meaning="log standard deviation of the gap (lognormal)")
    gap_min_m: float = num(2.0, 0.0, 100.0, meaning="the gap is truncated to at least this ...")
    gap_max_m: float = num(40.0, 0.0, 200.0, lo_open=True, meaning="... and at most this [m]")
    rel_speed_min_mps: float = num(
        -5.0, -30.0, 30.0, meaning="the cutter's speed minus the ego's is drawn uniformly from this ..."
    )
    rel_speed_max_mps: float = num(0.0, -30.0, 30.0, meaning="... to this [m/s]")
    hold_s: float = num(2.0, 0.0, 30.0, meaning="the cutter holds its speed this long, then drives on")
    search_m: float = num(
        30.0,
        0.0,
        500.0,
        lo_open=True,
        meaning="the cutter is the adjacent lane's vehicle nearest the place, within this",
    )

    def __post_init__(self) -> None:
        _validate(self, "traffic.cut_ins.")
        if self.gap_max_m < self.gap_min_m:
            raise ScenarioError("traffic.cut_ins.gap_max_m must be >= gap_min_m")
        if self.rel_speed_max_mps < self.rel_speed_min_mps:
            raise ScenarioError("traffic.cut_ins.rel_speed_max_mps must be >= rel_speed_min_mps")


@dataclass(frozen=True)
class StopSpec:
    """Stopped vehicles ahead (a breakdown, or a queue's tail): a traffic vehicle in the ego's lane
    slows to a stop and stays there, so that the ego meets the stopped queue behind it at speed.

    Events come at the points of a Poisson process in the distance the ego drives,
    ``rate_per_km`` per km (none during the warm-up). At an event a place is drawn uniformly
    [``ahead_min_m``, ``ahead_max_m``] ahead of the ego's front, and the traffic vehicle in the
    ego's lane whose rear is nearest to it (within ``search_m``) slows to a stop at a deceleration
    drawn from [``decel_min_mps2``, ``decel_max_mps2``] (SUMO's ``slowDown``), stays stopped, without
    lane changes, for a time drawn from [``duration_min_s``, ``duration_max_s``], then drives on.
    The vehicles behind it queue by their car-following model. No such vehicle: the event is
    skipped (counted). The bridge draws every number from the run's generator
    (:meth:`cosim.bridge.EgoBridge._stops`).
    """

    rate_per_km: float = num(0.0, 0.0, 100.0, meaning="stops per km the ego drives (a Poisson process)")
    ahead_min_m: float = num(150.0, 0.0, 2000.0, meaning="the stop's place is drawn from this far ahead of the ego ...")
    ahead_max_m: float = num(400.0, 0.0, 2000.0, lo_open=True, meaning="... to this far [m]")
    decel_min_mps2: float = num(
        1.0, 0.0, 10.0, lo_open=True, meaning="the stopping vehicle's deceleration, from this ..."
    )
    decel_max_mps2: float = num(4.0, 0.0, 10.0, lo_open=True, meaning="... to this [m/s^2]")
    duration_min_s: float = num(10.0, 0.0, 3600.0, meaning="it stays stopped from this ...")
    duration_max_s: float = num(60.0, 0.0, 3600.0, meaning="... to this long [s]")
    search_m: float = num(
        100.0,
        0.0,
        2000.0,
        lo_open=True,
        meaning="the stopping vehicle is the lane's vehicle nearest the place, within this",
    )

    def __post_init__(self) -> None:
        _validate(self, "traffic.stops.")
        for lo, hi in (
            ("ahead_min_m", "ahead_max_m"),
            ("decel_min_mps2", "decel_max_mps2"),
            ("duration_min_s", "duration_max_s"),
        ):
            if getattr(self, hi) < getattr(self, lo):
                raise ScenarioError(f"traffic.stops.{hi} must be >= {lo}")


@dataclass(frozen=True)
class TrafficSpec:
    """Stochastic traffic on the multi-lane road: random arrivals, a vehicle-type mix with
    a spread of desired speeds, a car-following model, lane changes, hard braking.

    ``speed_factor_mean`` / ``speed_factor_std``: each car's speed factor (desired speed
    over the lane's limit) is a normal draw truncated to [0.2, 2.0] by rejection, SUMO's
    ``normc(mean, std, 0.2, 2.0)``; trucks: normc(1, 0.05, 0.5, 1.2). The bridge draws
    them from the run's numpy Generator, not SUMO's vType RNG.

    ``warmup_pool``: 0 (default) every run makes its own warm-up of ``warmup_s``, seeded
    by the scenario seed (a stream of its own, not the sample's). P >= 1: runs start from
    one of P warm states of this traffic configuration, number j = hash(seed) mod P, each
    made once per process by a warm-up seeded by (configuration, j) only; the traffic
    after the warm-up (arrivals, hard braking, sensor) comes from the sample's seed. See
    :func:`cosim.bridge.warm_state`.
    """

    flow_veh_per_h_per_lane: float = num(1200.0, 0.0, 3000.0, meaning="arrivals per lane (Poisson)")
    car_following: str = choice("EIDM", CAR_FOLLOWING, meaning="SUMO's car-following model of the traffic")
    sigma_step_s: float | None = num(
        None,
        0.0,
        60.0,
        lo_open=True,
        optional=True,
        meaning="Krauss only: how often its driver imperfection is drawn (default 1 s)",
    )  # Krauss only (default 1 s)
    speed_factor_mean: float = num(
        1.0, 0.2, 2.0, meaning="mean of the cars' desired speed over the limit (normal, truncated to [0.2, 2])"
    )
    speed_factor_std: float = num(0.1, 0.0, 0.5, meaning="its standard deviation")
    truck_share: float = num(0.1, 0.0, 1.0, meaning="share of trucks among the arrivals")
    warmup_s: float = num(60.0, 0.0, 600.0, meaning="simulated time before the measured run (no hard braking)")
    lane_changes: bool = boolean(
        True, meaning="false: the traffic keeps its lanes (no strategic, speed-gain, keep-right or cooperative changes)"
    )
    warmup_pool: int = num(
        0,
        0,
        100000,
        integer=True,
        meaning="P >= 1: start from one of P shared warm states (0: each run warms up itself)",
    )
    reaction_time_s: float | None = num(
        None,
        0.0,
        3.0,
        lo_open=True,
        optional=True,
        meaning="the traffic's reaction time, SUMO's actionStepLength, a whole multiple of sumo_step_s (default: every step)",
    )
    tau_s: float | None = num(
        None,
        0.1,
        5.0,
        optional=True,
        meaning="the traffic's desired time headway, SUMO's tau (default: cars 1.0 s, trucks 1.2 s)",
    )
    emergency_decel_mps2: float | None = num(
        None,
        1.0,
        12.0,
        optional=True,
        meaning="the traffic's hardest braking, SUMO's emergencyDecel (default: cars 9, trucks 7 m/s^2)",
    )
    hard_braking: HardBrakingSpec = field(default_factory=HardBrakingSpec)
    cut_ins: CutInSpec = field(default_factory=CutInSpec)
    stops: StopSpec = field(default_factory=StopSpec)

    #: Krauss's sigmaStep when ``sigma_step_s`` is not given [s].
    DEFAULT_SIGMA_STEP_S = 1.0

    def __post_init__(self) -> None:
        _validate(self, "traffic.")
        if self.sigma_step_s is not None and self.car_following != "Krauss":
            raise ScenarioError(
                f'traffic.sigma_step_s = {self.sigma_step_s!r} is only for car_following = "Krauss" '
                f"(its driver imperfection); {self.car_following} does not use it"
            )


@dataclass(frozen=True)
class SensorSpec:
    """Gap and lead-speed sensor: range, noise, latency, dropouts (off by default).

    ``target_rule`` says which leader is an AEB target (Algorithm 1's "a braking/slow
    moving leading vehicle is detected"): "threat" (default) a leader slower than the
    ego or braking harder than 2 m/s^2; "any" every leader in range, as in the paper's
    section 3, where the lead is tracked from the start.
    """

    range_m: float = num(200.0, 1.0, 1000.0, meaning="the sensor sees a leader up to this far")
    target_rule: str = choice(
        "threat", ("threat", "any"), meaning='which leader is an AEB target: "threat" (slower or braking hard) or "any"'
    )
    gap_noise_std_m: float = sets(SensorParams, "gap_noise_std_m")
    speed_noise_std_mps: float = sets(SensorParams, "speed_noise_std_mps")
    latency_s: float = sets(SensorParams, "latency_s")
    dropout_probability: float = sets(SensorParams, "dropout_probability")

    def __post_init__(self) -> None:
        _validate(self, "sensor.")


@dataclass(frozen=True)
class ActuatorSpec:
    """The brake chain and its compensation.

    See :class:`aeb.params.ActuatorParams` (dead time, rate limit, first-order lag,
    actuator-state feedback) and :class:`aeb.params.SupervisorParams` (``reaction_time_s``:
    the threshold of eq. (2.2.1.1.2) adds V * reaction_time_s).

    The defaults are a real hydraulic brake (:data:`aeb.actuator.HYDRAULIC_BRAKE`: 20 ms
    dead time, 30 kN m/s rate limit, 70 ms lag, 75 % of full braking after 117 ms; EEC
    71/320 allows 0.36 s) with the controllers' actuator-state feedback (2 ms) and the
    brake's equivalent delay as reaction time (0.02 + 0.07 + 3000 / (2 * 3e4) = 0.14 s,
    :func:`aeb.actuator.equivalent_delay_s`). The ``paper`` preset sets all five to 0:
    the paper's instantaneous brake (its assumption g).
    """

    brake_lag_s: float = sets(ActuatorParams, "brake_lag_s")
    dead_time_s: float = sets(ActuatorParams, "dead_time_s")
    torque_rate_limit_Nmps: float = sets(ActuatorParams, "torque_rate_limit_Nmps")
    feedback_time_s: float = sets(ActuatorParams, "feedback_time_s")
    reaction_time_s: float = sets(SupervisorParams, "reaction_time_s")
    slip_prediction: bool = sets(ActuatorParams, "slip_prediction")

    #: The paper's brake: instantaneous, no compensation (set below, from the declarations).
    PAPER: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        _validate(self, "actuator.")


@dataclass(frozen=True)
class SupervisorSpec:
    """When and how the AEB supervisor decides (:class:`aeb.params.SupervisorParams`).

    The defaults are a realistic AEB: it decides at a 10 ms sensor cycle, releases only
    0.5 m beyond the threshold, holds a braking decision at least 0.1 s, and an
    intervention (no drive torque) lasts until the supervisor has let go for 1 s with no
    AEB target in sight (a leader slower than the ego is still one). The ``paper`` preset sets all four to 0: the rule at
    every ego step, as in the paper (see ``benchmarks/chatter.py`` for what each costs).
    ``sample_time_s`` must be 0 or a whole multiple of ``ego_step_s``.
    """

    sample_time_s: float = sets(SupervisorParams, "sample_time_s")
    release_hysteresis_m: float = sets(SupervisorParams, "release_hysteresis_m")
    min_dwell_s: float = sets(SupervisorParams, "min_dwell_s")
    intervention_end_s: float = sets(SupervisorParams, "intervention_end_s")
    #: the stopping brake's slip limit (below 4 m/s); it never engages when the friction is known
    stop_slip_limit_ratio: float = sets(SupervisorParams, "stop_slip_limit_ratio")
    #: the road-friction estimate's trigger in EMERGENCY; it never engages when the friction is known
    emergency_slip_limit: float = sets(SupervisorParams, "emergency_slip_limit")

    #: The paper's timing: the rule evaluated at every ego step, nothing held (set below).
    PAPER: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        _validate(self, "supervisor.")


@dataclass(frozen=True)
class TTCAEBSpec:
    """The common TTC-staged AEB of controller "ttc" (:class:`aeb.params.TTCAEBParams`, :mod:`aeb.ttc_aeb`).

    headway = measured gap - ``headway_offset_m``, TTC = headway / closing speed; FCW (a warning,
    no braking) while TTC < ``fcw_time_s`` + v / ``fcw_decel_mps2``, PB1, PB2, FB (braking at
    their deceleration) while TTC < v / decel + ``brake_lag_s``; the stages latch and reset at
    an ego speed <= ``reset_speed_kmh``. Defaults: the widely used vendor example.
    """

    headway_offset_m: float = sets(TTCAEBParams, "headway_offset_m")
    fcw_time_s: float = sets(TTCAEBParams, "fcw_time_s")
    fcw_decel_mps2: float = sets(TTCAEBParams, "fcw_decel_mps2")
    pb1_decel_mps2: float = sets(TTCAEBParams, "pb1_decel_mps2")
    pb2_decel_mps2: float = sets(TTCAEBParams, "pb2_decel_mps2")
    fb_decel_mps2: float = sets(TTCAEBParams, "fb_decel_mps2")
    brake_lag_s: float = sets(TTCAEBParams, "brake_lag_s")
    reset_speed_kmh: float = sets(TTCAEBParams, "reset_speed_mps", to_si=KMH, unit="km/h")

    def __post_init__(self) -> None:
        _validate(self, "ttc_aeb.")
        weaker = ttc_stages_error(self.pb1_decel_mps2, self.pb2_decel_mps2, self.fb_decel_mps2)
        if weaker:
            raise ScenarioError(f"ttc_aeb: {weaker}")


@dataclass(frozen=True)
class DriverSpec:
    """The driver of controller "none" (no AEB; :class:`aeb.params.DriverParams`, :mod:`aeb.driver`).

    The driver notices a target braking harder than ``notice_decel_mps2`` or a bumper-to-bumper
    TTC below ``notice_ttc_s``, brakes ``reaction_time_s`` later at ``decel_mps2`` (capped by the
    believed friction) and holds the brake to standstill; ``brakes = false``: never brakes.
    """

    notice_decel_mps2: float = sets(DriverParams, "notice_decel_mps2")
    notice_ttc_s: float = sets(DriverParams, "notice_ttc_s")
    reaction_time_s: float = sets(DriverParams, "reaction_time_s")
    decel_mps2: float = sets(DriverParams, "decel_mps2")
    brakes: bool = sets(DriverParams, "brakes")
    distraction_rate_per_h: float = sets(DriverParams, "distraction_rate_per_h")
    distraction_min_s: float = sets(DriverParams, "distraction_min_s")
    distraction_max_s: float = sets(DriverParams, "distraction_max_s")

    def __post_init__(self) -> None:
        _validate(self, "driver.")
        if self.distraction_max_s < self.distraction_min_s:
            raise ScenarioError("driver.distraction_max_s must be >= distraction_min_s")


@dataclass(frozen=True)
class ImportanceSpec:
    """A proposal over the traffic's own events, for importance sampling (:mod:`cosim.event_proposal`).

    Each ``*_boost_*`` key adds a boost process of that rate to a nominal one, near the ego: extra
    hard brakings of the ego's current leader (per hour it is the leader within the hard-braking
    radius), extra cut-ins and stops (per km the ego drives), extra distraction episodes of the
    ``none`` driver (per hour). The ``*_tilt`` keys lean the boost's marks towards the severe end
    (harder braking, longer distraction: an exponential tilt of the nominal uniform, in 1 / the
    mark's unit), ``cut_in_gap_median_m`` gives the boost's cut-ins a shorter median gap. Every row
    then carries ``event_log_weight``, the log of the exact likelihood ratio of the events that
    happened and of those that did not, and its ``weight`` includes it. All boosts 0: plain Monte
    Carlo. The accelerated batch (``[accelerate]`` of a batch file) sets this section itself.
    """

    hard_braking_boost_per_h: float = num(
        0.0, 0.0, 36000.0, meaning="extra hard brakings of the ego's leader per hour (a Poisson process)"
    )
    hard_braking_decel_tilt: float = num(
        0.0, -20.0, 20.0, meaning="their deceleration's density leans by exp(tilt * decel) [s^2/m]"
    )
    cut_in_boost_per_km: float = num(0.0, 0.0, 100.0, meaning="extra cut-ins per km the ego drives")
    cut_in_gap_median_m: float | None = num(
        None, 0.5, 100.0, optional=True, meaning="their gap's median (default: the nominal's) [m]"
    )
    stop_boost_per_km: float = num(0.0, 0.0, 100.0, meaning="extra stopped vehicles per km the ego drives")
    stop_decel_tilt: float = num(0.0, -20.0, 20.0, meaning="their deceleration's density leans by exp(tilt * decel)")
    distraction_boost_per_h: float = num(
        0.0, 0.0, 36000.0, meaning="extra distraction episodes of the none driver per hour"
    )
    distraction_duration_tilt: float = num(
        0.0, -20.0, 20.0, meaning="their duration's density leans by exp(tilt * duration) [1/s]"
    )

    def __post_init__(self) -> None:
        _validate(self, "importance.")

    @property
    def active(self) -> bool:
        """Whether any boost is on (else the section changes nothing)."""
        return (
            self.hard_braking_boost_per_h > 0
            or self.cut_in_boost_per_km > 0
            or self.stop_boost_per_km > 0
            or self.distraction_boost_per_h > 0
        )


@dataclass(frozen=True)
class Scenario:
    """One co-simulation scenario (see the module docstring for the file layout)."""

    name: str = text("scenario", meaning='letters, digits, ".", "_", "-": it names the output folder')
    description: str = text("", meaning="free text")
    road: str = choice(
        "straight", ROADS, meaning='"straight" (1 lane, 3 km, 250 km/h) or "multilane" (3 lanes, 5 km, 130 km/h)'
    )
    duration_s: float = num(10.0, 0.0, 3600.0, lo_open=True, meaning="simulated time of the run")
    seed: int = num(0, 0, 2**31 - 1, integer=True, meaning="the run's random streams (traffic, sensor)")
    controller: str = choice(
        "smc",
        CONTROLLERS,
        meaning="the paper's AEB with SMC or LQR slip control, or a baseline: TTC-staged AEB, no AEB",
    )
    ego_speed_kmh: float = num(100.0, 0.0, 250.0, meaning="the ego's initial speed")
    ego_lane: int = num(0, 0, 2, integer=True, meaning="the ego's lane (0: the rightmost)")
    ego_start_m: float = num(100.0, 0.0, 4000.0, meaning="the ego's initial position along the road")
    ego_set_speed_kmh: float | None = num(
        None,
        0.0,
        250.0,
        optional=True,
        meaning="a driver holds this speed (traffic); absent: the paper's speed regulator",
    )
    road_friction: str | float = choice(
        "dry", FRICTION_NAMES, allow_number=True, meaning="the road: a preset or a peak friction D"
    )
    assumed_friction: str | float = choice(
        "same",
        ("same",) + FRICTION_NAMES,
        allow_number=True,
        meaning='what the controller believes: "same", a preset or a peak friction',
    )
    margin_m: float = sets(SupervisorParams, "margin_m")
    ego_step_s: float = num(
        1e-3, EGO_STEP_MIN_S, EGO_STEP_MAX_S, meaning="the ego model's step (the validated range of the integrator)"
    )
    sumo_step_s: float = num(0.01, 0.001, 1.0, meaning="SUMO's step, a whole multiple of ego_step_s")
    trace_resolution: str = choice(
        "auto", TRACE_RESOLUTIONS, meaning='the per-step log: every ego step, every SUMO step, or "auto" (by duration)'
    )
    lead: LeadSpec | None = None
    ncap: NcapSpec | None = None
    traffic: TrafficSpec | None = None
    sensor: SensorSpec = field(default_factory=SensorSpec)
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)
    supervisor: SupervisorSpec = field(default_factory=SupervisorSpec)
    ttc_aeb: TTCAEBSpec = field(default_factory=TTCAEBSpec)
    driver: DriverSpec = field(default_factory=DriverSpec)
    importance: ImportanceSpec | None = None

    def __post_init__(self) -> None:
        _validate(self, "")
        if not NAME_PATTERN.fullmatch(self.name):
            raise ScenarioError(
                f"name = {self.name!r}: expected 1-100 letters, digits, '.', '_' or '-', starting "
                "with a letter or digit (it names the output folder)"
            )
        if self.lead is not None and self.ncap is not None:
            raise ScenarioError("give either [lead] or [ncap], not both")
        for key, section in (
            ("lead", LeadSpec),
            ("ncap", NcapSpec),
            ("traffic", TrafficSpec),
            ("sensor", SensorSpec),
            ("actuator", ActuatorSpec),
            ("supervisor", SupervisorSpec),
            ("ttc_aeb", TTCAEBSpec),
            ("driver", DriverSpec),
            ("importance", ImportanceSpec),
        ):
            value = getattr(self, key)
            if value is not None and not isinstance(value, section):
                raise ScenarioError(f"{key}: expected a {section.__name__}, got {type(value).__name__}")
        self._check_speed_limits()
        self._check_importance()
        if self.ncap is not None:
            test = self.ncap.test(self.ego_speed_kmh)
            if self.ego_start_m + test.initial_gap_m + 4.5 > ROAD_LENGTH_M[self.road]:
                raise ScenarioError(
                    f"ego_start_m = {self.ego_start_m}: the {test.test_id} target starts "
                    f"{test.initial_gap_m:.1f} m ahead, beyond the end of road {self.road!r}"
                )
        if self.ego_lane >= LANES[self.road]:
            raise ScenarioError(f"ego_lane = {self.ego_lane}: road {self.road!r} has lanes 0..{LANES[self.road] - 1}")
        room = ROAD_LENGTH_M[self.road] - 50.0
        if self.ego_start_m > room:
            raise ScenarioError(
                f"ego_start_m = {self.ego_start_m}: road {self.road!r} is {ROAD_LENGTH_M[self.road]:.0f} m "
                f"long; allowed 0 <= ego_start_m <= {room:.0f}"
            )
        if self.lead is not None and self.ego_start_m + self.lead.gap_m + self.lead.length_m > ROAD_LENGTH_M[self.road]:
            raise ScenarioError(
                f"lead.gap_m = {self.lead.gap_m}: the lead would start beyond the end of road {self.road!r}"
            )
        if self.traffic is not None and self.road != "multilane":
            raise ScenarioError('[traffic] needs road = "multilane"')
        rt = self.traffic.reaction_time_s if self.traffic is not None else None
        if rt is not None and abs(rt / self.sumo_step_s - round(rt / self.sumo_step_s)) > 1e-6:
            raise ScenarioError(
                f"traffic.reaction_time_s = {rt} must be a whole multiple of sumo_step_s = {self.sumo_step_s} "
                "(SUMO's action steps are whole steps)"
            )
        ratio = self.sumo_step_s / self.ego_step_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ScenarioError(
                f"sumo_step_s = {self.sumo_step_s} must be a whole multiple of ego_step_s = {self.ego_step_s}"
            )
        if abs(self.sumo_step_s * 1000 - round(self.sumo_step_s * 1000)) > 1e-9:
            raise ScenarioError(f"sumo_step_s = {self.sumo_step_s}: SUMO counts time in whole milliseconds")
        ts = self.supervisor.sample_time_s
        if ts > 0.0 and (
            round(ts / self.ego_step_s) < 1 or abs(ts / self.ego_step_s - round(ts / self.ego_step_s)) > 1e-6
        ):
            raise ScenarioError(
                f"supervisor.sample_time_s = {ts} must be 0 or a whole multiple of ego_step_s = {self.ego_step_s}"
            )

    def _check_importance(self) -> None:
        """A boost needs the nominal process it boosts: the proposal can only make events more
        frequent where the nominal has them (else every boosted event would weigh 0)."""
        imp = self.importance
        if imp is None or not imp.active:
            return
        tr = self.traffic
        needs = (
            (
                "hard_braking_boost_per_h",
                tr.hard_braking.rate_per_veh_h if tr else 0.0,
                "traffic.hard_braking.rate_per_veh_h",
            ),
            ("cut_in_boost_per_km", tr.cut_ins.rate_per_km if tr else 0.0, "traffic.cut_ins.rate_per_km"),
            ("stop_boost_per_km", tr.stops.rate_per_km if tr else 0.0, "traffic.stops.rate_per_km"),
            ("distraction_boost_per_h", self.driver.distraction_rate_per_h, "driver.distraction_rate_per_h"),
        )
        for key, nominal, where in needs:
            if getattr(imp, key) > 0 and not nominal > 0:
                raise ScenarioError(
                    f"importance.{key} = {getattr(imp, key)!r} needs {where} > 0: a proposal boosts a "
                    "nominal process, it cannot make one of events that never happen"
                )
        if imp.cut_in_gap_median_m is not None and tr is not None and tr.cut_ins.gap_log_sd == 0.0:
            raise ScenarioError(
                "importance.cut_in_gap_median_m needs traffic.cut_ins.gap_log_sd > 0 (with 0 every gap is the median)"
            )

    def _check_speed_limits(self) -> None:
        """Every speed the scenario asks of a vehicle is within the road's speed limit."""
        limit_mps, limit_kmh = SPEED_LIMIT_MPS[self.road], SPEED_LIMIT_KMH[self.road]
        speeds = [("ego_speed_kmh", self.ego_speed_kmh), ("ego_set_speed_kmh", self.ego_set_speed_kmh)]
        if self.lead is not None:
            if self.lead.csv:
                speeds.append(("lead.csv (highest speed of the trace)", self.lead.max_speed_kmh()))
            else:
                speeds.append(("lead.speed_kmh", self.lead.initial_speed_kmh))
                speeds += [
                    (f"lead.segments[{i}].change_to_kmh", g.change_to_kmh) for i, g in enumerate(self.lead.segments)
                ]
        if self.ncap is not None and self.ncap.target_speed_kmh is not None:
            speeds.append(("ncap.target_speed_kmh", self.ncap.target_speed_kmh))
        for key, kmh in speeds:
            if kmh is not None and kmh * KMH > limit_mps + 1e-9:
                other = [r for r in ROADS if SPEED_LIMIT_MPS[r] >= kmh * KMH]
                hint = f"; road {other[0]!r} allows {SPEED_LIMIT_KMH[other[0]]:g} km/h" if other else ""
                raise ScenarioError(
                    f"{key} = {kmh:g} km/h is above the speed limit of road {self.road!r}: "
                    f"allowed <= {limit_kmh:g} km/h{hint}"
                )

    def effective_trace_resolution(self) -> str:
        """ "ego_step" or "sumo_step": what ``trace_resolution`` means for this run."""
        if self.trace_resolution != "auto":
            return self.trace_resolution
        return "ego_step" if self.duration_s <= LONG_RUN_S else "sumo_step"

    def ncap_test(self):
        """The :class:`cosim.ncap.NcapTest` of the ``[ncap]`` table (None without one)."""
        return None if self.ncap is None else self.ncap.test(self.ego_speed_kmh)


ActuatorSpec.PAPER = paper_values(ActuatorSpec)
SupervisorSpec.PAPER = paper_values(SupervisorSpec)

SECTIONS: dict[str, type] = {
    "lead": LeadSpec,
    "ncap": NcapSpec,
    "traffic": TrafficSpec,
    "sensor": SensorSpec,
    "actuator": ActuatorSpec,
    "supervisor": SupervisorSpec,
    "ttc_aeb": TTCAEBSpec,
    "driver": DriverSpec,
    "importance": ImportanceSpec,
}


def _build(cls, data: Any, path: str):
    """Construct dataclass ``cls`` from a dict, rejecting unknown keys."""
    where = path.rstrip(".") or "scenario"
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {data!r}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
    kwargs = {}
    for key, value in data.items():
        if cls is TrafficSpec and key == "hard_braking":
            value = _build(HardBrakingSpec, value, f"{path}{key}.")
        elif cls is TrafficSpec and key == "cut_ins":
            value = _build(CutInSpec, value, f"{path}{key}.")
        elif cls is TrafficSpec and key == "stops":
            value = _build(StopSpec, value, f"{path}{key}.")
        elif cls is Scenario and key in SECTIONS:
            value = _build(SECTIONS[key], value, f"{key}.")
        elif cls is LeadSpec and key == "segments":
            if not isinstance(value, list):
                raise ScenarioError(f"lead.segments: expected a list of tables, got {value!r}")
            value = tuple(_build(LeadSegment, seg, f"lead.segments[{i}].") for i, seg in enumerate(value))
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except ScenarioError:
        raise
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def scenario_from_dict(data: dict) -> Scenario:
    """Build and validate a :class:`Scenario` from the structure of a TOML file."""
    return _build(Scenario, data, "")


def scenario_to_dict(sc: Scenario) -> dict:
    """The scenario as plain data (the inverse of :func:`scenario_from_dict`, None left out)."""

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None and x != ()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if dataclasses.is_dataclass(v):
            return clean(dataclasses.asdict(v))
        return v

    out = {}
    for f in fields(sc):
        v = getattr(sc, f.name)
        if v is None:
            continue
        out[f.name] = clean(v) if dataclasses.is_dataclass(v) else v
    return out


def _resolve(name_or_path: str | Path) -> Path:
    """A scenario file: the path if it exists, else a preset of that name (``ccrs`` or ``ccrs.toml``)."""
    from cosim.presets import preset_names, preset_path

    p = Path(name_or_path)
    if p.exists():
        return p
    preset = preset_path(p.stem if p.suffix == ".toml" and p.parent == Path(".") else str(name_or_path))
    if preset is not None:
        return preset
    what = "no scenario file" if p.suffix == ".toml" or len(p.parts) > 1 else "no scenario file and no preset"
    raise ScenarioError(f"{what} {str(name_or_path)!r}; presets: {', '.join(preset_names())}")


def load_scenario(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read a scenario TOML file (or a preset name, see :mod:`cosim.presets`) and apply overrides.

    A lead CSV named in the file is found relative to the file; one given by an override
    (``--set lead.csv=...``) relative to the working folder. Every error is a
    :class:`ScenarioError` whose message starts with the file's name.
    """
    path = _resolve(name_or_path)
    try:
        if path.is_dir():
            raise ScenarioError(f"scenario {str(path)!r} is a folder, not a TOML file")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
        except OSError as exc:
            raise ScenarioError(f"cannot read the scenario file: {exc.strerror or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"not valid TOML: {exc}") from None
        if "name" not in data:
            raise ScenarioError('name is required (e.g. name = "my-test"; it names the output folder)')
        lead = data.get("lead")
        if isinstance(lead, dict) and isinstance(lead.get("csv"), str) and lead["csv"]:
            csv = Path(lead["csv"])
            lead["csv"] = str((csv if csv.is_absolute() else path.parent / csv).resolve())
        sc = scenario_from_dict(data)
        return apply_overrides(sc, overrides) if overrides else sc
    except ScenarioError as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None


def parse_set_value(text_value: str):
    try:
        return tomllib.loads(f"v = {text_value}")["v"]
    except tomllib.TOMLDecodeError:
        return text_value  # a bare word: a string


def set_dotted(data: dict, key: str, value, where: str | None = None) -> None:
    """Set ``value`` at the dotted ``key`` of a scenario dict (as :func:`scenario_to_dict` gives).

    A part names a key of a table (a missing section is created, as ``--set`` does), or,
    where the node is a list, is a non-negative integer indexing it:
    ``lead.segments.0.accel_mps2`` is the first segment's rate. ``where`` starts the
    messages (default ``--set KEY``). Raises :class:`ScenarioError` for a part that is no
    table, a list index that is not a number or out of range; an unknown key is left to
    :func:`scenario_from_dict` (which names it).
    """
    where = where or f"--set {key}"
    parts = key.strip().split(".")
    node: Any = data
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            name = ".".join(parts[:i])
            if not p.isdigit():
                raise ScenarioError(
                    f"{where}: {name} is a list; index it with a number 0..{len(node) - 1}, not {p!r}"
                    if node
                    else f"{where}: {name} is an empty list"
                )
            idx = int(p)
            if idx >= len(node):
                have = f"has {len(node)} item(s), 0..{len(node) - 1}" if node else "is empty"
                raise ScenarioError(f"{where}: index {idx} is out of range: {name} {have}")
            if last:
                node[idx] = value
            else:
                node = node[idx]
            continue
        if not isinstance(node, dict):
            raise ScenarioError(f"{where}: {parts[i - 1]} is not a section")
        if last:
            node[p] = value
        else:
            node = node.setdefault(p, {})
            if not isinstance(node, (dict, list)):
                raise ScenarioError(f"{where}: {p} is not a section")


def apply_overrides(sc: Scenario, overrides) -> Scenario:
    """Apply ``key=value`` pairs (dotted keys for sections: ``traffic.warmup_s=30``).

    A numeric part indexes a list: ``lead.segments.0.accel_mps2=6`` sets the first lead
    segment's rate (see :func:`set_dotted`). A recorded trace replaces the scripted lead:
    ``lead.csv=FILE`` drops the scenario's lead segments, speed and start delay (which cannot go
    with a trace), unless the same overrides set them too.
    """
    data = scenario_to_dict(sc)
    pairs = []
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"--set {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        pairs.append((key.strip(), parse_set_value(raw.strip())))
    keys = {k for k, _ in pairs}
    if any(k == "lead.csv" and v for k, v in pairs) and isinstance(data.get("lead"), dict):
        for scripted in ("segments", "speed_kmh", "start_delay_s"):
            if f"lead.{scripted}" not in keys and not any(k.startswith(f"lead.{scripted}.") for k in keys):
                data["lead"].pop(scripted, None)
    for key, value in pairs:
        set_dotted(data, key, value)
    return scenario_from_dict(data)
