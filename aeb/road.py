"""Road friction presets: magic-formula tyre sets for dry, wet, snowy and icy roads.

The paper brakes on a flat dry road only (Table 1: B = 24, C = 1.5, D = 0.9, eq. 2.1.3).
These presets let the same ego brake on other surfaces. They are optional: nothing in
the package uses them unless a caller puts one into ``EgoConfig.tyre`` (the true road)
or ``EgoConfig.controller_tyre`` (what the controller believes), so the paper's case
stays exactly as it was.

Source
------
MathWorks, *Tire-Road Interaction (Magic Formula)*, Simscape Driveline reference page,
https://www.mathworks.com/help/sdl/ref/tireroadinteractionmagicformula.html
(table of typical constant Magic Formula coefficients per road surface; the values
below were checked against several public projects that quote that table, since the
stored copy of the page we could read shows only its opening).
Its formula has a curvature factor E:

    F_x / F_z = D sin(C atan(B k - E (B k - atan(B k))))

with these sets (B, C, D, E):

=========== ===== ===== ===== =====
surface       B     C     D     E
=========== ===== ===== ===== =====
dry tarmac   10    1.9   1     0.97
wet tarmac   12    2.3   0.82  1
snow          5    2     0.3   1
ice           4    2     0.1   1
=========== ===== ===== ===== =====

How they were adapted to our formula
------------------------------------
Ours is eq. (2.1.3) without E, mu = D sin(C atan(B lambda)), and :class:`TyreParams`
requires 1 < C < 2 (an interior peak followed by a falling branch that stays positive
up to lambda = 1). The source's wet set has C = 2.3 and its snow and ice sets C = 2,
so they cannot be copied. Each set is mapped by :func:`adapt_magic_formula`, which keeps
three things of the source curve:

1. the peak friction D (so mu_peak of the supervisor, Algorithm 2, is the source's);
2. the slip of the peak, lambda* (what an ABS or the slip controllers aim at);
3. the locked-wheel friction mu(1) (what a car with locked wheels slides on).

With 2. and 3. fixed, B and C follow from lambda* = tan(pi / 2C) / B and
mu(1) / D = sin(C atan(B)), solved for C by bisection. The slope at zero slip, B C D,
is not imposed; it lands within 11 % of the source's (wet 24.6 vs 22.6,
snow 3.34 vs 3.0, ice 0.885 vs 0.8). The adapted coefficients are stored rounded
(B to four significant digits, C to four decimals): the stored sets keep the
source's peak slip and locked-wheel friction within 0.02 %.

``"dry"`` is not the source's dry tarmac but exactly the paper's Table 1, so that a
caller who picks "dry" gets the paper's case. (The source's dry tarmac, D = 1.0 with
its peak at 18 % slip, would be B = 13.61, C = 1.327 in our form.)

Resulting presets (peak slip lambda*, locked-wheel friction mu(1)):

======= ======= ======= ===== ========= =======
name       B       C      D    lambda*   mu(1)
======= ======= ======= ===== ========= =======
dry      24      1.5     0.9    0.0722   0.675
wet      20.31   1.4798  0.82   0.0882   0.637
snow      8.613  1.2939  0.3    0.311    0.286
ice       6.821  1.2974  0.1    0.389    0.0962
======= ======= ======= ===== ========= =======

The shortest possible stop on a preset is v^2 / (2 D g) (both axles at the peak):
from 100 km/h 43.7 m dry, 48.0 m wet, 131 m on snow, 393 m on ice.
"""

from __future__ import annotations

import math

from .params import TyreParams

#: The source's (B, C, D, E) per surface, MathWorks "Tire-Road Interaction (Magic Formula)".
MATHWORKS_MAGIC_FORMULA: dict[str, tuple[float, float, float, float]] = {
    "dry tarmac": (10.0, 1.9, 1.0, 0.97),
    "wet tarmac": (12.0, 2.3, 0.82, 1.0),
    "snow": (5.0, 2.0, 0.3, 1.0),
    "ice": (4.0, 2.0, 0.1, 1.0),
}

#: Tyre sets for our formula mu = D sin(C atan(B lambda)), eq. (2.1.3); see the module docstring.
FRICTION_PRESETS: dict[str, TyreParams] = {
    "dry": TyreParams(B=24.0, C=1.5, D=0.9),  # Table 1 of the paper, exactly
    "wet": TyreParams(B=20.31, C=1.4798, D=0.82),  # MathWorks wet tarmac, adapted
    "snow": TyreParams(B=8.613, C=1.2939, D=0.3),  # MathWorks snow, adapted
    "ice": TyreParams(B=6.821, C=1.2974, D=0.1),  # MathWorks ice, adapted
}


def friction_preset(name: str) -> TyreParams:
    """The tyre set of a road surface: "dry" (the paper's Table 1), "wet", "snow" or "ice".

    Raises
    ------
    ValueError
        if ``name`` is not one of the presets (the message lists the allowed names).
    """
    try:
        return FRICTION_PRESETS[name]
    except (KeyError, TypeError):
        allowed = ", ".join(repr(k) for k in FRICTION_PRESETS)
        raise ValueError(f"unknown road friction preset {name!r}: allowed {allowed}") from None


def magic_formula_with_e(slip: float, B: float, C: float, D: float, E: float) -> float:
    """The source's curve, mu = D sin(C atan(B k - E (B k - atan(B k)))) [-], at slip ``k`` [-]."""
    x = B * slip
    return D * math.sin(C * math.atan(x - E * (x - math.atan(x))))


def _peak_slip_with_e(B: float, C: float, D: float, E: float) -> float:
    """Slip of the maximum of :func:`magic_formula_with_e` on (0, 1] (golden-section search)."""
    lo, hi = 1e-6, 1.0
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = magic_formula_with_e(a, B, C, D, E), magic_formula_with_e(b, B, C, D, E)
    for _ in range(200):
        if fa >= fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = magic_formula_with_e(a, B, C, D, E)
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = magic_formula_with_e(b, B, C, D, E)
    return 0.5 * (lo + hi)


def adapt_magic_formula(B: float, C: float, D: float, E: float) -> TyreParams:
    """Map a magic-formula set with curvature factor E onto our E-less form, eq. (2.1.3).

    Keeps the source's peak friction ``D``, its peak slip lambda* and its locked-wheel
    friction mu(1); B and C (1 < C < 2) are solved from

        lambda* = tan(pi / 2C) / B,    mu(1) / D = sin(C atan(B)).

    At fixed lambda*, mu(1)/D falls monotonically from 1 (C -> 1) to
    sin(2 atan(1/lambda*)) (C -> 2), so the root is unique when it exists.

    Parameters
    ----------
    B, C, D, E : the source's stiffness, shape, peak and curvature factors [-]

    Returns
    -------
    TyreParams with the source's D and the B, C found (unrounded)

    Raises
    ------
    ValueError
        if no 1 < C < 2 reproduces the source's locked-wheel friction at its peak slip
    """
    peak_slip = _peak_slip_with_e(B, C, D, E)
    locked_ratio = magic_formula_with_e(1.0, B, C, D, E) / D

    def excess(c: float) -> float:  # mu(1)/D of our curve at this C minus the source's; falls with c
        b = math.tan(math.pi / (2.0 * c)) / peak_slip
        return math.sin(c * math.atan(b)) - locked_ratio

    lo, hi = 1.0 + 1e-9, 2.0 - 1e-9
    if not excess(lo) > 0.0 > excess(hi):
        raise ValueError(f"no 1 < C < 2 keeps peak slip {peak_slip:.4g} and mu(1)/D = {locked_ratio:.4g}")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if excess(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    c = 0.5 * (lo + hi)
    return TyreParams(B=math.tan(math.pi / (2.0 * c)) / peak_slip, C=c, D=D)
