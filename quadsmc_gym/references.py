r"""Tracking references ``q_d(t)`` with exact first and second derivatives.

A :class:`Reference` is a **sum of terms** (``a + b``), each with a per-axis ``amplitude``
(or value) and a shape with exact derivatives; all of it is data that the compiled
:func:`quadsmc_gym._kernel.reference` evaluates (no Python call per step).

=============================  ==============================================================
term                           ``q_d`` (per axis, times the amplitude ``A_i``)
=============================  ==============================================================
:class:`Constant`              ``A_i``
:class:`Sinusoid`              ``A_i (alpha sin(w t + c) + beta cos(w t + c))``
:class:`Polynomial`            ``sum_k c_k (t - t0)^k`` (degree <= 5)
:class:`SmoothStep`            quintic ``10 tau^3 - 15 tau^4 + 6 tau^5``, ``tau = (t - t0)/T``
                               clipped to [0, 1] (the minimum-jerk rest-to-rest segment)
:class:`PiecewisePolynomial`   a polynomial per interval ``[b_j, b_{j+1})`` in ``t - b_j``;
                               held (value at the ends, zero derivatives) outside
=============================  ==============================================================

Constructors: :func:`paper` (Section 5), :func:`hover`, :func:`step`, :func:`circle`,
:func:`helix`, :func:`figure8`, :func:`waypoints` (waypoints joined by minimum-jerk
segments), :func:`piecewise_polynomial` and :func:`table` (a sampled series through a C2
cubic spline with zero end slopes).  ``Reference(kind, values)`` builds the five named kinds
from their positional parameters (``paper``, ``hover``, ``step``, ``circle``, ``figure8``).

The slow path: a callable ``f(t) -> (q_d, q_d', q_d'')`` (three times 6 values) is accepted as
a reference (:class:`CallableReference`); the simulator calls it once per control step per
env, in Python (tens of microseconds per step, against a few for the compiled step).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from . import _kernel
from ._layout import (
    N_RROW,
    N_RROW_PARAMS,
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
from .disturbances import _scalar, _vec6

__all__ = ["Reference", "RefTerm", "Constant", "Sinusoid", "Polynomial", "SmoothStep",
           "PiecewisePolynomial", "CallableReference", "as_reference", "paper", "hover", "step",
           "circle", "helix", "figure8", "waypoints", "piecewise_polynomial", "table"]

PROTOCOL = ("a reference must be a quadsmc_gym.references.Reference (or one of its terms) or a "
            "callable f(t) -> (q_d, q_d', q_d''), each 6 values")


@dataclass(frozen=True)
class RefTerm:
    """One term of a reference (see the module docstring)."""

    kind: ClassVar[str] = "term"

    def __post_init__(self) -> None:
        self._check()

    def _check(self) -> None:
        pass

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    def __add__(self, other) -> Reference:
        return Reference(terms=(self,)) + other

    @property
    def terms(self) -> tuple[RefTerm, ...]:
        return (self,)

    def evaluate(self, t):
        return Reference(terms=(self,)).evaluate(t)

    def _rows(self) -> list[tuple[int, np.ndarray, list]]:
        raise NotImplementedError


def _amp_rows(code: int, amp, params: list) -> list:
    return [(code, np.asarray(amp, dtype=float), params)] if np.any(np.asarray(amp)) else []


@dataclass(frozen=True)
class Constant(RefTerm):
    """``q_d = value`` (6 values, or a scalar for all axes)."""

    kind: ClassVar[str] = "constant"
    value: tuple[float, ...] = 0.0  # type: ignore[assignment]

    def _check(self) -> None:
        self._set("value", _vec6(self.kind, "value", self.value))

    def _rows(self):
        return _amp_rows(RT_CONST, self.value, [])


@dataclass(frozen=True)
class Sinusoid(RefTerm):
    """``A_i (sin_weight sin(omega t + phase) + cos_weight cos(omega t + phase))``."""

    kind: ClassVar[str] = "sinusoid"
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    omega: float = 1.0
    phase: float = 0.0
    sin_weight: float = 1.0
    cos_weight: float = 0.0

    def _check(self) -> None:
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))
        for name in ("omega", "phase", "sin_weight", "cos_weight"):
            self._set(name, _scalar(self.kind, name, getattr(self, name)))

    def _rows(self):
        return _amp_rows(RT_SINUSOID, self.amplitude,
                         [self.omega, self.phase, self.sin_weight, self.cos_weight])


@dataclass(frozen=True)
class Polynomial(RefTerm):
    """``A_i sum_k coefficients[k] (t - t0)^k`` (degree at most 5)."""

    kind: ClassVar[str] = "polynomial"
    coefficients: tuple[float, ...] = (0.0,)
    t0: float = 0.0
    amplitude: tuple[float, ...] = 1.0  # type: ignore[assignment]

    def _check(self) -> None:
        c = np.atleast_1d(np.asarray(self.coefficients, dtype=float))
        if c.ndim != 1 or not 1 <= c.size <= 6 or not np.isfinite(c).all():
            raise ValueError(f"{self.kind}.coefficients must be 1 to 6 finite numbers "
                             f"(degree <= 5), got {self.coefficients!r}")
        self._set("coefficients", tuple(c.tolist()))
        self._set("t0", _scalar(self.kind, "t0", self.t0))
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))

    def _rows(self):
        c = list(self.coefficients)
        return _amp_rows(RT_POLY, self.amplitude, [self.t0, len(c) - 1] + c)


@dataclass(frozen=True)
class SmoothStep(RefTerm):
    """``A_i s(tau)``, ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``, ``tau = (t - t_start)/rise_time``
    clipped to [0, 1]: from 0 to ``A_i`` with zero velocity and acceleration at both ends."""

    kind: ClassVar[str] = "smoothstep"
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    t_start: float = 0.0
    rise_time: float = 1.0

    def _check(self) -> None:
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))
        self._set("t_start", _scalar(self.kind, "t_start", self.t_start))
        self._set("rise_time", _scalar(self.kind, "rise_time", self.rise_time, lo=0.0,
                                       lo_open=True))

    def _rows(self):
        return _amp_rows(RT_SMOOTHSTEP, self.amplitude, [self.t_start, self.rise_time])


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial(RefTerm):
    """A polynomial per interval: ``A_i sum_k C[j, k] (t - b_j)^k`` on ``[b_j, b_{j+1})``;
    ``breaks`` strictly increasing (``m + 1`` of them), ``coefficients`` of shape
    ``(m, degree + 1)`` (all axes) or ``(m, degree + 1, 6)`` (per axis), lowest degree first.
    Outside ``[b_0, b_m]`` the value at the nearer end is held with zero derivatives."""

    kind: ClassVar[str] = "piecewise_polynomial"
    breaks: Any = None
    coefficients: Any = None
    amplitude: tuple[float, ...] = 1.0  # type: ignore[assignment]

    def _check(self) -> None:
        if self.breaks is None or self.coefficients is None:
            raise ValueError(f"{self.kind}.breaks and {self.kind}.coefficients are required")
        b = np.asarray(self.breaks, dtype=float)
        c = np.asarray(self.coefficients, dtype=float)
        if b.ndim != 1 or b.size < 2 or not np.isfinite(b).all() or not np.all(np.diff(b) > 0):
            raise ValueError(f"{self.kind}.breaks must be at least 2 finite, strictly increasing "
                             f"times, got {self.breaks!r}")
        m = b.size - 1
        if c.ndim not in (2, 3) or c.shape[0] != m or not 1 <= c.shape[1] <= 8 \
                or (c.ndim == 3 and c.shape[2] != 6):
            raise ValueError(f"{self.kind}.coefficients must have shape ({m}, degree + 1) or "
                             f"({m}, degree + 1, 6) with degree <= 7, got {c.shape}")
        if not np.isfinite(c).all():
            raise ValueError(f"{self.kind}.coefficients must be finite")
        b.flags.writeable = False
        c.flags.writeable = False
        self._set("breaks", b)
        self._set("coefficients", c)
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))

    def __eq__(self, other) -> bool:
        return (type(other) is PiecewisePolynomial and self.amplitude == other.amplitude
                and np.array_equal(self.breaks, other.breaks)
                and np.array_equal(self.coefficients, other.coefficients))

    __hash__ = None  # type: ignore[assignment]

    def _rows(self):
        m, k = self.coefficients.shape[:2]
        if self.coefficients.ndim == 2:
            return _amp_rows(RT_PPOLY, self.amplitude,
                             [self.breaks, m, np.ascontiguousarray(self.coefficients), k - 1])
        rows = []
        for i in range(6):
            if self.amplitude[i] != 0.0:
                a = np.zeros(6)
                a[i] = self.amplitude[i]
                rows.append((RT_PPOLY, a, [self.breaks, m,
                                           np.ascontiguousarray(self.coefficients[:, :, i]),
                                           k - 1]))
        return rows


REF_TERM_TYPES: dict[str, type[RefTerm]] = {c.kind: c for c in (
    Constant, Sinusoid, Polynomial, SmoothStep, PiecewisePolynomial)}


def _legacy_terms(kind: str, v: tuple[float, ...]) -> tuple[RefTerm, ...]:
    """The five named kinds as terms (the same floating-point operations as their former
    dedicated code, so their values are unchanged bit for bit)."""
    v = v + (0.0,) * (16 - len(v))
    if kind == "paper":
        px, py, pz, a_phi, a_th, c, psi, w = v[:8]
        return (Constant((px, py, pz, 0.0, 0.0, psi)),
                Sinusoid((0, 0, 0, a_phi, 0, 0), w, c, 1.0, 1.0),
                Sinusoid((0, 0, 0, 0, a_th, 0), w, c, 1.0, 0.0))
    if kind == "hover":
        return (Constant((v[0], v[1], v[2], 0.0, 0.0, v[3])),)
    if kind == "step":
        p0, p1, t0, rise, psi = v[0:3], v[3:6], v[6], v[7], v[8]
        if not rise > 0:
            raise ValueError(f"step rise_time must be in (0, inf), got {rise!r}")
        delta = tuple(b - a for a, b in zip(p0, p1, strict=True))
        return (Constant((*p0, 0.0, 0.0, psi)), SmoothStep((*delta, 0.0, 0.0, 0.0), t0, rise))
    if kind == "circle":
        cx, cy, cz, rad, w, vz, psi = v[:7]
        return (Constant((cx, cy, cz, 0.0, 0.0, psi)),
                Sinusoid((rad, 0, 0, 0, 0, 0), w, 0.0, 0.0, 1.0),
                Sinusoid((0, rad, 0, 0, 0, 0), w, 0.0, 1.0, 0.0),
                Polynomial((0.0, vz), 0.0, (0, 0, 1.0, 0, 0, 0)))
    if kind == "figure8":
        cx, cy, cz, a, w, psi = v[:6]
        return (Constant((cx, cy, cz, 0.0, 0.0, psi)),
                Sinusoid((a, 0, 0, 0, 0, 0), w, 0.0, 1.0, 0.0),
                Sinusoid((0, 0.5 * a, 0, 0, 0, 0), 2.0 * w, 0.0, 1.0, 0.0))
    raise AssertionError(kind)


_KINDS = ("paper", "hover", "step", "circle", "figure8")
_MAX_VALUES = 15


class Reference:
    """A reference trajectory: a sum of :class:`RefTerm` s.

    ``Reference(terms=(...))``, or ``Reference(kind, values)`` for a named kind (``paper``,
    ``hover``, ``step``, ``circle``, ``figure8``; positional parameters as in their
    constructors).  ``a + b`` composes.
    """

    __slots__ = ("kind", "values", "terms", "_packed")

    def __init__(self, kind: str = "custom", values: Sequence[float] = (), *,
                 terms: Sequence[RefTerm] | None = None) -> None:
        if terms is None:
            if kind not in _KINDS:
                raise ValueError(f"Reference.kind must be one of {sorted(_KINDS)}, got {kind!r}")
            vals = tuple(float(x) for x in values)
            if len(vals) > _MAX_VALUES or not all(math.isfinite(x) for x in vals):
                raise ValueError(f"Reference.values must be at most {_MAX_VALUES} finite "
                                 f"numbers, got {values!r}")
            terms = _legacy_terms(kind, vals)
        else:
            vals = ()
            terms = tuple(terms)
            for k, term in enumerate(terms):
                if not isinstance(term, RefTerm):
                    raise ValueError(f"Reference term {k} must be a RefTerm (one of "
                                     f"{sorted(REF_TERM_TYPES)}), got {type(term).__name__}")
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "terms", tuple(terms))
        object.__setattr__(self, "_packed", None)

    def __setattr__(self, name, value):
        raise AttributeError("Reference is immutable")

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__ if k != "_packed"}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "_packed", None)

    def __repr__(self) -> str:
        if self.values:
            return f"Reference({self.kind!r}, {self.values!r})"
        return f"Reference(terms={list(self.terms)!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Reference) and self.terms == other.terms

    def __hash__(self) -> int:
        return hash(tuple(type(t).__name__ for t in self.terms))

    def __add__(self, other) -> Reference:
        if isinstance(other, RefTerm):
            return Reference(terms=self.terms + (other,))
        if isinstance(other, Reference):
            return Reference(terms=self.terms + other.terms)
        return NotImplemented

    def pack(self) -> np.ndarray:
        """The kernel's reference block ``[n_rows, rows (n_rows x N_RROW), data]``."""
        if self._packed is None:
            object.__setattr__(self, "_packed", _pack(self.terms))
        return self._packed

    to_array = pack

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, q_d', q_d'')`` at time(s) ``t``; shapes ``t.shape + (6,)``."""
        tt = np.asarray(t, dtype=float)
        q, dq, ddq = _kernel.reference_series(np.atleast_1d(tt).ravel(), self.pack())
        shape = tt.shape + (6,)
        return q.reshape(shape), dq.reshape(shape), ddq.reshape(shape)


def _pack(terms) -> np.ndarray:
    rows = [row for term in terms for row in term._rows()]
    n = len(rows)
    size = 1 + n * N_RROW
    block = np.zeros((n, N_RROW))
    data = []
    prev = None
    for r, (code, amp, params) in enumerate(rows):
        row = block[r]
        row[R_TYPE] = code
        nz = np.flatnonzero(amp)
        row[R_LO] = nz[0] if nz.size else 0
        row[R_HI] = nz[-1] + 1 if nz.size else 0
        row[R_A : R_A + 6] = amp
        if len(params) > N_RROW_PARAMS:
            raise ValueError(f"internal: {len(params)} reference row parameters")
        for j, p in enumerate(params):
            if isinstance(p, np.ndarray):
                row[R_P + j] = size
                data.append(p.astype(float).ravel())
                size += p.size
            else:
                row[R_P + j] = p
        if code == RT_SINUSOID:  # same (omega, phase) as the previous sinusoid: reuse sin/cos
            key = (params[0], params[1])
            row[R_SHARE] = 1.0 if key == prev else 0.0
            prev = key
    return np.concatenate([[float(n)], block.ravel(), *data])


# =============================================================================================
# Constructors
# =============================================================================================
def paper(position=(0.25, 0.25, 0.5), phi_amplitude: float = 0.5, theta_amplitude: float = 0.5,
          phase: float = 2.0, psi: float = math.pi / 5, rate: float = 1.0) -> Reference:
    """Section 5 of the paper: constant position, ``phi_d = 0.5 (sin(t+2) + cos(t+2))``,
    ``theta_d = 0.5 sin(t+2)``, ``psi_d = pi/5``."""
    return Reference("paper", (*position, phi_amplitude, theta_amplitude, phase, psi, rate))


def hover(position=(0.0, 0.0, 1.0), psi: float = 0.0) -> Reference:
    return Reference("hover", (*position, psi))


def step(start=(0.0, 0.0, 0.5), end=(1.0, 1.0, 1.0), t_start: float = 1.0,
         rise_time: float = 2.0, psi: float = 0.0) -> Reference:
    if not rise_time > 0:
        raise ValueError(f"step rise_time must be in (0, inf), got {rise_time!r}")
    return Reference("step", (*start, *end, t_start, rise_time, psi))


def circle(center=(0.0, 0.0, 1.0), radius: float = 1.0, rate: float = 0.5,
           climb_rate: float = 0.0, psi: float = 0.0) -> Reference:
    return Reference("circle", (*center, radius, rate, climb_rate, psi))


def helix(center=(0.0, 0.0, 0.5), radius: float = 1.0, rate: float = 0.5,
          climb_rate: float = 0.05, psi: float = 0.0) -> Reference:
    return circle(center, radius, rate, climb_rate, psi)


def figure8(center=(0.0, 0.0, 1.0), half_width: float = 1.0, rate: float = 0.5,
            psi: float = 0.0) -> Reference:
    return Reference("figure8", (*center, half_width, rate, psi))


def _points(owner: str, times, points) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=float)
    p = np.asarray(points, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.isfinite(t).all() or not np.all(np.diff(t) > 0):
        raise ValueError(f"{owner}.times must be at least 2 finite, strictly increasing times, "
                         f"got {times!r}")
    if p.ndim == 1:
        p = p[:, None] * np.ones(6)
    if p.ndim != 2 or p.shape[0] != t.size or p.shape[1] not in (3, 6):
        raise ValueError(f"{owner}.points must have shape ({t.size}, 3) (positions) or "
                         f"({t.size}, 6), got {np.asarray(points).shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{owner}.points must be finite")
    if p.shape[1] == 3:
        p = np.concatenate([p, np.zeros((t.size, 3))], axis=1)
    return t, p


def waypoints(times, points) -> Reference:
    """Waypoints ``points[k]`` (3 positions or 6 coordinates) at ``times[k]``, joined by
    minimum-jerk segments (rest to rest: zero velocity and acceleration at every waypoint);
    ``points[0]`` before ``times[0]``, ``points[-1]`` after ``times[-1]``.  A sum of one
    :class:`Constant` and one :class:`SmoothStep` per segment."""
    t, p = _points("waypoints", times, points)
    terms: list[RefTerm] = [Constant(p[0])]
    for k in range(t.size - 1):
        terms.append(SmoothStep(p[k + 1] - p[k], t[k], t[k + 1] - t[k]))
    return Reference(terms=terms)


def piecewise_polynomial(breaks, coefficients, amplitude=1.0) -> Reference:
    """A :class:`PiecewisePolynomial` as a reference."""
    return Reference(terms=(PiecewisePolynomial(breaks, coefficients, amplitude),))


def table(times, values) -> Reference:
    """A sampled series ``values[k]`` (6 per time, or 3 positions) at ``times[k]`` through a
    cubic spline (C2) with zero slope at both ends, held outside; ``q_d'`` and ``q_d''`` are
    the spline's exact derivatives."""
    t, v = _points("table", times, values)
    coeffs = np.stack([_clamped_spline(t, v[:, i]) for i in range(6)], axis=2)
    return Reference(terms=(PiecewisePolynomial(t, coeffs),))


def _clamped_spline(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cubic spline coefficients ``(m, 4)`` (lowest first, in ``t - t_j``) through ``(t, y)``
    with ``y'(t_0) = y'(t_m) = 0``."""
    h = np.diff(t)
    delta = np.diff(y) / h
    n = t.size
    slope = np.zeros(n)
    if n > 2:  # tridiagonal system for the interior slopes (Thomas algorithm)
        sub = h[1:-1].copy()  # coefficient of m_{k-1} in row k (k = 1..n-2): h_k
        diag = 2.0 * (h[:-1] + h[1:])
        sup = h[:-2].copy()  # coefficient of m_{k+1}: h_{k-1}
        rhs = 3.0 * (h[1:] * delta[:-1] + h[:-1] * delta[1:])
        m = n - 2
        cp = np.zeros(m)
        dp = np.zeros(m)
        cp[0] = sup[0] / diag[0] if m > 1 else 0.0
        dp[0] = rhs[0] / diag[0]
        for k in range(1, m):
            den = diag[k] - sub[k - 1] * cp[k - 1]
            cp[k] = sup[k] / den if k < m - 1 else 0.0
            dp[k] = (rhs[k] - sub[k - 1] * dp[k - 1]) / den
        x = np.zeros(m)
        x[-1] = dp[-1]
        for k in range(m - 2, -1, -1):
            x[k] = dp[k] - cp[k] * x[k + 1]
        slope[1:-1] = x
    m0, m1 = slope[:-1], slope[1:]
    c = np.empty((n - 1, 4))
    c[:, 0] = y[:-1]
    c[:, 1] = m0
    c[:, 2] = (3.0 * delta - 2.0 * m0 - m1) / h
    c[:, 3] = (m0 + m1 - 2.0 * delta) / h**2
    return c


# =============================================================================================
# The slow path
# =============================================================================================
class CallableReference:
    """A callable ``f(t) -> (q_d, q_d', q_d'')`` (each 6 values) as a reference -- the slow
    path: the simulator calls it once per control step (and at reset), in Python."""

    def __init__(self, fn: Callable, name: str = "callable") -> None:
        if not callable(fn):
            raise ValueError(f"CallableReference needs a callable, got {type(fn).__name__}")
        self.fn = fn
        self.name = name

    def __call__(self, t: float) -> np.ndarray:
        v = self.fn(t)
        try:
            arr = np.asarray(v, dtype=float).reshape(18)
        except (TypeError, ValueError):
            raise ValueError("reference callable must return (q_d, q_d', q_d''), each 6 "
                             f"values, got {v!r}") from None
        if not np.isfinite(arr).all():
            raise ValueError(f"reference callable returned a non-finite value at t={t!r}")
        return arr

    def evaluate(self, t):
        tt = np.asarray(t, dtype=float)
        vals = np.array([self(float(x)) for x in np.atleast_1d(tt).ravel()]).reshape(-1, 3, 6)
        shape = tt.shape + (6,)
        return tuple(vals[:, k].reshape(shape) for k in range(3))

    def pack_at(self, t: float) -> np.ndarray:
        """Kernel block of one ``RT_SAMPLED`` row holding ``f(t)``."""
        row = np.zeros(N_RROW)
        row[R_TYPE] = RT_SAMPLED
        row[R_HI] = 6
        row[R_P] = 1 + N_RROW
        return np.concatenate([[1.0], row, self(t)])


def as_reference(obj):
    """``obj`` checked against the reference protocol (:data:`PROTOCOL`); a callable is wrapped
    in :class:`CallableReference`; anything else raises ``ValueError`` naming the protocol."""
    if isinstance(obj, (Reference, CallableReference)):
        return obj
    if isinstance(obj, RefTerm):
        return Reference(terms=(obj,))
    if callable(obj):
        f = CallableReference(obj)
        try:  # probed once at t = 0, so a wrong return is refused here
            f(0.0)
        except Exception as e:  # noqa: BLE001 -- reported with the protocol
            raise ValueError(f"{PROTOCOL}; the callable {obj!r} failed at t=0: {e}") from None
        return f
    raise ValueError(f"{PROTOCOL}; got {type(obj).__name__}")

