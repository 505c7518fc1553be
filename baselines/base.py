r"""The shared controller interface and the nominal model every controller inverts.

All controllers work on the six axes ``(x, y, z, phi, theta, psi)`` as one length-6 vector
and on a batch of ``N`` rows at once.  The plant of eq. (6) is, per axis ``i``,

.. math::

    \ddot q_i = f_i(z) + b_i(z)\, u_i + \Delta_i(t),

with the drift ``f`` and the input gain ``b`` (:class:`NominalModel`, ``Omega_bar = 0``)

=====  ==================================================  =========================
axis   f_i                                                 b_i
=====  ==================================================  =========================
x      rho_1 x'                                            u_z / M
y      rho_2 y'                                            u_z / M
z      rho_3 z' - g                                        cos(phi) cos(theta) / M
phi    rho_4 psi' theta' + rho_5 phi'^2 + rho_6 Ob theta'  q_1
theta  rho_7 psi' phi' + rho_8 theta'^2 + rho_9 Ob phi'    q_2
psi    rho_10 phi' theta' + rho_11 psi'^2                  q_3
=====  ==================================================  =========================

(eq. (1): ``x'' = (-K_fd x' + u_z u_x)/M``; eq. (4)/(6) misprint ``u_x/M u_x``).  The input gain
of ``x`` and ``y`` depends on the *current* thrust, so every controller computes ``u_z``
first and then ``u_x, u_y`` (docs/design.md; the paper writes ``u_z(t_bar)`` in eq. (27)).

Thrust guard
    ``u_x = M v_x / u_z`` is undefined at ``u_z = 0``.  If ``|u_z| < thrust_floor * M g`` the
    division uses ``sign(u_z) * thrust_floor * M g`` instead (``sign(0) = +1``); the plant,
    which multiplies by the true ``u_z``, then gets a smaller horizontal acceleration than
    asked for, never a blow-up.  Default ``thrust_floor = 0.01``.  ``cos(phi) cos(theta)`` is
    not guarded: it is ``>= cos(1.4)^2 = 0.029`` within the default
    :class:`~quadsmc_gym.simulator.Limits` and never exactly 0 for a finite float angle.

A controller sees what a real one would (docs/design.md): the measured state, the
reference and its derivatives, and its own internal states -- never the disturbance.  Its
core, :meth:`Controller.compute`, depends only on ``(E, E', q', phi, theta, q_d'')``, so it
runs unchanged from the env's observation (:class:`baselines.policy.ControllerPolicy`).
"""

from __future__ import annotations

import abc
import math

import numpy as np

from quadsmc_gym.layout import IPHI, IPSI, ITHETA, IX, IY, IZ, POS, VEL
from quadsmc_gym.params import QuadParams, get_preset

__all__ = ["Controller", "NominalModel", "sig_power", "MODE_FIXED", "MODE_ADAPTIVE",
           "MODE_BARRIER", "MODE_REVERTED", "SIGNALS"]

MODE_FIXED = -1
"""``mode`` of controllers without a gain schedule (fixed gain, equivalent control)."""
MODE_ADAPTIVE = 0
"""``mode``: adaptive law eq. (29) before ``t_bar`` (eq. (28), first case)."""
MODE_BARRIER = 1
"""``mode``: barrier function eq. (30) after ``t_bar``."""
MODE_REVERTED = 2
"""``mode``: after ``t_bar`` but ``|sigma| >= eps``: adaptive law again (docs/design.md)."""

SIGNALS = ("s", "sigma", "Qhat", "mode", "excursions", "u_eq", "u_N")
"""Per-axis ``(N, 6)`` signals a sliding-mode controller exposes after each call."""

# index pairs of the products in the drift of the rotational axes (eq. (6))
_CROSS_A = np.array([IX, IY, IZ, IPSI, IPSI, IPHI])  # phi: psi' theta'; theta: psi' phi'; psi: phi' theta'
_CROSS_B = np.array([IX, IY, IZ, ITHETA, IPHI, ITHETA])
_GYRO = np.array([IX, IY, IZ, ITHETA, IPHI, IPSI])  # phi: Ob theta'; theta: Ob phi'


def sig_power(s: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    r""":math:`\mathrm{sig}(s)^{r} = \mathrm{sign}(s)\,|s|^{r}` (eq. (11), ``r = p/q``).

    For odd ``p, q`` this is the real ``s^{p/q}`` of the paper; it is odd in ``s`` and finite
    for finite ``s`` (``|s|^r`` overflows only beyond ``|s| ~ 10^{185}`` for ``r = 5/3``).
    """
    return np.sign(s) * np.abs(s) ** exponent


class NominalModel:
    """Drift ``f(z)`` and input gain ``b(z)`` of eq. (6) for the six axes (see module doc).

    Parameters
    ----------
    params : QuadParams or preset name
        The controller's *nominal* model (not necessarily the plant's).
    omega_bar : float
        ``Omega_bar = w1 - w2 + w3 - w4`` of eq. (1); 0 in virtual-input mode.
    """

    def __init__(self, params: QuadParams | str, omega_bar: float = 0.0) -> None:
        self.params = get_preset(params)
        rho, qg = self.params.rho, self.params.q
        self.mass = self.params.mass
        self.gravity = self.params.gravity
        z3 = np.zeros(3)
        self.lin = np.concatenate([rho[0:3], z3])  # rho_1..rho_3
        self.quad = np.concatenate([z3, [rho[4], rho[7], rho[10]]])  # rho_5, rho_8, rho_11
        self.cross = np.concatenate([z3, [rho[3], rho[6], rho[9]]])  # rho_4, rho_7, rho_10
        self.gyro = np.concatenate([z3, [rho[5], rho[8], 0.0]]) * float(omega_bar)  # rho_6, rho_9
        self.const = np.array([0.0, 0.0, -self.gravity, 0.0, 0.0, 0.0])
        self.attitude_gain = np.asarray(qg, dtype=float)  # q_1, q_2, q_3
        self.has_gyro = bool(np.any(self.gyro != 0.0))

    def drift(self, dq: np.ndarray) -> np.ndarray:
        """``f(z)`` of eq. (6) for velocities ``dq`` ``(N, 6)`` -> ``(N, 6)``."""
        f = self.lin * dq + self.quad * (dq * dq) + self.cross * (dq[:, _CROSS_A] * dq[:, _CROSS_B])
        if self.has_gyro:
            f = f + self.gyro * dq[:, _GYRO]
        return f + self.const


class Controller(abc.ABC):
    """Base class: a batched controller of the six virtual inputs.

    Parameters
    ----------
    params : QuadParams or preset name
        Nominal model parameters used by the controller (never the disturbance).
    dt : float
        The controller's own period [s]: its internal states are integrated by forward Euler
        with this step, once per call.  Call it every ``dt`` (the runner and the policy
        adapter check that ``dt`` equals the control interval).
    num : int
        Number of batch rows ``N``.
    thrust_floor : float
        Guard of the division by ``u_z`` in ``u_x, u_y``, as a fraction of ``M g`` (module doc).

    Notes
    -----
    Subclasses implement :meth:`compute` (the core) and :meth:`_reset_rows`.  After each call
    the per-axis signals named in :attr:`signals` are attributes of shape ``(N, 6)``.
    """

    signals: tuple[str, ...] = ()

    def __init__(self, params: QuadParams | str, *, dt: float, num: int = 1,
                 thrust_floor: float = 0.01) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"{type(self).__name__}.dt must be in (0, inf) seconds, got {dt!r}")
        if not (isinstance(thrust_floor, (int, float)) and math.isfinite(thrust_floor)
                and thrust_floor > 0):
            raise ValueError(
                f"{type(self).__name__}.thrust_floor must be in (0, inf), got {thrust_floor!r}")
        self.params = get_preset(params)
        self.model = NominalModel(self.params)
        self.dt = float(dt)
        self.thrust_floor = float(thrust_floor)
        self._uz_min = self.thrust_floor * self.params.hover_thrust
        self.reset(num)

    # ---- internal state -------------------------------------------------------------------
    def reset(self, num: int = 1) -> None:
        """Set the batch size to ``num`` and reset every row's internal states."""
        if not (isinstance(num, (int, np.integer)) and num >= 1):
            raise ValueError(f"num must be an integer >= 1, got {num!r}")
        self.num = int(num)
        self._allocate(self.num)
        self.reset_rows(np.ones(self.num, dtype=bool))

    def reset_rows(self, mask) -> None:
        """Reset the internal states of the rows where ``mask`` (``(N,)`` bool) is True."""
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape != (self.num,):
            raise ValueError(f"mask must have shape ({self.num},), got {np.shape(mask)}")
        if m.any():
            self._reset_rows(m)

    @abc.abstractmethod
    def _allocate(self, num: int) -> None:
        """Allocate the ``(num, ...)`` internal-state arrays."""

    @abc.abstractmethod
    def _reset_rows(self, mask: np.ndarray) -> None:
        """Reset the internal states of the rows in ``mask``."""

    # ---- the control law ------------------------------------------------------------------
    def __call__(self, t, state, reference) -> np.ndarray:
        """Control input for the measured ``state`` and the ``reference`` at time ``t``.

        Parameters
        ----------
        t : float or (N,) array
            Time [s] (only recorded, e.g. as ``t_bar``; the laws are time-invariant).
        state : array ``(..., 12)``
            Measured state in the paper's order (eq. (5)); the leading shape must hold
            ``N = num`` rows (``(12,)`` for ``num = 1``).
        reference : tuple ``(q_d, q_d', q_d'')``
            Each broadcastable to the batch, ``(N, 6)`` or ``(6,)`` (as from
            :meth:`~quadsmc_gym.references.Reference.evaluate`).

        Returns
        -------
        u : array ``state.shape[:-1] + (6,)``
            Physical inputs ``(u_x, u_y, u_z, u_phi, u_theta, u_psi)``.
        """
        z = np.asarray(state, dtype=float)
        if z.shape[-1:] != (12,):
            raise ValueError(f"state must have shape (..., 12), got {z.shape}")
        lead = z.shape[:-1]
        z = z.reshape(-1, 12)
        if z.shape[0] != self.num:
            raise ValueError(f"state holds {z.shape[0]} rows but the controller has num="
                             f"{self.num}; call reset(num) first")
        q_d, dq_d, ddq_d = (self._rows(r) for r in reference)
        dq = z[:, VEL]
        u = self.compute(z[:, POS] - q_d, dq - dq_d, dq, z[:, 6], z[:, 8], ddq_d, t=t)
        return u.reshape(lead + (6,))

    @abc.abstractmethod
    def compute(self, error: np.ndarray, error_rate: np.ndarray, velocity: np.ndarray,
                phi: np.ndarray, theta: np.ndarray, ref_acceleration: np.ndarray,
                t=None) -> np.ndarray:
        """The core law from ``E, E', q'`` ``(N, 6)``, ``phi, theta`` ``(N,)`` and ``q_d''``
        ``(N, 6)``; advances the internal states by one period ``dt``.  Returns ``(N, 6)``."""

    # ---- helpers --------------------------------------------------------------------------
    def _invert(self, accel: np.ndarray, phi: np.ndarray, theta: np.ndarray,
                parts: tuple[np.ndarray, ...] = ()) -> tuple[np.ndarray, ...]:
        """Solve ``b(z) u = accel`` for ``u``, ``u_z`` first (module doc).

        ``accel`` is the commanded input-gain times input ``(N, 6)``; each array of ``parts``
        (terms that sum to ``accel``) is divided by the same ``b``.  Returns ``(u, *parts/b)``.
        """
        m = self.model.mass
        b = np.empty_like(accel)
        b[:, IZ] = np.cos(phi) * np.cos(theta) / m
        u_z = accel[:, IZ] / b[:, IZ]
        uz_div = np.where(np.abs(u_z) < self._uz_min,
                          np.where(u_z < 0.0, -self._uz_min, self._uz_min), u_z)
        b[:, IX] = uz_div / m
        b[:, IY] = b[:, IX]
        b[:, 3:] = self.model.attitude_gain
        return (accel / b,) + tuple(p / b for p in parts)

    def _rows(self, value) -> np.ndarray:
        a = np.asarray(value, dtype=float)
        if a.shape == (self.num, 6):
            return a
        try:
            return np.broadcast_to(a, (self.num, 6))
        except ValueError:
            raise ValueError(f"each reference array must broadcast to ({self.num}, 6), "
                             f"got {a.shape}") from None

    def _time(self, t) -> np.ndarray:
        return np.broadcast_to(np.asarray(np.nan if t is None else t, dtype=float), (self.num,))

    def __repr__(self) -> str:
        gains = getattr(self, "gains", None)
        return f"{type(self).__name__}(params={self.params.name!r}, dt={self.dt}, num={self.num}, gains={gains!r})"
