"""Property tests (hypothesis): the action map of docs/design.md and the model's
behaviour over its documented range (eq. (1)/(6), :class:`~quadsmc_gym.simulator.Limits`,
:class:`~quadsmc_gym.simulator.ActionBounds`)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quadsmc_gym import PAPER, REFERENCE, ActionBounds, Limits, Simulator, _kernel, get_scenario
from quadsmc_gym.layout import N_OBS, OUT

ENVS = {
    "paper": gym.make("QuadSMC-v0", scenario="paper-abrupt").unwrapped,
    "reference": gym.make("QuadSMC-v0", scenario="paper-abrupt-reference").unwrapped,
    "custom-bounds": gym.make(
        "QuadSMC-v0", scenario="paper-nominal",
        bounds=ActionBounds(thrust_to_weight=3.0, direction_max=0.5,
                            angular_accel_max=(20.0, 30.0, 10.0))).unwrapped,
}
PARAMS = {"paper": PAPER, "reference": REFERENCE, "custom-bounds": PAPER}
env_names = st.sampled_from(sorted(ENVS))


def finite(lo, hi):
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)


unit_actions = arrays(np.float64, 6, elements=finite(-1.0, 1.0))
any_actions = arrays(np.float64, 6, elements=finite(-1e6, 1e6))


# ---------------------------------------------------------------------------------------------
# Action map: u = trim + half * clip(a, -1, 1)
# ---------------------------------------------------------------------------------------------
@given(env_names, any_actions)
def test_action_map_clips_to_unit_box(name, a):
    env = ENVS[name]
    np.testing.assert_array_equal(env.action_to_physical(a),
                                  env.action_to_physical(np.clip(a, -1.0, 1.0)))
    lo, hi = env.sim.u_lo, env.sim.u_hi
    u = env.action_to_physical(a)
    assert np.all(u >= lo - 1e-12 * np.abs(lo)) and np.all(u <= hi + 1e-12 * np.abs(hi))


@given(env_names, unit_actions, unit_actions, finite(0.0, 1.0))
def test_action_map_is_affine(name, a, b, lam):
    env = ENVS[name]
    f = env.action_to_physical
    lhs = f(lam * a + (1 - lam) * b)
    rhs = lam * f(a) + (1 - lam) * f(b)
    scale = np.abs(env.sim.u_lo) + np.abs(env.sim.u_hi)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-12 * scale.max())


@pytest.mark.parametrize("name", sorted(ENVS))
def test_zero_action_is_hover_and_unit_actions_are_the_bounds(name):
    env = ENVS[name]
    p = PARAMS[name]
    u0 = env.action_to_physical(np.zeros(6))
    ttw = env.sim.bounds.thrust_to_weight
    # a = 0 is the middle of [0, ttw M g]: hover for the default ttw = 2
    assert u0[2] == (p.hover_thrust if ttw == 2.0 else pytest.approx(ttw / 2 * p.hover_thrust))
    assert np.all(u0[[0, 1, 3, 4, 5]] == 0.0)
    lo, hi = env.sim.bounds.physical(p)
    np.testing.assert_allclose(env.action_to_physical(-np.ones(6)), lo, rtol=1e-15, atol=0)
    np.testing.assert_allclose(env.action_to_physical(np.ones(6)), hi, rtol=1e-15, atol=0)
    assert hi[2] == pytest.approx(ttw * p.hover_thrust) and lo[2] == 0.0
    # attitude authority of ActionBounds: |u_phi| <= a_max I_xx / D, |u_psi| <= a_max I_zz / C_D
    ax, ay, az = env.sim.bounds.angular_accel_max
    assert hi[3] == pytest.approx(ax * p.inertia[0] / p.arm_length)
    assert hi[4] == pytest.approx(ay * p.inertia[1] / p.arm_length)
    assert hi[5] == pytest.approx(az * p.inertia[2] / p.yaw_coefficient)


@given(env_names, unit_actions)
def test_physical_to_action_inverts_action_to_physical(name, a):
    env = ENVS[name]
    np.testing.assert_allclose(env.physical_to_action(env.action_to_physical(a)), a,
                               rtol=0, atol=1e-12)


@given(env_names, arrays(np.float64, 6, elements=finite(-3.0, 3.0)))
def test_kernel_applies_the_documented_action_map(name, a):
    """The compiled map (info["input"]) equals the Python one, clipping included."""
    env = ENVS[name]
    env.reset(seed=0)
    _, _, _, _, info = env.step(a.astype(np.float32))
    want = env.action_to_physical(a.astype(np.float32))
    np.testing.assert_allclose(info["input"], want, rtol=1e-15, atol=1e-300)
    n_at_bound = np.sum(np.abs(np.clip(a.astype(np.float32), -1, 1)) == 1.0)
    assert info["saturation_fraction"] == n_at_bound / 6


UNSATURATED = Simulator(get_scenario("paper-abrupt-reference"), 1, saturate=False)


@given(any_actions)
def test_kernel_clips_normalised_actions_even_without_saturation(a):
    """The kernel's input map clips ``a`` to [-1, 1] itself; the physical bounds (``saturate``) are a
    separate, second clip.  With saturation off, the applied input is still the map of the
    clipped action."""
    sim = UNSATURATED
    sim.reset_env(0, np.random.default_rng(0))
    out = sim.step(a[None, :], normalized=True)
    want = sim.u_trim + sim.u_half * np.clip(a, -1.0, 1.0)
    np.testing.assert_allclose(out[0, OUT["u"]], want, rtol=1e-15, atol=1e-300)


# ---------------------------------------------------------------------------------------------
# The model over its documented range
# ---------------------------------------------------------------------------------------------
LIMITS = Limits()
OMEGA_BAR_MAX = 2 * (283.0 - 20.0)  # |w1 - w2 + w3 - w4| of the reference rotor limits


@st.composite
def documented_states(draw):
    """A state inside :class:`Limits`: |E_pos| below the limit, speeds and angular rates
    below their limits, |phi|, |theta| below the tilt limit, any yaw in [-4 pi, 4 pi]."""
    pos = draw(arrays(np.float64, 3, elements=finite(-LIMITS.position_error, LIMITS.position_error)))
    vel = draw(arrays(np.float64, 3, elements=finite(-LIMITS.speed, LIMITS.speed)))
    tilt = draw(arrays(np.float64, 2, elements=finite(-LIMITS.tilt, LIMITS.tilt)))
    psi = draw(finite(-4 * math.pi, 4 * math.pi))
    rates = draw(arrays(np.float64, 3, elements=finite(-LIMITS.angular_rate, LIMITS.angular_rate)))
    z = np.empty(12)
    z[0:6:2], z[1:6:2] = pos, vel
    z[6], z[8], z[10] = tilt[0], tilt[1], psi
    z[7::2] = rates
    return z


@given(st.sampled_from(["paper", "reference"]), documented_states(), unit_actions,
       arrays(np.float64, 6, elements=finite(-10.0, 10.0)), finite(-OMEGA_BAR_MAX, OMEGA_BAR_MAX))
def test_derivative_is_finite_over_the_documented_range(name, z, a, delta, omega_bar):
    env = ENVS[name]
    u = env.action_to_physical(a)  # inputs within the bounds
    out = np.full(12, np.nan)
    _kernel.derivative(z, u, delta, omega_bar, PARAMS[name].to_array(), out)
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[0::2], z[1::2])  # kinematic rows


@given(env_names, documented_states(), any_actions)
def test_step_output_is_always_a_valid_transition(name, z, a):
    """From any documented state and any finite action the step returns a finite observation
    inside the observation space and a finite reward, even when the state diverges."""
    env = ENVS[name]
    obs, info = env.reset(seed=0, options={"state": z})
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(a.astype(np.float32))
    assert obs.shape == (N_OBS,) and env.observation_space.contains(obs)
    assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    if not np.all(np.isfinite(info["state"])):
        assert terminated and info["termination_reason"] == "non-finite state"
    assert info["termination_reason"] is None or terminated


@given(arrays(np.float64, (4, 6), elements=finite(-5.0, 5.0)), finite(0.0, 50.0))
def test_harmonic_disturbance_is_bounded_by_offset_plus_amplitude(coeffs, t):
    from quadsmc_gym.disturbances import Disturbance, Harmonic

    off, amp, om, ph = coeffs
    d = Disturbance(base=Harmonic(off, amp, om, ph)).evaluate(t)
    assert np.all(np.abs(d) <= np.abs(off) + np.abs(amp) + 1e-12)
    np.testing.assert_allclose(d, off + amp * np.sin(om * t + ph), rtol=0, atol=1e-12)
