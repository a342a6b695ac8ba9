"""In which range of ego steps is the integrator (and the closed loop) accurate?

The report that started it: ``aeb-cosim paper --ego-step 0.1 --sumo-step 0.1`` reports a collision
with slip errors of hundreds of percent, and ``--ego-step 1e-7`` asks for 10 GB of log. The
ego step is to be restricted to the range in which it is shown accurate. The criterion:

    a full-braking stop from 100 km/h lies within 1 % of the 0.1 ms answer,

for both slip controllers. The stop is the one of ``tests/stops.py`` (the real ego, plant +
AEB + integrator; a target 0.5 m ahead that recedes with the ego, so the AEB demand never
lapses: EMERGENCY above 4 m/s, STOPPING below), with one change: the outer (sensor) step is
10 ms if the ego step divides 10 ms, and otherwise the smallest whole multiple of the ego
step that is a whole number of milliseconds (SUMO's clock). The same outer step is used as
the SUMO step of the paper scenario.

Per step and controller the first table gives

- the stopping distance and its error relative to the 0.1 ms stop,
- the time at rest (first substep that starts at V = 0) and its relative error,
- the Newton solves that did not converge,
- the peak deceleration (max of (V_k - V_k+1) / h, the rest snap credited, see ``_Probe``),
  and whether the stop is physically plausible: at rest, never shorter than v0^2 / (2 D g)
  (43.70 m) and never braking harder than D g (D = 0.9, g = 9.81),
- the mean relative slip error over the slip-controlled (EMERGENCY) part, front and rear,
- the wall time of the stop (the kernel writes its full per-substep log; it is not kept),
  and the size that log would have if kept, per simulated second (224 B per substep),
- whether the distance is within 1 %, and whether the step lies in
  [EGO_STEP_MIN_S, EGO_STEP_MAX_S] of ``aeb.params``.

The second table runs the paper scenario through SUMO (``cosim.paper.run_paper``) at the
steps of ``--paper-steps-ms`` (``--no-paper`` skips it).

Steps outside the accepted range are run on purpose: where ``EgoConfig`` or the scenario
validation rejects a step, the benchmark builds the object at the default step and then
sets the step (see :func:`ego_config`, :func:`paper_run`); nothing else changes.

    python benchmarks/step_accuracy.py [--steps-ms 0.1,1,10] [--paper-steps-ms 0.1,1,5]
"""

from __future__ import annotations

import argparse
import math
import time
from fractions import Fraction

import numpy as np

from aeb.ego import LOG_COLUMNS, Ego
from aeb.params import EgoConfig

try:
    from aeb.params import EGO_STEP_MAX_S, EGO_STEP_MIN_S
except ImportError:  # before the range is defined in aeb.params: the proposed values
    EGO_STEP_MIN_S, EGO_STEP_MAX_S = 1e-5, 2e-3
from aeb.switching import EMERGENCY

G = 9.81
D = 0.9
V0 = 100 / 3.6
BOUND_M = V0**2 / (2 * D * G)  # 43.70 m
REFERENCE_MS = 0.1
#: the issue's steps, refined between 2 and 5 ms (where the LQR leaves the band) and between 5 and
#: 10 ms (SMC), plus 1 us and 5 us for the cost of small steps
STEPS_MS = (
    0.001,
    0.005,
    0.01,
    0.02,
    0.05,
    0.1,
    0.2,
    0.5,
    1,
    2,
    2.1,
    2.15,
    2.2,
    2.5,
    2.8,
    3,
    3.5,
    4,
    5,
    6,
    8,
    10,
    20,
    50,
    100,
)
PAPER_STEPS_MS = (0.01, 0.05, 0.1, 1, 2, 2.15, 2.5, 3, 4, 5, 8, 10, 20, 100)
BYTES_PER_SUBSTEP = 8 * len(LOG_COLUMNS)  # the kernel's float64 log block
_TIME = LOG_COLUMNS.index("time_s")
_SPEED = LOG_COLUMNS.index("ego_speed_mps")
_MODE = LOG_COLUMNS.index("mode")
_SLIP_F, _SLIP_R = LOG_COLUMNS.index("slip_front"), LOG_COLUMNS.index("slip_rear")
_REF_F, _REF_R = LOG_COLUMNS.index("slip_ref_front"), LOG_COLUMNS.index("slip_ref_rear")


def outer_step_ms(step_ms: float) -> Fraction:
    """10 ms if the ego step divides it; else the smallest whole multiple of it that is whole ms."""
    h = Fraction(str(step_ms))
    if Fraction(10) / h == int(Fraction(10) / h):
        return Fraction(10)
    k = 1
    while (k * h).denominator != 1:
        k += 1
    return k * h


class _Probe:
    """Stands in for a Recorder: reads each per-substep log block and keeps only a few figures.

    * peak deceleration: max over substeps of (V_k - V_k+1) / h, where a substep that ends
      exactly at rest is credited with the rest snap (aeb.integrator: below 1 mm/s the state is
      set to rest), i.e. (V_k - rest_speed) / h. That is a lower bound on the deceleration the
      dynamics produced, so a value above D g is a real excess, not the snap;
    * time at rest: start time of the first substep that starts at V = 0;
    * mean relative slip error |lambda - lambda_ref| / lambda_ref over the EMERGENCY substeps
      (the slip-controlled phase, above 4 m/s), front and rear [%].
    """

    def __init__(self, h: float, rest_speed_mps: float) -> None:
        self.h = h
        self.rest = rest_speed_mps
        self.peak_decel = 0.0
        self.t_rest = math.nan
        self.substeps = 0
        self._slip_err = np.zeros(2)
        self._n_emergency = 0
        self._last_v = None

    def record_packed(self, names, block, dtypes=None) -> None:
        v0 = block[_SPEED, :, 0]
        v1 = np.append(v0[1:], np.nan)  # the block's last end speed comes with the next block
        if self._last_v is not None:  # the previous block's last substep ends at this block's v0[0]
            self._decel(np.array([self._last_v]), v0[:1])
        self._decel(v0[:-1], v1[:-1])
        self._last_v = float(v0[-1])
        if math.isnan(self.t_rest):
            idx = np.flatnonzero(v0 == 0.0)
            if idx.size:
                self.t_rest = float(block[_TIME, idx[0], 0])
        em = block[_MODE, :, 0] == EMERGENCY
        for j, (lam, ref) in enumerate(((_SLIP_F, _REF_F), (_SLIP_R, _REF_R))):
            r = block[ref, em, 0]
            self._slip_err[j] += float(np.sum(np.abs(block[lam, em, 0] - r) / r))
        self._n_emergency += int(em.sum())
        self.substeps += block.shape[1]

    def _decel(self, v_start: np.ndarray, v_end: np.ndarray) -> None:
        if v_start.size:
            d = (v_start - v_end - np.where(v_end == 0.0, np.minimum(self.rest, v_start), 0.0)) / self.h
            self.peak_decel = max(self.peak_decel, float(d.max()))

    def finish(self, t_end: float, v_end: float) -> None:
        """The end state after the last block (its last substep's end speed)."""
        if self._last_v is not None:
            self._decel(np.array([self._last_v]), np.array([v_end]))
        if math.isnan(self.t_rest) and v_end == 0.0:
            self.t_rest = t_end

    @property
    def slip_error_pct(self) -> tuple[float, float]:
        if self._n_emergency == 0:
            return math.nan, math.nan
        return tuple(float(e) for e in self._slip_err / self._n_emergency * 100.0)


def in_range(step_s: float) -> bool:
    return EGO_STEP_MIN_S * (1 - 1e-9) <= step_s <= EGO_STEP_MAX_S * (1 + 1e-9)


def ego_config(controller: str, step_s: float) -> EgoConfig:
    """``EgoConfig(controller=..., step_s=...)``, also for a step that validation would reject:
    this benchmark measures what happens outside the accepted range, so such a config is built
    at the default step and its step then set (the ego reads ``step_s`` only when it runs)."""
    try:
        return EgoConfig(controller=controller, step_s=step_s)
    except ValueError:
        config = EgoConfig(controller=controller)
        object.__setattr__(config, "step_s", step_s)
        return config


def braking_stop(controller: str, step_s: float, outer_s: float, v0: float = V0, max_time_s: float = 20.0) -> dict:
    """Full-braking stop from ``v0`` behind a receding target 0.5 m ahead (as tests/stops.py),
    with outer step ``outer_s`` (a whole multiple of ``step_s``). Returns the figures of one row."""
    config = ego_config(controller, step_s)
    ego = Ego(config, v0)
    probe = _Probe(step_s, config.model.rest_speed_mps)
    t0 = time.perf_counter()
    for _ in range(int(math.ceil(max_time_s / outer_s))):
        s = ego.state
        ego.advance(outer_s, s.position_m + 0.5, s.speed_mps, True, recorder=probe)
        if ego.state.speed_mps[0] == 0.0:
            break
    wall = time.perf_counter() - t0
    probe.finish(ego.time_s, float(ego.state.speed_mps[0]))
    dist = float(ego.state.position_m[0])
    at_rest = bool(ego.state.speed_mps[0] == 0.0)
    slip_f, slip_r = probe.slip_error_pct
    return {
        "distance_m": dist,
        "t_rest_s": probe.t_rest,
        "at_rest": at_rest,
        "unconverged": int(ego.unconverged_steps[0]),
        "peak_decel_mps2": probe.peak_decel,
        "plausible": at_rest and dist >= BOUND_M and probe.peak_decel <= D * G * (1 + 1e-9),
        "slip_err_front_pct": slip_f,
        "slip_err_rear_pct": slip_r,
        "wall_s": wall,
        "substeps": probe.substeps,
    }


def stop_table(steps_ms) -> dict:
    Ego(EgoConfig(controller="lqr"), V0).advance(0.01, 1.0, V0, True)  # compile / load caches, LQR schedule
    Ego(EgoConfig(controller="smc"), V0).advance(0.01, 1.0, V0, True)
    rows = {}
    for controller in ("smc", "lqr"):
        for ms in sorted(set(steps_ms) | {REFERENCE_MS}):
            outer = outer_step_ms(ms)
            rows[controller, ms] = dict(braking_stop(controller, ms * 1e-3, float(outer) * 1e-3), outer_ms=float(outer))
    print(
        f"Full-braking stop from 100 km/h, dry (D = {D}); bound v0^2/(2 D g) = {BOUND_M:.3f} m, "
        f"D g = {D * G:.3f} m/s^2; errors relative to the {REFERENCE_MS} ms stop"
    )
    print(
        f"1%: |distance error| <= 1 %; range: inside [EGO_STEP_MIN_S, EGO_STEP_MAX_S] = "
        f"[{EGO_STEP_MIN_S * 1e3:g}, {EGO_STEP_MAX_S * 1e3:g}] ms; peak a [m/s^2], rest snap credited; "
        "slip: mean |lambda - ref| / ref over EMERGENCY; wall: the stop alone, log MB/s: log size per simulated s"
    )
    head = (
        f"{'ctrl':>4} {'step ms':>8} {'outer ms':>8} {'distance m':>11} {'err %':>8} {'t rest s':>9} "
        f"{'err %':>8} {'unconv':>6} {'peak a':>7} {'plaus.':>6} {'slip f %':>8} {'slip r %':>8} {'wall s':>7} "
        f"{'log MB/s':>9} {'1%':>3} {'range':>5}"
    )
    print(head)
    print("-" * len(head))
    for controller in ("smc", "lqr"):
        ref = rows[controller, REFERENCE_MS]
        for ms in sorted(set(steps_ms) | {REFERENCE_MS}):
            r = rows[controller, ms]
            err = (r["distance_m"] - ref["distance_m"]) / ref["distance_m"] * 100
            terr = (r["t_rest_s"] - ref["t_rest_s"]) / ref["t_rest_s"] * 100
            r["err_pct"], r["t_err_pct"] = err, terr
            log_mb_per_s = BYTES_PER_SUBSTEP / (ms * 1e-3) / 1e6  # kept log per simulated second
            print(
                f"{controller:>4} {ms:>8g} {r['outer_ms']:>8g} {r['distance_m']:>11.4f} {err:>+8.3f} "
                f"{r['t_rest_s']:>9.4f} {terr:>+8.3f} {r['unconverged']:>6d} {r['peak_decel_mps2']:>7.3f} "
                f"{'yes' if r['plausible'] else 'NO':>6} {r['slip_err_front_pct']:>8.2f} {r['slip_err_rear_pct']:>8.2f} "
                f"{r['wall_s']:>7.3f} {log_mb_per_s:>9.2f} {'ok' if abs(err) <= 1.0 else 'OUT':>3} "
                f"{'in' if in_range(ms * 1e-3) else '':>5}"
            )
        print()
    return rows


def paper_run(controller: str, step_s: float, sumo_step_s: float) -> tuple[dict, int, bool]:
    """The paper scenario through SUMO; (summary, trace rows, validation bypassed).

    A step that the scenario's validation rejects is run anyway (this benchmark measures
    what happens outside the range): the scenario is built at the default steps, then its
    steps are set."""
    from analysis.paper_metrics import paper_summary
    from cosim.paper import PaperScenario, run_paper
    from cosim.run import run_scenario

    t0 = time.perf_counter()
    try:
        run = run_paper(controller, PaperScenario(ego_step_s=step_s, sumo_step_s=sumo_step_s))
        return {**run.summary, "wall_s": time.perf_counter() - t0}, len(run.trace), False
    except ValueError:  # ScenarioError is a ValueError
        sc = PaperScenario().scenario(controller)
        object.__setattr__(sc, "ego_step_s", step_s)
        object.__setattr__(sc, "sumo_step_s", sumo_step_s)
        t0 = time.perf_counter()
        result = run_scenario(sc)
        return ({**paper_summary(result.trace), "wall_s": time.perf_counter() - t0}, len(result.trace), True)


def paper_table(steps_ms) -> None:
    paper_run("smc", 1e-3, 1e-2)  # warm-up: SUMO, numba caches, the LQR gain schedule
    paper_run("lqr", 1e-3, 1e-2)
    head = (
        f"{'ctrl':>4} {'ego ms':>7} {'sumo ms':>7} {'collision':>9} {'min gap':>8} {'final gap':>9} {'t1 s':>7} "
        f"{'t2 s':>7} {'t rest s':>8} {'stop m':>7} {'slip f %':>8} {'slip r %':>8} {'wall s':>7} {'log MB':>7} "
        f"{'range':>5}"
    )
    print("Paper scenario (cosim.paper.run_paper, SUMO moves the lead); SUMO step as the stop's outer step;")
    print(
        "wall: the whole run_paper call (SUMO start, ego, trace, summary); log MB: the per-ego-step log kept (224 B per row); "
        "range: outside, the scenario's validation was bypassed"
    )
    print(head)
    print("-" * len(head))
    for controller in ("smc", "lqr"):
        for ms in steps_ms:
            sumo = outer_step_ms(ms)
            try:
                s, rows, bypassed = paper_run(controller, ms * 1e-3, float(sumo) * 1e-3)
            except ValueError as exc:  # e.g. cosim.run.check_log_fits: the log would not fit in memory
                print(f"{controller:>4} {ms:>7g} {float(sumo):>7g} refused: {exc}")
                continue
            mb = rows * BYTES_PER_SUBSTEP / 1e6
            print(
                f"{controller:>4} {ms:>7g} {float(sumo):>7g} {'YES' if s['collision'] else 'no':>9} "
                f"{s['min_gap_m']:>8.3f} {s['final_gap_m']:>9.3f} {s['t_release_s']:>7.3f} {s['t_reengage_s']:>7.3f} "
                f"{s['t_stop_s']:>8.3f} {s['stopping_distance_m']:>7.2f} {s['slip_error_pct_front']:>8.2f} "
                f"{s['slip_error_pct_rear']:>8.2f} {s['wall_s']:>7.2f} {mb:>7.1f} "
                f"{'in' if in_range(ms * 1e-3) and not bypassed else 'out':>5}"
            )
        print()


def _ms_list(text: str):
    return tuple(float(x) for x in text.split(",") if x.strip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps-ms", type=_ms_list, default=STEPS_MS, help="ego steps of the stop table [ms]")
    ap.add_argument(
        "--paper-steps-ms", type=_ms_list, default=PAPER_STEPS_MS, help="ego steps of the paper-scenario table [ms]"
    )
    ap.add_argument("--no-paper", action="store_true", help="skip the paper scenario (no SUMO)")
    args = ap.parse_args()
    stop_table(args.steps_ms)
    if not args.no_paper:
        paper_table(args.paper_steps_ms)


if __name__ == "__main__":
    main()
