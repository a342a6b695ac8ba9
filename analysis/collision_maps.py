"""Collision probability over two sampled parameters: a binned map and a logistic surface.

Why: a batch samples scenario parameters (e.g. ``road_friction`` and
``lead.segments.0.accel_mps2``); where in that plane the controller fails is what a design
review needs. Two views:

* :func:`binned_map`: the runs cut into cells (``pd.cut`` equal-width or ``pd.qcut`` quantile
  bins per parameter), per cell the runs, events, rate and Wilson interval
  (:func:`analysis.rates.rate_interval`). Model-free, but noisy in sparse cells.
* :func:`logistic_surface`: a binomial GLM with logit link (statsmodels ``GLM`` with
  ``families.Binomial()``) of the event on the two parameters, optionally with squares and the
  interaction; returns the fit and a grid of predicted probabilities with pointwise confidence
  bands (the interval of the linear predictor mapped through the logistic function, as
  statsmodels' ``get_prediction`` computes it). Smooth, but only as right as its terms.

Failed rows (``status`` not ok / an ``error``) are left out of both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import statsmodels.api as sm
from statsmodels.genmod.generalized_linear_model import GLMResultsWrapper
from statsmodels.tools.sm_exceptions import PerfectSeparationError, PerfectSeparationWarning

from analysis.binomial import check_confidence, rate_interval
from analysis.rates import event_column, failed_mask
from analysis.tables import check_table

TERMS = ("linear", "interaction", "quadratic")


def _prepare(df: pd.DataFrame, x: str, y: str, event: str) -> pd.DataFrame:
    check_table(df, "df")
    for name, col in (("x", x), ("y", y)):
        if col not in df.columns:
            raise ValueError(f"{name} = {col!r}: no such column; columns are {', '.join(map(str, df.columns))}")
    if x == y:
        raise ValueError(f"x = y = {x!r}: give two different parameters")
    flags = event_column(df, event)
    frame = pd.DataFrame(
        {
            "x": pd.to_numeric(df[x], errors="coerce"),
            "y": pd.to_numeric(df[y], errors="coerce"),
            "e": flags.astype(bool),
        }
    )
    frame = frame[~failed_mask(df).to_numpy()].dropna(subset=["x", "y"])
    if frame.empty:
        raise ValueError(f"df: no ok rows with numeric {x!r} and {y!r}")
    return frame


def binned_map(
    df: pd.DataFrame,
    x: str,
    y: str,
    event: str = "collision",
    bins=8,
    binning: str = "quantile",
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Event rate per cell of a 2-d binning of parameters ``x`` and ``y`` (column names).

    ``bins``: a number of bins for both, a pair (bins_x, bins_y), or explicit edges (a pair of
    sequences, passed to ``pd.cut``). ``binning``: "quantile" (``pd.qcut``, about equal runs per
    bin; duplicate edges dropped) or "uniform" (``pd.cut``, equal widths). Returns one row per
    non-empty cell: ``x_bin``, ``y_bin`` (pandas Intervals), ``x_mid``, ``y_mid`` (bin centres,
    in the parameters' units), ``runs``, ``events``, ``rate``, ``ci_low``, ``ci_high`` (Wilson).
    """
    check_confidence(confidence)
    if binning not in ("quantile", "uniform"):
        raise ValueError(f"binning = {binning!r}: allowed 'quantile' or 'uniform'")
    frame = _prepare(df, x, y, event)
    if isinstance(bins, (int, np.integer)):
        bins = (bins, bins)
    if not (isinstance(bins, (tuple, list)) and len(bins) == 2):
        raise ValueError(f"bins = {bins!r}: allowed a whole number >= 1, a pair of them, or a pair of edge lists")
    cuts = []
    for name, col, b in (("x", "x", bins[0]), ("y", "y", bins[1])):
        if isinstance(b, (int, np.integer)):
            if b < 1:
                raise ValueError(f"bins for {name} = {b!r}: allowed >= 1")
            cut = (
                pd.qcut(frame[col], b, duplicates="drop")
                if binning == "quantile"
                else pd.cut(frame[col], b, include_lowest=True)
            )
        else:
            edges = np.asarray(b, dtype=float)
            if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
                raise ValueError(f"bins for {name}: edges must be an increasing sequence of at least 2 numbers")
            cut = pd.cut(frame[col], edges, include_lowest=True)
        cuts.append(cut)
    frame = frame.assign(x_bin=cuts[0], y_bin=cuts[1]).dropna(subset=["x_bin", "y_bin"])
    rows = []
    for (bx, byy), g in frame.groupby(["x_bin", "y_bin"], observed=True, sort=True):
        n, k = len(g), int(g["e"].sum())
        rate, lo, hi = rate_interval(k, n, confidence, "wilson")
        rows.append(
            {
                "x_bin": bx,
                "y_bin": byy,
                "x_mid": float(bx.mid),
                "y_mid": float(byy.mid),
                "runs": n,
                "events": k,
                "rate": rate,
                "ci_low": lo,
                "ci_high": hi,
            }
        )
    return pd.DataFrame(
        rows, columns=["x_bin", "y_bin", "x_mid", "y_mid", "runs", "events", "rate", "ci_low", "ci_high"]
    )


def _design(xv: np.ndarray, yv: np.ndarray, terms: str) -> tuple[np.ndarray, list[str]]:
    cols, names = [np.ones_like(xv), xv, yv], ["const", "x", "y"]
    if terms in ("interaction", "quadratic"):
        cols.append(xv * yv)
        names.append("x:y")
    if terms == "quadratic":
        cols += [xv**2, yv**2]
        names += ["x^2", "y^2"]
    return np.column_stack(cols), names


@dataclass
class LogisticSurface:
    """A fitted logistic surface: ``result`` (statsmodels GLMResults; ``result.params`` and
    ``result.conf_int()`` named by :attr:`terms_names`), ``grid`` (DataFrame: ``x``, ``y`` in the
    parameters' units, ``p``, ``p_low``, ``p_high``), the column names ``x``, ``y``, ``terms``."""

    result: GLMResultsWrapper
    grid: pd.DataFrame
    x: str
    y: str
    terms: str
    terms_names: list

    def coefficients(self, confidence: float = 0.95) -> pd.DataFrame:
        """Coefficients on the log-odds scale: columns ``coef``, ``se``, ``ci_low``, ``ci_high``,
        ``p_value``, indexed by term (``const``, ``x``, ``y``, ``x:y``, ``x^2``, ``y^2``)."""
        check_confidence(confidence)
        ci = np.asarray(self.result.conf_int(alpha=1 - confidence))
        return pd.DataFrame(
            {
                "coef": np.asarray(self.result.params),
                "se": np.asarray(self.result.bse),
                "ci_low": ci[:, 0],
                "ci_high": ci[:, 1],
                "p_value": np.asarray(self.result.pvalues),
            },
            index=self.terms_names,
        )

    def predict(self, x_values, y_values, confidence: float = 0.95) -> pd.DataFrame:
        """Predicted probability at points (``x``, ``y``, ``p``, ``p_low``, ``p_high``)."""
        check_confidence(confidence)
        xv, yv = np.asarray(x_values, dtype=float).ravel(), np.asarray(y_values, dtype=float).ravel()
        X, _ = _design(xv, yv, self.terms)
        sf = self.result.get_prediction(X).summary_frame(alpha=1 - confidence)
        return pd.DataFrame(
            {
                "x": xv,
                "y": yv,
                "p": sf["mean"].to_numpy(),
                "p_low": sf["mean_ci_lower"].to_numpy(),
                "p_high": sf["mean_ci_upper"].to_numpy(),
            }
        )


def logistic_surface(
    df: pd.DataFrame,
    x: str,
    y: str,
    event: str = "collision",
    terms: str = "quadratic",
    grid_size: int = 41,
    confidence: float = 0.95,
) -> LogisticSurface:
    """Fit logit P(event) = b0 + b1 x + b2 y [+ b3 x y [+ b4 x^2 + b5 y^2]] (``terms`` "linear",
    "interaction" or "quadratic") by maximum likelihood (statsmodels GLM Binomial) and predict it
    on a ``grid_size`` x ``grid_size`` grid spanning the observed ranges of ``x`` and ``y``.

    Raises ValueError if the event never or always happens, or the classes separate perfectly
    (the maximum-likelihood coefficients are then infinite; use :func:`binned_map`).
    """
    check_confidence(confidence)
    if terms not in TERMS:
        raise ValueError(f"terms = {terms!r}: allowed one of {TERMS}")
    if not (isinstance(grid_size, (int, np.integer)) and grid_size >= 2):
        raise ValueError(f"grid_size = {grid_size!r}: allowed a whole number >= 2")
    frame = _prepare(df, x, y, event)
    k = int(frame["e"].sum())
    X, names = _design(frame["x"].to_numpy(), frame["y"].to_numpy(), terms)
    if k == 0 or k == len(frame):
        raise ValueError(f"event = {event!r}: happened in {k} of {len(frame)} runs; a logistic fit needs both outcomes")
    if len(frame) <= X.shape[1]:
        raise ValueError(f"df: {len(frame)} usable runs for {X.shape[1]} coefficients; need more runs")
    import warnings

    # exp(-z) overflows to inf (mu = 0, its limit) where the linear predictor runs away, as it does
    # on the way to a perfect separation, which is then raised below: numpy need not warn of it
    with warnings.catch_warnings(), np.errstate(over="ignore"):
        warnings.simplefilter("error", PerfectSeparationWarning)
        try:
            result = sm.GLM(frame["e"].astype(float).to_numpy(), X, family=sm.families.Binomial()).fit()
        except (PerfectSeparationError, PerfectSeparationWarning) as exc:
            raise ValueError(
                f"event = {event!r}: the runs with and without it separate perfectly in "
                f"({x}, {y}); the logistic fit has no finite solution ({exc})"
            ) from exc
    gx = np.linspace(frame["x"].min(), frame["x"].max(), grid_size)
    gy = np.linspace(frame["y"].min(), frame["y"].max(), grid_size)
    mx, my = np.meshgrid(gx, gy, indexing="ij")
    surf = LogisticSurface(result, pd.DataFrame(), x, y, terms, names)
    surf.grid = surf.predict(mx, my, confidence)
    return surf
