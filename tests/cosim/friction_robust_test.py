"""A wrong friction belief: the slip limit of the AEB's braking.

The controller believes a dry road (D = 0.9, lambda* = 0.072) on a wet or snowy one.
Before, the open-loop stopping brake below 4 m/s locked the wheels (slip 1.0). Its slip
limit (aeb.controller.stopping_limit_torque_of, engaged per axle once the slip exceeds
2 lambda* = 0.144 in STOPPING) holds the slip at the limit from the measured deceleration;
the slip controllers still stand down below 4 m/s. Checked here:

- no locked wheel: the slip is above 0.5 for at most one step, and at 0.1 ms never. A locked
  wheel has slip 1 and stays there; 0.5 is beyond every preset's peak slip (at most 0.39, ice).
  The limit's overshoot at engagement follows the step, since the limit acts on the slip measured
  once per ego step and the wheel past its peak at 0.7 m/s diverges within a fraction of a
  millisecond: measured 0.505 for one step at 1 ms on wet (0.15 at 0.1 ms; before the plant's
  Newton solves were split where they stalled, 92 of them ended unconverged at 1 ms and showed
  0.28);
- the same answer at ego steps of 1 ms and 0.1 ms (stop distance, impact speed);
- physics: no stop beats v^2 / (2 D g) of the real road;
- the limit off (ratio 0) locks the wheels in the same case, so the check can fail;
- with the friction known nothing changes (CCRs 50 on dry, the paper scenario): bit-identical
  traces with the limit on and off.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aeb.actuator import HYDRAULIC_BRAKE
from aeb.ego import Ego
from aeb.params import ActuatorParams, EgoConfig, SupervisorParams
from aeb.recorder import Recorder
from aeb.road import friction_preset
from aeb.switching import STOPPING
from cosim.run import run_scenario
from cosim.scenario import load_scenario

from tests.support.friction_cases import INSTANTANEOUS, friction_case

G = 9.81
STEPS = (1e-3, 1e-4)
NO_LOCK_SLIP = 0.5


def _stop(road: str, step_s: float, ratio: float = 2.0, v0: float = 3.9, hydraulic: bool = False):
    """An ego at ``v0`` [m/s] (below 4 m/s: STOPPING from the start of braking) behind a stationary
    leader 2 m ahead, the paper's instantaneous brake, the controller believing dry. Returns
    (largest slip in STOPPING [-], median slip in STOPPING above 1 m/s [-], distance from the first
    braking to rest [m], time with a wheel above NO_LOCK_SLIP [s]). ``hydraulic``: the presets' brake
    (aeb.actuator.HYDRAULIC_BRAKE with the 2 ms actuator-state feedback) instead."""
    cfg = EgoConfig(
        tyre=friction_preset(road),
        controller_tyre=friction_preset("dry"),
        step_s=step_s,
        supervisor=SupervisorParams(stop_slip_limit_ratio=ratio),
    )
    if hydraulic:
        cfg = replace(cfg, actuator=ActuatorParams(**HYDRAULIC_BRAKE, feedback_time_s=0.002))
    ego = Ego(cfg, v0, 0.0)
    rec = Recorder()
    for _ in range(1000):
        ego.advance(0.01, 2.0, 0.0, True, rec)
        if ego.state.speed_mps[0] == 0.0:
            break
    assert ego.state.speed_mps[0] == 0.0
    c = {k: np.asarray(val).reshape(-1) for k, val in rec.columns().items()}  # one vehicle
    mode = c["mode"]
    st = mode == STOPPING
    slip = np.maximum(c["slip_front"], c["slip_rear"])
    x = c["ego_position_m"]
    v = c["ego_speed_mps"]
    first = int(np.argmax(mode != 0))
    return (
        slip[st].max(),
        float(np.median(slip[st & (v > 1.0)])),
        float(ego.state.position_m[0] - x[first]),
        float((slip[st] > NO_LOCK_SLIP).sum() * step_s),
    )


@pytest.mark.parametrize("road", ["wet", "snow"])
def test_stopping_brake_does_not_lock_on_overestimated_friction(road):
    D = friction_preset(road).D
    lim = 2.0 * friction_preset("dry").peak_slip
    res = {h: _stop(road, h) for h in STEPS}
    for h, (peak, med, dist, above_s) in res.items():
        assert above_s <= h * (1 + 1e-9), (road, h, peak, above_s)
        assert h > 1e-4 or peak < NO_LOCK_SLIP, (road, h, peak)
        assert abs(med - lim) < 0.01, (road, h, med)  # held at the limit, not bang-bang around it
        assert dist >= 3.9**2 / (2 * D * G), (road, h, dist)  # never beats the real road's friction
    d1, d2 = res[1e-3][2], res[1e-4][2]
    assert abs(d1 - d2) / d2 < 2e-3, (d1, d2)  # the same stop at 1 ms and 0.1 ms
    # without the limit the same stop locks the wheels (the check can fail)
    for h in STEPS:
        assert _stop(road, h, ratio=0.0)[0] > 0.99


@pytest.mark.parametrize("road", ["wet", "snow"])
def test_stopping_brake_through_the_hydraulic_brake_unlocks(road):
    """Through the presets' brake (20 ms dead time, 70 ms lag, 30 kN m/s) the limit cannot stop the
    first lock: the open-loop torque above the road's peak is already in the dead time when the slip
    passes 0.144. It releases it, and the wheel then rolls to rest: measured 0.099 s locked on wet
    and 0.146-0.148 s on snow at both steps, against 0.34 s of 0.69 s and 1.26 s of 1.50 s without
    the limit. The time locked is physics (dead time and lag), the same at 1 ms and 0.1 ms."""
    D = friction_preset(road).D
    res = {h: _stop(road, h, hydraulic=True) for h in STEPS}
    for h, (_, med, dist, locked) in res.items():
        assert locked < 0.16, (road, h, locked)
        assert med < NO_LOCK_SLIP, (road, h, med)  # most of the stop rolls
        assert dist >= 3.9**2 / (2 * D * G), (road, h, dist)
    assert abs(res[1e-3][3] - res[1e-4][3]) < 0.005
    assert abs(res[1e-3][2] - res[1e-4][2]) / res[1e-4][2] < 2e-3
    for h in STEPS:
        assert _stop(road, h, ratio=0.0, hydraulic=True)[3] > 0.3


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
@pytest.mark.parametrize(
    "preset, overrides",
    [("ccrs", []), ("ccrs", INSTANTANEOUS), ("paper", [])],
    ids=["ccrs-default", "ccrs-instantaneous", "paper"],
)
def test_known_friction_unchanged(preset, overrides, controller):
    """Dry road, friction known: the limit never engages, the traces with it on and off are identical."""
    on = _trace(preset, overrides, controller)
    off = _trace(preset, overrides + ["supervisor.stop_slip_limit_ratio=0.0"], controller)
    assert on.equals(off)
    slip = np.maximum(on["slip_front"], on["slip_rear"])
    assert slip.max() < 2.0 * friction_preset("dry").peak_slip


def test_dry_stopping_through_a_lagged_brake_same_at_both_steps():
    """Dry road, friction known: CCRs 100, LQR, a 20 ms brake lag with the feedback
    (benchmarks/brake_delay.py, 'after'). The lag carries the EMERGENCY torque into STOPPING.
    Without the limit the front wheel locked at 3.9 m/s at a 1 ms step (slip 1.0, minimum gap
    0.81 m) but not at 0.1 ms (slip 0.06): a lock that followed the step size, numerics. With the
    limit both steps give the same stop: slip below 0.25 and 1.00 m short of the target."""
    from tests.support import brake_delay as bd

    def run(h, ratio):
        cfg = bd.config("lqr", 0.02, True, h)
        cfg = replace(cfg, supervisor=replace(cfg.supervisor, stop_slip_limit_ratio=ratio))
        r = bd.run(bd.CASES["CCRs100"], cfg)
        tr = r["trace"]
        st = (tr["mode"].astype(str) == "stopping").to_numpy()  # the trace's mode is a name
        assert not r["collision"]
        return float(np.maximum(tr.slip_front, tr.slip_rear).to_numpy()[st].max()), r["min_gap_m"]

    assert run(1e-3, 0.0)[0] > 0.99 and run(1e-4, 0.0)[0] < 0.25  # before: the answer followed the step
    for h in STEPS:
        peak, gap = run(h, 2.0)
        assert peak < 0.25, (h, peak)
        assert gap == pytest.approx(1.0, abs=0.01), (h, gap)
