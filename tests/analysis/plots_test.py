"""Figures: the paper's Figures 3-12 (analysis.figures) and the result-table figures (analysis.plots).

Real inputs: the paper scenario through SUMO (1 ms and 0.5 ms ego steps), a tiny real batch
(short CCRs runs, some of which collide: the configuration of tests/batch_test.py), a real
``aeb-cosim ncap --subset`` table; synthetic DataFrames only for the pure plotting functions
(collision map, fitted surface). Each figure is saved as a PNG and read back; the assertions
look at what the figure draws (axis ranges, titles, patches, texts, line data).
"""

from __future__ import annotations

import math
import os

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.patches import Rectangle

from analysis import plots
from analysis.figures import FIGURE_NAMES, RunLabel, mode_phases, paper_figure, paper_figures
from analysis.rates import collision_rates
from cosim import batch
from cosim.batch.config import batch_config_from_dict
from cosim.cli import main
from cosim.paper import PaperScenario, run_paper

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# subprocesses import this checkout (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("worktree_on_path")


def _png_ok(path) -> None:
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, path
    img = plt.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas


@pytest.fixture(scope="module", params=[1e-3, 5e-4], ids=["ego1ms", "ego0.5ms"])
def paper_run(request):
    sc = PaperScenario(ego_step_s=request.param, sumo_step_s=0.01)
    return sc, run_paper("smc", sc)


# -- A: the paper's figures -------------------------------------------------------------------
def test_paper_figures_are_written_with_the_paper_numbering(paper_run, tmp_path):
    sc, run = paper_run
    paths = paper_figures(
        run.trace,
        "smc",
        tmp_path,
        run.summary["t_release_s"],
        run.summary["t_reengage_s"],
        RunLabel("paper", sc.ego_step_s, sc.sumo_step_s),
    )
    assert [p.name for p in paths] == [f"fig{3 + i:02d}_smc_{n}.png" for i, n in enumerate(FIGURE_NAMES)]
    for p in paths:
        _png_ok(p)


def test_gap_figure_shows_the_whole_threshold_course(paper_run):
    sc, run = paper_run
    tr = run.trace
    assert tr["threshold_m"].max() > 40.0  # the paper's ~45 m at 100 km/h (section 3)
    fig = paper_figure(tr, "smc", 1, run.summary["t_release_s"], run.summary["t_reengage_s"])
    ax = fig.axes[0]
    lo, hi = ax.get_ylim()
    assert lo <= 0.0 and hi >= tr["threshold_m"].max() and hi >= tr["gap_m"].max()
    assert hi < 1.2 * tr["threshold_m"].max()  # and not so far above that the lines shrink
    inset = [a for a in ax.child_axes]
    assert inset and inset[0].get_ylim()[1] < 0.5 * hi  # the zoom on the gap
    # it zooms in time too: the closing phase and the stop, not the whole run
    x0, x1 = inset[0].get_xlim()
    assert x1 == pytest.approx(tr["time_s"].iloc[-1]) and x0 > tr["time_s"].iloc[0] + 0.5
    # the gap is drawn over the (dashed) threshold, so it stays visible where it tracks it
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    gap_line = [ln for k, ln in lines.items() if k.startswith("gap")][0]
    thr_line = [ln for k, ln in lines.items() if "threshold" in k][0]
    assert gap_line.get_zorder() > thr_line.get_zorder() and thr_line.get_linestyle() != "-"
    plt.close(fig)


def test_titles_name_figure_scenario_controller_and_steps(paper_run):
    sc, run = paper_run
    label = RunLabel("paper", sc.ego_step_s, sc.sumo_step_s, "mu = 0.9")
    fig = paper_figure(run.trace, "lqr", 3, math.nan, math.nan, label)
    sup = fig._suptitle.get_text()
    sub = fig.axes[0].get_title()
    assert sup.startswith("Figure 11:") and "LQR" in sup
    assert "scenario paper" in sub and f"ego step {sc.ego_step_s * 1e3:g} ms" in sub and "SUMO step 10 ms" in sub
    assert "mu = 0.9" in sub
    plt.close(fig)
    # without steps the ego step is read off the trace
    fig = paper_figure(run.trace, "smc", 0, math.nan, math.nan)
    assert f"ego step {sc.ego_step_s * 1e3:g} ms" in fig.axes[0].get_title()
    plt.close(fig)


def test_stopping_phase_is_found_and_shaded(paper_run):
    sc, run = paper_run
    tr = run.trace
    phases = mode_phases(tr)
    stop = [(a, b) for n, a, b in phases if n == "stopping"]
    t_stop = float(tr.loc[tr["mode"] == "stopping", "time_s"].min())
    assert len(stop) == 1 and abs(stop[0][0] - t_stop) < 1e-9 and stop[0][1] >= tr["time_s"].iloc[-1]
    # t1..t2 is one clean cruise phase (the release interval), then the alternation follows
    t1, t2 = run.summary["t_release_s"], run.summary["t_reengage_s"]
    cruise = [(a, b) for n, a, b in phases if n == "cruise"]
    assert any(abs(a - t1) < 2 * sc.ego_step_s and b > t2 - 0.011 for a, b in cruise)
    assert any(n == "alternating" for n, _, _ in phases)
    # the phases tile the run without gaps
    assert all(abs(p[2] - q[1]) < 1e-12 for p, q in zip(phases, phases[1:]))
    fig = paper_figure(tr, "smc", 3, t1, t2)
    ax = fig.axes[0]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(s.startswith("STOPPING") for s in legend) and any("alternating" in s for s in legend)
    spans = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_x() == pytest.approx(stop[0][0])]
    assert spans  # a shaded span starts at the STOPPING start
    plt.close(fig)


def test_slip_figure_draws_envelope_target_on_top_and_a_zoom(paper_run):
    sc, run = paper_run
    tr = run.trace
    fig = paper_figure(tr, "smc", 4, run.summary["t_release_s"], run.summary["t_reengage_s"])
    ax, zoom = fig.axes[0], fig.axes[1]
    target = [ln for ln in ax.lines if ln.get_label().startswith("slip target (")][0]
    actual = [ln for ln in ax.lines if ln.get_label().startswith("actual")][0]
    assert target.get_zorder() > actual.get_zorder() and target.get_linestyle() != "-"
    y = np.asarray(target.get_ydata(), float)
    assert np.isnan(y[(tr["mode"] == "stopping").to_numpy()]).all()  # no target while slip control is off
    band = ax.collections[0]  # the min/max envelope
    assert band.get_paths()
    # the zoom shows the raw samples where the envelope is widest, inside the alternation
    zx = np.asarray(zoom.lines[0].get_xdata(), float)
    assert 0.05 < zx[-1] - zx[0] < 0.07 and zx[0] > run.summary["t_reengage_s"] - 0.03
    assert zoom.lines[0].get_marker() == "."
    # t1 label is left of its line, t2 label right of its line
    texts = {t.get_text().split(" =")[0]: t for t in ax.texts}
    assert texts["t1"].get_ha() == "right" and texts["t2"].get_ha() == "left"
    assert texts["t1"].xyann[0] < 0 < texts["t2"].xyann[0]
    plt.close(fig)


# -- B: result-table figures ------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_batch(tmp_path_factory):
    """16 short CCRs samples x 2 controllers (the batch_test configuration): some collide."""
    cfg = batch_config_from_dict(
        {
            "name": "plots",
            "base": "ccrs",
            "controllers": ["smc", "lqr"],
            "n": 16,
            "seed": 3,
            "set": {"duration_s": 4.5, "ego_step_s": 0.002, "sensor.range_m": 12},
            "fields": {"ego_speed_kmh": {"dist": "uniform", "low": 30.0, "high": 60.0}},
        }
    )
    out = tmp_path_factory.mktemp("batch") / "b"
    df = batch.run_batch(cfg, out, workers=1, chunk_size=32, progress=False).table
    assert (df["status"] == "ok").all() and 0 < df["collision"].sum() < len(df)
    return df


@pytest.fixture(scope="module")
def ncap_subset_table(tmp_path_factory):
    out = tmp_path_factory.mktemp("ncap") / "n"
    assert main(["ncap", "--subset", "--out", str(out)]) == 0
    return pd.read_parquet(out / "ncap.parquet")


def test_rate_bars_from_collision_rates(tiny_batch, tmp_path):
    df = tiny_batch.assign(speed_band=pd.cut(tiny_batch["ego_speed_kmh"], [30, 45, 60], include_lowest=True))
    df["speed_band"] = df["speed_band"].astype(str)
    rates = collision_rates(df, by=["controller", "speed_band"])
    fig = plots.rate_bars_figure(rates, "controller", "speed_band")
    ax = fig.axes[0]
    bars = [p for p in ax.patches if isinstance(p, Rectangle)]
    assert len(bars) == len(rates)
    heights = sorted(b.get_height() for b in bars)
    assert heights == pytest.approx(sorted(rates["rate"].fillna(0)))
    assert {t.get_text() for t in ax.texts} == {f"{int(k)}/{int(n)}" for k, n in zip(rates["events"], rates["runs"])}
    _png_ok(plots.save_png(fig, tmp_path / "rates.png"))
    plt.close(fig)
    # one cluster without a condition
    fig = plots.rate_bars_figure(collision_rates(tiny_batch, by="controller"), "controller")
    assert len([p for p in fig.axes[0].patches if isinstance(p, Rectangle)]) == 2
    plt.close(fig)


def test_impact_speed_histogram_and_ecdf_of_contacts(tiny_batch, tmp_path):
    fig = plots.impact_speed_figure(tiny_batch)
    ah, ae = fig.axes
    hit = tiny_batch[tiny_batch["collision"]]
    for c in ("smc", "lqr"):
        v = np.sort(hit.loc[hit["controller"] == c, "impact_relative_speed_kmh"].to_numpy())
        label = f"{c}: {len(v)} contacts / {int((tiny_batch['controller'] == c).sum())} runs"
        assert label in [t.get_text() for t in ah.get_legend().get_texts()]
        if len(v):
            ln = [ln for ln in ae.lines if ln.get_label() == label][0]
            assert np.asarray(ln.get_xdata())[1:] == pytest.approx(v)  # the ECDF steps at each contact
            assert np.asarray(ln.get_ydata())[-1] == 1.0
    _png_ok(plots.save_png(fig, tmp_path / "impact.png"))
    plt.close(fig)
    # no impact-speed column: a clear error
    with pytest.raises(ValueError, match="impact-speed column"):
        plots.impact_speed_figure(tiny_batch.drop(columns=["impact_relative_speed_kmh", "impact_speed_kmh"]))


def _lubbe(v, age):  # the field notes' curve (Lubbe, Wu, Jeppsson 2022), the test's own copy
    return 1.0 / (1.0 + np.exp(-(-7.654 + 0.041 * np.asarray(v, float) + 0.021 * age)))


def test_injury_risk_curves_and_rug(tiny_batch, tmp_path):
    speeds = tiny_batch["impact_relative_speed_kmh"]
    fig = plots.injury_risk_figure(age=(30, 70), risk_fn=_lubbe, impact_speeds_kmh=speeds)
    ax = fig.axes[0]
    c30 = [ln for ln in ax.lines if ln.get_label() == "age 30 years"][0]
    x, y = np.asarray(c30.get_xdata()), np.asarray(c30.get_ydata())
    i = int(np.argmin(abs(x - 100.0)))
    assert x[i] == pytest.approx(100.0) and y[i] == pytest.approx(1 / (1 + math.exp(-(-7.654 + 4.1 + 0.63))))
    rug = [ln for ln in ax.lines if ln.get_label().startswith("impact speeds")][0]
    assert len(rug.get_xdata()) == speeds.notna().sum() > 0
    _png_ok(plots.save_png(fig, tmp_path / "injury.png"))
    plt.close(fig)


def test_injury_risk_uses_analysis_injury_when_present():
    try:
        from analysis.injury import mais3_risk
    except ImportError:
        with pytest.raises(ValueError, match="risk_fn"):
            plots.injury_risk_figure(age=50)
        return
    fig = plots.injury_risk_figure(age=50)
    ln = fig.axes[0].lines[0]
    assert np.asarray(ln.get_ydata()) == pytest.approx(np.asarray(mais3_risk(ln.get_xdata(), 50.0), float))
    plt.close(fig)


def _field_notes_colour(row) -> str:
    """The field notes' colour rule (Euro NCAP 2026 calculator) for the test table."""
    v = 0.0 if not row["collision"] else float(row["impact_relative_speed_kmh"])
    s = row["ego_speed_kmh"]
    limits = (
        ((10, "yellow"), (20, "orange"), (30, "brown"))
        if s >= 50
        else ((10, "orange"), (20, "brown"))
        if s >= 40
        else ((10, "brown"),)
        if s >= 30
        else ()
    )
    if v == 0:
        return "green"
    return next((c for lim, c in limits if v <= lim), "red")


def test_ncap_matrix_from_a_real_subset_run(ncap_subset_table, tmp_path):
    df = ncap_subset_table
    with pytest.raises(ValueError, match="colour"):  # without the colour column nor a rule
        plots.ncap_matrix_figure(df.drop(columns="colour"))
    # the table's own colours (analysis.ncap_score, in ncap.parquet) are the field notes' rule
    assert list(df["colour"]) == [_field_notes_colour(r) for _, r in df.iterrows()]
    fig = plots.ncap_matrix_figure(df.drop(columns="colour"), colour_fn=_field_notes_colour)
    panels = [a for a in fig.axes if a.get_title().startswith("controller")]
    assert [a.get_title() for a in panels] == ["controller smc", "controller lqr"]
    ax = panels[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["CCRs", "CCRm", "CCRb -6 m/s² 12 m"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["20", "50"]
    cells = [p for p in ax.patches if isinstance(p, Rectangle)]
    smc = df[df["controller"] == "smc"]
    assert len(cells) == len(smc)
    want = sorted(plots.NCAP_COLOURS[_field_notes_colour(r)] for _, r in smc.iterrows())
    got = sorted(matplotlib_hex(p.get_facecolor()) for p in cells)
    assert got == want
    _png_ok(plots.save_png(fig, tmp_path / "ncap.png"))
    plt.close(fig)


def matplotlib_hex(rgba) -> str:
    from matplotlib.colors import to_hex

    return to_hex(rgba)


def test_ncap_matrix_annotates_impact_speeds_and_colours():
    df = pd.DataFrame(
        {
            "controller": "smc",
            "family": ["CCRs", "CCRs", "CCRs", "CCRm", "CCRb"],
            "ego_speed_kmh": [20.0, 40.0, 50.0, 50.0, 50.0],
            "target_decel_mps2": [0, 0, 0, 0, 6.0],
            "headway_m": [np.nan, np.nan, np.nan, np.nan, 12.0],
            "collision": [False, True, True, True, False],
            "impact_relative_speed_kmh": [np.nan, 12.3, 35.0, 8.0, np.nan],
            "error": "",
        }
    )
    df["colour"] = df.apply(_field_notes_colour, axis=1)
    assert list(df["colour"]) == ["green", "brown", "red", "yellow", "green"]
    fig = plots.ncap_matrix_figure(df)
    ax = fig.axes[0]
    assert sorted(t.get_text() for t in ax.texts) == sorted(["0", "12.3", "35.0", "8.0", "0"])
    assert [t.get_text() for t in ax.get_yticklabels()] == ["20", "40", "50"]
    plt.close(fig)
    with pytest.raises(ValueError, match="colour"):
        plots.ncap_matrix_figure(df.assign(colour="blue"))


def _map_table(intervals: bool) -> pd.DataFrame:
    rng = np.random.default_rng(5)
    xs, ys = np.arange(30.0, 80.0, 10.0), np.arange(5.0, 25.0, 5.0)
    rows = []
    for x in xs:
        for y in ys:
            n = int(rng.integers(20, 60))
            k = int(rng.binomial(n, 1 / (1 + math.exp(-(0.15 * (x - 55) - 0.2 * (y - 15))))))
            xb = pd.Interval(x - 5, x + 5) if intervals else x
            yb = pd.Interval(y - 2.5, y + 2.5) if intervals else y
            rows.append(
                {"x_bin": xb, "y_bin": yb, "runs": n, "events": k, "rate": k / n, "ci_low": 0.0, "ci_high": 1.0}
            )
    return pd.DataFrame(rows)


@pytest.mark.parametrize("intervals", [True, False], ids=["intervals", "centres"])
def test_collision_map_cells_and_surface(intervals, tmp_path):
    tab = _map_table(intervals).set_index(["x_bin", "y_bin"])
    gx, gy = np.meshgrid(np.linspace(25, 75, 30), np.linspace(2.5, 22.5, 20))
    surface = pd.DataFrame({"x": gx.ravel(), "y": gy.ravel()})
    surface["p"] = 1 / (1 + np.exp(-(0.15 * (surface["x"] - 55) - 0.2 * (surface["y"] - 15))))
    fig = plots.collision_map_figure(tab, "ego_speed_kmh", "gap_m", surface=surface)
    ax = fig.axes[0]
    assert ax.get_xlim() == pytest.approx((25.0, 75.0)) and ax.get_ylim() == pytest.approx((2.5, 22.5))
    mesh = ax.collections[0]
    arr = np.ma.filled(mesh.get_array(), np.nan).reshape(4, 5)
    flat = tab.reset_index()
    assert arr[0, 0] == pytest.approx(flat["rate"].iloc[0]) and arr[3, 4] == pytest.approx(flat["rate"].iloc[-1])
    assert sorted(t.get_text() for t in ax.texts if "/" in t.get_text()) == sorted(
        f"{k}/{n}" for k, n in zip(flat["events"], flat["runs"])
    )
    assert any(t.get_text().startswith("p = ") for t in ax.texts)  # labelled contour lines
    _png_ok(plots.save_png(fig, tmp_path / "map.png"))
    plt.close(fig)
    with pytest.raises(ValueError, match="x bin column"):
        plots.collision_map_figure(flat.drop(columns=["x_bin"]), "ego_speed_kmh", "gap_m")
