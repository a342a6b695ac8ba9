"""Fixtures shared by the test packages.

The tests mirror the packages: ``aeb/`` (the controller and the ego model, no SUMO needed
for most), ``cosim/`` (single co-simulation runs), ``batch/`` (the Monte Carlo machinery),
``analysis/`` (statistics, figures, reports), ``e2e/`` (the commands and the install, in
subprocesses) and ``project/`` (lint and declared dependencies). ``support/`` holds the
measurement procedures that tests and benchmarks share.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The checkout's top folder.
REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def worktree_on_path():
    """Subprocesses (the CLI, spawned workers, Dask workers) import this checkout's packages:
    the checkout goes first on ``PYTHONPATH`` for the module's tests, and is taken off after."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
        yield REPO_ROOT
