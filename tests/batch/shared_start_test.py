"""Controllers sharing a traffic run's start (cosim.run.run_controllers): the same outcomes as
one run per controller, bit for bit, and the sharing really happens.

Real runs throughout: the shipped traffic example's samples (libsumo, the ego kernel, the
warm states), 30 s each as the example has them, so that the controllers' egos part
mid-run and the run forks there. The pairs are SMC and the TTC-staged AEB, which brake at
different times (3.5-15.4 s into the first four samples): SMC and LQR brake alike in this
traffic's short interventions (both start from the same feed-forward torque and the slip rarely
reaches its target before the supervisor lets go), and part in one of the four, 11.6 s in.
"""

from __future__ import annotations

import math
import threading
from dataclasses import replace
from pathlib import Path

import pytest

import cosim
import cosim.shared_start as shared_start_module
from cosim.batch.config import load_batch_config
from cosim.run import can_share_start, run_controllers, run_scenario

ROOT = Path(cosim.__file__).resolve().parents[1]
TRAFFIC = ROOT / "examples" / "traffic_mc.toml"
#: the run's own timing, the only keys that may differ
WALL = ("wall_time_s", "warmup_wall_s")
#: two controllers whose egos part in each of the first four samples
PAIR = ("smc", "ttc")


def _same(a: dict, b: dict) -> list[str]:
    """Keys whose values differ (NaN equals NaN), wall times aside."""
    assert set(a) == set(b)
    return [
        k
        for k in a
        if k not in WALL and not (a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])))
    ]


def _samples(n: int):
    return list(load_batch_config(TRAFFIC, n=n).samples(range(n)))


@pytest.fixture(scope="module")
def four():
    """The first 4 samples of the traffic example, with SMC and the TTC AEB: alone and sharing."""
    out = []
    for s in _samples(4):
        alone = [run_scenario(s.scenario, c, trace=False) for c in PAIR]
        shared = run_controllers(s.scenario, PAIR, share_start=True)
        out.append((s, alone, shared))
    return out


def test_sharing_gives_the_outcomes_of_runs_alone_bit_for_bit(four):
    parted = 0
    for s, alone, shared in four:
        for a, b in zip(alone, shared):
            assert a.outcome["controller"] == b.outcome["controller"]
            assert _same(a.outcome, b.outcome) == [], (s.sample_id, a.outcome["controller"])
            assert a.shared_until_s == 0.0
            assert a.outcome["end_reason"] == "duration" and a.outcome["sim_time_s"] == pytest.approx(30.0)
        until = [r.shared_until_s for r in shared]
        assert until[0] == until[1] > 0.0  # both shared the same start
        parted += until[0] < 30.0 - 1e-9
    # the egos parted mid-run (then the run forked) in most of them: the fork was exercised
    assert parted >= 3


@pytest.mark.parametrize("ego_step_s", [0.001, 0.002])
def test_three_controllers_at_two_ego_steps(ego_step_s):
    s = _samples(2)[1]  # the TTC ego parts from the others 3.45 s in (at 1 ms)
    sc = replace(
        s.scenario,
        ego_step_s=ego_step_s,
        duration_s=12.0,
        sensor=replace(s.scenario.sensor, gap_noise_std_m=0.05, speed_noise_std_mps=0.05),
    )
    ctl = ("smc", "lqr", "ttc")
    shared = run_controllers(sc, ctl, share_start=True)
    for c, b in zip(ctl, shared):
        a = run_scenario(sc, c, trace=False)
        assert _same(a.outcome, b.outcome) == [], c
        assert b.outcome["end_reason"] == "duration" and b.outcome["sim_time_s"] == pytest.approx(12.0)
    assert all(0.0 < r.shared_until_s < 12.0 for r in shared)


def test_a_copy_that_fails_has_its_controller_run_alone(monkeypatch):
    s = _samples(2)[1]
    sc = replace(s.scenario, duration_s=10.0)
    real_exit = shared_start_module.ForkedCopies.exit

    def broken(self, results, error=None):  # in the forked copy only: it dies without a word
        import os

        os._exit(7)

    monkeypatch.setattr(shared_start_module.ForkedCopies, "exit", broken)
    shared = run_controllers(sc, PAIR, share_start=True)
    monkeypatch.setattr(shared_start_module.ForkedCopies, "exit", real_exit)
    assert shared[0].shared_until_s > 0.0 and shared[1].shared_until_s == 0.0  # ttc's copy died: run alone
    for c, b in zip(PAIR, shared):
        assert _same(run_scenario(sc, c, trace=False).outcome, b.outcome) == [], c
        assert b.outcome["end_reason"] == "duration" and b.outcome["sim_time_s"] == pytest.approx(10.0)


def test_no_sharing_beside_other_threads():
    others = [t for t in threading.enumerate() if t is not threading.main_thread() and type(t).__name__ != "TMonitor"]
    assert can_share_start() == (not others)
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not can_share_start()
    finally:
        stop.set()
        t.join()
