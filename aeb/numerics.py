"""Small helpers shared by the compiled (numba) kernels and their Python wrappers.

The equations of each block live in scalar ``@njit(cache=True)`` functions in the
block's own module; the public array functions are thin wrappers that loop over a
batch in compiled code. These helpers keep numpy's semantics where a scalar kernel
replaces an array expression (NaN propagation of ``np.minimum``/``np.maximum``) and
turn Python inputs into the contiguous float arrays the kernels are compiled for.
"""

from __future__ import annotations

import math

import numpy as np
from .kernel_cache import njit
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


@njit(cache=True)
def fmin(a, b):
    """np.minimum of two floats: NaN propagates (Python's min would not)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@njit(cache=True)
def fmax(a, b):
    """np.maximum of two floats: NaN propagates."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


def as_float(x):
    """A Python float for a scalar or 0-d input, else a float64 ndarray (what the kernels take)."""
    a = np.asarray(x, dtype=float)
    return float(a) if a.ndim == 0 else a


def vec(x, n: int, dtype=float) -> np.ndarray:
    """A fresh, writable, C-contiguous (n,) array of ``x`` broadcast (one compiled signature)."""
    out = np.empty(n, dtype=dtype)
    out[...] = x
    return out


@njit(cache=True)
def same_bits(a, b):
    """Whether two floats are the same number, the sign of a zero included (NaN is never the same)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@intrinsic
def borrowed(typingctx, arr):
    """A view of the array ``arr`` that numba does not reference-count (its NRT meminfo is NULL).

    Why: numba counts references to an array with an atomic increment and decrement each
    time a compiled function binds it to a new name, and a function inlined with
    ``inline="always"`` binds every array it takes on every call. A batch kernel that
    calls the blocks' per-vehicle functions at every substep paid two locked instructions
    per array per call: 14 % of a batch of lead-vehicle runs in ``perf`` (``NRT_incref``,
    ``NRT_decref``; SUMO's whole library took 20 %). On a borrowed view numba's
    reference counting is a test of NULL, which LLVM removes.

    Safe only where the view cannot outlive ``arr``: inside one compiled call that was
    handed ``arr`` by its caller (who holds it), never returned, stored or captured.
    The data, shape and strides are those of ``arr``: reads and writes are the same.
    """

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        view = make_array(sig.return_type)(context, builder)
        populate_array(view, data=src.data, shape=src.shape, strides=src.strides, itemsize=src.itemsize, meminfo=None)
        return view._getvalue()

    return arr(arr), codegen


class FieldView:
    """A class attribute that reads and writes one field of the instance's records.

    ``FieldView("torque_Nm", "(n, 2) applied torque [N m]")`` on a class whose instances keep
    their state in a structured array ``self.state`` makes ``obj.torque_Nm`` the view
    ``obj.state["torque_Nm"]`` (writes through it change the records) and ``obj.torque_Nm = x``
    an assignment to the field. The records stay the one place where the state lives: the
    compiled kernels take them whole, Python code reads the fields by their names.
    """

    def __init__(self, field: str, doc: str, records: str = "state") -> None:
        self.field = field
        self.records = records
        self.__doc__ = f"{doc} (a view of ``{records}[{field!r}]``)"

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return getattr(obj, self.records)[self.field]

    def __set__(self, obj, value) -> None:
        getattr(obj, self.records)[self.field] = value
