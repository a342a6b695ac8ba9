"""Followers that strike the ego: the traffic's reaction time, headway and hardest braking
(``traffic.reaction_time_s``, ``tau_s``, ``emergency_decel_mps2``: SUMO's ``actionStepLength``,
``tau``, ``emergencyDecel``).

SUMO's car-following models are collision free by construction while a driver reacts every step
and may brake harder than the car ahead; with a reaction time above the time headway and a
hardest braking below the AEB's, the vehicle behind can strike an ego that brakes hard. Checked on
the same seeds: no follower strikes the ego with SUMO's defaults, and some do with those drivers,
at two SUMO steps; the collision is contact (SUMO's ``--collision.mingap-factor 0``), counted in
``follower_collision``. A reaction time that is not whole SUMO steps is refused.
"""

from __future__ import annotations

import pytest

from cosim.run import run_scenario
from cosim.scenario import ScenarioError, load_scenario

BASE = [
    "duration_s=30",
    "traffic.car_following=Krauss",
    "traffic.flow_veh_per_h_per_lane=2100",
    "traffic.hard_braking.rate_per_veh_h=600",
]
SLOW = ["traffic.reaction_time_s=1.0", "traffic.tau_s=0.6", "traffic.emergency_decel_mps2=5"]
SEEDS = range(12)


def _struck(extra: list[str]) -> tuple[int, float]:
    hits, closest = 0, float("inf")
    for seed in SEEDS:
        o = run_scenario(load_scenario("traffic", BASE + extra + [f"seed={seed}"]), "smc").outcome
        assert o["end_reason"] in ("duration", "contact"), o["end_reason"]
        hits += bool(o["follower_collision"])
        closest = min(closest, o["min_follower_gap_m"])
    return hits, closest


@pytest.mark.parametrize("sumo_step_s", [0.01, 0.02])
def test_slow_drivers_behind_strike_a_hard_braking_ego(sumo_step_s):
    step = [f"sumo_step_s={sumo_step_s}"]
    hits, closest = _struck(step)
    assert hits == 0 and closest > 0.0  # SUMO's defaults: never
    hits, closest = _struck(step + SLOW)
    assert hits >= 1 and closest < 0.0  # a follower's front past the ego's rear: contact


def test_a_reaction_time_must_be_whole_steps():
    with pytest.raises(ScenarioError, match="traffic.reaction_time_s = 0.015 must be a whole multiple"):
        load_scenario("traffic", ["traffic.reaction_time_s=0.015"])
    with pytest.raises(ScenarioError, match="traffic.emergency_decel_mps2"):
        load_scenario("traffic", ["traffic.emergency_decel_mps2=0.5"])
