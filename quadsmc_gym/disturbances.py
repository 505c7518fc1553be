r"""Matched disturbances ``Delta_i(t)`` added to each of the six accelerations (eq. (6)).

One shape covers every deterministic disturbance here: a harmonic per axis, replaced by
another harmonic on a window ``[t_on, t_off)``,

.. math::

    \Delta_i(t) = \begin{cases} b'_i + a'_i \sin(\omega'_i t + \varphi'_i) & t_{on} \le t < t_{off}
                  \\ b_i + a_i \sin(\omega_i t + \varphi_i) & \text{otherwise} \end{cases}

(paper nominal: ``b = 1, a = -0.1, omega = 2``; paper abrupt: the same with
``b' = 0, a' = 2.5, omega' = 2`` on ``[10, 15)``; a step or an impulse is a window with a
different offset; a 1-cosine gust, :func:`gust`, is a window whose harmonic is the base's plus
the gust's, exact when both share one frequency).  The maths lives once, in :func:`quadsmc_gym._kernel.disturbance`.

Random families (:class:`RandomSinusoid`, :class:`RandomStep`) draw a :class:`Disturbance`
with :meth:`sample`, from the generator they are given (the env's ``np_random``) and from
nothing else.  Every disturbance object has ``sample(rng)`` (deterministic ones return
themselves), so a scenario treats both alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import _kernel
from ._layout import D_BASE, D_BURST, D_T_OFF, D_T_ON, N_DIST

__all__ = [
    "Harmonic",
    "Disturbance",
    "RandomSinusoid",
    "RandomStep",
    "zero",
    "paper_nominal",
    "paper_abrupt",
    "step",
    "impulse",
    "gust",
]


def _vec6(owner: str, name: str, value) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
        # (np.broadcast_to is slow, and random families build these at every reset)
        if arr.ndim == 0:
            arr = np.full(6, arr)
        elif arr.shape != (6,):
            arr = np.broadcast_to(arr, (6,))
    except ValueError:
        raise ValueError(f"{owner}.{name} must be a scalar or 6 values, got {value!r}") from None
    if not np.isfinite(arr).all():
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    return tuple(arr.tolist())


@dataclass(frozen=True)
class Harmonic:
    """``b + a sin(omega t + phase)`` per axis; each field a scalar or 6 values."""

    offset: tuple[float, ...] = 0.0  # type: ignore[assignment]
    amplitude: tuple[float, ...] = 0.0  # type: ignore[assignment]
    omega: tuple[float, ...] = 0.0  # type: ignore[assignment]
    phase: tuple[float, ...] = 0.0  # type: ignore[assignment]

    def __post_init__(self) -> None:
        for name in ("offset", "amplitude", "omega", "phase"):
            object.__setattr__(self, name, _vec6("Harmonic", name, getattr(self, name)))

    def to_array(self) -> np.ndarray:
        return np.concatenate([self.offset, self.amplitude, self.omega, self.phase])


@dataclass(frozen=True)
class Disturbance:
    """``base`` harmonic everywhere except ``burst`` on ``[t_on, t_off)``."""

    base: Harmonic = field(default_factory=Harmonic)
    burst: Harmonic = field(default_factory=Harmonic)
    t_on: float = math.inf
    t_off: float = math.inf
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        if math.isnan(self.t_on) or math.isnan(self.t_off) or self.t_off < self.t_on:
            raise ValueError(
                f"Disturbance window must satisfy t_on <= t_off, got [{self.t_on}, {self.t_off})"
            )

    def to_array(self) -> np.ndarray:
        d = np.zeros(N_DIST)
        d[D_BASE : D_BASE + 24] = self.base.to_array()
        d[D_BURST : D_BURST + 24] = self.burst.to_array()
        d[D_T_ON] = self.t_on
        d[D_T_OFF] = self.t_off
        return d

    def evaluate(self, t) -> np.ndarray:
        """``Delta(t)``, shape ``t.shape + (6,)``."""
        tt = np.asarray(t, dtype=float)
        out = _kernel.disturbance_series(np.atleast_1d(tt).ravel(), self.to_array())
        return out.reshape(tt.shape + (6,))

    def sample(self, rng: np.random.Generator | None = None) -> Disturbance:
        """Deterministic: itself (the interface shared with the random families)."""
        return self


def zero() -> Disturbance:
    return Disturbance(name="zero")


_PAPER_BASE = Harmonic(offset=1.0, amplitude=-0.1, omega=2.0)


def paper_nominal() -> Disturbance:
    """Section 5.1: ``Delta_i = 1 - 0.1 sin(2t)`` on all six axes."""
    return Disturbance(base=_PAPER_BASE, name="paper-nominal")


def paper_abrupt(t_on: float = 10.0, t_off: float = 15.0, amplitude: float = 2.5) -> Disturbance:
    """Section 5.2: nominal, but ``Delta_i = 2.5 sin(2t)`` for ``t`` in ``[10, 15)``."""
    return Disturbance(
        base=_PAPER_BASE,
        burst=Harmonic(amplitude=amplitude, omega=2.0),
        t_on=t_on,
        t_off=t_off,
        name="paper-abrupt",
    )


def step(magnitude=1.0, t_on: float = 5.0, base: Harmonic | None = None) -> Disturbance:
    """``base`` (default zero) plus a constant ``magnitude`` per axis from ``t_on`` on."""
    b = base or Harmonic()
    burst = Harmonic(np.add(b.offset, magnitude), b.amplitude, b.omega, b.phase)
    return Disturbance(base=b, burst=burst, t_on=t_on, t_off=math.inf, name="step")


def impulse(magnitude=5.0, t_on: float = 5.0, width: float = 0.1,
            base: Harmonic | None = None) -> Disturbance:
    """``base`` plus a rectangular pulse of ``magnitude`` on ``[t_on, t_on + width)``."""
    if not width > 0:
        raise ValueError(f"impulse width must be in (0, inf), got {width!r}")
    b = base or Harmonic()
    burst = Harmonic(np.add(b.offset, magnitude), b.amplitude, b.omega, b.phase)
    return Disturbance(base=b, burst=burst, t_on=t_on, t_off=t_on + width, name="impulse")


def gust(amplitude=2.5, t_on: float = 10.0, duration: float = math.pi,
         base: Harmonic | None = None) -> Disturbance:
    r"""``base`` (default zero) plus a 1-cosine gust on ``[t_on, t_on + T)``, ``T = duration``:

    .. math::

        \Delta_i(t) = \text{base}_i(t) + \frac{A_i}{2}\Bigl(1 - \cos\frac{2\pi (t - t_{on})}{T}\Bigr)
        \quad (t_{on} \le t < t_{on} + T), \qquad \text{base}_i(t) \text{ otherwise.}

    The window holds one harmonic, so the gust is written as one: with ``w = 2 pi / T``,
    ``-A/2 cos(w (t - t_on)) = (A/2) sin(w t + phi_g)``, ``phi_g = -w t_on - pi/2``; on the
    window the offset is ``b_i + A_i/2`` and the sine is the phasor sum of the base's
    ``a_i sin(omega_i t + phi_i)`` and the gust's.  That sum is one sinusoid -- so the value is
    *exact* -- only when ``omega_i = w`` or ``a_i = 0``; any other base raises ``ValueError``
    instead of silently dropping the base's sine inside the window.  With the paper's nominal
    base (``omega = 2``) use ``duration = pi`` (the default).  ``Delta`` is continuous at both
    ends of the window.

    Parameters
    ----------
    amplitude : float or 6 floats
        Peak ``A_i`` of the gust (reached at ``t_on + T/2``) [m/s^2 or rad/s^2].
    t_on : float
        Start of the gust [s], finite.
    duration : float
        Length ``T`` of the gust [s], in ``(0, inf)``.
    base : Harmonic, optional
        The disturbance outside (and under) the gust; default zero.
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"gust duration must be in (0, inf) seconds, got {duration!r}")
    if not (isinstance(t_on, (int, float)) and math.isfinite(t_on)):
        raise ValueError(f"gust t_on must be a finite time [s], got {t_on!r}")
    b = base or Harmonic()
    amp = np.array(_vec6("gust", "amplitude", amplitude))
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
        d = step(mag, t_on=t_on, base=_PAPER_BASE)
        return Disturbance(d.base, d.burst, d.t_on, d.t_off, name="random-step")
