"""Rotor mode (``action_mode="rotor"``): the mixer eq. (2), the hover equilibrium, the
dynamics against an independent integration, and the env API in rotor mode.

The right-hand side is written here again from eq. (1) with the rotor speeds as the input:
eq. (2) with ``K_p = lift_factor`` for ``u_z, u_phi, u_theta``, ``u_psi = sum +-w_i^2``
(erratum M7: ``C_D = d`` multiplies it in eq. (1)), ``Omega_bar = w1 - w2 + w3 - w4``, and the
thrust direction ``u_x, u_y`` from the attitude of the state being differentiated.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import quadsmc_gym  # noqa: F401
from quadsmc_gym import PAPER, REFERENCE, Simulator, _kernel, get_scenario
from quadsmc_gym.disturbances import zero
from quadsmc_gym.rotor import hover_rotor_speed, mix, rotor_limits, thrust_direction, unmix
from quadsmc_gym.vector import QuadSMCVectorEnv

SCENARIO = "paper-abrupt-reference"
W_MIN, W_MAX = REFERENCE.rotor_speed_limits
KP = REFERENCE.lift_factor


def rhs_rotor(z, w, delta, p):
    """Eq. (1) driven by the rotor speeds ``w`` (4), written term by term."""
    x, dx, y, dy, zz, dz, phi, dphi, th, dth, psi, dpsi = z
    ixx, iyy, izz = p.inertia
    s = np.asarray(w) ** 2
    u_z = p.lift_factor * s.sum()
    u_phi = p.lift_factor * (s[2] - s[0])
    u_theta = p.lift_factor * (s[3] - s[1])
    u_psi = s[0] - s[1] + s[2] - s[3]
    ob = w[0] - w[1] + w[2] - w[3]
    u_x = math.cos(phi) * math.sin(th) * math.cos(psi) + math.sin(phi) * math.sin(psi)
    u_y = math.cos(phi) * math.sin(th) * math.sin(psi) - math.sin(phi) * math.cos(psi)
    m = p.mass
    return np.array([
        dx, (-p.k_fd[0] * dx + u_z * u_x) / m + delta[0],
        dy, (-p.k_fd[1] * dy + u_z * u_y) / m + delta[1],
        dz, (-p.k_fd[2] * dz + math.cos(phi) * math.cos(th) * u_z) / m - p.gravity + delta[2],
        dphi, ((iyy - izz) * dpsi * dth - p.k_fa[0] * dphi**2 - p.rotor_inertia * ob * dth
               + p.arm_length * u_phi) / ixx + delta[3],
        dth, ((izz - ixx) * dpsi * dphi - p.k_fa[1] * dth**2 + p.rotor_inertia * ob * dphi
              + p.arm_length * u_theta) / iyy + delta[4],
        dpsi, ((ixx - iyy) * dphi * dth - p.k_fa[2] * dpsi**2 + p.yaw_coefficient * u_psi) / izz
        + delta[5],
    ])


def nominal_disturbance(t):
    """Section 5.1, written here independently: ``Delta_i = 1 - 0.1 sin(2 t)``, all axes."""
    return np.full(6, 1.0 - 0.1 * math.sin(2.0 * t))


def rotor_sequence(n):
    """Rotor speeds per control step around hover, each rotor different (yaw and gyro on)."""
    k = np.arange(n)[:, None]
    w_h = hover_rotor_speed(REFERENCE)
    return w_h + 6.0 * np.sin(0.31 * k + np.arange(4)) + np.array([1.5, -1.0, 0.5, -2.0])


# ---------------------------------------------------------------------------------------------
# Mixer eq. (2)
# ---------------------------------------------------------------------------------------------
@given(st.lists(st.floats(W_MIN, W_MAX), min_size=4, max_size=4),
       st.floats(1e-6, 1e-3))
def test_mixer_and_inverse_are_consistent(w, kp):
    w = np.array(w)
    u, ob = mix(w, kp)
    np.testing.assert_allclose(unmix(u, kp), w * w, rtol=1e-9, atol=1e-9 * (w * w).max())
    assert ob == w[0] - w[1] + w[2] - w[3]
    ub = np.full(6, np.nan)
    ob_k = _kernel.mix_rotor(w, kp, ub)
    np.testing.assert_allclose(ub[2:], u, rtol=1e-14, atol=0)
    assert ob_k == ob and np.all(np.isnan(ub[:2]))  # the thrust direction is not the mixer's


@given(st.lists(st.floats(0.0, 2.0), min_size=4, max_size=4))
def test_unmix_then_mix_round_trips_reachable_inputs(frac):
    """Inputs of rotor speeds in ``[0, 2 w_h]``: ``mix(sqrt(unmix(u))) == u``."""
    w = np.array(frac) * hover_rotor_speed(REFERENCE)
    u, _ = mix(w, KP)
    back, _ = mix(np.sqrt(np.maximum(unmix(u, KP), 0.0)), KP)
    np.testing.assert_allclose(back, u, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(u).max()))


@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-7, 7))
def test_thrust_direction_kernel_matches_numpy_and_is_unit_horizontal_part(phi, theta, psi):
    z = np.zeros(12)
    z[6], z[8], z[10] = phi, theta, psi
    u = np.zeros(6)
    _kernel.thrust_direction(z, u)
    np.testing.assert_allclose(u[:2], thrust_direction(phi, theta, psi), rtol=0, atol=1e-15)
    # (u_x, u_y, cos phi cos theta) is the body z axis in the world frame: a unit vector
    assert math.isclose(u[0] ** 2 + u[1] ** 2 + (math.cos(phi) * math.cos(theta)) ** 2, 1.0,
                        rel_tol=1e-12)


def test_rotor_mode_needs_lift_factor_and_limits():
    with pytest.raises(ValueError, match="lift_factor"):
        rotor_limits(PAPER)
    with pytest.raises(ValueError, match="lift_factor"):
        gym.make("QuadSMC-v0", scenario="paper-abrupt", action_mode="rotor")
    with pytest.raises(ValueError, match="lift_factor"):
        QuadSMCVectorEnv(2, "paper-abrupt", action_mode="rotor")
    with pytest.raises(ValueError, match="action_mode"):
        Simulator(get_scenario(SCENARIO), 1, action_mode="rotors")


# ---------------------------------------------------------------------------------------------
# Hover and dynamics
# ---------------------------------------------------------------------------------------------
def test_hover_speed_is_an_equilibrium():
    w_h = hover_rotor_speed(REFERENCE)
    assert math.isclose(4 * KP * w_h**2, REFERENCE.mass * REFERENCE.gravity, rel_tol=1e-14)
    sim = Simulator(get_scenario(SCENARIO), 1, action_mode="rotor")
    z0 = np.zeros(12)
    z0[0:12:2] = [1.0, -2.0, 3.0, 0.0, 0.0, 0.7]  # any position and yaw, level, at rest
    sim.reset_env(0, np.random.default_rng(0), state=z0, disturbance=zero())
    for _ in range(300):
        out = sim.step(np.full((1, 4), w_h), normalized=False)
    np.testing.assert_allclose(sim.z[0], z0, rtol=0, atol=1e-11)
    assert out[0, quadsmc_gym._layout.O_NSAT] == 0


def test_rotor_dynamics_match_solve_ivp():
    """50 control steps of 10 ms (RK4 at 1 ms) vs DOP853 (rtol 1e-10); the input is held
    rotor speeds, the thrust direction follows the attitude within each interval."""
    control_dt, n_steps = 1e-2, 50
    sc = get_scenario("paper-nominal", params="reference")
    sim = Simulator(sc, 1, saturate=False, action_mode="rotor")
    z0 = np.array([0.1, 0.2, -0.1, 0.3, 0.5, -0.2, 0.2, 0.5, -0.15, -0.4, 0.3, 0.6])
    sim.reset_env(0, np.random.default_rng(0), state=z0)
    ws = rotor_sequence(n_steps)
    got = []
    for w in ws:
        sim.step(w[None], normalized=False)
        got.append(sim.z[0].copy())
    z = z0.copy()
    want = []
    for k, w in enumerate(ws):
        sol = solve_ivp(lambda t, y, w=w: rhs_rotor(y, w, nominal_disturbance(t), REFERENCE),
                        (k * control_dt, (k + 1) * control_dt), z, method="DOP853",
                        rtol=1e-10, atol=1e-12)
        z = sol.y[:, -1]
        want.append(z)
    got, want = np.array(got), np.array(want)
    assert np.abs(want - z0).max() > 0.3  # the motion is not trivial
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)
    # the same with the thrust direction held (one evaluation per interval) is measurably
    # worse: the kernel really re-evaluates it at the stages
    held = z0.copy()
    for k, w in enumerate(ws):
        u_xy = thrust_direction(held[6], held[8], held[10])
        def f(t, y, w=w, u_xy=u_xy):
            d = rhs_rotor(y, w, nominal_disturbance(t), REFERENCE)
            ux, uy = thrust_direction(y[6], y[8], y[10])
            uz = KP * np.sum(w**2)
            d[1] += uz * (u_xy[0] - ux) / REFERENCE.mass
            d[3] += uz * (u_xy[1] - uy) / REFERENCE.mass
            return d
        held = solve_ivp(f, (k * control_dt, (k + 1) * control_dt), held, method="DOP853",
                         rtol=1e-10, atol=1e-12).y[:, -1]
    assert np.abs(held - want[-1]).max() > 1e3 * np.abs(got[-1] - want[-1]).max()


def test_gyroscopic_term_is_active():
    """Rotor speeds with ``Omega_bar = 20`` rad/s vs the same mixed inputs in virtual mode
    (``Omega_bar = 0``): the roll/pitch accelerations differ by
    ``-J_r Omega_bar theta' / I_xx`` and ``+J_r Omega_bar phi' / I_yy`` (eq. (1))."""
    sc = get_scenario("paper-nominal", params="reference")
    cfg = Simulator(sc, 1, action_mode="rotor").cfg
    z = np.zeros(12)
    z[7], z[9] = 0.8, -0.6
    w_a = np.array([200.0, 190.0, 200.0, 190.0])  # Omega_bar = 20
    za = _kernel.integrate(z[None], w_a[None], np.zeros(1), cfg, 1, 1e-6)[0]
    ub = np.zeros(6)
    ob = _kernel.mix_rotor(w_a, KP, ub)
    assert ob == 20.0
    virt = cfg.copy()
    virt[0, quadsmc_gym._layout.C_ROTOR_MODE] = 0.0
    virt[0, quadsmc_gym._layout.C_OMEGA_BAR] = 0.0
    ub[:2] = 0.0
    zv = _kernel.integrate(z[None], ub[None], np.zeros(1), virt, 1, 1e-6)[0]
    ixx, iyy, _ = REFERENCE.inertia
    jr = REFERENCE.rotor_inertia
    np.testing.assert_allclose((za[7] - zv[7]) / 1e-6, -jr * 20.0 * z[9] / ixx, rtol=1e-5)
    np.testing.assert_allclose((za[9] - zv[9]) / 1e-6, jr * 20.0 * z[7] / iyy, rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# Env API in rotor mode
# ---------------------------------------------------------------------------------------------
def test_checkers_pass_with_zero_warnings_in_rotor_mode():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make("QuadSMC-v0", scenario=SCENARIO, action_mode="rotor")
        gym_check_env(env.unwrapped)
        sb3_check_env(env)
        env.close()
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []


def test_spaces_and_info_in_rotor_mode():
    env = gym.make("QuadSMC-v0", scenario=SCENARIO, action_mode="rotor")
    virt = gym.make("QuadSMC-v0", scenario=SCENARIO)
    assert env.observation_space == virt.observation_space
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    _, info = env.reset(seed=0)
    assert "rotor_speeds" in info and "rotor_speeds" not in virt.reset(seed=0)[1]
    a = np.array([-1.0, -0.5, 0.25, 1.0], np.float32)
    _, _, _, _, info = env.step(a)
    want = 0.5 * (W_MIN + W_MAX) + a * 0.5 * (W_MAX - W_MIN)
    np.testing.assert_allclose(info["rotor_speeds"], want, rtol=1e-7)
    np.testing.assert_allclose(env.unwrapped.action_to_physical(a), want, rtol=1e-7)
    np.testing.assert_allclose(env.unwrapped.physical_to_action(want), a, atol=1e-7)
    assert info["saturation_fraction"] == 0.5  # rotors 1 and 4 at a limit
    u, _ = mix(info["rotor_speeds"], KP)
    np.testing.assert_allclose(info["input"][2:], u, rtol=1e-12)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        env.step(np.zeros(6, np.float32))


def test_reward_penalises_deviation_from_hover():
    env = gym.make("QuadSMC-v0", scenario=SCENARIO, action_mode="rotor",
                   reward=quadsmc_gym.RewardConfig(error_weights=(0.0,) * 6, action_weight=1.0))
    env.reset(seed=0)
    a_h = env.unwrapped.physical_to_action(np.full(4, hover_rotor_speed(REFERENCE)))
    assert env.step(a_h.astype(np.float64))[1] == pytest.approx(0.0, abs=1e-12)
    assert env.step(a_h + 0.1)[1] == pytest.approx(-0.04, rel=1e-9)


def test_vector_env_equals_single_envs_in_rotor_mode():
    n, steps = 3, 40
    vec = QuadSMCVectorEnv(n, SCENARIO, action_mode="rotor")
    singles = [gym.make("QuadSMC-v0", scenario=SCENARIO, action_mode="rotor") for _ in range(n)]
    assert vec.single_action_space == singles[0].action_space
    obs, _ = vec.reset(seed=5)
    for i, e in enumerate(singles):
        assert np.array_equal(obs[i], e.reset(seed=5 + i)[0])
    rng = np.random.default_rng(1)
    for _ in range(steps):
        a = rng.uniform(0.2, 0.5, (n, 4)).astype(np.float32)
        obs, rew, _, _, info = vec.step(a)
        for i, e in enumerate(singles):
            o, r, _, _, inf = e.step(a[i])
            assert np.array_equal(obs[i], o) and rew[i] == r
            assert np.array_equal(info["rotor_speeds"][i], inf["rotor_speeds"])


def test_normalised_and_physical_rotor_actions_agree():
    sc = get_scenario(SCENARIO)
    a = Simulator(sc, 1, action_mode="rotor")
    b = Simulator(sc, 1, action_mode="rotor")
    for s in (a, b):
        s.reset_env(0, np.random.default_rng(0))
    act = np.array([[0.3, 0.4, 0.35, 0.38]])
    oa = a.step(act)
    ob = b.step(a.action_trim + a.action_half * act, normalized=False)
    np.testing.assert_allclose(a.z, b.z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(oa[0, :-4], ob[0, :-4], rtol=1e-12, atol=1e-12)
