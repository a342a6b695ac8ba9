"""The rows of a batch on disk: atomic Parquet part files in ``DIR/results.parquet/``.

Every part is written to a temporary name and renamed, holds at most one row per (sample,
controller) pair, and is compacted into larger parts at the end; :class:`PartStore` reads,
scans (for resume) and repairs the dataset. The schema comes from the configuration before
anything is written, so a sampled value of the wrong type fails first.
"""

from __future__ import annotations

import json
import secrets
from pathlib import Path
from typing import Any, Iterable

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from cosim import outputs
from cosim.batch.chunk_runner import KEY_COLUMNS, OUTCOME_COLUMNS, failed_outcome
from cosim.batch.errors import BatchError
from cosim.outputs import OutputError

#: At the end of a batch, parts of fewer than COMPACT_ROWS / 4 rows are merged (in name order)
#: into parts of up to COMPACT_ROWS rows, when there are more than COMPACT_MIN_PARTS of them:
#: a long batch flushes a part every few seconds, and a reader opens every file.
COMPACT_ROWS = 200_000
COMPACT_MIN_PARTS = 8
#: Parquet schema metadata key of a merged part: the JSON list of the part names it replaces.
REPLACES_KEY = b"aeb_cosim.replaces"

_ARROW_TYPES = {"bool": pa.bool_(), "float64": pa.float64(), "int64": pa.int64(), "string": pa.string()}


# -- schema and rows -------------------------------------------------------------------------
def arrow_type(values: Iterable[Any], name: str) -> pa.DataType:
    """The Arrow type of a sampled column from some of its values (bool, int64, float64 or string)."""
    kinds = set()
    for v in values:
        if v is None:
            continue  # a null
        if isinstance(v, bool) or type(v).__name__ == "bool_":
            kinds.add("bool")
        elif isinstance(v, int) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") in "iu"):
            kinds.add("int")
        elif isinstance(v, float) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") == "f"):
            kinds.add("float")
        elif isinstance(v, str):
            kinds.add("str")
        else:
            raise BatchError(f"sampled field {name}: a value of type {type(v).__name__} ({v!r}) cannot be a column")
    if kinds == {"bool"}:
        return pa.bool_()
    if kinds == {"int"}:
        return pa.int64()
    if kinds <= {"int", "float"} and kinds:
        return pa.float64()
    if "str" in kinds and not kinds & {"bool"}:
        return pa.string()  # text, or text and numbers (road_friction "dry" or 0.5): as text
    if not kinds:
        return pa.float64()  # no value yet: nulls
    raise BatchError(f"sampled field {name}: values of mixed types ({', '.join(sorted(kinds))})")


def results_schema(config, probe: int = 16) -> pa.Schema:
    """The Arrow schema of every part: sample_id, controller, the sampled columns, weight, the outcome, status, error.

    A sampled column's type comes from the values of the first ``probe`` samples and,
    for a field of :attr:`BatchConfig.fields` with a ``kind``, from its distribution (a
    continuous one is float64; a choice adds its ``support()``): whole numbers only are
    int64, numbers float64, text (or text and numbers) string, booleans bool.
    """
    names = list(config.sampled_columns())
    taken = [n for n in names if n in OUTCOME_COLUMNS or n in KEY_COLUMNS]
    if taken:
        raise BatchError(f"sampled field(s) {', '.join(taken)}: the name of a result column; rename the field")
    samples = config.samples(list(range(min(int(config.n), probe))))
    fields = [pa.field("sample_id", pa.int64()), pa.field("controller", pa.string())]
    dists = getattr(config, "fields", None) or {}
    for name in names:
        values = [s.values[name] for s in samples]
        dist = dists.get(name) if isinstance(dists, dict) else None
        dist = getattr(dist, "sampler", dist)  # what is drawn: the proposal where there is one
        if getattr(dist, "kind", None) in ("uniform", "normal", "lognormal"):
            values.append(0.5)  # a continuous field: float64 even if a draw was whole
        elif callable(getattr(dist, "support", None)):
            try:
                values += list(dist.support())  # every value a choice (or fixed) field can take
            except Exception:  # noqa: BLE001 - the probe alone decides then
                pass
        fields.append(pa.field(name, arrow_type(values, name)))
    fields.append(pa.field("weight", pa.float64()))  # the importance weight f/q (1.0 without proposals)
    fields += [pa.field(k, _ARROW_TYPES[t]) for k, t in OUTCOME_COLUMNS.items()]
    fields += [pa.field(k, _ARROW_TYPES[KEY_COLUMNS[k]]) for k in ("status", "error")]
    return pa.schema(fields)


def rows_table(rows: list[dict], schema: pa.Schema) -> pa.Table:
    """``rows`` as a table of ``schema``, sorted by (sample_id, controller)."""
    rows = sorted(rows, key=lambda r: (int(r["sample_id"]), str(r["controller"])))
    cols = {}
    for f in schema:
        vals = [r.get(f.name) for r in rows]
        if pa.types.is_floating(f.type):
            vals = [None if v is None else float(v) for v in vals]
        elif pa.types.is_integer(f.type):
            vals = [None if v is None else int(v) for v in vals]
        elif pa.types.is_boolean(f.type):
            vals = [None if v is None else bool(v) for v in vals]
        elif pa.types.is_string(f.type):
            vals = [None if v is None else str(v) for v in vals]
        cols[f.name] = pa.array(vals, type=f.type)
    return pa.Table.from_pydict(cols, schema=schema)


def failed_rows(sample, controllers: Iterable[str], error: str) -> list[dict]:
    """Failed rows of ``sample`` for ``controllers`` (the sampled values, an empty outcome, ``error``)."""
    return [
        {
            "sample_id": int(sample.sample_id),
            "controller": c,
            **dict(sample.values),
            "weight": float(getattr(sample, "weight", 1.0)),
            **failed_outcome(),
            "status": "failed",
            "error": error,
        }
        for c in controllers
    ]


# -- the parts of results.parquet -----------------------------------------------------------
class PartStore:
    """The part files of ``DIR/results.parquet`` (see the module docstring for the rules)."""

    def __init__(self, folder: Path, schema: pa.Schema) -> None:
        self.folder = Path(folder)
        self.schema = schema

    def parts(self) -> list[Path]:
        """The part files, by name."""
        return sorted(self.folder.glob("part-*.parquet")) if self.folder.is_dir() else []

    def _read(self, path: Path, columns: list[str] | None = None) -> pa.Table:
        try:
            return pq.read_table(path, columns=columns)
        except Exception as exc:  # noqa: BLE001 - an atomic writer leaves no half file: not ours
            raise OutputError(
                f"{path}: cannot read this part ({type(exc).__name__}: {exc}); add --force to "
                "replace the folder's results, or choose another --out",
                2,
            ) from None

    def scan(self) -> dict[tuple[int, str], str]:
        """(sample_id, controller) -> status of every row on disk."""
        found: dict[tuple[int, str], str] = {}
        for p in self.parts():
            t = self._read(p, ["sample_id", "controller", "status"]).to_pydict()
            for s, c, st in zip(t["sample_id"], t["controller"], t["status"]):
                found[(int(s), str(c))] = str(st)
        return found

    def add_unit_weights(self) -> int:
        """Give every part written before rows had a ``weight`` column (an older aeb-cosim) that
        column, 1.0 on every row (a batch without proposals: what those rows were), atomically;
        return how many parts were rewritten. Else the dataset's parts would differ in schema."""
        done = 0
        for p in self.parts():
            t = self._read(p)
            if "weight" in t.column_names or "weight" not in self.schema.names:
                continue
            t = t.append_column("weight", pa.array([1.0] * t.num_rows, pa.float64()))
            t = t.select([n for n in self.schema.names if n in t.column_names])
            outputs.atomic_write(p, lambda tmp, t=t: pq.write_table(t, tmp))
            done += 1
        return done

    def purge_failed(self) -> int:
        """Rewrite every part that holds failed rows without them (remove it if none is left); return how many went."""
        gone = 0
        for p in self.parts():
            t = self._read(p)
            failed = pc.equal(t["status"], "failed")
            n = pc.sum(failed).as_py() or 0
            if not n:
                continue
            keep = t.filter(pc.invert(failed))
            if keep.num_rows:
                outputs.atomic_write(p, lambda tmp, keep=keep: pq.write_table(keep, tmp))
            else:
                try:
                    p.unlink()
                except OSError as exc:
                    raise OutputError(f"cannot remove {p}: {outputs.os_error_reason(exc)}", 1) from None
            gone += n
        return gone

    def finish_compaction(self) -> int:
        """Remove the parts a merged part replaces that are still there (a kill between the
        merged part's rename and the removal of its sources left them: their rows are in it);
        return how many went. Run before the parts are read."""
        gone = 0
        names = {p.name: p for p in self.parts()}
        for p in list(names.values()):
            if p.name not in names:  # itself replaced by a merged part seen before
                continue
            meta = pq.read_schema(p).metadata or {}
            for name in json.loads(meta.get(REPLACES_KEY, b"[]")):
                if name in names and name != p.name:
                    try:
                        names.pop(name).unlink()
                    except OSError as exc:
                        raise OutputError(
                            f"cannot remove {self.folder / name}: {outputs.os_error_reason(exc)}", 1
                        ) from None
                    gone += 1
        return gone

    def compact(self, max_rows: int | None = None, min_parts: int | None = None) -> tuple[int, int]:
        """Merge the small parts (fewer than ``max_rows // 4`` rows), in name order, into parts of
        at most ``max_rows`` rows (default :data:`COMPACT_ROWS`), if there are more than
        ``min_parts`` of them (default :data:`COMPACT_MIN_PARTS`); return (parts before, parts after).

        Each merged part is written atomically like any part, and records the names of the
        parts it replaces (:data:`REPLACES_KEY`); only then are they removed. A kill in
        between leaves rows twice on disk until :meth:`finish_compaction` (which every
        ``aeb-cosim batch`` of the folder runs first) removes the replaced parts: no row is
        ever only in a file that is not yet complete.
        """
        max_rows = COMPACT_ROWS if max_rows is None else int(max_rows)
        min_parts = COMPACT_MIN_PARTS if min_parts is None else int(min_parts)
        parts = self.parts()
        small = [(p, pq.read_metadata(p).num_rows) for p in parts]
        small = [(p, k) for p, k in small if k < max_rows // 4]
        if len(small) <= min_parts:
            return len(parts), len(parts)
        groups: list[list[Path]] = [[]]
        rows = 0
        for p, k in small:
            if groups[-1] and rows + k > max_rows:
                groups.append([])
                rows = 0
            groups[-1].append(p)
            rows += k
        for group in groups:
            if len(group) < 2:
                continue
            table = pa.concat_tables([self._read(p).select(self.schema.names).cast(self.schema) for p in group])
            table = table.replace_schema_metadata({REPLACES_KEY: json.dumps([p.name for p in group]).encode()})
            ids = table["sample_id"].to_pylist()
            path = self.folder / f"part-{min(ids):06d}-{max(ids):06d}-{secrets.token_hex(4)}.parquet"
            outputs.atomic_write(path, lambda tmp, table=table: pq.write_table(table, tmp))
            for p in group:
                try:
                    p.unlink()
                except OSError as exc:
                    raise OutputError(f"cannot remove {p}: {outputs.os_error_reason(exc)}", 1) from None
        return len(parts), len(self.parts())

    def write(self, rows: list[dict]) -> Path:
        """``rows`` as a new part, atomically; return its path."""
        table = rows_table(rows, self.schema)
        ids = table["sample_id"].to_pylist()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the folder {self.folder}: {outputs.os_error_reason(exc)}", 1) from None
        path = self.folder / f"part-{min(ids):06d}-{max(ids):06d}-{secrets.token_hex(4)}.parquet"
        return outputs.atomic_write(path, lambda tmp: pq.write_table(table, tmp))

    def read(self) -> pd.DataFrame:
        """All rows (as ``pandas.read_parquet`` of the folder reads them), sorted by sample and controller."""
        if not self.parts():
            return pd.DataFrame({f.name: pd.Series(dtype=object) for f in self.schema})
        df = pd.read_parquet(self.folder)
        return df.sort_values(["sample_id", "controller"], kind="stable").reset_index(drop=True)
