"""The distributions a batch file samples its fields from, and their importance-sampling weights.

A field is ``uniform``, ``normal`` (optionally truncated), ``lognormal``, ``choice`` or ``fixed``
(:data:`DISTRIBUTIONS` lists each one's keys); :class:`Distribution` maps a point of the unit
interval to a value (inverse CDF, so that Sobol and LHS points keep their spacing) and gives the
log density ratio of a ``proposal`` to the nominal distribution. See docs/batches.md and
docs/rare-events.md.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.batch.errors import BatchConfigError

#: The distribution kinds and their parameters: (required, optional).
DISTRIBUTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "lognormal": (("mu", "sigma"), ("low", "high")),
    "choice": (("values",), ("p",)),
    "fixed": (("value",), ()),
}
#: The unbounded inverse CDFs are evaluated at u clipped to [U_EPS, 1 - U_EPS] (about 8.2 sigma).
U_EPS = 2.0**-53

#: The continuous kinds (a continuous field's proposal is one of them).
CONTINUOUS = ("uniform", "normal", "lognormal")
#: log sqrt(2 pi), of the normal density.
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
#: A sample's weight is exp(sum of the fields' log weights); above this it would overflow.
LOG_WEIGHT_MAX = 700.0


def toml_value(v) -> str:
    """``v`` as a TOML value on one line (what ``--set key=value`` parses back)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string for these escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        keys = (k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k) for k in v)
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in zip(keys, v.values())) + " }"
    raise BatchConfigError(f"{v!r}: not a TOML value")


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def shown_value(v) -> str:
    """``v`` for a message, a tuple shown as the list it was in the file."""
    return repr(list(v)) if isinstance(v, tuple) else repr(v)


def plain_value(v):
    """A numpy scalar as the plain Python value."""
    return v.item() if isinstance(v, np.generic) else v


# -- distributions ----------------------------------------------------------------------
@dataclass(frozen=True)
class Distribution:
    """One sampled field's distribution (see the module docstring's table).

    Parameters
    ----------
    kind : str
        "uniform", "normal", "lognormal", "choice" or "fixed".
    low, high : float, optional
        uniform: the range (required). normal, lognormal: truncation bounds (optional).
    mean, std : float, optional
        normal: mean and standard deviation (std > 0), in the field's unit.
    mu, sigma : float, optional
        lognormal: mean and standard deviation of the logarithm (sigma > 0).
    values : tuple, optional
        choice: the values (strings, numbers or booleans).
    p : tuple of float, optional
        choice: their probabilities (non-negative, summing to 1 within 1e-9); default equal.
    value : optional
        fixed: the value.

    Raises
    ------
    BatchConfigError
        For a missing, unknown or invalid parameter; the message starts with the
        parameter (``std = -1: expected > 0``).
    """

    kind: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    mu: float | None = None
    sigma: float | None = None
    values: tuple | None = None
    p: tuple | None = None
    value: Any = None
    proposal: "Distribution | None" = None
    _cum: tuple = field(default=(), init=False, repr=False, compare=False)
    _cdf: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in DISTRIBUTIONS:
            raise BatchConfigError(f"dist = {self.kind!r}: allowed {', '.join(map(repr, DISTRIBUTIONS))}")
        required, optional = DISTRIBUTIONS[self.kind]
        params = ("low", "high", "mean", "std", "mu", "sigma", "values", "p", "value")
        for name in params:
            given = getattr(self, name) is not None
            if name in required and not given:
                raise BatchConfigError(
                    f"{name} is required for dist = {self.kind!r} (parameters: {', '.join(required + optional)})"
                )
            if given and name not in required + optional:
                raise BatchConfigError(
                    f"{name} = {getattr(self, name)!r} is not a parameter of dist = {self.kind!r}; "
                    f"allowed: {', '.join(required + optional)}"
                )
        for name in ("low", "high", "mean", "std", "mu", "sigma"):
            v = getattr(self, name)
            if v is not None:
                if not is_number(v) or not math.isfinite(v):
                    raise BatchConfigError(f"{name} = {v!r}: expected a finite number")
                object.__setattr__(self, name, float(v))
        getattr(self, f"_check_{self.kind}")()
        if self.proposal is not None:
            self._check_proposal()

    def _check_proposal(self) -> None:
        """The proposal draws every value the nominal can produce (else mean(I w) is biased)."""
        q = self.proposal
        if not isinstance(q, Distribution):
            raise BatchConfigError(f"proposal = {q!r}: expected a table with dist = ... and its parameters")
        shown = f"proposal = {{ {', '.join(f'{k} = {toml_value(v)}' for k, v in q.to_dict().items())} }}"
        if self.kind == "fixed":
            raise BatchConfigError(f"{shown}: a fixed field is not sampled; it takes no proposal")
        if q.proposal is not None:
            raise BatchConfigError(f"{shown}: a proposal takes no proposal of its own")
        if self.kind == "choice":
            if q.kind != "choice":
                raise BatchConfigError(
                    f"{shown}: the nominal is a choice; the proposal must be a choice of (at least) the same values"
                )
            missing = [v for v in self.support() if q._choice_logp(v) == -math.inf]
            if missing:
                raise BatchConfigError(
                    f"{shown}: it never draws {', '.join(map(repr, missing))}, which the nominal "
                    "choice draws with probability > 0 (those samples would be missing: a "
                    "biased estimate); give every such value a probability > 0"
                )
            return
        if q.kind not in CONTINUOUS:
            raise BatchConfigError(
                f"{shown}: the nominal {self.kind} is continuous; the proposal must be one of "
                f"{', '.join(map(repr, CONTINUOUS))}"
            )
        a, b = self.support()
        c, d = q.support()
        if c > a or d < b:
            raise BatchConfigError(
                f"{shown}: its support [{c:g}, {d:g}] does not cover the nominal {self.kind}'s "
                f"support [{a:g}, {b:g}] (values where the nominal density is > 0 would never "
                f"be drawn: a biased estimate); expected low <= {a:g} and high >= {b:g}"
            )

    def _check_bounds(self) -> None:
        if self.low is not None and self.high is not None and not self.low < self.high:
            raise BatchConfigError(f"high = {self.high:g}: expected > low = {self.low:g}")

    def _check_uniform(self) -> None:
        self._check_bounds()

    def _check_normal(self) -> None:
        if not self.std > 0:
            raise BatchConfigError(f"std = {self.std:g}: expected > 0")
        self._check_bounds()
        self._set_truncation(self.mean, self.std, self.low, self.high)

    def _check_lognormal(self) -> None:
        if not self.sigma > 0:
            raise BatchConfigError(f"sigma = {self.sigma:g}: expected > 0")
        if self.low is not None and self.low < 0:
            raise BatchConfigError(f"low = {self.low:g}: expected >= 0 (a lognormal value is positive)")
        self._check_bounds()
        lo = None if self.low is None or self.low == 0 else math.log(self.low)
        hi = None if self.high is None else math.log(self.high)
        self._set_truncation(self.mu, self.sigma, lo, hi)

    def _set_truncation(self, mean, std, lo, hi) -> None:
        """Keep the standard normal CDF at the (log) truncation bounds, and check the mass."""
        from scipy.special import ndtr

        a = -math.inf if lo is None else (lo - mean) / std
        b = math.inf if hi is None else (hi - mean) / std
        # in the upper tail work with the mirror image, where the CDF values are precise
        flip = a > 0
        ca, cb = (float(ndtr(-b)), float(ndtr(-a))) if flip else (float(ndtr(a)), float(ndtr(b)))
        if not cb - ca > 1e-12:
            raise BatchConfigError(
                f"low = {self.low!r}, high = {self.high!r}: the truncation interval holds "
                f"no probability (it is {min(abs(a), abs(b)):.3g} standard deviations "
                f"from the {'mean' if self.kind == 'normal' else 'median'}); expected a "
                "range that overlaps the distribution"
            )
        object.__setattr__(self, "_cdf", (ca, cb, flip))

    def _check_choice(self) -> None:
        vals = self.values
        if not isinstance(vals, (list, tuple)) or not vals:
            raise BatchConfigError(f"values = {shown_value(vals)}: expected a non-empty list")
        for v in vals:
            if not isinstance(v, (str, int, float, bool)) or (isinstance(v, float) and not math.isfinite(v)):
                raise BatchConfigError(f"values = {list(vals)!r}: {v!r} is not a string, finite number or boolean")
        object.__setattr__(self, "values", tuple(plain_value(v) for v in vals))
        p = self.p
        if p is None:
            probs = [1.0 / len(vals)] * len(vals)
        else:
            if not isinstance(p, (list, tuple)) or len(p) != len(vals):
                raise BatchConfigError(
                    f"p = {shown_value(p)}: expected a list of {len(vals)} probabilities, one per value"
                )
            for x in p:
                if not is_number(x) or not math.isfinite(x) or x < 0:
                    raise BatchConfigError(f"p = {list(p)!r}: {x!r} is not a probability: expected numbers >= 0")
            total = math.fsum(p)
            if abs(total - 1.0) > 1e-9:
                raise BatchConfigError(f"p = {list(p)!r}: the probabilities sum to {total!r}: expected 1 (within 1e-9)")
            probs = [float(x) for x in p]
            object.__setattr__(self, "p", tuple(probs))
        cum = list(itertools.accumulate(probs))
        object.__setattr__(self, "_cum", tuple(c / cum[-1] for c in cum))

    def _check_fixed(self) -> None:
        v = self.value
        if not isinstance(v, (str, int, float, bool)) or (isinstance(v, float) and not math.isfinite(v)):
            raise BatchConfigError(f"value = {v!r}: expected a string, finite number or boolean")
        object.__setattr__(self, "value", plain_value(v))

    # -- sampling -------------------------------------------------------------------
    def _truncated_normal_ppf(self, u: float, mean: float, std: float) -> float:
        from scipy.special import ndtri

        ca, cb, flip = self._cdf
        u = min(max(u, U_EPS), 1.0 - U_EPS)  # an unbounded side ends at about 8.2 sigma, not at inf
        if flip:
            z = -float(ndtri(cb - u * (cb - ca)))
        else:
            z = float(ndtri(ca + u * (cb - ca)))
        return mean + std * z

    def ppf(self, u: float):
        """The value at the uniform number ``u`` in [0, 1): the inverse CDF.

        uniform, normal and lognormal give a float (within [low, high] where given;
        normal and lognormal are evaluated at u clipped to [2**-53, 1 - 2**-53], so an
        unbounded side ends about 8.2 standard deviations out, not at inf); choice the first
        value whose cumulative probability exceeds ``u``; fixed its value (``u`` ignored).
        """
        k = self.kind
        if k == "fixed":
            return self.value
        u = float(u)
        if k == "uniform":
            return min(self.low + u * (self.high - self.low), self.high)
        if k == "choice":
            i = min(bisect.bisect_right(self._cum, u), len(self.values) - 1)
            return self.values[i]
        if k == "normal":
            x = self._truncated_normal_ppf(u, self.mean, self.std)
        else:
            x = math.exp(self._truncated_normal_ppf(u, self.mu, self.sigma))
        if self.low is not None:
            x = max(x, self.low)
        if self.high is not None:
            x = min(x, self.high)
        return x

    def support(self) -> list:
        """The extreme values it can produce (to validate against): [low, high] for a
        numeric kind (-inf / inf where unbounded, 0 for an untruncated lognormal's low
        end), every value of nonzero probability for choice, [value] for fixed."""
        k = self.kind
        if k == "fixed":
            return [self.value]
        if k == "choice":
            probs = self.p or (1.0,) * len(self.values)
            return [v for v, q in zip(self.values, probs) if q > 0]
        if k == "uniform":
            return [self.low, self.high]
        low_default = -math.inf if k == "normal" else 0.0
        return [low_default if self.low is None else self.low, math.inf if self.high is None else self.high]

    def median(self):
        """The value at u = 0.5 (the others' value when one field is checked at its extremes)."""
        return self.ppf(0.5)

    # -- densities, for importance sampling ---------------------------------------------
    @property
    def sampler(self) -> "Distribution":
        """The distribution the values are drawn from: the proposal if there is one, else itself."""
        return self.proposal if self.proposal is not None else self

    def _choice_logp(self, v) -> float:
        probs = self.p or (1.0 / len(self.values),) * len(self.values)
        key = (isinstance(v, bool), v)
        total = math.fsum(q for x, q in zip(self.values, probs) if (isinstance(x, bool), x) == key)
        return math.log(total) if total > 0 else -math.inf

    def logpdf(self, x) -> float:
        """The log density at ``x`` (continuous kinds; truncated ones normalised over [low, high]),
        the log probability of ``x`` (choice), 0 or -inf (fixed); -inf outside the support."""
        k = self.kind
        if k == "fixed":
            return 0.0 if x == self.value else -math.inf
        if k == "choice":
            return self._choice_logp(x)
        x = float(x)
        if (self.low is not None and x < self.low) or (self.high is not None and x > self.high):
            return -math.inf
        if k == "uniform":
            return -math.log(self.high - self.low)
        ca, cb, _ = self._cdf
        log_mass = math.log(cb - ca)
        if k == "normal":
            z = (x - self.mean) / self.std
            return -0.5 * z * z - math.log(self.std) - _LOG_SQRT_2PI - log_mass
        if x <= 0.0:
            return -math.inf
        lx = math.log(x)
        z = (lx - self.mu) / self.sigma
        return -0.5 * z * z - math.log(self.sigma) - lx - _LOG_SQRT_2PI - log_mass

    def log_weight(self, x) -> float:
        """log f(x) - log q(x): the log importance weight of a value ``x`` drawn from the proposal
        (0 without a proposal; -inf where the nominal density is 0)."""
        if self.proposal is None:
            return 0.0
        lf = self.logpdf(x)
        return lf if lf == -math.inf else lf - self.proposal.logpdf(x)

    def to_dict(self) -> dict:
        """Its table in a batch file: ``dist`` and the given parameters."""
        out: dict[str, Any] = {"dist": self.kind}
        required, optional = DISTRIBUTIONS[self.kind]
        for name in required + optional:
            v = getattr(self, name)
            if v is not None:
                out[name] = list(v) if isinstance(v, tuple) else v
        if self.proposal is not None:
            out["proposal"] = self.proposal.to_dict()
        return out

    @classmethod
    def from_dict(cls, table: dict) -> "Distribution":
        """A distribution from its table in a batch file (``dist`` plus parameters)."""
        if not isinstance(table, dict):
            raise BatchConfigError(f" = {table!r}: expected a table with dist = ... and its parameters")
        if "dist" not in table:
            raise BatchConfigError(f".dist is required: one of {', '.join(map(repr, DISTRIBUTIONS))}")
        kind = table["dist"]
        if kind not in DISTRIBUTIONS:
            raise BatchConfigError(f".dist = {kind!r}: allowed {', '.join(map(repr, DISTRIBUTIONS))}")
        required, optional = DISTRIBUTIONS[kind]
        unknown = sorted(set(table) - {"dist", "proposal", *required, *optional})
        if unknown:
            raise BatchConfigError(
                f": unknown key(s) {', '.join(unknown)} for dist = {kind!r}; "
                f"allowed: dist, {', '.join(required + optional)}, proposal"
            )
        kwargs = {k: v for k, v in table.items() if k not in ("dist", "proposal")}
        if "proposal" in table:
            try:
                kwargs["proposal"] = cls.from_dict(table["proposal"])
            except BatchConfigError as exc:
                raise BatchConfigError(f".proposal{exc}") from None
        for k in ("values", "p"):
            if isinstance(kwargs.get(k), list):
                kwargs[k] = tuple(kwargs[k])
        try:
            return cls(kind, **kwargs)
        except BatchConfigError as exc:
            raise BatchConfigError(f".{exc}") from None
