"""Behaviour snapshot: the outputs a refactoring must leave bit for bit unchanged, and their comparison.

``snapshot`` runs, through the command line of whichever checkout is on ``PYTHONPATH`` (or
installed in the interpreter given), the paper scenario (both controllers' traces and
summary), the whole Euro NCAP grid, a 2,000-sample lead batch and a 16-sample traffic batch,
into one folder. ``compare`` reads two such folders and reports every difference, ignoring
only what is wall-clock time or a path::

    python benchmarks/behaviour_snapshot.py snapshot /tmp/before            # this checkout
    PYTHONPATH=/tmp/old python benchmarks/behaviour_snapshot.py snapshot /tmp/after
    python benchmarks/behaviour_snapshot.py compare /tmp/before /tmp/after   # exit 1 on a difference

An old checkout needs its compiled calls built in place (``python setup.py build_ext --inplace``
in it) so that it runs as installed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
#: Columns that are time on the wall clock, a path or a host, not behaviour.
VOLATILE = ("wall", "elapsed", "host", "pid", "worker", "path", "started", "finished", "runtime")


def cli(args: list[str], env: dict) -> None:
    """Run ``aeb-cosim ARGS`` with this interpreter; fail loudly on a non-zero exit."""
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", *args],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    print(f"  aeb-cosim {' '.join(args)}: {time.perf_counter() - t0:.1f} s", flush=True)


def snapshot(out: Path, lead_n: int, traffic_n: int) -> None:
    """Write the paper run, the NCAP grid and the two batches into ``out``."""
    env = dict(os.environ)
    import cosim

    print(f"snapshot of {Path(cosim.__file__).parent.parent} into {out}", flush=True)
    cli(["paper", "--out", str(out / "paper")], env)
    cli(["ncap", "--out", str(out / "ncap")], env)
    cli(
        [
            "batch",
            str(ROOT / "examples" / "lead_braking_mc.toml"),
            "--n",
            str(lead_n),
            "--out",
            str(out / "lead"),
            "--force",
        ],
        env,
    )
    cli(
        [
            "batch",
            str(ROOT / "examples" / "traffic_mc.toml"),
            "--n",
            str(traffic_n),
            "--out",
            str(out / "traffic"),
            "--force",
        ],
        env,
    )


def _stable(df: pd.DataFrame) -> pd.DataFrame:
    """The frame without volatile columns, in a canonical row order."""
    keep = [c for c in df.columns if not any(v in c.lower() for v in VOLATILE)]
    df = df[keep]
    keys = [c for c in ("sample_id", "controller", "test", "speed_kmh", "overlap") if c in df.columns]
    if keys:
        df = df.sort_values(keys, kind="stable")
    return df.reset_index(drop=True)


def _frames(folder: Path) -> dict[str, pd.DataFrame]:
    out = {}
    for p in sorted(folder.rglob("*.parquet")):
        if p.is_file() or p.name == "results.parquet":
            out[str(p.relative_to(folder))] = pd.read_parquet(p)
    return {k: v for k, v in out.items() if "/results.parquet/" not in k}


def _json(folder: Path) -> dict[str, object]:
    return {str(p.relative_to(folder)): json.loads(p.read_text()) for p in sorted(folder.rglob("summary.json"))}


def _diff_json(a, b, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if any(v in k.lower() for v in VOLATILE):
                continue
            if k not in a or k not in b:
                out.append(f"{where}.{k}: only in {'after' if k not in a else 'before'}")
            else:
                _diff_json(a[k], b[k], f"{where}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _diff_json(x, y, f"{where}[{i}]", out)
    elif not (a == b or (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b))):
        out.append(f"{where}: {a!r} -> {b!r}")


def compare(before: Path, after: Path) -> int:
    """Print every difference between two snapshots; return the number of differing items."""
    diffs: list[str] = []
    fa, fb = _frames(before), _frames(after)
    for name in sorted(set(fa) | set(fb)):
        if name not in fa or name not in fb:
            diffs.append(f"{name}: only in {'after' if name not in fa else 'before'}")
            continue
        a, b = _stable(fa[name]), _stable(fb[name])
        if list(a.columns) != list(b.columns):
            diffs.append(f"{name}: columns differ: {sorted(set(a.columns) ^ set(b.columns))}")
            continue
        if a.shape != b.shape:
            diffs.append(f"{name}: shape {a.shape} -> {b.shape}")
            continue
        for c in a.columns:
            x, y = a[c], b[c]
            same = x.equals(y) or (x.isna() == y.isna()).all() and (x[x.notna()] == y[y.notna()]).all()
            if not same:
                diffs.append(f"{name}: column {c} differs in {int((x != y).sum())} of {len(x)} rows")
        print(f"{name}: {a.shape[0]} rows x {a.shape[1]} columns compared")
    ja, jb = _json(before), _json(after)
    for name in sorted(set(ja) | set(jb)):
        if name not in ja or name not in jb:
            diffs.append(f"{name}: only in {'after' if name not in ja else 'before'}")
        else:
            _diff_json(ja[name], jb[name], name, diffs)
            print(f"{name}: compared")
    for d in diffs:
        print("DIFFERENT", d)
    print(f"{len(diffs)} difference(s)" if diffs else "identical: every table and summary, bit for bit")
    return len(diffs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("snapshot", help="run the paper, the NCAP grid and two batches into OUT")
    s.add_argument("out", type=Path)
    s.add_argument("--lead-n", type=int, default=2000)
    s.add_argument("--traffic-n", type=int, default=16)
    c = sub.add_parser("compare", help="compare two snapshot folders (exit 1 on a difference)")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    args = ap.parse_args()
    if args.cmd == "snapshot":
        snapshot(args.out, args.lead_n, args.traffic_n)
    else:
        sys.exit(1 if compare(args.before, args.after) else 0)


if __name__ == "__main__":
    main()
