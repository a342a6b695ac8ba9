"""Run a chunk of batch samples in this process and return one result row per (sample, controller).

This is the worker side of ``aeb-cosim batch`` (:mod:`cosim.batch` schedules chunks on
processes or a Dask cluster; :mod:`cosim.batch_config` makes the samples). Every
controller runs the same sample, i.e. the same resolved scenario with the same seed:
common random numbers, so controller comparisons are paired.

A row holds ``sample_id``, ``controller``, the sampled values (by their dotted field
names), the outcome columns of :data:`OUTCOME_COLUMNS`, ``status`` ("ok" or "failed")
and ``error`` ("" when ok). A sample that raises becomes a failed row; the others go on.

The implementation here is the straightforward one: :func:`cosim.run.run_scenario` per
(sample, controller). (The multi-scenario SUMO path replaces its inside; the contract,
rows and columns, stays.)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Iterator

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
    "follower_collision": "bool",
    "min_follower_gap_m": "float64",
    "leader_changes": "int64",
    "sim_time_s": "float64",
    "end_reason": "string",
    "lead_peak_decel_mps2": "float64",
    "lead_decel_capped": "bool",
    "hard_braking_events": "int64",
    "rejected_arrivals": "int64",
}
#: Columns every row has besides the sampled values and the outcome.
KEY_COLUMNS: dict[str, str] = {"sample_id": "int64", "controller": "string", "status": "string", "error": "string"}
TRACE_CHOICES = ("none", "collisions", "all")


def failed_outcome() -> dict:
    """The outcome columns of a failed row: NaN, "", 0 or False by dtype."""
    empty = {"bool": False, "float64": math.nan, "int64": 0, "string": ""}
    return {k: empty[t] for k, t in OUTCOME_COLUMNS.items()}


def outcome_columns(outcome: dict) -> dict:
    """The batch columns of a run's outcome record (:func:`cosim.run.run_scenario`)."""
    row = failed_outcome()
    for k in OUTCOME_COLUMNS:
        if k in outcome:
            row[k] = outcome[k]
    return row


def trace_path(trace_dir: Path, sample_id: int, controller: str) -> Path:
    """Where a kept trace goes: ``trace_dir/<sample_id>_<controller>.parquet``."""
    return Path(trace_dir) / f"{int(sample_id)}_{controller}.parquet"


def run_chunk(samples: Iterable, controllers: Iterable[str], traces: str = "none",
              trace_dir: Path | None = None) -> Iterator[dict]:
    """Rows of every (sample, controller), as they finish.

    ``samples``: :class:`cosim.batch_config.Sample` objects (``sample_id``, ``values``,
    ``scenario``). ``traces``: "none", "collisions" (keep the trace of runs with a
    collision) or "all"; kept traces go to ``trace_dir`` (required unless "none").
    """
    from dataclasses import replace

    from cosim.outputs import write_parquet
    from cosim.run import run_scenario

    if traces not in TRACE_CHOICES:
        raise ValueError(f"traces = {traces!r}: expected one of {', '.join(TRACE_CHOICES)}")
    controllers = list(controllers)
    for sample in samples:
        for controller in controllers:
            row = {"sample_id": int(sample.sample_id), "controller": controller, **dict(sample.values)}
            try:
                res = run_scenario(replace(sample.scenario, controller=controller))
                row.update(outcome_columns(res.outcome))
                row.update(status="ok", error="")
                if traces == "all" or (traces == "collisions" and res.outcome["collision"]):
                    write_parquet(trace_path(trace_dir, sample.sample_id, controller), res.trace)
            except Exception as exc:  # noqa: BLE001 - one failed sample must not lose the others
                row.update(failed_outcome())
                row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
            yield row
