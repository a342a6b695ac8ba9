"""A recorder that keeps per-step histories as columns (no printing, no I/O).

Each call to :meth:`Recorder.record` appends one sample of named arrays of shape (n,)
(one value per vehicle of the batch). :meth:`Recorder.record_block` appends a block of
samples at once, arrays of shape (steps, n), and :meth:`Recorder.record_packed` a block
packed into one float array (columns, steps, n), which is what the ego's compiled
kernel writes per outer step: it is kept as it is, and split into columns (and cast
to their dtypes) only when :meth:`Recorder.columns` is called. :meth:`Recorder.columns`
stacks everything into arrays of shape (steps, n). Turning them into a table is the
caller's business (``cosim`` builds pandas DataFrames from them).
"""

from __future__ import annotations

import numpy as np


class Recorder:
    """Column-wise history of a batch simulation."""

    def __init__(self, every: int = 1) -> None:
        """``every``: keep one sample in ``every`` of each packed block (its first; 1 keeps all).

        Decimation saves memory in long runs: with ``every`` equal to the substeps per
        outer step, a packed block keeps only its first row, the state at the start of
        the outer step. :meth:`expand_last` puts the last block back at full resolution
        (the co-simulation does so for the step in which a contact happens).
        """
        if int(every) != every or every < 1:
            raise ValueError(f"Recorder: every = {every!r} must be a whole number >= 1")
        self.every = int(every)
        self._names: tuple[str, ...] | None = None
        # chunks in order: a dict {name: (samples, ...) array}, or (names, block (columns, samples, n), dtypes)
        self._chunks: list = []
        self._len = 0
        self._last_full: np.ndarray | None = None  # the last packed block before decimation

    def _check_names(self, names) -> None:
        names = tuple(names)
        if self._names is None:
            self._names = names
        elif names != self._names:
            raise ValueError(f"Recorder: columns {names} differ from the first sample's {self._names}")

    def record(self, **columns) -> None:
        """Append one sample; every call must give the same column names."""
        self._check_names(columns)
        self._chunks.append({k: np.array(v, copy=True)[None] for k, v in columns.items()})
        self._len += 1

    def record_block(self, columns: dict[str, np.ndarray]) -> None:
        """Append ``steps`` samples at once: each column an array of shape (steps, n) (copied)."""
        self._check_names(columns)
        block = {k: np.array(v, copy=True) for k, v in columns.items()}
        self._chunks.append(block)
        self._len += next(iter(block.values())).shape[0] if block else 0

    def record_packed(self, names: tuple[str, ...], block: np.ndarray, dtypes: dict | None = None) -> None:
        """Append ``steps`` samples packed as one array (len(names), steps, n), column c named ``names[c]``.

        The block is kept without a copy (the caller hands it over and must not change
        it); columns listed in ``dtypes`` are cast to that dtype by :meth:`columns`.
        """
        self._check_names(names)
        if self.every > 1:
            self._last_full = block
            block = np.ascontiguousarray(block[:, :: self.every])  # a copy: the full block is not kept alive
        self._chunks.append((self._names, block, dtypes or {}))
        self._len += block.shape[1]

    def expand_last(self) -> None:
        """Replace the last packed block by its full-resolution original (no-op without decimation)."""
        if self._last_full is None or not self._chunks or isinstance(self._chunks[-1], dict):
            return
        names, block, dtypes = self._chunks[-1]
        self._chunks[-1] = (names, self._last_full, dtypes)
        self._len += self._last_full.shape[1] - block.shape[1]
        self._last_full = None

    @property
    def last_block_rows(self) -> int:
        """Samples kept of the last record call."""
        if not self._chunks:
            return 0
        last = self._chunks[-1]
        return next(iter(last.values())).shape[0] if isinstance(last, dict) else last[1].shape[1]

    def __len__(self) -> int:
        return self._len

    def columns(self) -> dict[str, np.ndarray]:
        """Histories as arrays of shape (steps, n)."""
        names = self._names
        if names is None:
            return {}
        # runs of consecutive packed blocks are joined first: one concatenation per run, not per block and column
        parts: dict[str, list[np.ndarray]] = {k: [] for k in names}
        dtypes: dict = {}
        run: list[np.ndarray] = []

        def flush() -> None:
            if run:
                big = run[0] if len(run) == 1 else np.concatenate(run, axis=1)
                for c, name in enumerate(names):
                    parts[name].append(big[c])
                run.clear()

        for chunk in self._chunks:
            if isinstance(chunk, dict):
                flush()
                for name in names:
                    parts[name].append(chunk[name])
            else:
                run.append(chunk[1])
                dtypes.update(chunk[2])
        flush()
        out = {}
        for name, p in parts.items():
            col = p[0] if len(p) == 1 else np.concatenate(p)
            out[name] = col.astype(dtypes[name]) if name in dtypes else col.copy() if len(p) == 1 else col
        return out
