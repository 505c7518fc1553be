"""Names of the state, input, observation and simulator-output layouts.

The public vocabulary of the package: the six axes, the state and input names, the slices of
the observation vector and of the row :meth:`quadsmc_gym.Simulator.step` returns, and the
termination codes.  Use these instead of magic indices::

    from quadsmc_gym.layout import AXES, OBS, POS

    err = obs[OBS["error"]]          # E = q - q_d, one value per axis in AXES order
    q = state[..., POS]              # generalised coordinates (x, y, z, phi, theta, psi)

State (paper eq. (5)), shape ``(..., 12)``::

    z1 z2  z3 z4  z5 z6  z7  z8   z9  z10  z11 z12
    x  x'  y  y'  z  z'  phi phi' th  th'  psi psi'

The six axes ``(x, y, z, phi, theta, psi)`` are a length-6 vector everywhere:
``state[..., POS]`` are the generalised coordinates, ``state[..., VEL]`` their rates.
"""

from __future__ import annotations

__all__ = [
    "N_STATE", "N_AXES", "N_INPUTS", "AXES", "STATE_NAMES", "INPUT_NAMES", "POS", "VEL",
    "IX", "IY", "IZ", "IPHI", "ITHETA", "IPSI", "OBS_FIELDS", "OBS", "N_OBS", "OUT_FIELDS",
    "OUT", "N_OUT", "TERMINATION_REASONS",
]

N_STATE = 12
N_AXES = 6
N_INPUTS = 6
AXES = ("x", "y", "z", "phi", "theta", "psi")
STATE_NAMES = tuple(n for a in AXES for n in (a, f"d{a}"))
INPUT_NAMES = ("u_x", "u_y", "u_z", "u_phi", "u_theta", "u_psi")

POS = slice(0, 12, 2)
"""Generalised coordinates ``(x, y, z, phi, theta, psi)`` = z1, z3, ..., z11."""
VEL = slice(1, 12, 2)
"""Their rates = z2, z4, ..., z12."""
IX, IY, IZ, IPHI, ITHETA, IPSI = range(6)
"""Axis indices into a length-6 axis vector."""


def _offsets(fields: list[tuple[str, int]]) -> tuple[dict[str, slice], int]:
    out, k = {}, 0
    for name, size in fields:
        out[name] = slice(k, k + size)
        k += size
    return out, k


# ---- observation (QuadSMCEnv.observation_space) ----------------------------------------
OBS_FIELDS = [
    ("error", 6),  # E = q - q_d, eq. (7)
    ("error_rate", 6),  # E'
    ("error_integral", 6),  # int E dt (clipped)
    ("ref_velocity", 6),  # q_d'
    ("ref_acceleration", 6),  # q_d''
    ("attitude", 3),  # phi, theta, psi
]
OBS, N_OBS = _offsets(OBS_FIELDS)

# ---- per-env output row of one Simulator.step -----------------------------------------
OUT_FIELDS = [
    ("obs", N_OBS),
    ("reward", 1),
    ("status", 1),  # termination code, see TERMINATION_REASONS
    ("u", 6),  # applied physical input (after the map and the bounds)
    ("ref", 6),  # q_d at the new time
    ("ref_velocity", 6),
    ("ref_acceleration", 6),
    ("error", 6),  # unclipped E at the new time
    ("disturbance", 6),  # Delta at the new time
    ("n_saturated", 1),  # number of inputs at a bound
    ("rotor_speeds", 4),  # applied w_1..w_4 [rad/s] (rotor mode; 0 in virtual mode)
]
OUT, N_OUT = _offsets(OUT_FIELDS)

TERMINATION_REASONS = {
    0: None,
    1: "non-finite state",
    2: "position error limit exceeded",
    3: "speed limit exceeded",
    4: "tilt limit exceeded",
    5: "angular rate limit exceeded",
}
