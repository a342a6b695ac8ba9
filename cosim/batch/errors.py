"""The errors of a batch run that end ``aeb-cosim batch`` with one line."""

from __future__ import annotations

from pathlib import Path

from cosim.scenario import ScenarioError


class BatchError(Exception):
    """The batch cannot go on (e.g. the worker processes cannot start); one line, exit code 1."""

    exit_code = 1


class BatchInterrupted(Exception):
    """Ctrl-C: ``kept`` of ``total`` rows are on disk in ``folder``."""

    def __init__(self, kept: int, total: int, folder: Path) -> None:
        super().__init__(f"interrupted: {kept} of {total} rows kept in {folder}/; run the same command to resume")
        self.kept, self.total, self.folder = kept, total, folder


class BatchConfigError(ScenarioError):
    """A batch file is invalid; the message starts with the file name and names the key."""
