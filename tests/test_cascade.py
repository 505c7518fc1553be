"""The cascaded NTSMC of rotor mode (``baselines.cascade``): its pieces and its closed loop."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import quadsmc_gym  # noqa: F401
from baselines.cascade import CascadeGains, CascadeNTSMC, desired_attitude
from quadsmc_gym import REFERENCE
from quadsmc_gym.rotor import hover_rotor_speed, mix, thrust_direction

W_MIN, W_MAX = REFERENCE.rotor_speed_limits
KP = REFERENCE.lift_factor


@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1))
def test_desired_attitude_inverts_the_thrust_direction(u_x, u_y, psi_d):
    phi_d, theta_d = desired_attitude(u_x, u_y, psi_d, tilt_max=1.2)
    np.testing.assert_allclose(thrust_direction(phi_d, theta_d, psi_d), [u_x, u_y], atol=1e-12)


def test_desired_attitude_is_clipped_to_tilt_max():
    att = desired_attitude(np.array([0.99, -0.99]), np.array([0.0, 0.99]), np.zeros(2), 0.3)
    assert np.all(np.abs(att) <= 0.3 + 1e-15)
    assert np.isclose(np.abs(att[0, 1]), 0.3)


def test_mixer_is_exact_inside_the_limits_and_yaw_gives_way_first():
    ctrl = CascadeNTSMC("reference", dt=0.01, num=3)
    w_h = hover_rotor_speed(REFERENCE)
    w = np.array([[w_h + 5, w_h - 3, w_h + 1, w_h - 2],
                  [w_h, w_h, w_h, w_h], [W_MAX - 1, w_h, W_MAX - 1, w_h]])
    u, _ = mix(w, KP)
    np.testing.assert_allclose(ctrl.mix(u), w, rtol=1e-12)
    assert np.all(ctrl.yaw_scale == 1.0)
    # a yaw demand beyond the limits: thrust, roll and pitch kept exactly, yaw scaled down
    u_big = u.copy()
    u_big[:, 3] += 4.0e5
    got = ctrl.mix(u_big)
    assert np.all((got >= W_MIN) & (got <= W_MAX))
    assert np.all(ctrl.yaw_scale < 1.0)
    u_got, _ = mix(got, KP)
    np.testing.assert_allclose(u_got[:2, :3], u_big[:2, :3], rtol=1e-9)
    assert np.all(u_got[:2, 3] > u[:2, 3])  # the yaw moment goes the asked way
    # an unreachable thrust is clipped to the limits, never outside
    assert np.all(ctrl.mix(np.array([[100.0, 0.0, 0.0, 0.0]])) == W_MAX)
    assert np.all(ctrl.mix(np.array([[-1.0, 0.0, 0.0, 0.0]])) == W_MIN)


def test_needs_rotor_data_and_valid_gains():
    with pytest.raises(ValueError, match="lift_factor"):
        CascadeNTSMC("paper", dt=0.01)
    with pytest.raises(ValueError, match="tilt_max"):
        CascadeGains(tilt_max=2.0)
    with pytest.raises(ValueError, match="filter_bandwidth"):
        CascadeGains(filter_bandwidth=0.0)
    with pytest.raises(ValueError, match="gains"):
        CascadeNTSMC("reference", gains=object(), dt=0.01)


def run_rotor_episode(ctrl, scenario="paper-abrupt-reference"):
    env = gym.make("QuadSMC-v0", scenario=scenario, action_mode="rotor")
    e = env.unwrapped
    _, info = env.reset(seed=0)
    ctrl.reset(1)
    errors, speeds, saturated = [], [], []
    while True:
        w = ctrl(info["time"], info["state"], (info["reference"], info["reference_velocity"],
                                                info["reference_acceleration"]))
        speeds.append(w)
        _, _, terminated, truncated, info = env.step(e.physical_to_action(w).astype(np.float32))
        errors.append(info["error"])
        saturated.append(info["saturation_fraction"])
        assert np.allclose(info["rotor_speeds"], w, rtol=1e-6)  # the env applied them
        if terminated or truncated:
            return np.array(errors), np.array(speeds), np.array(saturated), terminated


def test_cascade_tracks_the_paper_position_reference_in_rotor_mode():
    """``paper-abrupt-reference`` in rotor mode at 100 Hz (z(0) = [0.5, 0.1] x 6, the abrupt
    ``2.5 sin 2t`` on every axis on [10, 15) s).  Measured with the default gains: position
    RMSE (x, y, z together) 0.112 m over the 20 s, largest position error after 5 s 0.32 m (in
    the disturbance window), yaw RMSE 0.011 rad, mean fraction of rotors at a limit 0.010.
    Bounds 1.5x these (saturation: 0.03)."""
    errors, speeds, saturated, terminated = run_rotor_episode(CascadeNTSMC("reference", dt=0.01))
    assert not terminated and len(errors) == 2000
    assert np.all((speeds >= W_MIN) & (speeds <= W_MAX))
    rmse = math.sqrt(np.mean(errors[:, :3] ** 2))
    assert rmse < 0.17
    assert np.abs(errors[500:, :3]).max() < 0.48
    assert math.sqrt(np.mean(errors[:, 5] ** 2)) < 0.017
    assert saturated.mean() < 0.03


def test_cascade_batch_rows_equal_single_rows():
    rng = np.random.default_rng(0)
    z = np.zeros((3, 12))
    z[:, 0::2] = rng.uniform(-0.3, 0.3, (3, 6))
    z[:, 1::2] = rng.uniform(-0.3, 0.3, (3, 6))
    ref = quadsmc_gym.get_scenario("paper-abrupt-reference").reference
    batch = CascadeNTSMC("reference", dt=0.01, num=3)
    singles = [CascadeNTSMC("reference", dt=0.01) for _ in range(3)]
    for k in range(5):
        r = ref.evaluate(k * 0.01)
        got = batch(k * 0.01, z, r)
        for i, c in enumerate(singles):
            np.testing.assert_allclose(got[i], c(k * 0.01, z[i], r), rtol=1e-13, atol=1e-12)
        z = z + 0.01 * rng.normal(size=z.shape)
