"""The distracted driver of controller "none" (``[driver] distraction_*``, :mod:`aeb.driver`).

Checked: while the driver looks away no threat is noticed, so the brake comes one reaction time
after the episode ends (hand-worked, at two ego steps); episodes are a Poisson process of the asked
rate; the AEB controllers do not care (bit-identical outcomes with and without episodes); bad
values are named.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aeb.driver import BRAKING, attentive_at, distraction_episodes
from aeb.ego import Ego
from aeb.params import DriverParams, EgoConfig
from aeb.recorder import Recorder
from analysis.exposure import garwood_interval
from cosim.run import distraction_schedule, run_scenario
from cosim.scenario import ScenarioError, load_scenario


@pytest.mark.parametrize("step_s", [1e-3, 5e-4])
def test_a_distracted_driver_brakes_a_reaction_time_after_looking_back(step_s):
    """A stopped car 59 m ahead of an ego at 20 m/s (TTC 2.95 s, below the 3 s the driver notices
    at): the attentive driver notices at once and brakes 1.25 s later; looking away for the first
    1.0 s, the notice comes at 1.0 s and the brake at 2.25 s."""
    got = {}
    for away_s in (0.0, 1.0):
        ego = Ego(EgoConfig(controller="none", step_s=step_s), 20.0, 0.0)
        rec = Recorder()
        dt = 0.01
        for k in range(300):
            ego.advance(dt, 59.0, 0.0, True, rec, attentive=k * dt >= away_s - 1e-9)
        cols = rec.columns()
        stage = cols["decision_stage"][:, 0]
        t = cols["time_s"][:, 0]
        got[away_s] = t[np.argmax(stage == BRAKING)]
    react = DriverParams().reaction_time_s
    assert got[0.0] == pytest.approx(react, abs=2 * 0.01)
    assert got[1.0] == pytest.approx(1.0 + react, abs=2 * 0.01)
    assert got[1.0] - got[0.0] == pytest.approx(1.0, abs=0.011)


def test_episodes_are_a_poisson_process_of_the_rate():
    rng = np.random.default_rng(3)
    assert distraction_episodes(0.0, 1.0, 3.0, 1000.0, rng).shape == (0, 2)
    assert rng.bit_generator.state == np.random.default_rng(3).bit_generator.state  # no draw at rate 0
    ep = distraction_episodes(360.0, 1.0, 3.0, 10_000.0, rng)  # 1,000 expected
    lo, hi = garwood_interval(len(ep), 0.99)
    assert lo <= 1000.0 <= hi
    d = ep[:, 1] - ep[:, 0]
    assert d.min() >= 1.0 and d.max() <= 3.0
    assert not attentive_at(ep, float(ep[0, 0])) and attentive_at(ep, float(ep[0, 1]))


def test_the_aeb_does_not_care_and_the_driver_does():
    """The paper scenario with the lead's braking 7 s late, a driver away for 3 s at 1,000 episodes per
    hour: the AEB's outcomes are those without episodes, bit for bit; the driver's first brake comes
    one reaction time after it looks back, unless the ego strikes the lead before."""
    base = ["seed=2", "lead.start_delay_s=7", "lead.gap_m=80"]  # seed 2 draws an episode over [6.23, 9.23] s
    away = ["driver.distraction_rate_per_h=1000", "driver.distraction_min_s=3", "driver.distraction_max_s=3"]
    plain, distracted = load_scenario("paper", base), load_scenario("paper", base + away)
    for controller in ("smc", "ttc"):
        a, b = run_scenario(plain, controller).outcome, run_scenario(distracted, controller).outcome
        keys = [k for k in a if "wall" not in k]
        assert all((a[k] == b[k]) or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])) for k in keys)
    a, b = run_scenario(plain, "none").outcome, run_scenario(distracted, "none").outcome
    # the run's episodes, as cosim.run draws them (a stream of the seed's own)
    episodes = distraction_schedule(distracted)
    react = DriverParams().reaction_time_s
    notice = a["t_first_activation_s"] - react  # when the attentive driver noticed
    assert not attentive_at(episodes, notice)  # this seed's schedule: the driver looked away then
    back = notice  # when the driver looks back: the end of the (overlapping) episodes around the notice
    while not attentive_at(episodes, back):
        back = max(end for start, end in episodes if start <= back < end)
    assert a["end_reason"] == "at_rest" and not a["collision"]  # the attentive driver stops in time
    if b["end_reason"] == "contact" and b["sim_time_s"] < back + react:  # struck before the brake could come
        assert math.isnan(b["t_first_activation_s"])
    else:
        assert b["t_first_activation_s"] == pytest.approx(back + react, abs=0.011)
    assert b["collision"]  # this seed: away from 6.23 s to 12.04 s (three episodes), so the ego strikes the lead


@pytest.mark.parametrize(
    "override, words",
    [
        ("driver.distraction_rate_per_h=-1", "driver.distraction_rate_per_h"),
        ("driver.distraction_min_s=5", "distraction_max_s must be >= distraction_min_s"),
    ],
)
def test_bad_distraction_values_are_named(override, words):
    with pytest.raises(ScenarioError, match=words):
        load_scenario("paper", [override])
