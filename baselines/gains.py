"""Controller gains: frozen, validated dataclasses (paper Table 3 defaults).

Every per-axis gain is stored as a 6-tuple in axis order ``(x, y, z, phi, theta, psi)``; a
scalar broadcasts to all six axes.  Use :meth:`array` to get a float64 ``(6,)`` array.  A bad
value raises ``ValueError`` naming the field, the value and the allowed range::

    >>> NTSMCGains(p=4)
    Traceback (most recent call last):
    ...
    ValueError: NTSMCGains.p must be odd positive integers (1, 3, 5, ...), got 4

Change a gain with :func:`dataclasses.replace` (``replace(NTSMCGains(), switching="tanh")``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "NTSMCGains",
    "FixedGainNTSMCGains",
    "PIDGains",
    "SURFACES",
    "SWITCHINGS",
    "REVERT_GAINS",
]

SURFACES = ("normalized", "literal")
"""``normalized``: ``s = C2^-1 C1 E + E'``; ``literal``: eq. (8) ``s = C1 E + C2 E'``."""
SWITCHINGS = ("sgn", "tanh")
"""``sgn(sigma)`` (eq. (16)/(27)) or ``tanh(sigma / h)`` (Remark 3)."""
REVERT_GAINS = ("adaptive", "barrier")
"""Gain the adaptive law restarts from when ``|sigma| >= eps`` after ``t_bar`` (docs/design.md)."""

Axis6 = Any  # a float or a sequence of 6 floats; stored as tuple[float, ...]


def _axis6(owner: str, name: str, value, *, low: float, low_open: bool = True,
           allow_inf: bool = False) -> tuple[float, ...]:
    """Broadcast ``value`` to 6 floats, each in ``(low, inf)`` (``[low, inf)`` if not
    ``low_open``); ``+inf`` itself only if ``allow_inf``."""
    rng = f"{'(' if low_open else '['}{low:g}, inf{']' if allow_inf else ')'}"
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (6,))
    except (TypeError, ValueError):
        raise ValueError(
            f"{owner}.{name} must be a scalar or 6 values in {rng}, got {value!r}"
        ) from None
    finite = np.isfinite(arr) | (allow_inf & np.isposinf(arr))
    above = arr > low if low_open else arr >= low
    if not np.all(finite & above):
        raise ValueError(f"{owner}.{name} must be in {rng} for every axis, got {value!r}")
    return tuple(float(v) for v in arr)


def _odd6(owner: str, name: str, value) -> tuple[int, ...]:
    """Broadcast ``value`` to 6 odd positive integers."""
    try:
        arr = np.broadcast_to(np.asarray(value), (6,))
        ints = arr.astype(np.int64)
        ok = bool(np.all(np.asarray(arr, dtype=float) == ints))
    except (TypeError, ValueError, OverflowError):
        ok, ints = False, None
    if not ok or np.any(ints < 1) or np.any(ints % 2 == 0):
        raise ValueError(f"{owner}.{name} must be odd positive integers (1, 3, 5, ...), got {value!r}")
    return tuple(int(v) for v in ints)


def _choice(owner: str, name: str, value, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{owner}.{name} must be one of {allowed}, got {value!r}")
    return value


class _GainsBase:
    """Shared helpers of the gain dataclasses."""

    def array(self, name: str) -> np.ndarray:
        """Field ``name`` as a fresh float64 ``(6,)`` array."""
        return np.array(getattr(self, name), dtype=float)

    def replace(self, **changes):
        """:func:`dataclasses.replace` (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class NTSMCGains(_GainsBase):
    r"""Gains of the nonsingular terminal sliding-mode family (eq. (8), (11), (16), (27)-(30)).

    Defaults are Table 3 of the paper; the options default to the decisions recorded in docs/design.md
    (the expert's design decisions).

    Attributes
    ----------
    c1, c2 : float or 6 floats, > 0
        ``C1, C2`` of the linear surface eq. (8) (diagonal, one entry per axis).  Table 3:
        0.5, 0.5.
    alpha : float or 6 floats, > 0
        ``alpha_i`` of the terminal surface eq. (11).  Table 3: 0.1.
    p, q : odd positive integers (scalar or 6)
        Exponent ``p_i/q_i`` of :math:`\mathrm{sig}(s)^{p/q}` in eq. (11), with
        ``0 < p/q < 2``.  Table 3: 5/3.  The paper asks ``1 < p/q < 2``; for such values the
        phase on ``sigma = 0`` (``s' = -alpha sig(s)^{p/q}``) is *not* finite-time (eq. (26)
        gives a negative time); ``p/q < 1`` (e.g. 3/5) is, see :attr:`finite_time_surface`.
    mu : float or 6 floats, > 0
        Reaching margin ``mu_i`` of eq. (16)/(27).  Table 3: 1.5.
    ell : float or 6 floats, > 0
        Adaptation rate ``l_i`` of eq. (29), ``Q_a' = l |sigma|``.  Table 3: 0.03.
    eps : float or 6 floats, > 0
        Barrier band ``epsilon_i`` of eq. (30).  Table 3: 0.03.
    q_a0 : float or 6 floats, >= 0
        ``Q_a(0)`` of eq. (29).  Table 3: 0.2.
    h : float or 6 floats, > 0
        Boundary-layer thickness of ``tanh(sigma / h)`` (Remark 3); used only when
        ``switching == "tanh"``.
    surface : {"normalized", "literal"}
        ``"normalized"`` (default): ``s = C2^-1 C1 E + E'``; with the printed laws (14), (16),
        (27) the closed loop is then exactly ``sigma' = Delta - (Qhat + mu) sgn(sigma)``
        (docs/design.md).  ``"literal"``: eq. (8) as printed, ``s = C1 E + C2 E'``, with the
        law re-derived for it so that ``sigma' = c2 Delta - (Qhat + mu) sgn(sigma)`` (see
        :mod:`baselines.ntsmc`).
    switching : {"sgn", "tanh"}
        The switching function of the robust term (Remark 3).
    switch_fraction : float in (0, 1]
        The adaptive phase of eq. (28) ends (``t_bar``) when ``|sigma|`` first drops below
        ``switch_fraction * eps`` (:attr:`switch_threshold`).  Default 0.5 (the original
        barrier-function method, Obeid et al. 2018, the paper's ref. [30]); 1.0 is the paper's
        literal rule, where the barrier is unbounded at the switch (docs/design.md).
    revert_gain : {"adaptive", "barrier"}
        After ``t_bar``, if ``|sigma| >= eps`` (possible in sampled time) the barrier is
        undefined and the adaptive law eq. (29) is used again until ``|sigma|`` is back below
        :attr:`switch_threshold` (docs/design.md).  ``"adaptive"`` (default): it resumes from
        the adaptive gain's own state ``Q_a`` (held while the barrier was in use);
        ``"barrier"``: from the last barrier value (unbounded near ``eps``; see
        :mod:`baselines.ntsmc` for the measured consequence).
    """

    c1: Axis6 = 0.5
    c2: Axis6 = 0.5
    alpha: Axis6 = 0.1
    p: Axis6 = 5
    q: Axis6 = 3
    mu: Axis6 = 1.5
    ell: Axis6 = 0.03
    eps: Axis6 = 0.03
    q_a0: Axis6 = 0.2
    h: Axis6 = 0.01
    surface: str = "normalized"
    switching: str = "sgn"
    switch_fraction: float = 0.5
    revert_gain: str = "adaptive"

    def __post_init__(self) -> None:
        own = type(self).__name__
        for name in ("c1", "c2", "alpha", "mu", "ell", "eps", "h"):
            object.__setattr__(self, name, _axis6(own, name, getattr(self, name), low=0.0))
        object.__setattr__(self, "q_a0", _axis6(own, "q_a0", self.q_a0, low=0.0, low_open=False))
        object.__setattr__(self, "p", _odd6(own, "p", self.p))
        object.__setattr__(self, "q", _odd6(own, "q", self.q))
        ratio = np.array(self.p, dtype=float) / np.array(self.q, dtype=float)
        if np.any(ratio >= 2.0):
            raise ValueError(
                f"{own}.p/q must be in (0, 2) for every axis (the paper uses 1 < p/q < 2, "
                f"eq. (11); p/q < 1 makes the sliding phase finite-time, eq. (26)), "
                f"got p={self.p}, q={self.q}"
            )
        _choice(own, "surface", self.surface, SURFACES)
        _choice(own, "switching", self.switching, SWITCHINGS)
        _choice(own, "revert_gain", self.revert_gain, REVERT_GAINS)
        f = self.switch_fraction
        if not (isinstance(f, (int, float)) and math.isfinite(f) and 0.0 < f <= 1.0):
            raise ValueError(f"{own}.switch_fraction must be in (0, 1], got {f!r}")
        object.__setattr__(self, "switch_fraction", float(f))

    @property
    def exponent(self) -> np.ndarray:
        """``p_i / q_i`` per axis."""
        return np.array(self.p, dtype=float) / np.array(self.q, dtype=float)

    @property
    def finite_time_surface(self) -> np.ndarray:
        """Per axis: is the phase on ``sigma = 0`` finite-time (``p/q < 1``, eq. (26))?"""
        return self.exponent < 1.0

    @property
    def switch_threshold(self) -> np.ndarray:
        """``|sigma|`` below which the adaptive phase ends: ``switch_fraction * eps``."""
        return self.switch_fraction * self.array("eps")


@dataclass(frozen=True)
class FixedGainNTSMCGains(NTSMCGains):
    """:class:`NTSMCGains` plus the known disturbance bound ``Q_i`` of Theorem 1, eq. (16).

    Attributes
    ----------
    Q : float or 6 floats, >= 0
        Fixed robust gain; Theorem 1 needs ``|Delta_i(t)| <= Q_i``.  Default 2.5: the bound of
        ``paper-abrupt`` (``max |2.5 sin 2t| = 2.5 >= max |1 - 0.1 sin 2t| = 1.1``) -- the
        smallest value for which the theorem holds; ``mu`` is the strict reaching margin
        (``sigma sigma' <= -mu |sigma|``, eq. (22)).
    """

    Q: Axis6 = 2.5

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "Q", _axis6(type(self).__name__, "Q", self.Q, low=0.0,
                                             low_open=False))


@dataclass(frozen=True)
class PIDGains(_GainsBase):
    r"""Per-axis PID on the tracking error, in units of acceleration (see :class:`baselines.PID`).

    ``a_i = -(kp_i E_i + ki_i \int E_i dt + kd_i E'_i)``; the integral is clipped to
    ``+-integral_limit_i`` (anti-windup).  Closed-loop characteristic polynomial per axis
    (drift ignored) ``s^3 + kd s^2 + kp s + ki``, stable iff ``kd kp > ki``.

    Defaults, tuned on ``paper-abrupt`` (1 kHz and 100 Hz, saturated or not): position
    ``(kp, ki, kd) = (49, 50, 14)``, attitude ``(200, 400, 100)``.  The attitude axes need a
    large ``kd``: the PID does not cancel the drag ``-K_fa phi'^2 / I_xx`` of eq. (1), which
    with Table 2's inertia is ``rho_5 = -14.5`` and *accelerates* negative rates; once
    ``|phi'| > kd / |rho_5|`` it outgrows the damping and the rate runs away (with
    ``kd = 50`` the angular rate limit is hit within 0.2 s).  ``kd dt < 2`` is needed at the
    control period ``dt`` (the defaults run at 100 Hz, not at 50 Hz).

    Attributes
    ----------
    kp : float or 6 floats, >= 0   [1/s^2]
    ki : float or 6 floats, >= 0   [1/s^3]
    kd : float or 6 floats, >= 0   [1/s]
    integral_limit : float or 6 floats, > 0 (inf allowed)   [m s or rad s]
    """

    kp: Axis6 = (49.0, 49.0, 49.0, 200.0, 200.0, 200.0)
    ki: Axis6 = (50.0, 50.0, 50.0, 400.0, 400.0, 400.0)
    kd: Axis6 = (14.0, 14.0, 14.0, 100.0, 100.0, 100.0)
    integral_limit: Axis6 = 5.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        for name in ("kp", "ki", "kd"):
            object.__setattr__(self, name, _axis6(own, name, getattr(self, name), low=0.0,
                                                  low_open=False))
        object.__setattr__(self, "integral_limit", _axis6(
            own, "integral_limit", self.integral_limit, low=0.0, allow_inf=True))
