"""A leader at the ego's own speed is no threat, and an NCAP test passes only once it played out.

The bug: with ego and CCRb target both at 70 km/h and 15 m headway,
SUMO reported the target at 19.444444 m/s against the ego's 19.4444444444 m/s, the rule
"slower than the ego" fired on the rounding difference, the ego braked at t = 0, and the
test ended after 10 ms as "slower_than_target" with a perfect score. Here the threshold
(v^2 / (2 mu g) + 1 m, 22.4 m at 70 km/h) is above the headway in every case, so the
"any leader" rule would brake at once: only the threat rule's judgement keeps it calm.
"""

from __future__ import annotations

import pytest

from cosim.ncap import CCRB_BRAKE_DELAY_S, NcapTest
from cosim.run import CLOSING_TOLERANCE_MPS, is_threat, run_ncap_test, run_scenario
from cosim.scenario import load_scenario


def test_is_threat_has_a_closing_tolerance():
    v = 70 / 3.6
    assert not is_threat("t", 19.444444, 0.0, v)  # SUMO's rounding of the same speed
    assert not is_threat("t", v - 0.9 * CLOSING_TOLERANCE_MPS, 0.0, v)
    assert is_threat("t", v - 1.1 * CLOSING_TOLERANCE_MPS, 0.0, v)
    assert is_threat("t", v, -2.5, v) and not is_threat("", 0.0, -9.0, v)
    # a standing leader is a target to a moving ego, however slow (no release just before rest)
    assert is_threat("t", 0.0, 0.0, 0.5 * CLOSING_TOLERANCE_MPS) and not is_threat("t", 0.0, 0.0, 0.0)


@pytest.mark.parametrize("speed_kmh, headway_m", [(50.0, 10.0), (70.0, 15.0), (90.0, 20.0)])
def test_a_target_at_the_egos_speed_is_braked_for_only_when_it_brakes(speed_kmh, headway_m):
    v = speed_kmh / 3.6
    assert v**2 / (2 * 0.9 * 9.81) + 1.0 > headway_m  # the threshold is above the headway
    sc = load_scenario(
        "ccrb", [f"ego_speed_kmh={speed_kmh}", f"ncap.target_speed_kmh={speed_kmh}", f"ncap.headway_m={headway_m}"]
    )
    o = run_scenario(sc).outcome
    # no AEB braking before the target starts braking (at 1 s), and more than 1 s of run
    assert o["t_first_activation_s"] >= CCRB_BRAKE_DELAY_S
    assert o["end_reason"] in ("at_rest", "contact") and o["end_reason"] != "slower_than_target"
    assert o["manoeuvre_complete"] and o["sim_time_s"] > CCRB_BRAKE_DELAY_S + 1.0
    test = sc.ncap_test()
    t_target_stops = test.target_profile().t_end_s  # the target at rest
    assert o["end_reason"] == "contact" or o["sim_time_s"] >= t_target_stops


def test_an_ncap_test_cut_short_is_a_failed_row_not_a_pass(monkeypatch):
    """A run that ends before the target's manoeuvre is over (here: a duration too short for
    CCRb's target to stop) is an error row with no score."""
    import cosim.scenario as scenario_module

    real = scenario_module.load_scenario
    monkeypatch.setattr(scenario_module, "load_scenario", lambda name, ov=(): real(name, list(ov) + ["duration_s=2.0"]))
    row = run_ncap_test(NcapTest.ccrb(6.0, 40.0), "smc")
    assert row["error"].startswith("IncompleteTest") and row["end_reason"] == "duration"
    assert row["score"] != row["score"]  # NaN
