r"""Rotor mode: the mixer of eq. (2), its inverse, and the rotor data of a preset.

With rotor speeds ``w = (w_1, w_2, w_3, w_4)`` [rad/s] and the lift factor ``K_p`` (``b`` of
refs. [34]-[36]), eq. (2) gives the inputs of eq. (1)

.. math::

    u_z = K_p \sum_i w_i^2, \quad u_\phi = K_p (w_3^2 - w_1^2), \quad
    u_\theta = K_p (w_4^2 - w_2^2), \quad u_\psi = w_1^2 - w_2^2 + w_3^2 - w_4^2,

and ``Omega_bar = w_1 - w_2 + w_3 - w_4`` (the gyroscopic terms of eq. (1)).  ``u_psi`` carries
no drag factor: the yaw equation of eq. (1) multiplies it by ``C_D = d`` already (erratum M7).
The map ``s = w^2 -> (u_z, u_phi, u_theta, u_psi)`` is linear and invertible
(:func:`unmix`).  The thrust direction ``(u_x, u_y)`` is a function of the attitude, not of
the rotors; the compiled kernel evaluates it at every RK4 stage
(:func:`quadsmc_gym._kernel.thrust_direction`).  The kernel's own mixer is
:func:`quadsmc_gym._kernel.mix_rotor`; the functions here are its batch-first NumPy twins for
controllers and tests (``tests/test_rotor.py`` checks that they agree).
"""

from __future__ import annotations

import math

import numpy as np

from .params import QuadParams

__all__ = ["rotor_limits", "hover_rotor_speed", "mix", "unmix", "thrust_direction"]


def rotor_limits(params: QuadParams) -> tuple[float, float, float]:
    """``(K_p, w_min, w_max)`` of ``params`` for rotor mode; ``ValueError`` if it has none.

    Rotor mode needs the lift factor ``K_p`` of eq. (2) and the rotor speed limits, which the
    ``paper`` preset does not give (erratum M6); the ``reference`` preset has both.
    """
    if params.lift_factor is None or params.rotor_speed_limits is None:
        raise ValueError(
            "action_mode='rotor' needs params.lift_factor (K_p of eq. (2)) and "
            "params.rotor_speed_limits, got lift_factor="
            f"{params.lift_factor!r}, rotor_speed_limits={params.rotor_speed_limits!r} "
            f"(preset {params.name!r}); use params='reference'")
    lo, hi = params.rotor_speed_limits
    return float(params.lift_factor), float(lo), float(hi)


def hover_rotor_speed(params: QuadParams) -> float:
    """Hover rotor speed ``w_h = sqrt(M g / (4 K_p))`` [rad/s] (eq. (2) with ``u_z = M g``)."""
    kp, _, _ = rotor_limits(params)
    return math.sqrt(params.hover_thrust / (4.0 * kp))


def mix(w: np.ndarray, lift_factor: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2): rotor speeds ``w`` ``(..., 4)`` -> ``(u_z, u_phi, u_theta, u_psi)`` ``(..., 4)``
    and ``Omega_bar`` ``(...)``."""
    w = np.asarray(w, dtype=float)
    s = w * w
    u = np.stack([lift_factor * s.sum(axis=-1), lift_factor * (s[..., 2] - s[..., 0]),
                  lift_factor * (s[..., 3] - s[..., 1]),
                  s[..., 0] - s[..., 1] + s[..., 2] - s[..., 3]], axis=-1)
    return u, w[..., 0] - w[..., 1] + w[..., 2] - w[..., 3]


def unmix(u: np.ndarray, lift_factor: float) -> np.ndarray:
    r"""Inverse of :func:`mix`: ``(u_z, u_phi, u_theta, u_psi)`` ``(..., 4)`` -> squared rotor
    speeds ``w^2`` ``(..., 4)`` (may be negative if ``u`` is not reachable).

    With ``A = w_1^2 + w_3^2 = (u_z / K_p + u_psi) / 2`` and
    ``B = w_2^2 + w_4^2 = (u_z / K_p - u_psi) / 2``:
    ``w_1^2 = (A - u_phi / K_p)/2``, ``w_3^2 = (A + u_phi / K_p)/2``,
    ``w_2^2 = (B - u_theta / K_p)/2``, ``w_4^2 = (B + u_theta / K_p)/2``.
    """
    u = np.asarray(u, dtype=float)
    uz, uphi, uth, upsi = (u[..., i] for i in range(4))
    a = 0.5 * (uz / lift_factor + upsi)
    b = 0.5 * (uz / lift_factor - upsi)
    return np.stack([0.5 * (a - uphi / lift_factor), 0.5 * (b - uth / lift_factor),
                     0.5 * (a + uphi / lift_factor), 0.5 * (b + uth / lift_factor)], axis=-1)


def thrust_direction(phi, theta, psi) -> np.ndarray:
    """``(u_x, u_y)`` ``(..., 2)`` of eq. (1)/(2):
    ``u_x = cos phi sin theta cos psi + sin phi sin psi``,
    ``u_y = cos phi sin theta sin psi - sin phi cos psi``."""
    phi, theta, psi = (np.asarray(v, dtype=float) for v in (phi, theta, psi))
    return np.stack([np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi),
                     np.cos(phi) * np.sin(theta) * np.sin(psi) - np.sin(phi) * np.cos(psi)],
                    axis=-1)
