"""Run a chunk of batch samples in this process and return one result row per (sample, controller).

This is the worker side of ``aeb-cosim batch`` (:mod:`cosim.batch` schedules chunks on
processes or a Dask cluster; :mod:`cosim.batch.config` makes the samples). Every
controller runs the same sample, i.e. the same resolved scenario with the same seed:
common random numbers, so controller comparisons are paired.

A row holds ``sample_id``, ``controller``, the sampled values (by their dotted field
names), ``weight`` (the sample's importance weight f/q, 1.0 without proposals: see
:mod:`cosim.batch.config`), the outcome columns of :data:`OUTCOME_COLUMNS`, ``status`` ("ok" or "failed")
and ``error`` ("" when ok). A sample that raises becomes a failed row; the others go on.

How: lead-vehicle samples (no traffic, the straight road) run many at a time in one
SUMO, each on its own road (:class:`cosim.batch.shared_roads.SharedRoads`), with the outcome
computed online; the others (traffic) run one sample at a time through
:func:`cosim.run.run_controllers` without a trace: its controllers share the run's start
(SUMO's start, the warm state, every step until their egos first differ), and the
process forks where they part (not with ``traces = "all"``, nor in a process with other
threads, e.g. a Dask worker: there one :func:`cosim.run.run_scenario` per controller).
All give the same outcome as
``aeb-cosim run`` of the sample's scenario (tested). A kept trace comes from re-running
the sample alone with its log (same outcome, so the same run).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Iterator

from cosim.event_proposal import STATS_COLUMNS, empty_stats

#: The outcome columns of a batch row and their dtypes (a failed row has NaN / "" / 0 / False).
OUTCOME_COLUMNS: dict[str, str] = {
    "collision": "bool",
    "impact_speed_kmh": "float64",
    "impact_relative_speed_kmh": "float64",
    "min_gap_m": "float64",
    "final_gap_m": "float64",
    "min_ttc_s": "float64",
    "t_first_activation_s": "float64",
    "n_activations": "int64",
    "peak_decel_mps2": "float64",
    "max_drac_mps2": "float64",
    "min_thw_s": "float64",
    "follower_collision": "bool",
    "min_follower_gap_m": "float64",
    "follower_min_ttc_s": "float64",
    "follower_max_drac_mps2": "float64",
    "follower_min_thw_s": "float64",
    "leader_changes": "int64",
    "sim_time_s": "float64",
    "distance_m": "float64",
    "end_reason": "string",
    "lead_peak_decel_mps2": "float64",
    "lead_decel_capped": "bool",
    "hard_braking_events": "int64",
    "rejected_arrivals": "int64",
    "cut_ins": "int64",
    "cut_ins_skipped": "int64",
    "stops": "int64",
    "stops_skipped": "int64",
    "cut_in_collision": "bool",
    "event_log_weight": "float64",
    **STATS_COLUMNS,
}
#: Columns every row has besides the sampled values and the outcome.
KEY_COLUMNS: dict[str, str] = {
    "sample_id": "int64",
    "controller": "string",
    "weight": "float64",
    "status": "string",
    "error": "string",
}
TRACE_CHOICES = ("none", "collisions", "all")


def failed_outcome() -> dict:
    """The outcome columns of a failed row: NaN, "", 0 or False by dtype."""
    empty = {"bool": False, "float64": math.nan, "int64": 0, "string": ""}
    return {k: empty[t] for k, t in OUTCOME_COLUMNS.items()}


def outcome_columns(outcome: dict) -> dict:
    """The batch columns of a run's outcome record (:func:`cosim.run.run_scenario`); the statistics
    of processes without a boost are empty (:func:`cosim.event_proposal.empty_stats`)."""
    row = failed_outcome()
    row.update(empty_stats())
    for k in OUTCOME_COLUMNS:
        if k in outcome:
            row[k] = outcome[k]
    return row


def add_outcome(row: dict, outcome: dict) -> dict:
    """Put a run's outcome into its ``row``; the row's ``weight`` (the sample's f/q over its fields)
    takes in the likelihood ratio of the traffic's events (``event_log_weight``, 0 without a proposal)."""
    row.update(outcome_columns(outcome))
    lw = row["event_log_weight"]
    if lw == lw and lw != 0.0:  # finite and set
        row["weight"] = float(row["weight"]) * math.exp(lw)
    return row


def trace_path(trace_dir: Path, sample_id: int, controller: str) -> Path:
    """Where a kept trace goes: ``trace_dir/<sample_id>_<controller>.parquet``."""
    return Path(trace_dir) / f"{int(sample_id)}_{controller}.parquet"


def _row(sample, controller: str) -> dict:
    return {
        "sample_id": int(sample.sample_id),
        "controller": controller,
        **dict(sample.values),
        "weight": float(getattr(sample, "weight", 1.0)),
    }


def _failed(row: dict, exc: BaseException) -> dict:
    row.update(failed_outcome())
    row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    return row


def run_alone(sample, controller: str, traces: str, trace_dir: Path | None) -> dict:
    """One (sample, controller) through run_scenario; a trace only if it is to be kept."""
    from dataclasses import replace

    from cosim.outputs import write_parquet
    from cosim.run import run_scenario

    row = _row(sample, controller)
    try:
        keep = traces == "all"
        res = run_scenario(replace(sample.scenario, controller=controller), trace=keep)
        add_outcome(row, res.outcome)
        row.update(status="ok", error="")
        if keep:
            write_parquet(trace_path(trace_dir, sample.sample_id, controller), res.trace)
        elif traces == "collisions" and res.outcome["collision"]:
            _keep_trace(sample, controller, trace_dir)
    except Exception as exc:  # noqa: BLE001 - one failed sample must not lose the others
        _failed(row, exc)
    return row


def _together(sample, controllers: list[str], traces: str, trace_dir: Path | None) -> Iterator[dict]:
    """The rows of ``sample`` with each of ``controllers`` from :func:`cosim.run.run_controllers`
    (the same outcomes as :func:`run_alone`'s, bit for bit); if that raises, each alone (so a
    failure is one controller's failed row, with its own error)."""
    from cosim.run import run_controllers

    try:
        results = run_controllers(sample.scenario, controllers, share_start=True)
    except Exception:  # noqa: BLE001 - run them alone: a controller's own error becomes its row
        for controller in controllers:
            yield run_alone(sample, controller, traces, trace_dir)
        return
    for controller, res in zip(controllers, results):
        row = _row(sample, controller)
        add_outcome(row, res.outcome)
        row.update(status="ok", error="")
        if traces == "collisions" and res.outcome["collision"]:
            _keep_trace_of_row(row, sample, controller, trace_dir)
        yield row


def _keep_trace_of_row(row: dict, sample, controller: str, trace_dir: Path) -> None:
    """:func:`_keep_trace` for an ok row; if that fails, the row says so in its error (its outcome stands)."""
    try:
        _keep_trace(sample, controller, trace_dir)
    except Exception as exc:  # noqa: BLE001
        row["error"] = f"trace not kept: {type(exc).__name__}: {exc}"


def _keep_trace(sample, controller: str, trace_dir: Path) -> None:
    """Re-run a sample alone with its log (the same run: the outcome does not depend on the path)."""
    from dataclasses import replace

    from cosim.outputs import write_parquet
    from cosim.run import run_scenario

    res = run_scenario(replace(sample.scenario, controller=controller))
    write_parquet(trace_path(trace_dir, sample.sample_id, controller), res.trace)


def run_chunk(
    samples: Iterable,
    controllers: Iterable[str],
    traces: str = "none",
    trace_dir: Path | None = None,
    slots: int | None = None,
) -> Iterator[dict]:
    """Rows of every (sample, controller), as they finish (not in input order).

    ``samples``: :class:`cosim.batch.config.Sample` objects (``sample_id``, ``values``,
    ``scenario``). ``traces``: "none", "collisions" (keep the trace of runs with a
    collision) or "all"; kept traces go to ``trace_dir`` (required unless "none").
    ``slots``: scenarios at a time in one SUMO (default :data:`cosim.batch.shared_roads.DEFAULT_SLOTS`).
    A run with a collision whose trace is kept is yielded once the shared roads' SUMO is
    closed: the trace comes from running the sample alone, and libsumo holds one simulation
    per process (started inside the roads' loop, it ended the roads' simulation, and the
    rest of the chunk ran alone, one at a time).
    """
    from cosim.batch.shared_roads import DEFAULT_SLOTS, SharedRoads, can_share
    from cosim.shared_start import can_share_start

    if traces not in TRACE_CHOICES:
        raise ValueError(f"traces = {traces!r}: expected one of {', '.join(TRACE_CHOICES)}")
    if traces != "none" and trace_dir is None:
        raise ValueError(f"traces = {traces!r} needs a trace_dir")
    controllers = list(controllers)
    samples = list(samples)
    shared: dict[tuple, list] = {}
    alone = []
    for sample in samples:
        for controller in controllers:
            sc = sample.scenario
            if traces != "all" and not can_share(sc):
                shared.setdefault((sc.sumo_step_s, sc.ego_step_s), []).append((sample, controller))
            else:
                alone.append((sample, controller))
    for (sumo_step, ego_step), jobs in shared.items():
        by_key = {(s.sample_id, c): s for s, c in jobs}
        done: set = set()
        failed_rows: list[dict] = []
        keep: list[tuple[dict, object, str]] = []  # (row, sample, controller) whose trace is kept after

        def on_error(key, controller, exc, _by=by_key, _out=failed_rows):
            _out.append(_failed(_row(_by[key], controller), exc))

        try:
            with SharedRoads(min(slots or DEFAULT_SLOTS, len(jobs)), sumo_step, ego_step) as roads:
                for (sid, controller), c, outcome in roads.run(
                    (((s.sample_id, c), s.scenario, c) for s, c in jobs), on_error=on_error
                ):
                    sample = by_key[(sid, controller)]
                    row = _row(sample, controller)
                    add_outcome(row, outcome)
                    row.update(status="ok", error="")
                    done.add((sid, controller))
                    if traces == "collisions" and outcome["collision"]:
                        keep.append((row, sample, controller))  # after the roads' SUMO is closed
                    else:
                        yield row
                    while failed_rows:
                        r = failed_rows.pop()
                        done.add((r["sample_id"], r["controller"]))
                        yield r
        except Exception:  # noqa: BLE001 - SUMO failed under the shared roads: the rest run alone
            pass
        for r in failed_rows:
            done.add((r["sample_id"], r["controller"]))
            yield r
        for row, sample, controller in keep:
            _keep_trace_of_row(row, sample, controller, trace_dir)
            yield row
        for sample, controller in jobs:
            if (sample.sample_id, controller) not in done:
                yield run_alone(sample, controller, traces, trace_dir)
    # the rest one sample at a time, its controllers sharing the run's start where they can
    # (cosim.run.run_controllers: a fork where their egos part; not with every trace kept)
    by_sample: dict[int, tuple] = {}
    for sample, controller in alone:
        by_sample.setdefault(sample.sample_id, (sample, []))[1].append(controller)
    for sample, ctls in by_sample.values():
        if traces == "all" or len(ctls) < 2 or not can_share_start():
            for controller in ctls:
                yield run_alone(sample, controller, traces, trace_dir)
            continue
        yield from _together(sample, ctls, traces, trace_dir)
