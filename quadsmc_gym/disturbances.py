r"""Matched disturbances ``Delta_i(t)`` added to each of the six accelerations (eq. (6)).

A disturbance is a **sum of terms**.  Every term has a per-axis ``amplitude`` (a scalar or 6
values), a shape ``s(t)`` and an optional window: the term is active on ``[t_on, t_off)``
(default: always), or -- :meth:`Term.outside` -- everywhere except on that window,

.. math::

    \Delta_i(t) = \sum_k [\text{term } k \text{ active at } t] \; A_{k,i} \, s_k(t).

==================  ===========================================================================
term                ``s(t)`` (``A`` the per-axis amplitude)
==================  ===========================================================================
:class:`Constant`   ``1``
:func:`step`        ``1`` from ``t_on`` on (a constant with a window)
:func:`pulse`       ``1`` on ``[t_on, t_on + width)``
:class:`Harmonic`   ``offset + A sin(omega t + phase)`` (``omega``, ``phase`` scalars or per axis)
:class:`Square`     ``1`` for the first ``duty`` fraction of each ``period`` (from ``t0``), else
                    ``low`` (0: a burst train; -1: a bipolar square wave)
:class:`Ramp`       ``min(t, t_hold) - t_start`` for ``t >= t_start``, else 0 (``A`` the slope)
:class:`Gust`       ``(1 - cos(2 pi (t - t0)/T)) / 2`` on ``[t0, t0 + T)``, else 0 (1-cosine)
:class:`Table`      piecewise-linear through ``(times, values)`` (a recorded series; held
                    constant outside its time range)
:class:`Noise`      coloured Gaussian noise of standard deviation ``A``: white noise through a
                    first-order (``form="first-order"``) or Dryden (``form="dryden"``) forming
                    filter of time constant ``tau``, drawn at reset from the env's
                    ``np_random`` (or its own ``seed``) on a grid of step ``dt``, linearly
                    interpolated in between
==================  ===========================================================================

``a + b`` composes terms and disturbances; terms are summed in their order.  All of it is data:
:meth:`Disturbance.pack` writes a term table (one row per term and group of axes that share
the shape's parameters) and a data buffer (tables, noise samples) that the compiled
:func:`quadsmc_gym._kernel.disturbance` evaluates inside the RK4 step, with no Python call.

The paper's cases are written in these terms (``paper_nominal``: ``Harmonic(1, -0.1, 2)``;
``paper_abrupt``: the same outside ``[10, 15)`` plus ``Harmonic(0, 2.5, 2)`` on it) and give
the same numbers, bit for bit, as the fixed "base harmonic plus windowed burst" they replace.

Random families (:class:`RandomSinusoid`, :class:`RandomStep`, :class:`RandomBurst`) draw a :class:`Disturbance`
with ``sample(rng)`` from the generator they are given (the env's ``np_random``) and from
nothing else; so does a disturbance with :class:`Noise` terms.  Deterministic disturbances
return themselves from ``sample``.

The slow path: a Python callable ``f(t) -> 6 values`` (or ``f(t, state)``) is accepted as a
disturbance (:class:`CallableDisturbance`).  The simulator calls it ``2 n_sub + 1`` times per
control step (at the RK4 nodes and midpoints; ``state`` is the state at the start of the
control interval) and hands the values to the kernel: about 0.1 ms per control step at the
default rates (21 calls), against a few microseconds for the whole compiled step.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from . import _kernel
from ._layout import (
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
    N_DROW_PARAMS,
)

__all__ = [
    "Term",
    "Constant",
    "Harmonic",
    "Square",
    "Ramp",
    "Gust",
    "Table",
    "Noise",
    "Disturbance",
    "CallableDisturbance",
    "RandomSinusoid",
    "RandomStep",
    "RandomBurst",
    "BURST_SHAPES",
    "as_disturbance",
    "disturbance_from_spec",
    "TERM_TYPES",
    "zero",
    "paper_nominal",
    "paper_abrupt",
    "step",
    "pulse",
    "impulse",
    "ramp",
    "gust",
    "square",
    "table",
    "noise",
]

PROTOCOL = ("a disturbance must be a Term or Disturbance (quadsmc_gym.disturbances), a callable "
            "f(t) -> 6 values (or f(t, state)), or a random family with sample(rng) returning "
            "one of these")


# ---- validation helpers ----------------------------------------------------------------------
def _vec6(owner: str, name: str, value, *, lo: float = -math.inf, lo_open: bool = False,
          allow_inf: bool = False) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
        # (np.broadcast_to is slow, and random families build these at every reset)
        if arr.ndim == 0:
            arr = np.full(6, arr)
        elif arr.shape != (6,):
            arr = np.broadcast_to(arr, (6,))
    except (ValueError, TypeError):
        raise ValueError(f"{owner}.{name} must be a scalar or 6 values, got {value!r}") from None
    if np.isnan(arr).any() or (not allow_inf and not np.isfinite(arr).all()):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    if (arr <= lo).any() if lo_open else (arr < lo).any():
        raise ValueError(f"{owner}.{name} must be in {'(' if lo_open else '['}{lo}, inf), "
                         f"got {value!r}")
    return tuple(arr.tolist())


def _scalar(owner: str, name: str, value, *, lo: float = -math.inf, hi: float = math.inf,
            lo_open: bool = False, hi_open: bool = False, allow_inf: bool = False,
            required: bool = False) -> float:
    if value is None and required:
        raise ValueError(f"{owner}.{name} is required (a number), got None")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    v = float(value)
    ok = not math.isnan(v) and (allow_inf or math.isfinite(v))
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        raise ValueError(f"{owner}.{name} must be a {'' if allow_inf else 'finite '}number in "
                         f"{rng}, got {value!r}")
    return v


# =============================================================================================
# Terms
# =============================================================================================
@dataclass(frozen=True)
class Term:
    """One term ``A_i s(t)`` of a disturbance, active on ``[t_on, t_off)`` (or outside it).

    Subclasses define the shape; every term has the keyword-only window fields ``t_on``
    (default ``-inf``), ``t_off`` (default ``inf``) and ``outside_window`` (default ``False``).
    """

    kind: ClassVar[str] = "term"
    _code: ClassVar[int] = -1

    t_on: float = field(default=-math.inf, kw_only=True)
    t_off: float = field(default=math.inf, kw_only=True)
    outside_window: bool = field(default=False, kw_only=True)

    def __post_init__(self) -> None:
        on = _scalar(self.kind, "t_on", self.t_on, allow_inf=True)
        off = _scalar(self.kind, "t_off", self.t_off, allow_inf=True)
        if off < on:
            raise ValueError(f"{self.kind}: the window needs t_on <= t_off, got t_on={on!r}, "
                             f"t_off={off!r}")
        object.__setattr__(self, "t_on", on)
        object.__setattr__(self, "t_off", off)
        object.__setattr__(self, "outside_window", bool(self.outside_window))
        self._check()

    def _check(self) -> None:  # field validation of the subclass
        pass

    def __getstate__(self):  # (without the caches of the kernel rows and step tables)
        return {k: v for k, v in self.__dict__.items()
                if k not in ("_kernel_rows", "_step_tables")}

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    # ---- composition ---------------------------------------------------------------------
    def during(self, t_on: float, t_off: float = math.inf) -> Term:
        """This term active only on ``[t_on, t_off)``."""
        return dataclasses.replace(self, t_on=t_on, t_off=t_off, outside_window=False)

    def outside(self, t_on: float, t_off: float) -> Term:
        """This term active everywhere except on ``[t_on, t_off)``."""
        return dataclasses.replace(self, t_on=t_on, t_off=t_off, outside_window=True)

    def __add__(self, other) -> Disturbance:
        return Disturbance((self,)) + other

    def __radd__(self, other) -> Disturbance:
        if other == 0:  # sum([...])
            return Disturbance((self,))
        return NotImplemented

    @property
    def terms(self) -> tuple[Term, ...]:
        return (self,)

    # ---- the Disturbance protocol (a term is a disturbance of one term) --------------------
    def sample(self, rng: np.random.Generator | None = None, horizon: float | None = None):
        return Disturbance((self,)).sample(rng, horizon) if self._random else self

    def evaluate(self, t) -> np.ndarray:
        return Disturbance((self,)).evaluate(t)

    def pack(self, rates: tuple[float, int] | None = None) -> np.ndarray:
        return Disturbance((self,)).pack(rates)

    _random: ClassVar[bool] = False

    def to_spec(self) -> dict[str, Any]:
        """A plain dict (``{"type": kind, ...}``) that :func:`disturbance_from_spec` reads."""
        out: dict[str, Any] = {"type": self.kind}
        for f in dataclasses.fields(self):
            if f.name.startswith("_"):
                continue
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    # ---- rows -----------------------------------------------------------------------------
    def _rows(self) -> list[tuple[int, np.ndarray, list]]:
        """``(type code, per-axis amplitudes (6), params)`` of each kernel row; a param may be
        an array (it goes to the data buffer and the row holds its offset)."""
        raise NotImplementedError


def _grouped(code: int, amp, per_axis: Sequence[Sequence[float]]) -> list:
    """One row per distinct parameter tuple over the axes with a nonzero amplitude."""
    amp = np.asarray(amp, dtype=float)
    groups: dict[tuple, list[int]] = {}
    for i in range(6):
        if amp[i] != 0.0:
            groups.setdefault(tuple(p[i] for p in per_axis), []).append(i)
    rows = []
    for params, axes in groups.items():
        a = np.zeros(6)
        a[axes] = amp[axes]
        rows.append((code, a, list(params)))
    return rows


@dataclass(frozen=True)
class Constant(Term):
    """``A_i`` (a step or a pulse is a constant with a window)."""

    kind: ClassVar[str] = "constant"
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]

    def _check(self) -> None:
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))

    def _rows(self):
        return _grouped(DT_CONST, self.amplitude, [])


@dataclass(frozen=True)
class Harmonic(Term):
    """``offset_i + A_i sin(omega_i t + phase_i)``; each field a scalar or 6 values.

    (Two kernel rows: a constant ``offset`` and the sine, in that order.)"""

    kind: ClassVar[str] = "harmonic"
    offset: tuple[float, ...] = 0.0  # type: ignore[assignment]
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    omega: tuple[float, ...] = 0.0  # type: ignore[assignment]
    phase: tuple[float, ...] = 0.0  # type: ignore[assignment]

    def _check(self) -> None:
        for name in ("offset", "amplitude", "omega", "phase"):
            self._set(name, _vec6(self.kind, name, getattr(self, name)))

    def to_array(self) -> np.ndarray:
        return np.concatenate([self.offset, self.amplitude, self.omega, self.phase])

    def _rows(self):
        # one row per distinct (omega, phase) over the axes with a nonzero amplitude or offset;
        # an offset-only term is a constant row
        amp = np.asarray(self.amplitude)
        off = np.asarray(self.offset)
        if not amp.any():
            return _grouped(DT_CONST, off, [])
        groups: dict[tuple, list[int]] = {}
        for i in range(6):
            if amp[i] != 0.0 or off[i] != 0.0:
                groups.setdefault((self.omega[i], self.phase[i]), []).append(i)
        rows = []
        for (w, ph), axes in groups.items():
            a = np.zeros(6)
            b = np.zeros(6)
            a[axes] = amp[axes]
            b[axes] = off[axes]
            rows.append((DT_HARMONIC, a, [w, ph], b, axes))
        return rows


@dataclass(frozen=True)
class Square(Term):
    """``A_i`` for the first ``duty`` fraction of each ``period`` counted from ``t0``, else
    ``low * A_i`` (``low = 0``: a burst train; ``low = -1``: a bipolar square wave)."""

    kind: ClassVar[str] = "square"
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    period: float | None = None
    duty: float = 0.5
    t0: float = 0.0
    low: float = 0.0

    def _check(self) -> None:
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))
        self._set("period", _scalar(self.kind, "period", self.period, lo=0.0, lo_open=True,
                                    required=True))
        self._set("duty", _scalar(self.kind, "duty", self.duty, lo=0.0, hi=1.0, lo_open=True,
                                  hi_open=True))
        self._set("t0", _scalar(self.kind, "t0", self.t0))
        self._set("low", _scalar(self.kind, "low", self.low))

    def _rows(self):
        return _grouped(DT_SQUARE, self.amplitude, [[self.period] * 6, [self.duty] * 6,
                                                    [self.t0] * 6, [self.low] * 6])


@dataclass(frozen=True)
class Ramp(Term):
    """``slope_i (min(t, t_hold) - t_start)`` for ``t >= t_start``, 0 before: a ramp that holds
    its value from ``t_hold`` on (``t_hold = inf``: it never stops)."""

    kind: ClassVar[str] = "ramp"
    slope: tuple[float, ...] = 0.0  # type: ignore[assignment]
    t_start: float = 0.0
    t_hold: float = math.inf

    def _check(self) -> None:
        self._set("slope", _vec6(self.kind, "slope", self.slope))
        self._set("t_start", _scalar(self.kind, "t_start", self.t_start))
        self._set("t_hold", _scalar(self.kind, "t_hold", self.t_hold, lo=self.t_start,
                                    allow_inf=True))

    def _rows(self):
        return _grouped(DT_RAMP, self.slope, [[self.t_start] * 6, [self.t_hold] * 6])


@dataclass(frozen=True)
class Gust(Term):
    """1-cosine gust ``A_i (1 - cos(2 pi (t - t0)/duration)) / 2`` on ``[t0, t0 + duration)``,
    0 elsewhere (peak ``A_i`` at ``t0 + duration/2``; continuous at both ends)."""

    kind: ClassVar[str] = "gust"
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    t0: float | None = None
    duration: float | None = None

    def _check(self) -> None:
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))
        self._set("t0", _scalar(self.kind, "t0", self.t0, required=True))
        self._set("duration", _scalar(self.kind, "duration", self.duration, lo=0.0,
                                      lo_open=True, required=True))

    def _rows(self):
        w = 2.0 * math.pi / self.duration
        return _grouped(DT_GUST, self.amplitude, [[self.t0] * 6, [w] * 6,
                                                  [self.t0 + self.duration] * 6])


def _table_arrays(owner: str, times, values) -> tuple[np.ndarray, np.ndarray]:
    if times is None:
        raise ValueError(f"{owner}.times is required (strictly increasing finite times), got None")
    if values is None:
        raise ValueError(f"{owner}.values is required (len(times) or len(times) x 6 finite "
                         "numbers), got None")
    try:
        t = np.asarray(times, dtype=float)
        v = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.times and values must be numbers, got {times!r}, "
                         f"{values!r}") from None
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{owner}.times must be a 1-D sequence of at least 2 times, got shape "
                         f"{t.shape}")
    if not np.isfinite(t).all() or not np.all(np.diff(t) > 0):
        raise ValueError(f"{owner}.times must be finite and strictly increasing, got {times!r}")
    if v.shape not in ((t.size,), (t.size, 6)):
        raise ValueError(f"{owner}.values must have shape ({t.size},) or ({t.size}, 6), got "
                         f"{v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{owner}.values must be finite")
    t.flags.writeable = False
    v.flags.writeable = False
    return t, v


@dataclass(frozen=True, eq=False)
class Table(Term):
    """Piecewise-linear interpolation of a recorded series ``(times, values)`` times
    ``amplitude`` (default 1); ``values`` of shape ``(n,)`` (all axes) or ``(n, 6)``; held at
    the first / last value outside ``[times[0], times[-1]]`` (``np.interp``)."""

    kind: ClassVar[str] = "table"
    times: Any = None
    values: Any = None
    amplitude: tuple[float, ...] = 1.0  # type: ignore[assignment]

    def _check(self) -> None:
        t, v = _table_arrays(self.kind, self.times, self.values)
        self._set("times", t)
        self._set("values", v)
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude))

    def __eq__(self, other) -> bool:
        return (type(other) is Table and np.array_equal(self.times, other.times)
                and np.array_equal(self.values, other.values)
                and self.amplitude == other.amplitude
                and (self.t_on, self.t_off, self.outside_window)
                == (other.t_on, other.t_off, other.outside_window))

    __hash__ = None  # type: ignore[assignment]

    def _rows(self):
        n = self.times.size
        if self.values.ndim == 1:
            amp = np.asarray(self.amplitude)
            return [(DT_TABLE, amp, [self.times, n, self.values, 1.0])] if amp.any() else []
        amp = np.asarray(self.amplitude)
        return [(DT_TABLE, amp, [self.times, n, np.ascontiguousarray(self.values), 6.0])] \
            if amp.any() else []


NOISE_FORMS = ("first-order", "dryden")


@dataclass(frozen=True, eq=False)
class Noise(Term):
    r"""Seeded coloured Gaussian noise of stationary standard deviation ``amplitude`` per axis
    (independent axes).

    ``form="first-order"``: white noise through ``1 / (1 + tau s)`` (Gauss-Markov; the
    longitudinal Dryden form).  ``form="dryden"``: through the lateral/vertical Dryden form
    ``(1 + sqrt(3) tau s) / (1 + tau s)^2`` (MIL-F-8785C, ``tau = L / V``).  The process is
    sampled exactly (the filter's exact discretisation, stationary start) on the grid
    ``t = 0, dt, 2 dt, ...`` up to the episode's horizon and interpolated linearly in between,
    so within an episode it is a deterministic function of ``t`` (every RK4 stage sees the same
    value at the same time).  Autocorrelation ``exp(-xi/tau)`` (first order) and
    ``(1 - xi/(2 tau)) exp(-xi/tau)`` (Dryden) at lag ``xi``.  The samples are drawn by :meth:`Disturbance.sample` from the
    env's ``np_random`` at each reset (same seed, same gusts), or from ``seed`` if given (the
    same gusts in every episode).  Held at the last sample beyond the grid.
    """

    kind: ClassVar[str] = "noise"
    _random: ClassVar[bool] = True
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    tau: float | None = None
    form: str = "first-order"
    dt: float = 0.01
    duration: float | None = None
    seed: int | None = None
    samples: Any = field(default=None, repr=False)

    def _check(self) -> None:
        self._set("amplitude", _vec6(self.kind, "amplitude", self.amplitude, lo=0.0))
        self._set("tau", _scalar(self.kind, "tau", self.tau, lo=0.0, lo_open=True, required=True))
        if self.form not in NOISE_FORMS:
            raise ValueError(f"{self.kind}.form must be one of {NOISE_FORMS}, got {self.form!r}")
        self._set("dt", _scalar(self.kind, "dt", self.dt, lo=0.0, lo_open=True))
        if self.duration is not None:
            self._set("duration", _scalar(self.kind, "duration", self.duration, lo=0.0,
                                          lo_open=True))
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, (int, np.integer))
                                      or self.seed < 0):
            raise ValueError(f"{self.kind}.seed must be None or an integer >= 0, got "
                             f"{self.seed!r}")
        if self.samples is not None:
            s = np.asarray(self.samples, dtype=float)
            if s.ndim != 2 or s.shape[1] != 6 or s.shape[0] < 2 or not np.isfinite(s).all():
                raise ValueError(f"{self.kind}.samples must be finite with shape (n >= 2, 6), "
                                 f"got {s.shape}")
            s.flags.writeable = False
            self._set("samples", s)

    def __eq__(self, other) -> bool:
        return self is other

    __hash__ = object.__hash__

    def to_spec(self) -> dict[str, Any]:
        out = super().to_spec()
        out.pop("samples")
        return out

    def draw(self, rng: np.random.Generator | None, horizon: float | None = None) -> Noise:
        """This term with its samples drawn (unit variance, scaled by ``amplitude`` in the
        kernel) from ``seed`` if set, else from ``rng``, on ``[0, duration or horizon]``."""
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        if rng is None:
            raise ValueError("noise: a noise term needs a seed source: seed=<int>, or the "
                             "generator of sample(rng) (the env's np_random at reset); got "
                             "neither")
        samples = _coloured(rng, self._n_samples(horizon), self.dt, self.tau, self.form,
                            self._axes())
        samples.flags.writeable = False
        return self._with_samples(samples)

    def _axes(self) -> tuple[int, ...]:
        """The axes the term acts on (nonzero amplitude): the axes whose samples are drawn."""
        return tuple(i for i, v in enumerate(self.amplitude) if v != 0.0)

    def _n_samples(self, horizon: float | None) -> int:
        """The number of grid samples drawn on ``[0, duration or horizon]``."""
        span = self.duration if self.duration is not None else horizon
        if span is None:
            raise ValueError("noise.duration is required when no horizon is given (the env "
                             "passes its episode length)")
        return int(math.ceil(span / self.dt - 1e-9)) + 2

    def _with_samples(self, samples: np.ndarray, fields: dict | None = None) -> Noise:
        """A copy with ``samples``, without re-running the checks (the fields are this term's,
        the samples finite by construction; at every reset of a noisy episode); ``fields``:
        :meth:`_fields` if the caller has it."""
        new = object.__new__(Noise)
        new.__dict__.update(self._fields() if fields is None else fields)
        new.__dict__["samples"] = samples
        return new

    def _fields(self) -> dict:
        """The attributes a drawn copy inherits (not the per-term caches)."""
        return {k: v for k, v in self.__dict__.items() if k not in _TERM_CACHES}

    def _rows(self):
        if self.samples is None:
            raise ValueError("noise: samples not drawn -- a noise term needs a seed source: give "
                             "it seed=<int> or draw it with Disturbance.sample(rng) (the env "
                             "does at reset)")
        s = self.samples
        amp = np.asarray(self.amplitude)
        return [(DT_NOISE, amp, [np.ascontiguousarray(s), s.shape[0], 1.0 / self.dt])] \
            if amp.any() else []


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` of small matrices summed term by term in index order: the same bits on every
    host (a BLAS kernel's order and fused multiply-adds depend on the CPU it dispatches to)."""
    n, k = a.shape
    m = b.shape[1]
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            v = 0.0
            for c in range(k):
                v += float(a[i, c]) * float(b[c, j])
            out[i, j] = v
    return out


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential (scaling and squaring with a Taylor series; small matrices)."""
    norm = max(sum(abs(float(x)) for x in row) for row in a)
    k = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    b = a / 2.0**k
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for j in range(1, 20):
        term = _matmul(term, b) / j
        out = out + term
    for _ in range(k):
        out = _matmul(out, out)
    return out


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``x`` of ``a x = b`` for a small square ``a`` (Gaussian elimination with partial
    pivoting, in index order: host-independent bits, unlike LAPACK)."""
    n = a.shape[0]
    m = [[float(v) for v in row] + [float(r)] for row, r in zip(a, b, strict=True)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        for r in range(c + 1, n):
            f = m[r][c] / m[c][c]
            for j in range(c, n + 1):
                m[r][j] -= f * m[c][j]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        v = m[r][n]
        for j in range(r + 1, n):
            v -= m[r][j] * x[j]
        x[r] = v / m[r][r]
    return np.array(x)


def _cholesky2(p: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of a symmetric positive definite 2 x 2 matrix."""
    l00 = math.sqrt(float(p[0, 0]))
    l10 = float(p[1, 0]) / l00
    return np.array([[l00, 0.0], [l10, math.sqrt(max(float(p[1, 1]) - l10 * l10, 0.0))]])


def _coloured(rng: np.random.Generator, n: int, dt: float, tau: float, form: str,
              axes: tuple[int, ...] = tuple(range(6))) -> np.ndarray:
    """``(n, 6)`` unit-variance samples at ``t = j dt`` of the stationary filtered process on
    ``axes`` (0 on the others, which draw nothing from ``rng``)."""
    w = rng.standard_normal((n, NOISE_STATES[form], len(axes)))
    return _filtered(w, _filter(dt, tau, form), axes)


NOISE_STATES = {"first-order": 1, "dryden": 2}
"""States of each noise form's filter: the white-noise draws per sample and axis."""

_TERM_CACHES = ("_kernel_rows", "_step_tables")
"""Per-term caches a drawn copy of a noise term does not inherit."""


@functools.lru_cache(maxsize=256)
def _filter(dt: float, tau: float, form: str) -> tuple:
    """The exact discretisation of a noise form's filter on the grid ``dt`` (a function of
    ``dt``, ``tau`` and the form only, so computed once): ``(a, c)`` of ``x_{j+1} = a x_j + c
    w_{j+1}`` (first order, ``x_0 = w_0``), or ``(Phi, Lq, Lp, C, scale)`` (Dryden)."""
    if form == "first-order":
        a = math.exp(-dt / tau)
        return a, math.sqrt(1.0 - a * a)
    # dryden: y = (1 + sqrt3 tau s)/(1 + tau s)^2 w; state (x, x'), (tau s + 1)^2 x = w
    A = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    B = np.array([[0.0], [1.0 / tau**2]])
    C = np.array([1.0, math.sqrt(3.0) * tau])
    # Van Loan: exact discretisation of dx = A x dt + B dW
    # (small matrices in index order throughout: the same bits on every host)
    M = np.zeros((4, 4))
    M[:2, :2] = -A
    M[:2, 2:] = _matmul(B, B.T)
    M[2:, 2:] = A.T
    E = _expm(M * dt)
    Phi = np.ascontiguousarray(E[2:, 2:].T)
    Q = _matmul(Phi, E[:2, 2:])
    Q = 0.5 * (Q + Q.T)
    # stationary covariance: P = Phi P Phi^T + Q
    P = _solve(np.eye(4) - np.kron(Phi, Phi), Q.reshape(-1)).reshape(2, 2)
    P = 0.5 * (P + P.T)
    scale = 1.0 / math.sqrt(float(_matmul(_matmul(C[None, :], P), C[:, None])[0, 0]))
    Lq = _cholesky2(Q + 1e-300 * np.eye(2))
    Lp = _cholesky2(P)
    for arr in (Phi, Lq, Lp, C):
        arr.flags.writeable = False
    return Phi, Lq, Lp, C, scale


def _filtered(w: np.ndarray, coeffs: tuple, axes: tuple[int, ...]) -> np.ndarray:
    """The ``(n, 6)`` samples of one noise term from its white noise ``w`` ``(n, k, m)`` on its
    ``m`` axes and its filter (:func:`_filter`)."""
    n, _, m = w.shape
    if len(coeffs) == 2:
        x = np.empty(6 * n)
        idx = np.zeros((1, 6), dtype=np.int64)
        idx[0, :m] = axes
        _kernel.first_order(w.reshape(-1), np.array([[0.0, n, *coeffs, 0.0, m]]), idx, x)
        return x.reshape(n, 6)
    Phi, Lq, Lp, C, scale = coeffs
    x0 = np.stack([Lp[r, 0] * w[0, 0] + Lp[r, 1] * w[0, 1] for r in range(2)])
    x = _kernel.linear_recursion(Phi, Lq, x0, w)
    y = scale * (C[0] * x[:, 0] + C[1] * x[:, 1])
    if m == 6:
        return y
    out = np.zeros((n, 6))
    out[:, list(axes)] = y
    return out


# ---- term constructors ------------------------------------------------------------------------
def step(magnitude=1.0, t_on: float = 5.0, base: Harmonic | None = None):
    """A constant ``magnitude`` per axis from ``t_on`` on; with ``base``, on top of it
    (``Harmonic(base offset) + step + Harmonic(base sine)``, in that order)."""
    t_on = _scalar("step", "t_on", t_on)
    s = Constant(magnitude, t_on=t_on)
    if base is None:
        return s
    return Disturbance((Harmonic(offset=base.offset), s,
                        Harmonic(0.0, base.amplitude, base.omega, base.phase)), name="step")


def pulse(magnitude=5.0, t_on: float = 5.0, width: float = 0.1,
          base: Harmonic | None = None):
    """A rectangular pulse of ``magnitude`` on ``[t_on, t_on + width)``; with ``base``, on top
    of it."""
    width = _scalar("pulse", "width", width, lo=0.0, lo_open=True)
    t_on = _scalar("pulse", "t_on", t_on)
    p = Constant(magnitude, t_on=t_on, t_off=t_on + width)
    if base is None:
        return p
    return Disturbance((Harmonic(offset=base.offset), p,
                        Harmonic(0.0, base.amplitude, base.omega, base.phase)), name="impulse")


def impulse(magnitude=5.0, t_on: float = 5.0, width: float = 0.1,
            base: Harmonic | None = None):
    """:func:`pulse` (the name of the held-out scenario's disturbance)."""
    if not (isinstance(width, (int, float)) and width > 0):
        raise ValueError(f"impulse width must be in (0, inf), got {width!r}")
    return pulse(magnitude, t_on, width, base)


def ramp(slope=1.0, t_start: float = 0.0, t_hold: float = math.inf, **window) -> Ramp:
    return Ramp(slope, t_start, t_hold, **window)


def square(amplitude=1.0, period: float = 1.0, duty: float = 0.5, t0: float = 0.0,
           low: float = 0.0, **window) -> Square:
    return Square(amplitude, period, duty, t0, low, **window)


def table(times, values, amplitude=1.0, **window) -> Table:
    return Table(times, values, amplitude, **window)


def noise(amplitude=1.0, tau: float = 1.0, form: str = "first-order", dt: float = 0.01,
          seed: int | None = None, **window) -> Noise:
    return Noise(amplitude, tau, form, dt, seed=seed, **window)


def gust(amplitude=2.5, t_on: float = 10.0, duration: float = math.pi,
         base: Harmonic | None = None):
    r"""1-cosine gust ``A_i (1 - cos(2 pi (t - t_on)/T)) / 2`` on ``[t_on, t_on + T)``,
    ``T = duration``: a :class:`Gust` term.

    With ``base`` (a :class:`Harmonic`) the base and the gust are merged into one harmonic on
    the window: with ``w = 2 pi / T``, ``-A/2 cos(w (t - t_on)) = (A/2) sin(w t + phi_g)``,
    ``phi_g = -w t_on - pi/2``, so on the window the offset is ``b_i + A_i/2`` and the sine is
    the phasor sum of the base's ``a_i sin(omega_i t + phi_i)`` and the gust's.  That is one
    sinusoid only when ``omega_i = w`` or ``a_i = 0``; any other base raises ``ValueError``
    (write ``base + gust(A, t_on, T)`` instead, which holds for any base).

    Parameters
    ----------
    amplitude : float or 6 floats
        Peak ``A_i`` of the gust (reached at ``t_on + T/2``) [m/s^2 or rad/s^2].
    t_on : float
        Start of the gust [s], finite.
    duration : float
        Length ``T`` of the gust [s], in ``(0, inf)``.
    base : Harmonic, optional
        Merged with the gust as described above; default none.
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"gust duration must be in (0, inf) seconds, got {duration!r}")
    if not (isinstance(t_on, (int, float)) and math.isfinite(t_on)):
        raise ValueError(f"gust t_on must be a finite time [s], got {t_on!r}")
    amp = np.array(_vec6("gust", "amplitude", amplitude))
    if base is None:
        return Gust(amp, float(t_on), float(duration), t_on=float(t_on),
                    t_off=float(t_on + duration))
    b = base
    w = 2.0 * math.pi / duration
    a, om, ph = (np.array(getattr(b, n)) for n in ("amplitude", "omega", "phase"))
    same = np.isclose(om, w, rtol=1e-12, atol=0.0) | (a == 0.0)
    if not same.all():
        raise ValueError(
            f"gust base.omega must equal 2 pi / duration = {w!r} on every axis with a nonzero "
            f"base.amplitude (or the sum is not one harmonic), got omega={b.omega!r}, "
            f"amplitude={b.amplitude!r}")
    phasor = a * np.exp(1j * ph) + 0.5 * amp * np.exp(1j * (-w * t_on - 0.5 * math.pi))
    burst = Harmonic(np.add(b.offset, 0.5 * amp), np.abs(phasor), w, np.angle(phasor))
    return Disturbance(base=b, burst=burst, t_on=float(t_on), t_off=float(t_on + duration),
                       name="gust")


# =============================================================================================
# Disturbance: a sum of terms
# =============================================================================================
class Disturbance:
    """A sum of :class:`Term` s, evaluated by the compiled kernel.

    ``Disturbance(terms, name=...)``; ``a + b`` of terms and disturbances gives one.  The
    switched form ``Disturbance(base=Harmonic(...), burst=Harmonic(...), t_on=..., t_off=...)``
    is ``base.outside(t_on, t_off) + burst.during(t_on, t_off)``.

    Attributes
    ----------
    terms : tuple of Term
    t_on, t_off : float
        The event window: the earliest start and the latest end of the terms' finite windows
        (``inf`` if none), used by the metrics (ITAE from ``t_on``, recovery after ``t_off``).
    """

    __slots__ = ("_terms", "name", "base", "burst", "_packed", "_source", "_templates", "_plans",
                 "_draw")

    def __init__(self, terms: Sequence[Term] = (), name: str = "custom", *,
                 base: Harmonic | None = None, burst: Harmonic | None = None,
                 t_on: float | None = None, t_off: float | None = None) -> None:
        switched = base is not None or burst is not None or t_on is not None or t_off is not None
        if isinstance(terms, Term):
            terms = (terms,)
        terms = tuple(terms)
        if switched:
            if terms:
                raise ValueError("Disturbance takes either terms or base/burst/t_on/t_off, "
                                 "not both")
            on = math.inf if t_on is None else t_on
            off = math.inf if t_off is None else t_off
            for nm, v in (("t_on", on), ("t_off", off)):
                if not isinstance(v, (int, float)) or math.isnan(v):
                    raise ValueError(f"Disturbance.{nm} must be a number, got {v!r}")
            if off < on:
                raise ValueError(f"Disturbance window must satisfy t_on <= t_off, got "
                                 f"[{on}, {off})")
            base = base if base is not None else Harmonic()
            burst = burst if burst is not None else Harmonic()
            for nm, h in (("base", base), ("burst", burst)):
                if not isinstance(h, Harmonic):
                    raise ValueError(f"Disturbance.{nm} must be a Harmonic, got "
                                     f"{type(h).__name__}")
            terms = (base.outside(on, off), burst.during(on, off))
        for k, term in enumerate(terms):
            if not isinstance(term, Term):
                raise ValueError(f"Disturbance term {k} must be a Term (one of "
                                 f"{sorted(TERM_TYPES)}), got {type(term).__name__}")
        object.__setattr__(self, "_terms", terms)
        object.__setattr__(self, "name", str(name))
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "burst", burst)
        object.__setattr__(self, "_packed", None)
        object.__setattr__(self, "_source", None)  # the disturbance this one was drawn from
        object.__setattr__(self, "_templates", None)  # its packed blocks, by rates and sizes
        object.__setattr__(self, "_plans", None)  # what sample() draws, by horizon
        object.__setattr__(self, "_draw", None)  # a draw's values until terms are asked for

    def __setattr__(self, name, value):
        raise AttributeError("Disturbance is immutable")

    def __getstate__(self):
        return {"terms": self.terms, "name": self.name, "base": self.base, "burst": self.burst}

    def __setstate__(self, state):
        object.__setattr__(self, "_terms", tuple(state["terms"]))
        for k in ("name", "base", "burst"):
            object.__setattr__(self, k, state[k])
        for k in ("_packed", "_source", "_templates", "_plans", "_draw"):
            object.__setattr__(self, k, None)

    @property
    def terms(self) -> tuple[Term, ...]:
        """The terms, in the order they are summed (a draw's noise terms with their samples)."""
        terms = self._terms
        if terms is None:  # a draw: its noise terms made on first use
            terms = self._drawn_terms()
        return terms

    def __repr__(self) -> str:
        return f"Disturbance({list(self.terms)!r}, name={self.name!r})"

    def __eq__(self, other) -> bool:
        if isinstance(other, Term):
            other = Disturbance((other,))
        return isinstance(other, Disturbance) and self.terms == other.terms

    def __hash__(self) -> int:
        return hash(tuple((type(t).__name__, t.t_on, t.t_off) for t in self.terms))

    def __add__(self, other) -> Disturbance:
        if isinstance(other, Term):
            return Disturbance(self.terms + (other,), name=self.name)
        if isinstance(other, Disturbance):
            return Disturbance(self.terms + other.terms, name=self.name)
        return NotImplemented

    def __radd__(self, other):
        if other == 0:
            return self
        return NotImplemented

    @property
    def t_on(self) -> float:
        if self._source is not None:  # (a draw has its source's windows)
            return self._source.t_on
        on = [t.t_on for t in self.terms if math.isfinite(t.t_on)]
        return min(on) if on else math.inf

    @property
    def t_off(self) -> float:
        if self._source is not None:
            return self._source.t_off
        if not math.isfinite(self.t_on):
            return math.inf
        off = [t.t_off for t in self.terms if math.isfinite(t.t_on)]
        return max(off)

    @property
    def random(self) -> bool:
        """Whether :meth:`sample` draws from its generator (noise terms without a seed)."""
        if self._source is not None:
            return self._source.random
        return any(t._random and getattr(t, "seed", None) is None for t in self.terms)

    # ---- sampling --------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator | None = None,
               horizon: float | None = None) -> Disturbance:
        """Itself if deterministic; else a copy with every :class:`Noise` term drawn (from
        its ``seed``, else from ``rng``) on ``[0, horizon]``."""
        plan = self._draw_plan(horizon)
        if plan is None:
            return self
        fresh, total, spec, axes, size = plan[1:6]
        w = x = None
        if fresh:
            if rng is None:
                fresh[0][1].draw(None)  # (raises: no seed source)
            # one draw for every term: the generator's stream in the terms' order, the
            # values of a draw per term; the first-order filters in one compiled call
            w = rng.standard_normal(total)
            x = np.empty(size)
            _kernel.first_order(w, spec, axes, x)
            x.flags.writeable = False
        return self._drawn(w, x, plan)

    def _drawn(self, w, x, plan) -> Disturbance:
        """A draw of this disturbance from the plan ``plan`` (:meth:`_draw_plan`): white noise
        ``w`` and its first-order values ``x``; its terms are made when they are asked for."""
        out = object.__new__(Disturbance)
        set_ = object.__setattr__
        set_(out, "_terms", None)
        set_(out, "name", self.name)
        set_(out, "base", self.base)
        set_(out, "burst", self.burst)
        set_(out, "_packed", None)
        set_(out, "_source", self)
        set_(out, "_templates", None)
        set_(out, "_plans", None)
        set_(out, "_draw", (w, x, plan))
        return out

    def _template(self, rates: tuple[float, int], horizon: float):
        """The block template of this disturbance's draws on ``[0, horizon]`` packed at
        ``rates`` if a draw made it and every noise sample of it comes from the first-order
        values (:meth:`_sample_rows` can fill it), else ``None``: ``(block, fills, plan)``."""
        plan = self._draw_plan(horizon)
        if plan is None or self._templates is None:
            return None
        template = self._templates.get(((float(rates[0]), int(rates[1])), plan[6]))
        if template is None or template[2]:
            return None
        return template[0], template[1], plan

    def _sample_rows(self, rngs, plan) -> tuple[list[Disturbance], np.ndarray, np.ndarray]:
        """:meth:`sample` for each generator of ``rngs`` with the plan ``plan`` (the same
        values): the draws, their white noise ``(len(rngs), total)`` (drawn here, one call per
        generator in order) and the array ``(len(rngs), size)`` their first-order values go to
        (filled by the caller, :func:`quadsmc_gym._kernel.noise_rows`)."""
        total, size = plan[2], plan[5]
        w = np.empty((len(rngs), total))
        for j, rng in enumerate(rngs):
            rng.standard_normal(out=w[j])
        x = np.empty((len(rngs), size))
        return [self._drawn(w[j], x[j], plan) for j in range(len(rngs))], w, x

    def _drawn_terms(self) -> tuple[Term, ...]:
        """The terms of a draw (:meth:`sample`): the source's, its noise terms with the drawn
        samples (the first-order ones views of the filtered values)."""
        w, x, plan = self._draw
        seeded, fresh = plan[0], plan[1]
        terms = list(self._source.terms)
        for k, drawn in seeded:  # (the same samples at every draw)
            terms[k] = drawn
        for k, term, fields, lo, hi, shape, coeffs, at in fresh:
            if at >= 0:  # first order: (n, 6) at x[at:]
                samples = x[at : at + 6 * shape[0]].reshape(-1, 6)
            else:
                samples = _filtered(w[lo:hi].reshape(shape), coeffs, term._axes())
                samples.flags.writeable = False
            terms[k] = term._with_samples(samples, fields)
        terms = tuple(terms)
        object.__setattr__(self, "_terms", terms)
        return terms

    def _draw_plan(self, horizon: float | None):
        """What :meth:`sample` draws on ``[0, horizon]`` (cached per horizon): ``None`` if no
        term is random, else ``(seeded, fresh, total, spec, axes, size, sizes)``: the seeded noise
        terms already drawn ``[(index, term)]``; the others ``[(index, term, its fields, lo,
        hi, (n, k, m), filter, at)]`` with their slice ``lo:hi`` of the ``total`` white-noise
        values drawn from the generator (``n`` samples of ``k`` filter states on the term's
        ``m`` axes); the first-order terms' rows ``spec`` and ``axes`` of
        :func:`quadsmc_gym._kernel.first_order`, which writes their samples into ``size``
        floats, term by term at ``at`` (-1: a Dryden term, filtered in numpy); ``sizes`` the
        samples' sizes of the random terms in order (what the block's template depends on)."""
        plans = self._plans
        if plans is None:
            plans = {}
            object.__setattr__(self, "_plans", plans)
        if horizon in plans:
            return plans[horizon]
        plan = None
        if any(t._random for t in self.terms):
            seeded, fresh, total, spec, axes, size, sizes = [], [], 0, [], [], 0, []
            for k, t in enumerate(self.terms):
                if not t._random:
                    continue
                if t.seed is not None:
                    seeded.append((k, t.draw(None, horizon)))
                    sizes.append(seeded[-1][1].samples.size)
                    continue
                on = t._axes()
                shape = (t._n_samples(horizon), NOISE_STATES[t.form], len(on))
                coeffs = _filter(t.dt, t.tau, t.form)
                at = -1
                if len(coeffs) == 2:
                    at = size
                    spec.append((total, shape[0], *coeffs, at, len(on)))
                    axes.append(on + (0,) * (6 - len(on)))
                    size += 6 * shape[0]
                n_w = shape[0] * shape[1] * shape[2]
                fresh.append((k, t, t._fields(), total, total + n_w, shape, coeffs, at))
                sizes.append(6 * shape[0])
                total += n_w
            plan = (seeded, fresh, total, np.array(spec, dtype=float).reshape(-1, 6),
                    np.array(axes, dtype=np.int64).reshape(-1, 6), size, tuple(sizes))
        plans[horizon] = plan
        return plan

    # ---- the kernel's block ----------------------------------------------------------------
    def pack(self, rates: tuple[float, int] | None = None) -> np.ndarray:
        """The kernel's disturbance block ``[n_rows, rows (n_rows x N_DROW), data]``.

        ``rates=(sim_dt, n_sub)`` (what the simulator passes) adds, to a block of
        :data:`FAST_TRIG_MIN_ROWS` rows or more, each harmonic and gust row's step table:
        ``cos`` / ``sin(omega d_m)`` at the offsets ``d_m = t_m - t_0`` of the ``2 n_sub + 1``
        RK4 times of a control step (cached on the term).  The grid then takes one ``sin`` /
        ``cos`` at the step's first time and rotates it to every RK4 time, ``sin(a + omega
        d_m) = sin a cos(omega d_m) + cos a sin(omega d_m)``, instead of ``2 n_sub + 1`` of
        them; it agrees with the direct evaluation to about ``1e-15`` (the tests bound it by
        ``1e-12``).  :meth:`evaluate` and the disturbance reported in ``info`` are evaluated
        directly; a block evaluated at other rates ignores its tables."""
        key = None if rates is None else (float(rates[0]), int(rates[1]))
        if self._packed is None:
            object.__setattr__(self, "_packed", {})
        block = self._packed.get(key)
        if block is None:
            block = self._from_template(key)
            self._packed[key] = block
        return block

    def _from_template(self, key) -> np.ndarray:
        """The block of a disturbance drawn from ``self._source``: the source keeps the block
        of its first draw (for these rates and sample counts) as a template, and later draws
        copy it and write their noise samples in place -- at each reset of a noisy episode,
        instead of packing every term again."""
        src = self._source
        if src is None:
            return _pack_rows(self.terms, key)
        w, x, plan = self._draw
        if src._templates is None:
            object.__setattr__(src, "_templates", {})
        template = src._templates.get((key, plan[6]))
        if template is None:
            fills: list = []
            block = _pack_rows(self.terms, key, fills)
            block.flags.writeable = False
            src._templates[(key, plan[6])] = (block, *_template_fills(fills, plan))
            return block
        block, fast, slow = template
        out = block.copy()
        if fast.shape[0]:
            _kernel.noise_fill(x, fast, out)
        if slow:
            terms = self.terms
            for k, offset, size, cols in slow:
                if cols is None:
                    out[offset : offset + size] = terms[k].samples.reshape(-1)
                else:  # (the columns of a merged row)
                    view = out[offset : offset + size].reshape(-1, 6)
                    view[:, cols] = terms[k].samples[:, cols]
        return out

    to_array = pack

    def evaluate(self, t) -> np.ndarray:
        """``Delta(t)``, shape ``t.shape + (6,)``."""
        tt = np.asarray(t, dtype=float)
        out = _kernel.disturbance_series(np.atleast_1d(tt).ravel(), self.pack())
        return out.reshape(tt.shape + (6,))

    def to_spec(self) -> list[dict[str, Any]]:
        return [t.to_spec() for t in self.terms]


def _template_fills(fills, plan) -> tuple[np.ndarray, list]:
    """The fills of a block's template (:func:`_pack_rows`' ``(term index, offset, size,
    columns)``) split into those :func:`quadsmc_gym._kernel.noise_fill` copies from a draw's
    first-order values, rows ``(at, n, offset, first column, end column)``, and the others
    (seeded or Dryden terms, or columns that are not contiguous), copied from the terms."""
    at = {k: (a, shape[0]) for k, _, _, _, _, shape, _, a in plan[1] if a >= 0}
    fast, slow = [], []
    for k, offset, size, cols in fills:
        cols = _column_index(cols)
        if k in at and not isinstance(cols, list):
            c0, c1 = (0, 6) if cols is None else (cols.start, cols.stop)
            fast.append((at[k][0], at[k][1], offset, c0, c1))
        else:
            slow.append((k, offset, size, cols))
    return np.array(fast, dtype=np.int64).reshape(-1, 5), slow


def _column_index(cols):
    """A merged row's columns (a sequence of axes, or None: all) as an index: a slice if they
    are contiguous, else a list."""
    if cols is None:
        return None
    cols = [int(c) for c in cols]
    return slice(cols[0], cols[-1] + 1) if cols == list(range(cols[0], cols[-1] + 1)) else cols


def _term_rows(term: Term) -> tuple[np.ndarray, list[tuple[int, int, np.ndarray]]]:
    """The kernel rows of one term: ``(rows (k, N_DROW), [(row, parameter slot, data)])``, the
    data offsets left to :func:`_pack_rows`.  Cached on the term (terms are immutable), so that
    re-packing a disturbance at each reset (its noise terms drawn anew) rebuilds only those."""
    cached = term.__dict__.get("_kernel_rows")
    if cached is not None:
        return cached
    on, off, inside = term.t_on, term.t_off, not term.outside_window
    if not inside and not on < off:  # outside an empty window: always
        on, off, inside = -math.inf, math.inf, True
    rows = term._rows() if not inside or on < off else []  # (an empty window: never)
    block = np.zeros((len(rows), N_DROW))
    data: list[tuple[int, int, np.ndarray]] = []
    for r, (code, amp, params, *extra) in enumerate(rows):
        row = block[r]
        row[D_TYPE] = code
        row[D_T_ON] = on
        row[D_T_OFF] = off
        row[D_INSIDE] = 1.0 if inside else 0.0
        nz = np.flatnonzero(amp) if not extra else np.asarray(extra[1])
        row[D_LO] = nz[0] if nz.size else 0
        row[D_HI] = nz[-1] + 1 if nz.size else 0
        row[D_A : D_A + 6] = amp
        if extra:
            row[D_B : D_B + 6] = extra[0]
        if len(params) > N_DROW_PARAMS:
            raise ValueError(f"internal: {len(params)} row parameters > {N_DROW_PARAMS}")
        for j, p in enumerate(params):
            if isinstance(p, np.ndarray):
                data.append((r, j, p.astype(float).ravel()))
            else:
                row[D_P + j] = p
    block.flags.writeable = False
    cached = (block, data)
    object.__setattr__(term, "_kernel_rows", cached)
    return cached


@functools.lru_cache(maxsize=64)
def _step_times(dt: float, n_sub: int) -> np.ndarray:
    """``t_m - t_0`` of the RK4 times of a control step, by the kernel's expressions at ``t_0 =
    0`` (:func:`quadsmc_gym._kernel.disturbance_grid`)."""
    half = 0.5 * dt
    out = []
    for m in range(2 * n_sub + 1):
        t = 0.0 + (m // 2) * dt
        out.append(t + half if m % 2 == 1 else t)
    times = np.array(out)
    times.flags.writeable = False
    return times


def _step_tables(term: Term, dt: float, n_sub: int) -> list[np.ndarray | None]:
    """Per kernel row of ``term``: the table ``[cos(w d_m), sin(w d_m)]`` (``d_m = t_m -
    t_0``) of a harmonic or gust row, else None.  Cached on the term, by rates."""
    cache = term.__dict__.get("_step_tables")
    if cache is None:
        cache = {}
        object.__setattr__(term, "_step_tables", cache)
    tables = cache.get((dt, n_sub))
    if tables is None:
        rows, _ = _term_rows(term)
        tables = [None] * rows.shape[0]
        for r, row in enumerate(rows):
            code = int(row[D_TYPE])
            if code in (DT_HARMONIC, DT_GUST):
                w = row[D_P] if code == DT_HARMONIC else row[D_P + 1]
                delta = _step_times(dt, n_sub)
                table = np.concatenate([np.cos(w * delta), np.sin(w * delta)])
                table.flags.writeable = False
                tables[r] = table
        cache[(dt, n_sub)] = tables
    return tables


@dataclass
class _Rec:
    """One kernel row while packing: the row, its data arrays by parameter slot, the random
    terms whose samples its data holds (``(term index, axes or None for all)``) and its step
    table."""

    row: np.ndarray
    data: dict
    src: list
    table: np.ndarray | None = None


_MERGEABLE = (DT_CONST, DT_HARMONIC, DT_SQUARE, DT_RAMP, DT_GUST, DT_TABLE, DT_NOISE)


def _row_axes(row: np.ndarray) -> set[int]:
    """The axes a row adds to (a nonzero amplitude, or a harmonic's nonzero offset)."""
    harmonic = int(row[D_TYPE]) == DT_HARMONIC
    return {i for i in range(6)
            if row[D_A + i] != 0.0 or (harmonic and row[D_B + i] != 0.0)}


def _merge_key(rec: _Rec):
    """Rows with equal keys (type, window, shape parameters; a table's times, a noise term's
    grid) differ only in their axes' amplitudes and values, and merge if their axes are
    disjoint."""
    row = rec.row
    code = int(row[D_TYPE])
    if code not in _MERGEABLE:
        return None
    window = (row[D_T_ON], row[D_T_OFF], row[D_INSIDE])
    if code == DT_TABLE:
        return code, window, row[D_P + 1], rec.data[0].tobytes()
    if code == DT_NOISE:
        return code, window, row[D_P + 1], row[D_P + 2]
    return code, window, tuple(row[D_P : D_P + N_DROW_PARAMS])


def _columns(rec: _Rec, slot: int) -> np.ndarray:
    """The row's per-axis values ``(n, 6)`` (a noise row's samples, a table's values, a
    one-column table broadcast to the six axes), as a new array."""
    v = rec.data[slot]
    if int(rec.row[D_TYPE]) == DT_TABLE and rec.row[D_P + 3] == 1.0:
        return np.repeat(v[:, None], 6, axis=1)
    return v.reshape(-1, 6).copy()


def _merge_into(a: _Rec, b: _Rec, axes_a: set[int], axes_b: set[int]) -> None:
    """Row ``b`` added to row ``a`` (disjoint axes): ``b``'s amplitudes, offsets and values on
    its axes."""
    ra, rb = a.row, b.row
    cols = sorted(axes_b)
    ra[D_A + np.array(cols)] = rb[D_A + np.array(cols)]
    code = int(ra[D_TYPE])
    if code == DT_HARMONIC:
        ra[D_B + np.array(cols)] = rb[D_B + np.array(cols)]
    both = sorted(axes_a | axes_b)
    ra[D_LO] = both[0]
    ra[D_HI] = both[-1] + 1
    if code in (DT_TABLE, DT_NOISE):
        slot = 2 if code == DT_TABLE else 0
        va = _columns(a, slot)
        va[:, cols] = _columns(b, slot)[:, cols]
        a.data[slot] = va.reshape(-1)
        if code == DT_TABLE:
            ra[D_P + 3] = 6.0
        a.src = [(k, tuple(sorted(axes_a)) if c is None else c) for k, c in a.src] \
            + [(k, tuple(cols)) for k, _ in b.src]


def _merged(recs: list[_Rec]) -> list[_Rec]:
    """The rows with rows of equal :func:`_merge_key` and disjoint axes merged into the first
    (single-axis terms of one type become one row; the sums per axis change order only)."""
    out: list[_Rec] = []
    groups: dict = {}
    for rec in recs:
        key = _merge_key(rec)
        axes = _row_axes(rec.row)
        if key is not None and axes:
            for target in groups.get(key, ()):
                target_axes = _row_axes(target.row)
                if not target_axes & axes:
                    _merge_into(target, rec, target_axes, axes)
                    break
            else:
                rec = _Rec(rec.row.copy(), dict(rec.data), list(rec.src), rec.table)
                groups.setdefault(key, []).append(rec)
                out.append(rec)
            continue
        out.append(rec)
    return out


def _pack_rows(terms, rates: tuple[float, int] | None = None,
               fills: list | None = None) -> np.ndarray:
    """The block of ``terms`` (:meth:`Disturbance.pack`); ``fills`` (a list) receives ``(term
    index, offset, size, axes)`` of the data of each random term (its noise samples; ``axes``
    None: all columns, else the columns it fills of a merged row).

    A block of :data:`FAST_TRIG_MIN_ROWS` rows or more has its rows of one type, window and
    shape parameters on disjoint axes merged into one (:func:`_merged`), if it still has that
    many rows after, and its noise rows after all the others (in their order)."""
    parts = [_term_rows(term) for term in terms]
    n = sum(rows.shape[0] for rows, _ in parts)
    block_rows = np.concatenate([rows for rows, _ in parts]) if parts else np.zeros((0, N_DROW))
    fast = n >= FAST_TRIG_MIN_ROWS
    recs: list[_Rec] = []
    r0 = 0
    for k, (term, (rows, arrays)) in enumerate(zip(terms, parts, strict=True)):
        tables = _step_tables(term, *rates) if rates is not None and fast else None
        for r in range(rows.shape[0]):
            data = {j: values for rr, j, values in arrays if rr == r}
            recs.append(_Rec(block_rows[r0 + r], data,
                             [(k, None)] if data and term._random else [],
                             tables[r] if tables is not None else None))
        r0 += rows.shape[0]
    if fast:
        merged = _merged(recs)
        if len(merged) >= FAST_TRIG_MIN_ROWS:
            recs = merged
        # noise rows last: the rows before them are what the draws of one disturbance share
        # (the threaded step evaluates those once per step index, :func:`_kernel.shared_rows`)
        recs = ([rec for rec in recs if int(rec.row[D_TYPE]) != DT_NOISE]
                + [rec for rec in recs if int(rec.row[D_TYPE]) == DT_NOISE])
    n = len(recs)
    size = 1 + n * N_DROW
    data = []
    for rec in recs:  # the data buffer behind the rows, in row order
        for j in sorted(rec.data):
            values = rec.data[j]
            rec.row[D_P + j] = size
            if fills is not None and (int(rec.row[D_TYPE]) == DT_NOISE and j == 0):
                fills.extend((k, size, values.size, cols) for k, cols in rec.src)
            data.append(values)
            size += values.size
    if rates is not None and fast:  # the step tables, behind the data
        dt, n_sub = rates
        for rec in recs:
            if rec.table is not None:
                slot = D_P + (2 if int(rec.row[D_TYPE]) == DT_HARMONIC else 3)
                rec.row[slot : slot + 3] = (size, dt, n_sub)
                data.append(rec.table)
                size += rec.table.size
    rows_out = np.concatenate([rec.row for rec in recs]) if recs else np.zeros(0)
    return np.concatenate([[float(n)], rows_out, *data])


GRID_MIN_ROWS = _kernel.GRID_MIN_ROWS
"""Kernel rows from which the compiled RK4 step evaluates the disturbance row by row on the
grid of its ``2 n_sub + 1`` times (:func:`quadsmc_gym._kernel.disturbance_grid`).

Within a control step the disturbance is needed at the equally spaced RK4 times ``t_0 + m
dt/2``.  With this many rows or more, each row is tested against its window and dispatched on
its type once per control step, then evaluated over the times inside its window by a loop of
its own type that the compiler vectorises (a table by runs of one segment); the rows are
summed in the same order and by the same expressions as the evaluation at one time, so the
grid equals it bit for bit below :data:`FAST_TRIG_MIN_ROWS` rows (from there on to about
``1e-15``)."""

FAST_TRIG_MIN_ROWS = _kernel.FAST_TRIG_MIN_ROWS
"""Kernel rows from which a block is packed and evaluated for speed: on the grid, the harmonic
and 1-cosine gust rows take their sine and cosine from the kernel's branch-free, vectorisable
implementation (:mod:`quadsmc_gym._trig`, within 2 ulp of the C library's) instead of
``math.sin`` / ``math.cos`` (the direct evaluation at one time keeps the C library's), rows of
one type, window and shape parameters on disjoint axes are merged into
one row (single-axis terms of one type; tables on one time grid; noise on one sample grid), and
the simulator's block carries step tables (:meth:`Disturbance.pack`).

More rows than any named scenario has, so those keep the C library's values, their rows and
their trajectories bit for bit.  The merged rows add each axis's terms in another order: the
values agree with the unmerged sum to about ``1e-16`` relative."""


def zero() -> Disturbance:
    return Disturbance(name="zero")


_PAPER_BASE = Harmonic(offset=1.0, amplitude=-0.1, omega=2.0)


def paper_nominal() -> Disturbance:
    """Section 5.1: ``Delta_i = 1 - 0.1 sin(2t)`` on all six axes."""
    return Disturbance((_PAPER_BASE,), name="paper-nominal")


def paper_abrupt(t_on: float = 10.0, t_off: float = 15.0, amplitude: float = 2.5) -> Disturbance:
    """Section 5.2: nominal, but ``Delta_i = 2.5 sin(2t)`` for ``t`` in ``[10, 15)``:
    ``Harmonic(1, -0.1, 2).outside(10, 15) + Harmonic(0, 2.5, 2).during(10, 15)``."""
    return Disturbance(base=_PAPER_BASE, burst=Harmonic(amplitude=amplitude, omega=2.0),
                       t_on=t_on, t_off=t_off, name="paper-abrupt")


# =============================================================================================
# The slow path: a Python callable
# =============================================================================================
class CallableDisturbance:
    """A Python callable ``f(t) -> 6 values`` (or ``f(t, state)``, ``state`` the 12 values at
    the start of the control interval) as a disturbance -- the slow path.

    The simulator evaluates ``f`` at the ``2 n_sub + 1`` RK4 times of each control step (in
    Python) and the kernel reads those values; expect about 0.1 ms per control step at the
    default rates (21 calls) on top of the compiled step's few microseconds.  A non-finite or wrongly shaped value
    raises ``ValueError``.
    """

    def __init__(self, fn: Callable, name: str = "callable") -> None:
        if not callable(fn):
            raise ValueError(f"CallableDisturbance needs a callable, got {type(fn).__name__}")
        self.fn = fn
        self.name = name
        self.with_state = _n_positional(fn) >= 2
        self.t_on = math.inf
        self.t_off = math.inf

    def sample(self, rng=None, horizon=None) -> CallableDisturbance:
        return self

    def __call__(self, t: float, state=None) -> np.ndarray:
        v = self.fn(t, state) if self.with_state else self.fn(t)
        try:
            arr = np.asarray(v, dtype=float).reshape(6)
        except (TypeError, ValueError):
            raise ValueError(f"disturbance callable must return 6 numbers, got {v!r}") from None
        if not np.isfinite(arr).all():
            raise ValueError(f"disturbance callable returned a non-finite value at t={t!r}: "
                             f"{arr.tolist()}")
        return arr

    def evaluate(self, t, state=None) -> np.ndarray:
        tt = np.asarray(t, dtype=float)
        out = np.array([self(float(x), state) for x in np.atleast_1d(tt).ravel()])
        return out.reshape(tt.shape + (6,))

    def pack_samples(self, times, state) -> np.ndarray:
        """Kernel block of one ``DT_SAMPLED`` row holding ``f`` at ``times``."""
        vals = np.array([self(float(x), state) for x in times])
        return sampled_block(times, vals)


def sampled_block(times: np.ndarray, vals: np.ndarray) -> np.ndarray:
    """The block of one ``DT_SAMPLED`` row: values ``vals (m, 6)`` at the equally spaced
    ``times`` (looked up by the nearest index)."""
    m = len(times)
    row = np.zeros(N_DROW)
    row[D_TYPE] = DT_SAMPLED
    row[D_T_ON] = -math.inf
    row[D_T_OFF] = math.inf
    row[D_INSIDE] = 1.0
    row[D_HI] = 6
    row[D_P] = 1 + N_DROW
    row[D_P + 1] = m
    row[D_P + 2] = times[0]
    row[D_P + 3] = (m - 1) / (times[-1] - times[0]) if m > 1 else 0.0
    return np.concatenate([[1.0], row, vals.ravel()])


def _n_positional(fn) -> int:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return 1
    n = 0
    for p in sig.parameters.values():
        if p.kind == p.VAR_POSITIONAL:
            return 2
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD):
            n += 1
    return n


# =============================================================================================
# Specs (plain data), protocol checks
# =============================================================================================
TERM_TYPES: dict[str, type[Term]] = {c.kind: c for c in (Constant, Harmonic, Square, Ramp, Gust,
                                                         Table, Noise)}
"""Term classes by their ``type`` name in a spec."""


def disturbance_from_spec(spec, name: str = "custom") -> Disturbance:
    """A :class:`Disturbance` from plain data: a list of ``{"type": <kind>, <field>: ...}``
    (see :data:`TERM_TYPES`; the fields are those of the term classes)."""
    if isinstance(spec, Mapping):
        spec = [spec]
    if not isinstance(spec, (list, tuple)):
        raise ValueError(f"a disturbance spec must be a list of term dicts, got "
                         f"{type(spec).__name__}")
    terms = []
    for k, item in enumerate(spec):
        if not isinstance(item, Mapping):
            raise ValueError(f"disturbance term {k} must be a mapping with a 'type', got "
                             f"{item!r}")
        kind = item.get("type")
        if kind not in TERM_TYPES:
            raise ValueError(f"disturbance term {k}: unknown type {kind!r}; allowed: "
                             f"{sorted(TERM_TYPES)}")
        cls = TERM_TYPES[kind]
        allowed = {f.name for f in dataclasses.fields(cls)} - {"samples"}
        kw = {key: v for key, v in item.items() if key != "type"}
        unknown = sorted(set(kw) - allowed)
        if unknown:
            raise ValueError(f"disturbance term {k} ({kind}): unknown field(s) {unknown}; "
                             f"allowed: {sorted(allowed)}")
        try:
            terms.append(cls(**kw))
        except ValueError as e:
            raise ValueError(f"disturbance term {k}: {e}") from None
    return Disturbance(terms, name=name)


def as_disturbance(obj):
    """``obj`` checked against the disturbance protocol (:data:`PROTOCOL`): a Term or a
    Disturbance, a callable (wrapped in :class:`CallableDisturbance`), or a family whose
    ``sample(rng)`` returns one of these (probed once with a fixed generator).  Anything else
    raises ``ValueError`` naming the protocol."""
    if isinstance(obj, (Term, Disturbance, CallableDisturbance)):
        return obj
    if isinstance(obj, (list, tuple)) and obj and all(isinstance(x, Mapping) for x in obj):
        return disturbance_from_spec(obj)
    sample = getattr(obj, "sample", None)
    if callable(sample):
        try:
            probe = sample(np.random.default_rng(0))
        except Exception as e:  # noqa: BLE001 -- reported with the protocol
            raise ValueError(f"{PROTOCOL}; {type(obj).__name__}.sample(rng) raised "
                             f"{type(e).__name__}: {e}") from None
        if not isinstance(probe, (Term, Disturbance, CallableDisturbance)):
            raise ValueError(f"{PROTOCOL}; {type(obj).__name__}.sample(rng) returned a "
                             f"{type(probe).__name__}")
        return obj
    if callable(obj):
        f = CallableDisturbance(obj)
        try:  # probed once at t = 0 (state zero), so a wrong return is refused here
            f(0.0, np.zeros(12))
        except Exception as e:  # noqa: BLE001 -- reported with the protocol
            raise ValueError(f"{PROTOCOL}; the callable {obj!r} failed at t=0: {e}") from None
        return f
    raise ValueError(f"{PROTOCOL}; got {type(obj).__name__} (no sample(rng) and not callable)")


def draw(obj, rng: np.random.Generator, horizon: float):
    """The disturbance of one episode: ``obj.sample(rng)`` (with the episode's ``horizon``
    for noise terms), drawn further if a family returned noise terms."""
    if isinstance(obj, (Term, Disturbance, CallableDisturbance)):
        return obj.sample(rng, horizon)
    # a family's sample(rng) or sample(rng, horizon); its noise terms drawn if it did not
    d = obj.sample(rng, horizon) if _n_positional(obj.sample) >= 2 else obj.sample(rng)
    if isinstance(d, (Term, Disturbance)) and any(
            t._random and getattr(t, "samples", None) is None for t in d.terms):
        d = d.sample(rng, horizon)
    if not isinstance(d, (Term, Disturbance, CallableDisturbance)):
        raise ValueError(f"{PROTOCOL}; {type(obj).__name__}.sample(rng) returned a "
                         f"{type(d).__name__}")
    return d


# =============================================================================================
# Random families
# =============================================================================================
def _check_range(owner: str, name: str, lo_hi) -> tuple[float, float]:
    lo, hi = (float(v) for v in lo_hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(f"{owner}.{name} must satisfy 0 <= low <= high < inf, got {lo_hi!r}")
    return lo, hi


@dataclass(frozen=True)
class RandomSinusoid:
    """``offset + A sin(omega t + phase)`` per axis with ``A``, ``omega`` uniform in the given
    ranges and ``phase`` uniform in ``[0, 2 pi)``, drawn per axis at each ``sample``."""

    offset: float = 0.0
    amplitude: tuple[float, float] = (0.5, 2.0)
    omega: tuple[float, float] = (0.5, 4.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _check_range("RandomSinusoid", "amplitude", self.amplitude))
        object.__setattr__(self, "omega", _check_range("RandomSinusoid", "omega", self.omega))

    def sample(self, rng: np.random.Generator) -> Disturbance:
        amp = rng.uniform(*self.amplitude, size=6)
        om = rng.uniform(*self.omega, size=6)
        ph = rng.uniform(0.0, 2.0 * math.pi, size=6)
        return Disturbance(base=Harmonic(self.offset, amp, om, ph), name="random-sinusoid")


@dataclass(frozen=True)
class RandomStep:
    """A step of magnitude uniform in ``+-magnitude`` per axis at a time uniform in
    ``t_on``, on top of the paper's nominal disturbance."""

    magnitude: tuple[float, float] = (0.5, 2.0)
    t_on: tuple[float, float] = (5.0, 15.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "magnitude", _check_range("RandomStep", "magnitude", self.magnitude))
        object.__setattr__(self, "t_on", _check_range("RandomStep", "t_on", self.t_on))

    def sample(self, rng: np.random.Generator) -> Disturbance:
        mag = rng.uniform(*self.magnitude, size=6) * rng.choice([-1.0, 1.0], size=6)
        t_on = float(rng.uniform(*self.t_on))
        return Disturbance(step(mag, t_on=t_on, base=_PAPER_BASE).terms, name="random-step")


NOISE_SPAN = 60.0
"""Seconds of noise a :class:`RandomBurst` draws when it is given no horizon and its window is
open."""

BURST_SHAPES = ("harmonic", "square", "ramp-hold", "step", "pulse", "gust", "noise")
"""The shapes of :class:`RandomBurst`."""


def _check_ranges(owner: str, value, name: str) -> tuple[float, float]:
    try:
        lo_hi = tuple(value)
    except TypeError:
        raise ValueError(f"{owner}.{name} must be a (low, high) pair, got {value!r}") from None
    if len(lo_hi) != 2 or not all(isinstance(v, (int, float, np.integer, np.floating))
                                  and not isinstance(v, bool) for v in lo_hi):
        raise ValueError(f"{owner}.{name} must be a (low, high) pair of numbers, got {value!r}")
    return _check_range(owner, name, lo_hi)


@dataclass(frozen=True)
class RandomBurst:
    r"""One disturbance shape with its amplitude and timing drawn per episode, on top of the
    paper's nominal ``1 - 0.1 sin 2t`` (``base=True``).

    Per episode (in this order, from the generator of ``sample``; only what the shape uses):
    the magnitudes ``A_i ~ U(amplitude)`` of the six axes, their signs (``+-1`` equally
    likely; not for ``harmonic`` and ``noise``), the onset ``t_on ~ U(t_on)``, the length
    ``T ~ U(duration)`` (not for ``step``), the angular rate ``w ~ U(omega)`` (``harmonic``,
    ``square``), the phase ``U(0, 2 pi)`` (``harmonic``; one for all axes, so the
    burst is one kernel row) and the time constant
    ``tau ~ U(tau)`` (``noise``).  The shapes, active on ``[t_on, t_on + T)``:

    =============  ==============================================================================
    ``harmonic``   ``A_i sin(w t + phase_i)`` *replacing* the base on the window (the paper's
                   abrupt case is ``A = 2.5``, ``w = 2``, ``[10, 15)``)
    ``square``     a burst train: ``+-A_i`` for the first half of each period ``2 pi / w``
                   from ``t_on``, 0 in the second half
    ``ramp-hold``  rises linearly from 0 to ``+-A_i`` over ``T`` from ``t_on``, then holds it to
                   the end of the episode
    ``step``       ``+-A_i`` from ``t_on`` on
    ``pulse``      ``+-A_i`` on ``[t_on, t_on + T)`` (a short ``T``)
    ``gust``       1-cosine gust of peak ``+-A_i`` (:class:`Gust`)
    ``noise``      Dryden-form (``form``) coloured noise of standard deviation ``A_i`` and time
                   constant ``tau`` (:class:`Noise`), its samples drawn from the same generator
    =============  ==============================================================================

    Ranges are ``(low, high)`` with ``0 <= low <= high < inf``; ``duration`` may be
    ``(inf, inf)`` for a window to the end of the episode.  ``sample(rng, horizon)`` returns
    the noise with its samples drawn on ``[0, horizon]`` (the env passes the episode length;
    without it: to the window's end, or :data:`NOISE_SPAN` for an open window).
    """

    shape: str = "harmonic"
    amplitude: tuple[float, float] = (1.0, 2.0)
    t_on: tuple[float, float] = (5.0, 15.0)
    duration: tuple[float, float] = (1.0, 5.0)
    omega: tuple[float, float] = (2.0, 2.0)
    tau: tuple[float, float] = (0.5, 0.5)
    form: str = "dryden"
    base: bool = True

    def __post_init__(self) -> None:
        owner = "RandomBurst"
        if self.shape not in BURST_SHAPES:
            raise ValueError(f"{owner}.shape must be one of {BURST_SHAPES}, got {self.shape!r}")
        if self.form not in NOISE_FORMS:
            raise ValueError(f"{owner}.form must be one of {NOISE_FORMS}, got {self.form!r}")
        for name in ("amplitude", "t_on", "omega", "tau"):
            object.__setattr__(self, name, _check_ranges(owner, getattr(self, name), name))
        dur = tuple(self.duration) if isinstance(self.duration, (tuple, list)) else self.duration
        if dur == (math.inf, math.inf):
            object.__setattr__(self, "duration", (math.inf, math.inf))
        else:
            object.__setattr__(self, "duration", _check_ranges(owner, dur, "duration"))
        if self.shape in ("harmonic", "square") and self.omega[0] <= 0.0:
            raise ValueError(f"{owner}.omega must be > 0 for shape {self.shape!r}, got "
                             f"{self.omega!r}")
        if self.shape == "noise" and self.tau[0] <= 0.0:
            raise ValueError(f"{owner}.tau must be > 0 for shape 'noise', got {self.tau!r}")
        if self.shape in ("ramp-hold", "pulse", "gust") and not (
                0.0 < self.duration[0] and math.isfinite(self.duration[1])):
            raise ValueError(f"{owner}.duration must be finite and > 0 for shape "
                             f"{self.shape!r}, got {self.duration!r}")
        object.__setattr__(self, "base", bool(self.base))

    def sample(self, rng: np.random.Generator, horizon: float | None = None) -> Disturbance:
        shape = self.shape
        amp = rng.uniform(*self.amplitude, size=6)
        if shape not in ("harmonic", "noise"):
            amp = amp * rng.choice([-1.0, 1.0], size=6)
        t_on = float(rng.uniform(*self.t_on))
        length = math.inf
        if shape != "step":
            lo, hi = self.duration
            length = lo if lo == hi else float(rng.uniform(lo, hi))
        t_off = t_on + length
        terms: list[Term] = []
        if shape == "harmonic":
            w = float(rng.uniform(*self.omega))
            phase = float(rng.uniform(0.0, 2.0 * math.pi))
            burst = Harmonic(amplitude=amp, omega=w, phase=phase).during(t_on, t_off)
            if self.base:
                terms.append(_PAPER_BASE.outside(t_on, t_off))
            terms.append(burst)
        else:
            if shape == "square":
                w = float(rng.uniform(*self.omega))
                term: Term = Square(amp, period=2.0 * math.pi / w, duty=0.5, t0=t_on,
                                    t_on=t_on, t_off=t_off)
            elif shape == "ramp-hold":
                term = Ramp(amp / length, t_start=t_on, t_hold=t_off)
            elif shape == "step":
                term = Constant(amp, t_on=t_on)
            elif shape == "pulse":
                term = Constant(amp, t_on=t_on, t_off=t_off)
            elif shape == "gust":
                term = Gust(amp, t0=t_on, duration=length)
            else:
                tau = float(rng.uniform(*self.tau))
                span = horizon if horizon is not None else (
                    t_off if math.isfinite(t_off) else NOISE_SPAN)
                term = Noise(amp, tau, self.form, t_on=t_on, t_off=t_off).draw(rng, span)
            if self.base:
                terms.append(_PAPER_BASE)
            terms.append(term)
        return Disturbance(tuple(terms), name=f"random-{shape}")
