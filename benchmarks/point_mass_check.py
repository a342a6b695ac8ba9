"""A Monte Carlo of lead-vehicle braking behind brake delays, checked sample by sample against the point-mass bound.

Each sample runs through the real co-simulation (``aeb-cosim batch``: SUMO moves the lead) with
both slip controllers, and beside it the point mass of :mod:`aeb.point_mass` (the same
supervisor, brake chain and feedback; an ideal slip controller: the tyre at its peak as soon as
the brake gives the torque) behind the same lead (:mod:`cosim.point_mass`). A full model that
collides where the point mass stops clear by more than a band loses to its slip control.

Cases (``--case``):

- ``paper``: a brake-delay study on the ``paper`` preset with ``sensor.target_rule = "threat"``, the
  lead at the ego's speed braking after 1 s with a 1 s ramp, ego 40-100 km/h, headway 0.3-1.5 s,
  lead deceleration 2.5-8.8 m/s^2, feedback 2 ms, dead time uniform on 0-``--dead-max`` s, the
  paper's supervisor timing (``--no-drive``: ``supervisor.intervention_end_s = 1``);
- ``realistic``: the presets' supervisor timing (10 ms cycle, 0.5 m hysteresis, 0.1 s dwell,
  1 s intervention end) and reaction distance 0.14 s, the lead braking after 0.5-2 s, dead time
  0-``--dead-max`` s (0.3 by default), lag 0-0.15 s, the 30 kN m/s rate limit.

``--before`` runs the slip controllers on the measured wheel state
(``actuator.slip_prediction = false``), the design without the dead-time predictor.

    python benchmarks/point_mass_check.py [--case paper|realistic] [--n 1024] [--dead-max S] [--band M] [--before] [--no-drive]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cosim import batch  # noqa: E402
from cosim.batch.config import batch_config_from_dict  # noqa: E402
from cosim.point_mass import CLEAR_BAND_M, agreement, beside_point_mass  # noqa: E402


def config_dict(case: str, n: int, seed: int, dead_max_s: float, no_drive: bool, slip_prediction: bool) -> dict:
    """The batch configuration of ``case`` (see the module docstring)."""
    fields = {
        "ego_speed_kmh": {"dist": "uniform", "low": 40.0, "high": 100.0},
        "lead.speed_offset_kmh": {"dist": "fixed", "value": 0.0},
        "lead.time_headway_s": {"dist": "uniform", "low": 0.3, "high": 1.5},
        "lead.segments.0.accel_mps2": {"dist": "uniform", "low": 2.5, "high": 8.8},
        "lead.segments.0.ramp_s": {"dist": "fixed", "value": 1.0},
        "actuator.dead_time_s": {"dist": "uniform", "low": 0.0, "high": dead_max_s},
    }
    sets = {
        "duration_s": 10.0,
        "sensor.target_rule": "threat",
        "actuator.feedback_time_s": 0.002,
        "actuator.slip_prediction": slip_prediction,
    }
    if case == "paper":
        fields["lead.start_delay_s"] = {"dist": "fixed", "value": 1.0}
        if no_drive:
            sets["supervisor.intervention_end_s"] = 1.0
    elif case == "realistic":
        fields["lead.start_delay_s"] = {"dist": "uniform", "low": 0.5, "high": 2.0}
        fields["lead.segments.0.ramp_s"] = {"dist": "uniform", "low": 0.2, "high": 1.0}
        fields["actuator.brake_lag_s"] = {"dist": "uniform", "low": 0.0, "high": 0.15}
        sets.update(
            {
                "supervisor.sample_time_s": 0.01,
                "supervisor.release_hysteresis_m": 0.5,
                "supervisor.min_dwell_s": 0.1,
                "supervisor.intervention_end_s": 1.0,
                "actuator.torque_rate_limit_Nmps": 3.0e4,
                "actuator.reaction_time_s": 0.14,
            }
        )
    else:
        raise ValueError(f"case = {case!r}: expected 'paper' or 'realistic'")
    return {
        "name": f"point_mass_{case}",
        "base": "paper",
        "controllers": ["smc", "lqr"],
        "n": n,
        "seed": seed,
        "method": "sobol",
        "set": sets,
        "fields": fields,
    }


def compare(table: dict, out: Path, workers: int | None = None) -> pd.DataFrame:
    """Run the batch ``table`` into ``out`` and put the point mass beside every row."""
    cfg = batch_config_from_dict(table)
    batch.run_batch(cfg, out, workers=workers, progress=False)
    rows = pd.read_parquet(out / batch.RESULTS_DIR).sort_values(["sample_id", "controller"]).reset_index(drop=True)
    return beside_point_mass(rows, cfg.samples())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="paper", choices=("paper", "realistic"))
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--dead-max",
        type=float,
        default=None,
        help="largest dead time [s] (default: 0.06 for paper, 0.3 for realistic)",
    )
    ap.add_argument("--no-drive", action="store_true")
    ap.add_argument("--before", action="store_true")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--band", type=float, default=CLEAR_BAND_M, help="the point mass's clear band [m]")
    ap.add_argument("--out", type=Path, default=None, help="keep the batch folder here (default: a temporary one)")
    args = ap.parse_args(argv)
    if args.dead_max is None:
        args.dead_max = 0.06 if args.case == "paper" else 0.3
    table = config_dict(args.case, args.n, args.seed, args.dead_max, args.no_drive, not args.before)
    with tempfile.TemporaryDirectory() as tmp:
        rows = compare(table, args.out or Path(tmp) / "batch", args.workers)
    print(
        f"case {args.case}, n {args.n}, dead time 0-{args.dead_max} s, no drive {args.no_drive}, "
        f"{'before (measured wheel state)' if args.before else 'after (predicted wheel state)'}"
    )
    print(agreement(rows, args.band).to_string(index=False))


if __name__ == "__main__":
    main()
