"""Figures over result tables: collision maps, rate bars, impact speeds, injury risk, NCAP matrix.

Pure functions over pandas DataFrames (no simulation), matplotlib's headless Agg backend.
Each returns the :class:`matplotlib.figure.Figure` (to embed in a report, or to save with
:func:`save_png`); the caller closes it (``plt.close(fig)``).

* :func:`collision_map_figure`: a binned collision-probability map, cells coloured by rate
  and annotated with events/runs, optionally with a fitted surface as contour lines;
* :func:`rate_bars_figure`: rates with their confidence intervals per group and condition
  (the table :func:`analysis.rates.collision_rates` returns);
* :func:`impact_speed_figure`: histograms and ECDFs of the impact speed of contacts;
* :func:`injury_risk_figure`: MAIS3+ risk against closing speed (the risk function of
  :mod:`analysis.injury` or one passed in), with the runs' impact speeds as a rug;
* :func:`ncap_matrix_figure`: the Euro NCAP coloured matrix (rows VUT speed, columns the test
  family / target variant), annotated with the relative impact speed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

#: Impact-speed columns, in the order they are looked for (relative first: what NCAP scores).
IMPACT_COLUMNS = ("impact_relative_speed_kmh", "impact_speed_kmh")
#: The Euro NCAP cell colours, best to worst, as drawn.
NCAP_COLOURS = {"green": "#3aa935", "yellow": "#f5e616", "orange": "#f39200", "brown": "#8b5a2b", "red": "#d7191c"}


def save_png(fig: Figure, path: Path, dpi: int = 110) -> Path:
    """Save ``fig`` as PNG at ``path`` (folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def _need(df: pd.DataFrame, columns: Sequence[str], arg: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{arg}: missing column(s) {missing}; columns are {list(map(str, df.columns))}")


def _text_colour(rgb) -> str:
    r, g, b = to_rgb(rgb)
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


# -- collision map ---------------------------------------------------------------------------
def _bin_column(df: pd.DataFrame, name: str, axis: str) -> pd.Series:
    for c in (f"{axis}_bin", f"{name}_bin", name):
        if c in df.columns:
            return df[c]
    raise ValueError(
        f"map_df: no {axis} bin column: expected one of '{axis}_bin', '{name}_bin' or '{name}' "
        f"(as index level or column); columns are {list(map(str, df.columns))}"
    )


def _edges(values: pd.Series, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """(edges, the cell index of each row) for bins given as pandas Intervals or as bin-centre floats."""
    if isinstance(values.dtype, pd.IntervalDtype) or (len(values) and isinstance(values.iloc[0], pd.Interval)):
        iv = pd.IntervalIndex(values)
        uniq = iv.unique().sort_values()
        if len(uniq) > 1 and not (uniq.right[:-1] <= uniq.left[1:]).all():
            raise ValueError(f"map_df: the {axis} bins overlap")
        edges = np.unique(np.r_[uniq.left.to_numpy(float), uniq.right.to_numpy(float)])
        return edges, np.searchsorted(edges, iv.left.to_numpy(float), side="right") - 1
    centres = pd.to_numeric(values, errors="raise").to_numpy(float)
    uniq = np.unique(centres)
    if len(uniq) == 1:
        half = 0.5 if uniq[0] == 0 else abs(uniq[0]) * 0.05
        edges = np.array([uniq[0] - half, uniq[0] + half])
    else:
        mid = (uniq[1:] + uniq[:-1]) / 2
        edges = np.r_[uniq[0] - (mid[0] - uniq[0]), mid, uniq[-1] + (uniq[-1] - mid[-1])]
    return edges, np.searchsorted(uniq, centres)


def collision_map_figure(
    map_df: pd.DataFrame,
    x: str,
    y: str,
    surface: pd.DataFrame | None = None,
    levels: Sequence[float] = (0.01, 0.1, 0.5, 0.9),
    title: str | None = None,
    cmap: str = "magma_r",
) -> Figure:
    """A binned collision-probability map: cells coloured by ``rate``, annotated ``events/runs``.

    Parameters
    ----------
    map_df
        One row per cell with the bins as index levels or columns named ``x_bin`` and ``y_bin``
        (or ``<x>_bin`` / ``<y>_bin``, or ``x`` / ``y`` themselves), each holding pandas
        Intervals or bin-centre floats, and the columns ``runs``, ``events``, ``rate``
        (``ci_low`` / ``ci_high`` are accepted and not drawn: the cell's n is). Cells absent from
        the table are left blank (no runs).
    x, y
        Names of the two variables (axis labels; the ``<x>_bin`` look-up).
    surface
        Optional fitted probability surface, e.g. a logistic fit: columns ``x``, ``y`` (or the
        variables' own names) and ``p``, on a rectangular grid; drawn as labelled contour lines at
        ``levels``.
    """
    df = map_df.reset_index() if any(n is not None for n in map_df.index.names) else map_df.copy()
    _need(df, ("runs", "events", "rate"), "map_df")
    if df.empty:
        raise ValueError("map_df: no cells")
    xe, xi = _edges(_bin_column(df, x, "x"), "x")
    ye, yi = _edges(_bin_column(df, y, "y"), "y")
    grid = np.full((len(ye) - 1, len(xe) - 1), np.nan)
    grid[yi, xi] = df["rate"].to_numpy(float)
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    vmax = max(float(np.nanmax(grid)) if np.isfinite(grid).any() else 1.0, 1e-9)
    mesh = ax.pcolormesh(
        xe, ye, np.ma.masked_invalid(grid), cmap=cmap, vmin=0.0, vmax=vmax, edgecolors="0.85", linewidth=0.5
    )
    cbar = fig.colorbar(mesh, ax=ax)
    cbar.set_label("collision rate (events / runs)")
    small = len(df) > 60
    for cx, cy, k, n, r in zip(xi, yi, df["events"], df["runs"], df["rate"]):
        xc, yc = (xe[cx] + xe[cx + 1]) / 2, (ye[cy] + ye[cy + 1]) / 2
        colour = _text_colour(mesh.cmap(mesh.norm(r))) if np.isfinite(r) else "black"
        ax.text(xc, yc, f"{int(k)}/{int(n)}", ha="center", va="center", fontsize=6 if small else 8, color=colour)
    if surface is not None:
        sx = "x" if "x" in surface.columns else x
        sy = "y" if "y" in surface.columns else y
        _need(surface, (sx, sy, "p"), "surface")
        piv = surface.pivot_table(index=sy, columns=sx, values="p")
        cs = ax.contour(
            piv.columns.to_numpy(float),
            piv.index.to_numpy(float),
            piv.to_numpy(float),
            levels=sorted(levels),
            colors="tab:cyan",
            linewidths=1.3,
        )
        ax.clabel(cs, fmt=lambda v: f"p = {v:g}", fontsize=7)
        ax.plot([], [], color="tab:cyan", label="fitted surface (contours of p)")
        ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    runs = int(df["runs"].sum())
    ax.set_title(
        title
        or f"Collision rate by {x} and {y}: {int(df['events'].sum())} events in {runs} runs (cell text: events/runs)",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


# -- rates -----------------------------------------------------------------------------------
def _ordered(values: pd.Series) -> list:
    """The distinct values in their natural order: a categorical's categories, else sorted, else as they come."""
    if isinstance(values.dtype, pd.CategoricalDtype):
        return [c for c in values.cat.categories if c in set(values)]
    seen = list(dict.fromkeys(values))
    try:
        return sorted(seen)
    except TypeError:
        return seen


def rate_bars_figure(
    rates_df: pd.DataFrame,
    group: str,
    condition: str | None = None,
    title: str | None = None,
    ylabel: str = "collision rate",
) -> Figure:
    """Rates with their confidence-interval error bars, one bar per ``group`` (e.g. controller)
    within each ``condition`` (x axis; one cluster if None).

    ``rates_df`` is what :func:`analysis.rates.collision_rates` returns: indexed (or with columns)
    by the group keys, columns ``rate``, ``ci_low``, ``ci_high`` and, if present, ``events`` /
    ``runs`` (written above each bar).
    """
    df = rates_df.reset_index() if any(n is not None for n in rates_df.index.names) else rates_df.copy()
    keys = [group] + ([condition] if condition else [])
    _need(df, [*keys, "rate", "ci_low", "ci_high"], "rates_df")
    groups = list(dict.fromkeys(df[group]))
    conds = _ordered(df[condition]) if condition else [None]
    width = 0.8 / len(groups)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(conds) * max(1, len(groups)) + 2), 4.5))
    colours = plt.get_cmap("tab10")
    for gi, g in enumerate(groups):
        sub = df[df[group] == g]
        if condition:
            sub = sub.set_index(condition).reindex(conds).reset_index()
        pos = np.arange(len(conds)) + (gi - (len(groups) - 1) / 2) * width
        rate = sub["rate"].to_numpy(float)
        err = np.vstack([rate - sub["ci_low"].to_numpy(float), sub["ci_high"].to_numpy(float) - rate])
        ax.bar(pos, rate, width * 0.9, color=colours(gi % 10), label=str(g), zorder=2)
        ax.errorbar(pos, rate, yerr=np.clip(err, 0, None), fmt="none", ecolor="black", capsize=3, lw=1, zorder=3)
        if {"events", "runs"} <= set(sub.columns):
            for p, hi, k, n in zip(pos, sub["ci_high"], sub["events"], sub["runs"]):
                if pd.notna(k) and pd.notna(n):
                    ax.annotate(
                        f"{int(k)}/{int(n)}",
                        (p, hi),
                        xytext=(0, 2),
                        textcoords="offset points",
                        ha="center",
                        va="bottom",
                        fontsize=7,
                    )
    ax.set_xticks(np.arange(len(conds)))
    ax.set_xticklabels(
        [str(c) for c in conds] if condition else [""],
        rotation=30 if len(conds) > 5 else 0,
        ha="right" if len(conds) > 5 else "center",
    )
    if condition:
        ax.set_xlabel(condition)
    ax.set_ylabel(ylabel)
    top = float(np.nanmax(df["ci_high"].to_numpy(float))) if len(df) else 1.0
    ax.set_ylim(0, min(1.0, top) * 1.15 if top > 0 else 0.05)  # room for the events/runs text above 1.0
    ax.set_yticks([t for t in ax.get_yticks() if t <= 1.0 + 1e-9])
    ax.grid(axis="y", alpha=0.3, zorder=0)
    ax.legend(title=group, fontsize=8)
    ax.set_title(
        title
        or f"{ylabel} per {group}"
        + (f" and {condition}" if condition else "")
        + " (bars: confidence interval; text: events/runs)",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


# -- impact speeds ---------------------------------------------------------------------------
def impact_speed_column(df: pd.DataFrame, column: str | None = None) -> str:
    """The impact-speed column to use: ``column``, else the first of :data:`IMPACT_COLUMNS` present."""
    if column is not None:
        _need(df, [column], "df")
        return column
    for c in IMPACT_COLUMNS:
        if c in df.columns:
            return c
    raise ValueError(f"df: no impact-speed column; expected one of {list(IMPACT_COLUMNS)}")


def contacts(df: pd.DataFrame, column: str) -> pd.DataFrame:
    """The rows that are contacts: ``collision`` true (if the column exists), an impact speed, no ``error``."""
    ok = df[column].notna()
    if "collision" in df.columns:
        ok &= df["collision"].fillna(False).astype(bool)
    if "error" in df.columns:
        ok &= df["error"].isna() | df["error"].astype(str).eq("")
    return df[ok]


def impact_speed_figure(
    df: pd.DataFrame,
    by: str | None = "controller",
    column: str | None = None,
    bins: int | Sequence[float] = 15,
    title: str | None = None,
) -> Figure:
    """Histogram (left) and ECDF (right) of the impact speed of contacts [km/h], per ``by`` group.

    ``df``: one row per run (e.g. a batch or NCAP table); only contacts are drawn (see
    :func:`contacts`); the legend gives contacts / runs of each group.
    """
    col = impact_speed_column(df, column)
    if by is not None:
        _need(df, [by], "df")
    hit = contacts(df, col)
    groups = list(dict.fromkeys(df[by])) if by else [None]
    speeds = hit[col].astype(float)
    edges: int | Sequence[float] | np.ndarray = bins
    if np.ndim(bins) == 0:  # a number of bins
        hi = float(speeds.max()) if len(speeds) else 1.0
        edges = np.linspace(0.0, max(hi, 1.0) * 1.02, int(cast(int, bins)) + 1)
    fig, (ah, ae) = plt.subplots(1, 2, figsize=(10, 4.2))
    colours = plt.get_cmap("tab10")
    for gi, g in enumerate(groups):
        sel = hit if g is None else hit[hit[by] == g]
        n_runs = len(df) if g is None else int((df[by] == g).sum())
        v = np.sort(sel[col].to_numpy(float))
        label = f"{g if g is not None else 'all'}: {len(v)} contacts / {n_runs} runs"
        c = colours(gi % 10)
        if len(v):
            ah.hist(v, bins=edges, histtype="step", lw=1.6, color=c, label=label)
            ae.step(
                np.r_[0.0, v], np.r_[0.0, np.arange(1, len(v) + 1) / len(v)], where="post", color=c, lw=1.6, label=label
            )
        else:
            ah.plot([], [], color=c, label=label + " (none drawn)")
    ah.set_xlabel(f"{col} [km/h]")
    ah.set_ylabel("contacts per bin")
    ah.yaxis.set_major_locator(MaxNLocator(integer=True))
    ae.set_xlabel(f"{col} [km/h]")
    ae.set_ylabel("fraction of contacts at or below")
    ae.set_ylim(0, 1.02)
    for a in (ah, ae):
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(
        title or f"Impact speed of contacts ({col}), per {by}" if by else "Impact speed of contacts", fontsize=10
    )
    fig.tight_layout()
    return fig


# -- injury risk -----------------------------------------------------------------------------
def _default_risk_fn() -> Callable:
    try:
        from analysis.injury import mais3_risk  # the Lubbe et al. (2022) curve, kept in one place
    except ImportError:
        raise ValueError("risk_fn: analysis.injury.mais3_risk is not available; pass risk_fn(closing_kmh, age)")
    return mais3_risk


def injury_risk_figure(
    age: float | Sequence[float] = (30.0, 50.0, 70.0),
    risk_fn: Callable | None = None,
    impact_speeds_kmh: pd.Series | Sequence[float] | None = None,
    speed_max_kmh: float = 120.0,
    title: str | None = None,
) -> Figure:
    """MAIS3+ risk of a car occupant against closing speed [km/h], one curve per occupant age [years].

    ``risk_fn(closing_kmh: ndarray, age: float) -> ndarray`` in [0, 1]; default
    :func:`analysis.injury.mais3_risk` (Lubbe, Wu, Jeppsson 2022). ``impact_speeds_kmh``:
    the runs' impact speeds, drawn as a rug under the curves (NaN = no contact, skipped).
    """
    fn = risk_fn or _default_risk_fn()
    ages = [float(cast(float, age))] if np.ndim(age) == 0 else [float(a) for a in cast("Sequence[float]", age)]
    if not ages:
        raise ValueError("age: give at least one age in years")
    if not speed_max_kmh > 0:
        raise ValueError(f"speed_max_kmh = {speed_max_kmh!r}: allowed > 0")
    v = np.linspace(0.0, speed_max_kmh, 241)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for a in ages:
        ax.plot(v, np.asarray(fn(v, a), dtype=float), lw=1.6, label=f"age {a:g} years")
    if impact_speeds_kmh is not None:
        s = pd.Series(impact_speeds_kmh, dtype=float).dropna().to_numpy()
        if len(s):
            ax.plot(
                s,
                np.full(len(s), 0.025),
                "|",
                color="0.2",
                ms=12,
                mew=1.0,
                alpha=0.7,
                transform=ax.get_xaxis_transform(),
                label=f"impact speeds of the runs ({len(s)} contacts)",
            )
    ax.set_xlim(0, speed_max_kmh)
    ax.set_ylim(0, None)
    ax.set_xlabel("closing (impact) speed [km/h]")
    ax.set_ylabel("P(MAIS3+ injury)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title or "MAIS3+ risk of a car occupant against closing speed", fontsize=10)
    fig.tight_layout()
    return fig


# -- NCAP matrix -----------------------------------------------------------------------------
def ncap_variant(row: pd.Series) -> str:
    """Column label of a test in the matrix: 'CCRs', 'CCRm', or 'CCRb -6 m/s² 12 m' for the CCRb variants."""
    if row["family"] == "CCRb":
        return f"CCRb -{row['target_decel_mps2']:g} m/s² {row['headway_m']:g} m"
    return str(row["family"])


def ncap_matrix_figure(
    ncap_df: pd.DataFrame,
    colour_fn: Callable[[pd.Series], str] | None = None,
    speed_column: str | None = None,
    title: str | None = None,
) -> Figure:
    """The NCAP grid as Euro NCAP draws it: rows VUT (ego) speed, columns test family / target
    variant, each cell coloured green/yellow/orange/brown/red and annotated with the impact speed.

    ``ncap_df``: an ``aeb-cosim ncap`` table (columns ``family``, ``ego_speed_kmh``,
    ``target_decel_mps2``, ``headway_m``, ``collision``, an impact-speed column, ``controller``;
    one panel per controller) with a ``colour`` column, or ``colour_fn(row) -> colour`` to make
    one. A failed test (``error`` set) is drawn hatched grey, a cell not tested is blank.
    """
    df = ncap_df.copy()
    _need(df, ("family", "ego_speed_kmh"), "ncap_df")
    if "colour" not in df.columns:
        if colour_fn is None:
            raise ValueError("ncap_df: no 'colour' column (green/yellow/orange/brown/red); pass colour_fn(row)")
        df["colour"] = df.apply(colour_fn, axis=1)
    col = impact_speed_column(df, speed_column)
    failed = df["error"].notna() & df["error"].astype(str).ne("") if "error" in df else pd.Series(False, df.index)
    bad = sorted(set(df.loc[~failed, "colour"].dropna()) - set(NCAP_COLOURS))
    if bad:
        raise ValueError(f"ncap_df: colour {bad} not one of {list(NCAP_COLOURS)}")
    for name in ("target_decel_mps2", "headway_m"):
        if name not in df.columns:
            df[name] = np.nan
    df["variant"] = df.apply(ncap_variant, axis=1)
    order = {"CCRs": 0, "CCRm": 1, "CCRb": 2}
    variants = sorted(df["variant"].unique(), key=lambda s: (order.get(s.split()[0], 9), s))
    speeds = sorted(df["ego_speed_kmh"].unique())  # low speeds at the top, as Euro NCAP draws it
    panels = list(dict.fromkeys(df["controller"])) if "controller" in df.columns else [None]
    # one panel per controller, stacked: side by side, a full grid's figure is too wide to read on a page
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(1.35 * len(variants) + 2.5, (0.33 * len(speeds) + 2.4) * len(panels) + 0.4),
        squeeze=False,
    )
    for ax, p in zip(axes[:, 0], panels):
        sub = df if p is None else df[df["controller"] == p]
        for r, v in enumerate(speeds):
            for c, var in enumerate(variants):
                cell = sub[(sub["ego_speed_kmh"] == v) & (sub["variant"] == var)]
                if cell.empty:
                    continue
                row = cell.iloc[0]
                if failed[cell.index[0]]:
                    ax.add_patch(plt.Rectangle((c, r), 1, 1, fc="0.85", ec="white", hatch="xx", lw=1))
                    ax.text(c + 0.5, r + 0.5, "failed", ha="center", va="center", fontsize=7)
                    continue
                fc = NCAP_COLOURS[row["colour"]]
                ax.add_patch(plt.Rectangle((c, r), 1, 1, fc=fc, ec="white", lw=1.5))
                hit = bool(row.get("collision", pd.notna(row[col]))) and pd.notna(row[col])
                ax.text(
                    c + 0.5,
                    r + 0.5,
                    f"{row[col]:.1f}" if hit else "0",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color=_text_colour(fc),
                )
        ax.set_xlim(0, len(variants))
        ax.set_ylim(len(speeds), 0)
        ax.set_xticks(np.arange(len(variants)) + 0.5)
        ax.set_xticklabels(variants, rotation=35, ha="right", fontsize=8)
        ax.set_yticks(np.arange(len(speeds)) + 0.5)
        ax.set_yticklabels([f"{s:g}" for s in speeds], fontsize=8)
        ax.set_ylabel("VUT speed [km/h]")
        ax.tick_params(length=0)
        for side in ax.spines.values():
            side.set_visible(False)
        ax.set_title(f"controller {p}" if p is not None else "", fontsize=9)
    fig.legend(
        handles=[Patch(fc=v, label=k) for k, v in NCAP_COLOURS.items()],
        loc="lower center",
        ncol=len(NCAP_COLOURS),
        fontsize=8,
        frameon=False,
    )
    fig.suptitle(title or f"Euro NCAP car-to-car rear: cell text = {col} (0 = no contact)", fontsize=10)
    fig.tight_layout(rect=(0, 0.5 / fig.get_size_inches()[1], 1, 1))  # the legend's 0.5 in at the bottom
    return fig
