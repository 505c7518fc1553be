"""The compiled hot loop: dynamics eq. (1)/(6), references, disturbances, RK4 with
zero-order hold, observation, reward and termination -- written once, batch-first.

Every function here is a numba ``njit`` function with ``cache=True``; all of them can also be
called from Python (the reference and disturbance classes do, so there is one
implementation of every formula).  A single env is a batch of one; the vector env passes
``N`` rows.  Layouts of the flat vectors are in :mod:`quadsmc_gym._layout`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ._lanes import (
    L_ARM,
    L_CD,
    L_DT,
    L_G,
    L_IXX,
    L_IYY,
    L_IZZ,
    L_JR,
    L_KFA,
    L_KFD,
    L_MASS,
    L_ODD,
    L_OMEGA_BAR,
    L_U,
    LANES,
    N_LANE_ROWS,
    rhs_scalar,
    rk4_lanes,
    substep_scalar,
)
from ._layout import (
    C_AHOVER,
    C_CTRL_DT,
    C_DIST,
    C_LIFT,
    C_LIM_INT,
    C_LIM_POS,
    C_LIM_RATE,
    C_LIM_TILT,
    C_LIM_VEL,
    C_NSUB,
    C_OBS_HIGH,
    C_OMEGA_BAR,
    C_PARAMS,
    C_REF_AT,
    C_ROTOR_MODE,
    C_SATURATE,
    C_SIM_DT,
    C_UHALF,
    C_UHI,
    C_ULO,
    C_UTRIM,
    C_WERR,
    C_WMAX,
    C_WMIN,
    C_WU,
    D_A,
    D_B,
    D_HI,
    D_INSIDE,
    D_LO,
    D_P,
    D_T_OFF,
    D_T_ON,
    D_TYPE,
    DT_CONST,
    DT_GUST,
    DT_HARMONIC,
    DT_NOISE,
    DT_RAMP,
    DT_SAMPLED,
    DT_SQUARE,
    DT_TABLE,
    N_DROW,
    N_OBS,
    N_OUT,
    N_ROTORS,
    N_RROW,
    N_STATE,
    O_DDREF,
    O_DIST,
    O_DREF,
    O_ERR,
    O_NSAT,
    O_OBS,
    O_REF,
    O_REWARD,
    O_ROTOR,
    O_STATUS,
    O_U,
    P_ARM,
    P_CD,
    P_G,
    P_INERTIA,
    P_JR,
    P_KFA,
    P_KFD,
    P_MASS,
    P_ODD_FRICTION,
    P_SPIN_FLIP,
    R_A,
    R_HI,
    R_LO,
    R_P,
    R_SHARE,
    R_TYPE,
    RT_CONST,
    RT_POLY,
    RT_PPOLY,
    RT_SAMPLED,
    RT_SINUSOID,
    RT_SMOOTHSTEP,
)
from ._trig import fcos, fsin, fsincos

_JIT = dict(cache=True, nogil=True, error_model="numpy")



# =============================================================================================
# Dynamics, eq. (1) (equivalently eq. (6) with the rho/q coefficients of eq. (3))
# =============================================================================================
@njit(inline="always", **_JIT)
def _constants(p, omega_bar):
    """The model constants of :func:`quadsmc_gym._lanes.rhs` from the parameter vector."""
    return (p[P_MASS], p[P_INERTIA], p[P_INERTIA + 1], p[P_INERTIA + 2], p[P_JR], p[P_KFD],
            p[P_KFD + 1], p[P_KFD + 2], p[P_KFA], p[P_KFA + 1], p[P_KFA + 2], p[P_ARM],
            p[P_CD], p[P_G], omega_bar)


@njit(inline="always", **_JIT)
def _derivative_rhs(z, u, delta, omega_bar, p, out, odd):
    """:func:`quadsmc_gym._lanes.rhs` on arrays: ``out = f(z, u, delta)``."""
    k = rhs_scalar((z[0], z[1], z[2], z[3], z[4], z[5], z[6], z[7], z[8], z[9], z[10], z[11]),
            (u[0], u[1], u[2], u[3], u[4], u[5]),
            (delta[0], delta[1], delta[2], delta[3], delta[4], delta[5]),
            _constants(p, omega_bar), odd)
    out[0] = k[0]
    out[1] = k[1]
    out[2] = k[2]
    out[3] = k[3]
    out[4] = k[4]
    out[5] = k[5]
    out[6] = k[6]
    out[7] = k[7]
    out[8] = k[8]
    out[9] = k[9]
    out[10] = k[10]
    out[11] = k[11]


@njit(**_JIT)
def _derivative_printed(z, u, delta, omega_bar, p, out):
    """:func:`derivative` with the printed friction ``(K_fa w) w`` (no flag read)."""
    _derivative_rhs(z, u, delta, omega_bar, p, out, False)


@njit(**_JIT)
def _derivative_odd(z, u, delta, omega_bar, p, out):
    """:func:`derivative` with the odd friction ``(K_fa w) |w|`` (no flag read)."""
    _derivative_rhs(z, u, delta, omega_bar, p, out, True)


@njit(**_JIT)
def _derivative(z, u, delta, omega_bar, p, out, odd):
    """:func:`derivative` with the friction form as a scalar flag ``odd`` (one branch per
    call to one of two straight-line bodies)."""
    if odd:
        _derivative_odd(z, u, delta, omega_bar, p, out)
    else:
        _derivative_printed(z, u, delta, omega_bar, p, out)


@njit(**_JIT)
def derivative(z, u, delta, omega_bar, p, out):
    """Right-hand side of eq. (6): ``out = f(z, u, Delta)``, state in the paper's order.

    ``x'' = (-K_fd,x x' + u_z u_x)/M + Delta_x`` (eq. (1); eq. (4)/(6) misprint ``u_x/M u_x``).
    The rotational friction is ``-K_fa w^2`` as printed or ``-K_fa w |w|`` if the parameter
    vector's odd-friction flag is set (``QuadParams.friction``; the product is formed as
    ``(K_fa w) w`` or ``(K_fa w) |w|``).  ``omega_bar`` enters the gyroscopic terms as given
    (the spin convention is applied by the caller, :func:`gyro_speed`).
    """
    _derivative(z, u, delta, omega_bar, p, out, p[P_ODD_FRICTION] != 0.0)


@njit(**_JIT)
def derivative_batch(z, u, delta, omega_bar, p):
    """Batch-first ``(N, 12)`` version of :func:`derivative` (for tests and analysis)."""
    n = z.shape[0]
    out = np.empty((n, N_STATE))
    for i in range(n):
        derivative(z[i], u[i], delta[i], omega_bar[i], p, out[i])
    return out


# =============================================================================================
# Disturbances: a sum of terms A_i s(t), each active on (or outside) a window [t_on, t_off)
# =============================================================================================
@njit(**_JIT)
def _search(x, d, o, n):
    """Index ``j`` in ``[0, n-2]`` with ``d[o+j] <= x < d[o+j+1]`` (``d[o:o+n]`` increasing,
    ``d[o] <= x < d[o+n-1]``)."""
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if d[o + mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(**_JIT)
def _interp(x, d, ot, n, ov):
    """``np.interp(x, d[ot:ot+n], d[ov:ov+n])`` (held at the end values outside)."""
    if not x > d[ot]:
        return d[ov]
    if not x < d[ot + n - 1]:
        return d[ov + n - 1]
    j = _search(x, d, ot, n)
    slope = (d[ov + j + 1] - d[ov + j]) / (d[ot + j + 1] - d[ot + j])
    return slope * (x - d[ot + j]) + d[ov + j]


@njit(**_JIT)
def disturbance(t, d, out):
    """Matched disturbance ``Delta(t)`` (6 axes) from the disturbance block ``d`` (a term
    table, :mod:`quadsmc_gym._layout`): ``Delta_i = sum over active rows of A_i s(t)``, rows
    summed in order (:func:`disturbance_rows` of every row)."""
    disturbance_rows(t, d, 0, int(d[0]), out, False)


@njit(inline="always", **_JIT)
def disturbance_rows(t, d, r0, r1, out, seeded):
    """The sum of the rows ``r0:r1`` of :func:`disturbance` into ``out``, added to the sums
    already in ``out`` if ``seeded`` (those of the rows ``0:r0``: the result has the bits of
    all rows ``0:r1``), else from 0.

    The six sums are kept in registers and every row adds to all six (a row's amplitudes and
    offsets are 0 outside its axes ``lo .. hi``, and adding ``+0`` changes no sum)."""
    if seeded:
        o0, o1, o2, o3, o4, o5 = out[0], out[1], out[2], out[3], out[4], out[5]
    else:
        o0 = o1 = o2 = o3 = o4 = o5 = 0.0
    for r in range(r0, r1):
        b = 1 + r * N_DROW
        inside = t >= d[b + D_T_ON] and t < d[b + D_T_OFF]
        if inside != (d[b + D_INSIDE] != 0.0):
            continue
        typ = int(d[b + D_TYPE])
        p = b + D_P
        a = b + D_A
        if typ == DT_CONST:
            o0 += d[a]
            o1 += d[a + 1]
            o2 += d[a + 2]
            o3 += d[a + 3]
            o4 += d[a + 4]
            o5 += d[a + 5]
            continue
        if typ == DT_HARMONIC:
            arg = d[p] * t + d[p + 1]
            s = math.sin(arg)
            o = b + D_B
            o0 += d[o] + d[a] * s
            o1 += d[o + 1] + d[a + 1] * s
            o2 += d[o + 2] + d[a + 2] * s
            o3 += d[o + 3] + d[a + 3] * s
            o4 += d[o + 4] + d[a + 4] * s
            o5 += d[o + 5] + d[a + 5] * s
            continue
        if typ == DT_SQUARE:  # period, duty, t0, low
            x = (t - d[p + 2]) / d[p]
            s = 1.0 if x - math.floor(x) < d[p + 1] else d[p + 3]
        elif typ == DT_RAMP:  # t_start, t_hold
            s = 0.0 if t < d[p] else min(t, d[p + 1]) - d[p]
        elif typ == DT_GUST:  # t0, 2 pi / T, t0 + T
            if t >= d[p] and t < d[p + 2]:
                arg = d[p + 1] * (t - d[p])
                s = 0.5 * (1.0 - math.cos(arg))
            else:
                s = 0.0
        elif typ == DT_TABLE or typ == DT_NOISE:
            if typ == DT_TABLE:  # times offset, n, values offset, columns (1, or 6 per axis)
                ot = int(d[p])
                nt = int(d[p + 1])
                o = int(d[p + 2])
                if d[p + 3] == 1.0:
                    s = _interp(t, d, ot, nt, o)
                    o0 += d[a] * s
                    o1 += d[a + 1] * s
                    o2 += d[a + 2] * s
                    o3 += d[a + 3] * s
                    o4 += d[a + 4] * s
                    o5 += d[a + 5] * s
                    continue
                # (n, 6) row-major values: one search for all axes
                if not t > d[ot]:
                    j, f = 0, 0.0
                elif not t < d[ot + nt - 1]:
                    j, f = nt - 2, 1.0
                else:
                    j = _search(t, d, ot, nt)
                    f = (t - d[ot + j]) / (d[ot + j + 1] - d[ot + j])
            else:  # noise: samples offset ((n, 6) row-major), n, 1 / dt
                o = int(d[p])
                m = int(d[p + 1])
                u = t * d[p + 2]
                if not u > 0.0:
                    j, f = 0, 0.0
                elif u >= m - 1:
                    j, f = m - 2, 1.0
                else:
                    j = int(math.floor(u))
                    f = u - j
            k = o + 6 * j  # A_i (v0_i + f (v1_i - v0_i))
            o0 += d[a] * (d[k] + f * (d[k + 6] - d[k]))
            o1 += d[a + 1] * (d[k + 1] + f * (d[k + 7] - d[k + 1]))
            o2 += d[a + 2] * (d[k + 2] + f * (d[k + 8] - d[k + 2]))
            o3 += d[a + 3] * (d[k + 3] + f * (d[k + 9] - d[k + 3]))
            o4 += d[a + 4] * (d[k + 4] + f * (d[k + 10] - d[k + 4]))
            o5 += d[a + 5] * (d[k + 5] + f * (d[k + 11] - d[k + 5]))
            continue
        elif typ == DT_SAMPLED:  # values offset, m, first time, 1 / spacing: nearest sample
            m = int(d[p + 1])
            j = int(math.floor((t - d[p + 2]) * d[p + 3] + 0.5))
            j = min(max(j, 0), m - 1)
            o = int(d[p]) + 6 * j
            o0 += d[o]
            o1 += d[o + 1]
            o2 += d[o + 2]
            o3 += d[o + 3]
            o4 += d[o + 4]
            o5 += d[o + 5]
            continue
        else:
            s = math.nan
        o0 += d[a] * s
        o1 += d[a + 1] * s
        o2 += d[a + 2] * s
        o3 += d[a + 3] * s
        o4 += d[a + 4] * s
        o5 += d[a + 5] * s
    out[0] = o0
    out[1] = o1
    out[2] = o2
    out[3] = o3
    out[4] = o4
    out[5] = o5


GRID_MIN_ROWS = 3
"""Rows of a disturbance block from which :func:`rk4_hold` fills the step's grid of ``Delta``
(:func:`disturbance_grid`) instead of evaluating the whole block at each RK4 time."""

FAST_TRIG_MIN_ROWS = 7
"""Rows of a disturbance block from which the grid takes the sines and cosines of its harmonic
and 1-cosine gust rows from :mod:`quadsmc_gym._trig` (branch-free, vectorised over the step's
times; within 2 ulp of the C library's) instead of ``math.sin`` / ``math.cos``, or rotates one
``sin`` / ``cos`` at the step's first time by the row's step table if the block has one for the
step's ``dt`` and ``n_sub`` (:meth:`quadsmc_gym.disturbances.Disturbance.pack`); the direct
evaluation (:func:`disturbance`, one time) keeps the C library's.  Fewer rows -- every named
scenario -- are evaluated on the grid with the C library's values, so that the grid equals the
direct evaluation and their trajectories stay what they were, bit for bit."""

_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U6 = np.uint64(6)


@njit(**_JIT)
def grid_block(d):
    """Whether :func:`rk4_hold` fills the grid of the block ``d`` (at least
    :data:`GRID_MIN_ROWS` rows)."""
    return int(d[0]) >= GRID_MIN_ROWS


@njit(**_JIT)
def fast_trig(d):
    """Whether the block ``d`` takes its sines and cosines from :mod:`quadsmc_gym._trig` (at
    least :data:`FAST_TRIG_MIN_ROWS` rows)."""
    return int(d[0]) >= FAST_TRIG_MIN_ROWS


@njit(**_JIT)
def disturbance_grid(t0, dt, n_sub, d, grid):
    """``Delta`` at the RK4 times of one control step into ``grid`` ``(2 n_sub + 1, 6)``: row
    ``m`` at ``t_m``, ``t_{2j} = t0 + j dt`` (the nodes) and ``t_{2j+1} = t_{2j} + dt/2`` (the
    midpoints), computed as :func:`rk4_hold` computes them.

    Row-outer: each row of the block is tested against its window once (the times increase,
    so the times inside the window are an index interval) and dispatched on its type once; a
    loop of its type over that interval fills its shape (branch-free, so that it vectorises; a
    table by runs of one segment) and one loop per axis adds it.  The expressions, the order of
    the rows are those of :func:`disturbance`: the grid equals the direct evaluation at each
    ``t_m`` bit for bit, except for the sines and cosines of blocks of
    :data:`FAST_TRIG_MIN_ROWS` rows or more (about ``1e-16``; with step tables ``1e-15``)."""
    grid[:, :] = _grid_into(t0, dt, n_sub, d, np.empty(_grid_floats(int(d[0]), n_sub)),
                            np.int64(0), int(d[0]), np.bool_(False))


@njit(inline="always", **_JIT)
def _time(t0, dt, half, m):
    """The RK4 time ``t_m`` of :func:`disturbance_grid`, by the expressions of :func:`_rk4`."""
    t = t0 + (m // 2) * dt
    if m % 2 == 1:
        t = t + half
    return t


@njit(inline="always", **_JIT)
def _first_at(x, t0, dt, half, m_all):
    """The first ``m`` with ``t_m >= x`` (``m_all`` if none; the ``t_m`` increase)."""
    if t0 >= x:
        return 0
    if not _time(t0, dt, half, m_all - 1) >= x:
        return m_all
    m = 1
    while not _time(t0, dt, half, m) >= x:
        m += 1
    return m


@njit(inline="always", **_JIT)
def _first_after(x, t0, dt, half, m_all):
    """The first ``m`` with ``t_m > x`` (``m_all`` if none)."""
    if t0 > x:
        return 0
    if not _time(t0, dt, half, m_all - 1) > x:
        return m_all
    m = 1
    while not _time(t0, dt, half, m) > x:
        m += 1
    return m


_SHAPE, _OFFSET_SHAPE, _SEGMENTS, _DONE = 1, 2, 3, 4
"""How :func:`_grid_into` adds a row's span: ``A_i s_m``, ``b_i + A_i s_m`` (a harmonic),
``A_i (v_{j,i} + f_m (v_{j+1,i} - v_{j,i}))`` (noise, per-axis tables), or already added."""


@njit(**_JIT)
def _grid_floats(n, n_sub):
    """Floats of scratch of :func:`_grid_into` (for a block of any number ``n`` of rows): the
    grid ``(m_all, 6)``, its transpose, the times and one row's shape and segments (``m_all = 2
    n_sub + 1``)."""
    return 15 * (2 * n_sub + 1)


@njit(**_JIT)
def _grid_need(d, n_sub):
    """:func:`_grid_floats` of the block ``d`` if :func:`rk4_hold` evaluates it on the grid,
    else 0."""
    return _grid_floats(int(d[0]), n_sub) if grid_block(d) else 0


@njit(**_JIT)
def _grid_into(t0, dt, n_sub, d, buf, r0, r1, seeded):
    """:func:`disturbance_grid` of the rows ``r0:r1`` of the block ``d`` into the scratch
    ``buf`` (:func:`_grid_floats` floats); returns the grid, a ``(2 n_sub + 1, 6)`` view of
    ``buf``.  ``seeded``: added to the sums already in ``buf`` (axis-major at ``6 m_all``: the
    grid of the rows ``0:r0``, so that the result has the bits of all rows ``0:r1``), else
    from 0.  The sines and cosines are those of the whole block (its number of rows, not
    ``r1 - r0``).

    One function without array views, addressing ``buf`` by unsigned offsets (no reference
    counting and no index wrap-around in the loops, so that the loops over the times
    vectorise): the sums by axis ``(6, m_all)`` at ``6 m_all``, the times at ``12 m_all``, one
    row's shape and table segments at ``13 m_all`` and ``14 m_all``; the sums are transposed
    into the grid at 0 at the end."""
    half = 0.5 * dt
    m_all = 2 * n_sub + 1
    um = np.uint64(m_all)
    n = int(d[0])
    fast = n >= FAST_TRIG_MIN_ROWS
    ga = _U6 * um  # the sums, axis-major
    tv = ga + _U6 * um  # the times
    sv = tv + um  # the row's shape values (or segment fractions)
    jv = sv + um  # the row's segments
    if not seeded:
        for q in range(ga, tv):
            buf[q] = 0.0
    for m in range(m_all):
        buf[tv + np.uint64(m)] = _time(t0, dt, half, m)
    for r in range(r0, r1):
        b = 1 + r * N_DROW
        ma = _first_at(d[b + D_T_ON], t0, dt, half, m_all)  # inside: ma <= m < mb
        mb = _first_at(d[b + D_T_OFF], t0, dt, half, m_all)
        inside = d[b + D_INSIDE] != 0.0
        typ = int(d[b + D_TYPE])
        lo = int(d[b + D_LO])
        hi = int(d[b + D_HI])
        p = b + D_P
        a = b + D_A
        for span in range(2):  # inside: [ma, mb); outside: [0, ma) and [mb, m_all)
            if inside:
                if span == 1:
                    break
                m0, m1 = ma, mb
            else:
                m0, m1 = (0, ma) if span == 0 else (mb, m_all)
            if m0 >= m1:
                continue
            u0 = np.uint64(m0)
            u1 = np.uint64(m1)
            how = _SHAPE
            o = 0  # the values of a segments row
            if typ == DT_CONST:
                for i in range(lo, hi):
                    ai = d[a + i]
                    g = ga + np.uint64(i) * um
                    for m in range(u0, u1):
                        buf[g + m] += ai
                how = _DONE
            elif typ == DT_HARMONIC:  # omega, phase (, step table offset, its dt, its n_sub)
                w = d[p]
                ph = d[p + 1]
                if fast and d[p + 2] > 0.0 and d[p + 3] == dt and d[p + 4] == n_sub:
                    # sin(w t_0 + ph + w (t_m - t_0)) from the table of cos / sin(w (t_m - t_0))
                    sn, cs = fsincos(w * t0 + ph)
                    oc = np.uint64(int(d[p + 2]))
                    os = oc + um
                    for m in range(u0, u1):
                        buf[sv + m] = sn * d[oc + m] + cs * d[os + m]
                elif fast:
                    for m in range(u0, u1):
                        buf[sv + m] = fsin(w * buf[tv + m] + ph)
                else:
                    for m in range(u0, u1):
                        buf[sv + m] = math.sin(w * buf[tv + m] + ph)
                how = _OFFSET_SHAPE
            elif typ == DT_SQUARE:  # period, duty, t0, low
                period = d[p]
                duty = d[p + 1]
                tq = d[p + 2]
                low = d[p + 3]
                for m in range(u0, u1):
                    x = (buf[tv + m] - tq) / period
                    buf[sv + m] = 1.0 if x - math.floor(x) < duty else low
            elif typ == DT_RAMP:  # t_start, t_hold
                start = d[p]
                hold = d[p + 1]
                for m in range(u0, u1):
                    t = buf[tv + m]
                    buf[sv + m] = 0.0 if t < start else min(t, hold) - start
            elif typ == DT_GUST:  # t0, 2 pi / T, t0 + T; 0 outside [t0, t0 + T)
                tg = d[p]
                w = d[p + 1]
                te = d[p + 2]
                if fast and d[p + 3] > 0.0 and d[p + 4] == dt and d[p + 5] == n_sub:
                    sn, cs = fsincos(w * (t0 - tg))  # and the step table, as a harmonic's
                    oc = np.uint64(int(d[p + 3]))
                    os = oc + um
                    for m in range(u0, u1):
                        t = buf[tv + m]
                        c = cs * d[oc + m] - sn * d[os + m]
                        buf[sv + m] = 0.5 * (1.0 - c) if (t >= tg) & (t < te) else 0.0
                elif fast:
                    for m in range(u0, u1):
                        t = buf[tv + m]
                        c = fcos(w * (t - tg))
                        buf[sv + m] = 0.5 * (1.0 - c) if (t >= tg) & (t < te) else 0.0
                else:
                    for m in range(u0, u1):
                        t = buf[tv + m]
                        if t >= tg and t < te:
                            buf[sv + m] = 0.5 * (1.0 - math.cos(w * (t - tg)))
                        else:
                            buf[sv + m] = 0.0
            elif typ == DT_TABLE:  # times offset, n, values offset, columns (1, or 6 per axis)
                ot = int(d[p])
                nt = int(d[p + 1])
                ov = int(d[p + 2])
                one = d[p + 3] == 1.0
                # held at the first value up to c0, at the last from c1 (np.interp)
                c0 = max(m0, _first_after(d[ot], t0, dt, half, m_all))
                c1 = max(c0, min(m1, _first_at(d[ot + nt - 1], t0, dt, half, m_all)))
                for m in range(u0, np.uint64(c0)):
                    buf[jv + m] = 0.0
                    buf[sv + m] = d[ov] if one else 0.0
                if c0 < c1:  # a forward walk over the segments from one search
                    x = buf[tv + np.uint64(c0)]
                    j = 0
                    k = nt - 1
                    while k - j > 1:
                        mid = (j + k) // 2
                        if d[ot + mid] <= x:
                            j = mid
                        else:
                            k = mid
                    s0 = np.uint64(c0)
                    uc1 = np.uint64(c1)
                    while s0 < uc1:  # by runs of times on one segment j
                        t_j = d[ot + j]
                        t_next = d[ot + j + 1]
                        s1 = s0 + _U1
                        while s1 < uc1 and buf[tv + s1] < t_next:
                            s1 += _U1
                        if one:
                            slope = (d[ov + j + 1] - d[ov + j]) / (t_next - t_j)
                            v_j = d[ov + j]
                            for m in range(s0, s1):
                                buf[sv + m] = slope * (buf[tv + m] - t_j) + v_j
                        else:
                            width = t_next - t_j
                            for m in range(s0, s1):
                                buf[jv + m] = j
                                buf[sv + m] = (buf[tv + m] - t_j) / width
                        s0 = s1
                        if s0 < uc1:
                            while d[ot + j + 1] <= buf[tv + s0]:
                                j += 1
                for m in range(np.uint64(c1), u1):
                    buf[jv + m] = nt - 2
                    buf[sv + m] = d[ov + nt - 1] if one else 1.0
                if not one:
                    how = _SEGMENTS
                    o = ov
            elif typ == DT_NOISE:  # samples offset ((n, 6) row-major), n, 1 / dt
                n_s = int(d[p + 1])
                last = n_s - 1
                inv = d[p + 2]
                for m in range(u0, u1):
                    u = buf[tv + m] * inv
                    j = math.floor(u)
                    below = not u > 0.0
                    above = u >= last
                    buf[jv + m] = 0.0 if below else (n_s - 2.0 if above else j)
                    buf[sv + m] = 0.0 if below else (1.0 if above else u - j)
                how = _SEGMENTS
                o = int(d[p])
            elif typ == DT_SAMPLED:  # values offset, m, first time, 1 / spacing: the nearest
                n_s = int(d[p + 1])
                for m in range(u0, u1):
                    j = int(math.floor((buf[tv + m] - d[p + 2]) * d[p + 3] + 0.5))
                    k = int(d[p]) + 6 * min(max(j, 0), n_s - 1)
                    for i in range(6):
                        buf[ga + np.uint64(i) * um + m] += d[k + i]
                how = _DONE
            else:
                for m in range(u0, u1):
                    buf[sv + m] = math.nan
            if how == _SHAPE:
                for i in range(lo, hi):
                    ai = d[a + i]
                    g = ga + np.uint64(i) * um
                    for m in range(u0, u1):
                        buf[g + m] += ai * buf[sv + m]
            elif how == _OFFSET_SHAPE:
                for i in range(lo, hi):
                    ai = d[a + i]
                    bi = d[b + D_B + i]
                    g = ga + np.uint64(i) * um
                    for m in range(u0, u1):
                        buf[g + m] += bi + ai * buf[sv + m]
            elif how == _SEGMENTS:  # by runs of one segment: v_j and v_{j+1} - v_j in registers
                s0 = u0
                while s0 < u1:
                    j_run = buf[jv + s0]
                    s1 = s0 + _U1
                    while s1 < u1 and buf[jv + s1] == j_run:
                        s1 += _U1
                    k = o + 6 * int(j_run)
                    for i in range(lo, hi):
                        ai = d[a + i]
                        v0 = d[k + i]
                        dv = d[k + 6 + i] - v0
                        g = ga + np.uint64(i) * um
                        for m in range(s0, s1):
                            buf[g + m] += ai * (v0 + buf[sv + m] * dv)
                    s0 = s1
    for m in range(um):  # the transpose into the grid
        for i in range(_U6):
            buf[_U6 * m + i] = buf[ga + i * um + m]
    return buf[: 6 * m_all].reshape((m_all, 6))


@njit(**_JIT)
def disturbance_series(t, d):
    """``Delta`` at each time of ``t`` (1-D array) -> ``(len(t), 6)``."""
    out = np.empty((t.shape[0], 6))
    for j in range(t.shape[0]):
        disturbance(t[j], d, out[j])
    return out


# =============================================================================================
# References: a sum of terms with analytic first and second derivatives
# =============================================================================================
@njit(**_JIT)
def _horner3(r, c, deg, tau):
    """``sum_k r[c+k] tau^k`` (k = 0..deg) and its first two derivatives in ``tau``."""
    v = r[c + deg]
    for k in range(deg - 1, -1, -1):
        v = v * tau + r[c + k]
    dv = 0.0
    if deg >= 1:
        dv = deg * r[c + deg]
        for k in range(deg - 1, 0, -1):
            dv = dv * tau + k * r[c + k]
    ddv = 0.0
    if deg >= 2:
        ddv = deg * (deg - 1) * r[c + deg]
        for k in range(deg - 1, 1, -1):
            ddv = ddv * tau + k * (k - 1) * r[c + k]
    return v, dv, ddv


@njit(**_JIT)
def reference(t, r, q, dq, ddq):
    """Desired ``q_d``, ``q_d'``, ``q_d''`` (6 axes each) at time ``t`` from the reference
    block ``r`` (a term table, :mod:`quadsmc_gym._layout`; maths in references.py)."""
    for i in range(6):
        q[i] = 0.0
        dq[i] = 0.0
        ddq[i] = 0.0
    n = int(r[0])
    sn = 0.0
    cs = 0.0
    for row in range(n):
        b = 1 + row * N_RROW
        typ = int(r[b + R_TYPE])
        lo = int(r[b + R_LO])
        hi = int(r[b + R_HI])
        p = b + R_P
        a = b + R_A
        if typ == RT_CONST:
            for i in range(lo, hi):
                q[i] += r[a + i]
        elif typ == RT_SINUSOID:
            # A (alpha sin(w t + c) + beta cos(w t + c)); params w, c, alpha, beta
            w = r[p]
            if r[b + R_SHARE] == 0.0:
                arg = w * t + r[p + 1]
                sn = math.sin(arg)
                cs = math.cos(arg)
            s0 = r[p + 2] * sn + r[p + 3] * cs
            s1 = r[p + 2] * cs - r[p + 3] * sn
            for i in range(lo, hi):
                amp = r[a + i]
                q[i] += amp * s0
                dq[i] += amp * w * s1
                ddq[i] += -amp * w * w * s0
        elif typ == RT_SMOOTHSTEP:
            # quintic 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t_start) / rise
            rise = r[p + 1]
            tau = (t - r[p]) / rise
            if tau <= 0.0:
                s, ds, dds = 0.0, 0.0, 0.0
            elif tau >= 1.0:
                s, ds, dds = 1.0, 0.0, 0.0
            else:
                s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
                ds = 30.0 * tau * tau * (1.0 - tau) ** 2 / rise
                dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (rise * rise)
            for i in range(lo, hi):
                amp = r[a + i]
                q[i] += amp * s
                dq[i] += amp * ds
                ddq[i] += amp * dds
        elif typ == RT_POLY or typ == RT_PPOLY:
            if typ == RT_POLY:  # t0, degree, c_0 .. c_5 in (t - t0)
                v, dv, ddv = _horner3(r, p + 2, int(r[p + 1]), t - r[p])
            else:  # breaks offset, pieces, coefficients offset, degree; held outside
                ob = int(r[p])
                m = int(r[p + 1])
                oc = int(r[p + 2])
                deg = int(r[p + 3])
                if not t > r[ob]:
                    v, dv, ddv = r[oc], 0.0, 0.0
                elif not t < r[ob + m]:
                    v, _, _ = _horner3(r, oc + (m - 1) * (deg + 1), deg,
                                       r[ob + m] - r[ob + m - 1])
                    dv, ddv = 0.0, 0.0
                else:
                    j = _search(t, r, ob, m + 1)
                    v, dv, ddv = _horner3(r, oc + j * (deg + 1), deg, t - r[ob + j])
            for i in range(lo, hi):
                amp = r[a + i]
                q[i] += amp * v
                dq[i] += amp * dv
                ddq[i] += amp * ddv
        elif typ == RT_SAMPLED:  # q, q', q'' (18 values) at the time of the next query
            o = int(r[p])
            for i in range(6):
                q[i] += r[o + i]
                dq[i] += r[o + 6 + i]
                ddq[i] += r[o + 12 + i]
        else:
            for i in range(6):
                q[i] = math.nan


@njit(**_JIT)
def reference_series(t, r):
    """``(q_d, q_d', q_d'')`` at each time of ``t`` -> three ``(len(t), 6)`` arrays."""
    n = t.shape[0]
    q = np.empty((n, 6))
    dq = np.empty((n, 6))
    ddq = np.empty((n, 6))
    for j in range(n):
        reference(t[j], r, q[j], dq[j], ddq[j])
    return q, dq, ddq


# =============================================================================================
# Rotor mode: the mixer eq. (2) and the thrust direction (docs/derivation.md, "Rotor mode")
# =============================================================================================
@njit(**_JIT)
def mix_rotor(w, kp, u):
    """Eq. (2) with ``K_p = kp``: fill ``u[2:6]`` from the rotor speeds ``w`` (4); return
    ``Omega_bar = w1 - w2 + w3 - w4``.

    ``u_z = K_p sum w_i^2``, ``u_phi = K_p (w3^2 - w1^2)``, ``u_theta = K_p (w4^2 - w2^2)``,
    ``u_psi = w1^2 - w2^2 + w3^2 - w4^2`` (the yaw drag factor ``d`` is the ``C_D`` of
    eq. (1), erratum M7).  ``u[0:2]`` (the thrust direction) depend on the state and are set
    by :func:`thrust_direction`.
    """
    w1 = w[0] * w[0]
    w2 = w[1] * w[1]
    w3 = w[2] * w[2]
    w4 = w[3] * w[3]
    u[2] = kp * (w1 + w2 + w3 + w4)
    u[3] = kp * (w3 - w1)
    u[4] = kp * (w4 - w2)
    u[5] = w1 - w2 + w3 - w4
    return w[0] - w[1] + w[2] - w[3]


@njit(**_JIT)
def gyro_speed(omega_bar, p):
    """The rotor speed sum of eq. (1)'s gyroscopic terms: ``omega_bar`` (the printed signs,
    rotors 1 and 3 about +z) or ``-omega_bar`` if the parameter vector ``p`` has the
    consistent-spin flag (rotors 1 and 3 about -z, as eq. (2)'s yaw torque implies)."""
    if p[P_SPIN_FLIP] != 0.0:
        return -omega_bar
    return omega_bar


@njit(**_JIT)
def thrust_direction(z, u):
    """``u_x = cos phi sin theta cos psi + sin phi sin psi``,
    ``u_y = cos phi sin theta sin psi - sin phi cos psi`` of the state ``z`` into ``u[0:2]``."""
    sphi, cphi = fsincos(z[6])
    sth = fsincos(z[8])[0]
    spsi, cpsi = fsincos(z[10])
    u[0] = cphi * sth * cpsi + sphi * spsi
    u[1] = cphi * sth * spsi - sphi * cpsi


# =============================================================================================
# RK4 over one control interval with zero-order hold of the input
# =============================================================================================
@njit(**_JIT)
def rk4_hold(z, u, t0, cfg, n_sub, dt, work, omega_bar):
    """Advance ``z`` in place by ``n_sub`` RK4 steps of ``dt`` with ``u`` held constant.

    The disturbance is evaluated once per distinct time: at the nodes ``t_j = t0 + j dt``
    (``j = 0..n_sub``; the end node of one substep is the start node of the next) and at the
    midpoints ``t_j + dt/2`` (shared by the stages k2 and k3), i.e. ``2 n_sub + 1``
    evaluations instead of ``3 n_sub``.  Node times are computed from ``j``, never
    accumulated.  A block of at least :data:`GRID_MIN_ROWS` rows is evaluated at all these
    times at once, row by row (:func:`disturbance_grid`), into the scratch rows 7.. of
    ``work`` if it has them (:func:`work_rows`), else into one allocation.  ``work`` is a
    ``(7 or more, 12)`` scratch array (k1..k4, stage state, the node and midpoint
    disturbances in row 5, the stage input in row 6).

    Rotor mode (``cfg`` flag): the held quantities are the rotor speeds, i.e. ``u_z .. u_psi``
    and ``omega_bar``; the thrust direction ``u_x, u_y`` is re-evaluated from each stage's
    state (:func:`thrust_direction`).  In virtual mode all six inputs are held.
    """
    _rk4_hold(z, u, t0, cfg, n_sub, dt, work, omega_bar, True)


@njit(**_JIT)
def _rk4_hold(z, u, t0, cfg, n_sub, dt, work, omega_bar, allow_grid):
    """:func:`rk4_hold`; ``allow_grid=False``: the disturbance evaluated at each time whatever
    the block (the reference of the tests)."""
    p = cfg[C_PARAMS:]
    d = cfg[C_DIST:]
    ob = omega_bar
    rotor = cfg[C_ROTOR_MODE] != 0.0
    us = work[6, 0:6]  # the input of the stage
    for i in range(6):
        us[i] = u[i]
    need = _grid_need(d, n_sub) if allow_grid else 0
    use_grid = need > 0
    grid = work  # (unused by the direct evaluation)
    if use_grid:
        if (work.shape[0] - 7) * N_STATE >= need:  # the caller's scratch rows (step_batch)
            buf = work[7:].reshape(-1)
        else:
            buf = np.empty(need)
        grid = _grid_into(t0, dt, n_sub, d, buf, np.int64(0), int(d[0]), np.bool_(False))
    if not rotor:
        _rk4_held(z, us, t0, p, d, grid, use_grid, n_sub, dt, work, ob,
                  p[P_ODD_FRICTION] != 0.0)
    elif p[P_ODD_FRICTION] != 0.0:
        _rk4_odd(z, us, t0, p, d, grid, use_grid, rotor, n_sub, dt, work, ob)
    else:
        _rk4(z, us, t0, p, d, grid, use_grid, rotor, n_sub, dt, work, ob)


@njit(**_JIT)
def _rk4_held(z, u, t0, p, d, grid, use_grid, n_sub, dt, work, ob, odd):
    """The RK4 loop of :func:`rk4_hold` in virtual mode (all six inputs held): each substep
    is :func:`quadsmc_gym._lanes.substep_scalar`, the operations of one lane of the lanes' loop
    (:func:`quadsmc_gym._lanes.rk4_lanes`), so a row has the same bits either way."""
    dn = work[5, 0:6]
    dm = work[5, 6:12]
    de = work[4, 0:6]
    half = 0.5 * dt
    c = _constants(p, ob)
    uu = (u[0], u[1], u[2], u[3], u[4], u[5])
    zz = (z[0], z[1], z[2], z[3], z[4], z[5], z[6], z[7], z[8], z[9], z[10], z[11])
    if use_grid:
        for i in range(6):
            dn[i] = grid[0, i]
    else:
        disturbance(t0, d, dn)
    for j in range(n_sub):
        if use_grid:
            for i in range(6):
                dm[i] = grid[2 * j + 1, i]
                de[i] = grid[2 * j + 2, i]
        else:
            disturbance(t0 + j * dt + half, d, dm)
            disturbance(t0 + (j + 1) * dt, d, de)
        zz = substep_scalar(zz, uu, (dn[0], dn[1], dn[2], dn[3], dn[4], dn[5]),
                     (dm[0], dm[1], dm[2], dm[3], dm[4], dm[5]),
                     (de[0], de[1], de[2], de[3], de[4], de[5]), c, odd, dt)
        for i in range(6):
            dn[i] = de[i]
    for i in range(N_STATE):
        z[i] = zz[i]


@njit(**_JIT)
def _rk4(z, us, t0, p, d, grid, use_grid, rotor, n_sub, dt, work, ob):
    """The RK4 loop of :func:`rk4_hold` (printed friction); ``use_grid``: the disturbance
    from ``grid`` (:func:`disturbance_grid`) instead of evaluated.  :func:`_rk4_odd` is the
    same loop with the odd friction (two straight-line copies: a friction branch inside the
    right-hand side costs about 10 % of a paper-abrupt step)."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    zs = work[4]
    dn = work[5, 0:6]  # Delta at the current node t_j (overwritten by Delta(t_{j+1}) for k4)
    dm = work[5, 6:12]  # Delta at the midpoint t_j + dt/2
    half = 0.5 * dt
    if use_grid:
        for i in range(6):
            dn[i] = grid[0, i]
    else:
        disturbance(t0, d, dn)
    for j in range(n_sub):
        t = t0 + j * dt
        if rotor:
            thrust_direction(z, us)
        _derivative_printed(z, us, dn, ob, p, k1)
        for i in range(N_STATE):
            zs[i] = z[i] + half * k1[i]
        if use_grid:
            for i in range(6):
                dm[i] = grid[2 * j + 1, i]
        else:
            disturbance(t + half, d, dm)
        if rotor:
            thrust_direction(zs, us)
        _derivative_printed(zs, us, dm, ob, p, k2)
        for i in range(N_STATE):
            zs[i] = z[i] + half * k2[i]
        if rotor:
            thrust_direction(zs, us)
        _derivative_printed(zs, us, dm, ob, p, k3)
        for i in range(N_STATE):
            zs[i] = z[i] + dt * k3[i]
        if use_grid:
            for i in range(6):
                dn[i] = grid[2 * j + 2, i]
        else:
            disturbance(t0 + (j + 1) * dt, d, dn)
        if rotor:
            thrust_direction(zs, us)
        _derivative_printed(zs, us, dn, ob, p, k4)
        for i in range(N_STATE):
            z[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(**_JIT)
def _rk4_odd(z, us, t0, p, d, grid, use_grid, rotor, n_sub, dt, work, ob):
    """:func:`_rk4` with the odd friction (:func:`_derivative_odd`)."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    zs = work[4]
    dn = work[5, 0:6]  # Delta at the current node t_j (overwritten by Delta(t_{j+1}) for k4)
    dm = work[5, 6:12]  # Delta at the midpoint t_j + dt/2
    half = 0.5 * dt
    if use_grid:
        for i in range(6):
            dn[i] = grid[0, i]
    else:
        disturbance(t0, d, dn)
    for j in range(n_sub):
        t = t0 + j * dt
        if rotor:
            thrust_direction(z, us)
        _derivative_odd(z, us, dn, ob, p, k1)
        for i in range(N_STATE):
            zs[i] = z[i] + half * k1[i]
        if use_grid:
            for i in range(6):
                dm[i] = grid[2 * j + 1, i]
        else:
            disturbance(t + half, d, dm)
        if rotor:
            thrust_direction(zs, us)
        _derivative_odd(zs, us, dm, ob, p, k2)
        for i in range(N_STATE):
            zs[i] = z[i] + half * k2[i]
        if rotor:
            thrust_direction(zs, us)
        _derivative_odd(zs, us, dm, ob, p, k3)
        for i in range(N_STATE):
            zs[i] = z[i] + dt * k3[i]
        if use_grid:
            for i in range(6):
                dn[i] = grid[2 * j + 2, i]
        else:
            disturbance(t0 + (j + 1) * dt, d, dn)
        if rotor:
            thrust_direction(zs, us)
        _derivative_odd(zs, us, dn, ob, p, k4)
        for i in range(N_STATE):
            z[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(**_JIT)
def integrate(z0, u, t0, cfg, n_sub, dt, allow_grid=True):
    """Pure function: ``(N, 12)`` states after ``n_sub`` RK4 steps with ``u`` held.

    ``cfg`` is ``(N, n_cfg)``.  ``u`` is ``(N, 6)`` virtual inputs, or in rotor mode
    ``(N, 4)`` rotor speeds [rad/s] (mixed by eq. (2), unclipped).  ``allow_grid=False``
    evaluates every disturbance block directly at each RK4 time (:func:`disturbance`) instead
    of on the step's grid (:func:`disturbance_grid`).  Used by tests.
    """
    n = z0.shape[0]
    z = z0.copy()
    work = np.empty((7, N_STATE))
    ub = np.zeros(6)
    for i in range(n):
        if cfg[i, C_ROTOR_MODE] != 0.0:
            ob = gyro_speed(mix_rotor(u[i], cfg[i, C_LIFT], ub), cfg[i, C_PARAMS:])
            _rk4_hold(z[i], ub, t0[i], cfg[i], n_sub, dt, work, ob, allow_grid)
        else:
            _rk4_hold(z[i], u[i], t0[i], cfg[i], n_sub, dt, work, cfg[i, C_OMEGA_BAR],
                      allow_grid)
    return z


# =============================================================================================
# Observation, reward, termination; the env step
# =============================================================================================
@njit(**_JIT)
def observe_row(z, i, k, integ, cfg, out):
    """Fill the observation, reference, error, disturbance and status fields of row ``i`` of
    ``out`` from row ``i`` of ``z``, ``integ`` and ``cfg`` at its time ``k[i] * control_dt``
    (without stepping: :func:`_rows_output` with ``stepped=False``)."""
    _rows_output(z, k, integ, cfg, out, _NO_ABUF, _NO_SLOT, i, 1, _NO_SLOT, _NO_MEMO, _NO_SLOT,
                 _NO_TABLE, False)


@njit(inline="always", **_JIT)
def _rows_input(z, a, cfg, normalized, out, abuf, rows, lo, n_rows, nsat, obar):
    """The input of the steps of the envs ``rows[:n_rows]`` (``rows`` empty: ``lo .. lo +
    n_rows``): ``u`` (and in rotor mode the rotor speeds) into their rows of ``out``, the
    normalised action into ``abuf[ln]``, the number of inputs at a bound into ``nsat[ln]``
    and ``Omega_bar`` into ``obar[ln]`` (``ln``: the row's place in the group).

    Virtual mode: ``normalized``: ``a`` in [-1, 1] (clipped), ``u = trim + half * a``;
    otherwise ``a`` is already physical.  If the saturate flag is set ``u`` is clipped to
    ``[u_lo, u_hi]``.  Rotor mode: :func:`map_rotor`, the mixer and the thrust direction at
    ``t_k`` (the reported input).

    The row functions of the step work on groups of rows of the ``(N, ...)`` arrays, not on
    row views: every array view, and every array argument of an inlined or called function,
    is a reference count the compiled code updates atomically, which at a few microseconds a
    row cost a third of the step."""
    indexed = rows.shape[0] > 0
    for ln in range(n_rows):
        i = rows[ln] if indexed else lo + ln
        if cfg[i, C_ROTOR_MODE] != 0.0:
            u = out[i, O_U : O_U + 6]
            w = out[i, O_ROTOR : O_ROTOR + N_ROTORS]
            nsat[ln] = map_rotor(a[i], cfg[i], normalized, w, abuf[ln])
            obar[ln] = gyro_speed(mix_rotor(w, cfg[i, C_LIFT], u), cfg[i, C_PARAMS:])
            thrust_direction(z[i], u)
            continue
        n_at = 0
        saturate = cfg[i, C_SATURATE] != 0.0
        for j in range(6):
            half = cfg[i, C_UHALF + j]
            trim = cfg[i, C_UTRIM + j]
            uj, at = _map_one(a[i, j], trim, half, cfg[i, C_ULO + j], cfg[i, C_UHI + j],
                              normalized, saturate)
            n_at += at
            out[i, O_U + j] = uj
            abuf[ln, j] = (uj - trim) / half
        for j in range(N_ROTORS):
            out[i, O_ROTOR + j] = 0.0
        nsat[ln] = n_at
        obar[ln] = cfg[i, C_OMEGA_BAR]


@njit(inline="always", **_JIT)
def _map_one(a, trim, half, lo, hi, normalized, saturate):
    """One input of an action ``a``: ``trim + half * clip(a, -1, 1)`` if ``normalized``, else
    ``a`` as it is; clipped to ``[lo, hi]`` if ``saturate``.  Returns ``(input, 1 if it is at a
    bound else 0)``."""
    u = trim + half * min(max(a, -1.0), 1.0) if normalized else a
    if saturate:
        if u <= lo:
            return lo, 1
        if u >= hi:
            return hi, 1
    return u, 0


@njit(**_JIT)
def map_rotor(a, cfg, normalized, w, a_used):
    """Rotor mode: map an action to the rotor speeds ``w`` (4) and ``a_used`` (normalised).

    ``normalized``: ``a`` in [-1, 1] (clipped), ``w = (w_min + w_max)/2 + a (w_max - w_min)/2``;
    otherwise ``a`` is already rotor speeds [rad/s].  If the saturate flag is set ``w`` is
    clipped to ``[w_min, w_max]``.  Returns the number of rotors at a bound.
    """
    nsat = 0
    saturate = cfg[C_SATURATE] != 0.0
    lo = cfg[C_WMIN]
    hi = cfg[C_WMAX]
    trim = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    for i in range(N_ROTORS):
        wi, at = _map_one(a[i], trim, half, lo, hi, normalized, saturate)
        nsat += at
        w[i] = wi
        a_used[i] = (wi - trim) / half
    return nsat


@njit(inline="always", **_JIT)
def _rows_output(z, k, integ, cfg, out, abuf, rows, lo, n_rows, nsat, memo, slot, table,
                 stepped):
    """The end of the steps of the envs ``rows[:n_rows]`` (``rows`` empty: ``lo .. lo +
    n_rows``) at ``t_{k+1}`` (``k[i]``: the step's index, not yet advanced): the reference,
    the integral of the error, observation, error, disturbance, status and reward
    (``abuf[ln]``: the normalised action of the step, ``nsat[ln]``: inputs at a bound).  A row
    with ``memo[i]`` whose index has a slot of the shared table takes the reference and
    disturbance at ``t_{k+1}`` from ``table[slot[k], :N_ENDS]`` (:func:`_step_ends`: the same
    bits), the disturbance's rows of its own after the shared ones added to it.
    ``stepped=False``: the output at ``t_k`` without a step (no integral, reward or
    saturation: :func:`observe_row`)."""
    indexed = rows.shape[0] > 0
    shared = memo.shape[0] > 0
    for ln in range(n_rows):
        i = rows[ln] if indexed else lo + ln
        kk = k[i]
        ctrl_dt = cfg[i, C_CTRL_DT]
        t1 = (kk + 1) * ctrl_dt if stepped else kk * ctrl_dt
        srow = -1
        own = False  # rows of its own after the shared ones: Delta(t_{k+1}) evaluated here
        if shared and memo[i] and kk < slot.shape[0] and slot[kk] >= 0:
            srow = slot[kk]
            own = table[srow, N_ENDS] < cfg[i, C_DIST]
            for j in range(6):
                out[i, O_REF + j] = table[srow, j]
                out[i, O_DREF + j] = table[srow, 6 + j]
                out[i, O_DDREF + j] = table[srow, 12 + j]
                out[i, O_DIST + j] = table[srow, 18 + j]
        else:
            at = int(cfg[i, C_REF_AT])
            reference(t1, cfg[i, at:], out[i, O_REF : O_REF + 6],
                      out[i, O_DREF : O_DREF + 6], out[i, O_DDREF : O_DDREF + 6])
        if stepped:
            # integral of the error at the new time (rectangle rule), clipped (anti wind-up)
            lim = cfg[i, C_LIM_INT]
            for j in range(6):
                v = integ[i, j] + (z[i, 2 * j] - out[i, O_REF + j]) * ctrl_dt
                if v != v:
                    v = 0.0
                integ[i, j] = min(max(v, -lim), lim)
        if srow < 0:
            disturbance(t1, cfg[i, C_DIST:], out[i, O_DIST : O_DIST + 6])
        elif own:  # the shared rows' sums from the table, then its own rows
            d = cfg[i, C_DIST:]
            disturbance_rows(t1, d, int(table[srow, N_ENDS]), int(d[0]),
                             out[i, O_DIST : O_DIST + 6], True)
        finite = True
        for j in range(N_STATE):
            if not math.isfinite(z[i, j]):
                finite = False
                if z[i, j] != z[i, j]:  # one NaN: its sign and payload depend on the code path
                    z[i, j] = math.nan
        err_cost = 0.0
        for j in range(6):
            e = z[i, 2 * j] - out[i, O_REF + j]
            de = z[i, 2 * j + 1] - out[i, O_DREF + j]
            out[i, O_ERR + j] = e
            out[i, O_OBS + j] = e
            out[i, O_OBS + 6 + j] = de
            out[i, O_OBS + 12 + j] = integ[i, j]
            out[i, O_OBS + 18 + j] = out[i, O_DREF + j]
            out[i, O_OBS + 24 + j] = out[i, O_DDREF + j]
            err_cost += cfg[i, C_WERR + j] * e * e
        for j in range(3):
            out[i, O_OBS + 30 + j] = z[i, 6 + 2 * j]
        for j in range(N_OBS):
            hi = cfg[i, C_OBS_HIGH + j]
            v = out[i, O_OBS + j]
            if v != v:
                v = 0.0
            out[i, O_OBS + j] = min(max(v, -hi), hi)
        status = 0
        if not finite:
            status = 1
        else:
            lim_pos = cfg[i, C_LIM_POS]
            lim_vel = cfg[i, C_LIM_VEL]
            lim_rate = cfg[i, C_LIM_RATE]
            for j in range(3):
                if abs(z[i, 2 * j] - out[i, O_REF + j]) > lim_pos:
                    status = 2
            if status == 0:
                for j in range(3):
                    if abs(z[i, 2 * j + 1]) > lim_vel:
                        status = 3
            if status == 0 and (abs(z[i, 6]) > cfg[i, C_LIM_TILT]
                                or abs(z[i, 8]) > cfg[i, C_LIM_TILT]):
                status = 4
            if status == 0:
                for j in range(3):
                    if abs(z[i, 7 + 2 * j]) > lim_rate:
                        status = 5
        out[i, O_STATUS] = status
        if not stepped:
            continue
        # a diverged (non-finite, overflowing or merely huge) state: the largest penalty the
        # clipped error can give, so the terminal reward stays finite even in float32 (a
        # learner's buffers), never NaN or -inf (within the limits only a yaw error of turns
        # reaches it)
        cap = 0.0
        for j in range(6):
            cap += cfg[i, C_WERR + j] * cfg[i, C_OBS_HIGH + j] * cfg[i, C_OBS_HIGH + j]
        if not err_cost <= cap:
            err_cost = cap
        a_cost = 0.0
        if cfg[i, C_ROTOR_MODE] != 0.0:  # deviation of the normalised rotor speeds from hover
            ah = cfg[i, C_AHOVER]
            for j in range(N_ROTORS):
                a_cost += (abuf[ln, j] - ah) * (abuf[ln, j] - ah)
        else:
            for j in range(6):
                a_cost += abuf[ln, j] * abuf[ln, j]
        out[i, O_REWARD] = -(err_cost + cfg[i, C_WU] * a_cost)
        out[i, O_NSAT] = nsat[ln]


@njit(**_JIT)
def step_row(z, i, k, integ, a, cfg, normalized, out, work, abuf, nsat, obar):
    """One control step ``t_k -> t_{k+1}`` of env ``i`` (row ``i`` of the ``(N, ...)``
    arrays; ``k[i]`` advanced by one): map, integrate, observe; ``abuf`` ``(>= 1, 6)``,
    ``nsat`` ``(>= 1,)`` int64 and ``obar`` ``(>= 1,)`` scratch.

    Times are ``k * control_dt`` (never accumulated), so the same step index gives the same
    time bit for bit in every env.
    """
    _rows_input(z, a, cfg, normalized, out, abuf, _NO_SLOT, i, 1, nsat, obar)
    t0 = k[i] * cfg[i, C_CTRL_DT]
    rk4_hold(z[i], out[i, O_U : O_U + 6], t0, cfg[i], int(cfg[i, C_NSUB]), cfg[i, C_SIM_DT],
             work, obar[0])
    _rows_output(z, k, integ, cfg, out, abuf, _NO_SLOT, i, 1, nsat, _NO_MEMO, _NO_SLOT,
                 _NO_TABLE, True)
    k[i] += 1


@njit(**_JIT)
def work_rows(cfg):
    """Rows of the ``(rows, 12)`` scratch of :func:`rk4_hold` for the config rows ``cfg``:
    7, plus room for the step's grid of ``Delta`` (:func:`disturbance_grid`) when a row's
    disturbance block is evaluated on it."""
    extra = 0
    for i in range(cfg.shape[0]):
        need = _grid_need(cfg[i, C_DIST:], int(cfg[i, C_NSUB]))
        extra = max(extra, (need + N_STATE - 1) // N_STATE)
    return 7 + extra


@njit(**_JIT)
def _all_finite(a):
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not math.isfinite(a[i, j]):
                return False
    return True


LANE_MIN_ROWS = 4
"""Rows of a group from which :func:`step_batch` integrates it in lockstep lanes
(:func:`quadsmc_gym._lanes.rk4_lanes`, :data:`~quadsmc_gym._lanes.LANES` rows, the free lanes
padded); a smaller group is stepped row by row (the same bits, fewer operations)."""


_NO_MEMO = np.zeros(0, dtype=np.bool_)
_NO_SLOT = np.zeros(0, dtype=np.int64)
_NO_TABLE = np.zeros((0, 1))
_NO_ABUF = np.zeros((0, 6))
"""No shared step values (:func:`step_batch_parallel_memo`): the empty arguments of the
other steps."""


@njit(**_JIT)
def _no_memo():
    """``(memo, slot, table, skip)`` of a step without shared step values, as new (writable)
    arrays.  The big step functions are compiled once per type signature, and a global
    array is typed read-only, so :func:`_step_rows` gets these, not :data:`_NO_MEMO` and its
    kin, in every caller; for the same reason the callers pass run-time ``np.bool_`` and
    ``np.int64`` values where a constant would be typed as a literal."""
    return (np.empty(0, dtype=np.bool_), np.empty(0, dtype=np.int64), np.empty((0, 1)),
            np.empty(0, dtype=np.int64))

N_ENDS = 24
"""Values of a shared step's end (:func:`_step_ends`) at the head of a table row of
:func:`step_batch_parallel_memo`: ``q_d``, ``q_d'``, ``q_d''`` and ``Delta`` at ``t_{k+1}``."""

N_PRE = N_ENDS + 1
"""Values before the grid in a table row: the step's ends and the number of shared rows of
the blocks (:func:`shared_rows`; read there, not found again in every row's block)."""


@njit(**_JIT)
def _step_ends(step_index, cfg, dst):
    """The reference (``dst[0:18]``: ``q_d``, ``q_d'``, ``q_d''``) and the disturbance
    (``dst[18:24]``; of the block's shared rows, :func:`shared_rows`: all rows of a block
    without noise) at the end ``t_{k+1}`` of step ``k``, as :func:`_rows_output` computes them
    (the same time, the same functions, so the same bits); ``dst[24]``: the number of shared
    rows."""
    t1 = (step_index + 1) * cfg[C_CTRL_DT]
    reference(t1, cfg[int(cfg[C_REF_AT]):], dst[0:6], dst[6:12], dst[12:18])
    d = cfg[C_DIST:]
    r1 = shared_rows(d)
    disturbance_rows(t1, d, 0, r1, dst[18:24], False)
    dst[N_ENDS] = r1


@njit(**_JIT)
def _grid_to(t0, dt, n_sub, d, work, dst, stride, off, dbuf, r1):
    """``Delta`` of the block ``d`` at the times of :func:`rk4_hold` from ``t0`` into
    ``dst[(6 m + i) stride + off]`` (time ``m``, axis ``i``), evaluated as :func:`rk4_hold`
    evaluates it (on the step's grid, :func:`_grid_into`, or at each time,
    :func:`disturbance`), so the values are the same bits.  ``r1 >= 0``: the grid of the
    block's rows ``0:r1`` only (a block on the grid; the shared table of rows whose blocks
    differ from row ``r1`` on, :func:`shared_rows`)."""
    m_all = 2 * n_sub + 1
    need = _grid_need(d, n_sub)
    if need > 0:
        if (work.shape[0] - 7) * N_STATE >= need:
            buf = work[7:].reshape(-1)
        else:
            buf = np.empty(need)
        g = _grid_into(t0, dt, n_sub, d, buf, np.int64(0), int(d[0]) if r1 < 0 else r1,
                       np.bool_(False))
        for m in range(m_all):
            for i in range(6):
                dst[(6 * m + i) * stride + off] = g[m, i]
    elif int(d[0]) == 0:  # no term: Delta = 0
        for m in range(6 * m_all):
            dst[m * stride + off] = 0.0
    else:
        half = 0.5 * dt
        for m in range(m_all):
            j = m // 2
            t = t0 + j * dt  # the times of _rk4, formed as it forms them
            if m % 2 == 1:
                t = t + half
            disturbance(t, d, dbuf)
            for i in range(6):
                dst[(6 * m + i) * stride + off] = dbuf[i]


@njit(**_JIT)
def _lane_grid(t0, dt, n_sub, d, work, grid, ln, dbuf):
    """Lane ``ln`` of the lanes' disturbance grid (:func:`_grid_to`)."""
    _grid_to(t0, dt, n_sub, d, work, grid, np.int64(LANES), ln, dbuf, np.int64(-1))


@njit(**_JIT)
def shared_rows(d):
    """The leading rows of the block ``d`` that rows drawn from one disturbance have in
    common: the rows before its first noise row (all rows if it has none).  The shared table
    (:func:`step_batch_parallel_memo`) holds their grid; a block with rows after them adds
    those to it (:func:`_lane_grid_from`)."""
    n = int(d[0])
    for r in range(n):
        if int(d[1 + r * N_DROW + D_TYPE]) == DT_NOISE:
            return r
    return n


@njit(**_JIT)
def _lane_grid_from(t0, dt, n_sub, d, work, grid, ln, table, srow, r0):
    """Lane ``ln`` of the lanes' disturbance grid for a block on the grid whose rows ``0:r0``
    have their grid in the shared table row ``srow``: those sums, then the rows ``r0:`` added
    in order (:func:`_grid_into`), the bits of the whole block's grid."""
    m_all = 2 * n_sub + 1
    um = np.uint64(m_all)
    need = _grid_need(d, n_sub)
    if (work.shape[0] - 7) * N_STATE >= need:
        buf = work[7:].reshape(-1)
    else:
        buf = np.empty(need)
    ga = _U6 * um
    for m in range(m_all):
        for i in range(6):
            buf[ga + np.uint64(i) * um + np.uint64(m)] = table[srow, N_PRE + 6 * m + i]
    g = _grid_into(t0, dt, n_sub, d, buf, r0, int(d[0]), np.bool_(True))
    for m in range(m_all):
        for i in range(6):
            grid[(6 * m + i) * LANES + ln] = g[m, i]


@njit(**_JIT)
def _step_rows(z, k, integ, a, cfg, normalized, out, lo, hi, w_rows, max_sub, use_lanes, memo,
               slot, table, skip):
    """One control step of the rows ``lo:hi``; rows ``i`` with ``skip[i] >= 0`` (``skip``
    empty: none) are left as they are (rows the caller resets).

    The rotor-mode rows (and, with ``use_lanes=False``, every row) are stepped one by one
    (:func:`step_row`).  The virtual-mode rows get their inputs in one call
    (:func:`_rows_input`), are integrated in groups of :data:`~quadsmc_gym._lanes.LANES`
    consecutive rows with the same ``n_sub`` in lockstep lanes (:func:`rk4_lanes`; the free
    lanes repeat the group's last row; a group under :data:`LANE_MIN_ROWS` rows row by row,
    :func:`rk4_hold`), and end in one call (:func:`_rows_output`): every row gets the bits of
    :func:`step_row`.  A row with ``memo[i]`` (``memo`` empty: none) whose step index ``k``
    has a slot (``slot[k] >= 0``) copies its disturbance grid from ``table[slot[k]]``
    (:func:`step_batch_parallel_memo`).  The shared arrays are passed to a function once per
    call, not per group (each array argument is an atomic reference count, and on threads
    the counts of one array are contended)."""
    m = hi - lo
    work = np.empty((w_rows, N_STATE))
    lanes = np.empty(N_LANE_ROWS * LANES)
    grid = np.empty((2 * max_sub + 1) * 6 * LANES)
    rows = np.empty(m, dtype=np.int64)
    abuf = np.empty((max(m, 1), 6))
    nsat = np.empty(max(m, 1), dtype=np.int64)
    obar = np.empty(max(m, 1))
    dbuf = np.empty(6)
    skipping = skip.shape[0] > 0
    n_v = 0
    for i in range(lo, hi):
        if skipping and skip[i] >= 0:
            continue
        if not use_lanes or cfg[i, C_ROTOR_MODE] != 0.0:
            step_row(z, i, k, integ, a, cfg, normalized, out, work, abuf, nsat, obar)
            continue
        rows[n_v] = i
        n_v += 1
    if n_v == 0:
        return
    _rows_input(z, a, cfg, normalized, out, abuf, rows, 0, n_v, nsat, obar)
    shared = memo.shape[0] > 0
    g0 = 0
    while g0 < n_v:  # the groups: runs of rows with one n_sub, at most LANES
        n_sub = int(cfg[rows[g0], C_NSUB])
        g1 = g0 + 1
        while g1 < n_v and g1 - g0 < LANES and int(cfg[rows[g1], C_NSUB]) == n_sub:
            g1 += 1
        n_rows = g1 - g0
        if n_rows < LANE_MIN_ROWS:  # row by row (the same bits, fewer operations)
            for g in range(g0, g1):
                i = rows[g]
                rk4_hold(z[i], out[i, O_U : O_U + 6], k[i] * cfg[i, C_CTRL_DT], cfg[i], n_sub,
                         cfg[i, C_SIM_DT], work, obar[g])
            g0 = g1
            continue
        m_all = 2 * n_sub + 1
        for ln in range(n_rows):
            g = g0 + ln
            i = rows[g]
            for q in range(N_STATE):
                lanes[q * LANES + ln] = z[i, q]
            for q in range(6):
                lanes[(L_U + q) * LANES + ln] = out[i, O_U + q]
            lanes[L_MASS * LANES + ln] = cfg[i, C_PARAMS + P_MASS]
            lanes[L_IXX * LANES + ln] = cfg[i, C_PARAMS + P_INERTIA]
            lanes[L_IYY * LANES + ln] = cfg[i, C_PARAMS + P_INERTIA + 1]
            lanes[L_IZZ * LANES + ln] = cfg[i, C_PARAMS + P_INERTIA + 2]
            lanes[L_JR * LANES + ln] = cfg[i, C_PARAMS + P_JR]
            for q in range(3):
                lanes[(L_KFD + q) * LANES + ln] = cfg[i, C_PARAMS + P_KFD + q]
                lanes[(L_KFA + q) * LANES + ln] = cfg[i, C_PARAMS + P_KFA + q]
            lanes[L_ARM * LANES + ln] = cfg[i, C_PARAMS + P_ARM]
            lanes[L_CD * LANES + ln] = cfg[i, C_PARAMS + P_CD]
            lanes[L_G * LANES + ln] = cfg[i, C_PARAMS + P_G]
            lanes[L_OMEGA_BAR * LANES + ln] = obar[g]
            odd = cfg[i, C_PARAMS + P_ODD_FRICTION] != 0.0
            lanes[L_ODD * LANES + ln] = 1.0 if odd else 0.0
            dt = cfg[i, C_SIM_DT]
            lanes[L_DT * LANES + ln] = dt
            kk = k[i]
            if shared and memo[i] and kk < slot.shape[0] and slot[kk] >= 0:
                srow = slot[kk]
                if not table[srow, N_ENDS] < cfg[i, C_DIST]:
                    for q in range(6 * m_all):
                        grid[q * LANES + ln] = table[srow, N_PRE + q]
                else:  # (rows of its own after the shared ones)
                    _lane_grid_from(kk * cfg[i, C_CTRL_DT], dt, n_sub, cfg[i, C_DIST:], work,
                                    grid, ln, table, srow, int(table[srow, N_ENDS]))
            else:
                _lane_grid(kk * cfg[i, C_CTRL_DT], dt, n_sub, cfg[i, C_DIST:], work, grid, ln,
                           dbuf)
        last = n_rows - 1
        for ln in range(n_rows, LANES):
            for q in range(N_LANE_ROWS):
                lanes[q * LANES + ln] = lanes[q * LANES + last]
            for q in range(6 * m_all):
                grid[q * LANES + ln] = grid[q * LANES + last]
        rk4_lanes(lanes, grid, n_sub)
        for ln in range(n_rows):
            i = rows[g0 + ln]
            for q in range(N_STATE):
                z[i, q] = lanes[q * LANES + ln]
        g0 = g1
    _rows_output(z, k, integ, cfg, out, abuf, rows, 0, n_v, nsat, memo, slot, table, True)
    for g in range(n_v):
        k[rows[g]] += 1


@njit(**_JIT)
def _max_sub(cfg):
    """The largest ``n_sub`` of the config rows (for the size of the lanes' grid)."""
    m = 0
    for i in range(cfg.shape[0]):
        m = max(m, int(cfg[i, C_NSUB]))
    return m


@njit(**_JIT)
def step_batch(z, k, integ, a, cfg, normalized, use_lanes=True):
    """One control step of ``N`` envs, in place on ``z (N,12)``, ``k (N,)`` (int64 step
    counters) and ``integ (N,6)``.

    Returns the ``(N, N_OUT)`` output rows, or an empty ``(0, N_OUT)`` array (and changes
    nothing) if any action is non-finite.  Virtual-mode rows are integrated in lockstep
    lanes (:mod:`quadsmc_gym._lanes`), with the same bits as one by one; ``use_lanes=False``
    steps every row alone (:func:`step_row`, the reference of the tests).
    """
    if not _all_finite(a):
        return np.empty((0, N_OUT))
    out = np.empty((z.shape[0], N_OUT))
    _step_into(z, k, integ, a, cfg, normalized, out, use_lanes)
    return out


@njit(**_JIT)
def step_batch_into(z, k, integ, a, cfg, normalized, out):
    """:func:`step_batch` writing the output rows into ``out`` (``(N, N_OUT)``); returns
    False, and changes nothing, if any action is non-finite."""
    if not _all_finite(a):
        return False
    _step_into(z, k, integ, a, cfg, normalized, out, True)
    return True


@njit(**_JIT)
def _step_into(z, k, integ, a, cfg, normalized, out, use_lanes):
    """The step of :func:`step_batch` into ``out`` (the actions already checked)."""
    n = z.shape[0]
    if use_lanes and n >= LANE_MIN_ROWS:
        _step_rows(z, k, integ, a, cfg, normalized, out, np.int64(0), n, work_rows(cfg),
                   _max_sub(cfg), np.bool_(True), *_no_memo())
    else:  # (no lane group: spare the lanes' scratch)
        work = np.empty((work_rows(cfg), N_STATE))
        abuf = np.empty((1, 6))
        nsat = np.empty(1, dtype=np.int64)
        obar = np.empty(1)
        for i in range(n):
            step_row(z, i, k, integ, a, cfg, normalized, out, work, abuf, nsat, obar)


FILL_ROWS = 4 * LANES
"""Rows per task of the shared table's fill (:func:`step_batch_parallel_memo`, the vector
env's threaded step) and the fewest rows of a step's task (:func:`chunk_rows`)."""


STEP_TASKS = 16
"""Tasks of a threaded step (:func:`chunk_rows`): a few per thread for up to 8 threads."""


@njit(**_JIT)
def chunk_rows(n):
    """Rows per task of a threaded step of ``n`` rows: :data:`STEP_TASKS` tasks, a multiple
    of :data:`~quadsmc_gym._lanes.LANES`, at least :data:`FILL_ROWS` (each task passes
    the shared arrays to its functions once: their reference counts, contended between the
    threads, are paid per task)."""
    per = (n + STEP_TASKS - 1) // STEP_TASKS
    return max(FILL_ROWS, (per + LANES - 1) // LANES * LANES)


@njit(parallel=True, **_JIT)
def step_batch_parallel(z, k, integ, a, cfg, normalized, use_lanes=True):
    """:func:`step_batch` with the rows spread over threads (for large ``N``)."""
    n = z.shape[0]
    if not _all_finite(a):
        return np.empty((0, N_OUT))
    out = np.empty((n, N_OUT))
    # contiguous chunks of rows, each with its own scratch (allocating it per row would
    # serialise the threads on the allocator)
    per = chunk_rows(n)
    n_chunks = (n + per - 1) // per
    w_rows = work_rows(cfg)
    max_sub = _max_sub(cfg)
    for c in prange(n_chunks):
        lo = c * per
        _step_rows(z, k, integ, a, cfg, normalized, out, lo, min(lo + per, n), w_rows, max_sub,
                   use_lanes, *_no_memo())
    return out


@njit(parallel=True, **_JIT)
def step_batch_parallel_memo(z, k, integ, a, cfg, normalized, memo, slot, table, keys):
    """:func:`step_batch_parallel` for rows that share one disturbance and reference block:
    the rows with ``memo[i]`` (bool, ``(N,)``) hold the same reference block, rates and control
    interval and disturbance blocks that agree in their shared rows (:func:`shared_rows`: the
    whole block, or the rows before the first noise row of draws of one disturbance), so rows
    at the same step index ``k`` have the same grid of those rows and the same reference and
    sum of those rows at the step's end; a row adds its own rows after them in order.  Each
    distinct ``k`` of those rows (``k < slot.size``) gets a row of ``table`` (``(cap, N_PRE +
    6 (2 n_sub + 1))``: the step's end, :func:`_step_ends`, then the grid, :func:`_grid_to`;
    ``cap`` rows for the first ``cap`` distinct indices; ``keys`` ``(cap,)`` int64 scratch),
    filled by the functions the rows' own step uses (:func:`memo_prepare`,
    :func:`memo_rows`), and the lanes copy it (:func:`_step_rows`): the same bits as
    :func:`step_batch_parallel`, evaluated once per distinct step index instead of once per
    row."""
    n = z.shape[0]
    if not _all_finite(a):
        return np.empty((0, N_OUT))
    out = np.empty((n, N_OUT))
    no_skip = np.empty(0, dtype=np.int64)
    left, first = memo_prepare(k, cfg, memo, slot, table, keys, no_skip)
    w_rows = work_rows(cfg)
    max_sub = _max_sub(cfg)
    for f in prange((left + FILL_ROWS - 1) // FILL_ROWS):
        memo_rows(keys, f * FILL_ROWS, min((f + 1) * FILL_ROWS, left), cfg[first],
                  table, w_rows)
    per = chunk_rows(n)
    n_chunks = (n + per - 1) // per
    for c in prange(n_chunks):
        lo = c * per
        _step_rows(z, k, integ, a, cfg, normalized, out, lo, min(lo + per, n), w_rows, max_sub,
                   np.bool_(True), memo, slot, table, no_skip)
    return out


MEMO_SERIAL_WORK = 256
"""Distinct step indices times disturbance rows up to which :func:`memo_prepare` fills the
shared table on the calling thread: waking the sleeping OpenMP threads for a parallel region
(``OMP_WAIT_POLICY=PASSIVE``) costs about as much as that many rows' evaluations."""


@njit(**_JIT)
def _memo_keys(k, memo, slot, keys, skip):
    """The distinct step indices ``k`` of the rows with ``memo[i]`` (and not ``skip[i] >=
    0``) into ``keys``, their positions into ``slot`` (``-1`` elsewhere), at most ``min(
    table rows, keys.size)`` of them; returns ``(number of keys, first such row)``."""
    slot[:] = -1
    n_keys = 0
    first = -1
    cap = keys.shape[0]
    skipping = skip.shape[0] > 0
    for i in range(k.shape[0]):
        kk = k[i]
        if memo[i] and kk >= 0 and kk < slot.shape[0] and not (skipping and skip[i] >= 0):
            if first < 0:
                first = i
            if slot[kk] < 0 and n_keys < cap:
                slot[kk] = n_keys
                keys[n_keys] = kk
                n_keys += 1
    return n_keys, first


@njit(**_JIT)
def memo_rows(keys, lo, hi, c, table, w_rows):
    """Rows ``lo:hi`` of the shared table (:func:`step_batch_parallel_memo`) from the config
    row ``c`` of a row that holds the shared blocks."""
    work = np.empty((w_rows, N_STATE))
    dbuf = np.empty(6)
    d = c[C_DIST:]
    dt = c[C_SIM_DT]
    n_sub = int(c[C_NSUB])
    ctrl = c[C_CTRL_DT]
    width = table.shape[1]
    flat = table.reshape(-1)
    r1 = shared_rows(d)
    for j in range(lo, hi):
        _grid_to(keys[j] * ctrl, dt, n_sub, d, work, flat, np.int64(1), j * width + N_PRE, dbuf,
                 r1)
        _step_ends(keys[j], c, table[j])


@njit(**_JIT)
def memo_prepare(k, cfg, memo, slot, table, keys, skip):
    """The shared table of :func:`step_batch_parallel_memo` for the rows ``memo`` at their
    step indices ``k`` (rows with ``skip[i] >= 0`` left out; ``skip`` empty: none): the keys
    (:func:`_memo_keys`), and the table's rows on this thread if they are few (up to
    :data:`MEMO_SERIAL_WORK`).  Returns ``(rows left for the caller to fill, config row)``:
    the caller fills rows ``0:left`` over its threads with :func:`memo_rows` (``left = 0``:
    done).  (A cached function calling a ``parallel=True`` one fails when loaded from numba's
    cache, so the parallel loop stays in each caller.)"""
    n_keys, first = _memo_keys(k, memo, slot, keys[: min(table.shape[0], keys.shape[0])],
                               skip)
    if n_keys == 0:
        return 0, 0
    c = cfg[first]
    if n_keys * max(1, int(c[C_DIST])) <= MEMO_SERIAL_WORK:
        memo_rows(keys, np.int64(0), n_keys, c, table, work_rows(cfg))
        return 0, first
    return n_keys, first


@njit(**_JIT)
def observe_batch(z, k, integ, cfg):
    """Output rows (observation etc.) at the current time without stepping."""
    n = z.shape[0]
    out = np.zeros((n, N_OUT))
    # (u, the rotor speeds and the saturation count stay 0 before the first step)
    _rows_output(z, k, integ, cfg, out, _NO_ABUF, _NO_SLOT, 0, n, _NO_SLOT, _NO_MEMO, _NO_SLOT,
                 _NO_TABLE, False)
    return out


@njit(**_JIT)
def first_order(w, spec, axes, x):
    """First-order noise of several terms in one call.  Row ``r`` of ``spec`` is ``(lo, n, a,
    c, out, m)``: the term's ``n m`` white-noise values ``w[lo:]`` (sample-major, ``m`` axes:
    ``axes[r, :m]``) give ``x_0 = w_0``, ``x_{j+1} = a x_j + c w_{j+1}`` on each axis, written
    into the ``(n, 6)`` samples at ``x[out:]`` (flat; 0 on the other axes).  The expressions are
    :func:`linear_recursion`'s for a one-state filter: the same bits."""
    for r in range(spec.shape[0]):
        lo = int(spec[r, 0])
        n = int(spec[r, 1])
        a = spec[r, 2]
        c = spec[r, 3]
        o = int(spec[r, 4])
        m = int(spec[r, 5])
        for q in range(6 * n):
            x[o + q] = 0.0
        for q in range(m):
            x[o + axes[r, q]] = w[lo + q]
        for j in range(1, n):
            for q in range(m):
                i = axes[r, q]
                v = 0.0
                v += a * x[o + 6 * (j - 1) + i] + c * w[lo + m * j + q]
                x[o + 6 * j + i] = v


@njit(**_JIT)
def noise_fill(x, fills, out):
    """Copy drawn noise samples into a disturbance block: for each row ``(at, n, offset, c0,
    c1)`` of ``fills``, the columns ``c0:c1`` of the ``(n, 6)`` samples at ``x[at:]`` into the
    ``(n, 6)`` values at ``out[offset:]`` (flat, sample-major)."""
    for r in range(fills.shape[0]):
        at = fills[r, 0]
        o = fills[r, 2]
        for j in range(fills[r, 1]):
            for i in range(fills[r, 3], fills[r, 4]):
                out[o + 6 * j + i] = x[at + 6 * j + i]


@njit(**_JIT)
def noise_rows(w, spec, axes, x, block, fills, cfg, rows, c_dist):
    """The noisy reset of several rows (``Simulator.reset_noisy``): row ``j`` of ``w`` holds
    the white noise of config row ``rows[j]``; its first-order noise (:func:`first_order`) goes
    to ``x[j]`` and the disturbance block ``block`` with those samples (:func:`noise_fill`) to
    ``cfg[rows[j], c_dist:]``."""
    m = block.shape[0]
    for j in range(rows.shape[0]):
        first_order(w[j], spec, axes, x[j])
        i = rows[j]
        for q in range(m):
            cfg[i, c_dist + q] = block[q]
        noise_fill(x[j], fills, cfg[i, c_dist:])


@njit(**_JIT)
def linear_recursion(phi, lq, x0, w):
    """``x_0 = x0``, ``x_{j+1} = phi x_j + lq w_{j+1}`` for a ``k``-state filter on 6 axes:
    ``phi``, ``lq`` ``(k, k)``, ``x0`` ``(k, 6)``, ``w`` ``(n, k, 6)`` -> ``(n, k, 6)`` (the
    noise terms' exact discretisation, drawn at reset)."""
    n, k, m = w.shape
    x = np.empty((n, k, m))
    x[0] = x0
    for j in range(1, n):
        for r in range(k):
            for i in range(m):
                v = 0.0
                for c in range(k):
                    v += phi[r, c] * x[j - 1, c, i] + lq[r, c] * w[j, c, i]
                x[j, r, i] = v
    return x
