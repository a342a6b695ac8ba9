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
        body = shown.to_html(index=index, border=0, classes="tab", escape=True)
        self.parts.append(body.replace('<table border="0" class="dataframe tab">', f'<table class="tab">{cap}', 1)
                          if cap else body)

    def figure(self, fig, caption: str = "") -> None:
        """Embed a matplotlib figure as a PNG data URI (then close it: a report may hold dozens)."""
        import matplotlib.pyplot as plt

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        self.image(buf.getvalue(), caption)

    def image(self, png: bytes, caption: str = "") -> None:
        data = base64.b64encode(png).decode("ascii")
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self.parts.append(f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">{cap}</figure>')


_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table.tab { border-collapse: collapse; font-size: .85em; margin: .8em 0; }
table.tab th, table.tab td { padding: .25em .6em; border-bottom: 1px solid #e3e3e3; text-align: right; }
table.tab th { background: #f4f4f4; } caption { text-align: left; font-weight: 600; padding: .3em 0; }
figure { margin: 1em 0; } figure img { max-width: 100%; } figcaption { font-size: .85em; color: #555; }
p.meta { color: #666; font-size: .85em; }
"""


def page(title: str, meta: str, sections: list[Section]) -> str:
    """The whole HTML document: a table of contents, then the sections."""
    toc = "".join(f'<li><a href="#s{i}">{html.escape(s.title)}</a></li>' for i, s in enumerate(sections))
    body = "".join(f'<h2 id="s{i}">{html.escape(s.title)}</h2>' + "".join(s.parts) for i, s in enumerate(sections))
    return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1><p class=\"meta\">{html.escape(meta)}</p>"
            f"<ul>{toc}</ul>{body}</body></html>")


def folder_kind(folder: Path) -> str:
    """"batch", "ncap" or "paper", from the files a command leaves in ``folder``."""
    from cosim import batch

    folder = Path(folder)
    if not folder.is_dir():
        raise ReportError(f"{folder} is not a folder; give the output folder of aeb-cosim batch, ncap or paper")
    if (folder / batch.RESULTS_DIR).exists() and (folder / batch.BATCH_MANIFEST).is_file():
        return "batch"
    if (folder / "ncap.parquet").is_file():
        return "ncap"
    if (folder / "summary.json").is_file():
        return "paper"
    raise ReportError(f"{folder} holds no results of this toolkit: expected {batch.BATCH_MANIFEST} and "
                      f"{batch.RESULTS_DIR}/ (aeb-cosim batch), ncap.parquet (aeb-cosim ncap) or "
                      "summary.json (aeb-cosim paper / run)")


def build_report(folder: Path) -> Path:
    """Write ``folder/report.html`` for the results in ``folder`` and return its path."""
    folder = Path(folder)
    kind = folder_kind(folder)
    builders: dict[str, Callable[[Path], tuple[str, list[Section]]]] = {
        "batch": batch_sections, "ncap": ncap_sections, "paper": paper_sections}
    title, sections = builders[kind](folder)
    meta = f"{kind} results in {folder.resolve()}; " + ", ".join(f"{k} {v}" for k, v in outputs.versions().items())
    return outputs.write_text(folder / REPORT_NAME, page(title, meta, sections))


# -- the three kinds of folder (filled in below) --------------------------------------------
def batch_sections(folder: Path) -> tuple[str, list[Section]]:
    raise NotImplementedError


def ncap_sections(folder: Path) -> tuple[str, list[Section]]:
    raise NotImplementedError


def paper_sections(folder: Path) -> tuple[str, list[Section]]:
    """The paper scenario (``aeb-cosim paper``: a list of summaries, one per controller, and
    Figures 3-12) or one scenario (``aeb-cosim run``: one summary and its trace)."""
    from cosim.cli import PAPER_REPORTS

    summary = _read_json(folder / "summary.json")
    manifest = outputs.read_manifest(folder) or {}
    command = manifest.get("command", "paper" if isinstance(summary, list) else "run")
    rows = summary if isinstance(summary, list) else [summary]
    sec = Section("Outcome")
    if command == "paper":
        sec.text("The paper's scenario (section 3): both cars at 100 km/h, the lead 10 m ahead brakes at 8 m/s^2 "
                 "to a stop; mu = 0.9, margin 1 m. Ours beside what the paper reports (Figures 3-12).")
        table = {}
        for r in rows:
            c = r.get("controller", "?")
            table[f"{c} ours"] = {k: v for k, v in r.items() if k != "controller"}
            table[f"{c} paper"] = PAPER_REPORTS.get(c, {})
        sec.table(pd.DataFrame(table))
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
    return json.loads(Path(path).read_text())
