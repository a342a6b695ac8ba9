"""Friction applies to the scripted lead too.

A lead on the same road cannot brake harder than the road allows: the runner caps its
commanded deceleration (and acceleration) at D g, D the road's peak friction, and records
what the lead really did (``lead_peak_decel_mps2``, ``lead_decel_capped``). Before, the
paper's lead braked at 8 m/s^2 on snow (limit 2.9) and ice (limit 1.0), and the ego's
"collisions" there were artefacts of that.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.run import LEAD_G_MPS2, friction_tyre, run_scenario
from cosim.scenario import load_scenario


@pytest.mark.parametrize("friction", ["snow", "ice"])
def test_the_papers_lead_brakes_at_most_at_the_roads_limit(friction):
    limit = friction_tyre(friction).D * LEAD_G_MPS2
    assert limit < 8.0  # the preset asks for more than the road gives
    r = run_scenario(load_scenario("paper", [f"road_friction={friction}", "duration_s=60"]))
    o, tr = r.outcome, r.trace
    assert o["lead_decel_capped"] and o["lead_peak_decel_mps2"] == pytest.approx(limit, rel=1e-9)
    # what SUMO did with the lead: never harder than the limit; it stops where v0^2 / (2 D g) says
    sumo_decel = -tr["lead_accel_mps2"].to_numpy()
    # (SUMO reports the acceleration as a difference of two speeds over 10 ms: 1e-6 m/s of rounding
    # in a speed is 1e-4 m/s^2 in it; measured 2.2e-5)
    assert np.nanmax(sumo_decel) <= limit + 1e-4
    v0 = 100 / 3.6
    lead_travel = tr["lead_position_m"].iloc[-1] - tr["lead_position_m"].iloc[0]
    assert lead_travel == pytest.approx(v0**2 / (2 * limit), rel=2e-3)
    # a lead that brakes as the road allows can be followed: the AEB avoids it, as physics says
    assert o["end_reason"] == "at_rest" and not o["collision"] and o["min_gap_m"] > 0.5


def test_a_dry_lead_is_not_capped_and_the_paper_is_unchanged():
    o = run_scenario(load_scenario("paper")).outcome
    assert not o["lead_decel_capped"] and o["lead_peak_decel_mps2"] == pytest.approx(8.0, rel=1e-9)
    assert o["final_gap_m"] == pytest.approx(0.9386, abs=5e-4)


def test_the_cap_does_not_depend_on_the_sumo_step():
    stops = []
    for step in (0.01, 0.005):
        r = run_scenario(load_scenario("paper", ["road_friction=snow", "duration_s=60", f"sumo_step_s={step}"]))
        stops.append(r.trace["lead_position_m"].iloc[-1])
    assert stops[0] == pytest.approx(stops[1], abs=0.02)
