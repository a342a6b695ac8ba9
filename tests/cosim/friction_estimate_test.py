"""A road wetter than believed, through the presets' hydraulic brake: the
road-friction estimate of EMERGENCY (aeb.controller, SupervisorParams.emergency_slip_limit).

The controller believes dry (D = 0.9) on a wet road (D = 0.82). Through the 20 ms dead time and
70 ms lag the feedback's target, capped at the believed tyre's peak torque, locks a front wheel
already in EMERGENCY, and before the estimate the lock repeated every ~0.33 s (CCRs 50: impact
23.2 km/h SMC, 23.6 km/h LQR). With the estimate, once a wheel's slip exceeds 0.5 (past the peak
of every preset) the torque is capped at the peak torque of mu_est = largest measured |a_x| / g.
Checked here, at ego steps of 1 ms and 0.1 ms:

- the first lock stays (the torque is already in the dead time), but it is the only one: the
  time with a wheel above slip 0.5 in EMERGENCY is at most 0.15 s (before: locks to the impact);
- the impact is slower than 16 km/h (measured 12.6 SMC / 12.8 LQR) and the two steps agree
  within 0.5 km/h;
- the estimate off (emergency_slip_limit = 0) gives back the old impacts above 22 km/h, so the
  checks can fail;
- physics: the impact speed is not below sqrt(V_b^2 - 2 D g gap_b) of the real road from the
  start of braking (a stop cannot beat v^2 / (2 D g));
- with the friction known nothing changes (CCRs 50 on dry, both brakes; the paper scenario):
  bit-identical traces with the estimate on and off.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from aeb.road import friction_preset
from aeb.switching import EMERGENCY, MODE_NAMES
from cosim.run import run_scenario
from cosim.scenario import load_scenario

from tests.support.friction_cases import INSTANTANEOUS, friction_case

G = 9.81
STEPS = (1e-3, 1e-4)
LOCK_SLIP = 0.5


def _lock_time_and_bound(r: dict, road: str) -> tuple[float, float]:
    """(time with a wheel above LOCK_SLIP in EMERGENCY [s], physical bound on the impact speed [km/h])."""
    tr = r["trace"]
    t = tr["time_s"].to_numpy()
    h = float(t[1] - t[0])
    em = tr["mode"].astype(str).to_numpy() == MODE_NAMES[EMERGENCY]
    slip = np.maximum(tr["slip_front"].to_numpy(), tr["slip_rear"].to_numpy())
    k = int(np.argmax(em))
    v_b, gap_b = tr["ego_speed_mps"].iloc[k], tr["gap_m"].iloc[k]
    D = friction_preset(road).D
    bound = math.sqrt(max(v_b * v_b - 2.0 * D * G * gap_b, 0.0)) * 3.6
    return float(np.count_nonzero(em & (slip > LOCK_SLIP))) * h, bound


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_wet_believed_dry_hydraulic_one_lock_and_slower_impact(controller):
    out = {h: friction_case("wet", "dry", controller, False, h) for h in STEPS}
    for h, r in out.items():
        lock_s, bound = _lock_time_and_bound(r, "wet")
        assert lock_s <= 0.15, (h, lock_s)
        assert r["collision"] and r["impact_speed_kmh"] < 16.0, (h, r["impact_speed_kmh"])
        assert r["impact_speed_kmh"] >= bound, (h, r["impact_speed_kmh"], bound)
    assert abs(out[1e-3]["impact_speed_kmh"] - out[1e-4]["impact_speed_kmh"]) < 0.5


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_wet_believed_dry_hydraulic_estimate_off_locks(controller):
    """Without the estimate the same case keeps locking and hits above 22 km/h: the checks above can fail."""
    for h in STEPS:
        sc = replace(
            load_scenario(
                "ccrs",
                [
                    "road_friction='wet'",
                    "assumed_friction='dry'",
                    "duration_s=40.0",
                    f"ego_step_s={h!r}",
                    "ego_speed_kmh=50.0",
                    "trace_resolution='ego_step'",
                    "supervisor.emergency_slip_limit=0.0",
                ],
            ),
            controller=controller,
        )
        res = run_scenario(sc)
        r = {"trace": res.trace}
        lock_s, _ = _lock_time_and_bound(r, "wet")
        assert res.outcome["collision"] and res.outcome["impact_speed_kmh"] > 22.0, (h, res.outcome)
        assert lock_s > 0.3, (h, lock_s)


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_snow_believed_dry_hydraulic_not_worse_and_physical(controller):
    """Snow believed dry: the collision stays (the dry threshold starts the braking too late: the
    bound from the start of braking is 38.1 km/h), the estimate does not make it worse than the
    40.6 / 40.7 km/h before, and the two steps agree."""
    out = {h: friction_case("snow", "dry", controller, False, h) for h in STEPS}
    for h, r in out.items():
        _, bound = _lock_time_and_bound(r, "snow")
        assert bound <= r["impact_speed_kmh"] <= 40.6, (h, r["impact_speed_kmh"], bound)
    assert abs(out[1e-3]["impact_speed_kmh"] - out[1e-4]["impact_speed_kmh"]) < 0.5


def _trace(preset: str, overrides: list[str], controller: str):
    sc = replace(load_scenario(preset, overrides + ["trace_resolution='ego_step'"]), controller=controller)
    return run_scenario(sc).trace.drop(columns=["leader_id", "follower_id"], errors="ignore")


@pytest.mark.parametrize("controller", ["smc", "lqr"])
@pytest.mark.parametrize("step", STEPS)
@pytest.mark.parametrize(
    "preset, overrides",
    [("ccrs", []), ("ccrs", INSTANTANEOUS), ("paper", [])],
    ids=["ccrs-default", "ccrs-instantaneous", "paper"],
)
def test_known_friction_unchanged(preset, overrides, controller, step):
    """Dry road, friction known: the estimate never engages, the traces with it on and off are identical."""
    over = overrides + [f"ego_step_s={step!r}"]
    on = _trace(preset, over, controller)
    off = _trace(preset, over + ["supervisor.emergency_slip_limit=0.0"], controller)
    assert on.equals(off)
    slip = np.maximum(on["slip_front"], on["slip_rear"])
    assert slip.max() < LOCK_SLIP


# full-braking stops from 50 km/h through the hydraulic brake, believed dry, estimate on / off
# (measured at 1 ms: wet SMC 14.56 / 17.29 m, LQR 14.58 / 17.39; snow 35.13 / 38.74, 37.03 / 39.69;
# ice SMC 102.89 / 104.76, LQR 108.61 / 108.96; 0.1 ms within 0.2 % of 1 ms). The LQR's gain on
# ice is small (0.34 m at 1 ms, 0.35 m at 0.1 ms): the bound for ice is 0.25 m.
@pytest.mark.parametrize("controller", ["smc", "lqr"])
@pytest.mark.parametrize("road, gain_m", [("wet", 2.0), ("snow", 2.0), ("ice", 0.25)])
def test_hydraulic_full_stop_believed_dry_shorter_and_physical(road, gain_m, controller):
    """The estimate shortens the stop on every road wetter than believed (by at least ``gain_m``),
    no stop beats v^2 / (2 D g) of the real road, and 1 ms and 0.1 ms agree within 0.5 %. On snow
    and ice the trigger (0.5) lies above the peak slip (0.31, 0.39): no friction is thrown away."""
    from aeb.actuator import HYDRAULIC_BRAKE
    from aeb.params import ActuatorParams, EgoConfig, SupervisorParams
    from tests.support.stops import full_braking_stop

    tyre = friction_preset(road)
    v0 = 50 / 3.6
    bound = v0 * v0 / (2.0 * tyre.D * G)
    dist = {}
    for h in STEPS:
        for lim in (0.5, 0.0):
            cfg = EgoConfig(
                tyre=tyre,
                controller_tyre=friction_preset("dry"),
                controller=controller,
                step_s=h,
                supervisor=SupervisorParams(emergency_slip_limit=lim),
                actuator=ActuatorParams(**HYDRAULIC_BRAKE, feedback_time_s=0.002),
            )
            dist[h, lim] = full_braking_stop(cfg, v0)[0]
    for h in STEPS:
        assert dist[h, 0.5] >= bound, (h, dist[h, 0.5], bound)
        assert dist[h, 0.5] < dist[h, 0.0] - gain_m, (h, dist[h, 0.5], dist[h, 0.0])
    assert dist[1e-4, 0.5] == pytest.approx(dist[1e-3, 0.5], rel=5e-3)


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_no_locked_wheel_in_the_stopping_phase_with_the_default_brake(controller):
    """Wet road believed dry, the presets' hydraulic brake: once the estimate has engaged in
    EMERGENCY the stopping brake asks for 0.95 mu_est g, not 0.95 of the believed friction, so
    no wheel locks below 4 m/s, at both steps with the same answer (the LQR's stopping slip
    used to be 1.00 at 1 ms and 0.44 at 0.1 ms: numerics)."""
    from cosim.run import run_scenario
    from cosim.scenario import load_scenario

    peaks = []
    for step in ("0.001", "0.0001"):
        r = run_scenario(
            load_scenario(
                "ccrs",
                [
                    "ego_speed_kmh=50",
                    "road_friction=wet",
                    "assumed_friction=dry",
                    "duration_s=40",
                    f"ego_step_s={step}",
                ],
            ),
            controller,
        )
        tr = r.trace
        stopping = tr[tr["mode"] == "stopping"]
        assert len(stopping) > 0 and r.outcome["end_reason"] == "contact"  # the phase was played out
        peaks.append(float(stopping[["slip_front", "slip_rear"]].max().max()))
    assert max(peaks) < 0.15  # about the wet tyre's peak slip (0.09), far from locked
    assert abs(peaks[0] - peaks[1]) < 0.01
