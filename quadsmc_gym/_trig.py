"""Branch-free ``sin`` and ``cos`` that LLVM can vectorise: the kernel's trigonometry.

A call to the C library's ``sin``/``cos`` inside a loop stops LLVM's loop vectoriser (there
is no vector variant without SVML), so the compiled kernel evaluates them here instead:
Cody-Waite reduction by ``pi/2`` in three parts, then the minimax polynomials of the
FreeBSD/fdlibm kernels ``__kernel_sin`` and ``__kernel_cos`` on ``[-pi/4, pi/4]``, with the
quadrant chosen by selects, not branches.  Every operation is an IEEE add, multiply or
``floor``, so a scalar call and a vectorised loop give the same bits, and the result is the
same on every machine (numba does not contract to FMA without ``fastmath``).

:func:`fcos_scalar` is :func:`fcos` with a branch on the quadrant, for code that is not
vectorised (the same bits, one polynomial instead of two).

Accuracy (``tests/test_trig.py``): within 2 ulp of ``math.sin``/``math.cos`` for
``|x| <= 1e5``; the reduction is exact while ``n = round(2x/pi) < 2^20`` (``|x| < 1.6e6``).
Beyond that the result is not accurate (the kernel's angles never get there: an episode
ends at the tilt limit long before).  ``nan`` and ``+-inf`` give ``nan``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["fsin", "fcos", "fcos_scalar", "fsincos"]

_JIT = dict(cache=True, nogil=True, error_model="numpy", inline="always")

# 2/pi and pi/2 in three 33-bit parts with their tails (fdlibm e_rem_pio2.c): n * part is
# exact for n < 2^20
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32

# fdlibm k_sin.c
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
# fdlibm k_cos.c
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


@njit(**_JIT)
def _reduce(x):
    """``(y0, y1, q)`` with ``x = n pi/2 + y0 + y1``, ``|y0| <~ pi/4`` and ``q = n mod 4``:
    fdlibm's medium-size reduction with all three rounds, unconditionally (no branch)."""
    fn = np.floor(x * _INV_PIO2 + 0.5)
    r = x - fn * _PIO2_1
    t = r
    w = fn * _PIO2_2
    r = t - w
    t = r  # (the second round's tail, fn * pio2_2t, is what the third round resolves)
    w = fn * _PIO2_3
    r = t - w
    w = fn * _PIO2_3T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    q = fn - 4.0 * np.floor(fn * 0.25)  # exact: fn is integral
    return y0, y1, q


@njit(**_JIT)
def _ksin(x, y):
    z = x * x
    v = z * x
    r = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


@njit(**_JIT)
def _kcos(x, y):
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


@njit(**_JIT)
def fsincos(x):
    """``(sin x, cos x)`` (module docstring); one reduction for both."""
    r, y, q = _reduce(x)
    s = _ksin(r, y)
    c = _kcos(r, y)
    # quadrant 0: (s, c); 1: (c, -s); 2: (-s, -c); 3: (-c, s)  (selects, not branches)
    odd = (q == 1.0) | (q == 3.0)
    sn = c if odd else s
    cs = s if odd else c
    sn = -sn if q >= 2.0 else sn
    cs = -cs if (q == 1.0) | (q == 2.0) else cs
    bad = not (abs(x) <= 1.7976931348623157e308)  # nan and +-inf
    sn = math.nan if bad else sn
    cs = math.nan if bad else cs
    return sn, cs


@njit(**_JIT)
def fsin(x):
    """``sin x`` (module docstring)."""
    return fsincos(x)[0]


@njit(**_JIT)
def fcos(x):
    """``cos x`` (module docstring)."""
    return fsincos(x)[1]


@njit(**_JIT)
def fcos_scalar(x):
    """:func:`fcos` for scalar code: the same operations on the quadrant's polynomial only,
    chosen by a branch (the selects of :func:`fsincos` evaluate both), so the same bits."""
    if not (abs(x) <= 1.7976931348623157e308):  # nan and +-inf
        return math.nan
    r, y, q = _reduce(x)
    if q == 0.0:
        return _kcos(r, y)
    if q == 1.0:
        return -_ksin(r, y)
    if q == 2.0:
        return -_kcos(r, y)
    return _ksin(r, y)

