"""The paper's scenario (section 3), co-simulated with SUMO playing the lead vehicle.

Both vehicles at 100 km/h, the lead 10 m ahead bumper to bumper, the lead brakes at
8 m/s^2 to standstill at t = 0; road friction mu = 0.9, safety margin 1 m. SUMO moves
the lead (exact manoeuvre, ballistic update); the ego is :class:`aeb.ego.Ego`, which
every SUMO step receives the lead's rear-bumper position and speed and advances its
own substeps. A collision is a bumper gap <= 0 in our trace.

It is the preset ``cosim/scenarios/paper.toml`` as a dataclass with the command's step
options, run by the generic runner :func:`cosim.run.run_scenario` (two-way bridge; the
lead is an AEB target from t = 0, as the paper tracks it). The run ends when both
vehicles have been at rest for 0.5 s (the paper's "threat repelled and both speeds
about 0"), at contact, or at ``max_duration_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from aeb.params import EGO_STEP_MAX_S, EGO_STEP_MIN_S, check_range
from aeb.slip_lqr import GainSchedule
from analysis.paper_metrics import paper_summary
from cosim.run import run_scenario
from cosim.scenario import ActuatorSpec, LeadSegment, LeadSpec, Scenario, SensorSpec, SupervisorSpec

#: What the paper reports (section 3, Figures 3-12), printed beside our results as it states them:
#: the final gap is "the desired relative distance of 1 meter", the SMC's slip error "near 0%",
#: the LQR's "approximately 4.4%"; the release and re-engagement times are read off Figures 4 and 9.
PAPER_REPORTS = {
    "smc": {
        "collision": "no",
        "final_gap_m": "1 (the margin)",
        "t_release_s": 1.676,
        "t_reengage_s": 2.157,
        "slip_error_pct_front": "near 0",
        "slip_error_pct_rear": "near 0",
    },
    "lqr": {
        "collision": "no",
        "final_gap_m": "1 (the margin)",
        "t_release_s": 1.780,
        "t_reengage_s": 2.524,
        "slip_error_pct_front": "about 4.4",
        "slip_error_pct_rear": "about 4.4",
    },
}


@dataclass(frozen=True)
class PaperScenario:
    """Section 3 of the paper, with the step sizes of our co-simulation.

    Attributes
    ----------
    speed_kmh : initial speed of both vehicles [km/h]
    gap_m : initial bumper-to-bumper gap [m]
    lead_decel_mps2 : the lead's deceleration to standstill [m/s^2]
    mu : road peak friction (Pacejka D), also the controller's estimate [-]
    margin_m : safety margin of eq. (2.2.1.1.2) [m]
    ego_step_s : ego control and integration step [s]
    sumo_step_s : SUMO step; a whole multiple of ``ego_step_s`` and of 1 ms [s]
    ego_start_m : lane position of the ego's front bumper at t = 0 [m]
    max_duration_s : hard end of the run [s]
    """

    speed_kmh: float = 100.0
    gap_m: float = 10.0
    lead_decel_mps2: float = 8.0
    mu: float = 0.9
    margin_m: float = 1.0
    ego_step_s: float = 1e-3
    sumo_step_s: float = 0.01
    ego_start_m: float = 100.0
    max_duration_s: float = 15.0

    def __post_init__(self) -> None:
        check_range("speed_kmh", self.speed_kmh, lo=0.0, hi=250.0, lo_open=True)
        check_range("gap_m", self.gap_m, lo=0.0, hi=500.0, lo_open=True)
        check_range("lead_decel_mps2", self.lead_decel_mps2, lo=0.0, hi=15.0, lo_open=True)
        check_range("mu", self.mu, lo=0.0, hi=1.5, lo_open=True)
        check_range("margin_m", self.margin_m, lo=0.0, hi=50.0)
        check_range("ego_step_s", self.ego_step_s, lo=EGO_STEP_MIN_S, hi=EGO_STEP_MAX_S)
        check_range("sumo_step_s", self.sumo_step_s, lo=0.0, hi=1.0, lo_open=True)
        check_range("max_duration_s", self.max_duration_s, lo=0.0, hi=600.0, lo_open=True)
        ratio = self.sumo_step_s / self.ego_step_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"sumo_step_s = {self.sumo_step_s} must be a whole multiple of ego_step_s = {self.ego_step_s}"
            )
        self.scenario()  # the scenario's own checks (SUMO's whole milliseconds, speed limits): fail here, not mid-run

    def scenario(self, controller: str = "smc") -> Scenario:
        """The same scenario as a :class:`cosim.scenario.Scenario` (what ``cosim/scenarios/paper.toml`` holds)."""
        return Scenario(
            name="paper",
            road="straight",
            duration_s=self.max_duration_s,
            controller=controller,
            ego_speed_kmh=self.speed_kmh,
            ego_start_m=self.ego_start_m,
            road_friction=self.mu,
            margin_m=self.margin_m,
            ego_step_s=self.ego_step_s,
            sumo_step_s=self.sumo_step_s,
            lead=LeadSpec(
                gap_m=self.gap_m,
                speed_kmh=self.speed_kmh,
                segments=(LeadSegment(change_to_kmh=0.0, accel_mps2=self.lead_decel_mps2),),
            ),
            sensor=SensorSpec(target_rule="any"),
            supervisor=SupervisorSpec(**SupervisorSpec.PAPER),  # the rule at every ego step
            actuator=ActuatorSpec(**ActuatorSpec.PAPER),
        )  # an instantaneous brake


@dataclass
class PaperRun:
    """Result of one controller on the paper scenario."""

    controller: str
    trace: pd.DataFrame
    summary: dict


def run_paper(
    controller: str = "smc", scenario: PaperScenario | None = None, lqr_schedule: GainSchedule | None = None
) -> PaperRun:
    """Run the paper scenario with one low-level controller ("smc" or "lqr") through SUMO."""
    sc = (scenario or PaperScenario()).scenario(controller)
    result = run_scenario(sc, lqr_schedule=lqr_schedule)
    summary = {"controller": controller, **paper_summary(result.trace), "wall_time_s": result.outcome["wall_time_s"]}
    return PaperRun(controller, result.trace, summary)
