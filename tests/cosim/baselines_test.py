"""The baseline controllers "ttc" (the common TTC-staged AEB) and "none" (a driver, no AEB).

Each against a hand-worked case: the stage times and gaps of the TTC AEB and the stopping
distance of the driver from kinematics, the scalar rules directly, and that both are
selectable wherever a controller is (scenario, ``--set``, the CLI, a batch, the multi-road path).

Ego 50 km/h (V = 13.889 m/s) towards a stationary lead 100 m ahead on a dry road (mu = 0.9),
the paper's instantaneous brake (the ``paper`` preset's [actuator]): the kinematics below leave
out only the slip controller's build-up (bounded in :data:`BUILD_UP_S`).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from aeb.driver import BRAKING, REACTING, UNAWARE, driver_stage_of
from aeb.params import DriverParams, EgoConfig, TTCAEBParams
from aeb.ttc_aeb import FB, FCW, NONE, PB1, PB2, stopping_times_of, ttc_stage_of
from cosim.run import ego_config, run_scenario
from cosim.scenario import ScenarioError, load_scenario

V = 50.0 / 3.6  # ego speed [m/s]
GAP0 = 100.0  # initial gap to the stationary lead [m]
SLIP_OFF = 4.0  # the slip controllers stand down below this speed; the stopping brake then asks 0.95 x [m/s]
STOP_FRACTION = 0.95
#: The slip controller's build-up: the deceleration reaches the demand a few time constants of
#: the SMC's slip loop (eta a = 200 1/s, 5 ms) after the demand steps, and the ego covers about
#: V x tau_eff more than with an instantaneous deceleration. Measured tau_eff 10-16 ms at 1 ms and
#: 7-11 ms at 0.5 ms (a 3.8 m/s^2 demand builds up slower than 8): bound 20 ms, 0.28 m at 50 km/h.
BUILD_UP_S = 0.020
#: Below the TTC AEB's reset speed (1 km/h) the speed regulator stops the car (desired speed 0):
#: measured 0.035 m from 0.278 m/s (about 1.1 m/s^2); bound 0.05 m.
TAIL_M = 0.05


def stationary(h: float, *extra: str):
    """The paper preset turned into: ego 50 km/h, a lead standing 100 m ahead, ego step ``h``."""
    return load_scenario(
        "paper",
        [
            "ego_speed_kmh=50",
            "lead.speed_kmh=0",
            f"lead.gap_m={GAP0}",
            "lead.segments=[]",
            f"ego_step_s={h}",
            "duration_s=12",
            *extra,
        ],
    )


def stop_distance(v: float, a: float, v_end: float = 0.0) -> float:
    """From v to v_end [m/s] at a [m/s^2], the last 4 m/s at the stopping brake's 0.95 a."""
    return (v * v - SLIP_OFF**2) / (2 * a) + (SLIP_OFF**2 - v_end**2) / (2 * STOP_FRACTION * a)


def first(mask) -> int:
    mask = np.asarray(mask)
    assert mask.any()
    return int(np.argmax(mask))


# -- the scalar rules ----------------------------------------------------------------------------
def test_ttc_stage_rule_directly():
    """Stopping times and stage entries at 50 km/h, closing 13.889 m/s, by hand."""
    t_fcw, t_pb1, t_pb2, t_fb = stopping_times_of(V, 1.2, 4.0, 3.8, 5.3, 9.8, 0.08)
    assert t_fcw == pytest.approx(1.2 + V / 4.0, rel=1e-15) == pytest.approx(4.6722, abs=1e-4)
    assert (t_pb1, t_pb2, t_fb) == pytest.approx((V / 3.8 + 0.08, V / 5.3 + 0.08, V / 9.8 + 0.08), rel=1e-15)
    args = (3.7, 1.2, 4.0, 3.8, 5.3, 9.8, 0.08, 1 / 3.6)

    def stage(before, gap, lead=0.0, v=V, det=True):
        return ttc_stage_of(before, v, gap, lead, det, *args)

    # the gap at which each stage begins: 3.7 + V t_stage
    for s, t in ((FCW, t_fcw), (PB1, t_pb1), (PB2, t_pb2), (FB, t_fb)):
        g = 3.7 + V * t
        assert stage(NONE, g + 1e-9) == s - 1 if s > FCW else stage(NONE, g + 1e-9) == NONE
        assert stage(NONE, g - 1e-9) == s
    assert stage(NONE, 3.7 + V * t_pb1 - 1e-9, lead=V) == NONE  # not closing: nothing
    assert stage(PB2, 500.0) == PB2  # latched: never down ...
    assert stage(PB2, 500.0, v=1 / 3.6) == NONE  # ... until the ego is at 1 km/h
    assert stage(FCW, 10.0, det=False) == FCW  # no target: kept
    assert stage(NONE, 2.0) == FB  # headway < 0: straight to FB
    with pytest.raises(ValueError, match="TTCAEBParams.pb1_decel_mps2"):
        TTCAEBParams(pb1_decel_mps2=0.0)
    with pytest.raises(ValueError, match="must not weaken"):
        TTCAEBParams(pb2_decel_mps2=3.0)


def test_driver_rule_directly():
    """Notice by TTC (gap < 3 s x closing) or by brake lights (lead decel > 1), then the reaction time."""
    h = 1e-3
    args = (True, 1.0, 3.0, 1.25)
    assert driver_stage_of(UNAWARE, 0.0, V, 3 * V + 1e-6, True, 0.0, 0.0, h, *args) == (UNAWARE, 0.0)
    assert driver_stage_of(UNAWARE, 0.0, V, 3 * V - 1e-6, True, 0.0, 0.0, h, *args) == (REACTING, 0.0)
    assert driver_stage_of(UNAWARE, 0.0, V, 500.0, True, V, -1.01, h, *args) == (REACTING, 0.0)  # brake lights
    assert driver_stage_of(UNAWARE, 0.0, V, 500.0, True, V, -0.99, h, *args)[0] == UNAWARE
    assert driver_stage_of(UNAWARE, 0.0, V, 1.0, False, 0.0, -5.0, h, *args)[0] == UNAWARE  # nothing reported
    stage, timer, k = REACTING, 0.0, 0
    while stage == REACTING:
        stage, timer = driver_stage_of(stage, timer, V, 500.0, True, V, 0.0, h, *args)
        k += 1
    assert stage == BRAKING and k == 1250  # 1.25 s of 1 ms steps
    assert driver_stage_of(BRAKING, 1.3, 0.1, 500.0, True, 0.0, 0.0, h, *args)[0] == BRAKING  # held while closing ...
    assert driver_stage_of(BRAKING, 1.3, 0.0, 500.0, True, 0.0, 0.0, h, *args)[0] == UNAWARE  # ... to rest,
    assert driver_stage_of(BRAKING, 1.3, V, 50.0, True, V + 0.1, 0.0, h, *args)[0] == UNAWARE  # or not closing
    assert (
        driver_stage_of(BRAKING, 1.3, V, 50.0, True, V + 0.1, -1.01, h, *args)[0] == BRAKING
    )  # (brake lights on: held)
    assert driver_stage_of(BRAKING, 1.3, V, 50.0, False, 0.0, 0.0, h, *args)[0] == UNAWARE  # or no leader reported
    never = (False, 1.0, 3.0, 1.25)
    s = driver_stage_of(REACTING, 100.0, V, 1.0, True, 0.0, 0.0, h, *never)
    assert s[0] == REACTING
    with pytest.raises(ValueError, match="DriverParams.reaction_time_s"):
        DriverParams(reaction_time_s=-0.1)
    with pytest.raises(ValueError, match="EgoConfig.controller"):
        EgoConfig(controller="aeb")


# -- the TTC AEB in the co-simulation --------------------------------------------------------------
@pytest.mark.parametrize("h", [1e-3, 5e-4])
def test_ttc_stationary_target_by_hand(h):
    """FCW at gap 3.7 + V (1.2 + V/4) = 68.59 m (t = 2.262 s), PB1 at 3.7 + V (V/3.8 + 0.08) = 55.57 m
    (t = 3.199 s), each within one ego step's motion V h; then PB2 never: braking at 3.8 m/s^2 from
    TTC = V/3.8 + 0.08, dTTC/dt = -1 + 3.8 H / v^2 = 3.8 x 0.08 / v > 0 (the TTC grows). The ego stops
    3.8 m/s^2 (0.95 of it below 4 m/s) later: final gap = gap_PB1 - stop_distance, less the build-up."""
    res = run_scenario(stationary(h), controller="ttc")
    tr, o = res.trace, res.outcome
    st, gap, t = tr["decision_stage"].to_numpy(), tr["gap_m"].to_numpy(), tr["time_s"].to_numpy()
    gap_fcw = 3.7 + V * (1.2 + V / 4.0)
    gap_pb1 = 3.7 + V * (V / 3.8 + 0.08)
    k_fcw, k_pb1 = first(st >= FCW), first(st >= PB1)
    assert st[k_fcw] == FCW and gap_fcw - V * h <= gap[k_fcw] < gap_fcw
    assert t[k_fcw] == pytest.approx((GAP0 - gap_fcw) / V, abs=h)
    assert gap_pb1 - V * h <= gap[k_pb1] < gap_pb1
    assert t[k_pb1] == pytest.approx((GAP0 - gap_pb1) / V, abs=h)
    assert first(tr["mode"].astype(str).to_numpy() != "cruise") == k_pb1  # braking = PB1, not FCW
    assert o["t_first_activation_s"] == pytest.approx(t[k_pb1], abs=1e-12)
    assert st.max() == PB1  # PB2 never (docstring)
    braking = st == PB1
    assert np.all(tr["desired_accel_mps2"].to_numpy()[braking] == -3.8)
    assert o["peak_decel_mps2"] == pytest.approx(3.8, abs=1e-6)  # below the friction: not capped
    # stops: the stages reset at 1 km/h and the speed regulator holds the car at rest
    expected = gap[k_pb1] - stop_distance(V, 3.8, 1 / 3.6)
    assert not o["collision"] and o["end_reason"] == "at_rest" and tr["ego_speed_mps"].iloc[-1] == 0.0
    assert st[-1] == NONE
    assert expected - V * BUILD_UP_S - TAIL_M <= o["final_gap_m"] <= expected
    assert expected == pytest.approx(30.09, abs=0.01)


@pytest.mark.parametrize("g0, last", [(25.0, PB2), (14.0, FB)])
def test_ttc_braking_lead_stages_in_order(g0, last):
    """A lead at 50 km/h, g0 ahead, brakes at 6 m/s^2 from t = 0; the ego cruises at V until PB1.
    Until then closing = 6 t and gap = g0 - 3 t^2, so a stage with stopping time T starts at the
    root of 3 t^2 + 6 T t - (g0 - 3.7) = 0. After PB1 the ego decelerates: each later stage begins at
    the first row whose logged TTC (measured gap and lead speed) falls below its stopping time. The
    stages come in order, FB's demand is capped at the friction (0.9 g), and the ego stops short."""
    sc = load_scenario(
        "paper",
        ["ego_speed_kmh=50", "lead.speed_kmh=50", f"lead.gap_m={g0}", "lead.segments.0.accel_mps2=6", "duration_s=12"],
    )
    res = run_scenario(sc, controller="ttc")
    tr, o = res.trace, res.outcome
    st, t, v = tr["decision_stage"].to_numpy(), tr["time_s"].to_numpy(), tr["ego_speed_mps"].to_numpy()
    with np.errstate(divide="ignore", invalid="ignore"):  # not closing at t = 0 and at rest: TTC inf/NaN
        ttc = (tr["measured_gap_m"].to_numpy() - 3.7) / (v - tr["measured_lead_speed_mps"].to_numpy())
    h = sc.ego_step_s
    for s, T in ((FCW, 1.2 + V / 4.0), (PB1, V / 3.8 + 0.08)):
        root = (-6 * T + math.sqrt(36 * T * T + 12 * (g0 - 3.7))) / 6
        assert t[first(st >= s)] == pytest.approx(root, abs=h), s
    onsets = [first(st >= s) for s in range(FCW, last + 1)]
    assert onsets == sorted(onsets) and st.max() == last
    for s, k in zip(range(FCW, last + 1), onsets):
        times = stopping_times_of(v[k], 1.2, 4.0, 3.8, 5.3, 9.8, 0.08)
        assert (
            ttc[k] < times[s - 1] and not ttc[k - 1] < stopping_times_of(v[k - 1], 1.2, 4.0, 3.8, 5.3, 9.8, 0.08)[s - 1]
        )
    assert np.all(np.diff(st[: first(st == NONE) if (st[onsets[0] :] == NONE).any() else len(st)]) >= 0)
    if last == FB:
        assert o["peak_decel_mps2"] == pytest.approx(0.9 * 9.81, abs=1e-3)  # 9.8 demanded, friction caps
    assert not o["collision"] and o["end_reason"] == "at_rest" and o["final_gap_m"] > 3.0


# -- the driver -------------------------------------------------------------------------------------
@pytest.mark.parametrize("h", [1e-3, 5e-4])
def test_driver_stopping_distance_by_hand(h):
    """Notice at gap 3.0 s x V = 41.67 m (the TTC rule, no offset), brake 1.25 s later at 8 m/s^2:
    from the notice the ego covers V t_r + (V^2 - 16)/(2 x 8) + 16/(2 x 0.95 x 8) = 17.36 + 12.11 =
    29.47 m, plus at most the build-up V x 20 ms = 0.28 m."""
    res = run_scenario(stationary(h), controller="none")
    tr, o = res.trace, res.outcome
    st, t, x, gap = (tr[c].to_numpy() for c in ("decision_stage", "time_s", "ego_position_m", "gap_m"))
    k_n, k_b = first(st >= REACTING), first(st == BRAKING)
    assert 3.0 * V - V * h <= gap[k_n] < 3.0 * V
    assert t[k_b] - t[k_n] == pytest.approx(1.25, abs=0.5 * h)
    assert first(tr["mode"].astype(str).to_numpy() != "cruise") == k_b
    assert np.all(tr["desired_accel_mps2"].to_numpy()[st == BRAKING] == -8.0)
    assert o["peak_decel_mps2"] == pytest.approx(8.0, abs=1e-6)
    hand = V * 1.25 + stop_distance(V, 8.0)
    assert hand == pytest.approx(29.47, abs=0.01)
    travelled = x[-1] - x[k_n]
    assert hand <= travelled <= hand + V * BUILD_UP_S
    assert not o["collision"] and o["end_reason"] == "at_rest" and tr["ego_speed_mps"].iloc[-1] == 0.0
    assert st[-1] == UNAWARE  # released at rest, the regulator holds it


@pytest.mark.parametrize("h", [1e-3, 5e-4])
def test_driver_that_never_brakes_hits_at_full_speed(h):
    """brakes = false: the driver notices (stage 1 at 41.67 m) but the ego meets the stationary lead at
    t = 100 m / V = 7.2 s at its full 50 km/h (no resistance in the model; the regulator holds V)."""
    res = run_scenario(stationary(h, "driver.brakes=false"), controller="none")
    tr, o = res.trace, res.outcome
    assert o["collision"] and o["end_reason"] == "contact"
    assert o["impact_speed_kmh"] == pytest.approx(50.0, abs=1e-6)
    assert o["impact_relative_speed_kmh"] == pytest.approx(50.0, abs=1e-6)
    assert tr["time_s"].iloc[-1] == pytest.approx(GAP0 / V, abs=0.011)
    assert tr["decision_stage"].max() == REACTING and o["n_activations"] == 0


@pytest.mark.parametrize("h", [1e-3, 5e-4])
def test_driver_lets_go_when_the_leader_drives_on(h):
    """A leader slowing from 80 to 60 km/h at 3 m/s^2, 30 m ahead: the driver notices its brake lights,
    brakes 1.25 s later at 8 m/s^2, and lets go once slower than the leader with its brake lights off,
    at a speed that follows from the kinematics, instead of stopping the car behind a leader that drives on."""
    sc = load_scenario(
        "paper",
        [
            "ego_speed_kmh=80",
            "lead.speed_kmh=80",
            "lead.gap_m=30",
            "lead.segments=[{change_to_kmh = 60.0, accel_mps2 = 3.0}, {hold_s = 6.0}]",
            "duration_s=8",
            f"ego_step_s={h}",
        ],
    )
    res = run_scenario(sc, controller="none")
    tr = res.trace
    st, t, v = tr["decision_stage"].to_numpy(), tr["time_s"].to_numpy(), tr["ego_speed_mps"].to_numpy()
    k_n, k_b = first(st >= REACTING), first(st == BRAKING)
    k_off = k_b + first(st[k_b:] != BRAKING)
    assert t[k_n] <= 0.02 and t[k_b] - t[k_n] == pytest.approx(1.25, abs=h)
    # the leader's brake lights go off when it reaches 60 km/h, (80 - 60) / 3.6 / 3 = 1.85 s; the ego,
    # braking at 8 m/s^2 from 1.25 s, is down to 60 km/h at 1.25 + (80 - 60) / 3.6 / 8 = 1.944 s, later
    # by the slip build-up of the brake (10-20 ms at these speeds, see the stopping-distance test)
    t_off = 1.25 + (80 - 60) / 3.6 / 8.0
    assert t_off <= t[k_off] <= t_off + 0.03 and v[k_off] == pytest.approx(60 / 3.6, abs=0.05)
    assert v.min() > 10.0 and not res.outcome["collision"]  # never stopped, never touched
    assert (st[k_off:] != BRAKING).all()  # and nothing to brake for again


def test_driver_brake_lights_and_reaction_time_override():
    """The paper's lead brakes at 8 m/s^2 from t = 0: the driver notices at the first SUMO step reporting
    it (brake lights) and brakes reaction_time_s later; --set driver.reaction_time_s=1.4 moves it."""
    for tr_s in (1.25, 1.4):
        sc = load_scenario("paper", [f"driver.reaction_time_s={tr_s}"])
        assert sc.driver.reaction_time_s == tr_s and ego_config(sc, "none").driver.reaction_time_s == tr_s
        res = run_scenario(sc, controller="none")
        st, t = res.trace["decision_stage"].to_numpy(), res.trace["time_s"].to_numpy()
        k_n = first(st >= REACTING)
        assert t[k_n] <= 0.02  # brake lights at once, long before TTC 3 s
        assert t[first(st == BRAKING)] - t[k_n] == pytest.approx(tr_s, abs=5e-4)
        assert res.outcome["collision"]  # 10 m at 100 km/h: a driver cannot make it


def test_scenario_sections_are_validated():
    with pytest.raises(ScenarioError, match="driver.reaction_time_s"):
        load_scenario("ccrs", ["driver.reaction_time_s=-1"])
    with pytest.raises(ScenarioError, match="unknown key.*react"):
        load_scenario("ccrs", ["driver.react=1"])
    with pytest.raises(ScenarioError, match="driver.brakes"):
        load_scenario("ccrs", ["driver.brakes=1"])
    with pytest.raises(ScenarioError, match="ttc_aeb.fb_decel_mps2"):
        load_scenario("ccrs", ["ttc_aeb.fb_decel_mps2=0"])
    with pytest.raises(ScenarioError, match="controller"):
        load_scenario("ccrs", ["controller='aeb'"])
    sc = load_scenario("ccrs", ["controller='ttc'", "ttc_aeb.reset_speed_kmh=2", "ttc_aeb.headway_offset_m=2"])
    cfg = ego_config(sc)
    assert cfg.controller == "ttc" and cfg.ttc_aeb.reset_speed_mps == pytest.approx(2 / 3.6)
    assert cfg.ttc_aeb.headway_offset_m == 2.0


# -- selectable everywhere -------------------------------------------------------------------------
def test_cli_run_with_the_ttc_controller(tmp_path, capsys):
    from cosim.cli import main

    out = tmp_path / "run"
    assert main(["run", "ccrs", "--controller", "ttc", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "ttc" and summary["end_reason"] == "at_rest" and not summary["collision"]
    # CCRs starts at TTC = 4 s: headway (55.56 - 3.7) / V = 3.73 s < t_PB1 = 3.735 s, PB1 from the first step
    assert summary["t_first_activation_s"] == 0.0
    import pandas as pd

    assert pd.read_parquet(out / "trace.parquet")["decision_stage"].max() == PB1


def test_batch_with_baselines_and_a_sampled_reaction_time(tmp_path):
    from cosim import batch
    from cosim.batch.config import batch_config_from_dict

    cfg = batch_config_from_dict(
        {
            "name": "baselines",
            "base": "ccrs",
            "controllers": ["smc", "ttc", "none"],
            "n": 3,
            "seed": 1,
            "set": {"duration_s": 8.0, "ego_step_s": 0.002},
            "fields": {
                "ego_speed_kmh": {"dist": "uniform", "low": 30.0, "high": 60.0},
                "driver.reaction_time_s": {"dist": "uniform", "low": 1.0, "high": 1.5},
            },
        }
    )
    s = batch.run_batch(cfg, tmp_path / "out", workers=1, chunk_size=3, progress=False)
    df = s.table
    assert len(df) == 9 and set(df["controller"]) == {"smc", "ttc", "none"}
    assert (df["status"] == "ok").all()
    assert df["driver.reaction_time_s"].between(1.0, 1.5).all() and df["driver.reaction_time_s"].nunique() == 3
    by = df.set_index(["controller", "sample_id"])
    for i in range(3):
        # CCRs starts at gap 4 v: the TTC AEB brakes at gap 3.7 + v (v/3.8 + 0.08), i.e. after
        # (4 v - 3.7 - v (v/3.8 + 0.08)) / v (0 at 50 km/h and above); the driver notices at TTC 3 s,
        # 1 s after the start, and brakes its sampled reaction time later
        v = by.loc[("ttc", i), "ego_speed_kmh"] / 3.6
        t_pb1 = max(0.0, (4 * v - 3.7 - v * (v / 3.8 + 0.08)) / v)
        assert by.loc[("ttc", i), "t_first_activation_s"] == pytest.approx(t_pb1, abs=0.002)
        assert by.loc[("none", i), "t_first_activation_s"] == pytest.approx(
            1.0 + by.loc[("none", i), "driver.reaction_time_s"], abs=0.004
        )
    with pytest.raises(ScenarioError, match="driver.reaction_time_s"):
        batch_config_from_dict(
            {
                "name": "b",
                "base": "ccrs",
                "controllers": ["none"],
                "n": 2,
                "fields": {"driver.reaction_time_s": {"dist": "uniform", "low": -1.0, "high": 1.5}},
            }
        )
    with pytest.raises(ScenarioError, match="'aeb' is not a controller"):
        batch_config_from_dict({"name": "b", "base": "ccrs", "controllers": ["aeb"], "n": 2})


def test_multiroad_gives_the_single_run_outcome_for_the_baselines():
    from cosim.batch.chunk_runner import OUTCOME_COLUMNS, outcome_columns
    from cosim.batch.shared_roads import SharedRoads

    jobs = []
    for i, (c, ov) in enumerate(
        [
            ("ttc", ["ego_speed_kmh=50"]),
            ("none", ["ego_speed_kmh=50"]),
            ("ttc", ["ego_speed_kmh=70"]),
            ("none", ["ego_speed_kmh=35", "driver.brakes=false"]),
        ]
    ):
        jobs.append((i, load_scenario("ccrs", ov + [f"seed={i}"]), c))
    jobs.append((4, load_scenario("ccrb", ["ego_speed_kmh=50"]), "ttc"))
    jobs.append((5, load_scenario("ccrb", ["ego_speed_kmh=50"]), "none"))
    ref = {i: outcome_columns(run_scenario(replace(sc, controller=c)).outcome) for i, sc, c in jobs}
    with SharedRoads(len(jobs), 0.01, 0.001) as roads:
        got = {k: outcome_columns(o) for k, c, o in roads.run(jobs)}
    for i in ref:
        for k in OUTCOME_COLUMNS:
            a, b = ref[i][k], got[i][k]
            if isinstance(a, float) and isinstance(b, float):
                assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9, (i, k, a, b)
            else:
                assert a == b, (i, k, a, b)
    assert ref[3]["collision"] and not ref[0]["collision"] and not math.isnan(ref[1]["t_first_activation_s"])


def test_aeb_controller_step_takes_the_lead_speed():
    """AEBController.step (the batch wrapper) with the optional lead speed: the TTC AEB brakes in PB1 at
    a gap just inside 3.7 + V (V/3.8 + 0.08) and not just outside it; without the lead speed (default 0)
    the lead counts as standing."""
    from aeb.controller import AEBController
    from aeb.switching import CRUISE, EMERGENCY

    cfg = EgoConfig(controller="ttc")
    g = 3.7 + V * (V / 3.8 + 0.08)
    for gap, lead, mode, decel in (
        (g - 1e-6, 0.0, EMERGENCY, 3.8),
        (g + 1e-6, 0.0, CRUISE, 0.0),
        (g - 1e-6, 1.0, CRUISE, 0.0),
    ):
        ctl = AEBController(cfg, [V])
        r = cfg.vehicle.wheel_radius_m
        out = ctl.step([V], [[V / r, V / r]], [gap], [True], 1e-3, lead_speed_mps=[lead])
        assert out.mode[0] == mode and out.target_decel_mps2[0] == decel, (gap, lead)
    ctl = AEBController(cfg, [V])
    assert ctl.step([V], [[V / r, V / r]], [g - 1e-6], [True], 1e-3).mode[0] == EMERGENCY


def test_paper_command_runs_a_baseline(tmp_path, capsys):
    """``aeb-cosim paper --controller ttc``: the paper's scenario with the baseline, its five figures
    (named for the controller, not numbered as the paper's) and a summary that played out."""
    import json

    from cosim.cli import main

    out = tmp_path / "p"
    assert main(["paper", "--controller", "ttc", "--out", str(out)]) == 0
    capsys.readouterr()
    (summary,) = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "ttc" and summary["collision"] is False
    assert summary["t_stop_s"] > 3.0 and summary["stopping_distance_m"] > 40.0  # it braked from 100 km/h to rest
    names = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert names == sorted(
        f"ttc_{n}.png"
        for n in ("speed_desired_vs_actual", "gap_vs_threshold", "ego_vs_lead_speed", "front_slip", "rear_slip")
    )
