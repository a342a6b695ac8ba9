"""A wrong friction belief (issue 7, section 4): the slip limit of the AEB's braking.

The controller believes a dry road (D = 0.9, lambda* = 0.072) on a wet or snowy one.
Before, the open-loop stopping brake below 4 m/s locked the wheels (slip 1.0). Its slip
limit (aeb.controller.stopping_limit_torque_of, engaged per axle once the slip exceeds
2 lambda* = 0.144 in STOPPING) holds the slip at the limit from the measured deceleration;
the slip controllers still stand down below 4 m/s. Checked here:

- no locked wheel: the largest slip stays below 0.5. A locked wheel has slip 1; 0.5 is
  beyond every preset's peak slip (at most 0.39, ice) and beyond the limit's overshoot at
  engagement (at most 0.33 at 1 ms, 0.17 at 0.1 ms: the slip passes the limit within one
  step, so that overshoot is numerics), and far below a lock;
- the same answer at ego steps of 1 ms and 0.1 ms (stop distance, impact speed);
- physics: no stop beats v^2 / (2 D g) of the real road;
- the limit off (ratio 0) locks the wheels in the same case, so the check can fail;
- with the friction known nothing changes (CCRs 50 on dry, the paper scenario): bit-identical
  traces with the limit on and off.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from aeb.ego import Ego
from aeb.params import EgoConfig, SupervisorParams
from aeb.recorder import Recorder
from aeb.road import friction_preset
from aeb.switching import STOPPING
from cosim.run import run_scenario
from cosim.scenario import load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from friction_cases import INSTANTANEOUS, friction_case  # noqa: E402

G = 9.81
STEPS = (1e-3, 1e-4)
NO_LOCK_SLIP = 0.5


def _stop(road: str, step_s: float, ratio: float = 2.0, v0: float = 3.9):
    """An ego at ``v0`` [m/s] (below 4 m/s: STOPPING from the start of braking) behind a stationary
    leader 2 m ahead, the paper's instantaneous brake, the controller believing dry. Returns
    (largest slip in STOPPING [-], median slip in STOPPING above 1 m/s [-], distance from the first
    braking to rest [m])."""
    cfg = EgoConfig(tyre=friction_preset(road), controller_tyre=friction_preset("dry"), step_s=step_s,
                    supervisor=SupervisorParams(stop_slip_limit_ratio=ratio))
    ego = Ego(cfg, v0, 0.0)
    rec = Recorder()
    for _ in range(1000):
        ego.advance(0.01, 2.0, 0.0, True, rec)
        if ego.state.speed_mps[0] == 0.0:
            break
    assert ego.state.speed_mps[0] == 0.0
    c = {k: np.asarray(val).reshape(-1) for k, val in rec.columns().items()}   # one vehicle
    mode = c["mode"]
    st = mode == STOPPING
    slip = np.maximum(c["slip_front"], c["slip_rear"])
    x = c["ego_position_m"]
    v = c["ego_speed_mps"]
    first = int(np.argmax(mode != 0))
    return slip[st].max(), float(np.median(slip[st & (v > 1.0)])), float(ego.state.position_m[0] - x[first])


@pytest.mark.parametrize("road", ["wet", "snow"])
def test_stopping_brake_does_not_lock_on_overestimated_friction(road):
    D = friction_preset(road).D
    lim = 2.0 * friction_preset("dry").peak_slip
    res = {h: _stop(road, h) for h in STEPS}
    for h, (peak, med, dist) in res.items():
        assert peak < NO_LOCK_SLIP, (road, h, peak)
        assert abs(med - lim) < 0.01, (road, h, med)          # held at the limit, not bang-bang around it
        assert dist >= 3.9 ** 2 / (2 * D * G), (road, h, dist)   # never beats the real road's friction
    d1, d2 = res[1e-3][2], res[1e-4][2]
    assert abs(d1 - d2) / d2 < 2e-3, (d1, d2)                 # the same stop at 1 ms and 0.1 ms
    # without the limit the same stop locks the wheels (the check can fail)
    for h in STEPS:
        assert _stop(road, h, ratio=0.0)[0] > 0.99


@pytest.mark.parametrize("controller, before_kmh", [("smc", 9.9), ("lqr", 8.4)])
def test_ccrs50_wet_believed_dry_instantaneous(controller, before_kmh):
    """The paper's brake: the wheels no longer lock below 4 m/s, and the impact is slower than the
    9.9 / 8.4 km/h measured before the limit. (It still happens: the dry belief starts the braking at
    the dry threshold, v^2 / (2 * 0.9 g) + 1 m, shorter than the wet road's stop.)"""
    out = {h: friction_case("wet", "dry", controller, True, h) for h in STEPS}
    for h, r in out.items():
        assert r["max_slip_stopping"] < NO_LOCK_SLIP, (h, r["max_slip_stopping"])
        assert r["max_slip_emergency"] < NO_LOCK_SLIP, (h, r["max_slip_emergency"])
        assert r["collision"] and r["impact_speed_kmh"] < before_kmh - 0.8, (h, r["impact_speed_kmh"])
    assert abs(out[1e-3]["impact_speed_kmh"] - out[1e-4]["impact_speed_kmh"]) < 0.5


def _trace(preset: str, overrides: list[str], controller: str):
    sc = replace(load_scenario(preset, overrides + ["trace_resolution='ego_step'"]), controller=controller)
    return run_scenario(sc).trace.drop(columns=["leader_id", "follower_id"], errors="ignore")


@pytest.mark.parametrize("controller", ["smc", "lqr"])
@pytest.mark.parametrize("preset, overrides", [("ccrs", []), ("ccrs", INSTANTANEOUS), ("paper", [])],
                         ids=["ccrs-default", "ccrs-instantaneous", "paper"])
def test_known_friction_unchanged(preset, overrides, controller):
    """Dry road, friction known: the limit never engages, the traces with it on and off are identical."""
    on = _trace(preset, overrides, controller)
    off = _trace(preset, overrides + ["supervisor.stop_slip_limit_ratio=0.0"], controller)
    assert on.equals(off)
    slip = np.maximum(on["slip_front"], on["slip_rear"])
    assert slip.max() < 2.0 * friction_preset("dry").peak_slip
