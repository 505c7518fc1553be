"""Offsets of the flat float64 vectors the compiled kernel reads and writes (private).

Everything that crosses into numba is a float64 vector with a fixed layout; the layout is
declared here once, by name, so no other module uses a magic index.  The public names (axes,
state and input names, observation and output slices, termination codes) live in
:mod:`quadsmc_gym.layout` and are re-exported here for the package's own modules; the offsets
of the model parameters, of the disturbance and reference blocks, of the per-env config row
and of the output row are private to the package.
"""

from __future__ import annotations

import numpy as np

from .layout import (  # noqa: F401 (re-exported for the package's modules)
    AXES,
    INPUT_NAMES,
    IPHI,
    IPSI,
    ITHETA,
    IX,
    IY,
    IZ,
    N_AXES,
    N_INPUTS,
    N_OBS,
    N_OUT,
    N_STATE,
    OBS,
    OBS_FIELDS,
    OUT,
    OUT_FIELDS,
    POS,
    STATE_NAMES,
    TERMINATION_REASONS,
    VEL,
    _offsets,
)

# ---- model parameters ---------------------------------------------------------------------
P_MASS, P_G = 0, 1
P_INERTIA = 2  # 3 values
P_KFD = 5  # 3 values
P_KFA = 8  # 3 values
P_ARM, P_JR, P_CD = 11, 12, 13
N_PARAMS = 14

# ---- disturbance block (at C_DIST, to the reference block): a term table and its data ----
# [n_rows, row_0, ..., row_{n-1}, data...]; each row N_DROW floats; offsets into the data are
# relative to the block start (see disturbances.py for the terms)
D_TYPE, D_T_ON, D_T_OFF, D_INSIDE, D_LO, D_HI = 0, 1, 2, 3, 4, 5
"""Row fields: term type, window [t_on, t_off), 1 active inside / 0 outside it, axes lo..hi."""
D_A = 6  # 6 per-axis amplitudes
D_B = 12  # 6 per-axis offsets (harmonic rows: b_i + A_i sin(omega t + phase))
D_P = 18  # shape parameters
N_DROW_PARAMS = 6
N_DROW = D_P + N_DROW_PARAMS
DT_CONST, DT_HARMONIC, DT_SQUARE, DT_RAMP, DT_GUST, DT_TABLE, DT_NOISE, DT_SAMPLED = range(8)
"""Disturbance row types."""
# ---- reference block (at cfg[C_REF_AT]): [n_rows, rows (N_RROW each), data...] -------------
R_TYPE, R_LO, R_HI, R_SHARE = 0, 1, 2, 3
"""Row fields: type, axes lo..hi, 1 if a sinusoid row reuses the previous row's sin/cos."""
R_A = 4  # 6 per-axis amplitudes
R_P = 10  # parameters
N_RROW_PARAMS = 8
N_RROW = R_P + N_RROW_PARAMS
RT_CONST, RT_SINUSOID, RT_POLY, RT_SMOOTHSTEP, RT_PPOLY, RT_SAMPLED = range(6)
"""Reference row types."""

# ---- flat per-env config --------------------------------------------------------------------
CFG_FIELDS = [
    ("params", N_PARAMS),
    ("ref_at", 1),  # index of the reference block in the row
    ("u_lo", 6),  # physical input bounds
    ("u_hi", 6),
    ("u_trim", 6),  # affine action map u = trim + half * a
    ("u_half", 6),
    ("sim", 4),  # sim_dt, n_sub, control_dt, saturate flag
    ("w_err", 6),  # reward weights on E^2
    ("w_u", 1),  # reward weight on |a|^2
    ("limits", 5),  # pos error, speed, tilt, angular rate, integral
    ("omega_bar", 1),  # rotor speed sum of eq. (1) (0 in virtual mode)
    ("obs_high", N_OBS),
    ("rotor", 5),  # action mode flag (0 virtual, 1 rotor), K_p, w_min, w_max, hover action
]
CFG, N_CFG = _offsets(CFG_FIELDS)
"""``N_CFG`` fixed fields, then the disturbance block at ``C_DIST`` and the reference block at
``cfg[C_REF_AT]`` (both of variable length; the row is as wide as its widest env needs)."""
C_PARAMS = CFG["params"].start
C_REF_AT = CFG["ref_at"].start
C_DIST = N_CFG
C_ULO = CFG["u_lo"].start
C_UHI = CFG["u_hi"].start
C_UTRIM = CFG["u_trim"].start
C_UHALF = CFG["u_half"].start
C_SIM_DT = CFG["sim"].start
C_NSUB = C_SIM_DT + 1
C_CTRL_DT = C_SIM_DT + 2
C_SATURATE = C_SIM_DT + 3
C_WERR = CFG["w_err"].start
C_WU = CFG["w_u"].start
C_LIM_POS = CFG["limits"].start
C_LIM_VEL = C_LIM_POS + 1
C_LIM_TILT = C_LIM_POS + 2
C_LIM_RATE = C_LIM_POS + 3
C_LIM_INT = C_LIM_POS + 4
C_OMEGA_BAR = CFG["omega_bar"].start
C_OBS_HIGH = CFG["obs_high"].start
C_ROTOR_MODE = CFG["rotor"].start
"""Action mode flag: 0 virtual (six inputs, the paper's), 1 rotor (four rotor speeds, eq. (2))."""
C_LIFT = C_ROTOR_MODE + 1
C_WMIN = C_ROTOR_MODE + 2
C_WMAX = C_ROTOR_MODE + 3
C_AHOVER = C_ROTOR_MODE + 4
N_ROTORS = 4

# ---- offsets into the per-env output row (layout: quadsmc_gym.layout.OUT) -------------
O_OBS = OUT["obs"].start
O_REWARD = OUT["reward"].start
O_STATUS = OUT["status"].start
O_U = OUT["u"].start
O_REF = OUT["ref"].start
O_DREF = OUT["ref_velocity"].start
O_DDREF = OUT["ref_acceleration"].start
O_ERR = OUT["error"].start
O_DIST = OUT["disturbance"].start
O_NSAT = OUT["n_saturated"].start
O_ROTOR = OUT["rotor_speeds"].start


def pack_params(params) -> np.ndarray:
    """Pack a :class:`~quadsmc_gym.params.QuadParams` into the kernel's float64 vector."""
    p = np.zeros(N_PARAMS)
    p[P_MASS] = params.mass
    p[P_G] = params.gravity
    p[P_INERTIA : P_INERTIA + 3] = params.inertia
    p[P_KFD : P_KFD + 3] = params.k_fd
    p[P_KFA : P_KFA + 3] = params.k_fa
    p[P_ARM] = params.arm_length
    p[P_JR] = params.rotor_inertia
    p[P_CD] = params.yaw_coefficient
    return p
