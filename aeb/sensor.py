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

from .params import SensorParams

__all__ = ["LeadSensor", "SensorParams"]


@njit(cache=True, inline="always")  # array arguments: inlined, no call and refcount cost
def sense_one(
    i,
    count,
    gap,
    speed,
    det,
    z_gap,
    z_speed,
    u,
    gap_std,
    speed_std,
    dropout_p,
    latency_steps,
    buf_gap,
    buf_speed,
    buf_det,
    held_gap,
    held_speed,
    held_det,
):
    """One sensor step for vehicle ``i`` (the ``count``-th step): steps 1-3 of the module docstring.

    ``z_gap``, ``z_speed`` are this step's standard normal draws and ``u`` its uniform
    draw (unused where the matching setting is zero). Updates the ring buffers
    (L + 1, n) and the held measurement at ``i``; returns (gap [m], speed [m/s], detected).
    """
    if gap_std > 0.0 and det:  # 1. noise
        gap = gap + gap_std * z_gap
    if speed_std > 0.0 and det:
        speed = speed + speed_std * z_speed
    size = latency_steps + 1  # 2. latency
    slot = count % size
    buf_gap[slot, i] = gap
    buf_speed[slot, i] = speed
    buf_det[slot, i] = det
    out = max(count - latency_steps, 0) % size
    gap, speed, det = buf_gap[out, i], buf_speed[out, i], buf_det[out, i]
    if dropout_p > 0.0 and u < dropout_p:  # 3. dropout: repeat the last delivered measurement
        gap, speed, det = held_gap[i], held_speed[i], held_det[i]
    held_gap[i] = gap
    held_speed[i] = speed
    held_det[i] = det
    return gap, speed, det


@njit(cache=True)
def _sense_batch(
    count,
    gap,
    speed,
    det,
    pool,
    cursor,
    gap_std,
    speed_std,
    dropout_p,
    latency_steps,
    buf_gap,
    buf_speed,
    buf_det,
    held_gap,
    held_speed,
    held_det,
):
    n = gap.shape[0]
    og = np.empty(n)
    osp = np.empty(n)
    od = np.empty(n, dtype=np.bool_)
    for i in range(n):
        c = cursor[i]
        og[i], osp[i], od[i] = sense_one(
            i,
            count[i],
            gap[i],
            speed[i],
            det[i],
            pool[0, i, c],
            pool[1, i, c],
            pool[2, i, c],
            gap_std[i],
            speed_std[i],
            dropout_p[i],
            latency_steps[i],
            buf_gap,
            buf_speed,
            buf_det,
            held_gap,
            held_speed,
            held_det,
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
        self.gap_std = np.full(n, float(params.gap_noise_std_m))
        self.speed_std = np.full(n, float(params.speed_noise_std_mps))
        self.dropout_p = np.full(n, float(params.dropout_probability))
        self.latency = np.full(n, self.latency_steps, dtype=np.int64)
        self.ideal = np.full(n, params.is_ideal, dtype=bool)
        size = self.latency_steps + 1
        self._buf_gap = np.empty((size, n))
        self._buf_speed = np.empty((size, n))
        self._buf_det = np.zeros((size, n), dtype=bool)
        self._count = np.zeros(n, dtype=np.int64)  # samples pushed so far, per vehicle
        # last delivered measurement (what a dropout repeats); none yet
        self._held_gap = np.full(n, np.inf)
        self._held_speed = np.full(n, np.nan)
        self._held_det = np.zeros(n, dtype=bool)
        self._streams: list = [None] * n
        if params.is_random:
            assert rng is not None  # checked above: a random sensor raises without rng
            children = rng.spawn(3 * n)
            self._streams = [tuple(children[3 * i : 3 * i + 3]) for i in range(n)]
        self.pool = np.zeros((3, n, self.POOL))
        self.cursor = np.full(n, self.POOL, dtype=np.int64)  # at the end: refilled before use
        self._budget = 0  # numbers left at least at every cursor (reserve's cheap path): none known
        self._update_ideal()

    def reset_vehicle(self, i: int, params: SensorParams, rng: np.random.Generator | None = None) -> None:
        """Give vehicle ``i`` a fresh sensor with ``params`` and its own streams from ``rng.spawn(3)``."""
        if params.is_random and rng is None:
            raise ValueError("LeadSensor: SensorParams with noise or dropouts needs a numpy.random.Generator (rng)")
        lat = _latency_steps(params, self.step_s)
        if lat + 1 > self._buf_gap.shape[0]:  # grow the ring buffers (a vehicle uses its first lat + 1 rows)
            extra = lat + 1 - self._buf_gap.shape[0]
            self._buf_gap = np.vstack([self._buf_gap, np.empty((extra, self.n))])
            self._buf_speed = np.vstack([self._buf_speed, np.empty((extra, self.n))])
            self._buf_det = np.vstack([self._buf_det, np.zeros((extra, self.n), dtype=bool)])
        self.gap_std[i] = params.gap_noise_std_m
        self.speed_std[i] = params.speed_noise_std_mps
        self.dropout_p[i] = params.dropout_probability
        self.latency[i] = lat
        self.ideal[i] = params.is_ideal
        self._buf_det[:, i] = False
        self._count[i] = 0
        self._held_gap[i], self._held_speed[i], self._held_det[i] = np.inf, np.nan, False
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
        if active is None:
            self._count += steps
            self.cursor[~self.ideal] += steps
        else:
            self._count[active] += steps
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
        out = _sense_batch(
            self._count,
            gap,
            speed,
            det,
            self.pool,
            np.minimum(self.cursor, self.POOL - 1),
            *self.kernel_params(),
            *self.kernel_state(),
        )
        self.advance(1)
        return out

    def kernel_params(self) -> tuple:
        """Per-vehicle (gap std, speed std, dropout probability, latency steps) arrays."""
        return (self.gap_std, self.speed_std, self.dropout_p, self.latency)

    def kernel_state(self) -> tuple:
        """The arrays :func:`sense_one` updates in place: ring buffers and the held measurement."""
        return (self._buf_gap, self._buf_speed, self._buf_det, self._held_gap, self._held_speed, self._held_det)
