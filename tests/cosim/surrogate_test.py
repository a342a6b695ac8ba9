"""Surrogate safety measures (TTC, DRAC, THW) of a run: analytic cases and SUMO's own SSM device.

Definitions (analysis.outcomes, aeb.ego.OUTCOME_FIELDS, cosim.run.follower_record):
TTC = gap / closing while closing; DRAC = closing^2 / (2 gap) while closing with gap > 0
(Cooper & Ferguson 1976; SUMO's SSM device, following case); THW = gap / own speed.

Cross-check: SUMO's SSM device on the ego (``--device.ssm.explicit ego``) evaluates TTC and DRAC
at SUMO's 10 ms steps from SUMO's positions of the mirrored ego and the leader (or follower).
Our measures are evaluated at the 1 ms ego substeps; the first substep of each SUMO step sees
exactly SUMO's state after that step (the bridge reads the leader back and mirrors the ego), so

* at the SUMO instants, ours and SUMO's agree to SUMO's output rounding (``--precision 6``:
  5e-7; measured 4.99e-7 on CCRm and CCRb): tolerance ``SPAN_TOL`` = 1e-6;
* our extremum over the substeps is at least as extreme as SUMO's over its steps and differs
  from it by at most the change of the measure over one SUMO step at the extremum (the
  sampling), taken from SUMO's own series.

SUMO's SSM TTC and DRAC use the bumper-to-bumper gap (the space gap, without minGap), as ours:
checked on the first step of a CCRm (33.33 m at 8.33 m/s closing: SUMO's TTC 4.000000, not
(33.33 - 2.5) / 8.33 = 3.70).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from aeb.ego import Ego
from aeb.params import EgoConfig
from analysis.outcomes import follower_measures, outcome_record
from cosim.batch.chunk_runner import OUTCOME_COLUMNS, failed_outcome
from cosim.run import run_scenario
from cosim.scenario import load_scenario

SPAN_TOL = 1e-6  # SUMO writes 6 decimals (--precision 6): 5e-7 rounding of its TTC [s] and DRAC [m/s^2]
NEW_COLUMNS = ("max_drac_mps2", "min_thw_s", "follower_min_ttc_s", "follower_max_drac_mps2", "follower_min_thw_s")


# -- definitions, hand-worked -----------------------------------------------------------------


def test_constant_speed_approach_in_the_kernel():
    """An ego cruising at 20 m/s onto a 10 m/s leader (no AEB target) from 40 m for 2 s: closing at
    10 m/s the gap shrinks to 20 m, so min THW = 20 / 20 = 1 s, max DRAC = 10^2 / (2 * 20) = 2.5
    m/s^2 and min TTC = 20 / 10 = 2 s, all at the last step (up to the speed regulator's drift)."""
    for step in (1e-3, 5e-4):
        ego = Ego(EgoConfig(step_s=step), 20.0, 0.0)
        dt, vl, x_lead0 = 0.01, 10.0, 40.0
        for k in range(200):
            lead_x = x_lead0 + vl * k * dt
            ego.advance(dt, lead_x, vl, True, target=False)
        o = ego.outcome_record(0)
        v = float(ego.state.speed_mps[0])
        assert abs(v - 20.0) < 0.05 and o["t_first_activation_s"] != o["t_first_activation_s"]  # cruised, no AEB
        # the last substep's gap and speeds, as the kernel saw them
        gap_end = x_lead0 + vl * (2.0 - step) - float(ego.state.position_m[0]) + v * step
        assert gap_end == pytest.approx(20.0, abs=0.1)
        assert o["min_thw_s"] == pytest.approx(1.0, abs=0.01)
        assert o["max_drac_mps2"] == pytest.approx(2.5, abs=0.03)
        assert o["min_ttc_s"] == pytest.approx(2.0, abs=0.02)
        # and exactly the expressions of the end state (to the last substep's motion)
        assert o["min_thw_s"] == pytest.approx(gap_end / v, rel=2e-3)
        assert o["max_drac_mps2"] == pytest.approx((v - vl) ** 2 / (2 * gap_end), rel=5e-3)


def test_trace_definitions_hand_worked():
    """outcome_record's DRAC / THW on a four-row trace, and their NaN conventions."""
    tr = pd.DataFrame(
        {
            "time_s": [0.0, 0.1, 0.2, 0.3],
            "gap_m": [10.0, 5.0, 2.0, np.nan],
            "ego_speed_mps": [12.0, 10.0, 8.0, 8.0],
            "lead_speed_mps": [10.0, 10.0, 4.0, np.nan],
            "mode": ["cruise"] * 4,
            "ego_accel_mps2": [0.0] * 4,
            "ego_position_m": [0.0, 1.1, 2.0, 2.8],
        }
    )
    o = outcome_record(tr)
    # closing 2, 0, 4: DRAC 4/20, -, 16/4 = 4; THW 10/12, 5/10, 2/8 = 0.25; TTC 5, -, 0.5
    assert o["max_drac_mps2"] == pytest.approx(4.0) and o["min_thw_s"] == pytest.approx(0.25)
    assert o["min_ttc_s"] == pytest.approx(0.5)
    assert math.isnan(o["follower_min_ttc_s"]) and math.isnan(o["follower_min_thw_s"])  # no follower columns
    opening = tr.assign(ego_speed_mps=[9.0, 9.0, 3.0, 3.0])
    o2 = outcome_record(opening)
    assert math.isnan(o2["max_drac_mps2"]) and math.isnan(o2["min_ttc_s"])  # never closing: NaN
    assert o2["min_thw_s"] == pytest.approx(5.0 / 9.0)  # 10/9, 5/9, 2/3
    # the follower: gaps 8, 3 (inf: gone), closing 2, -1, speeds 20, 15
    f = follower_measures(np.array([8.0, 3.0, np.nan]), np.array([2.0, -1.0, np.nan]), np.array([20.0, 15.0, np.nan]))
    assert f == pytest.approx({"follower_min_ttc_s": 4.0, "follower_max_drac_mps2": 0.25, "follower_min_thw_s": 0.2})
    none = follower_measures(np.full(3, np.nan), np.full(3, np.nan), np.full(3, np.nan))
    assert all(math.isnan(x) for x in none.values())


def test_batch_columns():
    assert set(NEW_COLUMNS) <= set(OUTCOME_COLUMNS)
    assert all(math.isnan(failed_outcome()[c]) for c in NEW_COLUMNS)


# -- SUMO's SSM device -----------------------------------------------------------------------


def _floats(text: str) -> np.ndarray:
    return np.array([math.nan if x == "NA" else float(x) for x in text.split()])


def _ssm_series(path, foe_types: tuple[int, ...]) -> pd.DataFrame:
    """SUMO's per-step TTC and DRAC of the ego's conflicts of the given encounter types
    (2: the ego follows the foe, 3: the foe follows the ego): time [s], foe, ttc, drac, ego x."""
    rows = []
    for c in ET.parse(path).getroot().iter("conflict"):
        assert c.get("ego") == "ego"
        span = {ch.tag: ch.get("values") for ch in c}
        t = _floats(span["timeSpan"])
        typ = _floats(span["typeSpan"])
        ttc, drac = _floats(span["TTCSpan"]), _floats(span["DRACSpan"])
        ex = np.array([float(p.split(",")[0]) for p in span["egoPosition"].split()])
        keep = np.isin(typ, foe_types)
        rows.append(
            pd.DataFrame(
                {"t_sumo": t[keep], "foe": c.get("foe"), "ttc": ttc[keep], "drac": drac[keep], "ego_x": ex[keep]}
            )
        )
    return (
        pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=["t_sumo", "foe", "ttc", "drac", "ego_x"])
    )


def _run_with_ssm(sc, tmp_path, trace=True):
    out = tmp_path / f"ssm_{sc.name}.xml"
    args = (
        "--device.ssm.explicit",
        "ego",
        "--device.ssm.measures",
        "TTC DRAC",
        "--device.ssm.trajectories",
        "true",
        "--device.ssm.file",
        str(out),
        "--precision",
        "6",
        # log every encounter within the sensor's range: TTC below 1000 s or any DRAC > 0
        "--device.ssm.thresholds",
        "1000 0",
        "--device.ssm.range",
        str(sc.sensor.range_m),
    )
    return run_scenario(sc, trace=trace, extra_sumo_args=args), out


def _at_sumo_steps(trace: pd.DataFrame, sc) -> pd.DataFrame:
    """Our trace's rows at the start of each SUMO step (the state SUMO holds after that step)."""
    sub = int(round(sc.sumo_step_s / sc.ego_step_s))
    n = np.round(trace["time_s"].to_numpy() / sc.ego_step_s).astype(np.int64)
    rows = trace[n % sub == 0].copy()
    rows["step"] = n[n % sub == 0] // sub
    return rows.drop_duplicates("step")


def _align(ours: pd.DataFrame, ssm: pd.DataFrame, dt: float) -> pd.DataFrame:
    """Join SUMO's series to ours by step; the time offset (SUMO's clock at our t = 0) is found from
    the ego position and must be a whole number of steps."""
    x0 = ours["ego_position_m"].iloc[0]
    first = ssm.iloc[(ssm["ego_x"] - x0).abs().argmin()]
    offset = first["t_sumo"] - ours["time_s"].iloc[0]
    assert abs(first["ego_x"] - x0) < 1e-4 and abs(offset / dt - round(offset / dt)) < 1e-6
    ssm = ssm.assign(step=np.round((ssm["t_sumo"] - offset) / dt).astype(np.int64))
    j = ours.merge(ssm, on="step")
    assert np.allclose(j["ego_x"], j["ego_position_m"], atol=1e-5)  # the same instants
    return j


def _check_leader_side(res, path, sc):
    tr, o = res.trace, res.outcome
    ssm = _ssm_series(path, (2,))
    ssm = ssm[ssm["foe"] == "lead"]
    j = _align(_at_sumo_steps(tr, sc), ssm, sc.sumo_step_s)
    assert len(j) > 100
    closing = j["ego_speed_mps"] - j["lead_speed_mps"]
    ours_ttc = np.where(closing > 0, j["gap_m"] / closing, np.nan)
    ours_drac = np.where((closing > 0) & (j["gap_m"] > 0), closing**2 / (2 * j["gap_m"]), np.nan)
    both = np.isfinite(ours_ttc) & np.isfinite(j["ttc"])
    assert both.sum() > 100
    # SUMO has no TTC (NA) exactly where the ego does not close in, as ours
    assert (np.isnan(ours_ttc) == np.isnan(j["ttc"].to_numpy())).all()
    assert np.max(np.abs(ours_ttc[both] - j["ttc"][both])) < SPAN_TOL
    bd = np.isfinite(ours_drac) & np.isfinite(j["drac"])
    assert np.max(np.abs(ours_drac[bd] - j["drac"][bd])) < SPAN_TOL
    # extrema: ours over 1 ms substeps at least as extreme, within one SUMO step's change of SUMO's series
    s_ttc, s_drac = j["ttc"].to_numpy(), j["drac"].to_numpy()
    k_t, k_d = np.nanargmin(s_ttc), np.nanargmax(s_drac)
    step_change_ttc = np.nanmax(np.abs(np.diff(s_ttc[max(k_t - 1, 0) : k_t + 2])))
    step_change_drac = np.nanmax(np.abs(np.diff(s_drac[max(k_d - 1, 0) : k_d + 2])))
    assert o["min_ttc_s"] <= s_ttc[k_t] + SPAN_TOL
    assert s_ttc[k_t] - o["min_ttc_s"] <= step_change_ttc + SPAN_TOL
    assert o["max_drac_mps2"] >= s_drac[k_d] - SPAN_TOL
    assert o["max_drac_mps2"] - s_drac[k_d] <= step_change_drac + SPAN_TOL
    return s_ttc[k_t], s_drac[k_d]


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("ccrm", ["ego_speed_kmh=50"]),  # approach onto a slower target
        ("ccrb", ["ncap.target_decel_mps2=6.0", "ncap.headway_m=12.0"]),  # a braking lead
    ],
)
def test_leader_measures_match_sumo_ssm(name, overrides, tmp_path):
    sc = load_scenario(name, overrides)
    res, path = _run_with_ssm(sc, tmp_path)
    o = res.outcome
    assert o["t_first_activation_s"] == o["t_first_activation_s"]  # the AEB braked: a real conflict
    assert 0.3 < o["min_ttc_s"] < 3.0 and o["max_drac_mps2"] > 1.0 and 0.0 < o["min_thw_s"] < 2.0
    min_ttc, max_drac = _check_leader_side(res, path, sc)
    assert min_ttc == pytest.approx(o["min_ttc_s"], abs=0.02) and max_drac == pytest.approx(
        o["max_drac_mps2"], rel=0.02
    )


def test_follower_measures_match_sumo_ssm_in_traffic(tmp_path):
    """A short traffic run: the follower's TTC / DRAC to the ego (SUMO: the ego's conflicts of type 3,
    the foe following the ego) at SUMO's steps equal ours from the trace; online = trace outcome."""
    sc = load_scenario(
        "traffic", ["duration_s=10", "traffic.warmup_s=20", "ego_start_m=600", "seed=3", "trace_resolution=ego_step"]
    )
    res, path = _run_with_ssm(sc, tmp_path)
    tr, o = res.trace, res.outcome
    ours = _at_sumo_steps(tr, sc)
    ours = ours[ours["follower_id"] != ""]
    assert len(ours) > 100 and np.isfinite(o["follower_min_thw_s"])
    ssm = _ssm_series(path, (3,))
    j = _align(ours, ssm, sc.sumo_step_s)
    j = j[j["foe"] == j["follower_id"]]
    assert len(j) > 50
    c = j["follower_speed_mps"] - j["sumo_ego_speed_mps"]
    ours_ttc = np.where(c > 0, j["follower_gap_m"] / c, np.nan)
    both = np.isfinite(ours_ttc) & np.isfinite(j["ttc"])
    assert np.max(np.abs(ours_ttc[both] - j["ttc"][both])) < SPAN_TOL
    ours_drac = np.where((c > 0) & (j["follower_gap_m"] > 0), c**2 / (2 * j["follower_gap_m"]), np.nan)
    bd = np.isfinite(ours_drac) & np.isfinite(j["drac"])
    assert np.max(np.abs(ours_drac[bd] - j["drac"][bd])) < SPAN_TOL
    assert (np.isnan(ours_ttc) == np.isnan(j["ttc"].to_numpy())).all() and both.sum() > 50
    # the follower is sampled at SUMO's steps, as SUMO samples it: the same extrema, to the rounding
    assert o["follower_min_ttc_s"] == pytest.approx(np.nanmin(j["ttc"]), abs=SPAN_TOL)
    assert o["follower_max_drac_mps2"] == pytest.approx(np.nanmax(j["drac"]), abs=SPAN_TOL)
    online = run_scenario(sc, trace=False).outcome
    for k in NEW_COLUMNS + ("min_ttc_s", "min_follower_gap_m"):
        assert (online[k] == o[k]) or (math.isnan(online[k]) and math.isnan(o[k])), k


def _extremum_states(trace: pd.DataFrame) -> dict:
    """(gap, closing) at the max-DRAC and the min-TTC rows of a trace."""
    g = trace["gap_m"].to_numpy()
    c = (trace["ego_speed_mps"] - trace["lead_speed_mps"]).to_numpy()
    with np.errstate(divide="ignore", invalid="ignore"):
        drac = np.where((c > 0) & (g > 0), c * c / (2 * g), np.nan)
        ttc = np.where(c > 0, g / c, np.nan)
    kd, kt = np.nanargmax(drac), np.nanargmin(ttc)
    return {"drac": (g[kd], c[kd]), "ttc": (g[kt], c[kt])}


def test_measures_at_two_ego_steps():
    """CCRm and CCRb at 1 ms and 0.5 ms ego steps.

    CCRm: the measures agree to 2e-3 (measured: min TTC 5e-4 s, max DRAC 3e-4 relative, min THW
    6e-4 s). CCRb: the supervisor lets go and takes hold again before the stop behind the stopped
    target, and a decision at its 10 ms samples can fall one sample apart at the two steps (the
    runs differ by millimetres when the gap crosses the threshold): the stops then differ by at
    most the speed at that engagement times one sample, bounded by the ego's starting speed
    (measured: min gap 1.288 m at 1 ms, 1.360 m at 0.5 ms, 1.350 m at 0.2 ms; it re-engages at
    11.1 m/s, the bound is 13.9 m/s x 10 ms = 0.139 m). The
    measures differ by what the two runs' gap and closing speed at the extremum explain to first
    order (DRAC: dD/D = 2 dc/c - dg/g; TTC: dT/T = dg/g - dc/c), and by nothing else.
    """
    for name, ov in (("ccrm", ["ego_speed_kmh=50"]), ("ccrb", [])):
        ra = run_scenario(load_scenario(name, ov + ["ego_step_s=0.001"]))
        rb = run_scenario(load_scenario(name, ov + ["ego_step_s=0.0005"]))
        a, b = ra.outcome, rb.outcome
        assert a["t_first_activation_s"] == a["t_first_activation_s"] and not a["collision"] and not b["collision"]
        if name == "ccrm":
            assert a["min_ttc_s"] == pytest.approx(b["min_ttc_s"], abs=2e-3)
            assert a["max_drac_mps2"] == pytest.approx(b["max_drac_mps2"], rel=2e-3)
            assert a["min_thw_s"] == pytest.approx(b["min_thw_s"], abs=2e-3)
            continue
        sample_s = ra.scenario.supervisor.sample_time_s
        assert abs(a["min_gap_m"] - b["min_gap_m"]) <= ra.scenario.ego_speed_kmh / 3.6 * sample_s
        sa, sb = _extremum_states(ra.trace), _extremum_states(rb.trace)
        (ga, ca), (gb, cb) = sa["drac"], sb["drac"]
        explained = abs(2 * (cb - ca) / ca - (gb - ga) / ga)
        assert abs(b["max_drac_mps2"] / a["max_drac_mps2"] - 1) <= explained * 1.1 + 1e-4
        (ga, ca), (gb, cb) = sa["ttc"], sb["ttc"]
        explained = abs((gb - ga) / ga - (cb - ca) / ca)
        assert abs(b["min_ttc_s"] / a["min_ttc_s"] - 1) <= explained * 1.1 + 1e-4


def test_extra_sumo_args_must_be_tokens():
    """The bridge's SUMO-options hook refuses a single string or non-strings, naming the parameter."""
    from cosim.bridge import EgoBridge

    for bad in ("--device.ssm.probability 1", ("--precision", 6)):
        with pytest.raises(ValueError, match="extra_sumo_args"):
            EgoBridge(
                road="straight",
                step_s=0.01,
                seed=0,
                rng=np.random.default_rng(0),
                ego_lane=0,
                ego_front_m=100.0,
                ego_speed_mps=10.0,
                extra_sumo_args=bad,
            )
