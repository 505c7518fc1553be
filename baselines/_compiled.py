r"""The compiled backend of the NTSMC controllers (:mod:`baselines.ntsmc`, ``backend="compiled"``).

One call of :meth:`~baselines.ntsmc.BarrierAdaptiveNTSMC.compute` (or of the residual env's
whole expert step, :meth:`CompiledNTSMC.expert_step`) runs as two numba passes over the batch
with numpy's own ``power`` and ``tanh`` between them:

1. :func:`_surfaces` (or :func:`_surfaces_obs`, which first unpacks the float32 observation):
   ``s``, ``sigma``, ``|s|`` and ``sigma / h``;
2. ``np.power(|s|, p/q)`` and ``np.tanh(sigma / h)`` on the whole batch, exactly the calls of
   the numpy backend on arrays of the same shape and layout;
3. :func:`_finish` (one dispatch): :func:`_gain`, the gain schedule and its state update,
   then :func:`_law`, ``sig(s)^{p/q}``, the drift, eq. (14) and (16)/(27), the inversion
   ``b(z) u = v`` with the thrust guard and the forward-Euler step of the surface integral
   (the internal states in place; the signals in fresh arrays, as the numpy backend rebinds
   them); for the residual env :func:`_finish_obs` also runs :func:`_augment`: the affine
   inverse action map, the NaN/clip handling and the float32 augmented observation.

numba's scalar ``pow`` and ``tanh`` (libm) differ from numpy's vectorised loops in the last
bit of a few per cent of the inputs and cost three to six times as much on a batch; leaving
those two functions to numpy keeps the compiled backend bit-identical to the numpy one (every
other operation is the same IEEE operation in the same order, with no fast-math), so a
controller gives the same bits with either backend and every row gives the same bits at any
batch size.  ``tests/test_compiled_expert.py`` holds the two backends equal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadsmc_gym.layout import IPHI, IPSI, ITHETA, IX, IY, IZ, OBS

from .base import MODE_BARRIER, MODE_REVERTED

__all__ = ["CompiledNTSMC", "KIND_BARRIER", "KIND_ADAPTIVE", "KIND_FIXED", "KIND_EQUIVALENT"]

_JIT = dict(cache=True, nogil=True, error_model="numpy")

KIND_BARRIER, KIND_ADAPTIVE, KIND_FIXED, KIND_EQUIVALENT = 0, 1, 2, 3
"""Gain schedules: barrier-adaptive (eq. (28)-(30)), adaptive (eq. (29)), fixed, none."""

# rows of the per-axis parameter table
_LAM, _KAPPA, _ALPHA, _MU, _DTELL, _EPS, _THR, _QFIX, _INVH = range(9)
_LIN, _QUAD, _CROSS, _GYRO, _CONST, _BGAIN = range(9, 15)
_N_ROWS = 15

# the products of the drift (baselines.base._CROSS_A/_CROSS_B/_GYRO), as constants
_CA = np.array([IX, IY, IZ, IPSI, IPSI, IPHI], dtype=np.int64)
_CB = np.array([IX, IY, IZ, ITHETA, IPHI, ITHETA], dtype=np.int64)
_GY = np.array([IX, IY, IZ, ITHETA, IPHI, IPSI], dtype=np.int64)

_O_ERR = OBS["error"].start
_O_DERR = OBS["error_rate"].start
_O_VREF = OBS["ref_velocity"].start
_O_AREF = OBS["ref_acceleration"].start
_O_ATT = OBS["attitude"].start
_NO_TIME = np.zeros(0)
"""The time array of a call that counts its own time (``t=None``)."""


@njit(**_JIT)
def _sign(x):
    """``np.sign``: 1, -1, 0 (also for -0) or NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@njit(**_JIT)
def _surfaces(err, derr, prm, integral, use_tanh, s, sigma, abs_s, z):
    """``s = kappa (lam E + E')`` (eq. (8)), ``sigma = s + alpha I`` (eq. (11)), ``|s|`` and
    (``use_tanh``) ``sigma / h``, row by row."""
    for i in range(err.shape[0]):
        for j in range(6):
            sv = prm[_KAPPA, j] * (prm[_LAM, j] * err[i, j] + derr[i, j])
            sg = sv + prm[_ALPHA, j] * integral[i, j]
            s[i, j] = sv
            sigma[i, j] = sg
            abs_s[i, j] = abs(sv)
            if use_tanh:
                z[i, j] = sg * prm[_INVH, j]


@njit(**_JIT)
def _surfaces_obs(obs, prm, integral, use_tanh, err, derr, vel, acc, phi, theta,
                  s, sigma, abs_s, z):
    """:func:`_surfaces` on base observations ``obs`` ``(N, 33)``: unpacks ``E, E'``,
    ``q' = E' + q_d'``, ``q_d''`` and ``phi, theta`` in float64 first (as
    :func:`quadsmc_gym.wrappers.expert_step`)."""
    for i in range(obs.shape[0]):
        for j in range(6):
            derr[i, j] = np.float64(obs[i, _O_DERR + j])
            err[i, j] = np.float64(obs[i, _O_ERR + j])
            vel[i, j] = derr[i, j] + np.float64(obs[i, _O_VREF + j])
            acc[i, j] = np.float64(obs[i, _O_AREF + j])
        phi[i] = np.float64(obs[i, _O_ATT])
        theta[i] = np.float64(obs[i, _O_ATT + 1])
    _surfaces(err, derr, prm, integral, use_tanh, s, sigma, abs_s, z)


@njit(**_JIT)
def _gain(sigma, prm, kind, revert_from_barrier, dt, t, use_t, qa, steps, mode, excursions,
          t_bar, qhat_prev, qhat, mode_out, exc_out, t_bar_out):
    """``Qhat`` of this call and the schedule's state update (``BarrierAdaptiveNTSMC._gain``
    and ``_advance_gain``, and those of the other three controllers), row by row."""
    n = sigma.shape[0]
    if kind == KIND_BARRIER:
        for i in range(n):
            t_now = t[i] if use_t else steps[i] * dt
            for j in range(6):
                a = abs(sigma[i, j])
                m = mode[i, j]
                exc = excursions[i, j]
                tb = t_bar[i, j]
                if m == MODE_BARRIER and a >= prm[_EPS, j]:
                    if revert_from_barrier:  # restart eq. (29) from the last barrier value
                        qa[i, j] = qhat_prev[i, j]
                    m = MODE_REVERTED
                    exc += 1
                if m != MODE_BARRIER and a < prm[_THR, j]:
                    if math.isnan(tb):
                        tb = t_now
                    m = MODE_BARRIER
                mode_out[i, j] = m
                exc_out[i, j] = exc
                t_bar_out[i, j] = tb
                if m == MODE_BARRIER:  # eq. (30); Q_a held
                    qhat[i, j] = a / (prm[_EPS, j] - a)
                    qa[i, j] = qa[i, j] + 0.0
                else:  # eq. (28)/(29)
                    qhat[i, j] = qa[i, j]
                    qa[i, j] = qa[i, j] + prm[_DTELL, j] * a
    elif kind == KIND_ADAPTIVE:
        for i in range(n):
            for j in range(6):
                qhat[i, j] = qa[i, j]
                qa[i, j] = qa[i, j] + prm[_DTELL, j] * abs(sigma[i, j])
    else:
        for i in range(n):
            for j in range(6):
                qhat[i, j] = prm[_QFIX, j] if kind == KIND_FIXED else 0.0


@njit(**_JIT)
def _law(derr, vel, phi, theta, acc, s, sigma, pw, th, qhat, prm, use_tanh, robust,
         has_gyro, unit_kappa, dt, mass, uz_min, integral, u, u_eq, u_n):
    """Eq. (14) and (16)/(27), the inversion ``b(z) u = v`` (``u_z`` first, with the thrust
    guard) and the forward Euler step of the surface integral, row by row: ``u``, ``u_eq``,
    ``u_n`` are written, ``integral`` advanced in place."""
    n = derr.shape[0]
    for i in range(n):
        for j in range(6):
            # eq. (14): b u_eq = -f(z) + q_d'' - lam E'  (NominalModel.drift)
            dq = vel[i, j]
            f = (prm[_LIN, j] * dq + prm[_QUAD, j] * (dq * dq)
                 + prm[_CROSS, j] * (vel[i, _CA[j]] * vel[i, _CB[j]]))
            if has_gyro:
                f = f + prm[_GYRO, j] * vel[i, _GY[j]]
            f = f + prm[_CONST, j]
            u_eq[i, j] = (-f + acc[i, j]) - prm[_LAM, j] * derr[i, j]
            # eq. (16)/(27): b u_N = -(alpha sig(s)^{p/q} + (Qhat + mu) sw(sigma)) / kappa
            sig = _sign(s[i, j]) * pw[i, j]
            vn = prm[_ALPHA, j] * sig
            if robust:
                sw = th[i, j] if use_tanh else _sign(sigma[i, j])
                vn = vn + (qhat[i, j] + prm[_MU, j]) * sw
            u_n[i, j] = -vn if unit_kappa else -vn / prm[_KAPPA, j]  # x / 1 is x
            integral[i, j] = integral[i, j] + dt * sig
    for i in range(n):
        bz = math.cos(phi[i]) * math.cos(theta[i]) / mass
        uz = (u_eq[i, IZ] + u_n[i, IZ]) / bz
        uz_div = uz
        if abs(uz) < uz_min:
            uz_div = -uz_min if uz < 0.0 else uz_min
        bx = uz_div / mass
        for j in range(6):
            b = bz if j == IZ else (bx if j == IX or j == IY else prm[_BGAIN, j])
            u[i, j] = (u_eq[i, j] + u_n[i, j]) / b
            u_eq[i, j] = u_eq[i, j] / b
            u_n[i, j] = u_n[i, j] / b


@njit(**_JIT)
def _augment(obs, u, s, sigma, qhat, trim, half, low, high, include_qhat, aug, a_e):
    """The expert's action ``a_E = clip((u - trim) / half)`` (NaN -> 0) as float32 and the
    augmented observation ``[obs, a_E, s, sigma, (Qhat)]`` (NaN -> 0, clipped to
    ``[low, high]``, float32), row by row (:func:`quadsmc_gym.wrappers.expert_step`).

    The clip is ``np.clip``'s with array bounds: ``x if x > lo else lo``, then ``x if x < hi
    else hi`` (so a zero equal to a zero bound takes the bound's sign)."""
    n_obs = obs.shape[1]
    n_sig = 3 if include_qhat else 2
    # three separate passes over the rows: each one LLVM vectorises on its own
    for i in range(obs.shape[0]):
        for k in range(n_obs):
            v = np.float64(np.float32(obs[i, k]))
            v = 0.0 if math.isnan(v) else v
            v = v if v > low[k] else low[k]
            aug[i, k] = np.float32(v if v < high[k] else high[k])
    for i in range(obs.shape[0]):
        for j in range(6):
            a = (u[i, j] - trim[j]) / half[j]
            a = 0.0 if math.isnan(a) else a
            # np.clip with the scalar bounds +-1 (nonzero: no sign-of-zero question)
            a = -1.0 if a < -1.0 else a
            a = 1.0 if a > 1.0 else a
            ae = np.float32(a)
            a_e[i, j] = ae
            k = n_obs + j
            v = np.float64(ae)
            v = v if v > low[k] else low[k]
            aug[i, k] = np.float32(v if v < high[k] else high[k])
    for b in range(n_sig):
        src = s if b == 0 else (sigma if b == 1 else qhat)
        for i in range(obs.shape[0]):
            for j in range(6):
                k = n_obs + 6 + 6 * b + j
                v = src[i, j]
                v = 0.0 if math.isnan(v) else v
                v = v if v > low[k] else low[k]
                aug[i, k] = np.float32(v if v < high[k] else high[k])


@njit(**_JIT)
def _finish(derr, vel, phi, theta, acc, sig, pw, th, prm, kind, use_tanh, robust,
            revert_from_barrier, has_gyro, unit_kappa, dt, mass, uz_min, t, use_t, integral, qa,
            steps, mode, excursions, t_bar, qhat_prev, mode_out, exc_out, t_bar_out):
    """:func:`_gain`, :func:`_law` and the step count of one call; ``sig`` is the ``(6, N, 6)``
    block of ``s, sigma`` (read) and ``Qhat, u, u_eq, u_N`` (written)."""
    _gain(sig[1], prm, kind, revert_from_barrier, dt, t, use_t, qa, steps, mode, excursions,
          t_bar, qhat_prev, sig[2], mode_out, exc_out, t_bar_out)
    _law(derr, vel, phi, theta, acc, sig[0], sig[1], pw, th, sig[2], prm, use_tanh, robust,
         has_gyro, unit_kappa, dt, mass, uz_min, integral, sig[3], sig[4], sig[5])
    for i in range(steps.shape[0]):
        steps[i] += 1


@njit(**_JIT)
def _finish_obs(derr, vel, phi, theta, acc, sig, pw, th, prm, kind, use_tanh, robust,
                revert_from_barrier, has_gyro, unit_kappa, dt, mass, uz_min, integral, qa, steps,
                mode, excursions, t_bar, qhat_prev, mode_out, exc_out, t_bar_out, obs, trim,
                half, low, high, include_qhat, aug, a_e):
    """:func:`_finish` (with ``t`` counted) then :func:`_augment`."""
    _finish(derr, vel, phi, theta, acc, sig, pw, th, prm, kind, use_tanh, robust,
            revert_from_barrier, has_gyro, unit_kappa, dt, mass, uz_min, _NO_TIME, False,
            integral, qa, steps, mode, excursions, t_bar, qhat_prev, mode_out, exc_out,
            t_bar_out)
    _augment(obs, sig[3], sig[0], sig[1], sig[2], trim, half, low, high, include_qhat, aug,
             a_e)


class CompiledNTSMC:
    """The compiled core of one NTSMC controller (its gains, model and schedule as flat
    arrays); the controller keeps the states, this object only runs the passes on them.

    Parameters
    ----------
    ctrl : baselines.ntsmc._NTSMC
        The controller (read once: gains, nominal model, period, thrust guard, schedule).
    kind : int
        :data:`KIND_BARRIER`, :data:`KIND_ADAPTIVE`, :data:`KIND_FIXED` or
        :data:`KIND_EQUIVALENT`.
    """

    def __init__(self, ctrl, kind: int) -> None:
        if kind not in (KIND_BARRIER, KIND_ADAPTIVE, KIND_FIXED, KIND_EQUIVALENT):
            raise ValueError(f"kind must be one of 0, 1, 2, 3, got {kind!r}")
        model = ctrl.model
        prm = np.zeros((_N_ROWS, 6))
        prm[_LAM] = ctrl._lam
        prm[_KAPPA] = ctrl._kappa
        prm[_ALPHA] = ctrl._alpha
        prm[_MU] = ctrl._mu
        prm[_DTELL] = ctrl.dt * ctrl._ell  # the numpy backend's (dt * ell) * |sigma|
        prm[_EPS] = ctrl._eps
        prm[_THR] = ctrl._thr
        if kind == KIND_FIXED:
            prm[_QFIX] = ctrl.gains.array("Q")
        prm[_INVH] = ctrl._inv_h
        prm[_LIN] = model.lin
        prm[_QUAD] = model.quad
        prm[_CROSS] = model.cross
        prm[_GYRO] = model.gyro
        prm[_CONST] = model.const
        prm[_BGAIN, 3:] = model.attitude_gain
        self.prm = prm
        self.exponent = np.array(ctrl._exp, dtype=float)
        self.kind = int(kind)
        self.use_tanh = bool(ctrl._tanh)
        self.robust = bool(ctrl.robust)
        self.revert_from_barrier = bool(ctrl._revert_from_barrier)
        self.has_gyro = bool(model.has_gyro)
        self.unit_kappa = bool(np.all(prm[_KAPPA] == 1.0))
        self._work: tuple[np.ndarray, ...] | None = None
        self._bounds: tuple[np.ndarray, ...] | None = None
        self.dt = float(ctrl.dt)
        self.mass = float(model.mass)
        self.uz_min = float(ctrl._uz_min)

    # ---- scratch arrays (reused; never handed out) ------------------------------------------------
    def _scratch(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(4, n, 6)`` for ``E, E', q', q_d''``, ``(2, n)`` for ``phi, theta`` and ``(2, n, 6)``
        for ``|s|, sigma / h``, allocated once per batch size."""
        if self._work is None or self._work[0].shape[1] != n:
            self._work = (np.empty((4, n, 6)), np.empty((2, n)), np.empty((2, n, 6)))
        return self._work

    def _bounds64(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``low, high`` as float64 (converted once per pair of bound arrays)."""
        b = self._bounds
        if b is None or b[0] is not low or b[1] is not high:
            b = self._bounds = (low, high, np.asarray(low, dtype=np.float64),
                                np.asarray(high, dtype=np.float64))
        return b[2], b[3]

    def _outputs(self, ctrl, n: int):
        """Fresh arrays of this call's signals (as the numpy backend rebinds them): one
        ``(6, n, 6)`` block for ``s, sigma, Qhat, u, u_eq, u_N`` and the schedule's
        ``mode, excursions, t_bar`` (the old ones for the schedules that keep them)."""
        sig = np.empty((6, n, 6))
        if self.kind == KIND_BARRIER:
            ints = np.empty((2, n, 6), dtype=ctrl.mode.dtype)
            return sig, ints[0], ints[1], np.empty((n, 6))
        return sig, ctrl.mode, ctrl.excursions, ctrl.t_bar

    def _store(self, ctrl, sig, mode_out, exc_out, t_bar_out) -> None:
        ctrl.s, ctrl.sigma, ctrl.Qhat = sig[0], sig[1], sig[2]
        ctrl.u_eq, ctrl.u_N = sig[4], sig[5]
        ctrl.mode, ctrl.excursions, ctrl.t_bar = mode_out, exc_out, t_bar_out

    def compute(self, ctrl, error, error_rate, velocity, phi, theta, ref_acceleration,
                t=None) -> np.ndarray:
        """:meth:`baselines.ntsmc._NTSMC.compute` on ``ctrl``'s states (same arguments)."""
        n = ctrl.num
        err = _rows6(error, n, "error")
        derr = _rows6(error_rate, n, "error_rate")
        vel = _rows6(velocity, n, "velocity")
        acc = _rows6(ref_acceleration, n, "ref_acceleration")
        phi = _rows1(phi, n, "phi")
        theta = _rows1(theta, n, "theta")
        if t is None:
            t_arr, use_t = _NO_TIME, False
        else:
            t_arr, use_t = np.ascontiguousarray(ctrl._time(t), dtype=np.float64), True
        tmp = self._scratch(n)[2]
        sig, mode_out, exc_out, t_bar_out = self._outputs(ctrl, n)
        _surfaces(err, derr, self.prm, ctrl._integral, self.use_tanh, sig[0], sig[1], tmp[0],
                  tmp[1])
        pw = tmp[0] ** self.exponent  # numpy's power and tanh: the numpy backend's bits
        th = np.tanh(tmp[1]) if self.use_tanh else tmp[1]
        _finish(derr, vel, phi, theta, acc, sig, pw, th, self.prm, self.kind, self.use_tanh,
                self.robust, self.revert_from_barrier, self.has_gyro, self.unit_kappa, self.dt,
                self.mass, self.uz_min, t_arr, use_t, ctrl._integral, ctrl._qa, ctrl._steps,
                ctrl.mode, ctrl.excursions, ctrl.t_bar, ctrl.Qhat, mode_out, exc_out, t_bar_out)
        self._store(ctrl, sig, mode_out, exc_out, t_bar_out)
        return sig[3]

    def expert_step(self, ctrl, obs: np.ndarray, action_trim: np.ndarray,
                    action_half: np.ndarray, low: np.ndarray, high: np.ndarray,
                    include_qhat: bool) -> tuple[np.ndarray, np.ndarray]:
        """The residual env's expert step on base observations ``obs`` ``(N, 33)``: one call
        of ``ctrl`` (as :meth:`compute` with ``t=None``), then the augmented float32
        observations ``(N, len(low))`` and the float32 expert actions ``(N, 6)``."""
        n = ctrl.num
        o = obs if obs.dtype in (np.float32, np.float64) else obs.astype(np.float64)
        low64, high64 = self._bounds64(low, high)
        work, att, tmp = self._scratch(n)
        sig, mode_out, exc_out, t_bar_out = self._outputs(ctrl, n)
        _surfaces_obs(o, self.prm, ctrl._integral, self.use_tanh, work[0], work[1], work[2],
                      work[3], att[0], att[1], sig[0], sig[1], tmp[0], tmp[1])
        pw = tmp[0] ** self.exponent  # numpy's power and tanh: the numpy backend's bits
        th = np.tanh(tmp[1]) if self.use_tanh else tmp[1]
        aug = np.empty((n, low64.shape[0]), dtype=np.float32)
        a_e = np.empty((n, 6), dtype=np.float32)
        _finish_obs(work[1], work[2], att[0], att[1], work[3], sig, pw, th, self.prm, self.kind,
                    self.use_tanh, self.robust, self.revert_from_barrier, self.has_gyro,
                    self.unit_kappa, self.dt, self.mass, self.uz_min, ctrl._integral, ctrl._qa,
                    ctrl._steps, ctrl.mode, ctrl.excursions, ctrl.t_bar, ctrl.Qhat, mode_out,
                    exc_out, t_bar_out, o, action_trim, action_half, low64, high64,
                    include_qhat, aug, a_e)
        self._store(ctrl, sig, mode_out, exc_out, t_bar_out)
        return aug, a_e



def _rows6(a, n: int, name: str) -> np.ndarray:
    x = np.asarray(a, dtype=np.float64)
    if x.shape != (n, 6):
        raise ValueError(f"{name} must have shape ({n}, 6), got {x.shape}")
    return x


def _rows1(a, n: int, name: str) -> np.ndarray:
    x = np.asarray(a, dtype=np.float64)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {x.shape}")
    return x
