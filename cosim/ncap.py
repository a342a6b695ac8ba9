"""Euro NCAP AEB car-to-car rear tests (test protocol v4.3.1): pure data and formulas.

Three families, all with 100 % overlap (the only overlap this model has):

- **CCRs**, car-to-car rear stationary: the ego approaches a standing target,
  ego 10..80 km/h in 5 km/h steps (15 tests).
- **CCRm**, car-to-car rear moving: the ego approaches a target driving at a
  constant 20 km/h, ego 30..80 km/h in 5 km/h steps (11 tests).
- **CCRb**, car-to-car rear braking: ego and target both at 50 km/h, the
  target 12 m or 40 m ahead brakes at 2 or 6 m/s^2 to standstill (4 tests).

Scenario time 0 is the start of a test.  CCRs and CCRm start at TTC = 4 s
(TTC = gap / (v_ego - v_target) at constant speeds, gap bumper to bumper);
CCRb starts at the headway, 1 s before the target brakes.  The target reaches
its deceleration within 1 s; here it does so along a linear ramp of exactly
1 s (:data:`CCRB_DECEL_ONSET_S`), the slowest onset the protocol allows.

:func:`impact_score` is the simplified band scoring of the project's field
notes, not the Euro NCAP points table; see its notes. The real Euro NCAP 2026
car-to-car score (colour per cell by ego-speed row, points per colour, points
per family, the low-speed gate) is :mod:`analysis.ncap_score`, which
``aeb-cosim ncap`` prints and whose ``colour`` and ``points`` it adds to its
table (the ``score`` column stays this simplified one).  SI units inside; km/h
only in names ending ``_kmh``.  No SUMO here: :meth:`NcapTest.target_profile`
gives a :class:`cosim.manoeuvre.SpeedProfile` for the lead.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import pandas as pd

from cosim.manoeuvre import ChangeSpeed, Hold, PiecewiseProfile, require, is_finite_number

#: The test families, in protocol order.
FAMILIES: tuple[str, ...] = ("CCRs", "CCRm", "CCRb")
#: km/h per m/s (speed_mps = speed_kmh / KMH_PER_MPS).
KMH_PER_MPS = 3.6
#: Time to collision at the start of a CCRs or CCRm test, s.
TTC_START_S = 4.0
#: CCRm target speed, km/h.
CCRM_TARGET_SPEED_KMH = 20.0
#: CCRb speed of ego and target, km/h.
CCRB_SPEED_KMH = 50.0
#: CCRb: time from the test start to the start of the target's braking, s.
CCRB_BRAKE_DELAY_S = 1.0
#: CCRb: duration of the linear ramp of the target's deceleration, s ("reaches it within 1 s").
CCRB_DECEL_ONSET_S = 1.0
#: CCRs ego speeds, km/h.
CCRS_EGO_SPEEDS_KMH: tuple[float, ...] = tuple(float(v) for v in range(10, 81, 5))
#: CCRm ego speeds, km/h.
CCRM_EGO_SPEEDS_KMH: tuple[float, ...] = tuple(float(v) for v in range(30, 81, 5))
#: CCRb target decelerations (positive magnitudes), m/s^2.
CCRB_DECELS_MPS2: tuple[float, ...] = (2.0, 6.0)
#: CCRb headways (bumper to bumper), m.
CCRB_HEADWAYS_M: tuple[float, ...] = (12.0, 40.0)
#: Score bands: (upper limit of the relative impact speed in km/h, exclusive; score).
#: At or above the last limit the score is 0.
IMPACT_SCORE_BANDS: tuple[tuple[float, float], ...] = ((5.0, 1.0), (15.0, 0.75), (30.0, 0.5), (40.0, 0.25))


def _num(value: float) -> str:
    """Short form of a number for test ids: 50.0 -> '50', 12.5 -> '12.5'."""
    return f"{value:g}"


def _check_family(family: object) -> None:
    require("family", family, family in FAMILIES, "one of " + ", ".join(repr(f) for f in FAMILIES))


@dataclass(frozen=True)
class NcapTest:
    """One Euro NCAP car-to-car rear test.

    Parameters
    ----------
    family
        ``"CCRs"``, ``"CCRm"`` or ``"CCRb"``.
    ego_speed_kmh
        Ego speed at the start, km/h, finite and > 0; for CCRs and CCRm above
        the target speed (so that TTC is finite).
    target_speed_kmh
        Target speed at the start, km/h: 0 for CCRs, finite and > 0 for CCRm
        (below the ego speed) and CCRb.
    target_decel_mps2
        Target deceleration as a positive magnitude, m/s^2: 0 for CCRs and
        CCRm, finite and > 0 for CCRb.
    headway_m
        Initial bumper-to-bumper gap of a CCRb test, m, finite and > 0;
        ``None`` for CCRs and CCRm (their gap follows from TTC = 4 s).

    Examples
    --------
    >>> t = NcapTest("CCRm", 50.0, 20.0)
    >>> t.test_id, round(t.initial_gap_m, 6), t.initial_ttc_s
    ('CCRm-50', 33.333333, 4.0)
    >>> NcapTest.ccrb(6.0, 12.0).test_id
    'CCRb-6-12'
    """

    family: str
    ego_speed_kmh: float
    target_speed_kmh: float = 0.0
    target_decel_mps2: float = 0.0
    headway_m: float | None = None

    def __post_init__(self) -> None:
        fam, ve, vt = self.family, self.ego_speed_kmh, self.target_speed_kmh
        a, h = self.target_decel_mps2, self.headway_m
        _check_family(fam)
        require("ego_speed_kmh", ve, is_finite_number(ve) and ve > 0.0, "a finite number > 0 (km/h)")
        if fam == "CCRs":
            require("target_speed_kmh", vt, is_finite_number(vt) and vt == 0.0, "0 for CCRs (stationary target, km/h)")
        elif fam == "CCRm":
            require(
                "target_speed_kmh",
                vt,
                is_finite_number(vt) and 0.0 < vt < ve,
                f"a finite number in (0, ego_speed_kmh = {ve!r}) for CCRm (km/h)",
            )
        else:
            require("target_speed_kmh", vt, is_finite_number(vt) and vt > 0.0, "a finite number > 0 for CCRb (km/h)")
        if fam == "CCRb":
            require(
                "target_decel_mps2",
                a,
                is_finite_number(a) and a > 0.0,
                "a finite number > 0 for CCRb (m/s^2, magnitude)",
            )
            require(
                "headway_m", h, h is not None and is_finite_number(h) and h > 0.0, "a finite number > 0 for CCRb (m)"
            )
        else:
            require(
                "target_decel_mps2", a, is_finite_number(a) and a == 0.0, f"0 for {fam} (constant target speed, m/s^2)"
            )
            require("headway_m", h, h is None, f"None for {fam} (the gap follows from TTC = {TTC_START_S} s)")

    # ------------------------------------------------------------ constructors

    @classmethod
    def ccrs(cls, ego_speed_kmh: float) -> NcapTest:
        """CCRs test at ``ego_speed_kmh`` (km/h) behind a standing target."""
        return cls("CCRs", ego_speed_kmh, 0.0)

    @classmethod
    def ccrm(cls, ego_speed_kmh: float, target_speed_kmh: float = CCRM_TARGET_SPEED_KMH) -> NcapTest:
        """CCRm test at ``ego_speed_kmh`` (km/h) behind a target at ``target_speed_kmh`` (km/h)."""
        return cls("CCRm", ego_speed_kmh, target_speed_kmh)

    @classmethod
    def ccrb(cls, target_decel_mps2: float, headway_m: float, speed_kmh: float = CCRB_SPEED_KMH) -> NcapTest:
        """CCRb test: both at ``speed_kmh`` (km/h), the target ``headway_m`` (m) ahead braking.

        It brakes at ``target_decel_mps2`` (positive magnitude, m/s^2).
        """
        return cls("CCRb", speed_kmh, speed_kmh, target_decel_mps2, headway_m)

    # -------------------------------------------------------------- properties

    @property
    def test_id(self) -> str:
        """Short name: ``"CCRs-50"``, ``"CCRm-50"`` (ego km/h), ``"CCRb-6-12"`` (decel m/s^2, headway m)."""
        if self.family == "CCRb":
            return f"CCRb-{_num(self.target_decel_mps2)}-{_num(self.headway_m)}"  # type: ignore[arg-type]
        return f"{self.family}-{_num(self.ego_speed_kmh)}"

    @property
    def ego_speed_mps(self) -> float:
        """Ego speed at the start, m/s."""
        return self.ego_speed_kmh / KMH_PER_MPS

    @property
    def target_speed_mps(self) -> float:
        """Target speed at the start, m/s."""
        return self.target_speed_kmh / KMH_PER_MPS

    @property
    def closing_speed_mps(self) -> float:
        """Initial closing speed ``ego_speed_mps - target_speed_mps``, m/s (0 for the CCRb grid)."""
        return self.ego_speed_mps - self.target_speed_mps

    @property
    def initial_gap_m(self) -> float:
        """Bumper-to-bumper gap at the start, m.

        CCRs, CCRm: ``TTC_START_S * (v_ego - v_target)``, so that TTC = 4 s;
        CCRb: the headway.
        """
        if self.family == "CCRb":
            return float(self.headway_m)  # type: ignore[arg-type]
        return TTC_START_S * self.closing_speed_mps

    @property
    def initial_ttc_s(self) -> float:
        """Time to collision at the start at constant speeds, gap / closing speed, s (inf if not closing)."""
        closing = self.closing_speed_mps
        return self.initial_gap_m / closing if closing > 0.0 else math.inf

    def target_profile(self) -> PiecewiseProfile:
        """The target's speed over scenario time (0 at the test start).

        Returns
        -------
        PiecewiseProfile
            CCRs: standing still; CCRm: constant ``target_speed_kmh``; CCRb:
            ``target_speed_kmh`` for :data:`CCRB_BRAKE_DELAY_S`, then braking
            to standstill at ``target_decel_mps2``, the deceleration ramping up
            linearly over :data:`CCRB_DECEL_ONSET_S`.
        """
        if self.family == "CCRb":
            return PiecewiseProfile(
                self.target_speed_mps,
                (
                    Hold(CCRB_BRAKE_DELAY_S),
                    ChangeSpeed(0.0, self.target_decel_mps2, ramp_s=CCRB_DECEL_ONSET_S),
                ),
            )
        return PiecewiseProfile(self.target_speed_mps)


def ncap_grid() -> list[NcapTest]:
    """All 30 car-to-car rear tests: 15 CCRs, 11 CCRm, 4 CCRb, in that order.

    Returns
    -------
    list of NcapTest
        CCRs by rising ego speed, CCRm by rising ego speed, CCRb by
        deceleration (2, 6 m/s^2), then headway (12, 40 m).
    """
    tests = [NcapTest.ccrs(v) for v in CCRS_EGO_SPEEDS_KMH]
    tests += [NcapTest.ccrm(v) for v in CCRM_EGO_SPEEDS_KMH]
    tests += [NcapTest.ccrb(a, h) for a in CCRB_DECELS_MPS2 for h in CCRB_HEADWAYS_M]
    return tests


#: Test ids of :func:`ncap_subset`.
SUBSET_IDS: tuple[str, ...] = ("CCRs-20", "CCRs-50", "CCRm-50", "CCRb-6-12")


def ncap_subset() -> list[NcapTest]:
    """A small representative subset of :func:`ncap_grid` for fast tests.

    CCRs-20 (full avoidance expected), CCRs-50, CCRm-50 and CCRb-6-12 (the
    hardest braking case).

    Returns
    -------
    list of NcapTest
    """
    by_id = {t.test_id: t for t in ncap_grid()}
    return [by_id[i] for i in SUBSET_IDS]


def impact_score(family: str, impact_speed_kmh: float | None) -> float:
    """Score of one test from its impact speed: the simplified band scoring of the field notes.

    Parameters
    ----------
    family
        ``"CCRs"``, ``"CCRm"`` or ``"CCRb"`` (checked; the bands are the same
        for all three).
    impact_speed_kmh
        Relative impact speed (ego minus target at contact), km/h, >= 0;
        ``None`` or NaN for no contact.  For CCRs the target stands, so this
        is the ego's absolute impact speed.

    Returns
    -------
    float
        1.0 below 5 km/h (avoidance or near avoidance) and for no contact,
        0.75 in [5, 15), 0.5 in [15, 30), 0.25 in [30, 40), 0.0 at 40 km/h and
        above.  A band's lower edge belongs to it.

    Notes
    -----
    These are the bands the field notes quote for a 50 km/h test, applied
    to every test speed and family alike.  The real Euro NCAP assessment
    (assessment protocol v10.4.1) is more complex: it weights the tests by
    speed and family into a points total, grades partial performance
    relative to the test speed, requires full avoidance at the low speeds
    (up to 20 km/h), scores forward-collision-warning and offset (overlap)
    tests, and applies test tolerances and robustness checks.  None of that
    is modelled here; use this score to compare controllers, not as a rating.
    :mod:`analysis.ncap_score` computes the Euro NCAP 2026 score (colours,
    points, the <= 20 km/h gate) as Euro NCAP's rating calculator does.
    """
    _check_family(family)
    v = impact_speed_kmh
    if v is None or (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isnan(v)):
        return 1.0  # no contact
    require(
        "impact_speed_kmh",
        v,
        is_finite_number(v) and v >= 0.0,
        "a finite number >= 0 (km/h), or None / NaN for no contact",
    )
    for limit_kmh, score in IMPACT_SCORE_BANDS:
        if v < limit_kmh:
            return score
    return 0.0


def ncap_table(results: pd.DataFrame | Iterable[Mapping[str, Any]]) -> pd.DataFrame:
    """Totals per family of per-test scores.

    Parameters
    ----------
    results
        One row per test with at least the columns ``family`` and ``score``
        (a score in [0, 1], e.g. from :func:`impact_score`): a DataFrame or an
        iterable of dicts.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``family`` (in the order CCRs, CCRm, CCRb, only the
        families present) with the columns ``n_tests``, ``score`` (sum),
        ``max_score`` (= ``n_tests``) and ``fraction`` (``score / max_score``).

    Examples
    --------
    >>> tab = ncap_table([{"family": "CCRs", "score": 1.0}, {"family": "CCRs", "score": 0.5}])
    >>> tab.loc["CCRs"].to_dict()
    {'n_tests': 2.0, 'score': 1.5, 'max_score': 2.0, 'fraction': 0.75}
    """
    if isinstance(results, pd.DataFrame):
        df = results
    else:
        rows = list(results)
        df = pd.DataFrame(rows) if rows else pd.DataFrame({"family": [], "score": []})
    missing = [c for c in ("family", "score") if c not in df.columns]
    if missing:
        raise ValueError(f"results must have the columns 'family' and 'score'; missing {missing}")
    unknown = sorted(set(df["family"]) - set(FAMILIES))
    if unknown:
        raise ValueError(f"family must be one of {', '.join(map(repr, FAMILIES))}, got {unknown}")
    score = pd.to_numeric(df["score"], errors="coerce")
    bad = df.index[~score.between(0.0, 1.0)]
    if len(bad):
        raise ValueError(f"score must be a number in [0, 1]; row {bad[0]!r} has {df['score'][bad[0]]!r}")
    grouped = pd.DataFrame({"family": df["family"], "score": score.astype(float)}).groupby("family")["score"]
    table = pd.DataFrame({"n_tests": grouped.size(), "score": grouped.sum()})
    table = table.reindex([f for f in FAMILIES if f in table.index])
    table.index.name = "family"
    table["n_tests"] = table["n_tests"].astype(int)
    table["max_score"] = table["n_tests"].astype(float)
    table["fraction"] = table["score"] / table["max_score"]
    return table
