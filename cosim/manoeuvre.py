"""Lead-vehicle manoeuvres as speed profiles over scenario time.

Pure Python (no SUMO): a profile maps scenario time t (s, 0 at scenario start)
to the speed the lead vehicle should have (m/s).  The SUMO bridge
(:mod:`cosim.bridge`, driven by :mod:`cosim.run`) realises such a profile step by step by commanding
the speed due at the end of each step.  To add a manoeuvre, write a class with
a ``speed(t_s) -> float`` method (see :class:`SpeedProfile`); a frozen
dataclass validated in ``__post_init__`` is the pattern used here.

Profiles in this module (all also give ``accel(t_s)`` in m/s^2):

- :class:`ConstantDecelerationToStop`: cruise, then brake at a constant rate to
  standstill (the paper's manoeuvre).
- :class:`PiecewiseProfile`: an initial speed followed by :class:`Hold` and
  :class:`ChangeSpeed` segments (constant deceleration to a speed or to
  standstill, acceleration again, optionally with a linear, jerk-limited onset
  of the acceleration).  Exact in time: the speed is piecewise quadratic and
  ``distance(t_s)`` is its exact integral.
- :class:`RecordedSpeedTrace`: a measured speed trace, linearly interpolated,
  read from arrays or from a CSV file.

All profiles hold their last speed for ever after their last event and never
return a negative speed.
"""

from __future__ import annotations

import bisect
import csv
import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Protocol, runtime_checkable


@runtime_checkable
class SpeedProfile(Protocol):
    """Anything that gives the lead's speed at a scenario time."""

    def speed(self, t_s: float) -> float:
        """Speed at scenario time ``t_s`` (s), in m/s, never negative."""
        ...


def require(name: str, value: float, ok: bool, allowed: str) -> None:
    """Raise a ValueError naming field ``name`` and its allowed range."""
    if not ok:
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def is_finite_number(value: float) -> bool:
    """True for a finite real number (bools excluded)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class ConstantDecelerationToStop:
    """Cruise at ``initial_speed_mps``, then brake at a constant rate to standstill.

    This is the lead manoeuvre of the paper's test scenario (e.g. 100 km/h
    braking at 8 m/s^2).  The vehicle stays at rest once stopped (it never
    reverses).

    Parameters
    ----------
    initial_speed_mps
        Speed before braking, m/s, >= 0.
    decel_mps2
        Braking deceleration as a positive magnitude, m/s^2, > 0.
    t_start_s
        Scenario time at which braking starts, s, >= 0.
    """

    initial_speed_mps: float
    decel_mps2: float
    t_start_s: float = 0.0

    def __post_init__(self) -> None:
        v0, a, t0 = self.initial_speed_mps, self.decel_mps2, self.t_start_s
        require("initial_speed_mps", v0, is_finite_number(v0) and v0 >= 0.0, "a finite number >= 0 (m/s)")
        require("decel_mps2", a, is_finite_number(a) and a > 0.0, "a finite number > 0 (m/s^2, positive magnitude)")
        require("t_start_s", t0, is_finite_number(t0) and t0 >= 0.0, "a finite number >= 0 (s)")

    @property
    def t_stop_s(self) -> float:
        """Scenario time at which the vehicle comes to rest, s."""
        return self.t_start_s + self.initial_speed_mps / self.decel_mps2

    @property
    def stopping_distance_m(self) -> float:
        """Distance travelled from the start of braking to standstill, v0^2/(2a), m."""
        return self.initial_speed_mps**2 / (2.0 * self.decel_mps2)

    def speed(self, t_s: float) -> float:
        """Speed at scenario time ``t_s``.

        Parameters
        ----------
        t_s
            Scenario time, s.

        Returns
        -------
        float
            ``v0`` for ``t_s <= t_start_s``, else ``max(v0 - a (t_s - t_start_s), 0)``, m/s.
        """
        if t_s <= self.t_start_s:
            return float(self.initial_speed_mps)
        return max(self.initial_speed_mps - self.decel_mps2 * (t_s - self.t_start_s), 0.0)

    def accel(self, t_s: float) -> float:
        """Acceleration at scenario time ``t_s`` (negative while braking).

        Parameters
        ----------
        t_s
            Scenario time, s.

        Returns
        -------
        float
            ``-decel_mps2`` while braking (``t_start_s <= t_s < t_stop_s``),
            else 0, m/s^2.
        """
        if self.t_start_s <= t_s < self.t_stop_s:
            return -float(self.decel_mps2)
        return 0.0


# ------------------------------------------------------------ piecewise profile


@dataclass(frozen=True)
class Hold:
    """Segment of a :class:`PiecewiseProfile`: keep the current speed for a while.

    Parameters
    ----------
    duration_s
        How long the speed is held, s, finite and >= 0.
    """

    duration_s: float

    def __post_init__(self) -> None:
        d = self.duration_s
        require("duration_s", d, is_finite_number(d) and d >= 0.0, "a finite number >= 0 (s)")


@dataclass(frozen=True)
class ChangeSpeed:
    """Segment of a :class:`PiecewiseProfile`: change speed to a target at a given rate.

    The vehicle decelerates (target below the current speed) or accelerates
    (target above it) at ``accel_mps2`` until it has exactly the target speed;
    the segment then ends.  A target of 0 is a stop.  With ``ramp_s > 0`` the
    onset is jerk-limited: the acceleration grows linearly from 0 to
    ``accel_mps2`` over ``ramp_s`` (jerk ``accel_mps2 / ramp_s``) and stays
    there.  If the speed change is too small for the full ramp
    (``|dv| < accel_mps2 * ramp_s / 2``) the ramp is cut short when the target
    is reached, so the acceleration then never attains ``accel_mps2``.  The
    acceleration drops to 0 at once when the target is reached (only the
    onset is jerk-limited).

    Parameters
    ----------
    target_speed_mps
        Speed at the end of the segment, m/s, finite and >= 0.
    accel_mps2
        Rate of the speed change as a positive magnitude (for braking as
        well as for accelerating), m/s^2, finite and > 0.
    ramp_s
        Duration of the linear onset of the acceleration, s, finite and >= 0
        (0: the acceleration jumps to ``accel_mps2``).
    """

    target_speed_mps: float
    accel_mps2: float
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        v, a, r = self.target_speed_mps, self.accel_mps2, self.ramp_s
        require("target_speed_mps", v, is_finite_number(v) and v >= 0.0, "a finite number >= 0 (m/s)")
        require("accel_mps2", a, is_finite_number(a) and a > 0.0, "a finite number > 0 (m/s^2, positive magnitude)")
        require("ramp_s", r, is_finite_number(r) and r >= 0.0, "a finite number >= 0 (s)")


Segment = Hold | ChangeSpeed
"""One segment of a :class:`PiecewiseProfile`."""


@dataclass(frozen=True)
class _Piece:
    """One polynomial piece: v(tau) = v0 + a0 tau + jerk tau^2 / 2 on [t0, t1)."""

    t0_s: float  # start, s
    t1_s: float  # end, s (inf for the final hold)
    x0_m: float  # distance travelled at t0, m
    v0_mps: float  # speed at t0, m/s
    a0_mps2: float  # acceleration at t0, m/s^2
    jerk_mps3: float  # constant jerk on the piece, m/s^3
    v_lo_mps: float  # the speed stays in [v_lo, v_hi] (no overshoot), m/s
    v_hi_mps: float

    def speed(self, tau_s: float) -> float:
        v = self.v0_mps + tau_s * (self.a0_mps2 + 0.5 * self.jerk_mps3 * tau_s)
        return min(max(v, self.v_lo_mps), self.v_hi_mps)

    def accel(self, tau_s: float) -> float:
        return self.a0_mps2 + self.jerk_mps3 * tau_s

    def distance(self, tau_s: float) -> float:
        return self.x0_m + tau_s * (self.v0_mps + tau_s * (0.5 * self.a0_mps2 + self.jerk_mps3 * tau_s / 6.0))


def _compile_pieces(v_init: float, t_start: float, segments: tuple[Segment, ...]) -> tuple[_Piece, ...]:
    """Turn segments into consecutive polynomial pieces starting at t = 0.

    Zero-length pieces are dropped; the last piece is an endless hold.  The
    speed at the end of a :class:`ChangeSpeed` is set to its target exactly.
    """
    pieces: list[_Piece] = []
    t, x, v = 0.0, 0.0, v_init

    def add(d: float, a0: float, jerk: float, v_end: float, lo: float, hi: float) -> None:
        nonlocal t, x, v
        if d > 0.0:
            pieces.append(_Piece(t, t + d, x, v, a0, jerk, lo, hi))
            x += d * (v + d * (0.5 * a0 + jerk * d / 6.0))
            t += d
        v = v_end

    add(t_start, 0.0, 0.0, v, v, v)
    for seg in segments:
        if isinstance(seg, Hold):
            add(seg.duration_s, 0.0, 0.0, v, v, v)
            continue
        target = float(seg.target_speed_mps)
        if target == v:
            continue
        sign = 1.0 if target > v else -1.0
        lo, hi = min(v, target), max(v, target)
        a, ramp = float(seg.accel_mps2), float(seg.ramp_s)
        if ramp > 0.0:
            jerk = a / ramp  # m/s^3
            dv_ramp = 0.5 * a * ramp  # speed change over the full ramp, m/s
            if abs(target - v) <= dv_ramp:
                # Ramp cut short: sign*jerk*T^2/2 = target - v.
                add(math.sqrt(2.0 * abs(target - v) / jerk), 0.0, sign * jerk, target, lo, hi)
                continue
            add(ramp, 0.0, sign * jerk, v + sign * dv_ramp, lo, hi)
        add(abs(target - v) / a, sign * a, 0.0, target, lo, hi)
    pieces.append(_Piece(t, math.inf, x, v, 0.0, 0.0, v, v))
    return tuple(pieces)


@dataclass(frozen=True)
class PiecewiseProfile:
    """An initial speed followed by hold and speed-change segments, exact in time.

    From scenario time 0 the vehicle keeps ``initial_speed_mps`` until
    ``t_start_s``, then runs through ``segments`` in order; after the last
    segment it holds its speed for ever.  The speed is piecewise quadratic in
    time (piecewise linear without jerk ramps), continuous, never negative,
    and equal to each :class:`ChangeSpeed` target exactly when that segment
    ends (it never overshoots a target).  Before time 0 the initial speed
    applies.

    Parameters
    ----------
    initial_speed_mps
        Speed at scenario time 0, m/s, finite and >= 0.
    segments
        :class:`Hold` and :class:`ChangeSpeed` segments, run in order (stored
        as a tuple).  Empty: constant speed.
    t_start_s
        Scenario time at which the first segment begins, s, finite and >= 0
        (the same as a leading ``Hold(t_start_s)``).

    Examples
    --------
    Brake from 50 km/h at 6 m/s^2 to standstill after 1 s, reaching the
    deceleration within 1 s (Euro NCAP CCRb):

    >>> p = PiecewiseProfile(50 / 3.6, [Hold(1.0), ChangeSpeed(0.0, 6.0, ramp_s=1.0)])
    >>> p.accel(1.5), p.accel(2.0), p.speed(10.0)
    (-3.0, -6.0, 0.0)

    Brake from 20 to 10 m/s, hold 2 s, accelerate again to 15 m/s:

    >>> p = PiecewiseProfile(20.0, [ChangeSpeed(10.0, 5.0), Hold(2.0), ChangeSpeed(15.0, 2.5)])
    >>> p.speed(1.0), p.speed(3.0), p.speed(5.0), p.t_end_s
    (15.0, 10.0, 12.5, 6.0)
    """

    initial_speed_mps: float
    segments: tuple[Segment, ...] = ()
    t_start_s: float = 0.0
    _pieces: tuple[_Piece, ...] = field(default=(), init=False, repr=False, compare=False)
    _starts: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v0, t0 = self.initial_speed_mps, self.t_start_s
        require("initial_speed_mps", v0, is_finite_number(v0) and v0 >= 0.0, "a finite number >= 0 (m/s)")
        require("t_start_s", t0, is_finite_number(t0) and t0 >= 0.0, "a finite number >= 0 (s)")
        segs = self.segments
        ok = not isinstance(segs, (str, bytes)) and hasattr(segs, "__iter__")
        require("segments", segs, ok, "a sequence of Hold / ChangeSpeed segments")
        segs = tuple(segs)
        for i, seg in enumerate(segs):
            require(f"segments[{i}]", seg, isinstance(seg, (Hold, ChangeSpeed)), "a Hold or a ChangeSpeed")
        object.__setattr__(self, "segments", segs)
        pieces = _compile_pieces(float(v0), float(t0), segs)
        object.__setattr__(self, "_pieces", pieces)
        object.__setattr__(self, "_starts", tuple(p.t0_s for p in pieces))

    def _piece(self, t_s: float) -> _Piece | None:
        i = bisect.bisect_right(self._starts, t_s) - 1
        return self._pieces[i] if i >= 0 else None

    @property
    def t_end_s(self) -> float:
        """Scenario time at which the last speed change ends (speed constant after), s."""
        return self._pieces[-1].t0_s

    @property
    def final_speed_mps(self) -> float:
        """Speed held after the last segment, m/s."""
        return self._pieces[-1].v0_mps

    def speed(self, t_s: float) -> float:
        """Speed at scenario time ``t_s``.

        Parameters
        ----------
        t_s
            Scenario time, s.

        Returns
        -------
        float
            Speed, m/s, >= 0.
        """
        p = self._piece(t_s)
        if p is None:
            return float(self.initial_speed_mps)
        return p.speed(t_s - p.t0_s)

    def accel(self, t_s: float) -> float:
        """Acceleration at scenario time ``t_s`` (negative while braking).

        Right-continuous at segment boundaries: at the instant a change
        starts (or ends) the value is the one that follows.

        Parameters
        ----------
        t_s
            Scenario time, s.

        Returns
        -------
        float
            Acceleration, m/s^2.
        """
        p = self._piece(t_s)
        if p is None:
            return 0.0
        return p.accel(t_s - p.t0_s)

    def distance(self, t_s: float) -> float:
        """Distance travelled from scenario time 0 to ``t_s``: the exact integral of the speed.

        Parameters
        ----------
        t_s
            Scenario time, s (for ``t_s < 0`` the initial speed is extrapolated
            backwards, giving a negative distance).

        Returns
        -------
        float
            Distance, m.
        """
        p = self._piece(t_s)
        if p is None:
            return float(self.initial_speed_mps) * t_s
        return p.distance(t_s - p.t0_s)


# ------------------------------------------------------------ recorded trace

#: Gives the location of sample ``i`` of a column ("time" or "speed") for error messages.
_Locator = Callable[[str, int], str]


def _validate_trace(times: Sequence[object], speeds: Sequence[object], where: _Locator) -> None:
    """Check a trace: equal lengths, >= 1 sample, finite, times 0 and rising, speeds >= 0."""
    if len(times) != len(speeds):
        raise ValueError(f"times_s and speeds_mps must have the same length, got {len(times)} and {len(speeds)}")
    if len(times) == 0:
        raise ValueError("times_s must hold at least one sample (at time 0), got none")
    prev: float | None = None
    for i, (t, v) in enumerate(zip(times, speeds)):
        require(where("time", i), t, is_finite_number(t), "a finite number (s)")
        if prev is None:
            require(where("time", i), t, t == 0.0, "0 (the trace starts at scenario time 0, s)")
        else:
            require(where("time", i), t, t > prev, f"> the previous time {prev!r} (times strictly increasing, s)")
        require(where("speed", i), v, is_finite_number(v) and v >= 0.0, "a finite number >= 0 (m/s)")
        prev = t  # type: ignore[assignment]


def _field_locator(column: str, i: int) -> str:
    return f"times_s[{i}]" if column == "time" else f"speeds_mps[{i}]"


@dataclass(frozen=True)
class RecordedSpeedTrace:
    """A recorded speed trace, linearly interpolated, held constant after its end.

    Parameters
    ----------
    times_s
        Sample times, s: finite, strictly increasing, the first exactly 0
        (stored as a tuple of floats).
    speeds_mps
        Speed at each sample time, m/s: finite and >= 0, as many as
        ``times_s``.

    Notes
    -----
    Between samples the speed is the linear interpolation, so the
    acceleration is piecewise constant (the slope of the current interval,
    right-continuous) and ``distance(t_s)`` is exact (trapezoidal).  Before
    time 0 the first speed applies; after the last sample the last speed is
    held and the acceleration is 0.  A single sample gives a constant speed.

    Examples
    --------
    >>> tr = RecordedSpeedTrace([0.0, 1.0, 3.0], [10.0, 10.0, 0.0])
    >>> tr.speed(2.0), tr.accel(2.0), tr.distance(3.0)
    (5.0, -5.0, 20.0)
    """

    times_s: tuple[float, ...]
    speeds_mps: tuple[float, ...]
    _slopes: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)
    _dist: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("times_s", "speeds_mps"):
            seq = getattr(self, name)
            ok = not isinstance(seq, (str, bytes)) and hasattr(seq, "__len__") and hasattr(seq, "__iter__")
            require(name, seq, ok, "a sequence of numbers")
        times, speeds = list(self.times_s), list(self.speeds_mps)
        _validate_trace(times, speeds, _field_locator)
        t = tuple(float(x) for x in times)
        v = tuple(float(x) for x in speeds)
        slopes = tuple((v[i + 1] - v[i]) / (t[i + 1] - t[i]) for i in range(len(t) - 1))
        dist = [0.0]
        for i in range(len(t) - 1):
            dist.append(dist[-1] + 0.5 * (v[i] + v[i + 1]) * (t[i + 1] - t[i]))
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "speeds_mps", v)
        object.__setattr__(self, "_slopes", slopes)
        object.__setattr__(self, "_dist", tuple(dist))

    @classmethod
    def from_csv(
        cls,
        path: str | PathLike[str],
        time_column: str = "time_s",
        speed_column: str = "speed_mps",
    ) -> RecordedSpeedTrace:
        """Read a trace from a CSV file with a header row.

        Other columns are ignored; blank lines are skipped; cells may carry
        surrounding spaces.  The file is read as UTF-8 (a byte-order mark is
        accepted).

        Parameters
        ----------
        path
            CSV file.
        time_column
            Name of the column of sample times, s.
        speed_column
            Name of the column of speeds, m/s.

        Returns
        -------
        RecordedSpeedTrace

        Raises
        ------
        FileNotFoundError
            If the file does not exist.
        ValueError
            For a missing header or column, no data rows, a missing or
            non-numeric cell, or values the constructor rejects; the message
            names the file, the data row (1 = first row below the header, with
            its line in the file) and the column.
        """
        path = Path(path)
        columns = {"time": time_column, "speed": speed_column}
        times: list[float] = []
        speeds: list[float] = []
        lines: list[int] = []

        def where(column: str, i: int) -> str:
            return f"{path}: row {i + 1} (line {lines[i]}), column {columns[column]!r}"

        with path.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            try:
                header = [name.strip() for name in next(reader)]
            except StopIteration:
                raise ValueError(
                    f"{path}: empty file, expected a header row with columns {time_column!r} and {speed_column!r}"
                ) from None
            index = {}
            for key, name in columns.items():
                if name not in header:
                    raise ValueError(f"{path}: missing column {name!r}; the header has {header}")
                index[key] = header.index(name)
            for row in reader:
                if not any(cell.strip() for cell in row):
                    continue  # blank line
                lines.append(reader.line_num)
                i = len(lines) - 1
                for key, out in (("time", times), ("speed", speeds)):
                    j = index[key]
                    if j >= len(row):
                        raise ValueError(f"{where(key, i)}: missing cell (the row has {len(row)} fields)")
                    cell = row[j].strip()
                    try:
                        out.append(float(cell))
                    except ValueError:
                        raise ValueError(f"{where(key, i)}: {cell!r} is not a number") from None
        if not lines:
            raise ValueError(f"{path}: no data rows below the header")
        _validate_trace(times, speeds, where)
        return cls(times, speeds)

    def to_csv(
        self,
        path: str | PathLike[str],
        time_column: str = "time_s",
        speed_column: str = "speed_mps",
    ) -> Path:
        """Write the trace as CSV (header row, then one row per sample, exact float repr).

        Parameters
        ----------
        path
            File to write (overwritten).
        time_column, speed_column
            Column names, as :meth:`from_csv` expects them.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        path = Path(path)
        with path.open("w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow([time_column, speed_column])
            writer.writerows((repr(t), repr(v)) for t, v in zip(self.times_s, self.speeds_mps))
        return path

    @property
    def t_end_s(self) -> float:
        """Time of the last sample (speed constant after it), s."""
        return self.times_s[-1]

    def _interval(self, t_s: float) -> int:
        """Index i of the sample with times_s[i] <= t_s < times_s[i+1] (-1 before 0)."""
        return bisect.bisect_right(self.times_s, t_s) - 1

    def speed(self, t_s: float) -> float:
        """Speed at scenario time ``t_s`` by linear interpolation.

        Parameters
        ----------
        t_s
            Scenario time, s.

        Returns
        -------
        float
            Speed, m/s, >= 0 (between the two neighbouring samples).
        """
        i = self._interval(t_s)
        t, v = self.times_s, self.speeds_mps
        if i < 0:
            return v[0]
        if i >= len(t) - 1:
            return v[-1]
        w = (t_s - t[i]) / (t[i + 1] - t[i])
        lo, hi = min(v[i], v[i + 1]), max(v[i], v[i + 1])
        return min(max(v[i] + (v[i + 1] - v[i]) * w, lo), hi)

    def accel(self, t_s: float) -> float:
        """Acceleration at scenario time ``t_s``: the slope of the current interval.

        Parameters
        ----------
        t_s
            Scenario time, s.

        Returns
        -------
        float
            Acceleration, m/s^2 (0 before time 0 and from the last sample on).
        """
        i = self._interval(t_s)
        if i < 0 or i >= len(self.times_s) - 1:
            return 0.0
        return self._slopes[i]

    def distance(self, t_s: float) -> float:
        """Distance travelled from scenario time 0 to ``t_s`` (exact integral of the interpolant).

        Parameters
        ----------
        t_s
            Scenario time, s (before 0 the first speed is extrapolated, giving
            a negative distance).

        Returns
        -------
        float
            Distance, m.
        """
        i = self._interval(t_s)
        if i < 0:
            return self.speeds_mps[0] * t_s
        tau = t_s - self.times_s[i]
        slope = self._slopes[i] if i < len(self.times_s) - 1 else 0.0
        return self._dist[i] + tau * (self.speeds_mps[i] + 0.5 * slope * tau)
