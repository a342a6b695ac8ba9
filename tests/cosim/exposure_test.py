"""A row's exposure: the distance its ego drove in the measured window (``distance_m``), beside ``sim_time_s``.

Checked against physics: an ego cruising with nothing to brake for drives v T; a stop from v0 is
never shorter than v0^2 / (2 D g); the row's distance is the trace's, and does not follow the ego
step. The per-km rates built on it are in tests/analysis/exposure_test.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from aeb.ego import Ego
from aeb.params import EgoConfig
from cosim.run import friction_tyre, run_scenario
from cosim.scenario import load_scenario


@pytest.mark.parametrize("step_s", [1e-3, 5e-4])
def test_a_cruising_ego_drives_v_times_t(step_s):
    ego = Ego(EgoConfig(step_s=step_s), 25.0, 100.0)  # no leader: the speed regulator holds 25 m/s
    for _ in range(300):
        ego.advance_one(0.01, 0.0, 0.0, False)
    assert float(ego.state.speed_mps[0]) == pytest.approx(25.0, abs=1e-9)
    assert ego.distance_m(0) == pytest.approx(25.0 * 3.0, rel=1e-12)
    ego.reset_vehicle(0, EgoConfig(step_s=step_s), 10.0, -50.0)  # a new vehicle in the slot: measured from its start
    for _ in range(100):
        ego.advance_one(0.01, 0.0, 0.0, False)
    assert ego.distance_m(0) == pytest.approx(10.0, rel=1e-12)


def test_the_paper_stop_is_a_physical_distance_at_two_ego_steps():
    """The paper scenario ends at rest: its distance is the trace's (to one ego step's travel), at
    least the friction-limited stop v0^2 / (2 D g), and the same at 1 ms and 0.5 ms ego steps."""
    got = {}
    for step in (1e-3, 5e-4):
        sc = load_scenario("paper", [f"ego_step_s={step}"])
        res = run_scenario(sc, "smc", trace=True)
        o, log = res.outcome, res.trace
        assert o["end_reason"] == "at_rest", o["end_reason"]  # it played out: the ego stopped
        v0 = sc.ego_speed_kmh / 3.6
        x = log["ego_position_m"].to_numpy()
        assert abs(o["distance_m"] - (x[-1] - x[0])) <= v0 * step + 1e-9
        assert o["distance_m"] >= v0**2 / (2 * friction_tyre(sc.road_friction).D * 9.81)
        assert o["distance_m"] <= v0 * o["sim_time_s"]
        got[step] = o["distance_m"]
    assert got[5e-4] == pytest.approx(got[1e-3], abs=0.05)  # physics, not numerics: within 5 cm


def test_a_traffic_row_carries_its_exposure():
    sc = load_scenario("traffic", ["duration_s=4", "traffic.warmup_s=5"])
    o = run_scenario(sc, "smc").outcome
    assert o["end_reason"] == "duration" and o["sim_time_s"] == pytest.approx(4.0)
    speed_bound = max(sc.ego_speed_kmh, sc.ego_set_speed_kmh or 0.0) / 3.6 + 1.0
    assert 0.0 < o["distance_m"] <= speed_bound * 4.0
    assert np.isfinite(o["distance_m"])
