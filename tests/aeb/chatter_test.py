"""Brake chatter after re-engagement: the supervisor's sample time, release
hysteresis, minimum dwell and the no-drive rule during an intervention.

The physical checks run the paper's section 3 manoeuvre on :class:`aeb.ego.Ego` with an
exact kinematic lead (10 m ahead, both at 100 km/h, the lead brakes at 8 m/s^2 to rest),
at ego steps of 1 ms and 0.1 ms, without SUMO. Measures as in :mod:`analysis.chatter`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aeb.ego import Ego
from aeb.params import EgoConfig, SupervisorParams
from aeb.recorder import Recorder
from aeb.slip_lqr import gain_schedule
from aeb.supervisor import supervise_held_one, supervise_one, supervisor_state
from analysis.chatter import chatter_metrics, intervention_window
from cosim.run import ego_config, trace_frame

G = 9.81
MU = 0.9
V0 = 100 / 3.6
OUTER_S = 0.01
REALISTIC = SupervisorParams(sample_time_s=0.01, release_hysteresis_m=0.5, min_dwell_s=0.1, intervention_end_s=1.0)
#: what the non-paper presets get: the realistic timing plus the hydraulic brake's reaction time
PRESET_SUPERVISOR = SupervisorParams(
    sample_time_s=0.01, release_hysteresis_m=0.5, min_dwell_s=0.1, intervention_end_s=1.0, reaction_time_s=0.14
)
PAPER = SupervisorParams()
_SCHEDULES: dict = {}


def held(params: SupervisorParams, dt: float, samples, n_state=None):
    """Run supervise_held_one over (v, gap, detected) samples; returns the list of its outputs."""
    st = supervisor_state(1) if n_state is None else n_state
    steps = params.sample_steps(dt)
    return [
        supervise_held_one(
            0,
            v,
            gap,
            det,
            MU,
            params.margin_m,
            params.min_speed_mps,
            G,
            dt,
            float(steps),
            params.release_hysteresis_m,
            params.min_dwell_s,
            params.intervention_end_s,
            st,
        )
        for v, gap, det in samples
    ]


# -- the rule in isolation ---------------------------------------------------------------------------
def test_paper_timing_is_the_rule_at_every_step() -> None:
    """With all timing fields 0 the held rule returns exactly supervise_one's decision (bit for bit)."""
    rng = np.random.default_rng(3)
    v = rng.uniform(0.0, 40.0, 2000)
    thr_ref = v * v / (2 * MU * G) + 1.0
    gap = thr_ref + rng.normal(0.0, 0.5, v.size)  # around the threshold, both sides
    det = rng.random(v.size) < 0.9
    out = held(PAPER, 1e-3, zip(v, gap, det))
    for (thr, brake, decel, ok, interv), vi, gi, di in zip(out, v, gap, det):
        ref = supervise_one(vi, gi, di, MU, 1.0, 4.0, G)
        assert (thr, brake, decel, ok) == ref
        assert interv == brake  # no intervention beyond the braking decision itself


@pytest.mark.parametrize("dt", [1e-3, 1e-4])
def test_decision_is_held_between_samples(dt: float) -> None:
    """A decision changes only on the sensor cycle: every 10 ms on the ego's own clock."""
    p = SupervisorParams(sample_time_s=0.01)
    k = p.sample_steps(dt)
    assert k == round(0.01 / dt)
    v = 20.0
    thr = v * v / (2 * MU * G) + 1.0
    n = 5 * k
    # the gap crosses the threshold at a step that is not a sample
    cross = 2 * k + k // 3
    gaps = [thr + 1.0 if j < cross else thr - 1.0 for j in range(n)]
    brake = np.array([o[1] for o in held(p, dt, [(v, g, True) for g in gaps])])
    first = int(np.flatnonzero(brake)[0])
    assert first == 3 * k  # the next sample after the crossing
    assert np.all(brake[first:])


def test_release_hysteresis() -> None:
    """Braking starts at the threshold; it is released only beyond threshold + hysteresis."""
    p = SupervisorParams(release_hysteresis_m=0.5)
    v = 20.0
    thr = v * v / (2 * MU * G) + 1.0
    gaps = [thr - 0.1, thr + 0.2, thr + 0.49, thr + 0.51, thr + 0.2, thr]
    brake = [o[1] for o in held(p, 1e-3, [(v, g, True) for g in gaps])]
    assert brake == [True, True, True, False, False, True]


@pytest.mark.parametrize("dt", [1e-3, 1e-4])
def test_min_dwell_holds_braking_but_never_delays_it(dt: float) -> None:
    p = SupervisorParams(min_dwell_s=0.1)
    v = 20.0
    thr = v * v / (2 * MU * G) + 1.0
    n_dwell = round(0.1 / dt)
    # brake for one step, then far beyond the threshold: the brake is held 0.1 s
    gaps = [thr - 1.0] + [thr + 5.0] * (2 * n_dwell)
    brake = np.array([o[1] for o in held(p, dt, [(v, g, True) for g in gaps])])
    assert brake[0]  # not delayed
    assert np.count_nonzero(brake) == n_dwell  # held exactly 0.1 s
    assert not brake[n_dwell:].any()
    # released, then threatened again at once: braking restarts on that very step
    st = supervisor_state(1)
    held(p, dt, [(v, g, True) for g in gaps], st)
    again = held(p, dt, [(v, thr - 1.0, True)], st)[0]
    assert again[1]


def test_intervention_ends_after_release_with_no_target() -> None:
    p = SupervisorParams(intervention_end_s=1.0)
    dt = 1e-3
    v = 20.0
    thr = v * v / (2 * MU * G) + 1.0
    st = supervisor_state(1)
    held(p, dt, [(v, thr - 1.0, True)], st)
    # released for 2 s, the threat still reported (a slower leader far enough away): still in it
    out = held(p, dt, [(v, thr + 5.0, True)] * 2000, st)
    assert not any(o[1] for o in out) and all(o[4] for o in out)
    # the target gone: the intervention ends once 1 s of release has passed, i.e. at once here
    out = held(p, dt, [(v, math.inf, False)] * 3, st)
    assert [o[4] for o in out] == [False, False, False]
    # a fresh run: released with no target, it ends exactly 1 s after the release
    st = supervisor_state(1)
    held(p, dt, [(v, thr - 1.0, True)], st)
    out = held(p, dt, [(v, math.inf, False)] * 1100, st)
    interv = np.array([o[4] for o in out])
    assert interv[:1000].all() and not interv[1000:].any()  # exactly 1 s of release
    assert st[0]["brake"] == 0.0


def test_sample_time_must_be_a_whole_number_of_steps() -> None:
    assert SupervisorParams(sample_time_s=0.0).sample_steps(1e-3) == 1
    assert SupervisorParams(sample_time_s=0.01).sample_steps(1e-4) == 100
    with pytest.raises(ValueError, match="sample_time_s"):
        SupervisorParams(sample_time_s=0.0105).sample_steps(1e-3)
    with pytest.raises(ValueError, match="sample_time_s"):
        SupervisorParams(sample_time_s=-0.01)
    with pytest.raises(ValueError, match="min_dwell_s"):
        SupervisorParams(min_dwell_s=math.nan)


# -- the paper's manoeuvre on the ego ------------------------------------------------------------------
def paper_manoeuvre(controller: str, step_s: float, sup: SupervisorParams, duration_s: float = 6.0):
    """The section 3 manoeuvre with an exact kinematic lead; returns the per-step trace."""
    cfg = EgoConfig(controller=controller, step_s=step_s, supervisor=sup)
    if controller == "lqr" and "lqr" not in _SCHEDULES:
        _SCHEDULES["lqr"] = gain_schedule(cfg.vehicle, cfg.tyre, cfg.lqr)
    ego = Ego(cfg, V0, 0.0, _SCHEDULES.get(controller))
    rec = Recorder()
    a_lead = 8.0
    t_lead_stop = V0 / a_lead
    at_rest = 0
    for j in range(round(duration_s / OUTER_S)):
        t = j * OUTER_S
        tau = min(t, t_lead_stop)
        x_lead = 10.0 + V0 * tau - 0.5 * a_lead * tau * tau
        v_lead = V0 - a_lead * tau
        ego.advance(OUTER_S, x_lead, v_lead, True, rec, lead_accel_mps2=-a_lead if t < t_lead_stop else 0.0)
        if ego.state.speed_mps[0] == 0.0 and t > t_lead_stop:
            at_rest += 1
            if at_rest == 2:  # one outer step at rest in the log
                break
    return trace_frame(rec)


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(controller, step_s, sup):
        key = (controller, step_s, sup)
        if key not in cache:
            cache[key] = paper_manoeuvre(controller, step_s, sup)
        return cache[key]

    return get


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_paper_rule_chatters_and_its_rate_follows_the_step(runs, controller: str) -> None:
    """The measure sees the problem: the paper's rule switches over 100 times a second at 1 ms,
    and several times more at 0.1 ms (a numerical effect, not a physical one)."""
    m1 = chatter_metrics(runs(controller, 1e-3, PAPER))
    m01 = chatter_metrics(runs(controller, 1e-4, PAPER))
    assert m1["switches_per_s"] > 100.0 and m1["max_switches_1s"] > 100
    assert m01["switches_per_s"] > 3.0 * m1["switches_per_s"]


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_realistic_timing_switch_rate_is_bounded_and_step_independent(runs, controller: str) -> None:
    """At most 20 switches in any second, and the count the same within 10 % at 1 ms and 0.1 ms."""
    m1 = chatter_metrics(runs(controller, 1e-3, REALISTIC))
    m01 = chatter_metrics(runs(controller, 1e-4, REALISTIC))
    for m in (m1, m01):
        assert 0.0 < m["switches_per_s"] <= 20.0
        assert 0 < m["max_switches_1s"] <= 20
    assert abs(m01["switches"] - m1["switches"]) <= 0.10 * m1["switches"]
    assert abs(m01["switches_per_s"] - m1["switches_per_s"]) <= 0.10 * m1["switches_per_s"]


@pytest.mark.parametrize("step_s", [1e-3, 1e-4])
@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_no_drive_torque_during_an_intervention(runs, controller: str, step_s: float) -> None:
    """With the paper's rule the LQR run drives between pulses; with the realistic timing no
    drive torque is ever applied from the first braking decision to the end (the lead stays a
    target, so the intervention lasts to rest)."""
    tr = runs(controller, step_s, REALISTIC)
    start, stop = intervention_window(tr)
    assert stop - start > 1000
    drive = tr[["drive_torque_front_Nm", "drive_torque_rear_Nm"]].to_numpy()[start:]
    assert np.all(drive == 0.0)
    if controller == "lqr":  # the check can fail: the paper's rule does drive here
        paper = runs(controller, step_s, PAPER)
        s0, _ = intervention_window(paper)
        assert paper[["drive_torque_front_Nm", "drive_torque_rear_Nm"]].to_numpy()[s0:].max() > 100.0


@pytest.mark.parametrize("step_s", [1e-3, 1e-4])
@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_brake_never_releases_and_returns_within_a_sensor_cycle(runs, controller: str, step_s: float) -> None:
    m = chatter_metrics(runs(controller, step_s, REALISTIC))
    assert m["min_release_s"] > REALISTIC.sample_time_s
    # the ego still stops behind the lead at about the margin, no contact (physics, not a figure)
    tr = runs(controller, step_s, REALISTIC)
    assert tr["gap_m"].min() > 0.5
    assert (tr["ego_speed_mps"] == 0.0).any()  # at rest within the run


def test_ego_config_passes_the_supervisor_section_on() -> None:
    from cosim.scenario import load_scenario

    sup = ego_config(load_scenario("ccrm", ["supervisor.sample_time_s=0.02", "supervisor.min_dwell_s=0.3"])).supervisor
    assert (sup.sample_time_s, sup.release_hysteresis_m, sup.min_dwell_s, sup.intervention_end_s) == (
        0.02,
        0.5,
        0.3,
        1.0,
    )
    paper = ego_config(load_scenario("paper")).supervisor
    assert paper == SupervisorParams()


@pytest.mark.parametrize("name", ["ccrs", "ccrm", "ccrb", "traffic"])
def test_presets_but_paper_take_the_realistic_timing(name: str) -> None:
    from cosim.scenario import SupervisorSpec, load_scenario

    assert load_scenario(name).supervisor == SupervisorSpec()
    assert ego_config(load_scenario(name)).supervisor == PRESET_SUPERVISOR


def test_paper_scenario_keeps_the_paper_rule() -> None:
    from cosim.paper import PaperScenario
    from cosim.scenario import SupervisorSpec, load_scenario

    assert PaperScenario().scenario().supervisor == SupervisorSpec(**SupervisorSpec.PAPER)
    assert load_scenario("paper").supervisor == PaperScenario().scenario().supervisor


def test_scenario_rejects_a_sample_time_off_the_ego_clock() -> None:
    from cosim.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match="supervisor.sample_time_s"):
        load_scenario("ccrs", ["ego_step_s=0.002", "supervisor.sample_time_s=0.011"])
    with pytest.raises(ScenarioError, match="supervisor.min_dwell_s"):
        load_scenario("ccrs", ["supervisor.min_dwell_s=-1"])
    with pytest.raises(ScenarioError, match="unknown key"):
        load_scenario("ccrs", ["supervisor.hysteresis=1"])


# -- Euro NCAP CCRm at 70 km/h through SUMO (the NCAP presets take the realistic timing) ----------------
@pytest.fixture(scope="module")
def ccrm_runs():
    from cosim.run import run_scenario
    from cosim.scenario import ActuatorSpec, SupervisorSpec, load_scenario

    cache = {}

    def get(controller, step_s, paper=False):
        key = (controller, step_s, paper)
        if key not in cache:
            sets = ["ego_speed_kmh=70", f"controller={controller}", f"ego_step_s={step_s!r}"]
            if paper:
                sets += [f"supervisor.{k}={v!r}" for k, v in SupervisorSpec.PAPER.items()]
                # and the paper's instantaneous brake: the chatter is the paper rule's on the paper's brake
                sets += [f"actuator.{k}={v!r}" for k, v in ActuatorSpec.PAPER.items()]
            cache[key] = run_scenario(load_scenario("ccrm", sets)).trace
        return cache[key]

    return get


@pytest.mark.parametrize("controller", ["smc", "lqr"])
def test_ccrm70_switches_bounded_step_independent_and_never_drives(ccrm_runs, controller: str) -> None:
    m = {h: chatter_metrics(ccrm_runs(controller, h)) for h in (1e-3, 1e-4)}
    for h, mh in m.items():
        assert 0 < mh["max_switches_1s"] <= 20
        tr = ccrm_runs(controller, h)
        start, _ = intervention_window(tr)
        assert tr[["drive_torque_front_Nm", "drive_torque_rear_Nm"]].to_numpy()[start:].max() == 0.0
        assert mh["min_release_s"] > 0.01
        assert tr["gap_m"].min() > 0.0
    assert abs(m[1e-4]["switches"] - m[1e-3]["switches"]) <= 0.10 * m[1e-3]["switches"]
    # the same test with the paper's rule chatters several hundred times a second
    assert chatter_metrics(ccrm_runs(controller, 1e-3, paper=True))["switches_per_s"] > 200.0


@pytest.mark.parametrize("step_s", [1e-3, 1e-4])
def test_drive_returns_only_when_the_intervention_is_over(step_s: float) -> None:
    """Brake for a close leader for 0.5 s, then the leader is gone and a driver asks for 25 m/s:
    no drive torque until the supervisor has let go for intervention_end_s = 1 s, drive after."""
    cfg = EgoConfig(step_s=step_s, supervisor=REALISTIC)
    ego = Ego(cfg, 20.0, 0.0)
    rec = Recorder()
    for j in range(300):
        t = j * OUTER_S
        present = t < 0.5
        ego.advance(OUTER_S, 15.0 if present else math.nan, 0.0, present, rec, driver_speed_mps=25.0)
    tr = trace_frame(rec)
    t = tr["time_s"].to_numpy()
    braking = tr["mode"].astype(str).isin(["emergency", "stopping"]).to_numpy()
    assert braking[0]
    released = t[np.flatnonzero(braking)[-1] + 1]
    assert 0.5 <= released <= 0.5 + REALISTIC.sample_time_s + 1e-9  # let go at the first sample without the leader
    drive = tr[["drive_torque_front_Nm", "drive_torque_rear_Nm"]].to_numpy().sum(axis=1)
    end = released + REALISTIC.intervention_end_s
    assert np.all(drive[t < end - 0.5 * step_s] == 0.0)
    assert drive[(t > end) & (t < end + 0.1)].min() > 0.0  # the driver's command is served again at once
    assert tr["ego_speed_mps"].iloc[-1] > tr["ego_speed_mps"].to_numpy()[t < end].min()
