"""Physical parameters of the quadrotor model (paper Table 1-2, eq. (3)).

Parameters are data: a frozen dataclass with a unit and a source per value, validated on
construction.  Model mismatch is made with :func:`dataclasses.replace`::

    plant = dataclasses.replace(PAPER, mass=0.55)

Two presets exist (see ``docs/derivation.md`` section 1 and docs/design.md):

``paper``
    Table 2 of Alattas et al. (2022) exactly as printed.  No lift factor ``K_p`` is given
    there, so rotor-level quantities are undefined for this preset.
``reference``
    The physically consistent vehicle of the paper's references [34]-[36]
    (Mokhtari/Benallegue line).  Table 2's ``3.8278e-5`` and ``3.2320e-2`` are most likely
    slips for this preset's ``3.8278e-3`` and ``3.2320e-7``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ._validate import real, reals

__all__ = ["QuadParams", "PAPER", "REFERENCE", "PRESETS", "get_preset", "FRICTION_FORMS",
           "ROTOR_SPINS"]

FRICTION_FORMS = ("printed", "odd")
"""``QuadParams.friction``: eq. (1)'s ``-K_fa phi'^2`` as printed, or odd ``-K_fa phi'|phi'|``."""
ROTOR_SPINS = ("printed", "consistent")
"""``QuadParams.rotor_spin``: eq. (1)'s gyroscopic signs as printed, or consistent with eq. (2)."""


def _positive(name: str, value, *, allow_zero: bool = False) -> float:
    return real(f"QuadParams.{name}", value, low=0.0, low_open=not allow_zero)


def _vec3(name: str, value, *, allow_zero: bool = False) -> tuple[float, float, float]:
    return reals(f"QuadParams.{name}", value, 3, low=0.0,  # type: ignore[return-value]
                 low_open=not allow_zero)


@dataclass(frozen=True)
class QuadParams:
    """Parameters of the disturbed 6-DoF quadrotor, eq. (1)-(3).

    Attributes
    ----------
    mass : float
        ``M`` [kg], vehicle mass.
    gravity : float
        ``g`` [m/s^2].
    inertia : tuple of 3 floats
        ``(I_xx, I_yy, I_zz)`` [kg m^2] (Table 1 writes N m/rad/s^2).
    k_fd : tuple of 3 floats
        ``(K_fd_xx, K_fd_yy, K_fd_zz)`` [N s/m], translational drag coefficients.
    k_fa : tuple of 3 floats
        ``(K_fa_xx, K_fa_yy, K_fa_zz)`` [N m s^2/rad^2], aerodynamic friction factors of the
        rotational axes (they multiply the squared rates in eq. (1)).
    arm_length : float
        ``D`` [m], distance between rotor axis and centre.
    rotor_inertia : float
        ``J_r`` [kg m^2], rotor inertia (gyroscopic terms, eq. (1)).
    yaw_coefficient : float
        ``C_D`` of eq. (1): the factor multiplying ``u_psi`` in the yaw equation.  For the
        ``reference`` preset this is the rotor drag factor ``d`` [N m s^2/rad^2] and ``u_psi``
        is ``w1^2 - w2^2 + w3^2 - w4^2``; eq. (2) writes ``C_d`` again in ``u_psi``, which would
        count it twice (erratum, see docs/derivation.md).
    lift_factor : float or None
        ``K_p`` [N s^2/rad^2] of eq. (2); ``None`` if the preset gives none (``paper``).
    rotor_speed_limits : tuple of 2 floats or None
        ``(w_min, w_max)`` [rad/s] of each rotor, ``None`` if unknown.
    friction : {"printed", "odd"}
        Form of the rotational friction of eq. (1).  ``"printed"`` (the paper's, default):
        ``-K_fa phi'^2``, a torque of one sign for both directions of rotation (it
        accelerates a negative rate; on the ``paper`` preset a rate below
        ``-sqrt(a_max I_xx / K_fa)`` = -1.854 rad/s outgrows a 50 rad/s^2 authority and runs
        away).  ``"odd"``: ``-K_fa phi' |phi'|``, a drag that always opposes the rotation
        (docs/derivation.md, "Two printed terms that are not physical").
    rotor_spin : {"printed", "consistent"}
        Spin directions behind the gyroscopic terms of eq. (1) (rotor mode only: in virtual
        mode ``Omega_bar = 0``).  ``"printed"`` (default): eq. (1)'s signs, i.e. rotors 1 and
        3 spinning about +z, ``Omega_bar = w1 - w2 + w3 - w4``.  ``"consistent"``: rotors 1
        and 3 spin about -z, as eq. (2)'s yaw torque ``+(w1^2 - w2^2 + w3^2 - w4^2)`` (their
        drag reaction) requires, so the gyroscopic terms use ``-Omega_bar``.
    name : str
        Preset name, for provenance.
    """

    mass: float = 0.486
    gravity: float = 9.81
    inertia: tuple[float, float, float] = (3.8278e-5, 3.8278e-5, 3.8278e-5)
    k_fd: tuple[float, float, float] = (5.567e-4, 5.567e-4, 5.567e-4)
    k_fa: tuple[float, float, float] = (5.567e-4, 5.567e-4, 5.567e-4)
    arm_length: float = 0.25
    rotor_inertia: float = 2.8385e-5
    yaw_coefficient: float = 3.2320e-2
    lift_factor: float | None = None
    rotor_speed_limits: tuple[float, float] | None = None
    friction: str = "printed"
    rotor_spin: str = "printed"
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "mass", _positive("mass", self.mass))
        set_(self, "gravity", _positive("gravity", self.gravity, allow_zero=True))
        set_(self, "inertia", _vec3("inertia", self.inertia))
        set_(self, "k_fd", _vec3("k_fd", self.k_fd, allow_zero=True))
        set_(self, "k_fa", _vec3("k_fa", self.k_fa, allow_zero=True))
        set_(self, "arm_length", _positive("arm_length", self.arm_length))
        set_(self, "rotor_inertia", _positive("rotor_inertia", self.rotor_inertia,
                                              allow_zero=True))
        set_(self, "yaw_coefficient", _positive("yaw_coefficient", self.yaw_coefficient))
        if self.lift_factor is not None:
            set_(self, "lift_factor", _positive("lift_factor", self.lift_factor))
        if self.rotor_speed_limits is not None:
            lo, hi = reals("QuadParams.rotor_speed_limits", self.rotor_speed_limits, 2,
                           scalar=False, low=0.0)
            if not lo < hi:
                raise ValueError(
                    "QuadParams.rotor_speed_limits must satisfy 0 <= w_min < w_max < inf, "
                    f"got {self.rotor_speed_limits!r}"
                )
            set_(self, "rotor_speed_limits", (lo, hi))
        for fname, allowed in (("friction", FRICTION_FORMS), ("rotor_spin", ROTOR_SPINS)):
            if getattr(self, fname) not in allowed:
                raise ValueError(f"QuadParams.{fname} must be one of {list(allowed)}, got "
                                 f"{getattr(self, fname)!r}")
        if not isinstance(self.name, str):
            raise ValueError(f"QuadParams.name must be a str, got {self.name!r}")

    # ---- derived coefficients of eq. (3); never stored twice -----------------------------
    @property
    def rho(self) -> np.ndarray:
        """``rho_1 .. rho_11`` of eq. (3), as an array indexed ``rho[k - 1]``."""
        m = self.mass
        ixx, iyy, izz = self.inertia
        return np.array(
            [
                -self.k_fd[0] / m,
                -self.k_fd[1] / m,
                -self.k_fd[2] / m,
                (iyy - izz) / ixx,
                -self.k_fa[0] / ixx,
                -self.rotor_inertia / ixx,
                (izz - ixx) / iyy,
                -self.k_fa[1] / iyy,
                self.rotor_inertia / iyy,
                (ixx - iyy) / izz,
                -self.k_fa[2] / izz,
            ]
        )

    @property
    def q(self) -> np.ndarray:
        """``q_1, q_2, q_3`` of eq. (3): ``D/I_xx, D/I_yy, C_D/I_zz``."""
        ixx, iyy, izz = self.inertia
        return np.array([self.arm_length / ixx, self.arm_length / iyy, self.yaw_coefficient / izz])

    @property
    def hover_thrust(self) -> float:
        """``u_z`` [N] that balances gravity at level attitude: ``M g``."""
        return self.mass * self.gravity

    def to_array(self) -> np.ndarray:
        """Pack into the float64 vector the compiled kernel reads (layout in ``_layout``)."""
        from ._layout import pack_params

        return pack_params(self)


PAPER = QuadParams(name="paper")
"""Table 2 of the paper exactly as printed (all values from Table 2; g = 9.81 from eq. (1))."""

REFERENCE = QuadParams(
    mass=0.486,  # Table 2 / [34]-[36]
    gravity=9.81,
    inertia=(3.8278e-3, 3.8278e-3, 7.6566e-3),  # [34]-[36]; Table 2 prints 3.8278e-5
    k_fd=(5.567e-4, 5.567e-4, 6.354e-4),  # [34]-[36]
    k_fa=(5.567e-4, 5.567e-4, 6.354e-4),  # [34]-[36]
    arm_length=0.25,  # Table 2 / [34]-[36]
    rotor_inertia=2.8385e-5,  # Table 2 / [34]-[36]
    yaw_coefficient=3.2320e-7,  # d of [34]-[36]; Table 2 prints C_D = 3.2320e-2
    lift_factor=2.9842e-5,  # b of [34]-[36]
    rotor_speed_limits=(20.0, 283.0),  # hover ~200 rad/s, thrust-to-weight 2
    name="reference",
)
"""The consistent vehicle of the paper's references [34]-[36] (docs/design.md)."""

PRESETS: dict[str, QuadParams] = {"paper": PAPER, "reference": REFERENCE}


def get_preset(name: str | QuadParams) -> QuadParams:
    """Return a preset by name (or pass a :class:`QuadParams` through)."""
    if isinstance(name, QuadParams):
        return name
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"params must be a QuadParams or one of {sorted(PRESETS)}, got {name!r}"
        ) from None


def replace(params: QuadParams, **changes) -> QuadParams:
    """:func:`dataclasses.replace` re-exported for convenience."""
    return dataclasses.replace(params, **changes)
