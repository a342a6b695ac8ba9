"""The batch definition file of ``aeb-cosim batch``: what to sample, how, and its checks.

A batch is one base scenario, a few of its fields drawn from distributions (:class:`Distribution`:
uniform, normal, lognormal, choice, fixed; optionally an importance-sampling ``proposal``), ``n``
samples of them, and the controllers that each run every sample on the same resolved scenario
with the same seed (common random numbers). This module reads and validates the file
(:func:`load_batch_config`, :func:`batch_config_from_dict`: every error a
:class:`BatchConfigError` naming the key, the value and what is allowed) and makes the samples
(``random``, ``sobol`` or ``lhs``; a sample depends only on (seed, sample_id), and n for lhs);
it runs nothing (:mod:`cosim.batch` schedules, :mod:`cosim.batch.chunk_runner` runs).

See docs/batches.md (the file's layout, the distributions, derived fields, sampling and
reproducibility, the checks) and docs/rare-events.md (proposals and weights).
"""

from __future__ import annotations

import itertools
import math
import sys
import warnings
from dataclasses import dataclass, field
from dataclasses import fields as dc_fields
from pathlib import Path
from typing import Any, Iterable

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from aeb.params import CONTROLLERS
from cosim.batch.distributions import DISTRIBUTIONS, LOG_WEIGHT_MAX, Distribution, plain_value, toml_value
from cosim.batch.errors import BatchConfigError
from cosim.scenario import (
    KMH,
    NAME_PATTERN,
    SECTIONS,
    HardBrakingSpec,
    LeadSegment,
    LeadSpec,
    Scenario,
    ScenarioError,
    TrafficSpec,
    load_scenario,
    parse_set_value,
    scenario_from_dict,
    scenario_to_dict,
    set_dotted,
)

__all__ = [
    "BatchConfig",
    "BatchConfigError",
    "CONTROLLERS",
    "DERIVED_FIELDS",
    "DISTRIBUTIONS",
    "Distribution",
    "METHODS",
    "Sample",
    "batch_config_from_dict",
    "load_batch_config",
]

#: The ways of placing the samples in the unit cube.
METHODS = ("random", "sobol", "lhs")
#: Derived fields: name -> (the field it sets, what it is).
DERIVED_FIELDS = {
    "lead.time_headway_s": ("lead.gap_m", "lead.gap_m = time headway x ego speed [m/s]"),
    "lead.speed_offset_kmh": ("lead.speed_kmh", "lead.speed_kmh = ego_speed_kmh + offset"),
}
N_MIN, N_MAX = 1, 10_000_000
SEED_MAX = 2**63 - 1
#: Latin hypercube designs are held in memory (n x d floats): at most this many samples.
LHS_MAX_N = 1_000_000
#: Corner check: all combinations of the support extremes up to this many, else all-low/all-high.
MAX_CORNERS = 1024
#: load_batch_config builds every sample up to this n, else the first CHECK_FIRST.
CHECK_ALL_MAX_N = 100_000
CHECK_FIRST = 1000
#: Scenario fields the batch owns: neither set nor sampled.
RESERVED = ("name", "seed", "controller")
#: spawn_key of the Sobol' scrambling and of the LHS design (above any sample id).
SOBOL_KEY, LHS_KEY = 2**32, 2**32 + 1

TOP_KEYS = ("name", "base", "controllers", "n", "seed", "method", "set", "fields", "accelerate")


# -- samples ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Sample:
    """One sample of a batch.

    Attributes
    ----------
    sample_id : int
        Its index, 0 .. n - 1.
    values : dict
        Dotted field name -> the value drawn (plain float, int, str or bool), every
        field of the batch including the fixed ones, in the file's order.
    scenario : Scenario
        The base scenario with the values applied, named ``<base name>-<sample_id>``,
        with the derived seed. Every controller runs this same scenario.
    weight : float
        The importance weight prod_f f_nominal(x_f) / q_proposal(x_f) over the fields
        with a proposal (1.0 without any): the row's ``weight`` column.
    """

    sample_id: int
    values: dict
    scenario: Scenario
    weight: float = 1.0


def _copy(v):
    """A copy of a scenario dict's nested dicts and lists (the leaves are immutable)."""
    if isinstance(v, dict):
        return {k: _copy(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copy(x) for x in v]
    return v


def scenario_seed(seed: int, sample_id: int) -> int:
    """The scenario seed of sample ``sample_id``: in [0, 2**31 - 1], from
    ``SeedSequence(seed, spawn_key=(sample_id,)).generate_state`` (not the u stream)."""
    state = np.random.SeedSequence(seed, spawn_key=(sample_id,)).generate_state(1, np.uint32)
    return int(state[0]) >> 1


def _qmc_engine(cls, d: int, key: int, seed: int, **kw):
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,)))
    try:
        return cls(d, rng=rng, **kw)
    except TypeError:  # pragma: no cover - scipy < 1.15
        return cls(d, seed=rng, **kw)


def _flatten(table: dict, prefix: str = "") -> dict:
    """A nested table as dotted keys -> values (``[set.lead]`` gap_m -> "lead.gap_m")."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _field_meta(path: str):
    """The ``num``/``choice`` metadata of a dotted scenario field: empty for a field without
    (``traffic.lane_changes``), None for a name the scenario does not have."""
    cls, parts = Scenario, path.split(".")
    for i, p in enumerate(parts):
        fmap = {f.name: f for f in dc_fields(cls)}
        if p not in fmap:
            return None
        if i == len(parts) - 1:
            return fmap[p].metadata
        if cls is Scenario and p in SECTIONS:
            cls = SECTIONS[p]
        elif cls is TrafficSpec and p == "hard_braking":
            cls = HardBrakingSpec
        elif cls is LeadSpec and p == "segments" and i + 1 < len(parts) and parts[i + 1].isdigit():
            return _field_meta_segment(parts[i + 2 :])
        else:
            return None
    return None


def _field_meta_segment(rest):
    if len(rest) != 1:
        return None
    fmap = {f.name: f for f in dc_fields(LeadSegment)}
    return fmap[rest[0]].metadata if rest[0] in fmap else None


@dataclass(frozen=True)
class BatchConfig:
    """A validated batch definition (see the module docstring for the file layout).

    Attributes
    ----------
    name : str
        The batch's name (it names the output).
    base : str
        The base scenario: a preset name, or the scenario file's absolute path.
    controllers : tuple of str
        The controllers every sample runs (from :data:`CONTROLLERS`).
    n, seed : int
        Number of samples and the batch seed.
    method : str
        "random", "sobol" or "lhs".
    fields : dict of str to Distribution
        Sampled fields in dimension order (the fixed ones take no dimension).
    base_overrides : tuple of str
        The ``[set]`` table as ``key=value`` strings applied to the base (as ``--set``).

    Build one with :func:`load_batch_config` or :func:`batch_config_from_dict`, which
    validate it; constructed directly it is checked only when samples are made. Not
    safe to share between threads (it keeps a Sobol' engine).
    """

    name: str
    base: str
    controllers: tuple[str, ...]
    n: int
    seed: int
    method: str
    fields: dict
    base_overrides: tuple[str, ...] = ()
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    # pickling: keep the base (a remote worker may not see its file), drop the engines
    def __getstate__(self):
        state = {f.name: getattr(self, f.name) for f in dc_fields(self)}
        state["_cache"] = {k: v for k, v in self._cache.items() if k == "base"}
        return state

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)

    # -- the base -----------------------------------------------------------------------
    def base_scenario(self) -> Scenario:
        """The base scenario with ``[set]`` applied (loaded once)."""
        return self._base()[0]

    def _base(self):
        if "base" not in self._cache:
            sc = load_scenario(self.base, list(self.base_overrides))
            self._cache["base"] = (sc, scenario_to_dict(sc))
        return self._cache["base"]

    @property
    def dims(self) -> list[str]:
        """The non-fixed fields, in dimension order."""
        return [k for k, d in self.fields.items() if d.kind != "fixed"]

    def sampled_columns(self) -> list[str]:
        """The dotted names of all fields, non-fixed and fixed: the value columns of a row."""
        return list(self.fields)

    # -- unit cube ----------------------------------------------------------------------
    def _check_ids(self, ids) -> list[int]:
        out = []
        for i in ids:
            if isinstance(i, bool):
                raise ValueError(f"sample id {i!r}: expected an integer in [0, {self.n - 1}]")
            try:
                k = int(i.__index__())
            except AttributeError:
                raise ValueError(f"sample id {i!r}: expected an integer in [0, {self.n - 1}]") from None
            if not 0 <= k < self.n:
                raise ValueError(f"sample id {k}: expected an integer in [0, {self.n - 1}] (n = {self.n})")
            out.append(k)
        return out

    def _unit(self, ids: list[int]) -> np.ndarray:
        """The points u (len(ids) x d) of the samples ``ids``."""
        d = len(self.dims)
        if d == 0 or not ids:
            return np.zeros((len(ids), d))
        if self.method == "random":
            return np.array(
                [np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(i, 0))).random(d) for i in ids]
            )
        if self.method == "lhs":
            if "lhs" not in self._cache:
                from scipy.stats import qmc

                self._cache["lhs"] = _qmc_engine(qmc.LatinHypercube, d, LHS_KEY, self.seed).random(self.n)
            return self._cache["lhs"][ids]
        return self._sobol(ids, d)

    def _sobol(self, ids: list[int], d: int) -> np.ndarray:
        from scipy.stats import qmc

        if "sobol" not in self._cache:
            self._cache["sobol"] = _qmc_engine(qmc.Sobol, d, SOBOL_KEY, self.seed, scramble=True)
        eng = self._cache["sobol"]
        order = sorted(range(len(ids)), key=ids.__getitem__)
        out = np.empty((len(ids), d))
        j = 0
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties.*")
            while j < len(order):
                start = ids[order[j]]
                end = j
                while end + 1 < len(order) and ids[order[end + 1]] in (ids[order[end]], ids[order[end]] + 1):
                    end += 1
                stop = ids[order[end]] + 1
                if start < eng.num_generated:
                    eng.reset()
                if start > eng.num_generated:  # (fast_forward(0) raises)
                    eng.fast_forward(start - eng.num_generated)
                block = eng.random(stop - start)
                for t in range(j, end + 1):
                    out[order[t]] = block[ids[order[t]] - start]
                j = end + 1
        return out

    # -- building -----------------------------------------------------------------------
    def values_at(self, u) -> dict:
        """The field values at the unit-cube point ``u`` (one number per non-fixed field)."""
        out, j = {}, 0
        for name, dist in self.fields.items():
            if dist.kind == "fixed":
                out[name] = dist.value
            else:
                out[name] = plain_value(dist.sampler.ppf(u[j]))  # drawn from the proposal where given
                j += 1
        return out

    def without_proposals(self) -> "BatchConfig":
        """The same batch drawn from the nominal distributions (plain Monte Carlo; every weight 1)."""
        from dataclasses import replace

        return replace(self, fields={k: replace(d, proposal=None) for k, d in self.fields.items()})

    @property
    def has_proposals(self) -> bool:
        """Whether any field is drawn from a proposal (importance sampling)."""
        return any(d.proposal is not None for d in self.fields.values())

    def log_weight(self, values: dict) -> float:
        """The sum over the fields of log f_nominal(x) - log q_proposal(x) at ``values`` (0 without proposals)."""
        return math.fsum(d.log_weight(values[k]) for k, d in self.fields.items() if d.proposal is not None)

    def weight_of(self, values: dict) -> float:
        """The importance weight of ``values``: exp(:meth:`log_weight`), finite (BatchConfigError if not)."""
        lw = self.log_weight(values)
        if not lw <= LOG_WEIGHT_MAX:  # (nan too)
            worst = max(
                (k for k, d in self.fields.items() if d.proposal is not None),
                key=lambda k: self.fields[k].log_weight(values[k]),
            )
            raise BatchConfigError(
                f'fields."{worst}": the importance weight f/q at {worst} = {values[worst]!r} '
                f"is exp({lw:.4g}), not finite: the proposal's tail is far lighter than the "
                "nominal's there; widen the proposal"
            )
        return math.exp(lw)

    def _data(self, values: dict) -> dict:
        """The base scenario dict with ``values`` applied (plain fields, then derived)."""
        data = _copy(self._base()[1])
        for name, v in values.items():
            if name not in DERIVED_FIELDS:
                set_dotted(data, name, v, where=f'fields."{name}" = {v!r}')
        ego_kmh = data.get("ego_speed_kmh", Scenario.ego_speed_kmh)
        for name, v in values.items():
            if name == "lead.time_headway_s":
                set_dotted(data, "lead.gap_m", v * ego_kmh * KMH, where=f'fields."{name}" = {v!r}')
            elif name == "lead.speed_offset_kmh":
                set_dotted(data, "lead.speed_kmh", ego_kmh + v, where=f'fields."{name}" = {v!r}')
        return data

    def scenario_for(self, values: dict, sample_id: int) -> Scenario:
        """The scenario of sample ``sample_id`` with the field ``values`` (raises ScenarioError)."""
        data = self._data(values)
        base_name = self._base()[0].name
        suffix = f"-{sample_id}"
        data["name"] = base_name[: 100 - len(suffix)] + suffix
        data["seed"] = scenario_seed(self.seed, sample_id)
        return scenario_from_dict(data)

    def _make(self, sample_id: int, u) -> Sample:
        values = self.values_at(u)
        try:
            sc = self.scenario_for(values, sample_id)
            weight = self.weight_of(values)
        except ScenarioError as exc:
            shown = ", ".join(f"{k} = {v!r}" for k, v in values.items())
            raise BatchConfigError(f"{self.name}: sample {sample_id} ({shown}): {exc}") from None
        return Sample(sample_id, values, sc, weight)

    def sample(self, sample_id: int) -> Sample:
        """Sample ``sample_id`` (0 .. n - 1); the same whether made alone or in :meth:`samples`."""
        ids = self._check_ids([sample_id])
        return self._make(ids[0], self._unit(ids)[0])

    def unit_points(self, ids: Iterable[int]) -> np.ndarray:
        """The unit-cube points (len(ids) x d) the samples ``ids`` are made from (see :meth:`samples`)."""
        return self._unit(self._check_ids(ids))

    def samples(self, ids: Iterable[int] | None = None, unit: np.ndarray | None = None) -> list[Sample]:
        """The samples ``ids`` (default all, ``range(n)``), in that order.

        ``unit``: their :meth:`unit_points` if already computed (a batch's parent process
        sends them with each chunk, so that a worker skips the quasi-random generator and the
        import of ``scipy.stats``, 0.5 s of its start); the samples are the same.
        """
        ids = self._check_ids(range(self.n) if ids is None else ids)
        u = self._unit(ids) if unit is None else np.asarray(unit, dtype=float).reshape(len(ids), len(self.dims))
        return [self._make(i, u[k]) for k, i in enumerate(ids)]

    def to_dict(self) -> dict:
        """The batch as plain data (TOML-writable) that :func:`batch_config_from_dict` reads back equal."""
        out: dict[str, Any] = {
            "name": self.name,
            "base": self.base,
            "controllers": list(self.controllers),
            "n": self.n,
            "seed": self.seed,
            "method": self.method,
        }
        if self.base_overrides:
            out["set"] = {k: parse_set_value(v) for k, v in (o.split("=", 1) for o in self.base_overrides)}
        out["fields"] = {k: d.to_dict() for k, d in self.fields.items()}
        return out


# -- reading and checking -----------------------------------------------------------------
def _int_in(key: str, v, lo: int, hi: int, how: str = "") -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise BatchConfigError(f"{key} = {v!r}{how}: expected an integer in [{lo}, {hi}]")
    return int(v)


def _resolve_base(base, base_dir: Path | None) -> str:
    from cosim.presets import preset_names, preset_path

    if not isinstance(base, str) or not base:
        raise BatchConfigError(f"base = {base!r}: expected a preset name or a scenario file path")
    p = Path(base)
    if not p.is_absolute():
        p = (base_dir or Path.cwd()) / p
    if p.is_file():
        return str(p.resolve())
    name = base[:-5] if base.endswith(".toml") else base
    if preset_path(name) is not None:  # "ccrb" or "ccrb.toml", as load_scenario takes them
        return name
    raise BatchConfigError(
        f"base = {base!r}: no scenario file {str(p)!r} and no preset of that name; presets: {', '.join(preset_names())}"
    )


def _parse_fields(table) -> dict:
    if not isinstance(table, dict):
        raise BatchConfigError(f"fields = {table!r}: expected a table of field = {{ dist = ... }}")
    flat: dict[str, Any] = {}

    def walk(t: dict, prefix: str) -> None:
        for k, v in t.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict) and "dist" not in v and v and all(isinstance(x, dict) for x in v.values()):
                walk(v, name + ".")  # [fields.lead.gap_m] unquoted: a namespace
            else:
                flat[name] = v

    walk(table, "")
    out = {}
    for name, t in flat.items():
        where = f'fields."{name}"'
        if name in RESERVED:
            raise BatchConfigError(
                f"{where}: the batch owns the scenario's {name} (sample name <base>-<id>, "
                "seed derived from the batch seed, controllers = [...]); it cannot be sampled"
            )
        try:
            out[name] = Distribution.from_dict(t)
        except BatchConfigError as exc:
            raise BatchConfigError(f"{where}{exc}") from None
    for name, (target, _) in DERIVED_FIELDS.items():
        if name in out and target in out:
            raise BatchConfigError(f'fields."{name}" and fields."{target}" both set {target}; sample one of them')
    return out


def _parse_set(table) -> tuple[str, ...]:
    if not isinstance(table, dict):
        raise BatchConfigError(f"set = {table!r}: expected a table of scenario fields (as --set key=value)")
    out = []
    for key, v in _flatten(table).items():
        if key in RESERVED:
            raise BatchConfigError(
                f'set."{key}": the batch owns the scenario\'s {key} (sample name <base>-<id>, '
                "seed derived from the batch seed, controllers = [...]); remove it"
            )
        if key in DERIVED_FIELDS:
            raise BatchConfigError(f'set."{key}": a derived field can only be sampled (or fixed) in [fields]')
        try:
            out.append(f"{key}={toml_value(v)}")
        except BatchConfigError as exc:
            raise BatchConfigError(f'set."{key}" = {exc}') from None
    return tuple(out)


def _check_fields(cfg: BatchConfig) -> None:
    """Each field against the base, then the extremes of the supports (module docstring)."""
    base_sc, base_data = cfg._base()
    # what is drawn: each field's proposal where it has one (its support covers the nominal's)
    medians = {k: plain_value(d.sampler.median()) for k, d in cfg.fields.items()}
    # 1. each field: its section exists, its name is known, a value applies
    for name, dist in cfg.fields.items():
        where = f'fields."{name}"'
        section = name.split(".")[0]
        if name == "lead.time_headway_s" and base_sc.lead is None:
            alt = "; for an NCAP base sample ncap.headway_m (the CCRb gap) directly" if base_sc.ncap else ""
            raise BatchConfigError(f"{where}: the base scenario has no [lead] (time headway sets lead.gap_m){alt}")
        if section in ("lead", "ncap", "traffic") and getattr(base_sc, section) is None:
            raise BatchConfigError(
                f"{where}: the base scenario {base_sc.name!r} has no [{section}]; "
                f"sample a field it has, or create [{section}] with [set]"
            )
        if name in DERIVED_FIELDS:
            continue
        try:  # the path: sections, list indices (values are checked below)
            set_dotted(_copy(base_data), name, medians[name], where=where)
        except ScenarioError as exc:
            raise BatchConfigError(str(exc)) from None
        meta = _field_meta(name)
        if meta is None:  # a name the scenario does not have: the scenario layer's message
            try:
                cfg.scenario_for({name: medians[name]}, 0)
            except ScenarioError as exc:
                raise BatchConfigError(
                    f"{where}: the base scenario {base_sc.name!r} has no such field: {exc}"
                ) from None
        elif meta.get("kind") == "int" and dist.kind in ("uniform", "normal", "lognormal"):
            raise BatchConfigError(
                f"{where}: {dist.kind} gives fractional values but {name} is an integer; "
                'use dist = "choice" (or "fixed") with integer values'
            )
    # 2. each field at each extreme, the others at their medians
    for name, dist in cfg.fields.items():
        meta = None if name in DERIVED_FIELDS else _field_meta(name)
        if dist.proposal is not None:  # the weight is finite at the extremes of both (where f > 0)
            if dist.kind == "choice":
                ends = dist.support()
            else:
                ends = [d.ppf(u) for d in (dist, dist.sampler) for u in (0.0, 1.0)]
            for v in ends:
                lw = dist.log_weight(plain_value(v))
                if not lw <= LOG_WEIGHT_MAX:
                    raise BatchConfigError(
                        f'fields."{name}": the importance weight f/q at {name} = {v!r} (an '
                        f"extreme of the nominal or the proposal) is exp({lw:.4g}), not finite: "
                        "the proposal has practically no probability where the nominal has "
                        "(its tail is far lighter); widen the proposal"
                    )
        for v in dist.sampler.support():
            try:
                cfg.scenario_for({**medians, name: v}, 0)
            except ScenarioError as exc:
                kind = f"the proposal {dist.sampler.kind}" if dist.proposal is not None else dist.kind
                if isinstance(v, float) and math.isinf(v):
                    side, bound = ("below", "lo") if v < 0 else ("above", "hi")
                    limit = f" {meta[bound]:g}" if meta and meta.get(bound) is not None else " any bound"
                    raise BatchConfigError(
                        f'fields."{name}": {kind} on {name} can produce values {side}{limit}; '
                        f"give low/high to truncate ({exc})"
                    ) from None
                which = "one of its values" if dist.sampler.kind == "choice" else "an extreme of its support"
                raise BatchConfigError(
                    f'fields."{name}": {kind} on {name} can produce {v!r} ({which}, '
                    f"the other fields at their medians): {exc}"
                ) from None
    # 3. the corners of all supports together
    names = list(cfg.fields)
    supports = [cfg.fields[k].sampler.support() for k in names]
    if math.prod(len(s) for s in supports) <= MAX_CORNERS:
        corners = itertools.product(*supports)
        what = "a corner of the fields' supports"
    else:
        corners = [[s[0] for s in supports], [s[-1] for s in supports]]
        what = "the fields all at the low / all at the high end of their supports"
    for corner in corners:
        values = dict(zip(names, (plain_value(c) for c in corner)))
        try:
            cfg.scenario_for(values, 0)
        except ScenarioError as exc:
            shown = ", ".join(f"{k} = {v!r}" for k, v in values.items())
            raise BatchConfigError(f"fields: {what} ({shown}) is no valid scenario: {exc}") from None


def batch_config_from_dict(
    data: dict,
    source: str = "<dict>",
    *,
    base_dir: str | Path | None = None,
    n: int | None = None,
    seed: int | None = None,
    check_fields: bool = True,
) -> BatchConfig:
    """Build and validate a :class:`BatchConfig` from the structure of a batch file.

    Parameters
    ----------
    data : dict
        The file's content (see the module docstring).
    source : str
        What starts every error message (the file's name).
    base_dir : path, optional
        Where a relative ``base`` path is found (default the working folder).
    n, seed : int, optional
        Replace the file's ``n`` / ``seed`` (``--n``, ``--seed``).
    check_fields : bool
        Check each field against the base scenario and the scenarios at the supports' extremes
        (about 1,000 scenarios built for the shipped example, 0.15 s). A batch worker rebuilding
        the configuration its parent checked (:func:`cosim.batch.worker._rebuild`) skips this;
        the table's own structure and the distributions are checked either way.

    Raises
    ------
    BatchConfigError
        For anything invalid, the message starting with ``source``. The samples
        themselves are not built (see :func:`load_batch_config`); the supports' extremes are.
    """
    label = Path(source).name if source != "<dict>" else source
    try:
        if not isinstance(data, dict):
            raise BatchConfigError(f"expected a table, got {data!r}")
        unknown = sorted(set(data) - set(TOP_KEYS))
        if unknown:
            raise BatchConfigError(f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(TOP_KEYS)}")
        for key in ("name", "base", "controllers", "n"):
            if key not in data:
                raise BatchConfigError(f"{key} is required")
        name = data["name"]
        if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
            raise BatchConfigError(
                f"name = {name!r}: expected 1-100 letters, digits, '.', '_' or '-', starting "
                "with a letter or digit (it names the output)"
            )
        ctl = data["controllers"]
        if not isinstance(ctl, (list, tuple)) or not ctl:
            raise BatchConfigError(
                f"controllers = {ctl!r}: expected a non-empty list of {', '.join(map(repr, CONTROLLERS))}"
            )
        for c in ctl:
            if c not in CONTROLLERS:
                raise BatchConfigError(
                    f"controllers = {list(ctl)!r}: {c!r} is not a controller; allowed "
                    f"{', '.join(map(repr, CONTROLLERS))}"
                )
        if len(set(ctl)) != len(ctl):
            raise BatchConfigError(f"controllers = {list(ctl)!r}: each controller once")
        n_value = _int_in("n", data["n"], N_MIN, N_MAX) if n is None else _int_in("n", n, N_MIN, N_MAX, " (--n)")
        seed_raw = data.get("seed", 0)
        seed_value = (
            _int_in("seed", seed_raw, 0, SEED_MAX) if seed is None else _int_in("seed", seed, 0, SEED_MAX, " (--seed)")
        )
        method = data.get("method", "random")
        if method not in METHODS:
            raise BatchConfigError(f"method = {method!r}: allowed {', '.join(map(repr, METHODS))}")
        if method == "lhs" and n_value > LHS_MAX_N:
            raise BatchConfigError(
                f'n = {n_value} with method = "lhs": a Latin hypercube design is held in '
                f'memory, allowed n <= {LHS_MAX_N}; use method = "sobol"'
            )
        base = _resolve_base(data["base"], Path(base_dir) if base_dir is not None else None)
        overrides = _parse_set(data.get("set", {}))
        dists = _parse_fields(data.get("fields", {}))
        cfg = BatchConfig(name, base, tuple(ctl), n_value, seed_value, method, dists, overrides)
        try:
            cfg._base()
        except ScenarioError as exc:
            where = "base with [set]" if overrides else "base"
            raise BatchConfigError(f"{where} = {data['base']!r}: {exc}") from None
        if check_fields:
            _check_fields(cfg)
        return cfg
    except BatchConfigError as exc:
        raise BatchConfigError(f"{label}: {exc}") from None


def check_samples(cfg: BatchConfig, source: str = "<dict>", chunk: int = 10_000) -> int:
    """Build the samples' scenarios (all up to :data:`CHECK_ALL_MAX_N`, else the first
    :data:`CHECK_FIRST`) and return how many; raises BatchConfigError naming a bad one."""
    label = Path(source).name if source != "<dict>" else source
    count = cfg.n if cfg.n <= CHECK_ALL_MAX_N else CHECK_FIRST
    try:
        for start in range(0, count, chunk):
            cfg.samples(range(start, min(count, start + chunk)))
    except BatchConfigError as exc:
        raise BatchConfigError(f"{label}: {str(exc).removeprefix(cfg.name + ': ')}") from None
    return count


def load_batch_config(path: str | Path, n: int | None = None, seed: int | None = None) -> BatchConfig:
    """Read, validate and check a batch file (see the module docstring).

    Parameters
    ----------
    path : path
        The batch TOML file; a relative ``base`` is found beside it.
    n, seed : int, optional
        Replace the file's ``n`` and ``seed`` (``--n``, ``--seed``).

    Returns
    -------
    BatchConfig
        Validated, and every sample's scenario built once (the first 1000 when
        n > 100 000), so that no run starts on an invalid batch.

    Raises
    ------
    BatchConfigError
        Starting with the file's name, naming the key, value and what is allowed.
    """
    path = Path(path)
    try:
        try:
            text_ = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise BatchConfigError(f"not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
        except OSError as exc:
            raise BatchConfigError(f"cannot read the batch file: {exc.strerror or exc}") from None
        try:
            data = tomllib.loads(text_)
        except tomllib.TOMLDecodeError as exc:
            raise BatchConfigError(f"not valid TOML: {exc}") from None
    except BatchConfigError as exc:
        raise BatchConfigError(f"{path.name}: {exc}") from None
    cfg = batch_config_from_dict(data, str(path), base_dir=path.parent, n=n, seed=seed)
    check_samples(cfg, str(path))
    return cfg
