"""Importance sampling over the traffic's own events: the proposal and its exact likelihood ratio.

The events behind rear-end crashes are marked Poisson processes: hard braking (per vehicle, in
time), cut-ins and stopped vehicles (in the distance the ego drives), the driver's distraction
episodes (in time). The proposal of a scenario's ``[importance]`` section adds to each a *boost*
process near the ego: extra events of rate ``beta`` with marks from a tilted density ``g``, on top
of the nominal events of rate ``lambda`` with marks from ``f`` (for hard braking the boost acts on
the ego's current leader only). The superposition is a marked Poisson process of intensity
``lambda f(m) + beta g(m)`` where the boost acts; its density ratio to the nominal over an
observed window of exposure E (time or distance where the boost acts) is exact:

    w = exp(beta E) * prod_events lambda f(m_i) / (lambda f(m_i) + beta g(m_i))

(Daley & Vere-Jones, *An introduction to the theory of point processes*, 2nd ed., 2003, 7.2, the
likelihood of a marked point process; the mixture in the denominator is Hesterberg's defensive
importance sampling, Technometrics 37(2):185-194, 1995). An event whose mark was never drawn (it
fell on a vehicle already braking in the same step) counts ``lambda / (lambda + beta)``, its mark
integrated out. Every factor of the product is at most 1, so ``w <= exp(beta E)``: the weights are
bounded, whatever the tilt. Marks that the proposal leaves nominal cancel from the ratio. With
beta = 0 every factor is 1 and the run is plain Monte Carlo.

The window may end at a stopping time (a contact, the end of the road): the events observed up to
it and its exposure are what the ratio counts (optional stopping of the likelihood-ratio
martingale). The boost draws from a stream of its own (:data:`IMPORTANCE_STREAM`), so the nominal
events of a run are the same with and without a proposal.

Pure: numbers and numpy Generators, no SUMO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import log_ndtr, ndtr, ndtri

#: The spawn key of a run's boost events in its seed's SeedSequence (the run's traffic draws from
#: ``default_rng(seed)``, its distraction episodes from key 7: ``cosim.run.DISTRACTION_STREAM``).
IMPORTANCE_STREAM = 8


def importance_rng(seed: int) -> np.random.Generator:
    """The Generator of a run's boost events (a stream apart from the nominal events')."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(IMPORTANCE_STREAM,)))


@dataclass(frozen=True)
class TiltedUniform:
    """The density on [lo, hi] proportional to exp(tilt * x): uniform at tilt 0, leaning to ``hi``
    for tilt > 0 (an exponential tilt of the uniform, the natural family of the cross-entropy
    method on a bounded mark). ``tilt`` in 1 / (the mark's unit); lo == hi: a point mass (log
    density 0)."""

    lo: float
    hi: float
    tilt: float = 0.0

    def logpdf(self, x: float) -> float:
        w = self.hi - self.lo
        if w <= 0.0:
            return 0.0
        if not self.lo - 1e-12 <= x <= self.hi + 1e-12:
            return -math.inf
        a = self.tilt * w
        if abs(a) < 1e-9:
            return -math.log(w)
        # log( tilt exp(tilt (x - lo)) / (exp(tilt w) - 1) ), stable for either sign of the tilt
        if a > 0:
            return math.log(self.tilt) + self.tilt * (x - self.hi) - math.log(-math.expm1(-a))
        return math.log(-self.tilt) + self.tilt * (x - self.lo) - math.log(-math.expm1(a))

    def ppf(self, u: float) -> float:
        w = self.hi - self.lo
        if w <= 0.0:
            return self.lo
        a = self.tilt * w
        if abs(a) < 1e-9:
            return self.lo + u * w
        if a > 0:  # from the top: hi + log(1 - (1 - u)(1 - exp(-a))) / tilt
            return self.hi + math.log1p(-(1.0 - u) * -math.expm1(-a)) / self.tilt
        return self.lo + math.log1p(-u * -math.expm1(a)) / self.tilt

    def sample(self, rng: np.random.Generator) -> float:
        return self.ppf(float(rng.random()))

    def mean(self) -> float:
        w = self.hi - self.lo
        a = self.tilt * w
        if w <= 0.0:
            return self.lo
        if abs(a) < 1e-6:
            return self.lo + w / 2.0
        # mean of exp(tilt y) on [0, w]: w / (1 - exp(-a)) - 1 / tilt
        return self.lo + w / -math.expm1(-a) - 1.0 / self.tilt

    @classmethod
    def fit(cls, lo: float, hi: float, mean: float, bound: float = 50.0) -> "TiltedUniform":
        """The member of the family with this ``mean`` (the weighted maximum-likelihood fit of the
        cross-entropy method: for an exponential family, matching the mean); ``bound`` caps
        |tilt * (hi - lo)|."""
        w = hi - lo
        if w <= 0.0:
            return cls(lo, hi, 0.0)
        lo_a, hi_a = -bound, bound
        target = min(max(mean, lo + 1e-9 * w), hi - 1e-9 * w)
        for _ in range(200):  # the mean increases with the tilt: bisection on tilt * w
            mid = 0.5 * (lo_a + hi_a)
            if cls(lo, hi, mid / w).mean() < target:
                lo_a = mid
            else:
                hi_a = mid
        return cls(lo, hi, 0.5 * (lo_a + hi_a) / w)


@dataclass(frozen=True)
class TruncatedLognormal:
    """A lognormal of ``median`` and log standard deviation ``log_sd``, truncated to [lo, hi]
    (the cut-in gap: :class:`cosim.scenario.CutInSpec`); log_sd == 0: a point mass at the median."""

    median: float
    log_sd: float
    lo: float
    hi: float

    def _bounds(self) -> tuple[float, float]:
        mu, s = math.log(self.median), self.log_sd
        zl = (math.log(self.lo) - mu) / s if self.lo > 0 else -math.inf
        zh = (math.log(self.hi) - mu) / s
        return zl, zh

    def logpdf(self, x: float) -> float:
        if self.log_sd <= 0.0:
            return 0.0
        if not self.lo <= x <= self.hi or x <= 0:
            return -math.inf
        zl, zh = self._bounds()
        z = (math.log(x) - math.log(self.median)) / self.log_sd
        mass = float(ndtr(zh) - ndtr(zl))
        log_mass = math.log(mass) if mass > 1e-300 else float(log_ndtr(zh))
        return -0.5 * z * z - 0.5 * math.log(2 * math.pi) - math.log(x * self.log_sd) - log_mass

    def sample(self, rng: np.random.Generator) -> float:
        """By inverse CDF (one uniform draw per sample)."""
        if self.log_sd <= 0.0:
            return self.median
        zl, zh = self._bounds()
        cl, ch = float(ndtr(zl)), float(ndtr(zh))
        z = float(ndtri(cl + float(rng.random()) * (ch - cl)))
        return min(max(self.median * math.exp(self.log_sd * z), self.lo), self.hi)


class BoostedProcess:
    """The log likelihood ratio f/q of one boosted marked Poisson process, accumulated over a run.

    ``rate``: the nominal rate lambda where the boost acts, ``boost``: beta (same unit: per s or
    per m); ``nominal`` / ``boosted``: the mark densities f and g of the tilted marks (objects with
    ``logpdf``), or None where the proposal leaves the marks as they are. Call :meth:`observe`
    with the exposure where the boost acts, :meth:`event` for every event there (nominal or
    boost) with its tilted mark, or None when its mark was not drawn. ``statistic``: what of a
    mark :meth:`stats` averages (the log of a lognormal's mark; default the mark itself).
    """

    def __init__(self, rate: float, boost: float, nominal=None, boosted=None, statistic=None) -> None:
        if not rate > 0.0:
            raise ValueError(f"BoostedProcess: the nominal rate must be > 0, got {rate!r}")
        if boost < 0.0:
            raise ValueError(f"BoostedProcess: the boost rate must be >= 0, got {boost!r}")
        self.rate, self.boost = float(rate), float(boost)
        self.nominal, self.boosted = nominal, boosted
        self.statistic = statistic  # what of a mark :attr:`mark_sum` adds up (None: the mark)
        self.exposure = 0.0
        self.events = 0
        self.marked = 0  # events with a drawn mark, and the sum of their marks (for the cross-entropy fit)
        self.mark_sum = 0.0
        self._log_product = 0.0

    def observe(self, exposure: float) -> None:
        self.exposure += exposure

    def event(self, mark: float | None) -> None:
        self.events += 1
        if mark is not None:
            self.marked += 1
            self.mark_sum += mark if self.statistic is None else self.statistic(mark)
        if self.boost == 0.0:
            return
        la, lb = math.log(self.rate), math.log(self.boost)
        if mark is None or self.nominal is None:
            lf = lg = 0.0
        else:
            lf, lg = self.nominal.logpdf(mark), self.boosted.logpdf(mark)
        self._log_product += la + lf - np.logaddexp(la + lf, lb + lg)

    @property
    def log_weight(self) -> float:
        """log w = beta E + sum log(lambda f / (lambda f + beta g)) so far."""
        return self.boost * self.exposure + self._log_product

    def stats(self, name: str) -> dict:
        """The process's row columns (:data:`STATS_COLUMNS`): events, exposure, mean mark."""
        return {
            f"is_{name}_events": self.events,
            f"is_{name}_exposure": self.exposure,
            f"is_{name}_mark_mean": self.mark_sum / self.marked if self.marked else math.nan,
        }


#: The boosted processes: name -> (exposure unit, what the tilted mark is). Rows of a run with a
#: proposal carry ``is_<name>_events`` (events where the boost acts, nominal and boost),
#: ``is_<name>_exposure`` (the exposure where it acts) and ``is_<name>_mark_mean`` (the mean tilted
#: mark of those events): what the cross-entropy method fits the next proposal to.
PROCESSES: dict[str, tuple[str, str]] = {
    "leader_braking": ("s", "deceleration [m/s^2]"),
    "cut_in": ("m", "log of the gap [log m]"),
    "stop": ("m", "deceleration [m/s^2]"),
    "distraction": ("s", "duration [s]"),
}
STATS_COLUMNS: dict[str, str] = {
    f"is_{p}_{k}": t
    for p in PROCESSES
    for k, t in (("events", "int64"), ("exposure", "float64"), ("mark_mean", "float64"))
}


def empty_stats() -> dict:
    """The statistics columns of a run without a proposal: 0 events, 0 exposure, no mark."""
    return {k: (0 if t == "int64" else (0.0 if k.endswith("exposure") else math.nan)) for k, t in STATS_COLUMNS.items()}


def boost_episodes(rate_per_h: float, durations: TiltedUniform, horizon_s: float, rng: np.random.Generator):
    """The boost's distraction episodes over [0, ``horizon_s``): starts of a Poisson process of
    ``rate_per_h``, durations from ``durations``; (k, 2) rows of (start, end) [s]."""
    rows = []
    if rate_per_h > 0.0:
        t = rng.exponential(3600.0 / rate_per_h)
        while t < horizon_s:
            rows.append((t, t + durations.sample(rng)))
            t += rng.exponential(3600.0 / rate_per_h)
    return np.array(rows, dtype=float).reshape(-1, 2)


def episodes_process(
    episodes: np.ndarray,
    rate_per_h: float,
    boost_per_h: float,
    nominal: TiltedUniform,
    boosted: TiltedUniform,
    t_end_s: float,
) -> BoostedProcess:
    """The :class:`BoostedProcess` (per second) of the distraction episodes (nominal and boost together)
    begun before ``t_end_s``, over the window [0, t_end_s): its ``log_weight`` is their log f/q."""
    p = BoostedProcess(rate_per_h / 3600.0, boost_per_h / 3600.0, nominal, boosted)
    p.observe(t_end_s)
    for start, end in np.asarray(episodes, dtype=float).reshape(-1, 2):
        if start < t_end_s:
            p.event(float(end - start))
    return p
