"""The lead batch's speed per core, of two checkouts side by side: one process per core, at once.

Each round runs the same chunk of ``--n`` lead samples (``examples/lead_braking_mc.toml``,
both controllers) through :func:`cosim.batch.chunk_runner.run_chunk` in two child processes
started together, each pinned to its own core (``taskset``) and each on the package code of
one checkout (``PYTHONPATH=DIR``); the cores are swapped every round, so that a core that is
busier than the other, or load that drifts, falls on both checkouts alike. Each child first
runs 50 samples untimed (imports, the kernel's cache, SUMO's start). Printed: each round's
rows per second, the ratio of the second checkout to the first per round and their median,
and the ratio of each checkout's best round (on a shared machine the least disturbed one); the
last line is one JSON object.

    python benchmarks/lead_per_core.py --code /tmp/old . --rounds 6 [--n 1500]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: The child: one timed chunk on whichever checkout is on PYTHONPATH (the old layout is read too).
CHILD = """
import json, sys, time
try:
    from cosim.batch.config import load_batch_config
    from cosim.batch.chunk_runner import run_chunk
except ImportError:  # a checkout from before cosim.batch
    from cosim.batch_config import load_batch_config
    from cosim.batch_runner import run_chunk
cfg = load_batch_config(sys.argv[1], n=int(sys.argv[2]))
samples = cfg.samples()
list(run_chunk(samples[:50], cfg.controllers))
t = time.perf_counter()
rows = list(run_chunk(samples, cfg.controllers))
print(json.dumps({"rows": len(rows), "s": time.perf_counter() - t}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--code", nargs=2, required=True, metavar="DIR", help="two checkouts: the reference, then the one measured"
    )
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--n", type=int, default=1500, help="lead samples per chunk")
    ap.add_argument("--config", default=str(ROOT / "examples" / "lead_braking_mc.toml"))
    args = ap.parse_args()
    dirs = [str(Path(d).resolve()) for d in args.code]
    per: dict[str, list[float]] = {d: [] for d in dirs}
    for r in range(args.rounds):
        cores = (0, 1) if r % 2 == 0 else (1, 0)
        procs = []
        for d, core in zip(dirs, cores):
            env = dict(os.environ, PYTHONPATH=d)
            cmd = ["taskset", "-c", str(core), sys.executable, "-c", CHILD, args.config, str(args.n)]
            procs.append(subprocess.Popen(cmd, env=env, cwd=d, stdout=subprocess.PIPE, text=True))
        for d, p in zip(dirs, procs):
            out, _ = p.communicate()
            if p.returncode != 0:
                print(f"round {r + 1}: {d} failed (exit {p.returncode})", file=sys.stderr)
                return 1
            res = json.loads(out.strip().splitlines()[-1])
            per[d].append(res["rows"] / res["s"])
        print(
            f"round {r + 1}: " + ", ".join(f"{d} on core {c}: {per[d][-1]:.0f} rows/s" for d, c in zip(dirs, cores)),
            flush=True,
        )
    ratios = [b / a for a, b in zip(per[dirs[0]], per[dirs[1]])]
    best = max(per[dirs[1]]) / max(per[dirs[0]])
    print(f"{dirs[1]} / {dirs[0]} per round: {[round(x, 3) for x in ratios]}; median {statistics.median(ratios):.3f}")
    print(f"best round of each: {max(per[dirs[0]]):.0f} and {max(per[dirs[1]]):.0f} rows/s, ratio {best:.3f}")
    summary = {"n": args.n, "rows_per_s": per, "ratio": ratios, "median_ratio": statistics.median(ratios)}
    print(json.dumps({**summary, "best_ratio": best}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
