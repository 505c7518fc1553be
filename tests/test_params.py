"""Parameter presets (Table 2, docs/design.md), validation, and the eq. (3) coefficients."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadsmc_gym import PAPER, PRESETS, REFERENCE, QuadParams, get_preset
from quadsmc_gym._layout import (
    N_PARAMS,
    P_ARM,
    P_CD,
    P_G,
    P_INERTIA,
    P_JR,
    P_KFA,
    P_KFD,
    P_MASS,
)


def test_paper_preset_is_table_2_as_printed():
    assert PAPER.mass == 0.486
    assert PAPER.gravity == 9.81
    assert PAPER.inertia == (3.8278e-5,) * 3
    assert PAPER.k_fa == (5.567e-4,) * 3
    assert PAPER.k_fd == (5.567e-4,) * 3
    assert PAPER.arm_length == 0.25
    assert PAPER.rotor_inertia == 2.8385e-5
    assert PAPER.yaw_coefficient == 3.2320e-2
    assert PAPER.lift_factor is None  # Table 2 gives no K_p
    assert PAPER.rotor_speed_limits is None


def test_reference_preset_values():
    assert REFERENCE.mass == 0.486
    assert REFERENCE.inertia == (3.8278e-3, 3.8278e-3, 7.6566e-3)
    assert REFERENCE.k_fd == (5.567e-4, 5.567e-4, 6.354e-4)
    assert REFERENCE.k_fa == (5.567e-4, 5.567e-4, 6.354e-4)
    assert REFERENCE.yaw_coefficient == 3.2320e-7
    assert REFERENCE.lift_factor == 2.9842e-5
    assert REFERENCE.rotor_speed_limits == (20.0, 283.0)


def test_reference_rotor_limits_are_consistent_with_hover_and_thrust_to_weight():
    # 4 b w^2 = M g at hover (about 200 rad/s); 4 b w_max^2 about 2 M g (docs/design.md)
    w_hover = math.sqrt(REFERENCE.hover_thrust / (4 * REFERENCE.lift_factor))
    assert 195.0 < w_hover < 205.0
    w_max = REFERENCE.rotor_speed_limits[1]
    assert 4 * REFERENCE.lift_factor * w_max**2 / REFERENCE.hover_thrust == pytest.approx(2.0, abs=0.02)


def test_presets_registry_and_get_preset():
    assert PRESETS == {"paper": PAPER, "reference": REFERENCE}
    assert get_preset("paper") is PAPER
    assert get_preset(REFERENCE) is REFERENCE
    with pytest.raises(ValueError, match="paper.*reference"):
        get_preset("no-such-preset")


def test_rho_and_q_follow_eq_3(distinct_params):
    """Each rho_k / q_k written out as printed in eq. (3), on a set where all differ."""
    p = distinct_params
    m = p.mass
    ixx, iyy, izz = p.inertia
    kfd_x, kfd_y, kfd_z = p.k_fd
    kfa_x, kfa_y, kfa_z = p.k_fa
    expected_rho = {
        1: -kfd_x / m,
        2: -kfd_y / m,
        3: -kfd_z / m,
        4: (iyy - izz) / ixx,
        5: -kfa_x / ixx,
        6: -p.rotor_inertia / ixx,
        7: (izz - ixx) / iyy,
        8: -kfa_y / iyy,
        9: p.rotor_inertia / iyy,
        10: (ixx - iyy) / izz,
        11: -kfa_z / izz,
    }
    rho = p.rho
    assert rho.shape == (11,)
    for k, v in expected_rho.items():
        assert rho[k - 1] == pytest.approx(v, rel=1e-15), f"rho_{k}"
    q = p.q
    assert q.shape == (3,)
    assert q[0] == pytest.approx(p.arm_length / ixx, rel=1e-15)
    assert q[1] == pytest.approx(p.arm_length / iyy, rel=1e-15)
    assert q[2] == pytest.approx(p.yaw_coefficient / izz, rel=1e-15)


def test_paper_preset_has_no_inertia_coupling_and_reference_has_some():
    assert np.all(PAPER.rho[[3, 6, 9]] == 0.0)  # I_xx = I_yy = I_zz
    assert REFERENCE.rho[3] < 0 < REFERENCE.rho[6]  # (I_yy - I_zz) < 0 < (I_zz - I_xx)
    assert REFERENCE.rho[9] == 0.0  # I_xx = I_yy


def test_hover_thrust(preset):
    assert preset.hover_thrust == preset.mass * preset.gravity


def test_pack_params_layout(distinct_params):
    p = distinct_params
    v = p.to_array()
    assert v.shape == (N_PARAMS,)
    assert v[P_MASS] == p.mass
    assert v[P_G] == p.gravity
    assert tuple(v[P_INERTIA : P_INERTIA + 3]) == p.inertia
    assert tuple(v[P_KFD : P_KFD + 3]) == p.k_fd
    assert tuple(v[P_KFA : P_KFA + 3]) == p.k_fa
    assert v[P_ARM] == p.arm_length
    assert v[P_JR] == p.rotor_inertia
    assert v[P_CD] == p.yaw_coefficient


def test_frozen_and_replace_makes_mismatch():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.mass = 1.0  # type: ignore[misc]
    heavier = dataclasses.replace(PAPER, mass=0.55)
    assert heavier.mass == 0.55 and PAPER.mass == 0.486
    assert heavier.rho[0] == pytest.approx(-PAPER.k_fd[0] / 0.55)


def test_scalar_vector_fields_broadcast():
    p = QuadParams(inertia=2e-3, k_fd=1e-3, k_fa=0.0)
    assert p.inertia == (2e-3, 2e-3, 2e-3)
    assert p.k_fd == (1e-3,) * 3
    assert p.k_fa == (0.0,) * 3


@pytest.mark.parametrize(
    "field, value",
    [
        ("mass", -0.486),
        ("mass", 0.0),
        ("mass", math.nan),
        ("mass", math.inf),
        ("gravity", -9.81),
        ("inertia", (3e-3, -3e-3, 3e-3)),
        ("inertia", (3e-3, 3e-3, 0.0)),
        ("k_fd", (-1e-4, 0.0, 0.0)),
        ("k_fa", (0.0, 0.0, math.nan)),
        ("arm_length", 0.0),
        ("rotor_inertia", -1e-5),
        ("yaw_coefficient", 0.0),
        ("lift_factor", -2e-5),
        ("rotor_speed_limits", (300.0, 20.0)),
        ("rotor_speed_limits", (-1.0, 20.0)),
    ],
)
def test_invalid_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(REFERENCE, **{field: value})


def test_wrong_vector_length_raises():
    with pytest.raises(ValueError):
        QuadParams(inertia=(1e-3, 2e-3))
