"""Checks of the outcome tables the analysis functions take (shared by them; no other analysis import)."""

from __future__ import annotations

import pandas as pd


def check_table(df: pd.DataFrame, name: str = "outcomes") -> None:
    """An outcome table must be a non-empty DataFrame: else ValueError naming ``name``."""
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"{name} must be a pandas DataFrame, got {type(df).__name__}")
    if df.empty:
        raise ValueError(f"{name} is empty: no rows to analyse")


def group_keys(df: pd.DataFrame, by) -> list[str]:
    """``by`` (a column, a list of them, or None) as a list of columns of ``df``: else ValueError naming the missing."""
    keys = [by] if isinstance(by, str) else (list(by) if by else [])
    missing = [k for k in keys if k not in df.columns]
    if missing:
        raise ValueError(f"by = {by!r}: no column(s) {missing}; columns are {', '.join(map(str, df.columns))}")
    return keys


__all__ = ["check_table", "group_keys"]


def is_weighted(df: pd.DataFrame) -> bool:
    """Whether the rows are importance-sampled: a ``weight`` column that is not 1.0 throughout (a batch
    without proposals writes weight 1.0 on every row)."""
    return "weight" in df.columns and not pd.to_numeric(df["weight"], errors="coerce").eq(1.0).all()
