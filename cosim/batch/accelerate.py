"""Accelerated evaluation: a batch that finds its own proposal over the traffic's events and stops
when its estimate is precise enough (a batch file's ``[accelerate]`` table).

The user gives the nominal scenario (its event processes: the traffic's hard braking, cut-ins and
stops, the ``none`` driver's distraction) and the precision wanted. The batch then runs

1. **pilot rounds** (``pilot_rounds``, each of the file's ``n`` samples). Round 1 gives every
   nominal process ``initial_events`` extra events per run near the ego (:mod:`cosim.event_proposal`;
   a boost is capped at ``max_events`` per run: each extra event that does not lead to the event
   divides the weight by about boost / nominal rate, so large boosts degenerate). After each,
   the cross-entropy method (de Boer, Kroese, Mannor & Rubinstein, "A tutorial on the
   cross-entropy method", Ann. Oper. Res. 134:19-67, 2005; for driving, Zhao et al., IEEE T-ITS
   18(3), 2017) refits the proposal: the rows of the target controller are scored (0 for a row
   with the event, else its minimum TTC), the ``elite_fraction`` lowest are the elite (the event
   rows alone once they are as many, or :data:`ELITE_EVENTS`), and each boosted process takes the likelihood-ratio-weighted
   maximum-likelihood fit over the elite: the rate where the boost acts = sum(w N) / sum(w E)
   (events over exposure), the tilted mark's mean (harder braking, shorter cut-in gaps, longer
   distraction) = the weighted mean of the elite's marks; smoothed by ``smoothing``.
2. **the final round**, in steps of ``n`` samples under the last proposal, until the target
   controller's weighted rate (:func:`analysis.importance.weighted_rate`) has a relative
   half-width of at most ``rel_half_width`` at ``confidence`` (NADE and D2RL: 0.3 at 90 %) from at
   least ``min_events`` event rows, or ``max_samples`` final samples have run.

Each round is a batch folder of its own inside the output folder (``pilot-1`` ..., ``final-1``
...), resumable as any batch (Ctrl-C, SIGKILL); the proposals follow from the rows alone, so a
resumed batch finds the same ones. ``accelerate.json`` records the rounds, ``estimate.json`` the
result, ``final.parquet`` the final round's rows (every controller; their ``weight`` is the
exact likelihood ratio). The estimate uses the final round only: unbiased whatever the pilots
found (a poor proposal costs runs, not bias).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from analysis.importance import weighted_rate
from cosim import outputs
from cosim.batch.config import BatchConfig, BatchConfigError, batch_config_from_dict, scenario_seed
from cosim.batch.scheduler import run_batch
from cosim.event_proposal import TiltedUniform
from cosim.scenario import ImportanceSpec, Scenario

STATE_NAME = "accelerate.json"
ESTIMATE_NAME = "estimate.json"
FINAL_NAME = "final.parquet"
#: Event rows enough for the elite to be the event rows alone (fewer: the rows of lowest score).
ELITE_EVENTS = 5
#: Events an accelerated batch can estimate, and the score column that ranks the rows without one.
EVENT_SCORES = {"collision": "min_ttc_s", "cut_in_collision": "min_ttc_s", "follower_collision": "follower_min_ttc_s"}


def _setting(default, lo, hi, meaning, kind=float):
    return {"default": default, "lo": lo, "hi": hi, "meaning": meaning, "kind": kind}


#: The ``[accelerate]`` keys: default, allowed range, meaning (the loader and the docs read this).
SETTINGS: dict[str, dict] = {
    "rel_half_width": _setting(0.3, 0.01, 1.0, "stop when the half-width over the rate is at most this"),
    "confidence": _setting(0.9, 0.5, 0.999, "... at this confidence (NADE, D2RL: 0.3 at 90 %)"),
    "min_events": _setting(10, 1, 100000, "... from at least this many event rows", int),
    "pilot_rounds": _setting(3, 1, 20, "cross-entropy rounds before the final round", int),
    "max_samples": _setting(20000, 1, 10_000_000, "the final round stops after this many samples", int),
    "elite_fraction": _setting(0.1, 0.01, 0.5, "the share of the lowest-scored rows the method fits", float),
    "initial_events": _setting(1.0, 0.01, 10.0, "the first round's boost: this many extra events per run", float),
    "max_events": _setting(3.0, 0.1, 100.0, "a boost adds at most this many events per run", float),
    "smoothing": _setting(0.7, 0.1, 1.0, "new proposal = this x the fit + (1 - this) x the last", float),
}


@dataclass(frozen=True)
class AccelerateSpec:
    """The ``[accelerate]`` table: whose event is estimated and how precisely (:data:`SETTINGS`)."""

    controller: str = "none"
    event: str = "collision"
    rel_half_width: float = 0.3
    confidence: float = 0.9
    min_events: int = 10
    pilot_rounds: int = 3
    max_samples: int = 20000
    elite_fraction: float = 0.1
    initial_events: float = 1.0
    max_events: float = 3.0
    smoothing: float = 0.7


def accelerate_spec_from_dict(table: Any, config: BatchConfig, source: str = "<dict>") -> AccelerateSpec:
    """Check and build the ``[accelerate]`` table (BatchConfigError naming the key and its range)."""
    label = Path(source).name if source != "<dict>" else source
    if not isinstance(table, dict):
        raise BatchConfigError(f"{label}: accelerate = {table!r}: expected a table")
    names = [f.name for f in fields(AccelerateSpec)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise BatchConfigError(f"{label}: accelerate: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(names)}")
    kw: dict[str, Any] = {}
    for key, v in table.items():
        if key == "controller":
            if v not in config.controllers:
                raise BatchConfigError(
                    f"{label}: accelerate.controller = {v!r}: expected one of the batch's controllers "
                    f"({', '.join(config.controllers)})"
                )
        elif key == "event":
            if v not in EVENT_SCORES:
                raise BatchConfigError(f"{label}: accelerate.event = {v!r}: allowed {', '.join(EVENT_SCORES)}")
        else:
            s = SETTINGS[key]
            ok_type = isinstance(v, int) if s["kind"] is int else isinstance(v, (int, float))
            if isinstance(v, bool) or not ok_type or not s["lo"] <= v <= s["hi"]:
                what = "an integer" if s["kind"] is int else "a number"
                raise BatchConfigError(
                    f"{label}: accelerate.{key} = {v!r}: expected {what} in [{s['lo']}, {s['hi']}] ({s['meaning']})"
                )
            v = s["kind"](v)
        kw[key] = v
    spec = AccelerateSpec(**kw)
    if "controller" not in table and "none" not in config.controllers:
        spec = AccelerateSpec(**{**asdict(spec), "controller": config.controllers[0]})
    if not boosted_processes(config.base_scenario(), spec.controller):
        raise BatchConfigError(
            f"{label}: accelerate: the base scenario has no event process to boost (give one of "
            "traffic.hard_braking.rate_per_veh_h, traffic.cut_ins.rate_per_km, traffic.stops.rate_per_km "
            'or, for controller "none", driver.distraction_rate_per_h a rate > 0)'
        )
    return spec


def load_accelerate(path: str | Path, config: BatchConfig) -> AccelerateSpec | None:
    """The ``[accelerate]`` table of the batch file at ``path`` (None without one)."""
    from cosim.batch.config import tomllib

    with open(path, "rb") as f:
        data = tomllib.load(f)
    if "accelerate" not in data:
        return None
    return accelerate_spec_from_dict(data["accelerate"], config, str(path))


# -- the processes and the proposal -----------------------------------------------------------
@dataclass(frozen=True)
class _Process:
    """One boostable event process: its ``[importance]`` keys and what the fit needs of it."""

    name: str  # as in the rows' is_<name>_* columns
    boost_key: str
    per: float  # the boost key's unit per the exposure's (3600 s per h, 1000 m per km)
    in_time: bool  # exposure in time (else in the ego's distance)
    mark_key: str  # the tilt (or, for cut-ins, the gap median) key
    rate: Callable[[Scenario], float]  # the nominal rate where the boost acts, per s or per m
    bounds: Callable[[Scenario], tuple[float, float]]  # the mark's range


PROCESSES = (
    _Process(
        "leader_braking",
        "hard_braking_boost_per_h",
        3600.0,
        True,
        "hard_braking_decel_tilt",
        lambda sc: sc.traffic.hard_braking.rate_per_veh_h / 3600.0 if sc.traffic else 0.0,
        lambda sc: (sc.traffic.hard_braking.decel_min_mps2, sc.traffic.hard_braking.decel_max_mps2),
    ),
    _Process(
        "cut_in",
        "cut_in_boost_per_km",
        1000.0,
        False,
        "cut_in_gap_median_m",
        lambda sc: sc.traffic.cut_ins.rate_per_km / 1000.0 if sc.traffic else 0.0,
        lambda sc: (sc.traffic.cut_ins.gap_min_m, sc.traffic.cut_ins.gap_max_m),
    ),
    _Process(
        "stop",
        "stop_boost_per_km",
        1000.0,
        False,
        "stop_decel_tilt",
        lambda sc: sc.traffic.stops.rate_per_km / 1000.0 if sc.traffic else 0.0,
        lambda sc: (sc.traffic.stops.decel_min_mps2, sc.traffic.stops.decel_max_mps2),
    ),
    _Process(
        "distraction",
        "distraction_boost_per_h",
        3600.0,
        True,
        "distraction_duration_tilt",
        lambda sc: sc.driver.distraction_rate_per_h / 3600.0,
        lambda sc: (sc.driver.distraction_min_s, sc.driver.distraction_max_s),
    ),
)


def boosted_processes(sc: Scenario, controller: str) -> list[_Process]:
    """The processes of ``sc`` with a nominal rate > 0 that matter to ``controller`` (distraction
    only to the ``none`` driver)."""
    out = []
    for p in PROCESSES:
        if p.name == "distraction" and controller != "none":
            continue
        if p.rate(sc) > 0:
            out.append(p)
    return out


def _key_bounds(key: str) -> tuple[float, float]:
    m = {f.name: f.metadata for f in fields(ImportanceSpec)}[key]
    return float(m["lo"]), float(m["hi"])


def run_exposure(sc: Scenario, p: _Process) -> float:
    """A run's exposure to process ``p`` at most: its duration [s], or the distance at the ego's
    set speed (its initial speed without one) over it [m]."""
    if p.in_time:
        return sc.duration_s
    return (sc.ego_set_speed_kmh or sc.ego_speed_kmh) / 3.6 * sc.duration_s


def _cap(sc: Scenario, p: _Process, spec: AccelerateSpec) -> float:
    """The largest boost of ``p`` (in its key's unit): ``max_events`` per run, within the key's range."""
    return min(spec.max_events / run_exposure(sc, p) * p.per, _key_bounds(p.boost_key)[1])


def initial_proposal(sc: Scenario, spec: AccelerateSpec) -> dict[str, float]:
    """Round 1: each process given ``initial_events`` extra events per run, its marks as they are.
    (A boost many times the nominal rate makes the weights degenerate: each extra event that
    does not lead to the event divides the weight by about beta / lambda.)"""
    out: dict[str, float] = {}
    for p in boosted_processes(sc, spec.controller):
        out[p.boost_key] = min(spec.initial_events / run_exposure(sc, p) * p.per, _cap(sc, p, spec))
        if p.name == "cut_in":
            out[p.mark_key] = sc.traffic.cut_ins.gap_median_m
        else:
            out[p.mark_key] = 0.0
    return out


def next_proposal(
    rows: pd.DataFrame, proposal: dict[str, float], sc: Scenario, spec: AccelerateSpec
) -> tuple[dict[str, float], dict]:
    """One cross-entropy step: the proposal fitted to the elite of ``rows`` (the target controller's
    rows of the round run under ``proposal``), and what the step saw (level, elite, events)."""
    score_col = EVENT_SCORES[spec.event]
    hit = rows[spec.event].astype(bool).to_numpy()
    score = pd.to_numeric(rows[score_col], errors="coerce").to_numpy(dtype=float)
    score = np.where(hit, 0.0, np.where(np.isfinite(score), score, np.inf))
    w = rows["weight"].to_numpy(dtype=float)
    n = len(rows)
    info = {"rows": n, "events": int(hit.sum())}
    if n == 0:
        return dict(proposal), {**info, "level": math.inf, "elite": 0}
    # the elite: the rows with the event once there are elite_fraction of them, or ELITE_EVENTS (a
    # handful of real events is a better guide than rows that only came near one), else the lowest scores
    enough = hit.mean() >= spec.elite_fraction or hit.sum() >= ELITE_EVENTS
    level = 0.0 if enough else float(np.quantile(score, spec.elite_fraction))
    info["level"] = level
    if not math.isfinite(level):  # nothing near an event: boost harder
        info["elite"] = 0
        grown = dict(proposal)
        for p in boosted_processes(sc, spec.controller):
            grown[p.boost_key] = min(2.0 * proposal.get(p.boost_key, 0.0), _cap(sc, p, spec))
        return grown, info
    elite = score <= level
    info["elite"] = int(elite.sum())
    a = spec.smoothing
    new = dict(proposal)
    for p in boosted_processes(sc, spec.controller):
        lam = p.rate(sc)
        N = rows[f"is_{p.name}_events"].to_numpy(dtype=float)
        E = rows[f"is_{p.name}_exposure"].to_numpy(dtype=float)
        M = rows[f"is_{p.name}_mark_mean"].to_numpy(dtype=float)
        we = float(np.sum((w * E)[elite]))
        if we > 0:
            total = float(np.sum((w * N)[elite])) / we  # the fitted rate where the boost acts
            fitted = min(max(total - lam, 0.0) * p.per, _cap(sc, p, spec))
            new[p.boost_key] = a * fitted + (1 - a) * proposal.get(p.boost_key, 0.0)
        marked = elite & (N > 0) & np.isfinite(M)
        wn = float(np.sum((w * N)[marked]))
        if wn > 0:
            mean = float(np.sum((w * N * M)[marked])) / wn
            m_lo, m_hi = p.bounds(sc)
            if p.name == "cut_in":  # the lognormal's median: the mean log gap
                k_lo, k_hi = _key_bounds(p.mark_key)
                median = min(max(math.exp(mean), m_lo, k_lo), m_hi, k_hi)
                old = proposal.get(p.mark_key, sc.traffic.cut_ins.gap_median_m)
                new[p.mark_key] = math.exp(a * math.log(median) + (1 - a) * math.log(old))
            else:
                k_lo, k_hi = _key_bounds(p.mark_key)
                tilt = min(max(TiltedUniform.fit(m_lo, m_hi, mean).tilt, k_lo), k_hi)
                new[p.mark_key] = a * tilt + (1 - a) * proposal.get(p.mark_key, 0.0)
    return new, info


# -- the rounds --------------------------------------------------------------------------------
def round_config(config: BatchConfig, proposal: dict[str, float], label: str, index: int) -> BatchConfig:
    """The batch of one round: the file's batch with the proposal set, its own seed and name."""
    data = config.to_dict()
    data["set"] = {**data.get("set", {}), **{f"importance.{k}": float(v) for k, v in proposal.items()}}
    data["name"] = f"{config.name}-{label}"
    data["seed"] = scenario_seed(config.seed, 1_000_003 * index + 7)
    return batch_config_from_dict(data, check_fields=False)


def _estimate(rows: pd.DataFrame, spec: AccelerateSpec, controller: str) -> dict:
    r = rows[(rows["controller"] == controller) & (rows["status"] == "ok")]
    if r.empty:
        return {"rate_per_mkm": math.nan, "rel_half_width": math.inf, "runs": 0, "events": 0}
    e = weighted_rate(r[spec.event].astype(float), r["distance_m"] / 1000.0, r["weight"], spec.confidence)
    return {
        "rate_per_mkm": e["rate"] * 1e6,
        "low_per_mkm": e["low"] * 1e6,
        "high_per_mkm": e["high"] * 1e6,
        "rel_half_width": e["rel_half_width"],
        "runs": e["runs"],
        "events": e["events"],
        "simulated_km": e["exposure"],
    }


def _label(est: dict | None, spec: AccelerateSpec) -> str:
    if not est or not est["events"]:
        return ""
    return f"{est['rate_per_mkm']:.3g}/Mkm +-{100 * est['rel_half_width']:.0f}% (goal {100 * spec.rel_half_width:.0f}%)"


def _log(msg: str) -> None:
    print(f"accelerate: {msg}", file=sys.stderr, flush=True)


def run_accelerated(config: BatchConfig, spec: AccelerateSpec, out: Path, *, force: bool = False, **batch_kw) -> dict:
    """Run (or resume) the accelerated batch into ``out``; return the estimate (also in
    ``out/estimate.json``). ``batch_kw`` go to each round's :func:`cosim.batch.run_batch`."""
    out = outputs.check_out_dir(Path(out))
    state_path = out / STATE_NAME
    key = {"config": config.to_dict(), "accelerate": asdict(spec)}
    old: dict = {}
    if state_path.exists():
        try:
            old = json.loads(state_path.read_text())
        except (OSError, ValueError):
            old = {}
        if {k: old.get(k) for k in key} != json.loads(json.dumps(key)) and not force:
            raise outputs.OutputError(
                f"{out} holds another accelerated batch ({STATE_NAME} differs); give another --out, or --force", 2
            )
    if force:
        for p in sorted(out.glob("pilot-*")) + sorted(out.glob("final-*")):
            shutil.rmtree(p)
    sc = config.base_scenario()
    state: dict[str, Any] = {**key, "pilots": [], "final": []}
    before_s = 0.0 if force else float(old.get("wall_time_s", 0.0))  # the time of earlier, interrupted calls
    t0 = time.perf_counter()
    proposal = initial_proposal(sc, spec)
    for r in range(1, spec.pilot_rounds + 1):
        label = f"pilot-{r}"
        s = run_batch(round_config(config, proposal, label, r), out / label, force=force, label=label, **batch_kw)
        rows = s.table[(s.table["controller"] == spec.controller) & (s.table["status"] == "ok")]
        new, info = next_proposal(rows, proposal, sc, spec)
        state["pilots"].append({"round": r, "proposal": proposal, **info})
        _log(
            f"{label} of {spec.pilot_rounds}: {info['events']} {spec.event} row(s) of {info['rows']}, "
            f"level {EVENT_SCORES[spec.event]} <= {info['level']:.3g} ({info['elite']} elite rows); next proposal "
            + ", ".join(f"{k} = {v:.4g}" for k, v in new.items())
        )
        proposal = new
        state["wall_time_s"] = before_s + time.perf_counter() - t0
        outputs.write_json(state_path, state)
    state["proposal"] = proposal
    finals = []
    est: dict | None = None
    k = 0
    while True:
        k += 1
        label = f"final-{k}"
        s = run_batch(
            round_config(config, proposal, label, spec.pilot_rounds + k),
            out / label,
            force=force,
            label=f"{label} {_label(est, spec)}".strip(),
            **batch_kw,
        )
        finals.append(s.table)
        rows = pd.concat(finals, ignore_index=True)
        est = _estimate(rows, spec, spec.controller)
        state["final"].append({"round": k, **est})
        state["wall_time_s"] = before_s + time.perf_counter() - t0
        outputs.write_json(state_path, state)
        _log(
            f"{label}: {spec.controller} {spec.event} {est['rate_per_mkm']:.4g} per million km "
            f"[{est.get('low_per_mkm', math.nan):.4g}, {est.get('high_per_mkm', math.nan):.4g}] at "
            f"{100 * spec.confidence:.0f} %, half-width {100 * est['rel_half_width']:.0f} % of it "
            f"(goal {100 * spec.rel_half_width:.0f} %), {est['events']} event rows in {est['runs']} runs"
        )
        done = est["rel_half_width"] <= spec.rel_half_width and est["events"] >= spec.min_events
        if done or len(rows) // max(len(config.controllers), 1) >= spec.max_samples:
            break
    outputs.write_parquet(out / FINAL_NAME, rows)
    pilots = pd.concat(
        [pd.read_parquet(out / f"pilot-{r}" / "results.parquet") for r in range(1, spec.pilot_rounds + 1)],
        ignore_index=True,
    )
    result = summarize(rows, pilots, spec, config, reached=bool(done), wall_s=state["wall_time_s"])
    outputs.write_json(out / ESTIMATE_NAME, result)
    return result


def summarize(
    final: pd.DataFrame, pilots: pd.DataFrame, spec: AccelerateSpec, config, reached: bool, wall_s: float
) -> dict:
    """The estimate per controller, and what plain Monte Carlo would need for the same precision."""
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + spec.confidence / 2))
    per = {c: _estimate(final, spec, c) for c in config.controllers}
    t = per[spec.controller]
    sim_km = float(
        pd.concat([final, pilots])[lambda d: d["controller"] == spec.controller]["distance_m"].sum() / 1000.0
    )
    rate_per_km = t["rate_per_mkm"] / 1e6
    # plain Monte Carlo: a Poisson count of k events has a relative half-width z / sqrt(k)
    events_needed = (z / spec.rel_half_width) ** 2
    plain_km = events_needed / rate_per_km if rate_per_km > 0 else math.inf
    ok = final[(final["controller"] == spec.controller) & (final["status"] == "ok")]
    km_per_run = float((ok["weight"] * ok["distance_m"]).sum() / max(len(ok), 1) / 1000.0)
    return {
        "controller": spec.controller,
        "event": spec.event,
        "confidence": spec.confidence,
        "goal_rel_half_width": spec.rel_half_width,
        "reached": reached,
        "estimates": per,
        "simulated_km": sim_km,
        "simulated_runs": int(len(ok) + (pilots["controller"] == spec.controller).sum()),
        "plain_mc_km": plain_km,
        "plain_mc_runs": plain_km / km_per_run if km_per_run > 0 else math.inf,
        "km_gain": plain_km / sim_km if sim_km > 0 else math.nan,
        "wall_time_s": wall_s,
    }


def summary_lines(result: dict) -> list[str]:
    """The estimate as the command prints it."""
    c = result["controller"]
    lines = [
        f"{result['event']} per million vehicle-km, {100 * result['confidence']:.0f} % intervals "
        f"(importance-sampled final round; proposal tuned for {c}):"
    ]
    for ctl, e in result["estimates"].items():
        if not e["runs"]:
            continue
        lines.append(
            f"  {ctl:<5} {e['rate_per_mkm']:.4g} [{e.get('low_per_mkm', math.nan):.4g}, "
            f"{e.get('high_per_mkm', math.nan):.4g}]  half-width {100 * e['rel_half_width']:.0f} %  "
            f"({e['events']} event rows, {e['runs']} runs, {e['simulated_km']:.0f} km)"
        )
    goal = f"{100 * result['goal_rel_half_width']:.0f} %"
    lines.append(
        f"{c}: the goal of {goal} was "
        + ("reached" if result["reached"] else "NOT reached (max_samples)")
        + f"; {result['simulated_km']:.0f} km simulated (pilots included) where plain Monte Carlo needs "
        f"{result['plain_mc_km']:.3g} km ({result['plain_mc_runs']:.3g} runs): {result['km_gain']:.3g}x fewer km, "
        f"in {result['wall_time_s'] / 60:.1f} min"
    )
    return lines


__all__ = [
    "AccelerateSpec",
    "accelerate_spec_from_dict",
    "initial_proposal",
    "next_proposal",
    "round_config",
    "run_accelerated",
    "summary_lines",
    "load_accelerate",
]
