"""The scenario-file reference, generated from the declarations: every key, unit, default, range.

The keys of the scenario itself are declared in :mod:`cosim.scenario` (:func:`cosim.scenario.num`,
``choice``, ``text``); the keys that set a parameter of the controller take its declaration in
:mod:`aeb.params` (:func:`cosim.scenario.sets`). This module renders both into
``docs/scenario-reference.md``; a test fails when the committed page differs from what the
declarations give::

    python -m cosim.scenario_reference docs/scenario-reference.md
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from cosim.scenario import (
    SECTIONS,
    CutInSpec,
    StopSpec,
    HardBrakingSpec,
    LeadSegment,
    Scenario,
    TrafficSpec,
    paper_values,
)

#: Units read from a key's suffix (the file's convention: units in the key names), longest first.
SUFFIX_UNITS = (
    ("_veh_per_h_per_lane", "veh/h/lane"),
    ("_per_veh_h", "1/(veh h)"),
    ("_mps2", "m/s^2"),
    ("_mps", "m/s"),
    ("_kmh", "km/h"),
    ("_Nmps", "N m/s"),
    ("_Nm", "N m"),
    ("_s", "s"),
    ("_m", "m"),
)

#: The tables of the file, in the order the page lists them: (heading, class, note).
TABLES = (
    ("Top level", Scenario, "Keys outside any table. `name` is required; every other key is optional."),
    ("[lead]", SECTIONS["lead"], "A scripted lead vehicle in the ego's lane (not with `[ncap]`)."),
    (
        "[[lead.segments]]",
        LeadSegment,
        "One piece of the lead's speed profile: `hold_s`, or `change_to_kmh` with `accel_mps2`.",
    ),
    (
        "[ncap]",
        SECTIONS["ncap"],
        "A Euro NCAP car-to-car rear test instead of `[lead]`; ego speed from `ego_speed_kmh`.",
    ),
    ("[traffic]", TrafficSpec, 'Stochastic traffic around the ego (needs `road = "multilane"`).'),
    ("[traffic.hard_braking]", HardBrakingSpec, "Random hard braking of the traffic vehicles near the ego."),
    ("[traffic.cut_ins]", CutInSpec, "Traffic vehicles forced into the ego's lane just ahead of it."),
    ("[traffic.stops]", StopSpec, "Traffic vehicles ahead of the ego that stop in its lane (a breakdown, a queue)."),
    ("[sensor]", SECTIONS["sensor"], "The gap and lead-speed sensor."),
    ("[actuator]", SECTIONS["actuator"], "The brake chain and the slip controllers' compensation of it."),
    ("[supervisor]", SECTIONS["supervisor"], "When the AEB decides (the paper's rule with a real AEB's timing)."),
    ("[ttc_aeb]", SECTIONS["ttc_aeb"], 'The TTC-staged AEB of `controller = "ttc"`.'),
    ("[driver]", SECTIONS["driver"], 'The driver of `controller = "none"` (no AEB).'),
    (
        "[importance]",
        SECTIONS["importance"],
        "A proposal over the traffic's events for importance sampling (docs/rare-events.md); "
        "an accelerated batch sets it itself.",
    ),
)


def unit_of(name: str, meta) -> str:
    """A key's unit: its declaration's, else its suffix's ("" for none)."""
    if meta.get("unit"):
        return meta["unit"]
    for suffix, unit in SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def shown(v) -> str:
    """A value as the file writes it."""
    if v is None:
        return "(absent)"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def allowed(f: dataclasses.Field) -> str:
    """The values a key allows."""
    m = f.metadata
    kind = m.get("kind")
    if kind in ("float", "int"):
        parts = []
        if m["lo"] is not None:
            parts.append(f"{shown(m['lo'])} {'<' if m['lo_open'] else '<='}")
        parts.append("x")
        if m["hi"] is not None:
            parts.append(f"{'<' if m['hi_open'] else '<='} {shown(m['hi'])}")
        text = " ".join(parts) if len(parts) > 1 else ("any integer" if kind == "int" else "any number")
        text = ("integer " if kind == "int" else "") + text
        return f"absent, or {text}" if m.get("optional") else text
    if kind == "choice":
        options = ", ".join(shown(o) for o in m["options"])
        return options + (", or a peak friction in (0, 1.5]" if m.get("allow_number") else "")
    if kind == "str":
        return "text"
    if kind == "bool" or f.type in (bool, "bool"):
        return "true, false"
    return ""


def default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return None


def rows(cls) -> list[str]:
    """The table rows of one section class (its keys that are values, not tables)."""
    paper = paper_values(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.name in SECTIONS or f.name in ("segments", "hard_braking"):
            continue
        m = f.metadata
        default = shown(default_of(f))
        if f.name in paper:
            default += f" (paper: {shown(paper[f.name])})"
        target = m.get("sets")
        sets = f"`{target[0].__name__}.{target[1]}`" if target else ""
        meaning = m.get("meaning", "")
        out.append(f"| `{f.name}` | {unit_of(f.name, m)} | {default} | {allowed(f)} | {meaning} | {sets} |")
    return out


def reference_markdown() -> str:
    """The whole page."""
    lines = [
        "# Scenario file reference",
        "",
        "Every key of a scenario file (TOML), with its unit, default, allowed values and meaning.",
        "Generated from the declarations by `python -m cosim.scenario_reference docs/scenario-reference.md`;",
        "do not edit by hand (a test compares this page with the declarations). How scenarios, presets",
        "and `--set` work is in [scenarios.md](scenarios.md).",
        "",
        'A default with "(paper: ...)" is the realistic AEB\'s (`aeb.params.REALISTIC`, the default of every',
        "preset but `paper`); the `paper` preset sets the value in brackets, the paper's instantaneous",
        "brake and its rule at every ego step. The last column names the controller parameter a key sets",
        "(declared once, in `aeb.params`).",
    ]
    for heading, cls, note in TABLES:
        lines += [
            "",
            f"## {heading}",
            "",
            note,
            "",
            "| key | unit | default | allowed | meaning | sets |",
            "|---|---|---|---|---|---|",
            *rows(cls),
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path, help="write the page here (default: print it)")
    a = ap.parse_args(argv)
    text = reference_markdown()
    if a.out is None:
        sys.stdout.write(text)
    else:
        a.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
