"""The right-hand side of eq. (1) and the RK4 substep in lockstep lanes (private).

:func:`rhs` is the one implementation of the dynamics: the scalar kernel
(:func:`quadsmc_gym._kernel.derivative` and its RK4 loop) calls it on one row, and
:func:`rk4_lanes` on :data:`LANES` rows at once, stored structure-of-arrays (lane ``l`` of
quantity ``q`` at ``q * LANES + l``) so that LLVM vectorises the loop over the lanes.  Both
perform the same IEEE operations in the same order (the cosines are
:func:`quadsmc_gym._trig.fcos`, not the C library's, which would stop the vectoriser), so a
row's trajectory does not depend on the batch it is stepped in, bit for bit.
"""

from __future__ import annotations

from numba import njit

from ._trig import fcos, fcos_scalar

_JIT = dict(cache=True, nogil=True, error_model="numpy")

LANES = 16
"""Rows integrated in lockstep by :func:`rk4_lanes` (LLVM vectorises the loop over the lanes
from 16 on; with fewer it emits scalar code)."""

# quantities of the lane buffer (each LANES floats): state, held input, model constants
L_Z = 0  # 12: the state
L_U = 12  # 6: the held virtual input
L_MASS, L_IXX, L_IYY, L_IZZ, L_JR = 18, 19, 20, 21, 22
L_KFD = 23  # 3
L_KFA = 26  # 3
L_ARM, L_CD, L_G, L_OMEGA_BAR, L_ODD, L_DT = 29, 30, 31, 32, 33, 34
N_LANE_ROWS = 35
"""Quantities of the lane buffer of :func:`rk4_lanes` (``N_LANE_ROWS * LANES`` floats)."""


def _rhs_with(cos):
    """:func:`rhs` with the cosine ``cos``."""

    def rhs(z, u, delta, c, odd):
        """Eq. (1): the derivative of the state ``z`` (a 12-tuple) under the input ``u`` and the
        disturbance ``delta`` (6-tuples), model constants ``c = (M, I_xx, I_yy, I_zz, J_r,
        K_fd (3), K_fa (3), l, C_D, g, Omega_bar)``; ``odd``: the friction ``(K_fa w) |w|``
        instead of the printed ``(K_fa w) w``.  Returns a 12-tuple."""
        z0, z1, z2, z3, z4, z5, z6, z7, z8, z9, z10, z11 = z
        u0, u1, u2, u3, u4, u5 = u
        d0, d1, d2, d3, d4, d5 = delta
        m, ixx, iyy, izz, jr, kfd0, kfd1, kfd2, kfa0, kfa1, kfa2, arm, cd, g, ob = c
        # the friction's second factor: w or |w| (a select, not a branch)
        f7 = abs(z7) if odd else z7
        f9 = abs(z9) if odd else z9
        f11 = abs(z11) if odd else z11
        o1 = (-kfd0 * z1 + u2 * u0) / m + d0
        o3 = (-kfd1 * z3 + u2 * u1) / m + d1
        o5 = (-kfd2 * z5 + cos(z6) * cos(z8) * u2) / m - g + d2
        o7 = ((iyy - izz) * z11 * z9 - kfa0 * z7 * f7 - jr * ob * z9 + arm * u3) / ixx + d3
        o9 = ((izz - ixx) * z11 * z7 - kfa1 * z9 * f9 + jr * ob * z7 + arm * u4) / iyy + d4
        o11 = ((ixx - iyy) * z7 * z9 - kfa2 * z11 * f11 + cd * u5) / izz + d5
        return z1, o1, z3, o3, z5, o5, z7, o7, z9, o9, z11, o11

    return njit(inline="always", **_JIT)(rhs)


rhs = _rhs_with(fcos)
rhs_scalar = _rhs_with(fcos_scalar)
"""``rhs`` is the lanes' (branch-free cosine, vectorised); ``rhs_scalar`` the scalar code's
(:func:`quadsmc_gym._trig.fcos_scalar`): the same bits."""


@njit(inline="always", **_JIT)
def _axpy(z, h, k):
    """``z + h k`` of two 12-tuples (the RK4 stage state)."""
    return (z[0] + h * k[0], z[1] + h * k[1], z[2] + h * k[2], z[3] + h * k[3],
            z[4] + h * k[4], z[5] + h * k[5], z[6] + h * k[6], z[7] + h * k[7],
            z[8] + h * k[8], z[9] + h * k[9], z[10] + h * k[10], z[11] + h * k[11])


@njit(inline="always", **_JIT)
def _combine(z, w, k1, k2, k3, k4):
    """``z + w (k1 + 2 k2 + 2 k3 + k4)`` of 12-tuples (the RK4 update)."""
    return (
        z[0] + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        z[1] + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        z[2] + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        z[3] + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        z[4] + w * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        z[5] + w * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
        z[6] + w * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
        z[7] + w * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
        z[8] + w * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
        z[9] + w * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9]),
        z[10] + w * (k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10]),
        z[11] + w * (k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11]),
    )


def _substep_with(f):
    """:func:`substep` on the right-hand side ``f``."""

    def substep(z, u, dn, dm, de, c, odd, dt):
        """One classical RK4 step of ``dt`` from the state ``z`` (12-tuple) with the input ``u``
        held and the disturbance ``dn``, ``dm``, ``de`` at the start, the midpoint (stages k2 and
        k3) and the end (k4).  Returns the new state (12-tuple)."""
        half = 0.5 * dt
        k1 = f(z, u, dn, c, odd)
        k2 = f(_axpy(z, half, k1), u, dm, c, odd)
        k3 = f(_axpy(z, half, k2), u, dm, c, odd)
        k4 = f(_axpy(z, dt, k3), u, de, c, odd)
        return _combine(z, dt / 6.0, k1, k2, k3, k4)

    return njit(inline="always", **_JIT)(substep)


substep = _substep_with(rhs)
substep_scalar = _substep_with(rhs_scalar)
"""``substep`` is the lanes' RK4 step, ``substep_scalar`` the scalar code's: the same bits."""


@njit(inline="always", **_JIT)
def _six(g, o):
    """``g[o + i * LANES]`` for ``i = 0..5`` (one lane of six quantities)."""
    return (g[o], g[o + LANES], g[o + 2 * LANES], g[o + 3 * LANES], g[o + 4 * LANES],
            g[o + 5 * LANES])


@njit(**_JIT)
def rk4_lanes(s, grid, n_sub):
    """Advance the :data:`LANES` states of the lane buffer ``s`` (``N_LANE_ROWS * LANES``
    floats, quantities ``L_*``) by ``n_sub`` RK4 steps of each lane's ``dt`` with its input
    held, in place.  ``grid`` holds each lane's disturbance at the ``2 n_sub + 1`` times
    ``t0, t0 + dt/2, t0 + dt, ...``: time ``m``, axis ``i``, lane ``l`` at
    ``(6 m + i) * LANES + l``.  Each lane gives the bits of :func:`substep` on its row."""
    for j in range(n_sub):
        gn = 12 * j * LANES
        gm = gn + 6 * LANES
        ge = gm + 6 * LANES
        for ln in range(LANES):
            c = (s[L_MASS * LANES + ln], s[L_IXX * LANES + ln], s[L_IYY * LANES + ln],
                 s[L_IZZ * LANES + ln], s[L_JR * LANES + ln], s[L_KFD * LANES + ln],
                 s[(L_KFD + 1) * LANES + ln], s[(L_KFD + 2) * LANES + ln],
                 s[L_KFA * LANES + ln], s[(L_KFA + 1) * LANES + ln],
                 s[(L_KFA + 2) * LANES + ln], s[L_ARM * LANES + ln], s[L_CD * LANES + ln],
                 s[L_G * LANES + ln], s[L_OMEGA_BAR * LANES + ln])
            odd = s[L_ODD * LANES + ln] != 0.0
            dt = s[L_DT * LANES + ln]
            u = _six(s, L_U * LANES + ln)
            z = (s[ln], s[LANES + ln], s[2 * LANES + ln], s[3 * LANES + ln], s[4 * LANES + ln],
                 s[5 * LANES + ln], s[6 * LANES + ln], s[7 * LANES + ln], s[8 * LANES + ln],
                 s[9 * LANES + ln], s[10 * LANES + ln], s[11 * LANES + ln])
            zn = substep(z, u, _six(grid, gn + ln), _six(grid, gm + ln), _six(grid, ge + ln),
                         c, odd, dt)
            s[ln] = zn[0]
            s[LANES + ln] = zn[1]
            s[2 * LANES + ln] = zn[2]
            s[3 * LANES + ln] = zn[3]
            s[4 * LANES + ln] = zn[4]
            s[5 * LANES + ln] = zn[5]
            s[6 * LANES + ln] = zn[6]
            s[7 * LANES + ln] = zn[7]
            s[8 * LANES + ln] = zn[8]
            s[9 * LANES + ln] = zn[9]
            s[10 * LANES + ln] = zn[10]
            s[11 * LANES + ln] = zn[11]
