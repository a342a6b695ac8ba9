"""``aeb-cosim report DIR``: a results folder as one self-contained HTML page.

The folder is whatever a command wrote: a batch (``DIR/batch.toml`` and
``DIR/results.parquet/``), an NCAP grid (``DIR/ncap.parquet``) or the paper scenario
(``DIR/summary.json``, ``DIR/trace_<controller>.parquet``). The page, ``DIR/report.html``,
holds its tables as HTML and its figures as embedded PNG (base64 ``data:`` URIs), so it
reads offline, mailed or archived, with nothing beside it. The numbers come from the
:mod:`analysis` functions (pure, over the folder's tables) and the figures from
:mod:`analysis.plots`; this module only reads the folder, calls them and writes the page.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd

from cosim import outputs

REPORT_NAME = "report.html"
KINDS = ("batch", "ncap", "paper")


class ReportError(ValueError):
    """The folder is not one a command of this toolkit wrote (the message says what was looked for)."""


@dataclass
class Section:
    """One part of the page: a heading, then paragraphs, tables and figures in order."""

    title: str
    parts: list[str] = field(default_factory=list)

    def text(self, words: str) -> None:
        self.parts.append(f"<p>{html.escape(words)}</p>")

    def table(self, df: pd.DataFrame, caption: str = "", index: bool = True, floatfmt: str = "{:.4g}") -> None:
        shown = df.copy()
        for c in shown.columns:
            if pd.api.types.is_float_dtype(shown[c]):
                shown[c] = shown[c].map(lambda x: "" if pd.isna(x) else floatfmt.format(x))
        cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
        body = shown.to_html(index=index, border=0, classes="tab", escape=True, na_rep="")
        body = re.sub(r"<table[^>]*>", lambda m: f'<table class="tab">{cap}', body, count=1)  # pandas' own tag varies
        self.parts.append(f'<div class="wide">{body}</div>')  # a wide table scrolls, the page keeps its margin

    def figure(self, fig, caption: str = "") -> None:
        """Embed a matplotlib figure as a PNG data URI (then close it: a report may hold dozens)."""
        import matplotlib.pyplot as plt

        # drawn FIGURE_PX wide whatever its size in inches, so that every chart fills the page alike:
        # the dpi from the tight box's width (it crops, or widens for a legend outside, by a few %)
        box = fig.get_tightbbox(fig.canvas.get_renderer())
        dpi = FIGURE_PX / (box.width + 2 * plt.rcParams["savefig.pad_inches"])
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
        plt.close(fig)
        self.image(buf.getvalue(), caption)

    def image(self, png: bytes, caption: str = "") -> None:
        data = base64.b64encode(png).decode("ascii")
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self.parts.append(
            f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">{cap}</figure>'
        )


#: The width every chart is drawn at and shown at [px] (the page's body is 1100 px).
FIGURE_PX = 1000

_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table.tab { border-collapse: collapse; font-size: .85em; margin: .8em 0; }
table.tab th, table.tab td { padding: .25em .6em; border-bottom: 1px solid #e3e3e3; text-align: right; }
table.tab th { background: #f4f4f4; } caption { text-align: left; font-weight: 600; padding: .3em 0; }
figure { margin: 1em 0; } figure img { width: 100%; max-width: FIGURE_PXpx; height: auto; } figcaption { font-size: .85em; color: #555; }
p.meta { color: #666; font-size: .85em; }
div.wide { overflow-x: auto; max-width: 100%; }
""".replace("FIGURE_PX", str(FIGURE_PX))


def page(title: str, meta: str, sections: list[Section]) -> str:
    """The whole HTML document: a table of contents, then the sections."""
    toc = "".join(f'<li><a href="#s{i}">{html.escape(s.title)}</a></li>' for i, s in enumerate(sections))
    body = "".join(f'<h2 id="s{i}">{html.escape(s.title)}</h2>' + "".join(s.parts) for i, s in enumerate(sections))
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f'<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1><p class="meta">{html.escape(meta)}</p>'
        f"<ul>{toc}</ul>{body}</body></html>"
    )


def folder_kind(folder: Path) -> str:
    """ "batch", "ncap" or "paper", from the files a command leaves in ``folder``."""
    from cosim import batch

    folder = Path(folder)
    if not folder.is_dir():
        raise ReportError(f"{folder} is not a folder; give the output folder of aeb-cosim batch, ncap or paper")
    if (folder / "accelerate.json").is_file() and (folder / "final.parquet").is_file():
        return "accelerated"
    if (folder / batch.RESULTS_DIR).exists() and (folder / batch.BATCH_MANIFEST).is_file():
        return "batch"
    if (folder / "ncap.parquet").is_file():
        return "ncap"
    if (folder / "summary.json").is_file():
        return "paper"
    raise ReportError(
        f"{folder} holds no results of this toolkit: expected {batch.BATCH_MANIFEST} and "
        f"{batch.RESULTS_DIR}/ (aeb-cosim batch), ncap.parquet (aeb-cosim ncap) or "
        "summary.json (aeb-cosim paper / run)"
    )


def build_report(folder: Path) -> Path:
    """Write ``folder/report.html`` for the results in ``folder`` and return its path."""
    folder = Path(folder)
    kind = folder_kind(folder)
    builders: dict[str, Callable[[Path], tuple[str, list[Section]]]] = {
        "batch": batch_sections,
        "accelerated": accelerated_sections,
        "ncap": ncap_sections,
        "paper": paper_sections,
    }
    title, sections = builders[kind](folder)
    meta = f"{kind} results in {folder.resolve().name}/; " + ", ".join(
        f"{k} {v}" for k, v in outputs.versions().items()
    )
    return outputs.write_text(folder / REPORT_NAME, page(title, meta, sections))


# -- the three kinds of folder (filled in below) --------------------------------------------
#: A sampled field with at most this many distinct values is a condition (rates are split by it).
MAX_CONDITION_VALUES = 6
#: Events a batch report gives rates for (where the columns exist).
BATCH_EVENTS = ("collision", "follower_collision", "any_collision")


def _sampled_fields(manifest: dict, df: pd.DataFrame) -> list[str]:
    """The batch's sampled fields, in the configuration's order, that are columns of its table."""
    fields = ((manifest.get("inputs") or {}).get("config") or {}).get("fields") or {}
    return [f for f, spec in fields.items() if f in df.columns and (spec or {}).get("dist") != "fixed"]


def split_fields(df: pd.DataFrame, fields: list[str]) -> tuple[list[str], list[str]]:
    """(conditions, numeric fields): a field with few distinct values splits the rates, a numeric one
    with many can be an axis of a collision map."""
    conditions, numeric = [], []
    for f in fields:
        values = df[f].dropna().unique()
        if 1 < len(values) <= MAX_CONDITION_VALUES:
            conditions.append(f)
        elif len(values) > MAX_CONDITION_VALUES and pd.api.types.is_numeric_dtype(df[f]):
            numeric.append(f)
    return conditions, numeric


def map_axes(df: pd.DataFrame, numeric: list[str], event: str = "collision") -> list[str]:
    """The two numeric fields most associated with ``event`` (largest |correlation| with it), the
    axes of the report's collision map; fewer than two if there are not two, or no events."""
    ok = df[df["status"] == "ok"] if "status" in df else df
    if len(numeric) < 2 or event not in ok or not ok[event].astype(bool).any():
        return []
    y = ok[event].astype(float)
    strength = {f: abs(ok[f].astype(float).corr(y)) for f in numeric}
    strength = {f: v for f, v in strength.items() if v == v}  # NaN: a constant column
    return sorted(strength, key=strength.get, reverse=True)[:2]


def _describe(spec: dict) -> str:
    """A sampled field's distribution in one line, e.g. "uniform(low=30, high=80)"."""
    args = ", ".join(f"{k}={v}" for k, v in spec.items() if k != "dist")
    return f"{spec.get('dist', '?')}({args})"


def _probability(p: float) -> str:
    """A rate per run for a table: 4 decimals, or 3 significant digits below 0.001 (an
    importance-sampled rate of 2.5e-07 is not 0.0000)."""
    return f"{p:.4f}" if p == 0 or abs(p) >= 1e-3 or p != p else f"{p:.3g}"


def compact_rates(tab: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """One row per group, one column per event: "rate [low, high] (events/runs)"."""
    f = _probability
    cell = tab.apply(
        lambda r: (
            f"{f(r['rate'])} [{f(r['ci_low'])}, {f(r['ci_high'])}] ({int(r['events'])}/{int(r['runs'])})"
            if r["runs"]
            else "no runs"
        ),
        axis=1,
    )
    wide = tab.assign(cell=cell).pivot_table(index=by, columns="event", values="cell", aggfunc="first", sort=False)
    return wide.reset_index().rename_axis(columns=None)


#: (column, how it is summarised over a group's runs, its label).
SURROGATES = (
    ("min_ttc_s", 0.05, "min TTC, 5 % quantile [s]"),
    ("min_ttc_s", 0.5, "min TTC, median [s]"),
    ("max_drac_mps2", 0.95, "max DRAC, 95 % quantile [m/s^2]"),
    ("min_thw_s", 0.5, "min THW, median [s]"),
    ("follower_min_ttc_s", 0.05, "follower min TTC, 5 % [s]"),
    ("follower_max_drac_mps2", 0.95, "follower max DRAC, 95 % [m/s^2]"),
    ("follower_min_thw_s", 0.5, "follower min THW, median [s]"),
)


def surrogate_summary(df: pd.DataFrame, by: list[str]) -> pd.DataFrame | None:
    """Quantiles of the surrogate safety measures per group (columns that are all NaN left out);
    None if the table has none of them."""
    ok = df[df["status"] == "ok"] if "status" in df else df
    cols = [(c, q, label) for c, q, label in SURROGATES if c in ok and ok[c].notna().any()]
    if not cols:
        return None
    g = ok.groupby(by, sort=False)
    out = pd.DataFrame({label: g[c].quantile(q) for c, q, label in cols})
    return out.reset_index()


def batch_sections(folder: Path) -> tuple[str, list[Section]]:
    """A batch: what was sampled, rates with intervals per controller and condition, paired
    differences, impact speeds, injury risk, and a collision map over the two parameters most
    associated with a collision."""
    from cosim import batch

    manifest = batch.read_batch_manifest(folder) or {}
    config = (manifest.get("inputs") or {}).get("config") or {}
    df = read_results(folder / batch.RESULTS_DIR)
    if df.empty:
        raise ReportError(f"{folder / batch.RESULTS_DIR} holds no rows yet")
    fields = _sampled_fields(manifest, df)
    conditions, numeric = split_fields(df, fields)
    # rows in a stated order: controllers as the configuration lists them, then each condition's values sorted
    order = [c for c in (config.get("controllers") or []) if c in set(df["controller"])]
    order += [c for c in df["controller"].unique() if c not in order]
    df = df.assign(controller=pd.Categorical(df["controller"], categories=order, ordered=True))
    df = df.sort_values(["controller", *conditions, "sample_id"], kind="stable").reset_index(drop=True)
    df["controller"] = df["controller"].astype(str)
    # every combination of the conditions while there are few; else the tables go by controller
    # and each condition gets its own rate table (a cell per combination would hold a run or two)
    combos = df[conditions].drop_duplicates().shape[0] if conditions else 1
    by = ["controller", *conditions] if combos <= MAX_CONDITION_VALUES else ["controller"]
    secs = [_overview_section(folder, config, df, fields), _rates_section(df, by, conditions, combos)]
    secs += [s for s in (_exposure_section(df), _paired_section(df, by)) if s is not None]
    secs.append(_impact_section(df, by))
    secs += [s for s in (_surrogate_section(df, by),) if s is not None]
    secs += [s for s in (_map_section(df, numeric, secs[-1]), _replay_section(df, fields)) if s is not None]
    return f"AEB batch: {config.get('name', folder.name)}", secs


def _overview_section(folder: Path, config: dict, df: pd.DataFrame, fields: list) -> Section:
    """What the batch was: its samples, the base scenario, the controllers, the sampled fields, failures."""
    sec = Section("The batch")
    n_samples = df["sample_id"].nunique()
    sec.text(
        f"{config.get('name', folder.name)}: {n_samples} samples (of n = {config.get('n', '?')}, seed "
        f"{config.get('seed', '?')}, method {config.get('method', '?')}) of the base scenario "
        f"{config.get('base', '?')!r}, each run by every controller ({', '.join(map(str, df['controller'].unique()))}) "
        "on the same resolved scenario with the same random streams, so the comparisons are paired."
    )
    specs = config.get("fields") or {}
    if fields:
        sec.table(
            pd.DataFrame({"field": fields, "distribution": [_describe(specs.get(f) or {}) for f in fields]}),
            "sampled fields",
            index=False,
        )
    failed = df[df["status"] != "ok"] if "status" in df else df.iloc[:0]
    if len(failed):
        sec.text(f"{len(failed)} row(s) failed to run (not counted in any rate); the first errors:")
        sec.table(failed[["sample_id", "controller", "error"]].head(10), index=False)
    return sec


def _rates_section(df: pd.DataFrame, by: list, conditions: list, combos: int) -> Section:
    """Rates with intervals per controller and condition (a table per condition when the
    combinations are too many), and their bars."""
    from analysis import plots, rates

    weighted = "weight" in df and not (df["weight"] == 1.0).all()
    sec = Section("Rates with 95 % intervals")
    if weighted:
        sec.text(
            "The samples were drawn from a proposal tilted toward collisions; every rate is the "
            "importance-sampling estimate with the likelihood-ratio weights (column weight)."
        )
    events = [e for e in BATCH_EVENTS if e in df or e in rates.DERIVED_EVENTS]
    if weighted:
        tab = pd.concat(
            {e: rates.collision_rates(df, by=by, event=e) for e in events if e in df}, names=["event"]
        ).reset_index()
    else:
        tab = rates.event_rates(df, events=tuple(events), by=by)
    sec.table(
        compact_rates(tab, by),
        "rate [95 % interval] (events / runs)"
        + ("" if weighted else ", Wilson score interval")
        + "; rows by controller in the configuration's order"
        + (", then " + ", ".join(by[1:]) if len(by) > 1 else ""),
        index=False,
    )
    if conditions and by == ["controller"]:
        sec.text(
            f"The conditions ({', '.join(conditions)}) make {combos} combinations, too many for one "
            "table's cells to hold enough runs: each gets its own table below."
        )
        for cond in conditions:
            b = ["controller", cond]
            t = rates.collision_rates(df, by=b) if weighted else rates.event_rates(df, events=tuple(events), by=b)
            if weighted:
                t = t.assign(event="collision")
            sec.table(compact_rates(t, b), f"by controller and {cond}", index=False)
    # the bars' clusters: every combination of the conditions while there are few, else one figure
    # per condition (nine clusters of four bars is already hard to read)
    bars = df.copy()
    if conditions and bars[conditions].drop_duplicates().shape[0] <= MAX_CONDITION_VALUES:
        bars["condition"] = bars[conditions].astype(str).agg(", ".join, axis=1)
        splits = [("condition", ", ".join(conditions))]
    else:
        splits = [(c, c) for c in conditions]
    for e in ("collision", "follower_collision"):
        if e not in bars or not (e == "collision" or bars[e].astype(bool).any()):
            continue
        if not bars[e].astype(bool).any():  # bars of height 0 show nothing but their whiskers: say it instead
            sec.text(
                f"No run had a {e.replace('_', ' ')}: every rate is 0, and the table gives each group's "
                "upper 95 % bound."
            )
            continue
        for column, label in splits or [(None, "")]:
            r = rates.collision_rates(bars, by=["controller", column] if column else "controller", event=e)
            sec.figure(
                plots.rate_bars_figure(r, "controller", column, ylabel=f"{e.replace('_', ' ')} rate"),
                f"{e.replace('_', ' ')} rate per controller" + (f" and {label}" if label else ""),
            )
    return sec


def _paired_section(df: pd.DataFrame, by: list) -> Section | None:
    """The paired differences of every pair of controllers (None with one controller)."""
    from analysis import paired

    if df["controller"].nunique() > 1:
        sec = Section("Paired differences")
        sec.text(
            "Each pair of controllers on the same samples: both collide, only one, neither; the exact "
            "McNemar test (its p-value, and adjusted by Holm's method over every test of the table: "
            "mcnemar_p_holm) and the risk difference with Newcombe's paired interval (method 10)."
        )
        shown = 0
        for e in ("collision", "follower_collision"):
            if e in df and df[e].astype(bool).any():
                sec.table(paired.pairwise_table(df, event=e, by=by[1:] or None), f"paired: {e}", index=False)
                shown += 1
        if not shown:
            sec.text(
                "No run had a collision or a follower collision: there is no discordant pair, every "
                "paired difference is 0 and there is nothing to test."
            )
        return sec
    return None


def _impact_section(df: pd.DataFrame, by: list) -> Section:
    """MAIS3+ risk per group, and the collisions' impact speeds with their figures."""
    from analysis import injury, plots

    sec = Section("Impact speed and injury risk")
    sec.text(
        "MAIS3+ risk per run from the car-occupant curve of Lubbe, Wu and Jeppsson (2022) at the closing "
        f"speed of the first contact (occupant age {injury.DEFAULT_AGE_YEARS} years; 0 without contact), "
        "so a controller that only lowers the impact speed gets credit."
    )
    sec.table(
        injury.risk_by_group(df, by=by),
        "MAIS3+ risk per run (mean, its standard error, and the mean over collisions)",
        index=False,
    )
    if df["collision"].astype(bool).any():
        sec.table(
            injury.impact_speed_summary(df, by=by), "impact (closing) speed of the collisions [km/h]", index=False
        )
        sec.figure(plots.impact_speed_figure(df, by="controller"), "impact speeds: histogram and ECDF")
        sec.figure(
            plots.injury_risk_figure(
                impact_speeds_kmh=df.loc[df["collision"].astype(bool), "impact_relative_speed_kmh"].dropna()
            ),
            "MAIS3+ risk against closing speed, with the runs' impact speeds",
        )
    else:
        sec.text(
            "No run collided, so there are no impact speeds to show (no histogram or ECDF), and no "
            "collision probability map below."
        )
    return sec


def _exposure_section(df: pd.DataFrame) -> Section | None:
    """Rates per million vehicle-km and vehicle-hours per controller, and their ratios to the baseline
    ``none`` where it ran (None for results without the exposure column)."""
    from analysis.exposure import exposure_rates, rate_ratios
    from analysis.tables import is_weighted

    from analysis.rates import failed_mask

    if "distance_m" not in df.columns or df.loc[~failed_mask(df), "distance_m"].isna().any():
        return None  # results from before the exposure was recorded (or a mix of old and new parts)
    events = [
        e
        for e in ("collision", "follower_collision", "cut_in_collision", "conflict", "n_activations")
        if e == "conflict" or e in df
    ]
    km = exposure_rates(df, events=events, by="controller", per="km")
    hours = exposure_rates(df, events=events, by="controller", per="h")
    tab = km[["controller", "event", "runs", "events", "exposure"]].rename(columns={"exposure": "vehicle-km"})
    tab["per million km"] = [f"{r:,.4g} [{lo:,.4g}, {hi:,.4g}]" for r, lo, hi in zip(km.rate, km.ci_low, km.ci_high)]
    tab["per million h"] = [
        f"{r:,.4g} [{lo:,.4g}, {hi:,.4g}]" for r, lo, hi in zip(hours.rate, hours.ci_low, hours.ci_high)
    ]
    sec = Section("Rates per exposure")
    sec.text(
        "Events per million vehicle-km and per million vehicle-hours that the ego drove in the measured "
        "windows (95 % exact Poisson intervals; Fay and Feuer's for importance-sampled rows): collision = "
        "the ego struck its leader, follower_collision = the vehicle behind struck the ego, cut_in_collision = "
        "the ego struck a leader that cut in within 5 s before, conflict = a run "
        "with TTC below 1.5 s or DRAC above 3.35 m/s^2, n_activations = AEB interventions."
    )
    sec.table(tab, index=False)
    weighted = is_weighted(df)
    if weighted:
        ok = df[~failed_mask(df)]
        tab_w, ratios_w = weighted_rate_tables(ok, 0.9)
        sec.text(
            "Importance-sampled rows: the rates as sum(w k) / sum(w x) with the ratio estimator's 90 % "
            "interval (narrower than Fay and Feuer's above, which bound the largest weight), MAIS3+ per "
            "million km, and each controller's paired ratio to the baseline (no AEB) where it ran."
        )
        sec.table(tab_w, index=False)
        if ratios_w is not None:
            sec.table(ratios_w, index=False)
    if "none" in set(df["controller"]) and df["controller"].nunique() > 1 and not weighted:
        ratios = rate_ratios(df, reference="none", events=[e for e in events if e != "n_activations"])
        ratios["ratio to none"] = [
            f"{r:.3g} [{lo:.3g}, {hi:.3g}]" for r, lo, hi in zip(ratios.ratio, ratios.ci_low, ratios.ci_high)
        ]
        sec.text(
            "Each controller's rate per km over the baseline's (no AEB), with the exact conditional "
            "interval (conservative on the same samples)."
        )
        sec.table(ratios[["controller", "event", "events", "ref_events", "ratio to none"]], index=False)
    return sec


def _surrogate_section(df: pd.DataFrame, by: list) -> Section | None:
    """Surrogate safety quantiles per group (None without the columns)."""
    sur = surrogate_summary(df, by)
    if sur is not None:
        sec = Section("Surrogate safety")
        sec.text(
            "Per run: min TTC (gap / closing speed while closing), max DRAC (closing^2 / (2 gap), the "
            "deceleration that would just avoid the crash) and min time headway (gap / ego speed) toward "
            "the leader; the same from the follower toward the ego where there is one. Quantiles over "
            "the runs of each group (a run that never closes in has no TTC or DRAC and is left out)."
        )
        sec.table(sur, index=False)
        return sec
    return None


def _map_section(df: pd.DataFrame, numeric: list, last: Section) -> Section | None:
    """A collision map per colliding controller over the two sampled parameters most associated
    with a collision; without two such parameters, None and a line in ``last`` saying why."""
    from analysis import collision_maps, plots

    axes = map_axes(df, numeric)
    if not axes and df["collision"].astype(bool).any():
        last.text(
            "No collision probability map: it needs two numeric sampled fields with more than "
            f"{MAX_CONDITION_VALUES} distinct values"
            + (f" (this batch has {len(numeric)}: {', '.join(numeric)})" if numeric else " (this batch has none)")
            + "."
        )
    if axes:
        x, y = axes
        sec = Section(f"Collision probability over {x} and {y}")
        sec.text(
            "The two sampled parameters most associated with a collision. Cells: collisions / runs in "
            "quantile bins of each controller's runs; contours: a logistic regression on the two parameters (linear terms) fitted to the same runs."
        )
        for c, g in df.groupby("controller", sort=False):
            if not g["collision"].astype(bool).any():
                continue
            cells = collision_maps.binned_map(g, x, y, bins=5)
            try:  # linear terms: a few events cannot carry a quadratic surface
                surface = collision_maps.logistic_surface(g, x, y, terms="linear").grid
            except Exception as exc:  # a separable or degenerate fit: the map without its contours
                surface = None
                sec.text(f"{c}: no logistic surface ({exc})")
            sec.figure(plots.collision_map_figure(cells, x, y, surface=surface, title=f"{c}"), f"{c}: collision map")
        return sec
    return None


def _replay_section(df: pd.DataFrame, fields: list) -> Section | None:
    """The colliding samples and the replay command (None without a collision)."""
    collided = df[df["collision"].astype(bool)]
    if len(collided):
        sec = Section("Replaying a run")
        sec.text("Any sample runs again alone, with its trace: aeb-cosim batch DIR --replay ID. Colliding samples:")
        sec.table(collided[["sample_id", "controller", *fields, "impact_relative_speed_kmh"]].head(20), index=False)
        return sec
    return None


#: Events an accelerated batch's report gives weighted rates for (where the columns exist), besides
#: MAIS3+ and conflicts (TTC < 1.5 s or DRAC > 3.35 m/s^2, :data:`analysis.exposure.CONFLICTS`).
ACCELERATED_EVENTS = ("collision", "follower_collision", "cut_in_collision")


def weighted_rate_tables(df: pd.DataFrame, conf: float) -> tuple[pd.DataFrame, pd.DataFrame | None]:
    """Importance-sampled rows: each controller's weighted rate per million km of each event and of
    MAIS3+ (:func:`analysis.importance.weighted_rate`), and, where ``none`` ran, each other
    controller's paired ratio to it (:func:`analysis.importance.weighted_rate_ratio`)."""
    from analysis.exposure import event_counts
    from analysis.importance import weighted_rate, weighted_rate_ratio
    from analysis.injury import run_risk

    df = df.assign(mais3=run_risk(df))
    if "min_ttc_s" in df and "max_drac_mps2" in df:
        df = df.assign(conflict=event_counts(df, "conflict"))
    rows = []
    km = df["distance_m"] / 1000.0
    for c in df["controller"].unique():
        m = df["controller"] == c
        for e in [*(e for e in ACCELERATED_EVENTS if e in df), "mais3", *(["conflict"] if "conflict" in df else [])]:
            r = weighted_rate(df.loc[m, e].astype(float), km[m], df.loc[m, "weight"], conf)
            rows.append(
                {
                    "controller": c,
                    "event": e,
                    "per million km": f"{1e6 * r['rate']:,.4g} [{1e6 * r['low']:,.4g}, {1e6 * r['high']:,.4g}]",
                    "half-width / rate": f"{r['rel_half_width']:.2f}",
                    "event rows": r["events"],
                    "runs": r["runs"],
                    "km simulated": round(r["exposure"]),
                }
            )
    if not ("none" in set(df["controller"]) and df["controller"].nunique() > 1):
        return pd.DataFrame(rows), None
    base = df[df["controller"] == "none"].set_index("sample_id")
    ratios = []
    for c in [c for c in df["controller"].unique() if c != "none"]:
        other = df[df["controller"] == c].set_index("sample_id")
        ids = base.index.intersection(other.index)
        for e in [e for e in ACCELERATED_EVENTS if e in df]:

            def part(t, e=e, ids=ids):
                t = t.loc[ids]
                return {"events": t[e].astype(float), "exposure": t["distance_m"] / 1e3, "weights": t["weight"]}

            r = weighted_rate_ratio(part(other), part(base), conf)
            ratios.append(
                {"controller": c, "event": e, "ratio to none": f"{r['ratio']:.3g} [{r['low']:.3g}, {r['high']:.3g}]"}
            )
    return pd.DataFrame(rows), pd.DataFrame(ratios)


def accelerated_sections(folder: Path) -> tuple[str, list[Section]]:
    """An accelerated batch (:mod:`cosim.batch.accelerate`): its rounds, the weighted rates per
    million km of each controller with their ratios to ``none`` (paired), MAIS3+ per million km,
    and the crashes' impact speeds."""
    state = _read_json(folder / "accelerate.json") or {}
    estimate = _read_json(folder / "estimate.json") or {}
    spec = state.get("accelerate") or {}
    config = state.get("config") or {}
    conf = float(spec.get("confidence", 0.9))
    df = pd.read_parquet(folder / "final.parquet")
    df = df[df["status"] == "ok"].reset_index(drop=True)
    if df.empty:
        raise ReportError(f"{folder / 'final.parquet'} holds no rows that ran")
    over = Section("The accelerated batch")
    over.text(
        f"{config.get('name', folder.name)}: base scenario {config.get('base', '?')!r}, {config.get('n', '?')} samples "
        f"per round, controllers {', '.join(config.get('controllers', []))}. The proposal over the traffic's events "
        f"was tuned for {spec.get('controller', '?')!r} by the cross-entropy method in "
        f"{len(state.get('pilots', []))} pilot round(s); the final round ran in steps until the relative "
        f"half-width of its {spec.get('event', 'collision')} rate at {100 * conf:.0f} % was at most "
        f"{spec.get('rel_half_width', '?')} (docs/rare-events.md)."
    )
    pilots = pd.DataFrame(
        [
            {
                "round": p["round"],
                "rows": p["rows"],
                "events": p["events"],
                "level (min TTC) [s]": p["level"],
                "elite": p["elite"],
                "proposal": ", ".join(f"{k} = {v:.3g}" for k, v in p["proposal"].items()),
            }
            for p in state.get("pilots", [])
        ]
    )
    if len(pilots):
        over.table(pilots, "pilot rounds: the proposal each ran and what it found", index=False)
    if estimate:
        over.text(
            f"{estimate['controller']}: {estimate['simulated_km']:.0f} km simulated (pilots included) where plain "
            f"Monte Carlo would need {estimate['plain_mc_km']:.3g} km at the estimated rate: "
            f"{estimate['km_gain']:.3g}x fewer, in {estimate['wall_time_s'] / 60:.1f} min of wall time; the goal "
            + ("was reached." if estimate.get("reached") else "was NOT reached (max_samples).")
        )
    rates = Section("Rates per million km (importance-sampled)")
    rates.text(
        f"sum(w k) / sum(w x) over the final round's rows (w the exact likelihood ratio of the traffic's events), "
        f"{100 * conf:.0f} % intervals from the ratio estimator's standard error; MAIS3+ = the expected number of "
        "occupants with MAIS3+ injuries per million km (the Lubbe et al. risk at each crash's closing speed)."
    )
    tab, ratios = weighted_rate_tables(df, conf)
    rates.table(tab, index=False)
    if ratios is not None:
        rates.text("Each controller's rate over the baseline's (no AEB) on the same samples, paired (delta method).")
        rates.table(ratios, index=False)
    impact = _impact_section(df, ["controller"])
    impact.text(
        "The impact speeds above are the crashes as sampled under the proposal (unweighted); the weighted "
        "MAIS3+ rate is in the table of rates."
    )
    return f"AEB accelerated batch: {config.get('name', folder.name)}", [over, rates, impact]


def ncap_sections(folder: Path) -> tuple[str, list[Section]]:
    """An NCAP grid: the Euro NCAP 2026 score per family and controller, the coloured matrix, the tests."""
    from analysis import ncap_score, plots

    df = read_results(folder / "ncap.parquet")
    scored = ncap_score.score_cells(df)
    sec = Section("Euro NCAP 2026 car-to-car rear score")
    sec.text(
        "As Euro NCAP's 2026 rating calculator scores it: a colour per test from the relative impact "
        "speed at its ego-speed row, points per colour, the family's points available, and the low-speed "
        "gate (a CCRs test at <= 20 km/h that is not avoided zeroes the score). Only the 100 % overlap "
        "is simulated."
    )
    sec.table(ncap_score.ncap_scores(df), index=False)
    sec.figure(plots.ncap_matrix_figure(scored), "the grid as Euro NCAP shows it (impact speed in the cell)")
    secs = [sec]
    sec = Section("Tests")
    show = [
        c
        for c in (
            "controller",
            "test_id",
            "ego_speed_kmh",
            "target_speed_kmh",
            "collision",
            "impact_relative_speed_kmh",
            "min_gap_m",
            "colour",
            "points",
            "error",
        )
        if c in scored
    ]
    sec.table(scored[show], index=False)
    secs.append(sec)
    return "AEB Euro NCAP car-to-car rear", secs


def paper_sections(folder: Path) -> tuple[str, list[Section]]:
    """The paper scenario (``aeb-cosim paper``: a list of summaries, one per controller, and
    Figures 3-12) or one scenario (``aeb-cosim run``: one summary and its trace)."""
    from cosim.paper import PAPER_REPORTS

    summary = _read_json(folder / "summary.json")
    manifest = outputs.read_manifest(folder) or {}
    command = manifest.get("command", "paper" if isinstance(summary, list) else "run")
    rows = summary if isinstance(summary, list) else [summary]
    sec = Section("Outcome")
    if command == "paper":
        sec.text(
            "The paper's scenario (section 3): both cars at 100 km/h, the lead 10 m ahead brakes at 8 m/s^2 "
            "to a stop; mu = 0.9, margin 1 m. Ours beside what the paper reports (Figures 3-12)."
        )
        table = {}
        for r in rows:
            c = r.get("controller", "?")
            table[f"{c} ours"] = {k: v for k, v in r.items() if k != "controller"}
            table[f"{c} paper"] = PAPER_REPORTS.get(c, {})
        frame = pd.DataFrame(table).astype(object)
        for col in frame.columns:  # what the paper does not give is said so, not NaN
            if col.endswith(" paper"):
                frame[col] = frame[col].where(frame[col].notna(), "not given")
        sec.text(
            "The paper's values as it states them (the final gap: \"the desired relative distance of 1 "
            'meter"; the slip errors: "near 0%" and "approximately 4.4%"); its times are read off '
            "Figures 4 and 9."
        )
        sec.table(frame)
    else:
        sec.table(pd.DataFrame({"value": rows[0]}))
    sections = [sec]
    figs = sorted((folder / "figures").glob("*.png")) if (folder / "figures").is_dir() else []
    if figs:
        fsec = Section("Figures")
        for f in figs:
            fsec.image(f.read_bytes(), f.stem.replace("_", " "))
        sections.append(fsec)
    name = rows[0].get("scenario", "paper") if rows else "paper"
    return (f"AEB {command}: {name}", sections)


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read it as this toolkit's JSON ({type(exc).__name__}: {exc})") from None


def read_results(path: Path) -> pd.DataFrame:
    """A results table: one Parquet file (``ncap.parquet``) or a batch's folder of parts
    (``results.parquet/``, every file of it that pyarrow would read). A damaged or foreign file
    is a :class:`ReportError` that names it, instead of a reader's traceback."""
    import pyarrow.parquet as pq

    path = Path(path)
    files = [path]
    if path.is_dir():
        files = sorted(f for f in path.iterdir() if not f.name.startswith((".", "_")))
        stray = [f for f in files if not (f.is_file() and f.name.startswith("part-") and f.suffix == ".parquet")]
        if stray:
            raise ReportError(
                f"{stray[0]}: not a part of this toolkit's results (a stray file in {path.name}/); "
                "move it out of the folder"
            )
    for f in files:
        try:
            pq.read_table(f)
        except Exception as exc:  # noqa: BLE001 - whatever the reader says, the file is not a readable table
            raise ReportError(f"{f}: damaged or not a Parquet file ({type(exc).__name__}: {exc})") from None
    return pd.read_parquet(path)
