"""A batch with the package code of two or more checkouts, alternated, on Dask or local worker processes.

Each round runs ``aeb-cosim batch CONFIG --n N --workers W --scheduler local`` (with
``--scheduler processes``: without ``--scheduler``, the local worker processes) once per
checkout, in a child process with ``PYTHONPATH=DIR`` (the cluster's workers inherit it, so
they run that checkout's code too), the checkouts' order reversed every other round, so that
the code before and after a change are compared side by side on a machine whose load drifts.
The time is the child's whole wall time (the cluster's start included, as a user sees it).
The tables of the last round are compared, every column but the wall times, to the bit. The
last line is one JSON object (the wall times [s] per checkout and round, and their ratios to
the first checkout's in the same round).

    git archive HEAD | tar -x -C /tmp/base && cp cosim/_slot_calls*.so /tmp/base/cosim/
    python benchmarks/dask_batch.py --code /tmp/base . --rounds 4 [--config examples/traffic_mc.toml] [--n 64]
    python benchmarks/dask_batch.py --code /tmp/base . --scheduler processes --config examples/lead_braking_mc.toml --n 2000

Each checkout first runs one small batch that is not timed (its ego kernel compiled or loaded
from its cache), so that a checkout whose cache is cold is not charged for it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CLI = "import sys; from cosim.cli import main; sys.exit(main(sys.argv[1:]))"


def run_once(code: Path, config: Path, n: int, workers: int, out: Path, scheduler: str = "local") -> float:
    """Wall time [s] of one batch (on a LocalCluster, or ``scheduler="processes"``: local worker
    processes) with the package code in ``code``."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(code))
    t = time.perf_counter()
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            CLI,
            "batch",
            str(config),
            "--n",
            str(n),
            "--workers",
            str(workers),
            *(["--scheduler", scheduler] if scheduler != "processes" else []),
            "--out",
            str(out),
        ],
        env=env,
        cwd=tempfile.gettempdir(),
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{code}: aeb-cosim batch failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--code", nargs="+", required=True, type=Path, help="checkouts (the first is the reference)")
    ap.add_argument("--config", type=Path, default=EXAMPLES / "traffic_mc.toml")
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--scheduler", default="local", help="'local' (a Dask LocalCluster) or 'processes'")
    a = ap.parse_args()
    import pandas as pd

    codes = [c.resolve() for c in a.code]
    tmp = Path(tempfile.mkdtemp(prefix="aeb-dask-bench-"))
    walls: dict[str, list[float]] = {str(c): [] for c in codes}
    for k, code in enumerate(codes):  # not timed: imports and the kernel's cache
        run_once(code, a.config.resolve(), min(a.n, 8), a.workers, tmp / f"warm{k}", a.scheduler)
    for r in range(a.rounds):
        for k, code in list(enumerate(codes)) if r % 2 == 0 else list(enumerate(codes))[::-1]:
            w = run_once(code, a.config.resolve(), a.n, a.workers, tmp / f"out{k}", a.scheduler)
            walls[str(code)].append(w)
            print(f"round {r + 1}: {code}: {w:.1f} s", flush=True)
    tables = []
    for k in range(len(codes)):
        df = pd.read_parquet(tmp / f"out{k}" / "results.parquet")
        df = df.sort_values(["sample_id", "controller"]).reset_index(drop=True)
        tables.append(df[[c for c in df.columns if "wall" not in c]])
    same = all(t.equals(tables[0]) for t in tables[1:])
    ref = walls[str(codes[0])]
    ratios = {c: [round(x / y, 3) for x, y in zip(v, ref)] for c, v in walls.items()}
    for c, v in walls.items():
        print(f"{c}: mean {sum(v) / len(v):.1f} s; / {codes[0]} per round: {ratios[c]}")
    print(f"tables the same (all but wall times, bit for bit): {same}")
    shutil.rmtree(tmp, ignore_errors=True)
    print(
        json.dumps(
            {
                "config": str(a.config),
                "n": a.n,
                "workers": a.workers,
                "scheduler": a.scheduler,
                "wall_s": {c: [round(x, 2) for x in v] for c, v in walls.items()},
                "ratio_to_first": ratios,
                "same_tables": same,
            }
        )
    )
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
