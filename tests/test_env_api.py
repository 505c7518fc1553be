"""Gymnasium / SB3 contract of ``QuadSMC-v0`` (docs/design.md): checkers on every
scenario with zero warnings, seeding, pickling, subprocess vectorisation, rendering,
truncation, termination, and bad input."""

from __future__ import annotations

import dataclasses
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import quadsmc_gym
from quadsmc_gym import PAPER, ActionBounds, Limits, RewardConfig, scenario_names
from quadsmc_gym.disturbances import zero
from quadsmc_gym.layout import N_OBS, OBS, TERMINATION_REASONS

ENV_ID = "QuadSMC-v0"
INFO_KEYS = {"time", "state", "reference", "reference_velocity", "reference_acceleration",
             "input", "error", "disturbance", "saturation_fraction", "termination_reason"}
RANDOM_SCENARIOS = ["heldout-random-sinusoid", "heldout-random-step", "hover-nominal"]
"""A random disturbance family each (sinusoid, step) and a noisy start (hover-nominal)."""


def _actions(n: int, seed: int = 0, scale: float = 0.2) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, (n, 6)).astype(np.float32)


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    dists = [info["disturbance"].copy()]
    for a in actions:
        obs, _, terminated, truncated, info = env.step(a)
        out.append(obs)
        dists.append(info["disturbance"].copy())
        if terminated or truncated:
            break
    return np.array(out), np.array(dists)


# ---------------------------------------------------------------------------------------------
# Checkers
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", scenario_names())
def test_checkers_pass_with_zero_warnings(name):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(ENV_ID, scenario=name)
        gym_check_env(env.unwrapped)
        sb3_check_env(env)
        env.close()
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []


def test_checker_with_rendering_zero_warnings():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(ENV_ID, render_mode="rgb_array", duration=0.05)
        gym_check_env(env.unwrapped)
        env.close()
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []


def test_spaces():
    env = gym.make(ENV_ID)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    obs_space = env.observation_space
    assert obs_space.dtype == np.float32 and obs_space.shape == (N_OBS,) == (33,)
    assert np.all(np.isfinite(obs_space.low)) and np.all(np.isfinite(obs_space.high))
    np.testing.assert_array_equal(obs_space.low, -obs_space.high)


def test_module_prefixed_id_and_registration():
    env = gym.make("quadsmc_gym:QuadSMC-v0", scenario="paper-nominal")
    assert isinstance(env.unwrapped, quadsmc_gym.QuadSMCEnv)
    assert env.unwrapped.scenario.name == "paper-nominal"


# ---------------------------------------------------------------------------------------------
# Observation / info contents
# ---------------------------------------------------------------------------------------------
def test_observation_and_info_agree():
    env = gym.make(ENV_ID, scenario="paper-abrupt")
    obs, info = env.reset(seed=0)
    assert set(info) == INFO_KEYS and info["time"] == 0.0
    np.testing.assert_array_equal(info["state"], (0.5, 0.1) * 6)
    for a in _actions(5):
        obs, reward, terminated, truncated, info = env.step(a)
    assert set(info) == INFO_KEYS
    assert info["time"] == pytest.approx(0.05, abs=1e-15)
    z = info["state"]
    q_d, dq_d, ddq_d = quadsmc_gym.references.paper().evaluate(info["time"])
    np.testing.assert_allclose(info["reference"], q_d, atol=1e-15)
    np.testing.assert_allclose(info["error"], z[0::2] - q_d, atol=1e-15)
    np.testing.assert_allclose(info["disturbance"],
                               quadsmc_gym.disturbances.paper_abrupt().evaluate(info["time"]),
                               atol=1e-15)
    f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
    np.testing.assert_array_equal(obs[OBS["error"]], f32(z[0::2] - q_d))
    np.testing.assert_array_equal(obs[OBS["error_rate"]], f32(z[1::2] - dq_d))
    np.testing.assert_array_equal(obs[OBS["ref_velocity"]], f32(dq_d))
    np.testing.assert_array_equal(obs[OBS["ref_acceleration"]], f32(ddq_d))
    np.testing.assert_array_equal(obs[OBS["attitude"]], f32(z[6::2]))
    # rectangle-rule integral of E, 5 steps of 10 ms (the initial error is not counted)
    assert np.all(np.abs(obs[OBS["error_integral"]]) > 0)
    np.testing.assert_array_equal(obs[OBS["error_integral"]], f32(env.unwrapped.sim.integ[0]))
    # reward = -sum E^2 - 0.01 |a|^2 with the default weights
    a = np.asarray(_actions(5)[-1], np.float64)
    assert reward == pytest.approx(-np.sum(info["error"] ** 2) - 0.01 * np.sum(a**2), rel=1e-12)
    np.testing.assert_allclose(info["input"], env.unwrapped.action_to_physical(a), rtol=1e-15)
    assert info["saturation_fraction"] == 0.0 and info["termination_reason"] is None


def test_error_integral_is_the_rectangle_rule_sum_and_is_clipped():
    """obs[12:18] = clip(sum_k E(t_k) control_dt), E at the end of each step (t_1, t_2, ...)."""
    env = gym.make(ENV_ID, scenario="paper-abrupt-reference", control_dt=2e-2,
                   limits=Limits(error_integral=0.05))
    env.reset(seed=0)
    total = np.zeros(6)
    clipped = False
    for a in _actions(40, scale=0.05):
        obs, _, terminated, _, info = env.step(a)
        assert not terminated
        total += info["error"] * 2e-2
        # the clip acts on the running sum (anti wind-up), so follow it step by step
        total = np.clip(total, -0.05, 0.05)
        clipped |= bool(np.any(np.abs(total) == 0.05))
        np.testing.assert_allclose(env.unwrapped.sim.integ[0], total, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(obs[OBS["error_integral"]], total.astype(np.float32))
    assert clipped  # the clip was exercised (E_x = 0.5 - 0.25 at start: 0.05 after ~10 steps)
    assert np.any((np.abs(total) > 0) & (np.abs(total) < 0.05))  # and the sum itself


def test_disturbance_is_not_observed():
    """Two plants differing only in the disturbance give the same first observation."""
    env = gym.make(ENV_ID, scenario="paper-abrupt")
    o1, _ = env.reset(seed=0)
    o2, _ = env.reset(seed=0, options={"disturbance": zero()})
    np.testing.assert_array_equal(o1, o2)


# ---------------------------------------------------------------------------------------------
# Seeding
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-abrupt", *RANDOM_SCENARIOS])
def test_same_seed_same_trajectory(name):
    acts = _actions(60)
    a, da = _rollout(gym.make(ENV_ID, scenario=name), 123, acts)
    b, db = _rollout(gym.make(ENV_ID, scenario=name), 123, acts)
    assert a.shape == b.shape and a.shape[0] > 10
    assert np.array_equal(a, b) and np.array_equal(da, db)


@pytest.mark.parametrize("name", RANDOM_SCENARIOS)
def test_different_seeds_differ(name):
    acts = _actions(30)
    env_a, env_b = gym.make(ENV_ID, scenario=name), gym.make(ENV_ID, scenario=name)
    a, _ = _rollout(env_a, 1, acts)
    b, _ = _rollout(env_b, 2, acts)
    # the drawn disturbance over the whole episode (a random step may start after 5 s)
    t = np.linspace(0.0, 20.0, 2001)
    d_a = env_a.unwrapped.sim.disturbances[0].evaluate(t)
    d_b = env_b.unwrapped.sim.disturbances[0].evaluate(t)
    if name == "hover-nominal":  # deterministic disturbance, random start
        assert np.array_equal(d_a, d_b) and not np.array_equal(a[0], b[0])
    else:  # random disturbance, deterministic start
        assert not np.array_equal(d_a, d_b) and np.array_equal(a[0], b[0])
    n = min(len(a), len(b))
    if name != "heldout-random-step":
        assert not np.array_equal(a[:n], b[:n])


def test_unseeded_resets_continue_the_seeded_stream():
    envs = [gym.make(ENV_ID, scenario="heldout-random-sinusoid") for _ in range(2)]
    for env in envs:
        env.reset(seed=9)
    firsts = [env.reset()[1]["disturbance"] for env in envs]
    np.testing.assert_array_equal(firsts[0], firsts[1])
    seconds = [env.reset()[1]["disturbance"] for env in envs]
    assert not np.array_equal(firsts[0], seconds[0])


def test_reset_with_state_option():
    env = gym.make(ENV_ID)
    z0 = np.arange(12) * 0.01
    _, info = env.reset(seed=0, options={"state": z0})
    np.testing.assert_array_equal(info["state"], z0)
    with pytest.raises(ValueError, match="initial state"):
        env.reset(seed=0, options={"state": np.zeros(11)})


# ---------------------------------------------------------------------------------------------
# Pickling and subprocess vectorisation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("unwrapped", [False, True])
def test_env_pickles_and_continues_identically(unwrapped):
    env = gym.make(ENV_ID, scenario="heldout-random-sinusoid")
    env = env.unwrapped if unwrapped else env
    env.reset(seed=4)
    for a in _actions(7):
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    for a in _actions(20, seed=1):
        r1 = env.step(a)
        r2 = clone.step(a)
        assert np.array_equal(r1[0], r2[0]) and r1[1:4] == r2[1:4]
        np.testing.assert_array_equal(r1[4]["state"], r2[4]["state"])
    # the generator was copied too: the next unseeded reset draws the same disturbance
    np.testing.assert_array_equal(env.reset()[1]["disturbance"], clone.reset()[1]["disturbance"])


def _make_env():
    return gym.make("quadsmc_gym:QuadSMC-v0", scenario="hover-nominal", duration=0.05)


def test_subproc_vec_env_matches_in_process_envs():
    vec = SubprocVecEnv([_make_env, _make_env])
    try:
        vec.seed(30)
        obs = vec.reset()
        assert obs.shape == (2, N_OBS) and obs.dtype == np.float32
        singles = [_make_env() for _ in range(2)]
        want = np.stack([e.reset(seed=30 + i)[0] for i, e in enumerate(singles)])
        np.testing.assert_array_equal(obs, want)
        acts = _actions(6)
        for k, a in enumerate(acts):
            obs, rew, done, infos = vec.step(np.stack([a, -a]))
            assert obs.shape == (2, N_OBS) and rew.shape == done.shape == (2,)
            if k < 4:
                for i, e in enumerate(singles):
                    o, r, *_ = e.step(a if i == 0 else -a)
                    np.testing.assert_array_equal(obs[i], o)
                    assert rew[i] == np.float32(r) or rew[i] == r
            if k == 4:  # 5 steps of 10 ms: truncated, auto-reset by the vec env
                assert np.all(done) and all(inf["TimeLimit.truncated"] for inf in infos)
                assert all("terminal_observation" in inf for inf in infos)
    finally:
        vec.close()


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------
def test_render_rgb_array():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    for a in _actions(10):
        env.step(a)
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 0  # something was drawn
    env.close()


def test_render_without_mode_returns_none():
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert env.render() is None


# ---------------------------------------------------------------------------------------------
# Episode end
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("duration, control_dt, sim_dt, steps", [
    (0.5, 1e-2, 1e-3, 50), (0.3, 2e-2, 2e-3, 15), (0.11, 1e-2, 1e-3, 11), (0.02, 1e-3, 1e-3, 20),
])
def test_truncation_exactly_at_duration(duration, control_dt, sim_dt, steps):
    env = gym.make(ENV_ID, scenario="paper-abrupt-reference", duration=duration,
                   control_dt=control_dt, sim_dt=sim_dt)
    assert env.unwrapped.scenario.max_steps == steps
    env.reset(seed=0)
    for k in range(1, steps + 1):
        _, _, terminated, truncated, info = env.step(np.zeros(6, np.float32))
        assert not terminated
        assert truncated == (k == steps), k
    assert info["time"] == pytest.approx(steps * control_dt, abs=1e-12)


def _run_until_end(env, action, max_steps=1000, **reset_kw):
    env.reset(seed=0, **reset_kw)
    for k in range(1, max_steps + 1):
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, np.float32))
        if terminated or truncated:
            return k, obs, reward, terminated, truncated, info
    raise AssertionError("episode did not end")


def _state(**entries):
    z = np.zeros(12)
    names = quadsmc_gym.STATE_NAMES
    for k, v in entries.items():
        z[names.index(k)] = v
    return z


@pytest.mark.parametrize("scenario, action, options, reason", [
    # full thrust, no disturbance: climbs at g; |E_z| = 10 m after about 1.4 s (v = 14 m/s)
    ("paper-abrupt-reference", [0, 0, 1, 0, 0, 0], {"disturbance": zero(), "state": _state()},
     "position error limit exceeded"),
    # full roll (pitch) authority, 50 rad/s^2 from phi = 0.5: 1.4 rad after about 0.19 s
    ("paper-abrupt-reference", [0, 0, 0, 1, 0, 0], {}, "tilt limit exceeded"),
    ("paper-abrupt-reference", [0, 0, 0, 0, -1, 0], {}, "tilt limit exceeded"),
    ("paper-abrupt-reference", [0, 0, 0, 0, 0, 0], {"state": _state(dx=25.0)},
     "speed limit exceeded"),
    ("paper-abrupt-reference", [0, 0, 0, 0, 0, 0], {"state": _state(dtheta=60.0)},
     "angular rate limit exceeded"),
    # paper preset: -K_fa/I_xx phi'^2 = -14.5 phi'^2 blows a negative rate up in 1e-7 s
    ("paper-abrupt", [0, 0, 0, 0, 0, 0], {"state": _state(dphi=-1e6)}, "non-finite state"),
])
def test_termination_with_reason(scenario, action, options, reason):
    env = gym.make(ENV_ID, scenario=scenario)
    k, obs, reward, terminated, truncated, info = _run_until_end(env, action, options=options)
    assert terminated and not truncated
    assert info["termination_reason"] == reason
    assert reason in TERMINATION_REASONS.values()
    if reason == "tilt limit exceeded":
        # roll: 0.5 + 0.1 t + 51 t^2 / 2 = 1.4 at t = 0.19 s; pitch: 0.5 + 0.1 t - 49 t^2 / 2
        # = -1.4 at t = 0.28 s; the -K_fa rate^2 term (0.145 rate^2) shifts each by a step
        t_cross = 0.19 if action[3] else 0.28
        assert abs(k * 1e-2 - t_cross) <= 0.015, k
    # the terminal transition is still a valid one: finite observation in the space, finite reward
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    assert np.isfinite(reward)


def test_full_thrust_terminates_at_the_predicted_time():
    """z'' = (2 M g) / M - g = g from rest: |E_z| = |z - z_d| = 10 at t = sqrt(2 * 10 / g)."""
    env = gym.make(ENV_ID, scenario="paper-abrupt-reference")
    z_d = 0.5
    k, *_ = _run_until_end(env, [0, 0, 1, 0, 0, 0],
                           options={"disturbance": zero(), "state": _state(z=z_d)})
    t_pred = np.sqrt(2 * 10.0 / 9.81)  # 1.428 s; the z drag shifts it by ~3e-4 s only
    assert k == int(np.ceil(t_pred / 1e-2)) == 143


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("unwrapped", [False, True])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_and_changes_nothing(bad, unwrapped):
    env = gym.make(ENV_ID, scenario="heldout-random-sinusoid")
    env = env.unwrapped if unwrapped else env
    env.reset(seed=0)
    for a in _actions(3):
        env.step(a)
    sim = env.unwrapped.sim
    before = (sim.z.copy(), sim.k.copy(), sim.integ.copy(), env.unwrapped.time)
    a = np.zeros(6, np.float32)
    a[2] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(a)
    assert np.array_equal(sim.z, before[0]) and np.array_equal(sim.k, before[1])
    assert np.array_equal(sim.integ, before[2]) and env.unwrapped.time == before[3]
    # and the env is still usable, giving the step it would have given
    clone = pickle.loads(pickle.dumps(env.unwrapped))
    r1, r2 = env.step(np.zeros(6, np.float32)), clone.step(np.zeros(6, np.float32))
    assert np.array_equal(r1[0], r2[0])


@pytest.mark.parametrize("shape", [(5,), (7,), (1, 6), (6, 1), (), (2, 6)])
def test_wrong_action_shape_raises(shape):
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(shape, np.float32))
    assert env.sim.k[0] == 0


@pytest.mark.parametrize("kwargs, field", [
    ({"sim_dt": 0.0}, "sim_dt"),
    ({"sim_dt": -1e-3}, "sim_dt"),
    ({"sim_dt": float("nan")}, "sim_dt"),
    ({"control_dt": 0.0}, "control_dt"),
    ({"control_dt": -1e-2}, "control_dt"),
    ({"control_dt": 1.5e-3}, "control_dt"),  # not a multiple of sim_dt = 1e-3
    ({"sim_dt": 2e-2}, "control_dt"),  # control_dt = 1e-2 < sim_dt
    ({"duration": 0.0}, "duration"),
    ({"duration": -5.0}, "duration"),
    ({"params": "no-such-preset"}, "params"),
    ({"action_mode": "rotor-speeds"}, "action_mode"),
    ({"render_mode": "ansi"}, "render_mode"),
])
@pytest.mark.filterwarnings("ignore:.*render_mode.*:UserWarning")  # gym.make's own warning
def test_invalid_configuration_raises_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        gym.make(ENV_ID, **kwargs)


def test_human_render_mode_is_native():
    # no pygame HumanRendering wrapper: the env draws its own window (tests/test_render.py)
    env = gym.make(ENV_ID, render_mode="human")
    assert env.unwrapped.render_mode == "human"
    assert "HumanRendering" not in str(env)
    env.close()


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(ValueError) as exc:
        gym.make(ENV_ID, scenario="paper-abrubt")
    for name in scenario_names():
        assert name in str(exc.value)


@pytest.mark.parametrize("make, field", [
    (lambda: dataclasses.replace(PAPER, mass=-0.486), "mass"),
    (lambda: dataclasses.replace(PAPER, inertia=(1e-3, 0.0, 1e-3)), "inertia"),
    (lambda: ActionBounds(thrust_to_weight=-1.0), "thrust_to_weight"),
    (lambda: ActionBounds(direction_max=1.5), "direction_max"),
    (lambda: ActionBounds(angular_accel_max=(50.0, 0.0, 50.0)), "angular_accel_max"),
    (lambda: Limits(tilt=2.0), "tilt"),
    (lambda: Limits(speed=0.0), "speed"),
    (lambda: RewardConfig(action_weight=-1.0), "action_weight"),
    (lambda: RewardConfig(error_weights=(1.0, -1.0, 1.0, 1.0, 1.0, 1.0)), "error_weights"),
])
def test_invalid_env_components_raise_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_custom_params_and_components_are_used():
    heavy = dataclasses.replace(PAPER, mass=1.0, name="heavy")
    env = gym.make(ENV_ID, params=heavy, bounds=ActionBounds(thrust_to_weight=3.0),
                   limits=Limits(tilt=1.0), reward=RewardConfig(action_weight=0.5))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([0, 0, 1, 0, 0, 0], np.float32))
    assert info["input"][2] == pytest.approx(3.0 * 1.0 * 9.81)
    assert reward == pytest.approx(-np.sum(info["error"] ** 2) - 0.5, rel=1e-12)
    assert env.observation_space.high[OBS["attitude"]][0] == np.float32(1.0)


def test_components_given_as_dicts_equal_the_dataclasses():
    """``bounds``/``reward``/``limits`` from plain data (YAML/JSON env_kwargs) build the same env."""
    as_objects = gym.make(ENV_ID, bounds=ActionBounds(thrust_to_weight=3.0),
                          limits=Limits(tilt=1.0), reward=RewardConfig(action_weight=0.5))
    as_dicts = gym.make(ENV_ID, bounds={"thrust_to_weight": 3.0}, limits={"tilt": 1.0},
                        reward={"action_weight": 0.5})
    assert as_dicts.unwrapped.sim.limits == Limits(tilt=1.0)
    assert as_dicts.unwrapped.sim.reward == RewardConfig(action_weight=0.5)
    a = np.array([0.1, -0.2, 0.9, 0.3, 0.0, -0.1], np.float32)
    for env in (as_objects, as_dicts):
        env.reset(seed=3)
    for _ in range(5):
        r1 = as_objects.step(a)
        r2 = as_dicts.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1] == r2[1]


@pytest.mark.parametrize("kwargs, match", [
    ({"limits": {"tilt_max": 1.0}}, r"limits has unknown field.*tilt_max.*angular_rate"),
    ({"reward": {"action_weight": -1.0}}, "action_weight"),
    ({"bounds": [2.0]}, "bounds must be a ActionBounds"),
])
def test_component_dicts_with_bad_fields_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


def test_residual_reward_dict_keeps_the_expert_action_unpenalised():
    env = gym.make("QuadSMC-Residual-v0", reward={"error_weights": (2.0,) * 6})
    assert env.unwrapped.sim.reward == RewardConfig(error_weights=(2.0,) * 6, action_weight=0.0)
