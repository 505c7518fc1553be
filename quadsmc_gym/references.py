"""Tracking references ``q_d(t)`` with analytic first and second derivatives.

A :class:`Reference` is data (a kind and its parameters); its maths lives once, in the
compiled :func:`quadsmc_gym._kernel.reference`, and :meth:`Reference.evaluate` calls it.

============  ==================================================================================
kind          q_d(t) = (x_d, y_d, z_d, phi_d, theta_d, psi_d)
============  ==================================================================================
``paper``     Section 5: ``(0.25, 0.25, 0.5, 0.5 (sin(t+2) + cos(t+2)), 0.5 sin(t+2), pi/5)``
``hover``     constant position, level attitude, constant yaw
``step``      quintic smooth step ``10 tau^3 - 15 tau^4 + 6 tau^5`` between two positions
``circle``    ``x = cx + r cos(w t)``, ``y = cy + r sin(w t)``, ``z = cz + v_z t`` (helix if
              ``v_z != 0``), level attitude
``figure8``   ``x = cx + a sin(w t)``, ``y = cy + a/2 sin(2 w t)``, level attitude
============  ==================================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import _kernel
from ._layout import N_REF

__all__ = ["Reference", "paper", "hover", "step", "circle", "helix", "figure8"]

_KINDS = {
    "paper": _kernel.REF_PAPER,
    "hover": _kernel.REF_HOVER,
    "step": _kernel.REF_STEP,
    "circle": _kernel.REF_CIRCLE,
    "figure8": _kernel.REF_FIGURE8,
}


@dataclass(frozen=True)
class Reference:
    """A reference trajectory: ``kind`` and its parameter vector (see module docstring)."""

    kind: str
    values: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"Reference.kind must be one of {sorted(_KINDS)}, got {self.kind!r}")
        vals = tuple(float(v) for v in self.values)
        if len(vals) > N_REF - 1 or not all(math.isfinite(v) for v in vals):
            raise ValueError(
                f"Reference.values must be at most {N_REF - 1} finite numbers, got {self.values!r}"
            )
        object.__setattr__(self, "values", vals)

    def to_array(self) -> np.ndarray:
        r = np.zeros(N_REF)
        r[0] = _KINDS[self.kind]
        r[1 : 1 + len(self.values)] = self.values
        return r

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, q_d', q_d'')`` at time(s) ``t``; shapes ``t.shape + (6,)``."""
        tt = np.asarray(t, dtype=float)
        q, dq, ddq = _kernel.reference_series(np.atleast_1d(tt).ravel(), self.to_array())
        shape = tt.shape + (6,)
        return q.reshape(shape), dq.reshape(shape), ddq.reshape(shape)


def paper(
    position=(0.25, 0.25, 0.5),
    phi_amplitude: float = 0.5,
    theta_amplitude: float = 0.5,
    phase: float = 2.0,
    psi: float = math.pi / 5,
    rate: float = 1.0,
) -> Reference:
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
