"""API and semantics of the residual env ``QuadSMC-Residual-v0`` (quadsmc_gym/wrappers.py)."""

from __future__ import annotations

import functools
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import quadsmc_gym  # noqa: F401
from baselines import PID, BarrierAdaptiveNTSMC, ControllerPolicy, NTSMCGains
from quadsmc_gym import QuadSMCEnv
from quadsmc_gym.wrappers import ResidualEnv, SurvivalBonus, make_residual_env

ID = "QuadSMC-Residual-v0"
TANH = NTSMCGains(switching="tanh", h=0.01)


def _rollout(env, actions, seed=0):
    obs, info = env.reset(seed=seed)
    states, obses, rewards = [info["state"]], [obs], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        states.append(info["state"])
        obses.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(states), np.array(obses), np.array(rewards)


def test_zero_residual_reproduces_expert_exactly():
    """a_R = 0: the same trajectory, bit for bit, as QuadSMC-v0 driven by ControllerPolicy."""
    base = gym.make("QuadSMC-v0", scenario="paper-abrupt")
    policy = ControllerPolicy(BarrierAdaptiveNTSMC("paper", TANH, dt=0.01), base)
    obs, info = base.reset(seed=0)
    ref_states, ref_rewards, ref_actions = [info["state"]], [], []
    for _ in range(1200):  # past the onset of the abrupt disturbance at 10 s
        a, _ = policy.predict(obs)
        obs, r, term, trunc, info = base.step(a)
        ref_states.append(info["state"])
        ref_rewards.append(r)
        ref_actions.append(a)
    env = gym.make(ID, scenario="paper-abrupt")
    states, obses, rewards = _rollout(env, [np.zeros(6, np.float32)] * 1200)
    np.testing.assert_array_equal(states, np.array(ref_states))
    # the expert block of each observation is the action ControllerPolicy applied next
    np.testing.assert_array_equal(obses[:-1, 33:39], np.array(ref_actions))
    # the residual reward at a_R = 0 is the base reward without its action penalty
    a = np.array(ref_actions, dtype=float)
    np.testing.assert_allclose(rewards, np.array(ref_rewards) + 0.01 * np.sum(a * a, axis=1),
                               rtol=1e-9, atol=1e-12)


def test_reward_is_tracking_minus_residual_penalty():
    env = gym.make(ID, residual_weight=0.5)
    env.reset(seed=0)
    a = np.full(6, 0.5, np.float32)
    _, r, _, _, info = env.step(a)
    e = np.asarray(info["error"])
    assert r == pytest.approx(-np.sum(e * e) - 0.5 * np.sum(a.astype(float) ** 2), rel=1e-9)
    np.testing.assert_allclose(info["applied_action"],
                               np.clip(info["expert_action"] + 0.2 * a, -1, 1), rtol=1e-6)


def test_residual_scale_is_fraction_of_half_range():
    env = gym.make(ID, residual_scale=0.3)
    env.reset(seed=0)
    base = env.unwrapped
    a = np.array([1, -1, 0.5, -0.5, 0.25, 0], np.float32)
    _, _, _, _, info = env.step(a)
    expect = np.clip(info["expert_action"].astype(float) + 0.3 * a, -1, 1)
    np.testing.assert_allclose(info["input"], base.action_to_physical(expect), rtol=1e-6)


@pytest.mark.parametrize("value", [0.0, -0.1, 1.5, float("nan")])
def test_bad_residual_scale(value):
    with pytest.raises(ValueError, match="residual_scale"):
        gym.make(ID, residual_scale=value)


def test_bad_action_raises():
    env = make_residual_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(6, np.nan, np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5, np.float32))


def test_observation_layout_and_space():
    env = gym.make(ID)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (57,) and env.observation_space.dtype == np.float32
    assert env.observation_space.contains(obs)
    w = env.unwrapped  # the residual env under OrderEnforcing / PassiveEnvChecker
    assert isinstance(w, ResidualEnv) and isinstance(w.base_env, QuadSMCEnv)
    np.testing.assert_array_equal(obs[:33], w.base_env._observation(w.base_env._last))
    np.testing.assert_array_equal(obs[33:39], w._a_expert)
    np.testing.assert_allclose(obs[39:45], w.expert.s.reshape(6), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(obs[45:51], w.expert.sigma.reshape(6), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(obs[51:57], w.expert.Qhat.reshape(6), rtol=1e-6)
    assert w.scenario.name == "paper-abrupt"
    env2 = gym.make(ID, include_qhat=False)
    assert env2.observation_space.shape == (51,)


def _messages(caught) -> list[str]:
    return [f"{w.category.__name__}: {w.message}" for w in caught]


def test_checkers_zero_warnings():
    """Both checkers, not a single warning: the residual env is a ``gymnasium.Env`` of its own
    (``unwrapped`` is the residual MDP), so gymnasium's checker runs every check on it,
    including the render-mode and close checks through the ``spec`` gym.make set on it."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(ID)
        assert isinstance(env.unwrapped, ResidualEnv) and env.unwrapped.unwrapped is env.unwrapped
        assert env.unwrapped.spec is not None and env.unwrapped.spec.id == ID
        gym_check_env(env.unwrapped)
        sb3_check_env(env, warn=True)
        sb3_check_env(env.unwrapped, warn=True)
        env.close()
        raw = make_residual_env()  # no spec: gymnasium cannot re-make it for the render check
        gym_check_env(raw, skip_render_check=True)
        sb3_check_env(raw, warn=True)
    assert _messages(caught) == []


def test_checker_with_rendering_zero_warnings():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(ID, render_mode="rgb_array", duration=0.05)
        gym_check_env(env.unwrapped)
        env.close()
    assert _messages(caught) == []


def test_residual_env_delegates_to_the_base_env():
    """``unwrapped`` is the residual env; what callers read through it is the base env's
    (read-only); reset, seeding, options, render and close reach the base env."""
    env = gym.make(ID, scenario="heldout-random-step", render_mode="rgb_array")
    res = env.unwrapped
    base = res.base_env
    assert res is not base and res.unwrapped is res and base.unwrapped is base
    assert res.spec.id == ID and res.spec.kwargs["scenario"] == "heldout-random-step"
    assert base.spec is None  # gym.make specs the residual env, not the composed one
    assert res.scenario is base.scenario and res.sim is base.sim
    assert res.action_mode == base.action_mode == "virtual"
    assert res.control_dt == base.scenario.control_dt == 0.01
    assert res.render_mode == base.render_mode == "rgb_array"
    assert res.metadata is base.metadata
    for name in ("scenario", "sim", "plant_params", "action_mode", "control_dt", "time",
                 "state", "render_mode", "metadata"):
        with pytest.raises(AttributeError):
            setattr(res, name, None)
    a = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    np.testing.assert_array_equal(res.action_to_physical(a), base.action_to_physical(a))
    u = base.action_to_physical(a)
    np.testing.assert_array_equal(res.physical_to_action(u), base.physical_to_action(u))
    # seed and options reach the base env; its generator is the one in use
    twin = QuadSMCEnv("heldout-random-step")
    obs, info = env.reset(seed=11)
    tobs, tinfo = twin.reset(seed=11)
    np.testing.assert_array_equal(obs[:33], tobs)
    np.testing.assert_array_equal(info["disturbance"], tinfo["disturbance"])
    assert res.np_random is base.np_random and res.np_random_seed == base.np_random_seed == 11
    assert res.plant_params is base.plant_params
    z0 = np.full(12, 0.05)
    _, info = env.reset(options={"state": z0})
    np.testing.assert_array_equal(info["state"], z0)
    np.testing.assert_array_equal(res.state, z0)
    env.step(np.zeros(6, np.float32))
    assert res.time == base.time == pytest.approx(0.01)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.ndim == 3
    assert len(base._history) == 2
    env.close()
    assert base._history == []
    env.close()  # closing twice is allowed
    # a wrapped base env (gym.make("QuadSMC-v0")) is composed the same way
    wrapped = ResidualEnv(gym.make("QuadSMC-v0", scenario="paper-nominal"))
    assert wrapped.scenario.name == "paper-nominal" and wrapped.render_mode is None
    obs, _ = wrapped.reset(seed=2)
    assert obs.shape == (57,) and wrapped.np_random is wrapped.base_env.unwrapped.np_random
    with pytest.raises(ValueError, match="gymnasium.Env"):
        ResidualEnv(object())


def test_same_seed_same_trajectory_and_pickle():
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (300, 6)).astype(np.float32)
    env = gym.make(ID, scenario="heldout-random-step")
    s1, o1, r1 = _rollout(env, actions, seed=7)
    s2, o2, r2 = _rollout(env, actions, seed=7)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    # pickling mid-episode: the copy continues exactly like the original
    env.reset(seed=7)
    for a in actions[:50]:
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    for a in actions[50:80]:
        oa, ra, *_ = env.step(a)
        ob, rb, *_ = clone.step(a)
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


def _make_residual():
    return gym.make(ID, scenario="heldout-random-step", residual_scale=0.3, duration=0.1)


def test_subproc_vec_env_matches_in_process_envs():
    """The residual env pickles into SB3's worker processes; ``get_attr`` / ``env_method``
    (what :class:`baselines.ControllerPolicy` uses on a VecEnv) reach the delegated API."""
    vec = SubprocVecEnv([_make_residual, _make_residual])
    try:
        vec.seed(5)
        obs = vec.reset()
        singles = [_make_residual() for _ in range(2)]
        want = np.stack([e.reset(seed=5 + i)[0] for i, e in enumerate(singles)])
        np.testing.assert_array_equal(obs, want)
        assert [sc.name for sc in vec.get_attr("scenario")] == ["heldout-random-step"] * 2
        assert vec.get_attr("control_dt") == [0.01, 0.01]
        assert vec.get_attr("residual_scale") == [0.3, 0.3]
        u = singles[0].unwrapped.action_to_physical(np.full(6, 0.25))
        for a in vec.env_method("physical_to_action", u):
            np.testing.assert_allclose(a, np.full(6, 0.25), rtol=1e-12)
        rng = np.random.default_rng(0)
        for _ in range(5):
            acts = rng.uniform(-1, 1, (2, 6)).astype(np.float32)
            obs, rew, done, _ = vec.step(acts)
            for i, e in enumerate(singles):
                o, r, *_ = e.step(acts[i])
                np.testing.assert_array_equal(obs[i], o)
                assert rew[i] == r
    finally:
        vec.close()


def test_any_controller_factory_and_instance():
    pid_env = make_residual_env(expert=PID)
    obs, _ = pid_env.reset(seed=0)
    assert obs.shape == (57,)
    assert np.all(obs[39:] == 0)  # PID has no sliding variables
    inst = BarrierAdaptiveNTSMC("paper", TANH, dt=0.01)
    e1 = make_residual_env(expert=inst)
    e2 = make_residual_env(expert=functools.partial(BarrierAdaptiveNTSMC, gains=TANH))
    s1, *_ = _rollout(e1, [np.zeros(6)] * 100)
    s2, *_ = _rollout(e2, [np.zeros(6)] * 100)
    np.testing.assert_array_equal(s1, s2)
    with pytest.raises(ValueError, match="expert_kwargs"):
        make_residual_env(expert=inst, expert_kwargs={"gains": {}})
    with pytest.raises(ValueError, match="control_dt"):
        make_residual_env(expert=BarrierAdaptiveNTSMC("paper", TANH, dt=0.001))


def test_import_does_not_load_baselines_or_torch():
    code = ("import sys, gymnasium as gym, quadsmc_gym; "
            "assert 'baselines' not in sys.modules and 'torch' not in sys.modules; "
            "gym.make('QuadSMC-Residual-v0'); assert 'torch' not in sys.modules; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_survival_bonus():
    env = SurvivalBonus(gym.make("QuadSMC-v0"), alive_bonus=1.0, termination_penalty=50.0)
    env.reset(seed=0)
    _, r, term, _, info = env.step(np.zeros(6, np.float32))
    e = np.asarray(info["error"])
    assert not term
    assert r == pytest.approx(1.0 - np.sum(e * e), rel=1e-9)
    with pytest.raises(ValueError, match="alive_bonus"):
        SurvivalBonus(gym.make("QuadSMC-v0"), alive_bonus=-1.0)


def test_rotor_mode_is_rejected():
    """The residual is added to the six virtual inputs; rotor mode has four rotor speeds."""
    with pytest.raises(ValueError, match="virtual"):
        make_residual_env(scenario="paper-abrupt-reference", action_mode="rotor")


# ---- the residual gated by the expert's sliding variable ------------------------------------
def test_gate_scales_the_residual_by_the_experts_band():
    """``a = clip(a_E + lambda g a_R)`` with ``g = clip((|sigma|/eps - lo)/(hi - lo), 0, 1)``
    from the signals of the observation the action answers; closed, the expert's trajectory."""
    lo, hi = 0.5, 1.0
    env = gym.make(ID, scenario="paper-abrupt", residual_gate=(lo, hi), residual_scale=0.3)
    obs, _ = env.reset(seed=0)
    eps = 0.03  # Table 3
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(300):
        sigma = obs[45:51].astype(float)  # the expert's sigma in this observation (float32)
        exact = env.unwrapped._signals["sigma"]
        np.testing.assert_allclose(sigma, exact, rtol=1e-6, atol=1e-9)
        g = np.clip((np.abs(exact) / eps - lo) / (hi - lo), 0.0, 1.0)
        seen |= {0 if x == 0 else 2 if x == 1 else 1 for x in g}
        a = rng.uniform(-1, 1, 6).astype(np.float32)
        obs, _, term, trunc, info = env.step(a)
        expect = np.clip(info["expert_action"].astype(float) + 0.3 * (g * a), -1, 1)
        np.testing.assert_allclose(info["applied_action"], expect, rtol=1e-6, atol=1e-7)
        assert not (term or trunc)
    assert seen == {0, 1, 2}  # closed, partly open and open all occurred


def test_closed_gate_is_the_expert_bit_for_bit():
    closed = gym.make(ID, scenario="paper-nominal", residual_gate=(1e9, 2e9))
    expert = gym.make(ID, scenario="paper-nominal")
    rng = np.random.default_rng(1)
    s1, o1, _ = _rollout(closed, rng.uniform(-1, 1, (200, 6)).astype(np.float32))
    s2, o2, _ = _rollout(expert, [np.zeros(6, np.float32)] * 200)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(o1, o2)


@pytest.mark.parametrize("gate", [(1.0, 0.5), (-0.1, 1.0), (0.5, 0.5), (0.0, float("inf")),
                                  "ab", 3.0, (1.0,)])
def test_bad_gate(gate):
    with pytest.raises(ValueError, match="residual_gate"):
        gym.make(ID, residual_gate=gate)


def test_gate_needs_a_sliding_mode_expert():
    with pytest.raises(ValueError, match="residual_gate needs an expert with a sliding variable"):
        gym.make(ID, expert="pid", residual_gate=(0.5, 1.0))


# ---- the reaching guard ----------------------------------------------------------------------
@pytest.mark.parametrize("axis", range(6))
def test_a_positive_action_raises_the_experts_sigma(axis):
    """The guard's sign convention: on every axis a positive action increment makes the next
    ``sigma`` larger (``sigma' = Delta - (Qhat + mu) sw(sigma) + b du`` with ``b > 0`` and an
    increasing action map), so a residual with the sign of ``sigma`` pushes it away from 0.
    Fails if any axis's input gain or action map were of the other sign."""
    kick = np.zeros(6, np.float32)
    kick[axis] = 0.5
    nexts = []
    for a in (np.zeros(6, np.float32), kick):
        env = gym.make(ID, scenario="paper-nominal", residual_scale=1.0)
        obs, _ = env.reset(seed=0)
        env.step(a)
        nexts.append(env.unwrapped._signals["sigma"].copy())
    d = nexts[1] - nexts[0]
    assert d[axis] > 1e-4
    others = np.delete(np.abs(d), axis)
    assert np.all(others < 0.25 * d[axis])  # the thrust moves x, y a little (u_x, u_y scale)


def test_guard_drops_the_residual_that_pushes_sigma_away():
    """With ``residual_guard`` an axis keeps ``lambda g a_R`` only where ``sigma a_R <= 0``;
    so the applied action never moves ``sigma`` away from 0 more than the expert's does."""
    lo, hi = 0.5, 1.0
    env = gym.make(ID, scenario="paper-abrupt", residual_gate=(lo, hi), residual_guard=True,
                   residual_scale=0.3)
    env.reset(seed=0)
    eps = 0.03  # Table 3
    rng = np.random.default_rng(0)
    dropped = kept = 0
    for _ in range(300):
        sigma = env.unwrapped._signals["sigma"].copy()
        g = np.clip((np.abs(sigma) / eps - lo) / (hi - lo), 0.0, 1.0)
        a = rng.uniform(-1, 1, 6).astype(np.float32)
        push = sigma * a > 0
        obs, _, term, trunc, info = env.step(a)
        g = np.where(push, 0.0, g)
        expect = np.clip(info["expert_action"].astype(float) + 0.3 * (g * a), -1, 1)
        np.testing.assert_allclose(info["applied_action"], expect, rtol=1e-6, atol=1e-7)
        delta = info["applied_action"].astype(float) - info["expert_action"]
        assert np.all(delta * sigma <= 1e-7)
        dropped += int(np.sum(push & (g == 0) & (np.abs(sigma) / eps > hi)))
        kept += int(np.sum(~push & (np.abs(sigma) / eps > hi)))
        assert not (term or trunc)
    assert dropped > 0 and kept > 0


def test_guard_without_gate_and_its_vector_env_equals_sync():
    """The guard alone (no gate) acts on every axis; the native residual vector env applies it
    row by row with the bits of the single env."""
    kw = dict(scenario="paper-abrupt", residual_guard=True, residual_scale=0.3)
    native = gym.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point", **kw)
    sync = gym.make_vec(ID, num_envs=3, vectorization_mode="sync", **kw)
    o1, _ = native.reset(seed=4)
    o2, _ = sync.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(2)
    for _ in range(150):
        a = rng.uniform(-1, 1, (3, 6)).astype(np.float32)
        r1, r2 = native.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(r1[4]["applied_action"], r2[4]["applied_action"])


@pytest.mark.parametrize("guard", ["yes", 1, None])
def test_bad_guard(guard):
    with pytest.raises(ValueError, match="residual_guard must be a bool"):
        gym.make(ID, residual_guard=guard)


def test_guard_needs_a_sliding_mode_expert():
    with pytest.raises(ValueError, match="residual_guard needs an expert with a sliding"):
        gym.make(ID, expert="pid", residual_guard=True)
