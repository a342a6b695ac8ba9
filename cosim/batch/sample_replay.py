"""Replay one sample of a finished batch with its traces (``aeb-cosim batch DIR --replay ID``)."""

from __future__ import annotations

import math

from pathlib import Path
from typing import Callable

import tomli_w

from cosim import outputs
from cosim.batch.folder import BATCH_MANIFEST, REPLAY_DIR, read_batch_manifest
from cosim.batch.worker import (
    config_api,
)
from cosim.outputs import OutputError


# -- replay ------------------------------------------------------------------------------------
def replay(folder: Path, sample_id: int, controller: str | None = None, factory: Callable | None = None) -> dict:
    """Run one sample of the batch in ``folder`` again, with its traces; return what was written.

    Reads ``folder/batch.toml``, rebuilds the configuration, runs
    :func:`cosim.run.run_scenario` for each controller (or ``controller``) and writes
    ``folder/replay/<ID>/trace_<controller>.parquet``, ``summary.json`` (the outcomes)
    and ``scenario.toml`` (the resolved scenario: ``aeb-cosim run`` reproduces it).

    Raises
    ------
    OutputError
        (exit code 2) no batch.toml, or a sample id outside the batch; (1) a write failed.
    """
    from dataclasses import replace

    from cosim.run import run_scenario
    from cosim.scenario import ScenarioError, scenario_to_dict

    folder = Path(folder)
    manifest = read_batch_manifest(folder)
    if manifest is None or "config" not in manifest.get("inputs", {}):
        raise OutputError(f"{folder}: not a batch folder (no {BATCH_MANIFEST} with the batch's configuration)", 2)
    try:
        config = (factory or config_api().batch_config_from_dict)(manifest["inputs"]["config"])
    except ScenarioError as exc:
        raise OutputError(f"{folder / BATCH_MANIFEST}: {exc}", 2) from None
    if not 0 <= sample_id < int(config.n):
        raise OutputError(f"--replay {sample_id}: the batch in {folder} has samples 0 to {int(config.n) - 1}", 2)
    controllers = [controller] if controller else list(config.controllers)
    sample = config.sample(sample_id)
    rdir = outputs.check_out_dir(folder / REPLAY_DIR / str(sample_id))
    scenario = replace(sample.scenario, controller=controllers[0])
    outputs.write_text(rdir / "scenario.toml", tomli_w.dumps(outputs.toml_data(scenario_to_dict(scenario))))
    records, traces = [], {}
    for c in controllers:
        res = run_scenario(replace(sample.scenario, controller=c))
        traces[c] = outputs.write_parquet(rdir / f"trace_{c}.parquet", res.trace)
        records.append(
            {
                "sample_id": int(sample_id),
                **dict(sample.values),
                # the row's weight as the batch wrote it: the fields' f/q times the events' likelihood ratio
                "weight": float(sample.weight) * math.exp(res.outcome.get("event_log_weight", 0.0)),
                **res.outcome,
            }
        )
        outputs.write_json(rdir / "summary.json", records)
    return {
        "folder": rdir,
        "scenario": rdir / "scenario.toml",
        "summary": rdir / "summary.json",
        "traces": traces,
        "outcomes": records,
        "values": dict(sample.values),
        "weight": float(sample.weight),
        "controllers": controllers,
    }
