"""Parameters declared once: a dataclass field with its unit, default, bounds and meaning.

A parameter record (:mod:`aeb.params`) declares each field with :func:`param` or :func:`flag`;
:func:`check_declared` checks a record against its declarations (the records call it on
construction), and everything else reads them from :func:`declarations`: the scenario file's
sections (:mod:`cosim.scenario`, which map file keys onto these fields), the batch file's
checks of sampled supports, and the generated scenario-file reference (``docs/scenario-reference.md``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

#: The metadata key of a declaration in a dataclass field.
KEY = "declared"


@dataclass(frozen=True)
class Declared:
    """What a parameter is: its unit ("-" for a ratio or a count), its one-line meaning, and
    its allowed range ``lo (<|<=) value (<|<=) hi`` (None: unbounded on that side); ``kind``
    is "float", "int" or "bool"."""

    unit: str
    meaning: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    kind: str = "float"


def check_range(
    name: str,
    value: float,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raise ValueError naming ``name`` unless ``lo (<|<=) value (<|<=) hi``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    bad = False
    if lo is not None:
        bad |= v <= lo if lo_open else v < lo
    if hi is not None:
        bad |= v >= hi if hi_open else v > hi
    if bad:
        left = "" if lo is None else f"{lo} {'<' if lo_open else '<='} "
        right = "" if hi is None else f" {'<' if hi_open else '<='} {hi}"
        raise ValueError(f"{name} = {value!r} is out of range: allowed {left}{name}{right}")


def param(
    default: float,
    unit: str,
    meaning: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
) -> Any:
    """A numeric parameter field: its default, unit, meaning and allowed range."""
    decl = Declared(unit, meaning, lo, hi, lo_open, hi_open, "int" if integer else "float")
    return dataclasses.field(default=default, metadata={KEY: decl})


def flag(default: bool, meaning: str) -> Any:
    """A true/false parameter field."""
    return dataclasses.field(default=default, metadata={KEY: Declared("-", meaning, kind="bool")})


def declarations(cls: Any) -> dict[str, Declared]:
    """{field name: declaration} of a record class (or instance), in field order."""
    return _declarations_of(cls if isinstance(cls, type) else type(cls))


@functools.lru_cache(maxsize=None)
def _declarations_of(cls: type) -> dict[str, Declared]:
    return {f.name: f.metadata[KEY] for f in dataclasses.fields(cls) if KEY in f.metadata}


def defaults(cls: Any) -> dict[str, Any]:
    """{field name: default} of the declared fields of a record class."""
    return {f.name: f.default for f in dataclasses.fields(cls) if KEY in f.metadata}


def check_declared(obj: Any) -> None:
    """Raise ValueError naming ``Class.field`` for the first declared field of ``obj`` that its
    declaration does not admit (:func:`aeb.params.check_range`'s message for a number)."""
    cls = type(obj).__name__
    for name, d in declarations(obj).items():
        value = getattr(obj, name)
        if d.kind == "bool":
            if not isinstance(value, bool):
                raise ValueError(f"{cls}.{name} = {value!r}: expected True or False")
            continue
        check_range(f"{cls}.{name}", value, lo=d.lo, hi=d.hi, lo_open=d.lo_open, hi_open=d.hi_open)
