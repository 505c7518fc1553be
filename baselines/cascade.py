r"""Cascaded NTSMC for rotor mode: position loop -> desired attitude -> attitude loop -> mixer.

In rotor mode (``QuadSMCEnv(action_mode="rotor")``, docs/derivation.md section 8) the thrust
direction ``(u_x, u_y)`` is not an input: it is the attitude.  The paper's NTSMC therefore runs
as a cascade (one call per control period ``dt``):

1. **Position loop.**  The NTSMC of :mod:`baselines.ntsmc` on the axes ``x, y, z`` (eq. (7)-(30)
   with ``Omega_bar = 0``) gives the virtual inputs ``u_x, u_y, u_z`` it would apply in virtual
   mode (``u_z`` first, then ``u_x = M v_x / u_z``, :mod:`baselines.base`).
2. **Desired attitude.**  ``(u_x, u_y)`` is the horizontal part of the body z axis, so with
   the reference yaw ``psi_d``

   .. math::

       \phi_d = \arcsin\big(\mathrm{clip}(u_x \sin\psi_d - u_y \cos\psi_d)\big), \qquad
       \theta_d = \arcsin\big(\mathrm{clip}((u_x \cos\psi_d + u_y \sin\psi_d)/\cos\phi_d)\big),

   each argument clipped to ``[-sin(tilt_max), sin(tilt_max)]`` (so ``|phi_d|, |theta_d| <=
   tilt_max``).  At ``psi = psi_d`` these invert ``u_x = cos phi sin theta cos psi + sin phi
   sin psi``, ``u_y = cos phi sin theta sin psi - sin phi cos psi`` exactly.
3. **Command filter.**  ``phi_d, theta_d`` are passed through a critically damped (by
   default) second-order filter ``x'' = w_n^2 (c - x) - 2 zeta w_n x'`` per axis, discretised
   exactly for a command ``c`` held over ``dt`` (zero-order hold).  Its state ``(x, x')`` and
   ``x''`` at the current sample are the attitude reference ``(q_d, q_d', q_d'')``: smooth
   derivatives without differentiating the (switching) position loop.  The filter starts at
   rest at the first command after a reset.
4. **Attitude loop.**  The NTSMC on ``phi, theta, psi`` tracks the filtered ``phi_d,
   theta_d`` and the reference ``psi_d`` (the gyroscopic terms ``J_r Omega_bar`` are left to
   the robust term: the nominal model has ``Omega_bar = 0``).
5. **Mixer.**  Eq. (2) inverted (:func:`quadsmc_gym.rotor.unmix`): squared speeds
   ``s = w^2`` from ``(u_z, u_phi, u_theta, u_psi)``.  Yaw has the lowest priority: ``u_psi``
   enters ``s`` as ``+-u_psi / 4`` and is scaled down (by the largest factor in ``[0, 1]``)
   until every ``s_i`` is within ``[w_min^2, w_max^2]``; what is still outside is clipped.
   ``w = sqrt(s)`` is within the rotor limits always.

The output is the four rotor speeds [rad/s] (the physical units of rotor mode; the env's
``physical_to_action`` maps them to actions).  Like every controller it sees only the state and
the reference, never the disturbance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from quadsmc_gym.layout import IPHI, IPSI, ITHETA, IX, IY, IZ, POS, VEL
from quadsmc_gym.params import QuadParams, get_preset
from quadsmc_gym.rotor import rotor_limits, unmix

from .gains import NTSMCGains
from .ntsmc import BarrierAdaptiveNTSMC

__all__ = ["CascadeGains", "CascadeNTSMC", "desired_attitude"]

_POSITION = NTSMCGains(switching="tanh", h=0.05)
_ATTITUDE_GAINS = NTSMCGains(switching="tanh", c1=15.0, c2=1.0, alpha=3.0, mu=15.0, h=0.1)
_YAW_SIGN = np.array([1.0, -1.0, 1.0, -1.0])  # d s_i / d u_psi = _YAW_SIGN / 4
_TRANSLATION = np.array([IX, IY, IZ])
_ATTITUDE = np.array([IPHI, ITHETA, IPSI])


def desired_attitude(u_x, u_y, psi_d, tilt_max: float) -> np.ndarray:
    """``(phi_d, theta_d)`` ``(..., 2)`` whose thrust direction at yaw ``psi_d`` is
    ``(u_x, u_y)`` (module doc, step 2), each ``asin`` argument clipped to
    ``[-sin(tilt_max), sin(tilt_max)]``."""
    lim = math.sin(tilt_max)
    sp, cp = np.sin(psi_d), np.cos(psi_d)
    phi_d = np.arcsin(np.clip(u_x * sp - u_y * cp, -lim, lim))
    theta_d = np.arcsin(np.clip((u_x * cp + u_y * sp) / np.cos(phi_d), -lim, lim))
    return np.stack([phi_d, theta_d], axis=-1)


@dataclass(frozen=True)
class CascadeGains:
    """Gains of :class:`CascadeNTSMC`.

    Attributes
    ----------
    position : NTSMCGains
        NTSMC gains of the position loop (only the ``x, y, z`` entries are used).  Default
        Table 3 with ``tanh`` switching (Remark 3; the sgn law chatters at 100 Hz, and the
        chattering would be the attitude command) and boundary layer ``h = 0.05``.
    attitude : NTSMCGains
        NTSMC gains of the attitude loop (``phi, theta, psi`` entries).  Default ``tanh`` with
        ``lambda = c1/c2 = 15`` rad/s, ``alpha = 3``, ``mu = 15`` rad/s^2, ``h = 0.1``: the
        inner loop must be faster than the position loop (Table 3's ``lambda = 1`` and
        ``mu = 1.5`` are not), and its boundary-layer gain ``mu / h`` small enough for 100 Hz.
        Measured on ``paper-abrupt-reference`` in rotor mode at 100 Hz (position RMSE over
        x, y, z / mean fraction of rotors at a limit): Table 3 in both loops 2.3 m; the
        attitude gains above with ``h = 0.01`` in both loops 0.103 m / 0.25 (the rotors
        chatter between their limits); the defaults 0.112 m / 0.01.
    tilt_max : float
        Bound of the desired roll and pitch [rad], in ``(0, pi/2)``.  Default 0.6.
    filter_bandwidth : float
        ``w_n`` of the command filter [rad/s], > 0.  Default 20.
    filter_damping : float
        ``zeta`` of the command filter, > 0.  Default 1 (critical damping).
    """

    position: NTSMCGains = field(default_factory=lambda: _POSITION)
    attitude: NTSMCGains = field(default_factory=lambda: _ATTITUDE_GAINS)
    tilt_max: float = 0.6
    filter_bandwidth: float = 20.0
    filter_damping: float = 1.0

    def __post_init__(self) -> None:
        for name in ("position", "attitude"):
            if not isinstance(getattr(self, name), NTSMCGains):
                raise ValueError(f"CascadeGains.{name} must be an NTSMCGains, "
                                 f"got {type(getattr(self, name)).__name__}")
        if not (math.isfinite(self.tilt_max) and 0.0 < self.tilt_max < math.pi / 2):
            raise ValueError(f"CascadeGains.tilt_max must be in (0, pi/2), got {self.tilt_max!r}")
        for name in ("filter_bandwidth", "filter_damping"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CascadeGains.{name} must be in (0, inf), got {v!r}")


class CascadeNTSMC:
    """Cascaded barrier-adaptive NTSMC for rotor mode (module docstring), batched.

    Parameters
    ----------
    params : QuadParams or preset name
        Nominal model; it must have ``lift_factor`` and ``rotor_speed_limits`` (``reference``).
    gains : CascadeGains, optional
    dt : float
        Controller period [s] (the internal states advance once per call).
    num : int
        Batch rows ``N``.

    Attributes
    ----------
    outer, inner : BarrierAdaptiveNTSMC
        The position and the attitude loop (their signals ``s, sigma, Qhat, ...`` are theirs).
    attitude_command : (N, 2) array
        ``(phi_d, theta_d)`` of step 2 at the last call (before the filter).
    virtual_input : (N, 6) array
        ``(u_x, u_y, u_z, u_phi, u_theta, u_psi)`` commanded at the last call (before the mixer).
    yaw_scale : (N,) array
        Factor applied to ``u_psi`` by the mixer at the last call (1: no saturation).
    """

    def __init__(self, params: QuadParams | str, gains: CascadeGains | None = None, *,
                 dt: float, num: int = 1) -> None:
        self.params = get_preset(params)
        self.gains = CascadeGains() if gains is None else gains
        if not isinstance(self.gains, CascadeGains):
            raise ValueError(f"CascadeNTSMC.gains must be a CascadeGains, "
                             f"got {type(self.gains).__name__}")
        self.lift_factor, w_lo, w_hi = rotor_limits(self.params)
        self.rotor_speed_limits = (w_lo, w_hi)
        self._s_lo, self._s_hi = w_lo * w_lo, w_hi * w_hi
        self.outer = BarrierAdaptiveNTSMC(self.params, self.gains.position, dt=dt, num=num)
        self.inner = BarrierAdaptiveNTSMC(self.params, self.gains.attitude, dt=dt, num=num)
        self.dt = self.outer.dt
        wn, zeta = self.gains.filter_bandwidth, self.gains.filter_damping
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
        big = np.zeros((3, 3))  # exact ZOH discretisation of x' = A x + B c
        big[:2, :2] = a
        big[1, 2] = wn * wn
        e = expm(big * self.dt)
        self._ad, self._bd = e[:2, :2], e[:2, 2]
        self._wn, self._zeta = wn, zeta
        self.reset(num)

    # ---- internal state ---------------------------------------------------------------------
    def reset(self, num: int = 1) -> None:
        """Set the batch size to ``num`` and reset every row."""
        self.outer.reset(num)
        self.inner.reset(num)
        self.num = self.outer.num
        self._filter = np.zeros((self.num, 2, 2))  # [row, (phi, theta), (x, x')]
        self._fresh = np.ones(self.num, dtype=bool)
        self.attitude_command = np.zeros((self.num, 2))
        self.virtual_input = np.zeros((self.num, 6))
        self.yaw_scale = np.ones(self.num)

    def reset_rows(self, mask) -> None:
        """Reset the rows where ``mask`` (``(N,)`` bool) is True."""
        m = np.asarray(mask, dtype=bool).reshape(-1)
        self.outer.reset_rows(m)
        self.inner.reset_rows(m)
        self._filter[m] = 0.0
        self._fresh[m] = True

    # ---- the law ----------------------------------------------------------------------------
    def __call__(self, t, state, reference) -> np.ndarray:
        """Rotor speeds [rad/s] ``state.shape[:-1] + (4,)`` for the measured ``state`` ``(...,
        12)`` and ``reference = (q_d, q_d', q_d'')`` (only its ``x, y, z, psi`` entries are
        used; roll and pitch are the cascade's own)."""
        z = np.asarray(state, dtype=float)
        if z.shape[-1:] != (12,):
            raise ValueError(f"state must have shape (..., 12), got {z.shape}")
        lead = z.shape[:-1]
        z = z.reshape(-1, 12)
        if z.shape[0] != self.num:
            raise ValueError(f"state holds {z.shape[0]} rows but the controller has num="
                             f"{self.num}; call reset(num) first")
        q_d, dq_d, ddq_d = (np.array(self.outer._rows(r)) for r in reference)
        q, dq = z[:, POS], z[:, VEL]
        phi, theta = z[:, 6], z[:, 8]

        # 1. position loop (attitude errors zeroed: that loop's attitude axes stay at rest)
        err, derr = q - q_d, dq - dq_d
        e_out, de_out = np.zeros_like(err), np.zeros_like(derr)
        e_out[:, _TRANSLATION], de_out[:, _TRANSLATION] = err[:, _TRANSLATION], derr[:, _TRANSLATION]
        u_out = self.outer.compute(e_out, de_out, dq, phi, theta, ddq_d, t=t)
        u_x, u_y = u_out[:, IX], u_out[:, IY]

        # 2. desired roll and pitch for the reference yaw
        cmd = desired_attitude(u_x, u_y, q_d[:, IPSI], self.gains.tilt_max)
        self.attitude_command = cmd

        # 3. command filter: reference at this sample, then advance with cmd held over dt
        f = self._filter
        if self._fresh.any():
            f[self._fresh, :, 0] = cmd[self._fresh]
            f[self._fresh, :, 1] = 0.0
            self._fresh[:] = False
        acc = self._wn**2 * (cmd - f[:, :, 0]) - 2.0 * self._zeta * self._wn * f[:, :, 1]
        q_d[:, IPHI:ITHETA + 1] = f[:, :, 0]
        dq_d[:, IPHI:ITHETA + 1] = f[:, :, 1]
        ddq_d[:, IPHI:ITHETA + 1] = acc
        ad = self._ad  # f @ ad.T term by term: the same bits for one row and a batch, any host
        self._filter = np.stack([f[:, :, 0] * ad[r, 0] + f[:, :, 1] * ad[r, 1] for r in range(2)],
                                axis=-1) + cmd[:, :, None] * self._bd

        # 4. attitude loop
        err, derr = q - q_d, dq - dq_d
        e_in, de_in = np.zeros_like(err), np.zeros_like(derr)
        e_in[:, _ATTITUDE], de_in[:, _ATTITUDE] = err[:, _ATTITUDE], derr[:, _ATTITUDE]
        u_in = self.inner.compute(e_in, de_in, dq, phi, theta, ddq_d, t=t)

        u = np.concatenate([u_out[:, :3], u_in[:, 3:]], axis=1)
        self.virtual_input = u
        return self.mix(u[:, 2:]).reshape(lead + (4,))

    def mix(self, u: np.ndarray) -> np.ndarray:
        """Rotor speeds ``(N, 4)`` within the limits for ``(u_z, u_phi, u_theta, u_psi)``
        ``(N, 4)``: eq. (2) inverted, yaw scaled down first, then clipped (module doc, 5)."""
        u = np.array(u, dtype=float)
        u[:, 0] = np.maximum(u[:, 0], 0.0)
        u_psi = u[:, 3].copy()
        u[:, 3] = 0.0
        s0 = unmix(u, self.lift_factor)
        d = _YAW_SIGN * (u_psi[:, None] / 4.0)  # s = s0 + c d, c in [0, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(d > 0, (self._s_hi - s0) / d,
                            np.where(d < 0, (self._s_lo - s0) / d, np.inf))
        c = np.clip(np.min(room, axis=1), 0.0, 1.0)
        self.yaw_scale = c
        s = np.clip(s0 + c[:, None] * d, self._s_lo, self._s_hi)
        return np.sqrt(s)

    def __repr__(self) -> str:
        return (f"CascadeNTSMC(params={self.params.name!r}, dt={self.dt}, num={self.num}, "
                f"gains={self.gains!r})")
