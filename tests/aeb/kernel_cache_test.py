"""The compiled kernels' cache: a folder per version of aeb's sources, and no side effects on import."""

import shutil
import subprocess
import sys
from pathlib import Path

from aeb import kernel_cache
from aeb.ego import _advance_kernel


def test_an_edit_of_any_source_gives_a_new_cache_folder(tmp_path):
    copy = tmp_path / "aeb"
    shutil.copytree(kernel_cache.PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = kernel_cache.sources_digest(copy)
    assert before == kernel_cache.sources_digest(kernel_cache.PACKAGE_DIR)
    tyre = copy / "tyre.py"
    tyre.write_text(tyre.read_text() + "\n# an edit\n")
    assert kernel_cache.sources_digest(copy) != before


def test_the_ego_kernel_is_cached_in_the_folder_of_the_current_sources():
    path = Path(_advance_kernel._cache._cache_path)
    assert path.is_relative_to(kernel_cache.cache_dir())
    assert kernel_cache.sources_digest()[:16] in kernel_cache.cache_dir().name


def test_importing_aeb_deletes_and_changes_no_file(tmp_path):
    pycache = kernel_cache.PACKAGE_DIR / "__pycache__"
    stale = pycache / "tyre.friction_of-0.py311.1.nbc"  # what an older layout left behind
    pycache.mkdir(exist_ok=True)
    made = not stale.exists()
    stale.write_bytes(b"old")
    try:
        files = {p: p.stat().st_mtime_ns for p in pycache.rglob("*") if p.is_file() and p.suffix != ".pyc"}
        subprocess.run([sys.executable, "-c", "import aeb, aeb.ego, aeb.tyre"], check=True, cwd=tmp_path)
        after = {p: p.stat().st_mtime_ns for p in files if p.exists()}
        assert after == files
    finally:
        if made:
            stale.unlink(missing_ok=True)
