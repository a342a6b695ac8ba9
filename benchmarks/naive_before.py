"""The naive path as it was before batches: another commit's ``run_scenario`` on the same scenarios.

``benchmarks/batch_throughput.py`` compares the batched path with today's single-run path,
which shares the ego kernel and the bridge with it (and so every optimisation made for
batches). This script measures the naive loop of an older commit, by default the one
before Monte Carlo batches, on the first samples of a shipped example, so that
both figures stand side by side. It checks the commit out into a temporary git worktree,
runs ``run_scenario`` there in a child process (its own numba cache: the first run
compiles) on the scenarios as plain dicts (fields the old code does not know, such as
``traffic.warmup_pool``, are dropped), and prints runs per second of the old and of the
current code, measured one after the other on the same scenarios. Last line: JSON.

    python benchmarks/naive_before.py [--commit 8d0d46e] [--lead 200] [--traffic 6]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BEFORE_BATCHES = "8d0d46e"  # the last commit before Monte Carlo batches

CHILD = r"""
import json, re, sys, time
from dataclasses import replace
from cosim.run import run_scenario
from cosim.scenario import ScenarioError, scenario_from_dict

def load(d):
    # sections and fields this commit does not know yet (e.g. driver, ttc_aeb) are dropped, one
    # error at a time: it runs the scenario as it understood it, with its defaults for the rest
    while True:
        try:
            return scenario_from_dict(d)
        except ScenarioError as exc:
            m = re.match(r"([\w.]+): unknown key\(s\) ([^;]+);", str(exc))
            if m is None:
                raise
            table = d
            for part in m.group(1).split(".")[1:]:
                table = table[part]
            for key in m.group(2).split(", "):
                table.pop(key)

jobs = json.loads(sys.stdin.read())
scs = [(load(d), c) for d, c in jobs]
run_scenario(replace(scs[0][0], controller=scs[0][1]))   # imports, kernel compile or load: not timed
t = time.perf_counter()
for sc, c in scs:
    run_scenario(replace(sc, controller=c))
print(json.dumps({"runs": len(scs), "wall_s": time.perf_counter() - t}))
"""


def jobs_of(example: str, runs: int) -> list:
    from cosim.batch.config import load_batch_config
    from cosim.scenario import scenario_to_dict

    cfg = load_batch_config(ROOT / "examples" / example)
    out = []
    for s in cfg.samples(range(min(cfg.n, runs))):
        d = scenario_to_dict(s.scenario)
        if "traffic" in d:
            d["traffic"]["warmup_pool"] = 0  # as before batches: every run its own warm-up
        for c in cfg.controllers:
            out.append((d, c))
    return out[:runs]


def strip_new_fields(d: dict) -> dict:
    d = json.loads(json.dumps(d))
    d.get("traffic", {}).pop("warmup_pool", None)
    return d


def run_child(cwd: Path, jobs: list) -> float:
    r = subprocess.run(
        [sys.executable, "-c", CHILD],
        cwd=cwd,
        input=json.dumps(jobs),
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(cwd)},
    )
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    out = json.loads(r.stdout.strip().splitlines()[-1])
    return out["runs"] / out["wall_s"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commit", default=BEFORE_BATCHES)
    ap.add_argument("--lead", type=int, default=200, help="lead runs")
    ap.add_argument("--traffic", type=int, default=6, help="traffic runs")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aeb-before-"))
    wt = tmp / "wt"
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), args.commit], check=True, capture_output=True
    )
    try:
        result = {"commit": args.commit}
        for label, example, n in (
            ("lead", "lead_braking_mc.toml", args.lead),
            ("traffic", "traffic_mc.toml", args.traffic),
        ):
            jobs = jobs_of(example, n)
            old = run_child(wt, [(strip_new_fields(d), c) for d, c in jobs])
            new = run_child(ROOT, jobs)
            print(
                f"{label}: naive before ({args.commit}) {old:.2f} runs/s, naive now {new:.2f} runs/s "
                f"({len(jobs)} runs each, one core)",
                flush=True,
            )
            result[f"{label}_naive_before_per_s"] = round(old, 3)
            result[f"{label}_naive_now_per_s"] = round(new, 3)
        print(json.dumps(result))
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
