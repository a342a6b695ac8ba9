"""run_scenario's per-step path through EgoBridge.advance (a tuple, libsumo's C functions) against
the same run through EgoBridge.step (a Surroundings per step, what a bridge with a step of its own
gets): the same outcome, every key, bit for bit, with and without a trace."""

from __future__ import annotations

import math

import pytest

import cosim.run as run
from cosim.bridge import EgoBridge
from cosim.scenario import load_scenario

WALL = {"wall_time_s", "warmup_wall_s"}


def _same(a: dict, b: dict) -> list[str]:
    assert set(a) == set(b)
    return [
        k
        for k in a
        if k not in WALL
        and not (
            a[k] == b[k]
            or (isinstance(a[k], float) and math.isnan(a[k]) and isinstance(b[k], float) and math.isnan(b[k]))
        )
    ]


@pytest.mark.parametrize(
    "preset, overrides",
    [
        ("ccrs", ["controller=smc"]),
        (
            "traffic",
            [
                "duration_s=4.0",
                "traffic.warmup_s=40.0",
                "traffic.hard_braking.rate_per_veh_h=3000.0",
                "traffic.flow_veh_per_h_per_lane=2400.0",
                "controller=lqr",
            ],
        ),
    ],
)
@pytest.mark.parametrize("trace", [False, True])
def test_advance_path_equals_step_path(monkeypatch, preset: str, overrides: list[str], trace: bool) -> None:
    sc = load_scenario(preset, overrides)
    lean = run.run_scenario(sc, trace=trace).outcome
    steps = []

    class ThroughStep(EgoBridge):
        def step(self, *a, **kw):
            steps.append(1)
            return super().step(*a, **kw)

    monkeypatch.setattr(run, "EgoBridge", ThroughStep)
    stepped = run.run_scenario(sc, trace=trace).outcome
    # every step went through step() (a contact ends the run before that step's bridge step)
    assert len(steps) == round(stepped["sim_time_s"] / sc.sumo_step_s) - int(stepped["end_reason"] == "contact")
    assert _same(lean, stepped) == []
    if preset == "traffic":
        assert lean["hard_braking_events"] > 0 and math.isfinite(lean["min_follower_gap_m"])
    else:
        assert lean["end_reason"] == "at_rest" and not lean["collision"]
