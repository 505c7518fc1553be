"""NumPy's standard normal drawn from a ``numpy.random.Generator`` inside compiled code
(private).

A vector env resets its rows from one generator per row.  Calling
``Generator.standard_normal`` once per row costs microseconds of Python each, which is most of
a noisy reset when thousands of rows end their episodes every few steps.  NumPy exposes every
bit generator's C interface (``BitGenerator.ctypes``: the state's address and the functions
``next_uint64`` and ``next_double``); :func:`normals_into` calls those functions from a
compiled loop and runs NumPy's ziggurat (``random_standard_normal`` of NumPy's
``distributions.c``, with NumPy's tables as numba carries them) on their output.  It draws from
the generator itself, so the generator's state advances exactly as
``rng.standard_normal(out=...)`` would advance it, and the values are the same bits
(``tests/test_bitgen.py``; :func:`available` checks it once per process and the callers fall
back to NumPy when it fails or when numba's JIT is disabled).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core.extending import intrinsic

try:  # NumPy's ziggurat tables, as numba's own Generator support carries them
    from numba.np.random._constants import (
        fi_double,
        ki_double,
        wi_double,
        ziggurat_nor_inv_r,
        ziggurat_nor_r,
    )
except ImportError:  # pragma: no cover - a numba without them: the NumPy path
    fi_double = ki_double = wi_double = None
    ziggurat_nor_inv_r = ziggurat_nor_r = 0.0

_JIT = dict(cache=True, nogil=True, error_model="numpy")

N_ADDR = 3
"""Addresses per generator (:func:`addresses`): ``next_uint64``, ``next_double``, the state."""


@intrinsic
def _next_uint64(typingctx, fn, state):
    """``fn(state)`` for the C function ``uint64_t fn(void *)`` at the address ``fn``."""
    if not (isinstance(fn, types.Integer) and isinstance(state, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        void_p = ir.IntType(8).as_pointer()
        f = builder.inttoptr(args[0], ir.FunctionType(ir.IntType(64), [void_p]).as_pointer())
        return builder.call(f, [builder.inttoptr(args[1], void_p)])

    return types.uint64(fn, state), codegen


@intrinsic
def _next_double(typingctx, fn, state):
    """``fn(state)`` for the C function ``double fn(void *)`` at the address ``fn``."""
    if not (isinstance(fn, types.Integer) and isinstance(state, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        void_p = ir.IntType(8).as_pointer()
        f = builder.inttoptr(args[0], ir.FunctionType(ir.DoubleType(), [void_p]).as_pointer())
        return builder.call(f, [builder.inttoptr(args[1], void_p)])

    return types.float64(fn, state), codegen


@njit(**_JIT)
def standard_normal(fu, fd, st):
    """One draw of NumPy's ``random_standard_normal`` from the bit generator whose
    ``next_uint64``, ``next_double`` and state are at ``fu``, ``fd``, ``st``."""
    while True:
        r = _next_uint64(fu, st)
        idx = np.int64(r & np.uint64(0xFF))
        r = r >> np.uint64(8)
        sign = r & np.uint64(1)
        rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
        x = float(rabs) * wi_double[idx]
        if sign != np.uint64(0):
            x = -x
        if rabs < ki_double[idx]:
            return x
        if idx == 0:
            while True:
                xx = -ziggurat_nor_inv_r * np.log1p(-_next_double(fd, st))
                yy = -np.log1p(-_next_double(fd, st))
                if yy + yy > xx * xx:
                    if ((rabs >> np.uint64(8)) & np.uint64(1)) != np.uint64(0):
                        return -(ziggurat_nor_r + xx)
                    return ziggurat_nor_r + xx
        elif ((fi_double[idx - 1] - fi_double[idx]) * _next_double(fd, st)
              + fi_double[idx]) < math.exp(-0.5 * x * x):
            return x


@njit(**_JIT)
def normals_into(addr, out):
    """``out[j, :]`` (C order) from the generator of row ``j`` of ``addr``
    (:func:`addresses`), as ``Generator.standard_normal(out=out[j])`` fills it."""
    for j in range(out.shape[0]):
        fu, fd, st = addr[j, 0], addr[j, 1], addr[j, 2]
        for q in range(out.shape[1]):
            out[j, q] = standard_normal(fu, fd, st)


def addresses(rng: np.random.Generator, out: np.ndarray) -> None:
    """The C interface of ``rng``'s bit generator into ``out`` (``N_ADDR`` int64): the
    addresses of ``next_uint64``, ``next_double`` and the state.  Valid while ``rng`` lives."""
    c = rng.bit_generator.ctypes
    out[0] = ctypes.cast(c.next_uint64, ctypes.c_void_p).value
    out[1] = ctypes.cast(c.next_double, ctypes.c_void_p).value
    out[2] = c.state_address


_AVAILABLE: bool | None = None


def available() -> bool:
    """Whether :func:`normals_into` can be used here: numba's JIT on, NumPy's tables found,
    and a check draw (several seeds and generators, the ziggurat's rare branches included)
    equal to NumPy's, bit for bit, leaving each generator in NumPy's state.  Checked once per
    process."""
    global _AVAILABLE
    if _AVAILABLE is None:
        _AVAILABLE = _check()
    return _AVAILABLE


def _check() -> bool:
    if config.DISABLE_JIT or wi_double is None:
        return False
    try:
        gens = [np.random.default_rng(s) for s in (0, 1, 12345)]
        gens.append(np.random.Generator(np.random.MT19937(7)))
        addr = np.empty((len(gens), N_ADDR), dtype=np.int64)
        for j, g in enumerate(gens):
            addresses(g, addr[j])
        got = np.empty((len(gens), 4096))
        normals_into(addr, got)
        for j, s in enumerate((0, 1, 12345)):
            ref = np.random.default_rng(s)
            if not (np.array_equal(got[j], ref.standard_normal(4096))
                    and gens[j].bit_generator.state == ref.bit_generator.state):
                return False
        ref = np.random.Generator(np.random.MT19937(7))
        return bool(np.array_equal(got[3], ref.standard_normal(4096))
                    and gens[3].random() == ref.random())
    except Exception:  # pragma: no cover - any failure: the NumPy path
        return False
