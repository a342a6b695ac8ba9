"""The leader sensor: noise, latency and dropouts between the true gap and the controller.

The paper assumes the leader "is precisely tracked by the exteroceptive sensors"
(section 2.2.1.1): the supervisor's Algorithm 2 sees the true gap Delta x. The
:class:`LeadSensor` stands between the road and the controller so that this can be
relaxed. It is called once per ego step with the true gap, lead speed and detection
flag, and returns what the controller gets. Per step, for each vehicle of the batch:

1. **noise**: white Gaussian noise of ``gap_noise_std_m`` on the gap and of
   ``speed_noise_std_mps`` on the lead speed (only where the leader is detected; a
   missing leader stays missing). The noisy gap is not clipped at 0, so the noise
   keeps exactly the asked standard deviation.
2. **latency**: the sample is delivered L = round(latency_s / step_s) steps later
   (a ring buffer of L + 1 samples). Before L samples exist, the oldest one is
   delivered (the sensor's first sample stands in for what it would have seen earlier).
3. **dropout**: with probability ``dropout_probability`` the delivered sample is lost,
   and the sensor repeats its last delivered measurement (gap, speed and detection),
   like a tracker coasting. If nothing was ever delivered, it reports no leader
   (gap +inf, lead speed NaN, not detected).

With the default :class:`SensorParams` (all zero) :meth:`LeadSensor.measure` returns
its inputs unchanged, bit for bit, and draws no random numbers: the paper's case is
exact. Randomness comes only from the ``numpy.random.Generator`` passed in. Each vehicle
has its own three streams (gap noise, speed noise, dropouts), spawned from that generator
(``rng.spawn``), and each stream is consumed one number per ego step, so what a vehicle
sees depends only on its own generator: the same vehicle gives the same run alone or
inside a batch of any size (the Monte Carlo batches rely on it). A batch may mix sensor
settings: every setting is a per-vehicle array (:meth:`LeadSensor.reset_vehicle`).

The per-vehicle sample is the compiled :func:`sense_one`, which the ego's batch
kernel (:mod:`aeb.ego`) calls inside its substep loop; the random numbers are drawn
beforehand in blocks (:attr:`LeadSensor.POOL` steps per stream), which the kernel reads
through a per-vehicle cursor.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from .kernel_cache import njit

from .numerics import FieldView
from .params import SensorParams

__all__ = ["LeadSensor", "SensorParams"]


#: The sensor's settings and state per vehicle (one record each; the kernels update the state in place).
SENSOR_STATE_DTYPE = np.dtype(
    [
        ("gap_std_m", np.float64),  # gap noise standard deviation [m]
        ("speed_std_mps", np.float64),  # lead speed noise standard deviation [m/s]
        ("dropout_p", np.float64),  # probability that a delivered sample is lost
        ("latency_steps", np.int64),  # L: samples between measurement and delivery
        ("ideal", np.bool_),  # no noise, latency or dropouts: the true leader passes through
        ("count", np.int64),  # samples pushed so far
        ("cursor", np.int64),  # next unread random number in the vehicle's pools
        ("held_gap_m", np.float64),  # the last delivered measurement (what a dropout repeats)
        ("held_speed_mps", np.float64),
        ("held_detected", np.bool_),
    ]
)
#: One cell of the latency ring buffer (L + 1 cells per vehicle, shape (cells, n)).
SENSOR_SAMPLE_DTYPE = np.dtype([("gap_m", np.float64), ("speed_mps", np.float64), ("detected", np.bool_)])


@njit(cache=True, inline="always")  # array arguments: inlined, no call and refcount cost
def sense_one(i, count, gap, speed, det, z_gap, z_speed, u, state, ring):
    """One sensor step for vehicle ``i`` (the ``count``-th step): steps 1-3 of the module docstring.

    ``z_gap``, ``z_speed`` are this step's standard normal draws and ``u`` its uniform
    draw (unused where the matching setting is zero). ``state[i]``: the vehicle's settings
    and held measurement (:data:`SENSOR_STATE_DTYPE`, the latter updated); ``ring`` (L + 1, n)
    the latency buffer (:data:`SENSOR_SAMPLE_DTYPE`). Returns (gap [m], speed [m/s], detected).
    """
    st = state[i]
    latency_steps = st.latency_steps
    if st.gap_std_m > 0.0 and det:  # 1. noise
        gap = gap + st.gap_std_m * z_gap
    if st.speed_std_mps > 0.0 and det:
        speed = speed + st.speed_std_mps * z_speed
    size = latency_steps + 1  # 2. latency
    cell = ring[count % size, i]
    cell.gap_m = gap
    cell.speed_mps = speed
    cell.detected = det
    out = ring[max(count - latency_steps, 0) % size, i]
    gap, speed, det = out.gap_m, out.speed_mps, out.detected
    if st.dropout_p > 0.0 and u < st.dropout_p:  # 3. dropout: repeat the last delivered measurement
        gap, speed, det = st.held_gap_m, st.held_speed_mps, st.held_detected
    st.held_gap_m = gap
    st.held_speed_mps = speed
    st.held_detected = det
    return gap, speed, det


@njit(cache=True)
def _sense_batch(gap, speed, det, pool, cursor, state, ring):
    n = gap.shape[0]
    og = np.empty(n)
    osp = np.empty(n)
    od = np.empty(n, dtype=np.bool_)
    for i in range(n):
        c = cursor[i]
        og[i], osp[i], od[i] = sense_one(
            i, state[i].count, gap[i], speed[i], det[i], pool[0, i, c], pool[1, i, c], pool[2, i, c], state, ring
        )
    return og, osp, od


def _latency_steps(params: SensorParams, step_s: float) -> int:
    return int(round(params.latency_s / step_s))


def _spawn_used(rng: np.random.Generator, params: SensorParams) -> tuple:
    """``rng.spawn(3)`` (gap noise, speed noise, dropout streams) with only the generators ``params``
    draws from built, None for the others: the same streams (Generator.spawn builds each child
    generator from the next child seed sequence) at less than half the cost, per scenario start."""
    bits = type(rng.bit_generator)
    # numpy types seed_seq as the ISeedSequence interface, which has no spawn; here it is the
    # SeedSequence that rng.spawn would spawn from too (and what bits(seed=...) takes)
    seqs = cast(np.random.SeedSequence, rng.bit_generator.seed_seq).spawn(3)
    used = (params.gap_noise_std_m > 0.0, params.speed_noise_std_mps > 0.0, params.dropout_probability > 0.0)
    return tuple(type(rng)(bits(seed=ss)) if u else None for ss, u in zip(seqs, used))


class LeadSensor:
    """Leader measurements for a batch of ``n`` egos, one call per ego step.

    Parameters
    ----------
    params : noise, latency and dropout settings (of every vehicle; change one with
        :meth:`reset_vehicle`)
    n : batch size
    step_s : ego step [s] (the interval between calls); sets the latency in steps
    rng : random generator; required if ``params`` has noise or dropouts, else unused.
        Vehicle i's streams are children 3i, 3i + 1, 3i + 2 of ``rng.spawn(3 n)``.

    Raises
    ------
    ValueError
        if the sensor is random and ``rng`` is None, or ``step_s`` is not positive
    """

    #: Random numbers drawn at once per stream (the kernel reads them through a cursor).
    POOL = 1024

    gap_std = FieldView("gap_std_m", "(n,) gap noise standard deviation [m]")
    speed_std = FieldView("speed_std_mps", "(n,) lead speed noise standard deviation [m/s]")
    dropout_p = FieldView("dropout_p", "(n,) dropout probability")
    latency = FieldView("latency_steps", "(n,) latency in ego steps")
    ideal = FieldView("ideal", "(n,) bool, the sensor passes the true leader through")
    cursor = FieldView("cursor", "(n,) the next unread number of each vehicle's pools")

    def __init__(self, params: SensorParams, n: int, step_s: float, rng: np.random.Generator | None = None) -> None:
        if not (np.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"LeadSensor step_s = {step_s!r} is out of range: allowed 0.0 < step_s")
        if params.is_random and rng is None:
            raise ValueError("LeadSensor: SensorParams with noise or dropouts needs a numpy.random.Generator (rng)")
        self.params = params
        self.n = int(n)
        self.step_s = float(step_s)
        self.latency_steps = _latency_steps(params, step_s)
        n = self.n
        #: one record per vehicle (SENSOR_STATE_DTYPE): its settings, sample count, pool cursor and
        #: last delivered measurement (none yet)
        self.state = np.zeros(n, dtype=SENSOR_STATE_DTYPE)
        st = self.state
        st["gap_std_m"] = float(params.gap_noise_std_m)
        st["speed_std_mps"] = float(params.speed_noise_std_mps)
        st["dropout_p"] = float(params.dropout_probability)
        st["latency_steps"] = self.latency_steps
        st["ideal"] = params.is_ideal
        st["held_gap_m"] = np.inf
        st["held_speed_mps"] = np.nan
        self.ring = np.zeros((self.latency_steps + 1, n), dtype=SENSOR_SAMPLE_DTYPE)  # the latency buffer
        self._streams: list = [None] * n
        if params.is_random:
            assert rng is not None  # checked above: a random sensor raises without rng
            children = rng.spawn(3 * n)
            self._streams = [tuple(children[3 * i : 3 * i + 3]) for i in range(n)]
        self.pool = np.zeros((3, n, self.POOL))
        self.cursor[:] = self.POOL  # at the end: refilled before use
        self._budget = 0  # numbers left at least at every cursor (reserve's cheap path): none known
        self._update_ideal()

    def reset_vehicle(self, i: int, params: SensorParams, rng: np.random.Generator | None = None) -> None:
        """Give vehicle ``i`` a fresh sensor with ``params`` and its own streams from ``rng.spawn(3)``."""
        if params.is_random and rng is None:
            raise ValueError("LeadSensor: SensorParams with noise or dropouts needs a numpy.random.Generator (rng)")
        lat = _latency_steps(params, self.step_s)
        if lat + 1 > self.ring.shape[0]:  # grow the ring buffer (a vehicle uses its first lat + 1 rows)
            extra = lat + 1 - self.ring.shape[0]
            self.ring = np.concatenate([self.ring, np.zeros((extra, self.n), dtype=SENSOR_SAMPLE_DTYPE)])
        st = self.state[i]
        st["gap_std_m"] = params.gap_noise_std_m
        st["speed_std_mps"] = params.speed_noise_std_mps
        st["dropout_p"] = params.dropout_probability
        st["latency_steps"] = lat
        st["ideal"] = params.is_ideal
        self.ring["detected"][:, i] = False
        st["count"] = 0
        st["held_gap_m"], st["held_speed_mps"], st["held_detected"] = np.inf, np.nan, False
        was_random = self._streams[i] is not None
        if params.is_random:
            assert rng is not None  # checked above: a random sensor raises without rng
            self._streams[i] = _spawn_used(rng, params)
        else:
            self._streams[i] = None
        self._n_random += (self._streams[i] is not None) - was_random
        self._set_flags()
        if params.is_random:
            # its pools filled now (the same numbers as at its first reserve: its own streams), so that
            # reserve's budget, a lower bound over the other vehicles' pools, still holds: a batch that
            # starts a scenario every few steps need not look at every cursor after each start
            self._refill(i)
        else:
            self.cursor[i] = self.POOL

    def _refill(self, i: int) -> None:
        gens = self._streams[i]
        if self.gap_std[i] > 0.0:
            self.pool[0, i] = gens[0].standard_normal(self.POOL)
        if self.speed_std[i] > 0.0:
            self.pool[1, i] = gens[1].standard_normal(self.POOL)
        if self.dropout_p[i] > 0.0:
            self.pool[2, i] = gens[2].random(self.POOL)
        self.cursor[i] = 0

    @property
    def all_ideal(self) -> bool:
        """No vehicle's sensor changes anything (no noise, latency or dropouts): nothing to draw or count."""
        return self._all_ideal

    def _update_ideal(self) -> None:
        self._n_random = sum(g is not None for g in self._streams)
        self._set_flags()

    def _set_flags(self) -> None:
        self._all_ideal = bool(self.ideal.all())
        self._any_random = self._n_random > 0

    def ensure(self, steps: int) -> None:
        """Make at least ``steps`` random numbers per stream available at every random vehicle's cursor."""
        if not self._any_random:
            return
        if steps > self.POOL:
            raise ValueError(f"LeadSensor: {steps} steps at once is more than POOL = {self.POOL}")
        for i in np.flatnonzero(~self.ideal & (self.cursor + steps > self.POOL)):
            self._refill(int(i))

    def reserve(self, steps: int) -> None:
        """Before a kernel call of ``steps`` substeps (:func:`aeb.ego._advance_kernel`, which
        moves the counts and cursors itself): :meth:`ensure` ``steps``, and count them as taken.

        Cheap while the pools last: ``_budget`` is a lower bound on the numbers left at every
        non-ideal vehicle's cursor, and only when it runs short are the cursors looked at (and
        the short pools refilled). A cursor moves by at most ``steps`` per reserve, a refill
        only adds numbers, and :meth:`reset_vehicle` (a cursor at the end) sets it to zero.
        """
        if not self._any_random:
            return
        if self._budget < steps:
            self.ensure(steps)
            left = self.POOL - self.cursor[~self.ideal]
            self._budget = int(left.min()) if left.size else self.POOL
        self._budget -= steps

    def advance(self, steps: int, active: np.ndarray | None = None) -> None:
        """After ``steps`` samples taken outside the kernel (:meth:`measure`): move the counters and
        the random vehicles' cursors (of the ``active`` vehicles only, if given: the others took no
        samples)."""
        self._budget -= steps
        count = self.state["count"]
        if active is None:
            count += steps
            self.cursor[~self.ideal] += steps
        else:
            count[active] += steps
            self.cursor[active & ~self.ideal] += steps

    def measure(self, gap_m, lead_speed_mps, detected) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One ego step: the true (n,) gap [m], lead speed [m/s] and detection in, the measured ones out.

        Returns
        -------
        gap_m : (n,) measured bumper gap [m] (+inf where no leader is reported)
        lead_speed_mps : (n,) measured lead speed [m/s]
        detected : (n,) bool, whether the sensor reports a leader
        """
        if self.ideal.all():
            return gap_m, lead_speed_mps, detected
        n = self.n
        gap = np.broadcast_to(np.asarray(gap_m, dtype=float), (n,)).copy()
        speed = np.broadcast_to(np.asarray(lead_speed_mps, dtype=float), (n,)).copy()
        det = np.broadcast_to(np.asarray(detected, dtype=bool), (n,)).copy()
        self.ensure(1)
        out = _sense_batch(gap, speed, det, self.pool, np.minimum(self.cursor, self.POOL - 1), self.state, self.ring)
        self.advance(1)
        return out
