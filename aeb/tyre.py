"""Pacejka magic formula, eq. (2.1.3), its slope and its inverse on the rising branch.

Sign convention of the whole package: slip lambda > 0 while braking (the wheel turns
slower than the road goes by), and mu(lambda) > 0 is then a friction force that
opposes the motion. The formula is odd, so driving slip (lambda < 0) gives a
forward force. The public functions work element-wise on numpy arrays (or scalars);
the equations themselves are the compiled ``*_of`` functions below, which the batch
kernels call with scalars.
"""

from __future__ import annotations

import numpy as np
from .kernel_cache import njit

from .numerics import as_float, fmax, fmin
from .params import TyreParams


@njit(cache=True)
def friction_of(slip, B, C, D):
    """mu = D sin(C atan(B lambda)), eq. (2.1.3) [-] (scalar or array ``slip``)."""
    return D * np.sin(C * np.arctan(B * slip))


@njit(cache=True)
def friction_slope_of(slip, B, C, D):
    """d mu / d lambda of eq. (2.1.3) [-] (scalar or array ``slip``)."""
    bs = B * slip
    return D * np.cos(C * np.arctan(bs)) * C * B / (1.0 + bs * bs)


@njit(cache=True)
def slip_for_friction_of(mu, B, C, D):
    """Inverse of eq. (2.1.3) on the rising branch for a scalar ``mu`` (see :func:`slip_for_friction`)."""
    ratio = fmin(fmax(mu / D, -1.0), 1.0)
    return np.tan(np.arcsin(ratio) / C) / B


@njit(cache=True)
def _slip_for_friction_array(mu, B, C, D):
    flat = mu.ravel()
    out = np.empty(flat.size)
    for k in range(flat.size):
        out[k] = slip_for_friction_of(flat[k], B, C, D)
    return out.reshape(mu.shape)


def friction(slip, tyre: TyreParams):
    """Longitudinal friction coefficient mu = D sin(C atan(B lambda)), eq. (2.1.3) [-]."""
    return friction_of(as_float(slip), tyre.B, tyre.C, tyre.D)


def friction_slope(slip, tyre: TyreParams):
    """d mu / d lambda [-]; B*C*D at lambda = 0 (32.4 for Table 1), zero at the peak."""
    return friction_slope_of(as_float(slip), tyre.B, tyre.C, tyre.D)


def slip_for_friction(mu, tyre: TyreParams):
    """Inverse of eq. (2.1.3) on the rising branch: the slip that yields friction ``mu``.

    lambda = tan(asin(mu / D) / C) / B. A demand at or above the peak D maps to the
    peak slip lambda* = tan(pi/2C)/B (more friction does not exist); a negative demand
    maps to the mirrored driving slip.
    """
    m = as_float(mu)
    if isinstance(m, float):
        return slip_for_friction_of(m, tyre.B, tyre.C, tyre.D)
    return _slip_for_friction_array(np.ascontiguousarray(m), tyre.B, tyre.C, tyre.D)
