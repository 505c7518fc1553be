r"""PID baseline with gravity feed-forward, on the same interface as the sliding-mode family.

Per axis, a PID on the tracking error gives a commanded acceleration

.. math::

    a_i = -\big(k_{p,i} E_i + k_{i,i} \textstyle\int E_i\,dt + k_{d,i} \dot E_i\big),

and the six virtual inputs invert only the input gains of eq. (6) (no drift cancellation,
no reference feed-forward; :mod:`baselines.base`)::

    u_z = M (g + a_z) / (cos(phi) cos(theta))     gravity feed-forward
    u_x = M a_x / u_z,   u_y = M a_y / u_z         u_z first, the same thrust guard
    u_phi = a_phi / q_1, u_theta = a_theta / q_2, u_psi = a_psi / q_3

The error integral is the controller's own state, forward Euler at its period ``dt`` and
clipped to ``+-integral_limit`` (anti-windup).
"""

from __future__ import annotations

import numpy as np

from quadsmc_gym.layout import IZ

from .base import Controller
from .gains import PIDGains

__all__ = ["PID"]


class PID(Controller):
    """PID with gravity feed-forward (docs/design.md), batched over ``N`` rows.

    Parameters
    ----------
    params : QuadParams or preset name
        Nominal model (mass, gravity, ``q_1..q_3``).
    gains : PIDGains, optional
    dt : float
        Controller period [s].
    num : int
    thrust_floor : float
        Division guard of ``u_x, u_y`` (:mod:`baselines.base`).

    Attributes
    ----------
    integral : (N, 6) array
        The clipped error integral (before this call's update is applied: value at ``t_k``).
    """

    signals = ()

    def __init__(self, params, gains: PIDGains | None = None, *, dt: float, num: int = 1,
                 thrust_floor: float = 0.01) -> None:
        gains = PIDGains() if gains is None else gains
        if not isinstance(gains, PIDGains):
            raise ValueError(f"PID.gains must be a PIDGains, got {type(gains).__name__}")
        self.gains = gains
        self._kp, self._ki, self._kd = (gains.array(n) for n in ("kp", "ki", "kd"))
        self._ilim = gains.array("integral_limit")
        super().__init__(params, dt=dt, num=num, thrust_floor=thrust_floor)

    def _allocate(self, num: int) -> None:
        self.integral = np.zeros((num, 6))

    def _reset_rows(self, mask: np.ndarray) -> None:
        self.integral[mask] = 0.0

    def compute(self, error, error_rate, velocity, phi, theta, ref_acceleration, t=None):
        """PID acceleration command inverted through the input gains (module docstring)."""
        accel = -(self._kp * error + self._ki * self.integral + self._kd * error_rate)
        accel[:, IZ] += self.model.gravity  # gravity feed-forward
        (u,) = self._invert(accel, phi, theta)
        self.integral = np.clip(self.integral + self.dt * error, -self._ilim, self._ilim)
        return u
