"""The point-mass bound of a lead-vehicle scenario (:mod:`aeb.point_mass`), with the lead as SUMO moves it.

:func:`lead_track` gives the scripted lead of a scenario per SUMO step as the ego receives it in
:func:`cosim.run.run_scenario`: the runner commands the speed its profile has at the end of
each step, capped at the road's friction, and SUMO's ballistic update moves it by the mean of
the step's two speeds and reports the step's speed change as its acceleration.
:func:`point_mass_outcome` runs the point mass of the scenario's ego config behind it. No SUMO
is started: the test that compares the two checks the track against a real run's trace.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from aeb.point_mass import PointMassOutcome, run_point_mass
from cosim.run import BRAKING_LEADER_MPS2, CLOSING_TOLERANCE_MPS, LEAD_G_MPS2, ego_config, friction_tyre, lead_setup
from cosim.scenario import Scenario, ScenarioError


def lead_track(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rear bumper [m], speed [m/s], acceleration [m/s^2]) of the scripted lead at the start of
    each SUMO step of ``sc`` (``duration_s / sumo_step_s`` of them), in the ego's frame."""
    lead = lead_setup(sc)
    if lead is None or sc.traffic is not None:
        raise ScenarioError(f"{sc.name}: the point-mass bound needs a scripted lead and no traffic")
    gap0, v0, profile, _ = lead
    dt = sc.sumo_step_s
    n = int(round(sc.duration_s / dt))
    limit = friction_tyre(sc.road_friction).D * LEAD_G_MPS2
    x = np.empty(n)
    v = np.empty(n)
    a = np.empty(n)
    x[0], v[0], a[0] = sc.ego_start_m + gap0, v0, 0.0
    cmd = v0
    for k in range(n - 1):
        wanted = profile.speed((k + 1) * dt)
        cmd = min(max(wanted, cmd - limit * dt), cmd + limit * dt)  # as cosim.run: the road's friction
        v[k + 1] = cmd
        x[k + 1] = x[k] + 0.5 * (v[k] + cmd) * dt  # SUMO's ballistic update
        a[k + 1] = (cmd - v[k]) / dt
    return x, v, a


def point_mass_outcome(sc: Scenario, controller: str | None = None, trace: bool = False) -> PointMassOutcome:
    """The point-mass bound of ``sc`` for ``controller`` (the scenario's by default): its ego config's
    supervisor, brake chain and friction, an ideal slip controller (:func:`aeb.point_mass.run_point_mass`)."""
    cfg = ego_config(sc, controller)
    x, v, a = lead_track(sc)
    return run_point_mass(
        cfg,
        x,
        v,
        a,
        sc.sumo_step_s,
        sc.ego_speed_kmh / 3.6,
        sc.ego_start_m,
        threat_rule=sc.sensor.target_rule == "threat",
        closing_tolerance_mps=CLOSING_TOLERANCE_MPS,
        braking_leader_mps2=BRAKING_LEADER_MPS2,
        trace=trace,
    )


#: the point mass "stops clear" when its smallest gap exceeds this [m]: the slip build-up's measured
#: cost in distance (at most 0.08 m in a full stop from 100 km/h behind any dead time and lag of
#: ``benchmarks/brake_rise.py``; docs/brake-delay.md), rounded up
CLEAR_BAND_M = 0.3


def beside_point_mass(rows: pd.DataFrame, samples) -> pd.DataFrame:
    """A batch's result ``rows`` (one per sample and controller) with the point mass of each beside
    it: columns ``pm_collision``, ``pm_min_gap_m``, ``pm_impact_speed_kmh``. ``samples``: the
    batch's samples (:meth:`cosim.batch.config.BatchConfig.samples`)."""
    scenarios = {s.sample_id: s.scenario for s in samples}
    pm = {}
    for i, c in zip(rows.sample_id, rows.controller):
        if (i, c) not in pm:
            pm[(i, c)] = point_mass_outcome(scenarios[i], c)
    out = rows.copy()
    keys = list(zip(rows.sample_id, rows.controller))
    out["pm_collision"] = [pm[k].collision for k in keys]
    out["pm_min_gap_m"] = [pm[k].min_gap_m for k in keys]
    out["pm_impact_speed_kmh"] = [pm[k].impact_speed_kmh for k in keys]
    return out


def agreement(rows: pd.DataFrame, band_m: float = CLEAR_BAND_M) -> pd.DataFrame:
    """Per controller, the full model against its point mass (``rows`` from :func:`beside_point_mass`):
    samples; the point mass clear by more than ``band_m``; of those, the full model's collisions
    (``full_collides``, the disagreements) and its worst impact speed [km/h]; the other direction
    (the full model clear where the point mass collides); the point mass's largest smallest gap
    where the full model collides (``pm_gap_max_full_collides_m``: the band the samples need); and
    where both are clear, the gap the full model loses against the point mass [m] (median, 99th
    percentile, largest) and the largest it gains."""
    out = []
    for ctl, g in rows.groupby("controller", sort=False):
        clear = g[~g.pm_collision & (g.pm_min_gap_m > band_m)]
        lost = clear[clear.collision]
        both = g[~g.collision & ~g.pm_collision]
        loss = both.pm_min_gap_m - both.min_gap_m
        hit = g[g.collision & ~g.pm_collision]
        out.append(
            {
                "controller": ctl,
                "samples": len(g),
                "failed": int((g.status != "ok").sum()),
                "pm_clear": len(clear),
                "full_collides": len(lost),
                "worst_impact_kmh": float(lost.impact_speed_kmh.max()) if len(lost) else 0.0,
                "pm_collides_full_clear": int((g.pm_collision & ~g.collision).sum()),
                "pm_gap_max_full_collides_m": float(hit.pm_min_gap_m.max()) if len(hit) else 0.0,
                "gap_loss_m_p50": float(loss.median()) if len(both) else np.nan,
                "gap_loss_m_p99": float(loss.quantile(0.99)) if len(both) else np.nan,
                "gap_loss_m_max": float(loss.max()) if len(both) else np.nan,
                "gap_gain_m_max": float(-loss.min()) if len(both) else np.nan,
            }
        )
    return pd.DataFrame(out)


__all__ = ["CLEAR_BAND_M", "agreement", "beside_point_mass", "lead_track", "point_mass_outcome"]
