"""The batch workers' allocator (:mod:`cosim.batch.allocator`): found, preloaded, checked at input.

That the tables do not depend on it is tested end to end in ``tests/batch_e2e_test.py``
(``test_tables_do_not_depend_on_the_workers_allocator``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from pathlib import Path

import pytest

from cosim import batch
from cosim.batch import allocator
from cosim.batch.config import load_batch_config

ROOT = Path(__file__).resolve().parents[2]
LINUX = sys.platform.startswith("linux")


@pytest.mark.skipif(not LINUX, reason="cmeel-mimalloc is a dependency on Linux only")
def test_the_mimalloc_wheel_is_installed_and_found():
    lib = allocator.mimalloc_library()
    assert lib is not None and lib.is_file() and lib.name.startswith("libmimalloc.so")
    assert allocator.worker_preload() == ("mimalloc", lib)


def test_the_choices_of_the_environment_variable(monkeypatch, tmp_path):
    monkeypatch.setenv(allocator.ENV, "system")
    assert allocator.worker_preload() == ("system", None)
    lib = tmp_path / "libother.so"
    lib.write_bytes(b"")
    monkeypatch.setenv(allocator.ENV, str(lib))
    assert allocator.worker_preload() == ("libother.so", lib.resolve())
    monkeypatch.setenv(allocator.ENV, "jemalloc")
    with pytest.raises(
        allocator.AllocatorError,
        match=r"AEB_COSIM_WORKER_MALLOC='jemalloc': must be one of "
        r"mimalloc, system or the path of an existing",
    ):
        allocator.worker_preload()


def test_a_bad_value_stops_the_batch_before_anything_is_written(monkeypatch, tmp_path):
    monkeypatch.setenv(allocator.ENV, str(tmp_path / "missing.so"))
    cfg = load_batch_config(ROOT / "examples" / "lead_braking_mc.toml", n=2)
    out = tmp_path / "out"
    with pytest.raises(batch.BatchError, match="AEB_COSIM_WORKER_MALLOC=.*missing.so"):
        batch.run_batch(cfg, out, workers=1, progress=False)
    assert not out.exists()


def _child_report(queue) -> None:
    before = os.environ.get("LD_PRELOAD")
    ours = allocator.restore_preload()
    queue.put(
        (
            before,
            ours,
            allocator.is_mapped(ours),
            os.environ.get("LD_PRELOAD"),
            os.environ.get(allocator.SAVED_PRELOAD_ENV),
        )
    )


@pytest.mark.skipif(not LINUX, reason="LD_PRELOAD and /proc/self/maps: Linux")
def test_a_spawned_worker_runs_with_mimalloc_and_gets_the_users_preload_back(monkeypatch):
    """As ``cosim.batch.local_rows`` starts its workers: spawn inside worker_environment."""
    lib = allocator.mimalloc_library()
    user = "/lib/x86_64-linux-gnu/libm.so.6" if Path("/lib/x86_64-linux-gnu/libm.so.6").exists() else None
    if user:
        monkeypatch.setenv("LD_PRELOAD", user)
    else:
        monkeypatch.delenv("LD_PRELOAD", raising=False)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    with allocator.worker_environment(lib):
        proc = ctx.Process(target=_child_report, args=(queue,))
        proc.start()
    assert os.environ.get("LD_PRELOAD") == user and allocator.SAVED_PRELOAD_ENV not in os.environ  # parent as before
    before, ours, loaded, after, saved = queue.get(timeout=60)
    proc.join(60)
    assert before == (f"{lib}:{user}" if user else str(lib))
    assert ours == lib and loaded and not allocator.is_mapped(lib)  # mimalloc in the child, not in the parent
    assert after == user and saved is None
