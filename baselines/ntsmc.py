r"""Nonsingular terminal sliding-mode controllers: the barrier-function adaptive expert of
Alattas et al. (2022) and its ablations, all sharing one vectorised core.

Surfaces (eq. (7), (8), (11))
-----------------------------
With ``E = q - q_d`` (eq. (7)), ``lambda = C2^-1 C1 = c1 / c2`` and ``kappa`` the surface scale,

.. math::

    s = \kappa\,(\lambda E + \dot E), \qquad
    \sigma = s + \alpha \int_0^t \mathrm{sig}(s)^{p/q}\,d\tau ,

``kappa = 1`` for ``surface="normalized"`` (``s = C2^-1 C1 E + E'``, the default, docs/design.md)
and ``kappa = c2`` for ``surface="literal"`` (eq. (8) as printed, ``s = C1 E + C2 E'``).

Control law (eq. (14)-(16), (27))
---------------------------------
For the plant ``q'' = f(z) + b(z) u + Delta`` (:mod:`baselines.base`) the input is
``u = u_eq + u_N`` with

.. math::

    b\,u_{eq} = -f(z) + \ddot q_d - \lambda \dot E, \qquad
    b\,u_N = -\frac{1}{\kappa}\Big(\alpha\,\mathrm{sig}(s)^{p/q} + (\hat Q + \mu)\,\mathrm{sw}(\sigma)\Big),

``sw = sgn`` (eq. (16)/(27)) or ``tanh(sigma / h)`` (Remark 3).  For ``kappa = 1`` these are
eq. (14) and (16)/(27) exactly as printed.  Substituting into the plant,

.. math::

    \dot s = \kappa\,(\lambda \dot E + f + b u + \Delta - \ddot q_d)
           = \kappa \Delta - \alpha\,\mathrm{sig}(s)^{p/q} - (\hat Q + \mu)\,\mathrm{sw}(\sigma),
    \qquad \dot\sigma = \dot s + \alpha\,\mathrm{sig}(s)^{p/q}
           = \kappa\Delta - (\hat Q + \mu)\,\mathrm{sw}(\sigma).

So with the default normalisation ``sigma' = Delta - (Qhat + mu) sgn(sigma)`` -- the closed
loop every Lyapunov proof of the paper (eq. (22), (34), (40)) uses.  The printed laws with the
literal surface would give ``sigma' = c2 (Delta - (Q + mu) sgn sigma) + (1 - c2) alpha sig(s)^{p/q}``
(the alpha terms do not cancel unless ``c2 = 1``), which is why the literal option divides the
robust part by ``c2``; then only ``c2 Delta`` reaches ``sigma`` (with ``c2 = 0.5`` the abrupt
``2.5 sin 2t`` gives ``1.25 < mu = 1.5`` and the adaptation is never exercised), and the band
``|sigma| < eps`` is ``1/c2`` times wider in normalised units.

Gain schedules
--------------
* :class:`BarrierAdaptiveNTSMC` (eq. (28)-(30), docs/design.md): per axis,
  ``mode 0`` (adaptive, before ``t_bar``): ``Qhat = Q_a``, ``Q_a' = l |sigma|`` (eq. (29)).
  The first sample with ``|sigma| < switch_fraction * eps`` is ``t_bar``; from then on
  ``mode 1`` (barrier): ``Qhat = |sigma| / (eps - |sigma|)`` (eq. (30)).  If, in sampled time,
  ``|sigma| >= eps`` while in mode 1 the barrier is undefined: ``mode 2`` (reverted) uses the
  adaptive law again, ``Qhat = Q_a``, ``Q_a' = l |sigma|``, and the axis returns to mode 1
  under the same rule that ended mode 0 (``|sigma| < switch_fraction * eps``, so the barrier
  restarts at a gain ``<= f / (1 - f)``, 1 for the default ``f = 1/2``); each entry into
  mode 2 is counted in ``excursions``.  ``Q_a`` is the adaptive gain's own state: it
  integrates eq. (29) whenever the adaptive law is in use (modes 0 and 2) and is held while
  the barrier is (``NTSMCGains.revert_gain = "adaptive"``, the default).  The alternative,
  ``revert_gain = "barrier"``, restarts ``Q_a`` from the last barrier value, which is
  unbounded as ``|sigma| -> eps``; measured on ``paper-abrupt`` at 100 Hz with ``sgn`` it
  enters mode 2 with ``Qhat = 832`` on theta and leaves the tilt limit at ``t = 2.2 s``,
  whereas the default keeps the episode alive (with ~130 excursions; at 1 kHz there are
  none and the two rules coincide).
* :class:`AdaptiveNTSMC`: eq. (29) forever (the gain only grows).
* :class:`FixedGainNTSMC`: Theorem 1, eq. (16), ``Qhat = Q`` known.
* :class:`EquivalentControl`: eq. (14) plus the ``alpha sig(s)^{p/q}`` term of eq. (16), no
  robust term (``Qhat + mu`` replaced by 0): ``sigma' = kappa Delta``, nothing rejects the
  disturbance.

Discretisation
--------------
Each call at ``t_k`` uses the internal states at ``t_k`` and then advances them by forward
Euler with the controller's period ``dt``:
``I_{k+1} = I_k + dt sig(s_k)^{p/q}`` and ``Q_a,{k+1} = Q_a,k + dt l |sigma_k|``.  Called every
``dt`` with the input held in between, the sampled closed loop then satisfies
``(sigma_{k+1} - sigma_k)/dt = kappa Delta(t_k) - (Qhat_k + mu) sw(sigma_k) + O(dt)``
(the ``alpha`` terms cancel exactly; ``tests/test_closed_loop.py`` checks this).

Backends
--------
``backend="numpy"`` (the default, the reference) runs :meth:`compute` as numpy array
operations on the batch.  ``backend="compiled"`` runs the same law as two numba passes
(:mod:`baselines._compiled`) around numpy's own ``power`` and ``tanh``; every other operation
is the same IEEE operation in the same order, so the two backends give the same bits (outputs,
signals and internal states; ``tests/test_compiled_expert.py``), at any batch size.  It costs
a fraction of the numpy backend on large batches and also runs the residual env's whole expert
step (:meth:`~BarrierAdaptiveNTSMC.compiled_expert_step`).  The four controllers of this module
have it; a subclass that changes the gain schedule (``_gain``, ``_advance_gain``, ...) runs on
``"numpy"`` only (:meth:`~BarrierAdaptiveNTSMC.supports_compiled`).  The closed-loop runner and
the registry build the numpy backend; the residual envs build the compiled one
(:data:`quadsmc_gym.wrappers.EXPERT_BACKEND`) unless ``expert_kwargs`` names a backend.
"""

from __future__ import annotations

import numpy as np

from quadsmc_gym.layout import N_OBS

from ._compiled import KIND_ADAPTIVE, KIND_BARRIER, KIND_EQUIVALENT, KIND_FIXED, CompiledNTSMC
from .base import (
    MODE_ADAPTIVE,
    MODE_BARRIER,
    MODE_FIXED,
    MODE_REVERTED,
    SIGNALS,
    Controller,
    sig_power,
)
from .gains import FixedGainNTSMCGains, NTSMCGains

__all__ = ["BarrierAdaptiveNTSMC", "AdaptiveNTSMC", "FixedGainNTSMC", "EquivalentControl",
           "BACKENDS"]

BACKENDS = ("numpy", "compiled")
"""Backends of the NTSMC controllers (module docstring, *Backends*)."""

_SCHEDULE = ("_gain", "_advance_gain", "_initial_gain", "compute", "robust", "initial_mode")
"""What a subclass must keep for the compiled backend to reproduce it."""


class _NTSMC(Controller):
    """Shared core of the NTSMC family; subclasses choose the gain ``Qhat`` (``_gain``)."""

    signals = SIGNALS
    gains_type: type = NTSMCGains
    initial_mode: int = MODE_FIXED
    robust: bool = True

    def __init__(self, params, gains: NTSMCGains | None = None, *, dt: float, num: int = 1,
                 thrust_floor: float = 0.01, backend: str = "numpy") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"{type(self).__name__}.backend must be one of {BACKENDS}, "
                             f"got {backend!r}")
        kind = self._compiled_kind() if backend == "compiled" else None
        if backend == "compiled" and kind is None:
            raise ValueError(f"{type(self).__name__}.backend='compiled' needs the gain schedule "
                             "of BarrierAdaptiveNTSMC, AdaptiveNTSMC, FixedGainNTSMC or "
                             "EquivalentControl (a subclass that changes it runs on "
                             "backend='numpy')")
        gains = self.gains_type() if gains is None else gains
        if not isinstance(gains, self.gains_type):
            raise ValueError(f"{type(self).__name__}.gains must be a {self.gains_type.__name__}, "
                             f"got {type(gains).__name__}")
        self.gains = gains
        c1, c2 = gains.array("c1"), gains.array("c2")
        self._lam = c1 / c2
        self._kappa = np.ones(6) if gains.surface == "normalized" else c2
        self._alpha = gains.array("alpha")
        self._exp = gains.exponent
        self._mu = gains.array("mu")
        self._ell = gains.array("ell")
        self._eps = gains.array("eps")
        self._thr = gains.switch_threshold
        self._qa0 = gains.array("q_a0")
        self._inv_h = 1.0 / gains.array("h")
        self._tanh = gains.switching == "tanh"
        self._revert_from_barrier = gains.revert_gain == "barrier"
        super().__init__(params, dt=dt, num=num, thrust_floor=thrust_floor)
        self.backend = backend
        """``"numpy"`` or ``"compiled"`` (module docstring, *Backends*)."""
        self._core = None
        if kind is not None:
            self._core = CompiledNTSMC(self, kind)

    @classmethod
    def supports_compiled(cls) -> bool:
        """Whether ``backend="compiled"`` is available: the class keeps the gain schedule of
        one of the four NTSMC controllers of this module."""
        return cls._compiled_kind() is not None

    @classmethod
    def _compiled_kind(cls) -> int | None:
        for known, kind in _COMPILED_KINDS.items():
            if all(getattr(cls, name) is getattr(known, name) for name in _SCHEDULE):
                return kind
        return None

    # ---- internal states ------------------------------------------------------------------
    def _allocate(self, num: int) -> None:
        z = np.zeros((num, 6))
        self._integral = z.copy()  # int_0^t sig(s)^{p/q} dtau, eq. (11)
        self._qa = z.copy()  # Q_a of eq. (29)
        self._steps = np.zeros(num, dtype=np.int64)
        self.s = z.copy()
        self.sigma = z.copy()
        self.Qhat = z.copy()
        self.u_eq = z.copy()
        self.u_N = z.copy()
        self.mode = np.full((num, 6), self.initial_mode, dtype=np.int64)
        self.excursions = np.zeros((num, 6), dtype=np.int64)
        self.t_bar = np.full((num, 6), np.nan)

    def _reset_rows(self, mask: np.ndarray) -> None:
        rows = np.flatnonzero(mask)  # indices once, not a scan of the mask per array
        self._integral[rows] = 0.0
        self._qa[rows] = self._qa0
        self._steps[rows] = 0
        for name in ("s", "sigma", "u_eq", "u_N"):
            getattr(self, name)[rows] = 0.0
        self.Qhat[rows] = self._initial_gain()
        self.mode[rows] = self.initial_mode
        self.excursions[rows] = 0
        self.t_bar[rows] = np.nan

    def _initial_gain(self) -> np.ndarray:
        return self._qa0

    # ---- gain schedule hooks --------------------------------------------------------------
    def _gain(self, abs_sigma: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``Qhat`` at this sample (may update ``mode``/``excursions``)."""
        raise NotImplementedError

    def _advance_gain(self, abs_sigma: np.ndarray) -> None:
        """Advance the gain's internal state by one period (forward Euler)."""

    # ---- the law --------------------------------------------------------------------------
    def compute(self, error, error_rate, velocity, phi, theta, ref_acceleration, t=None):
        """Eq. (14)+(16)/(27) with the gain schedule of the subclass (module docstring)."""
        if self._core is not None:
            return self._core.compute(self, error, error_rate, velocity, phi, theta,
                                      ref_acceleration, t)
        t_now = self._steps * self.dt if t is None else self._time(t)
        s = self._kappa * (self._lam * error + error_rate)  # eq. (8)
        sigma = s + self._alpha * self._integral  # eq. (11)
        abs_sigma = np.abs(sigma)
        qhat = self._gain(abs_sigma, t_now)
        sig = sig_power(s, self._exp)
        v_eq = -self.model.drift(velocity) + ref_acceleration - self._lam * error_rate  # eq. (14)
        v_n = self._alpha * sig
        if self.robust:
            sw = np.tanh(sigma * self._inv_h) if self._tanh else np.sign(sigma)
            v_n = v_n + (qhat + self._mu) * sw
        v_n = -v_n / self._kappa  # eq. (16)/(27)
        u, self.u_eq, self.u_N = self._invert(v_eq + v_n, phi, theta, (v_eq, v_n))
        # forward Euler of the internal states at the controller's period
        self._integral = self._integral + self.dt * sig
        self._advance_gain(abs_sigma)
        self._steps = self._steps + 1
        self.s, self.sigma, self.Qhat = s, sigma, qhat
        return u

    def compiled_expert_step(self, obs: np.ndarray, action_trim: np.ndarray,
                             action_half: np.ndarray, low: np.ndarray, high: np.ndarray,
                             include_qhat: bool) -> tuple[np.ndarray, np.ndarray]:
        """The residual env's expert step (:func:`quadsmc_gym.wrappers.expert_step`) in one
        compiled pass: call the law on the base observations ``obs`` ``(N, 33)`` (as
        :meth:`compute` with ``t=None``) and return the augmented float32 observations
        ``(N, len(low))`` -- ``obs``, ``a_E``, ``s``, ``sigma`` and (``include_qhat``)
        ``Qhat``, NaN -> 0, clipped to ``[low, high]`` -- and the expert's float32 actions
        ``a_E = clip((u - action_trim) / action_half, -1, 1)`` (NaN -> 0) ``(N, 6)``.
        Only for ``backend="compiled"``."""
        if self._core is None:
            raise ValueError(f"{type(self).__name__}.compiled_expert_step needs "
                             f"backend='compiled', got backend={self.backend!r}")
        o = np.asarray(obs)
        if o.ndim != 2 or o.shape != (self.num, N_OBS):
            raise ValueError(f"obs must have shape ({self.num}, {N_OBS}), got {o.shape}")
        trim = np.asarray(action_trim, dtype=float)
        half = np.asarray(action_half, dtype=float)
        if trim.shape != (6,) or half.shape != (6,):
            raise ValueError(f"action_trim and action_half must have shape (6,), got "
                             f"{trim.shape} and {half.shape}")
        size = N_OBS + (24 if include_qhat else 18)
        if np.shape(low) != (size,) or np.shape(high) != (size,):
            raise ValueError(f"low and high must have shape ({size},), got {np.shape(low)} "
                             f"and {np.shape(high)}")
        return self._core.expert_step(self, o, trim, half, low, high, bool(include_qhat))


class BarrierAdaptiveNTSMC(_NTSMC):
    """The expert: adaptive NTSMC with the barrier-function gain, eq. (7)-(30).

    Parameters
    ----------
    params : QuadParams or preset name
        Nominal model.
    gains : NTSMCGains, optional
        Defaults to Table 3 with the docs/design.md options (normalised surface, sgn,
        switch at ``eps / 2``).
    dt : float
        Controller period [s] (forward Euler of the internal states, module docstring).
    num : int
        Batch rows.
    thrust_floor : float
        Division guard of ``u_x, u_y`` (:mod:`baselines.base`).
    backend : {"numpy", "compiled"}
        How :meth:`compute` runs (module docstring, *Backends*): numpy array operations (the
        reference) or compiled passes, with the same bits.  The residual envs' expert is built
        with ``"compiled"``, in the single and in the vector env alike, so a residual policy
        is trained and evaluated on the same expert whichever env runs it.

    Attributes
    ----------
    s, sigma, Qhat, u_eq, u_N : (N, 6) float arrays, after each call
    mode : (N, 6) int array
        0 adaptive (before ``t_bar``), 1 barrier, 2 reverted outside the band.
    excursions : (N, 6) int array
        Number of times each axis left the band ``|sigma| < eps`` after ``t_bar``.
    t_bar : (N, 6) float array
        Time of the first switch to the barrier (NaN before).

    Examples
    --------
    >>> from quadsmc_gym import get_scenario
    >>> sc = get_scenario("paper-abrupt")
    >>> ctrl = BarrierAdaptiveNTSMC(sc.params, dt=1e-3)
    >>> u = ctrl(0.0, sc.initial_state, sc.reference.evaluate(0.0))
    >>> u.shape
    (6,)
    """

    initial_mode = MODE_ADAPTIVE

    def _gain(self, abs_sigma, t):
        mode = self.mode.copy()
        leave = (mode == MODE_BARRIER) & (abs_sigma >= self._eps)
        if leave.any():
            if self._revert_from_barrier:  # restart eq. (29) from the last barrier value
                self._qa = np.where(leave, self.Qhat, self._qa)
            mode[leave] = MODE_REVERTED
            self.excursions = self.excursions + leave
        enter = (mode != MODE_BARRIER) & (abs_sigma < self._thr)
        if enter.any():
            first = enter & np.isnan(self.t_bar)
            self.t_bar = np.where(first, t[:, None], self.t_bar)
            mode[enter] = MODE_BARRIER
        self.mode = mode
        barrier = mode == MODE_BARRIER
        den = np.where(barrier, self._eps - abs_sigma, 1.0)
        return np.where(barrier, abs_sigma / den, self._qa)  # eq. (28)/(30)

    def _advance_gain(self, abs_sigma):
        adaptive = self.mode != MODE_BARRIER
        self._qa = self._qa + np.where(adaptive, self.dt * self._ell * abs_sigma, 0.0)


class AdaptiveNTSMC(_NTSMC):
    """Ablation: the adaptive law eq. (29) forever, no barrier (the gain only grows).

    Same parameters and attributes as :class:`BarrierAdaptiveNTSMC`; ``mode`` is always 0 and
    ``excursions`` 0.
    """

    initial_mode = MODE_ADAPTIVE

    def _gain(self, abs_sigma, t):
        return self._qa

    def _advance_gain(self, abs_sigma):
        self._qa = self._qa + self.dt * self._ell * abs_sigma


class FixedGainNTSMC(_NTSMC):
    """Ablation: Theorem 1, eq. (16), with the known bound ``Q`` (:class:`FixedGainNTSMCGains`).

    ``Qhat = Q`` always; ``mode`` is -1 (no schedule).
    """

    gains_type = FixedGainNTSMCGains

    def _initial_gain(self):
        return self.gains.array("Q")

    def _gain(self, abs_sigma, t):
        return np.broadcast_to(self.gains.array("Q"), abs_sigma.shape).copy()


class EquivalentControl(_NTSMC):
    """Ablation: eq. (14) plus ``-alpha sig(s)^{p/q} / b`` of eq. (16), no robust term.

    ``sigma' = kappa Delta``: nothing rejects the disturbance, ``s`` settles where
    ``alpha sig(s)^{p/q} = kappa Delta``.  ``Qhat`` is 0 and ``mode`` -1.
    """

    robust = False

    def _initial_gain(self):
        return np.zeros(6)

    def _gain(self, abs_sigma, t):
        return np.zeros_like(abs_sigma)


_COMPILED_KINDS = {BarrierAdaptiveNTSMC: KIND_BARRIER, AdaptiveNTSMC: KIND_ADAPTIVE,
                   FixedGainNTSMC: KIND_FIXED, EquivalentControl: KIND_EQUIVALENT}
"""The classes the compiled backend reproduces, and their schedule in :mod:`._compiled`."""
