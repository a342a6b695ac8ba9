"""LQR gain schedules kept on disk (cosim.gain_cache): the same bits as solved, and safe."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aeb import slip_lqr
from aeb.params import LQRParams, TyreParams, VehicleParams
from cosim import gain_cache
from cosim.gain_cache import CACHE_DIR_ENV, gain_schedule

WET = TyreParams(B=20.31, C=1.4798, D=0.82)


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """An empty cache folder and a process that holds no schedule."""
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(slip_lqr, "_SCHEDULES", {})
    return tmp_path / "cache"


def test_read_back_is_the_solved_schedule(fresh):
    made = gain_schedule(VehicleParams(), WET, LQRParams())
    files = list(fresh.glob("lqr-*.npz"))
    assert len(files) == 1
    slip_lqr._SCHEDULES.clear()
    read = gain_schedule(VehicleParams(), WET, LQRParams())
    assert read is not made  # it came from the file, not from memory
    solved = slip_lqr.GainSchedule(VehicleParams(), WET, LQRParams())
    for a, b in ((read.gains, solved.gains), (read.slips, solved.slips), (read.speeds_mps, solved.speeds_mps)):
        assert a.dtype == np.float64 and np.array_equal(a, b)
    assert read.max_design_slip == solved.max_design_slip
    # and the process keeps it: the Ego's own lookup finds it without solving
    assert slip_lqr.gain_schedule(VehicleParams(), WET, LQRParams()) is read


def test_other_parameters_other_file(fresh):
    gain_schedule(VehicleParams(), WET, LQRParams())
    gain_schedule(VehicleParams(), WET, replace(LQRParams(), r_torque=LQRParams().r_torque * 2.0))
    gain_schedule(VehicleParams(), replace(WET, D=0.8), LQRParams())
    assert len(list(fresh.glob("lqr-*.npz"))) == 3


def test_a_damaged_file_is_made_again(fresh):
    gain_schedule(VehicleParams(), WET, LQRParams())
    (path,) = fresh.glob("lqr-*.npz")
    path.write_bytes(b"not an npz file")
    slip_lqr._SCHEDULES.clear()
    sch = gain_schedule(VehicleParams(), WET, LQRParams())
    assert np.array_equal(sch.gains, slip_lqr.GainSchedule(VehicleParams(), WET, LQRParams()).gains)
    with np.load(path) as f:  # written again, whole
        assert np.array_equal(f["gains"], sch.gains)


def test_a_file_of_another_key_is_not_used(fresh):
    gain_schedule(VehicleParams(), WET, LQRParams())
    (path,) = fresh.glob("lqr-*.npz")
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["key"] = np.array("someone else's")
    arrays["gains"] = arrays["gains"] * 0.0
    np.savez(path, **arrays)
    slip_lqr._SCHEDULES.clear()
    assert np.abs(gain_schedule(VehicleParams(), WET, LQRParams()).gains).max() > 0.0


def test_off_and_unwritable(monkeypatch, tmp_path):
    monkeypatch.setattr(slip_lqr, "_SCHEDULES", {})
    monkeypatch.setenv(CACHE_DIR_ENV, "none")
    assert gain_cache.cache_dir() is None
    assert gain_schedule(VehicleParams(), WET, LQRParams()).gains.shape[0] == 2
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv(CACHE_DIR_ENV, str(blocker / "cache"))  # cannot be a folder
    slip_lqr._SCHEDULES.clear()
    assert gain_schedule(VehicleParams(), WET, LQRParams()).gains.shape[0] == 2


def test_a_run_is_the_same_with_and_without_the_cache(fresh, monkeypatch):
    from cosim.run import run_scenario
    from cosim.scenario import load_scenario

    sc = replace(load_scenario("ccrs"), controller="lqr")
    with_file = run_scenario(sc, trace=False).outcome  # solves and writes
    slip_lqr._SCHEDULES.clear()
    from_file = run_scenario(sc, trace=False).outcome  # reads the file
    monkeypatch.setenv(CACHE_DIR_ENV, "none")
    slip_lqr._SCHEDULES.clear()
    solved = run_scenario(sc, trace=False).outcome  # solves, no disk
    assert with_file["sim_time_s"] > 1.0 and with_file["n_activations"] >= 1 and with_file["end_reason"] == "at_rest"
    for key in ("min_gap_m", "final_gap_m", "peak_decel_mps2", "min_ttc_s", "sim_time_s", "collision"):
        assert from_file[key] == solved[key] == with_file[key], key


def test_the_key_follows_the_toolkit_version(monkeypatch):
    """Two versions of the toolkit (or two venvs with different ones) sharing the cache folder
    never read each other's schedules: the version is part of every key."""
    from importlib import metadata

    from aeb.params import LQRParams, TyreParams, VehicleParams
    from cosim import gain_cache

    real = metadata.version
    keys = []
    for fake in (None, "999.0"):
        monkeypatch.setattr(gain_cache, "_FINGERPRINT", None)
        monkeypatch.setattr(
            gain_cache.metadata, "version", (lambda d, f=fake: f if d == "aeb-cosim" and f else real(d))
        )
        keys.append(gain_cache.schedule_key(VehicleParams(), TyreParams(), LQRParams()))
    monkeypatch.setattr(gain_cache, "_FINGERPRINT", None)
    assert keys[0] != keys[1]
