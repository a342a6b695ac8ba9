"""The controller comparison of docs/comparison.md: the paper's AEB (SMC and LQR), the TTC-staged AEB and no AEB
(a driver) on the same samples of the shipped lead-braking and traffic batches, on a dry and a wet
road, with the friction known to the controller and over-estimated.

    python examples/comparison.py [--lead-n 512] [--traffic-n 64] [--workers W] [--out results/comparison]

Each (config, condition) is one ``aeb-cosim batch`` folder under ``--out``: the shipped config
with its road friction and assumed friction fixed by ``[set]`` instead of sampled, so that every
condition runs the same sample ids with the same values of every other field (and the same random
streams): the comparison is paired across controllers and across conditions. Interrupted, the same
command resumes every folder. At the end it writes ``--out/comparison.md`` (the table),
``--out/comparison.parquet`` (all rows with ``config`` and ``condition`` columns) and two figures,
and each folder gets its ``report.html``.

Conditions: "known" means the controller believes the real road; "over-estimated" means it believes
a grippier one: on the wet road the dry one (0.82 believed 0.9), on the dry road a peak friction of
1.0 (0.9 believed 1.0, the dry tarmac of the tyre data the presets come from).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import pandas as pd
import tomli_w

import aeb.params

EXAMPLES = Path(__file__).resolve().parent
CONTROLLERS = list(aeb.params.CONTROLLERS)
#: The command line tool, run by this Python (no activated venv needed).
AEB_COSIM = [sys.executable, "-m", "cosim.cli"]
CONDITIONS = {  # name: (road_friction, assumed_friction)
    "dry, known": ("dry", "same"),
    "dry, over-estimated": ("dry", 1.0),
    "wet, known": ("wet", "same"),
    "wet, over-estimated": ("wet", "dry"),
}
CONFIGS = {"lead braking": "lead_braking_mc.toml", "traffic": "traffic_mc.toml"}
#: A near miss: the smallest TTC of the run below this [s] (toward the leader, or the follower's toward the ego).
NEAR_MISS_TTC_S = 1.5
#: The driver of the "none" baseline reacts after this long (the issue's 1.0-1.5 s), sampled.
DRIVER_REACTION = {"dist": "uniform", "low": 1.0, "high": 1.5}


def condition_config(source: Path, condition: str, n: int) -> dict:
    """The shipped config ``source`` with the four controllers, ``n`` samples and the condition's
    frictions fixed (removed from the sampled fields)."""
    cfg = tomllib.loads(source.read_text())
    road, assumed = CONDITIONS[condition]
    fields = {k: v for k, v in cfg.get("fields", {}).items() if k not in ("road_friction", "assumed_friction")}
    fields.setdefault("driver.reaction_time_s", DRIVER_REACTION)
    cfg["fields"] = fields
    cfg["set"] = {**cfg.get("set", {}), "road_friction": road, "assumed_friction": assumed}
    cfg["controllers"] = CONTROLLERS
    cfg["n"] = n
    cfg["name"] = f"{cfg['name']}_{condition.replace(', ', '_').replace('-', '_')}"
    return cfg


def run_all(out: Path, lead_n: int, traffic_n: int, workers: int | None) -> pd.DataFrame:
    parts = []
    for label, file in CONFIGS.items():
        n = lead_n if label == "lead braking" else traffic_n
        for condition in CONDITIONS:
            cfg = condition_config(EXAMPLES / file, condition, n)
            folder = out / cfg["name"]
            folder.mkdir(parents=True, exist_ok=True)
            path = folder.with_suffix(".toml")
            path.write_text(tomli_w.dumps(cfg))
            cmd = [*AEB_COSIM, "batch", str(path), "--out", str(folder)]
            if workers:
                cmd += ["--workers", str(workers)]
            print(" ".join(cmd), flush=True)
            rc = subprocess.call(cmd)
            if rc not in (0, 1):  # 1: some rows failed (they are in the table as failed rows)
                raise SystemExit(f"{' '.join(cmd)} exited with {rc}")
            subprocess.call([*AEB_COSIM, "report", str(folder)])
            df = pd.read_parquet(folder / "results.parquet")
            parts.append(df.assign(config=label, condition=condition))
    return pd.concat(parts, ignore_index=True)


def summary_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per config, condition and controller: collision and follower-collision rates with 95 %
    Wilson intervals, mean impact (closing) speed of the collisions, mean MAIS3+ risk per run, and
    the near-miss rates (min TTC below NEAR_MISS_TTC_S toward the leader, and the follower's)."""
    from analysis.injury import risk_by_group
    from analysis.rates import event_rates

    by = ["config", "condition", "controller"]
    df = df.assign(
        near_miss=df["min_ttc_s"] < NEAR_MISS_TTC_S, follower_near_miss=df["follower_min_ttc_s"] < NEAR_MISS_TTC_S
    )
    r = event_rates(df, events=("collision", "follower_collision", "near_miss", "follower_near_miss"), by=by)
    cell = r.apply(lambda x: f"{100 * x['rate']:.2f} % [{100 * x['ci_low']:.2f}, {100 * x['ci_high']:.2f}]", axis=1)
    wide = r.assign(cell=cell).pivot_table(index=by, columns="event", values="cell", aggfunc="first", sort=False)
    runs = r[r["event"] == "collision"].set_index(by)["runs"]
    risk = risk_by_group(df, by=by).set_index(by)
    imp = df[df["collision"].astype(bool)].groupby(by, sort=False)["impact_relative_speed_kmh"].mean()
    out = pd.DataFrame(
        {
            "runs": runs,
            "collision (95 % CI)": wide["collision"],
            "follower collision (95 % CI)": wide["follower_collision"],
            "mean impact speed (km/h)": imp.reindex(runs.index).round(1),
            "mean MAIS3+ risk": risk["mean_risk"].reindex(runs.index),
            f"min TTC < {NEAR_MISS_TTC_S:g} s (95 % CI)": wide["near_miss"],
            f"follower min TTC < {NEAR_MISS_TTC_S:g} s (95 % CI)": wide["follower_near_miss"],
        }
    )
    return out.reset_index()


def paired_table(df: pd.DataFrame, reference: str = "smc") -> pd.DataFrame:
    """Each other controller against ``reference`` on the same samples: risk difference (other minus
    reference) with Newcombe's paired 95 % interval and the exact McNemar p-value."""
    from analysis.paired import paired_comparison

    rows = []
    for (config, condition), g in df.groupby(["config", "condition"], sort=False):
        for other in CONTROLLERS:
            if other == reference:
                continue
            for event in ("collision", "follower_collision") if config == "traffic" else ("collision",):
                c = paired_comparison(g, other, reference, event=event)
                rows.append(
                    {
                        "config": config,
                        "condition": condition,
                        "event": event,
                        "comparison": f"{other} - {reference}",
                        "only other": c["only_a"],
                        f"only {reference}": c["only_b"],
                        "difference (95 % CI)": f"{100 * c['risk_difference']:+.2f} % "
                        f"[{100 * c['rd_low']:+.2f}, {100 * c['rd_high']:+.2f}]",
                        "McNemar p": c["mcnemar_p"],
                    }
                )
    return pd.DataFrame(rows)


def in_order(rates: pd.DataFrame) -> pd.DataFrame:
    """Rows in CONTROLLERS order (the bars' colours then mean the same controller in every figure)."""
    r = rates.reset_index()
    return r.assign(_k=r["controller"].map(CONTROLLERS.index)).sort_values("_k", kind="stable").drop(columns="_k")


def figures(df: pd.DataFrame, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    from analysis import plots
    from analysis.rates import collision_rates

    paths = []
    df = df.assign(follower_near_miss=df["follower_min_ttc_s"] < NEAR_MISS_TTC_S)
    for label in df["config"].unique():
        g = df[df["config"] == label]
        r = in_order(collision_rates(g, by=["controller", "condition"]))
        fig = plots.rate_bars_figure(
            r,
            "controller",
            "condition",
            title=f"{label}: collision rate per controller and road (95 % Wilson intervals)",
        )
        paths.append(plots.save_png(fig, out / f"rates_{label.replace(' ', '_')}.png"))
    g = df[df["config"] == "traffic"]
    if len(g):  # the traffic collides too seldom to tell the controllers apart; its near misses do
        r = in_order(collision_rates(g, by=["controller", "condition"], event="follower_near_miss"))
        fig = plots.rate_bars_figure(
            r,
            "controller",
            "condition",
            ylabel=f"follower min TTC < {NEAR_MISS_TTC_S:g} s",
            title="traffic: runs whose follower came within "
            f"{NEAR_MISS_TTC_S:g} s TTC of the ego (95 % Wilson intervals)",
        )
        paths.append(plots.save_png(fig, out / "follower_near_misses_traffic.png"))
    lead = df[df["config"] == "lead braking"]
    fig = plots.impact_speed_figure(lead, by="controller", title="lead braking: impact speeds of the collisions")
    paths.append(plots.save_png(fig, out / "impact_speeds_lead.png"))
    return paths


def markdown(df: pd.DataFrame) -> str:
    """``df`` as a GitHub Markdown table (floats to 3 significant digits)."""

    def fmt(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lead-n", type=int, default=512)
    p.add_argument("--traffic-n", type=int, default=64)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("results/comparison"))
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    df = run_all(args.out, args.lead_n, args.traffic_n, args.workers)
    df.to_parquet(args.out / "comparison.parquet")
    table = summary_table(df)
    pairs = paired_table(df)
    text = "## Rates\n\n" + markdown(table) + "\n\n## Paired against smc\n\n" + markdown(pairs) + "\n"
    (args.out / "comparison.md").write_text(text)
    print(text)
    for path in figures(df, args.out):
        print(path)


if __name__ == "__main__":
    main()
