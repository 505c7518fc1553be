"""Unit and property tests of the controllers (baselines/): gains validation, the control
law against the plant's own dynamics, finiteness, batching, and the ``predict`` adapter."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)
from baselines import (
    PID,
    AdaptiveNTSMC,
    BarrierAdaptiveNTSMC,
    ControllerPolicy,
    EquivalentControl,
    FixedGainNTSMC,
    FixedGainNTSMCGains,
    NTSMCGains,
    PIDGains,
    sig_power,
)
from baselines.base import MODE_ADAPTIVE, MODE_BARRIER, SIGNALS, NominalModel
from quadsmc_gym import PAPER, REFERENCE, get_scenario
from quadsmc_gym._kernel import derivative
from quadsmc_gym.layout import POS, VEL
from quadsmc_gym.simulator import Limits

NTSMC_CLASSES = (BarrierAdaptiveNTSMC, FixedGainNTSMC, AdaptiveNTSMC, EquivalentControl)
ALL_CLASSES = (*NTSMC_CLASSES, PID)
REF = get_scenario("paper-abrupt").reference


# ---- gains --------------------------------------------------------------------------------
def test_gain_defaults_are_table_3():
    g = NTSMCGains()
    assert g.c1 == g.c2 == (0.5,) * 6
    assert g.alpha == (0.1,) * 6 and g.mu == (1.5,) * 6 and g.ell == (0.03,) * 6
    assert g.eps == (0.03,) * 6 and g.q_a0 == (0.2,) * 6
    assert g.p == (5,) * 6 and g.q == (3,) * 6
    assert (g.surface, g.switching, g.switch_fraction) == ("normalized", "sgn", 0.5)
    np.testing.assert_allclose(g.switch_threshold, 0.015)
    assert not g.finite_time_surface.any()  # 5/3 > 1 (docs/design.md)
    assert NTSMCGains(p=3, q=5).finite_time_surface.all()


def test_gains_broadcast_per_axis_and_are_frozen():
    g = NTSMCGains(mu=(1, 2, 3, 4, 5, 6), p=(5, 5, 5, 3, 3, 3), q=3)
    assert g.mu == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    np.testing.assert_allclose(g.exponent, [5 / 3] * 3 + [1.0] * 3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.mu = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="NTSMCGains.eps"):
        g.replace(eps=-1.0)  # replace validates again


@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (NTSMCGains, "p", 4),
        (NTSMCGains, "q", 2),
        (NTSMCGains, "p", -5),  # p/q <= 0
        (NTSMCGains, "q", 0),
        (NTSMCGains, "p", 5.5),
        (NTSMCGains, "p", (5, 5, 5, 5, 5, 6)),
        (NTSMCGains, "eps", 0.0),
        (NTSMCGains, "eps", -0.03),
        (NTSMCGains, "mu", 0.0),
        (NTSMCGains, "mu", math.nan),
        (NTSMCGains, "alpha", -0.1),
        (NTSMCGains, "c1", 0.0),
        (NTSMCGains, "c2", math.inf),
        (NTSMCGains, "ell", 0.0),
        (NTSMCGains, "q_a0", -0.2),
        (NTSMCGains, "h", 0.0),
        (NTSMCGains, "c1", (1.0, 2.0)),  # wrong length
        (NTSMCGains, "surface", "other"),
        (NTSMCGains, "switching", "sat"),
        (NTSMCGains, "switch_fraction", 0.0),
        (NTSMCGains, "switch_fraction", 1.5),
        (NTSMCGains, "revert_gain", "none"),
        (FixedGainNTSMCGains, "Q", -1.0),
        (PIDGains, "kp", -1.0),
        (PIDGains, "integral_limit", 0.0),
    ],
)
def test_invalid_gains_raise_naming_the_field(cls, field, value):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field}") as info:
        cls(**{field: value})
    assert repr(value) in str(info.value) or str(value) in str(info.value)


def test_p_over_q_range_is_checked():
    with pytest.raises(ValueError, match=r"NTSMCGains\.p/q must be in \(0, 2\)"):
        NTSMCGains(p=7, q=3)


def test_controller_options_are_validated():
    with pytest.raises(ValueError, match=r"BarrierAdaptiveNTSMC\.dt"):
        BarrierAdaptiveNTSMC(PAPER, dt=0.0)
    with pytest.raises(ValueError, match=r"thrust_floor"):
        PID(PAPER, dt=0.01, thrust_floor=-1.0)
    with pytest.raises(ValueError, match=r"FixedGainNTSMC\.gains"):
        FixedGainNTSMC(PAPER, NTSMCGains(), dt=0.01)  # needs FixedGainNTSMCGains (Q)


# ---- sig(s)^(p/q) -------------------------------------------------------------------------
odd = st.integers(0, 6).map(lambda k: 2 * k + 1)


@given(s=st.floats(-1e100, 1e100, allow_nan=False), p=odd, q=odd)
def test_sig_power_is_odd_and_finite(s, p, q):
    assume(p / q < 2)
    r = np.array(p / q)
    v = sig_power(np.array(s), r)
    assert np.isfinite(v)
    assert sig_power(np.array(-s), r) == -v  # odd, bit for bit
    assert np.sign(v) == np.sign(s) or v == 0.0  # |s|^(p/q) may underflow for tiny |s|
    np.testing.assert_allclose(abs(v), abs(s) ** (p / q), rtol=1e-12)


def test_sig_power_is_the_real_odd_root():
    # (-8)^(5/3) is -32 for odd p, q: the real branch the paper means
    np.testing.assert_allclose(sig_power(np.array([-8.0, 8.0, 0.0]), np.array(5 / 3)),
                               [-32.0, 32.0, 0.0])


# ---- the law against the plant's own dynamics (instantaneous, no discretisation) ------------
finite_angle = st.floats(-1.4, 1.4)
speed = st.floats(-20.0, 20.0)
rate = st.floats(-50.0, 50.0)
pos_err = st.floats(-10.0, 10.0)


@st.composite
def states_within_limits(draw):
    """(t, z) with z inside the default Limits around the paper reference at t."""
    t = draw(st.floats(0.0, 20.0))
    q_d, _, _ = REF.evaluate(t)
    z = np.empty(12)
    z[0:6:2] = q_d[:3] + np.array([draw(pos_err) for _ in range(3)])
    z[1:6:2] = [draw(speed) for _ in range(3)]
    z[6] = draw(finite_angle)
    z[8] = draw(finite_angle)
    z[10] = draw(st.floats(-4 * math.pi, 4 * math.pi))
    z[7:12:2] = [draw(rate) for _ in range(3)]
    return t, z


def _plant_accel(params, z, u):
    out = np.empty(12)
    derivative(z, u, np.zeros(6), 0.0, params.to_array(), out)
    return out[VEL]


@pytest.mark.parametrize("surface", ["normalized", "literal"])
@pytest.mark.parametrize("switching", ["sgn", "tanh"])
@settings(max_examples=60, deadline=None)
@given(tz=states_within_limits())
def test_law_gives_the_sliding_dynamics(surface, switching, tz):
    """eq. (14)+(27) on the kernel's eq. (6): kappa (lam E' + q'' - q_d'') must equal
    -alpha sig(s)^(p/q) - (Qhat + mu) sw(sigma) (Delta = 0), i.e. sigma' = -(Qhat+mu) sw."""
    t, z = tz
    gains = NTSMCGains(surface=surface, switching=switching)
    ctrl = BarrierAdaptiveNTSMC(PAPER, gains, dt=1e-3)
    ref = REF.evaluate(t)
    u = ctrl(t, z, ref)
    assume(abs(u[2]) >= ctrl.thrust_floor * PAPER.hover_thrust)  # thrust guard inactive
    ddq = _plant_accel(PAPER, z, u)
    kappa = 1.0 if surface == "normalized" else 0.5
    lhs = kappa * (1.0 * (z[VEL] - ref[1]) + ddq - ref[2])  # lambda = c1/c2 = 1
    sw = np.sign(ctrl.sigma[0]) if switching == "sgn" else np.tanh(ctrl.sigma[0] / 0.01)
    rhs = -0.1 * sig_power(ctrl.s[0], np.array(5 / 3)) - (ctrl.Qhat[0] + 1.5) * sw
    scale = 1.0 + np.abs(NominalModel(PAPER).drift(z[VEL][None])[0]) + np.abs(rhs)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-9 * scale.max())


def test_law_uses_the_nominal_model_not_the_plant():
    """With the REFERENCE preset as nominal model the same law no longer cancels the PAPER
    plant (the controller never sees the true parameters)."""
    t, z = 1.0, np.array(get_scenario("paper-abrupt").initial_state)
    ref = REF.evaluate(t)
    u_paper = BarrierAdaptiveNTSMC(PAPER, dt=1e-3)(t, z, ref)
    u_ref = BarrierAdaptiveNTSMC(REFERENCE, dt=1e-3)(t, z, ref)
    assert not np.allclose(u_paper[3:], u_ref[3:], rtol=0.1)  # inertias differ 100x
    assert u_paper[2] != u_ref[2]  # same mass, but z-drag 5.567e-4 vs 6.354e-4


def test_thrust_guard():
    """u_z ~ 0 (commanded free fall): u_x, u_y divide by +-thrust_floor M g, stay finite."""
    z = np.zeros(12)
    z[6] = 0.3
    ctrl = PID(PAPER, PIDGains(kp=(1.0, 1.0, 1.0, 0, 0, 0), ki=0, kd=0), dt=1e-2)
    q_d = np.zeros(6)
    q_d[0] = -2.0  # E_x = 2 -> a_x = -2
    q_d[2] = -PAPER.gravity  # E_z = g -> a_z = g - g = 0 -> u_z = 0
    u = ctrl(0.0, z, (q_d, np.zeros(6), np.zeros(6)))
    assert np.all(np.isfinite(u))
    assert u[2] == 0.0
    floor = ctrl.thrust_floor * PAPER.hover_thrust
    np.testing.assert_allclose(u[0], PAPER.mass * -2.0 / floor)


@pytest.mark.parametrize("cls", ALL_CLASSES)
@settings(max_examples=40, deadline=None)
@given(tz=states_within_limits(), n_calls=st.integers(1, 3))
def test_no_non_finite_output_within_limits(cls, tz, n_calls):
    t, z = tz
    ctrl = cls(PAPER, dt=1e-2)
    ref = REF.evaluate(t)
    for _ in range(n_calls):
        u = ctrl(t, z, ref)
        assert u.shape == (6,) and np.all(np.isfinite(u))
        for name in ctrl.signals:
            assert np.all(np.isfinite(getattr(ctrl, name)))


# ---- batching -----------------------------------------------------------------------------
@pytest.mark.parametrize("gains", [NTSMCGains(), NTSMCGains(switching="tanh", surface="literal"),
                                   NTSMCGains(switch_fraction=1.0)])
def test_batched_expert_equals_single_experts_bit_for_bit(gains):
    rng = np.random.default_rng(3)
    n, steps = 5, 60
    z0 = np.array(get_scenario("paper-abrupt").initial_state)
    batched = BarrierAdaptiveNTSMC(PAPER, gains, dt=1e-2, num=n)
    singles = [BarrierAdaptiveNTSMC(PAPER, gains, dt=1e-2) for _ in range(n)]
    # a drifting random walk of states around z0 shrinking towards the reference, so that
    # sigma crosses the thresholds and every mode is visited
    walk = z0 + rng.normal(0, 0.02, size=(steps, n, 12)).cumsum(axis=0)
    walk *= np.linspace(1.0, 0.0, steps)[:, None, None] ** 3
    modes = set()
    for k in range(steps):
        t = 0.01 * k
        ref = REF.evaluate(t)
        ub = batched(t, walk[k], ref)
        for i, c in enumerate(singles):
            ui = c(t, walk[k, i], ref)
            assert np.array_equal(ub[i], ui)
            for name in SIGNALS:
                assert np.array_equal(getattr(batched, name)[i], getattr(c, name)[0]), name
        modes.update(np.unique(batched.mode).tolist())
    assert {MODE_ADAPTIVE, MODE_BARRIER} <= modes


def test_reset_rows_resets_only_those_rows():
    ctrl = AdaptiveNTSMC(PAPER, dt=1e-2, num=3)
    z = np.tile(np.array(get_scenario("paper-abrupt").initial_state), (3, 1))
    ref = REF.evaluate(0.0)
    for _ in range(5):
        ctrl(0.0, z, ref)
    assert np.all(ctrl.Qhat > 0.2)
    before = ctrl.Qhat.copy()
    ctrl.reset_rows([False, True, False])
    u = ctrl(0.0, z, ref)
    np.testing.assert_array_equal(ctrl.Qhat[1], 0.2)  # fresh Q_a(0)
    assert np.all(ctrl.Qhat[[0, 2]] > before[[0, 2]])
    assert not np.array_equal(u[0], u[1])
    with pytest.raises(ValueError, match="mask"):
        ctrl.reset_rows([True])
    with pytest.raises(ValueError, match="num=3"):
        ctrl(0.0, z[:2], ref)


# ---- the predict adapter ------------------------------------------------------------------
@pytest.mark.parametrize("cls", ALL_CLASSES)
def test_predict_decodes_the_observation(cls):
    """predict(obs) equals the controller called on the true state (float32 rounding)."""
    env = gym.make("QuadSMC-v0", scenario="paper-abrupt")
    obs, info = env.reset(seed=0)
    for _ in range(3):  # move away from the initial state a little
        obs, *_, info = env.step(np.zeros(6, dtype=np.float32))
    policy = ControllerPolicy(cls(PAPER, dt=0.01), env)
    a, state = policy.predict(obs, episode_start=np.array([True]))
    assert state is None and a.shape == (6,) and a.dtype == np.float32
    u = cls(PAPER, dt=0.01)(info["time"], info["state"],
                            (info["reference"], info["reference_velocity"],
                             info["reference_acceleration"]))
    expected = np.clip(env.unwrapped.physical_to_action(u), -1, 1)
    np.testing.assert_allclose(a, expected, rtol=1e-4, atol=1e-5)
    ab, _ = policy.predict(np.stack([obs, obs]))
    assert ab.shape == (2, 6) and np.all(np.abs(ab) <= 1)


def test_predict_resets_rows_at_episode_start():
    env = gym.make("QuadSMC-v0", scenario="paper-abrupt")
    obs, _ = env.reset(seed=0)
    ctrl = AdaptiveNTSMC(PAPER, dt=0.01)
    policy = ControllerPolicy(ctrl, env)
    batch = np.stack([obs, obs])
    for _ in range(4):
        policy.predict(batch, episode_start=np.array([False, False]))
    grown = ctrl.Qhat.copy()
    policy.predict(batch, episode_start=np.array([True, False]))
    np.testing.assert_array_equal(ctrl.Qhat[0], 0.2)
    assert np.all(ctrl.Qhat[1] > grown[1])


def test_policy_checks_the_control_period():
    env = gym.make("QuadSMC-v0", scenario="paper-abrupt")  # control_dt = 0.01
    with pytest.raises(ValueError, match="control_dt"):
        ControllerPolicy(BarrierAdaptiveNTSMC(PAPER, dt=1e-3), env)


def test_limits_used_by_the_property_tests_are_the_defaults():
    lim = Limits()
    assert (lim.position_error, lim.speed, lim.tilt, lim.angular_rate) == (10.0, 20.0, 1.4, 50.0)
    assert POS == slice(0, 12, 2)
