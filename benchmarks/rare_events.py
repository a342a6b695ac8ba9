"""Rare events: runs to a relative half-width of 0.3 at 90 % confidence, importance sampling vs plain MC.

The case is ``examples/lead_braking_rare.toml`` (lead braking, LQR, a wet road believed dry on
5 % of the trips): a collision rate of about 1e-3. The script

(a) runs the file's importance-sampled batch (fields drawn from their proposals, each row
    weighted f/q) with ``--n`` samples and ``--workers`` processes, and follows its estimate
    ``mean(I w)`` run by run (:func:`analysis.importance.is_rate_interval`, Wilson with the
    effective number of runs, 90 %): ``runs_is_measured`` is the first multiple of ``--step``
    runs at which the relative half-width is <= 0.3 (the stopping rule of NADE / D2RL), and
    ``runs_is_predicted`` what :func:`analysis.importance.runs_needed` predicts from the first
    ``--pilot`` runs, ``runs_is_from_all`` the same from all ``--n`` runs (the steadiest figure:
    the first crossing is early when the large weights have not come yet);
(b) gives plain Monte Carlo's need at that rate, ``z^2 (1 - p) / (p 0.3^2)`` with z = 1.645;
(c) with ``--plain-n N`` also runs N plain Monte Carlo samples (the same file without its
    proposals, every weight 1; another seed, so independent) and reports their rate with its
    Wilson interval, to check that the weighted estimate is the rate.

    python benchmarks/rare_events.py [--n 2000] [--pilot 500] [--plain-n 0] [--workers 2] [--seed 1]

The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RARE = HERE.parent / "examples" / "lead_braking_rare.toml"


def _run(cfg, out: Path, workers: int):
    from cosim.batch import run_batch

    t = time.perf_counter()
    summary = run_batch(cfg, out, workers=workers, progress=False, force=True)
    df = summary.table
    df = df[df["status"] == "ok"].sort_values("sample_id").reset_index(drop=True)
    return df, time.perf_counter() - t, len(summary.table) - len(df)


def main(argv=None) -> dict:
    from analysis.importance import (
        effective_sample_size,
        is_rate_interval,
        plain_mc_runs_needed,
        relative_half_width,
        runs_needed,
    )
    from analysis.rates import rate_interval
    from cosim.batch.config import load_batch_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=RARE)
    ap.add_argument("--n", type=int, default=2000, help="importance-sampled runs")
    ap.add_argument("--pilot", type=int, default=500, help="pilot runs for the prediction")
    ap.add_argument("--step", type=int, default=50, help="the stopping rule is checked every STEP runs")
    ap.add_argument("--plain-n", type=int, default=0, help="also run this many plain Monte Carlo samples")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rel", type=float, default=0.3, help="relative half-width")
    ap.add_argument("--confidence", type=float, default=0.90)
    args = ap.parse_args(argv)

    cfg = load_batch_config(args.config, n=args.n, seed=args.seed)
    if len(cfg.controllers) != 1:
        raise SystemExit("the rare-event benchmark expects one controller")
    out: dict = {
        "config": str(args.config.name),
        "controller": cfg.controllers[0],
        "workers": args.workers,
        "seed": args.seed,
        "rel_half_width": args.rel,
        "confidence": args.confidence,
    }
    with tempfile.TemporaryDirectory(prefix="aeb-rare-") as tmp:
        df, wall, failed = _run(cfg, Path(tmp) / "is", args.workers)
        ev, w = df["collision"].to_numpy(bool), df["weight"].to_numpy(float)
        p, lo, hi = is_rate_interval(ev, w, args.confidence)
        stop = next(
            (
                k
                for k in range(args.step, len(df) + 1, args.step)
                if relative_half_width(ev[:k], w[:k], args.confidence) <= args.rel
            ),
            None,
        )
        pilot = runs_needed(ev[: args.pilot], w[: args.pilot], args.rel, args.confidence)
        out.update(
            {
                "is_runs": len(df),
                "is_failed": failed,
                "is_events": int(ev.sum()),
                "is_estimate": p,
                "is_ci": [lo, hi],
                "is_rel_half_width": relative_half_width(ev, w, args.confidence),
                "is_kish_ess": effective_sample_size(w),
                "is_mean_weight": float(w.mean()),
                "runs_is_measured": stop,
                "runs_is_predicted": pilot["runs_is"],
                "pilot_runs": pilot["pilot_runs"],
                "pilot_events": pilot["pilot_events"],
                "pilot_estimate": pilot["estimate"],
                "runs_is_from_all": runs_needed(ev, w, args.rel, args.confidence)["runs_is"],
                "runs_plain_mc_needed": plain_mc_runs_needed(p, args.rel, args.confidence),
                "is_wall_s": wall,
                "is_runs_per_s": len(df) / wall,
            }
        )
        out["speedup"] = out["runs_plain_mc_needed"] / stop if stop else None
        if args.plain_n:
            plain = load_batch_config(args.config, n=args.plain_n, seed=args.seed + 1).without_proposals()
            dfp, wallp, failedp = _run(plain, Path(tmp) / "plain", args.workers)
            k = int(dfp["collision"].sum())
            r, plo, phi = rate_interval(k, len(dfp), args.confidence)
            out.update(
                {
                    "plain_runs": len(dfp),
                    "plain_failed": failedp,
                    "plain_events": k,
                    "plain_rate": r,
                    "plain_ci": [plo, phi],
                    "plain_wall_s": wallp,
                }
            )
    for key, v in out.items():
        print(f"{key:>24}: {v}", file=sys.stderr)
    print(json.dumps({k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}))
    return out


if __name__ == "__main__":
    main()
