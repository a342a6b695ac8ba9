"""``aeb-cosim report DIR``: built from real folders (a small real batch, a real NCAP subset run,
the real paper run), self-contained, and saying what the folder's tables say."""

from __future__ import annotations

import base64
import re

import pandas as pd
import pytest

from analysis.rates import event_rates
from cosim import batch
from cosim.batch.config import batch_config_from_dict
from cosim.cli import main
from cosim.report import REPORT_NAME, build_report, compact_rates, folder_kind


def _check_self_contained(text: str) -> list[bytes]:
    """Nothing the page loads from elsewhere: every image a data URI, no external link, script or
    stylesheet. Returns the embedded PNGs."""
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    srcs = re.findall(r'src="([^"]*)"', text)
    assert all(s.startswith("data:image/png;base64,") for s in srcs), [
        s[:40] for s in srcs if not s.startswith("data:")
    ]
    assert not re.search(r"<(link|script)\b", text)
    assert not re.search(r'href="(?!#)', text)  # only the table of contents' anchors
    pngs = [base64.b64decode(s.split(",", 1)[1]) for s in srcs]
    assert all(p.startswith(b"\x89PNG") and len(p) > 2000 for p in pngs)
    return pngs


@pytest.fixture(scope="module")
def batch_folder(tmp_path_factory):
    """A real 24-sample batch with two controllers and a sampled condition; some runs collide."""
    cfg = batch_config_from_dict(
        {
            "name": "report",
            "base": "ccrs",
            "controllers": ["smc", "lqr"],
            "n": 24,
            "seed": 3,
            "set": {"duration_s": 4.5, "ego_step_s": 0.002, "sensor.range_m": 12},
            "fields": {
                "ego_speed_kmh": {"dist": "uniform", "low": 30.0, "high": 60.0},
                "margin_m": {"dist": "uniform", "low": 0.5, "high": 1.5},
                "road_friction": {"dist": "choice", "values": ["dry", "wet"]},
            },
        }
    )
    out = tmp_path_factory.mktemp("report") / "b"
    df = batch.run_batch(cfg, out, workers=1, chunk_size=32, progress=False).table
    assert (df["status"] == "ok").all() and 0 < df["collision"].sum() < len(df)  # it played out both ways
    return out, df


def test_report_of_a_batch(batch_folder, capsys):
    out, df = batch_folder
    assert folder_kind(out) == "batch"
    assert main(["report", str(out)]) == 0
    path = out / REPORT_NAME
    assert capsys.readouterr().out.strip() == str(path)
    text = path.read_text()
    pngs = _check_self_contained(text)
    assert len(pngs) >= 4  # rate bars, impact speeds, injury curve, a collision map per colliding controller
    for title in (
        "The batch",
        "Rates with 95 % intervals",
        "Paired differences",
        "Impact speed and injury risk",
        "Surrogate safety",
        "max DRAC",
        "Collision probability over",
        "Rates per exposure",
    ):
        assert title in text
    # the rates per million vehicle-km on the page are analysis.exposure's own
    from analysis.exposure import exposure_rates

    for _, r in exposure_rates(df, events="collision", by="controller").iterrows():
        assert r.events > 0 and f"{r.rate:,.4g} [{r.ci_low:,.4g}, {r.ci_high:,.4g}]" in text
    # the rates on the page are the analysis functions' own, group by group
    by = ["controller", "road_friction"]
    expect = compact_rates(event_rates(df, by=by), by)
    for _, row in expect.iterrows():
        assert row["collision"] in text
    # the replay hint names a real colliding sample
    first = df[df["collision"]].iloc[0]
    assert "--replay ID" in text and f"<td>{first['sample_id']}</td>" in text


def test_report_of_an_ncap_folder(tmp_path, capsys):
    out = tmp_path / "n"
    assert main(["ncap", "--subset", "--out", str(out)]) == 0
    capsys.readouterr()
    path = build_report(out)
    text = path.read_text()
    assert len(_check_self_contained(text)) == 1  # the coloured matrix
    table = pd.read_parquet(out / "ncap.parquet")
    assert "Euro NCAP 2026" in text and "gate" in text
    for tid in table["test_id"]:
        assert f"<td>{tid}</td>" in text


def test_report_of_the_paper_folder(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["paper", "--out", str(out)]) == 0
    capsys.readouterr()
    text = build_report(out).read_text()
    assert len(_check_self_contained(text)) == 10  # Figures 3-12
    assert "smc ours" in text and "lqr paper" in text


def test_report_refuses_a_folder_without_results(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds no results" in err and "batch.toml" in err
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "is not a folder" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["zeroed", "truncated", "stray"])
def test_a_damaged_or_foreign_file_is_one_line_naming_it(batch_folder, tmp_path, capsys, damage):
    """`aeb-cosim report` on a batch folder whose results hold a damaged part or a stray file
    says which file in one line (exit 2), as `aeb-cosim batch` does, instead of a traceback."""
    import shutil

    src, _ = batch_folder
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    (out / REPORT_NAME).unlink(missing_ok=True)  # an earlier test's page
    parts = sorted((out / batch.RESULTS_DIR).glob("part-*.parquet"))
    bad = parts[0]
    if damage == "zeroed":
        bad.write_bytes(b"\0" * bad.stat().st_size)
    elif damage == "truncated":
        bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    else:
        bad = out / batch.RESULTS_DIR / "notes.txt"
        bad.write_text("not a table")
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("aeb-cosim report: ") and str(bad) in err, err
    assert not (out / REPORT_NAME).exists()


def test_the_page_names_no_absolute_path(batch_folder):
    """A mailed report carries the folder's name, not where it lay on the author's disk."""
    out, _ = batch_folder
    text = build_report(out).read_text()
    assert str(out.resolve().parent) not in text and f"results in {out.name}/" in text


@pytest.fixture(scope="module")
def quiet_batch(tmp_path_factory):
    """A real 12-sample batch where nothing collides, over three discrete conditions (2 x 3 x 3
    combinations, 11 of them drawn: a run or two per cell)."""
    cfg = batch_config_from_dict(
        {
            "name": "quiet",
            "base": "ccrs",
            "controllers": ["smc", "lqr"],
            "n": 12,
            "seed": 1,
            "set": {"duration_s": 4.5, "ego_step_s": 0.002},
            "fields": {
                "road_friction": {"dist": "choice", "values": ["dry", "wet"]},
                "margin_m": {"dist": "choice", "values": [1.0, 1.5, 2.0]},
                "ego_speed_kmh": {"dist": "choice", "values": [20.0, 30.0, 40.0]},
            },
        }
    )
    out = tmp_path_factory.mktemp("quiet") / "b"
    df = batch.run_batch(cfg, out, workers=1, chunk_size=16, progress=False).table
    assert (df["status"] == "ok").all() and not df["collision"].any()  # it played out, all clear
    return out


def test_a_report_says_why_a_section_has_nothing_to_show(quiet_batch):
    """No collision: no paired test, no impact histogram, no rate bars of height 0; each said in
    words. Too many condition combinations for one table: a table per condition, rows in the
    configuration's controller order."""
    text = build_report(quiet_batch).read_text()
    assert "there is no discordant pair" in text
    assert "no impact speeds to show (no histogram or ECDF)" in text
    assert "No run had a collision: every rate is 0" in text
    assert "too many for one table" in text
    for cond in ("road_friction", "margin_m", "ego_speed_kmh"):
        assert f"by controller and {cond}" in text
    first = text.index("rate [95 % interval]")
    rows = re.findall(r"<tr>\s*<td>(smc|lqr)</td>", text[first : first + 4000])
    assert rows[:2] == ["smc", "lqr"]  # the file's order, not the alphabet's
    assert text.count('<div class="wide"><table') == text.count("<table")  # every table scrolls in its box


def test_the_paper_page_gives_the_papers_words_and_no_nan(tmp_path):
    out = tmp_path / "paper"
    assert main(["paper", "--controller", "smc", "--no-figures", "--out", str(out)]) == 0
    text = build_report(out).read_text()
    assert "NaN" not in text and "nan" not in text
    assert "near 0" in text and "1 (the margin)" in text and "not given" in text


def test_table_captions_are_on_the_page(batch_folder):
    """Each table's caption is in its <caption> (pandas' own table tag differs between versions)."""
    out, _ = batch_folder
    text = build_report(out).read_text()
    assert '<table class="tab"><caption>sampled fields</caption>' in text
    assert "<caption>rate [95 % interval] (events / runs), Wilson score interval" in text


def _png_width(png: bytes) -> int:
    return int.from_bytes(png[16:20], "big")  # the IHDR chunk's width


def test_every_chart_is_drawn_for_the_page_width(batch_folder):
    """Every chart is as wide as the page's figures are shown (none narrower than the others)."""
    from cosim.report import FIGURE_PX

    text = build_report(batch_folder[0]).read_text()
    widths = [_png_width(p) for p in _check_self_contained(text)]
    assert len(widths) >= 4 and all(abs(w - FIGURE_PX) <= 3 for w in widths), widths
    assert f"figure img {{ width: 100%; max-width: {FIGURE_PX}px;" in text


def _browser() -> str | None:
    import shutil

    return next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


@pytest.mark.skipif(_browser() is None, reason="no headless Chromium on this machine")
@pytest.mark.parametrize("which", ["batch_folder", "quiet_batch"])
def test_the_page_in_a_headless_browser_stays_within_its_margins(which, request, tmp_path):
    """The real page rendered by Chromium at 1280 px: something is drawn, and nothing (a wide
    table, a chart) runs past the right edge of the body (1100 px centred, 1 em padding)."""
    import subprocess

    import matplotlib.image as mpimg
    import numpy as np

    folder = request.getfixturevalue(which)
    folder = folder[0] if isinstance(folder, tuple) else folder
    page = build_report(folder)
    shot = tmp_path / "page.png"
    subprocess.run(
        [
            _browser(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--window-size=1280,6000",
            f"--screenshot={shot}",
            page.resolve().as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    img = mpimg.imread(shot)[..., :3]
    assert img.shape[1] == 1280
    ink = (img < 0.9).any(axis=2)  # not white (the page's background)
    rows = np.flatnonzero(ink.any(axis=1))
    assert len(rows) and rows[-1] - rows[0] > 1500  # a page of sections was drawn, not an error line
    body_right = (1280 - 1100 - 2 * 16) // 2 + 1100 + 2 * 16  # the body's right edge [px]
    assert not ink[:, body_right + 4 :].any(), "something runs past the page's right margin"


def test_small_rates_keep_their_digits():
    from cosim.report import compact_rates as compact

    tab = pd.DataFrame(
        {
            "controller": ["smc"],
            "event": ["collision"],
            "rate": [2.5e-07],
            "ci_low": [4.42e-08],
            "ci_high": [0.0123],
            "events": [1],
            "runs": [1500],
        }
    )
    assert compact(tab, ["controller"])["collision"][0] == "2.5e-07 [4.42e-08, 0.0123] (1/1500)"
