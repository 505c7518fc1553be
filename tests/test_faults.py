"""Fault injection: every bad input and every broken or missing file the project meets, and
what it does about it -- a clear error naming the field or the file, or the right behaviour.

* The env's inputs: every bad value raises ``ValueError`` (for the order of calls Gymnasium's
  ``ResetNeeded``) naming the field or option and what it expects; nothing is silently converted,
  rounded or ignored. Time limits the Gymnasium way: ``spec.max_episode_steps``,
  ``TimeAwareObservation``, ``gym.make(..., max_episode_steps=N)``.
* Evaluation: a run is loaded whole or refused (``baselines.load_policy``, ``experiments.evaluate``),
  naming the file.
* Training: nothing shipped is overwritten by accident (a smoke training from a clean clone leaves
  ``git status`` clean; ``--publish`` onto a published run needs ``--overwrite``); ``--resume`` and
  ``--trained-agent`` refuse every corrupt or missing file and every mismatch of algorithm, env id,
  residual setting or normalisation with a ``RunFileError`` naming the file, before anything is
  trained or written; training prints progress by default and nothing with ``--quiet``. Every
  training here is tiny (PPO ``n_steps`` 64, a few hundred steps, one env).
* Sweeps: real signals to a real sweep process and its real worker processes (checked in the
  process table), the per-trial lock, failures reported with the trial's parameters, read-back
  errors that name the file.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import TimeAwareObservation

import quadsmc_gym  # noqa: F401
from baselines import load_policy
from baselines.runfiles import (
    RunFileError,
    check_model_algo,
    load_replay_buffer,
    load_sb3_model,
    load_vecnormalize,
    model_algo,
    read_model_data,
    read_pickle,
)
from experiments import sweep, train
from experiments._training.callbacks import hms, progress_line
from experiments._training.hyperparams import (
    EVAL_SECTION,
    callback_kwargs,
    remove_callback,
)
from quadsmc_gym import ActionBounds, Limits, QuadParams, RewardConfig, get_scenario
from quadsmc_gym.env import QuadSMCEnv
from quadsmc_gym.vector import QuadSMCVectorEnv
from quadsmc_gym.wrappers import make_residual_env

ROOT = Path(__file__).resolve().parents[1]


# ================================================================================================
# The env's inputs, call order and time limits
# ================================================================================================

ENV_ID = "QuadSMC-v0"
RES_ID = "QuadSMC-Residual-v0"
ZERO = np.zeros(6, np.float32)


# ---- constructor arguments: type, length, range ----------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"duration": "20"}, r"duration must be a real number.*got '20' \(str\)"),
    ({"duration": True}, r"duration must be a real number.*\(bool\)"),
    ({"duration": 20.005}, r"duration must be a whole number.*control steps.*control_dt"),
    ({"duration": 0.105}, r"duration must be a whole number.*control_dt=0\.01"),
    ({"control_dt": "0.01"}, r"control_dt must be a real number"),
    ({"control_dt": True}, r"control_dt must be a real number.*\(bool\)"),
    ({"sim_dt": 1j}, r"sim_dt must be a real number.*\(complex\)"),
    ({"params": QuadParams}, r"params must be a QuadParams"),
    ({"bounds": {"thrust_to_weight": "2"}}, r"ActionBounds\.thrust_to_weight must be a real "
                                            r"number.*got '2' \(str\)"),
    ({"bounds": {"thrust_to_weight": True}}, r"thrust_to_weight must be a real number.*bool"),
    ({"bounds": {"angular_accel_max": (50.0, 50.0)}}, r"angular_accel_max.*expected length 3, "
                                                      r"got length 2"),
    ({"reward": {"error_weights": [1, 2]}}, r"RewardConfig\.error_weights.*expected length 6, "
                                            r"got length 2"),
    ({"reward": {"error_weights": ["1"] * 6}}, r"error_weights must be .*real numbers.*'1' "
                                               r"\(str\)"),
    ({"reward": {"action_weight": None}}, r"action_weight must be a real number.*NoneType"),
    ({"limits": {"tilt": "1.0"}}, r"Limits\.tilt must be a real number.*\(str\)"),
    ({"limits": {"speed": False}}, r"Limits\.speed must be a real number.*\(bool\)"),
    ({"randomize": {"mass": "0.1"}}, r"randomize\['mass'\].*real number.*\(str\)"),
    ({"randomize": {"mass": True}}, r"randomize\['mass'\].*\(bool\)"),
    ({"randomize": {"mass": 1.0}}, r"randomize\['mass'\].*\[0, 1\)"),
    ({"randomize": [("mass", 0.1)]}, r"randomize must be None or a mapping"),
    ({"obs_noise_std": "0.1"}, r"obs_noise_std must be a number or real numbers of shape "
                               r"\(33,\).*\(str\)"),
    ({"obs_noise_std": True}, r"obs_noise_std must be.*\(bool\)"),
    ({"obs_noise_std": [0.1] * 32}, r"obs_noise_std must have shape \(33,\).*got shape \(32,\)"),
    ({"obs_noise_std": -0.1}, r"obs_noise_std must be in \[0, inf\)"),
    ({"input_delay": 1.0}, r"input_delay.*must be an integer in \[0, 1\].*\(float\)"),
    ({"input_delay": True}, r"input_delay.*must be an integer.*\(bool\)"),
    ({"input_delay": 2}, r"input_delay.*must be an integer in \[0, 1\]"),
])
def test_env_arguments_name_the_field_and_the_expected_type(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)
    with pytest.raises(ValueError, match=match):  # the native vector env: the same checks
        QuadSMCVectorEnv(2, **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"mass": "1"}, r"QuadParams\.mass must be a real number \(int or float\) in \(0, inf\), "
                    r"got '1' \(str\)"),
    ({"mass": True}, r"QuadParams\.mass must be a real number.*\(bool\)"),
    ({"gravity": 1j}, r"QuadParams\.gravity must be a real number.*\(complex\)"),
    ({"inertia": (1e-3, 2e-3)}, r"QuadParams\.inertia.*expected length 3, got length 2"),
    ({"inertia": "1e-3"}, r"QuadParams\.inertia must be .*\(str\)"),
    ({"inertia": (1e-3, True, 1e-3)}, r"QuadParams\.inertia must be .*item True \(bool\)"),
    ({"k_fd": (0.0, 0.0, math.nan)}, r"QuadParams\.k_fd contains non-finite"),
    ({"arm_length": None}, r"QuadParams\.arm_length must be a real number.*NoneType"),
    ({"lift_factor": "3e-5"}, r"QuadParams\.lift_factor must be a real number.*\(str\)"),
    ({"rotor_speed_limits": (20.0,)}, r"QuadParams\.rotor_speed_limits.*expected length 2"),
    ({"rotor_speed_limits": ("20", "283")}, r"QuadParams\.rotor_speed_limits must be.*'20' "
                                            r"\(str\)"),
    ({"name": 3}, r"QuadParams\.name must be a str"),
])
def test_quad_params_name_the_field_and_the_expected_type(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QuadParams(**kwargs)


def test_valid_params_are_stored_as_floats():
    p = QuadParams(mass=1, inertia=np.float32(2e-3), rotor_speed_limits=(20, 283),
                   lift_factor=np.float64(3e-5))
    assert type(p.mass) is float and p.mass == 1.0
    assert p.inertia == (float(np.float32(2e-3)),) * 3
    assert p.rotor_speed_limits == (20.0, 283.0) and type(p.lift_factor) is float


@pytest.mark.parametrize("make, match", [
    (lambda: ActionBounds(thrust_to_weight="2"), r"ActionBounds\.thrust_to_weight.*\(str\)"),
    (lambda: ActionBounds(direction_max=True), r"ActionBounds\.direction_max.*\(bool\)"),
    (lambda: ActionBounds(direction_max=1.5), r"ActionBounds\.direction_max.*\(0, 1\]"),
    (lambda: RewardConfig(error_weights=[1, 2]), r"error_weights.*expected length 6"),
    (lambda: RewardConfig(error_weights=[1] * 6 + [1]), r"error_weights.*expected length 6, "
                                                        r"got length 7"),
    (lambda: RewardConfig(action_weight="0.01"), r"RewardConfig\.action_weight.*\(str\)"),
    (lambda: Limits(position_error=[10.0]), r"Limits\.position_error must be a real number"),
    (lambda: Limits(tilt=2.0), r"Limits\.tilt must be a finite number in \(0, 1\.5708\]"),
])
def test_env_components_name_the_field_and_the_expected_type(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_components_store_canonical_floats():
    b = ActionBounds(thrust_to_weight=3, angular_accel_max=40)
    assert type(b.thrust_to_weight) is float and b.angular_accel_max == (40.0,) * 3
    assert RewardConfig(error_weights=2).error_weights == (2.0,) * 6
    assert type(Limits(speed=5).speed) is float


@pytest.mark.parametrize("field, value, match", [
    ("duration", "20", r"Scenario\.duration must be a real number.*\(str\)"),
    ("duration", 20.005, r"duration must be a whole number \(>= 1\) of control steps, got "
                         r"duration=20\.005 s with control_dt=0\.01 s \(2000\.5 steps\)"),
    ("initial_noise", True, r"Scenario\.initial_noise must be a real number.*\(bool\)"),
    ("initial_noise", "0.1", r"Scenario\.initial_noise must be a real number.*\(str\)"),
    ("initial_state", [math.nan] * 12, r"Scenario\.initial_state contains non-finite"),
    ("initial_state", [0.0] * 11, r"Scenario\.initial_state must have shape \(12,\).*\(11,\)"),
    ("initial_state", ["0"] * 12, r"Scenario\.initial_state must be .*'0' \(str\)"),
    ("initial_state", [0.0] * 11 + [True], r"Scenario\.initial_state must be .*True \(bool\)"),
    ("sim_dt", True, r"sim_dt must be a real number.*\(bool\)"),
    ("disturbance", "x", r"Scenario\.disturbance: .*sample\(rng\).*got str"),
    ("name", None, r"Scenario\.name must be a str"),
])
def test_scenario_fields_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        get_scenario("paper-abrupt").replace(**{field: value})


@pytest.mark.parametrize("duration, control_dt, steps", [
    (20.0, 0.01, 2000), (20.0, 0.005, 4000), (0.3, 0.1, 3), (20.0 / 3, 1 / 300, 2000),
])
def test_float_noise_in_duration_over_control_dt_is_tolerated(duration, control_dt, steps):
    sc = get_scenario("paper-abrupt", duration=duration, control_dt=control_dt,
                      sim_dt=control_dt)
    assert sc.max_steps == steps


@pytest.mark.parametrize("kwargs, match", [
    ({"residual_scale": True}, r"residual_scale must be a real number.*\(bool\)"),
    ({"residual_scale": "0.2"}, r"residual_scale must be a real number.*\(str\)"),
    ({"residual_scale": 1.5}, r"residual_scale must be a finite number in \(0, 1\]"),
    ({"residual_scale": math.nan}, r"residual_scale must be a finite number in \(0, 1\]"),
    ({"residual_weight": -1.0}, r"residual_weight must be a finite number in \[0, inf\)"),
    ({"residual_weight": "1e-3"}, r"residual_weight must be a real number.*\(str\)"),
    ({"signal_bound": 0.0}, r"signal_bound must be a finite number in \(0, inf\)"),
    ({"include_qhat": "no"}, r"include_qhat must be True or False.*\(str\)"),
    ({"include_qhat": 1}, r"include_qhat must be True or False.*\(int\)"),
    ({"expert_kwargs": [("gains", None)]}, r"expert_kwargs must be a mapping"),
    ({"duration": "20"}, r"Scenario\.duration must be a real number"),
    ({"reward": {"error_weights": [1, 2]}}, r"error_weights.*expected length 6"),
])
def test_residual_env_arguments_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(RES_ID, **kwargs)


# ---- reset options ----------------------------------------------------------------------------
@pytest.fixture(params=["gym.make", "raw", "residual"])
def env(request):
    if request.param == "gym.make":
        return gym.make(ENV_ID, duration=0.05)
    if request.param == "raw":
        return QuadSMCEnv(duration=0.05)
    return make_residual_env(duration=0.05)


@pytest.mark.parametrize("options, match", [
    ([1, 2], r"reset options must be a dict.*got list"),
    ("state", r"reset options must be a dict.*got str"),
    ({"stat": np.zeros(12)}, r"unknown reset option\(s\) \['stat'\]; allowed keys: \['state', "
                             r"'disturbance', 'params', 'start_step'\]"),
    ({"state": np.zeros(12), "seed": 1}, r"unknown reset option\(s\) \['seed'\]"),
    ({"disturbance": "x"}, r"reset option 'disturbance' must be a Disturbance or a random "
                           r"family.*sample\(rng\).*got str"),
    ({"params": "paper"}, r"reset option 'params' must be a QuadParams, got str"),
    ({"state": [math.nan] * 12}, r"'state'\) contains non-finite values"),
    ({"state": [0.0] * 12 + [math.inf]}, r"'state'\) must have shape \(12,\).*got shape \(13,\)"),
    ({"state": np.zeros(11)}, r"'state'\) must have shape \(12,\).*got shape \(11,\)"),
    ({"state": [1j] * 12}, r"'state'\) must be .*complex"),
    ({"state": "0" * 12}, r"'state'\) must be .*\(str\)"),
    ({"start_step": 1.0}, r"start_step must be an integer in \[0, 5\)"),
    ({"start_step": 5}, r"start_step must be an integer in \[0, 5\)"),
])
def test_bad_reset_options_name_the_option(env, options, match):
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_a_failed_reset_changes_nothing():
    env = QuadSMCEnv(duration=0.05)
    env.reset(seed=0)
    env.step(ZERO)
    z, k = env.state, int(env.sim.k[0])
    for options in ({"disturbance": "x"}, {"params": "paper"}, {"state": [math.nan] * 12},
                    {"stat": np.zeros(12)}):
        with pytest.raises(ValueError):
            env.reset(options=options)
        np.testing.assert_array_equal(env.state, z)
        assert int(env.sim.k[0]) == k
    env.step(ZERO)  # the episode goes on


def test_vector_env_reset_options_are_checked_the_same_way():
    venv = QuadSMCVectorEnv(2, duration=0.05)
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['stat'\].*'reset_mask'"):
        venv.reset(seed=0, options={"stat": np.zeros(12)})
    with pytest.raises(ValueError, match=r"reset options must be a dict"):
        venv.reset(seed=0, options=[1, 2])
    with pytest.raises(ValueError, match=r"reset option 'disturbance' must be a Disturbance"):
        venv.reset(seed=0, options={"disturbance": "x"})
    with pytest.raises(ValueError, match=r"options\['state'\]"):
        venv.reset(seed=0, options={"state": [math.nan] * 12})


def test_none_and_empty_options_are_the_default_reset():
    a = QuadSMCEnv(duration=0.05)
    b = QuadSMCEnv(duration=0.05)
    np.testing.assert_array_equal(a.reset(seed=1, options=None)[0], b.reset(seed=1, options={})[0])


# ---- actions ---------------------------------------------------------------------------------
@pytest.mark.parametrize("action, match", [
    (np.zeros(6, complex) + 0.5j, r"action must be real numbers.*dtype complex128"),
    (np.zeros(6, complex), r"action must be real numbers.*complex"),  # imaginary part 0 too
    (np.array([0.0] * 5 + [None], dtype=object), r"action must be real numbers.*dtype object"),
    (np.zeros(6, dtype=object), r"action must be real numbers.*dtype object"),
    (["0"] * 6, r"action must be real numbers.*dtype <U1"),
    (np.zeros(6, bool), r"action must be real numbers.*dtype bool"),
    ([[0.0] * 6, [0.0]], r"action must be an array of real numbers with shape \(6,\)"),
    (np.zeros(5), r"action must have shape \(6,\), got \(5,\)"),
])
def test_non_real_actions_are_refused_and_change_nothing(env, action, match):
    env.reset(seed=0)
    z = env.unwrapped.state
    with pytest.raises(ValueError, match=match):
        env.step(action)
    np.testing.assert_array_equal(env.unwrapped.state, z)
    assert env.unwrapped.time == 0.0


@pytest.mark.parametrize("actions, match", [
    (np.zeros((2, 6), complex), r"actions must be real numbers.*complex"),
    (np.zeros((2, 6), object), r"actions must be real numbers.*object"),
    (np.zeros((2, 5)), r"actions must have shape \(2, 6\)"),
])
def test_vector_env_refuses_non_real_actions(actions, match):
    venv = QuadSMCVectorEnv(2, duration=0.05)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        venv.step(actions)
    assert np.all(venv.time == 0.0)


def test_real_actions_of_any_real_dtype_are_the_same_action():
    outs = []
    for a in (np.full(6, 0.5, np.float32), np.full(6, 0.5), [0.5] * 6):
        env = QuadSMCEnv(duration=0.05)
        env.reset(seed=0)
        outs.append(env.step(a)[0])
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_array_equal(outs[0], outs[2])
    env = QuadSMCEnv(duration=0.05)
    env.reset(seed=0)
    env.step(np.ones(6, np.int64))  # integers are real numbers


# ---- order of calls on the raw env -----------------------------------------------------------
def test_raw_env_refuses_step_before_reset():
    env = QuadSMCEnv(duration=0.05)
    with pytest.raises(ResetNeeded, match=r"reset\(\)"):
        env.step(ZERO)
    env.reset(seed=0)
    env.step(ZERO)


def test_raw_env_refuses_step_after_truncation_until_reset():
    env = QuadSMCEnv(duration=0.05)
    env.reset(seed=0)
    for _ in range(5):
        *_, terminated, truncated, info = env.step(ZERO)
    assert truncated and not terminated and info["time"] == pytest.approx(0.05)
    with pytest.raises(ResetNeeded, match=r"episode ended"):
        env.step(ZERO)
    assert env.time == pytest.approx(0.05)  # time does not keep growing
    env.reset(seed=0)
    assert env.time == 0.0
    env.step(ZERO)


def test_raw_env_refuses_step_after_termination_until_reset():
    env = QuadSMCEnv("paper-abrupt")
    env.reset(seed=0)
    for _ in range(1000):
        *_, terminated, truncated, _ = env.step(np.array([0, 0, 1, 0, 0, 0], np.float32))
        if terminated:
            break
    assert terminated and not truncated
    t = env.time
    with pytest.raises(ResetNeeded):
        env.step(ZERO)
    assert env.time == t
    env.reset()
    env.step(ZERO)


def test_residual_env_refuses_step_before_reset_and_after_the_end():
    env = make_residual_env(duration=0.02)
    with pytest.raises(ResetNeeded):
        env.step(ZERO)
    env.reset(seed=0)
    env.step(ZERO)
    assert env.step(ZERO)[3]
    with pytest.raises(ResetNeeded):
        env.step(ZERO)


# ---- time limits the Gymnasium way -----------------------------------------------------------
def _episode_length(env, limit=10_000) -> tuple[int, bool, bool]:
    env.reset(seed=0)
    for k in range(1, limit + 1):
        *_, terminated, truncated, _ = env.step(ZERO)
        if terminated or truncated:
            return k, terminated, truncated
    raise AssertionError("episode did not end")


def _flying(env_id=ENV_ID, **kw):
    """An env whose zero action hovers until its end (no disturbance, start on the reference
    of a hover scenario, wide limits)."""
    from quadsmc_gym.disturbances import zero

    sc = get_scenario("hover-nominal", disturbance=zero(), initial_noise=0.0,
                      initial_state=(0.0,) * 4 + (1.0, 0.0) + (0.0,) * 6)
    return gym.make(env_id, scenario=sc, **kw)


@pytest.mark.parametrize("kwargs, steps", [
    ({}, 2000), ({"control_dt": 0.02}, 1000), ({"duration": 5.0}, 500),
    ({"duration": 30.0}, 3000), ({"control_dt": 0.005, "sim_dt": 0.005}, 4000),
    ({"duration": 0.3, "control_dt": 0.1, "sim_dt": 0.01}, 3),
])
def test_spec_max_episode_steps_is_the_scenarios_number_of_steps(kwargs, steps):
    env = gym.make(ENV_ID, **kwargs)
    assert env.spec.max_episode_steps == steps
    assert env.unwrapped.max_episode_steps == steps
    assert gym.make(RES_ID, **kwargs).spec.max_episode_steps == steps
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    assert venv.spec.max_episode_steps == steps
    assert not any(isinstance(w, gym.wrappers.TimeLimit) for w in _stack(env))


def _stack(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


@pytest.mark.parametrize("kwargs, steps", [
    ({"duration": 0.3}, 30), ({"duration": 0.3, "control_dt": 0.02}, 15),
])
def test_episodes_truncate_at_their_own_number_of_steps(kwargs, steps):
    assert _episode_length(_flying(**kwargs)) == (steps, False, True)
    assert _episode_length(_flying(RES_ID, **kwargs)) == (steps, False, True)


def test_default_episode_is_2000_steps():
    assert _episode_length(_flying()) == (2000, False, True)


def test_time_aware_observation_works_and_counts_steps():
    env = TimeAwareObservation(gym.make(ENV_ID))
    assert env.max_timesteps == 2000
    assert env.observation_space.shape == (34,) and env.observation_space.high[-1] == 2000
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 0
    for k in range(1, 4):
        obs, *_ = env.step(ZERO)
        assert obs[-1] == k
    norm = TimeAwareObservation(_flying(duration=0.3, control_dt=0.02), normalize_time=True)
    assert norm.max_timesteps == 15
    obs, _ = norm.reset(seed=0)
    for _ in range(15):
        obs, _, terminated, truncated, info = norm.step(ZERO)
        # the normalised time feature is the env's time over its duration
        assert obs[-1] == pytest.approx(info["time"] / 0.3, rel=1e-6)
    assert truncated and not terminated and obs[-1] == pytest.approx(1.0)
    assert TimeAwareObservation(gym.make(RES_ID)).max_timesteps == 2000


@pytest.mark.parametrize("env_id", [ENV_ID, RES_ID])
def test_max_episode_steps_shorter_than_the_scenario(env_id):
    env = _flying(env_id, max_episode_steps=7)
    assert env.spec.max_episode_steps == 7
    assert _episode_length(env) == (7, False, True)
    assert TimeAwareObservation(env).max_timesteps == 7


@pytest.mark.parametrize("env_id", [ENV_ID, RES_ID])
def test_max_episode_steps_3000_on_a_scenario_that_lasts_30_s(env_id):
    env = _flying(env_id, duration=30.0, max_episode_steps=3000)
    assert env.spec.max_episode_steps == 3000
    assert _episode_length(env) == (3000, False, True)


def test_max_episode_steps_longer_than_the_scenario_ends_with_the_scenario():
    """Documented rule: an episode never outlasts its scenario's duration (gym.make's
    TimeLimit can only shorten it); pass ``duration`` for longer episodes."""
    env = _flying(duration=0.3, max_episode_steps=3000)
    assert _episode_length(env) == (30, False, True)


@pytest.mark.parametrize("kwargs", [
    {"max_episode_steps": 7}, {"max_episode_steps": 3000}, {},
    {"max_episode_steps": 4, "autoreset_mode": AutoresetMode.SAME_STEP},
    {"max_episode_steps": 4, "autoreset_mode": AutoresetMode.NEXT_STEP},
])
def test_vector_entry_point_time_limit_is_bit_identical_to_sync(kwargs):
    # random disturbances: each env draws from its own generator, so seeding is exercised too
    sc = get_scenario("heldout-random-sinusoid", duration=0.1)
    mode = kwargs.pop("autoreset_mode", None)
    vec_kw = {"vector_kwargs": {"autoreset_mode": mode}} if mode else {}
    sync = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", scenario=sc, **vec_kw,
                        **kwargs)
    native = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                          scenario=sc, **({"autoreset_mode": mode} if mode else {}), **kwargs)
    o1, _ = sync.reset(seed=5)
    o2, _ = native.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    n_trunc = 0
    for _ in range(25):
        a = rng.uniform(-0.2, 0.2, (3, 6)).astype(np.float32)
        r1, r2 = sync.step(a), native.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(r1[4]["time"], r2[4]["time"])
        n_trunc += int(np.sum(r1[3]))
    assert n_trunc > 0


def test_vector_env_max_episode_steps_must_be_a_positive_integer():
    with pytest.raises(ValueError, match=r"max_episode_steps must be an integer"):
        QuadSMCVectorEnv(2, max_episode_steps=2.5)
    with pytest.raises(ValueError, match=r"max_episode_steps must be an integer in \[1, inf\]"):
        QuadSMCVectorEnv(2, max_episode_steps=0)


def test_spec_round_trip_remakes_the_same_time_limit():
    env = gym.make(ENV_ID, control_dt=0.02)
    again = gym.make(env.spec)
    assert again.spec.max_episode_steps == 1000
    assert again.unwrapped.max_episode_steps == 1000


# ================================================================================================
# Loading a run for evaluation: whole or refused
# ================================================================================================

SHIPPED = ROOT / "results" / "models" / "ppo-resid-s0"
pytestmark = pytest.mark.skipif(not (SHIPPED / "vecnormalize.pkl").exists(),
                                reason="no shipped normalising run")


@pytest.fixture
def run(tmp_path) -> Path:
    """A copy of a shipped PPO run (it normalises its observations)."""
    dest = tmp_path / "models" / SHIPPED.name
    dest.mkdir(parents=True)
    for name in ("model.zip", "config.json", "vecnormalize.pkl"):
        shutil.copy2(SHIPPED / name, dest / name)
    return dest


def _refused(run: Path, name: str, match: str) -> RunFileError:
    with pytest.raises(RunFileError, match=match) as info:
        load_policy(run)
    assert info.value.path == run / name and str(run / name) in str(info.value)
    return info.value


def test_the_intact_copy_loads(run):
    assert load_policy(run).vecnormalize is not None


def test_missing_vecnormalize(run):
    (run / "vecnormalize.pkl").unlink()
    _refused(run, "vecnormalize.pkl", "normalisation statistics are missing.*normalize")


@pytest.mark.parametrize("size", [0, 1, 100])
def test_truncated_vecnormalize(run, size):
    p = run / "vecnormalize.pkl"
    p.write_bytes(p.read_bytes()[:size])
    _refused(run, "vecnormalize.pkl", "cut short|corrupt")


def test_garbage_vecnormalize(run):
    (run / "vecnormalize.pkl").write_bytes(b"not a pickle at all")
    _refused(run, "vecnormalize.pkl", "corrupt")


def test_vecnormalize_of_something_else(run):
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps({"mean": [0.0]}))
    _refused(run, "vecnormalize.pkl", "not a VecNormalize")


def test_vecnormalize_of_another_observation_size(run):
    import numpy as np

    vn = pickle.loads((run / "vecnormalize.pkl").read_bytes())
    vn.obs_rms.mean = np.zeros(33)
    vn.obs_rms.var = np.ones(33)
    vn.venv, vn.class_attributes, vn.returns = None, {}, None  # what __getstate__ drops
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(vn))
    _refused(run, "vecnormalize.pkl", r"shape \(33,\)")


def test_corrupt_config(run):
    p = run / "config.json"
    p.write_text(p.read_text()[:200])
    _refused(run, "config.json", "not valid JSON")


def test_config_without_args(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    del cfg["args"]
    p.write_text(json.dumps(cfg))
    _refused(run, "config.json", "'args'")


def test_config_with_an_unknown_algorithm(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    cfg["args"]["algo"] = "dqn"
    p.write_text(json.dumps(cfg))
    _refused(run, "config.json", "args.algo must be one of")


def test_config_with_a_bad_normalize(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    cfg["hyperparams"]["normalize"] = "maybe"
    p.write_text(json.dumps(cfg))
    _refused(run, "config.json", "hyperparams.normalize")


def test_missing_model(run):
    (run / "model.zip").unlink()
    _refused(run, "model.zip", "missing")


def test_truncated_model(run):
    p = run / "model.zip"
    p.write_bytes(p.read_bytes()[:1000])
    _refused(run, "model.zip", "not a zip archive")


def test_model_of_another_algorithm(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    cfg["args"]["algo"] = "sac"
    p.write_text(json.dumps(cfg))
    _refused(run, "model.zip", "holds a PPO policy, but the algorithm asked for is SAC")


def test_missing_run_folder(tmp_path):
    with pytest.raises(RunFileError, match="run folder is missing"):
        load_policy(tmp_path / "nowhere")


def test_evaluate_exits_non_zero_naming_the_file(run, tmp_path):
    (run / "vecnormalize.pkl").unlink()
    out = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--controllers", "learned",
                          "--scenarios", "paper-abrupt", "--models-dir", str(run.parent),
                          "--out-dir", str(tmp_path / "eval"), "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr
    assert str(run / "vecnormalize.pkl") in out.stderr and "missing" in out.stderr
    assert not (tmp_path / "eval" / "metrics.csv").exists()


# ================================================================================================
# Training: nothing shipped overwritten, runs loaded whole or refused, progress
# ================================================================================================

STEPS = 256


def _tiny_hyperparams(folder: Path) -> dict[str, Path]:
    """The shipped PPO / SAC hyperparameter files with tiny rollouts and buffers."""
    out = {}
    for algo in ("ppo", "sac"):
        table = yaml.safe_load((train.HYPERPARAMS_DIR / f"{algo}.yml").read_text())
        for env_id, block in table.items():
            if env_id == EVAL_SECTION:
                continue
            if algo == "ppo":
                block.update(n_steps=64, batch_size=64, n_epochs=1)
            else:
                block.update(buffer_size=2000, batch_size=32, learning_starts=64)
                if callback_kwargs(block, "ExpertWarmStart") is not None:
                    callback_kwargs(block, "ExpertWarmStart")["steps"] = 64
                remove_callback(block, "ActorDelay")
                remove_callback(block, "ActorAverage")
        path = folder / f"{algo}.yml"
        path.write_text(yaml.safe_dump(table))
        out[algo] = path
    return out


def _args(base: Path, hp: dict[str, Path], algo: str = "ppo", **kw) -> list[str]:
    argv = ["--algo", algo, "--seed", "0", "--timesteps", str(STEPS), "--n-envs", "1",
            "--checkpoint-freq", "128", "--eval-freq", "128", "--quiet",
            "--out-dir", str(base / "runs"), "--models-dir", str(base / "models"),
            "--hyperparams", str(hp[algo])]
    for key, value in kw.items():
        flag = "--" + key.replace("_", "-")
        argv += [flag] if value is True else [f"--no-{flag[2:]}"] if value is False else [flag, str(value)]
    return argv


def _snapshot(folder: Path) -> dict[str, str]:
    """Every file below ``folder`` -> its SHA-256 (to assert a refusal touched nothing)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One finished, checkpointed and published tiny run per algorithm (PPO residual with
    VecNormalize, SAC pure with a replay buffer)."""
    base = tmp_path_factory.mktemp("trained")
    hp = _tiny_hyperparams(base)
    train.main(_args(base, hp, "ppo", publish=True))
    train.main(_args(base, hp, "sac", residual=False, publish=True))
    return base, hp


@pytest.fixture
def work(trained, tmp_path):
    """A private copy of the trained runs (each test may damage its copy)."""
    base, hp = trained
    for name in ("runs", "models"):
        shutil.copytree(base / name, tmp_path / name)
    return tmp_path, hp


PPO_RUN = Path("runs") / "ppo-resid-s0"
SAC_RUN = Path("runs") / "sac-pure-s0"
CKPT = f"rl_model_{STEPS}_steps"


# ---- 1. nothing shipped is overwritten by accident ------------------------------------------
def _share_numba_cache(src: Path, clone: Path) -> None:
    """Give ``clone`` this checkout's numba cache: the ``*.nbi`` / ``*.nbc`` files of every
    ``__pycache__`` of the packages, and each cached source's modification time (numba keys
    its index on the source's stamp), so the clone's first import loads the compiled kernels
    instead of compiling them again (about a minute and a half of CPU on this machine).  The
    files land where numba writes its own cache, so ``git status`` still has to ignore them;
    a stale entry is only recompiled."""
    for cache in [*src.glob("quadsmc_gym/**/__pycache__"), *src.glob("baselines/**/__pycache__")]:
        dest = clone / cache.relative_to(src)
        for f in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dest / f.name)
        for source in cache.parent.glob("*.py"):
            st = source.stat()
            target = clone / source.relative_to(src)
            if target.is_file() and target.stat().st_size == st.st_size:
                os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_smoke_training_from_a_clean_clone_leaves_git_status_clean(tmp_path):
    """``python -m experiments.train`` from a fresh clone writes only below ``runs/`` (ignored);
    ``--publish`` onto the shipped run refuses without ``--overwrite`` and touches nothing."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs git and a git checkout")
    clone = tmp_path / "clone"
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    subprocess.run(git + ["clone", "--quiet", str(ROOT), str(clone)], check=True, timeout=300)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], check=True,
                          capture_output=True, text=True).stdout.strip()
    subprocess.run(git + ["-C", str(clone), "checkout", "--quiet", head], check=True)
    # the working tree's uncommitted edits of tracked files: the clone runs this code
    diff = subprocess.run(["git", "-C", str(ROOT), "diff", "HEAD", "--binary"], check=True,
                          capture_output=True).stdout
    if diff:
        subprocess.run(["git", "-C", str(clone), "apply", "-"], input=diff, check=True)
        subprocess.run(git + ["-C", str(clone), "commit", "--quiet", "-am", "wip"], check=True)
    assert subprocess.run(["git", "-C", str(clone), "status", "--porcelain"], check=True,
                          capture_output=True, text=True).stdout == ""
    _share_numba_cache(ROOT, clone)
    hp = _tiny_hyperparams(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    cmd = [sys.executable, "-m", "experiments.train", "--algo", "ppo", "--residual", "--seed",
           "0", "--timesteps", str(STEPS), "--n-envs", "1", "--checkpoint-freq", "128",
           "--eval-freq", "128", "--hyperparams", str(hp["ppo"])]
    out = subprocess.run(cmd, cwd=clone, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert (clone / PPO_RUN / "final_model.zip").is_file()
    # progress by default: a start line, lines with steps / elapsed / ETA, the written files
    assert "training ppo-resid-s0" in out.stderr
    assert f"{STEPS}/{STEPS} steps" in out.stderr and "ETA" in out.stderr
    assert f"wrote {PPO_RUN / 'final_model.zip'}" in out.stderr
    status = subprocess.run(["git", "-C", str(clone), "status", "--porcelain",
                             "--untracked-files=all"], check=True, capture_output=True,
                            text=True).stdout
    assert status == ""
    # an explicit --publish onto the shipped run, without --overwrite: refused before training
    shipped = clone / "results" / "models" / "ppo-resid-s0"
    assert (shipped / "model.zip").is_file()
    before = _snapshot(shipped)
    out = subprocess.run(cmd + ["--publish", "--out-dir", "runs2"], cwd=clone, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    assert str(shipped) in out.stderr and "--overwrite" in out.stderr
    assert not (clone / "runs2").exists()  # refused before a file was written
    assert _snapshot(shipped) == before
    assert subprocess.run(["git", "-C", str(clone), "status", "--porcelain",
                           "--untracked-files=all"], check=True, capture_output=True,
                          text=True).stdout == ""


def test_training_publishes_nothing_by_default(tmp_path, monkeypatch):
    """Without ``--publish`` only the run folder (below the cwd) is written."""
    monkeypatch.chdir(tmp_path)
    hp = _tiny_hyperparams(tmp_path)
    train.main(["--algo", "ppo", "--timesteps", "128", "--n-envs", "1", "--eval-freq", "64",
                "--checkpoint-freq", "64", "--quiet", "--hyperparams", "ppo.yml"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ppo.yml", "runs", "sac.yml"]
    assert (tmp_path / PPO_RUN / "final_model.zip").is_file()
    assert json.loads((tmp_path / PPO_RUN / "progress.json").read_text())["num_timesteps"] == 128
    assert hp["ppo"].parent == tmp_path


def test_publish_onto_a_published_run_needs_overwrite(work):
    base, hp = work
    dest = base / "models" / "ppo-resid-s0"
    before = _snapshot(dest)
    runs_before = _snapshot(base / "runs")
    with pytest.raises(FileExistsError, match="--overwrite") as err:
        train.main(_args(base, hp, "ppo", publish=True, run_name="ppo-resid-s0",
                         out_dir=base / "fresh"))
    assert str(dest) in str(err.value)
    assert _snapshot(dest) == before and _snapshot(base / "runs") == runs_before
    assert not (base / "fresh").exists()  # refused before training started
    # with --overwrite it is replaced (a new seed: another model)
    train.main(_args(base, hp, "ppo", publish=True, overwrite=True, out_dir=base / "fresh",
                     seed=1, run_name="ppo-resid-s0"))
    after = _snapshot(dest)
    assert set(after) == set(before) and after["model.zip"] != before["model.zip"]
    assert json.loads((dest / "config.json").read_text())["args"]["seed"] == 1


def test_a_fresh_run_does_not_delete_a_checkpointed_run_folder(work):
    base, hp = work
    before = _snapshot(base / PPO_RUN)
    with pytest.raises(FileExistsError, match="--resume") as err:
        train.main(_args(base, hp, "ppo"))
    assert str(base / PPO_RUN) in str(err.value) and "--overwrite" in str(err.value)
    assert _snapshot(base / PPO_RUN) == before


def test_cli_refusal_is_an_error_line_and_exit_code_2(work, capsys):
    base, hp = work
    assert train.cli(_args(base, hp, "ppo")) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m experiments.train: error:") and str(base / PPO_RUN) in err


# ---- 2. --resume: loaded whole or refused -----------------------------------------------------
def _resume(base, hp, algo="ppo", **kw):
    kw.setdefault("residual", algo == "ppo")
    return train.main(_args(base, hp, algo, resume=True, timesteps=STEPS + 128, **kw))


RUN_FILES = ["config.json", "progress.json", "checkpoints/latest.json", f"checkpoints/{CKPT}.zip",
             f"checkpoints/rl_model_vecnormalize_{STEPS}_steps.pkl"]


@pytest.mark.parametrize("damage, how", [(f, "corrupt") for f in RUN_FILES]
                         + [(f, "missing") for f in RUN_FILES if not f.endswith("latest.json")])
def test_resume_refuses_a_corrupt_or_missing_run_file(work, damage, how):
    base, hp = work
    path = base / PPO_RUN / damage
    names = path.name
    if how == "corrupt":
        path.write_bytes(path.read_bytes()[: max(len(path.read_bytes()) // 3, 1)] + b"\x00garbage")
    else:
        path.unlink()
    before = _snapshot(base / PPO_RUN)
    with pytest.raises(RunFileError, match=names) as err:
        _resume(base, hp)
    assert err.value.path.name == names
    assert _snapshot(base / PPO_RUN) == before  # refused before a file was touched


def test_resume_without_latest_json_uses_the_newest_complete_checkpoint(work):
    """A run killed before its first ``latest.json``: the newest checkpoint whose companion
    files all exist is used; with none complete, ``--resume`` is refused."""
    base, hp = work
    ckpt = base / PPO_RUN / "checkpoints"
    (ckpt / "latest.json").unlink()
    vn = ckpt / f"rl_model_vecnormalize_{STEPS}_steps.pkl"
    data = vn.read_bytes()
    vn.unlink()
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        _resume(base, hp)
    vn.write_bytes(data)
    assert _resume(base, hp)["resumes"] == [STEPS]


def test_resume_latest_json_with_a_non_integer_step_names_the_field(work):
    base, hp = work
    marker = base / PPO_RUN / "checkpoints" / "latest.json"
    marker.write_text('{"steps": "abc"}')
    with pytest.raises(RunFileError, match=r"latest\.json.*'steps'.*'abc'"):
        _resume(base, hp)
    marker.write_text('{"step": 256}')
    with pytest.raises(RunFileError, match=r"latest\.json.*'steps'"):
        _resume(base, hp)


def test_resume_refuses_a_progress_json_without_its_keys(work):
    base, hp = work
    (base / PPO_RUN / "progress.json").write_text('{"num_timesteps": 256}')
    with pytest.raises(RunFileError, match=r"progress\.json.*'resumes'"):
        _resume(base, hp)


def test_resume_with_another_algorithm_names_config_json_and_both(work):
    """``--algo sac`` on a PPO run folder: an error naming config.json and both algorithms
    (not SB3's ``'ActorCriticPolicy' object has no attribute 'actor'``)."""
    base, hp = work
    with pytest.raises(RunFileError, match=r"config\.json.*'ppo'.*'sac'"):
        _resume(base, hp, "sac", run_name="ppo-resid-s0", residual=True)


def test_resume_with_another_env_or_env_kwargs_or_normalisation_is_refused(work):
    base, hp = work
    with pytest.raises(RunFileError, match=r"config\.json.*QuadSMC-Residual-v0.*QuadSMC-v0"):
        _resume(base, hp, residual=False, run_name="ppo-resid-s0")
    with pytest.raises(RunFileError, match=r"config\.json.*env_kwargs"):
        _resume(base, hp, env_kwargs='{"scenario": "paper-abrupt"}')
    table = yaml.safe_load(hp["ppo"].read_text())
    table[train.RESIDUAL_ENV]["normalize"] = False
    other = base / "nonorm.yml"
    other.write_text(yaml.safe_dump(table))
    with pytest.raises(RunFileError, match=r"config\.json.*normalize"):
        _resume(base, dict(hp, ppo=other))


def test_resume_sac_refuses_a_missing_or_corrupt_replay_buffer(work):
    base, hp = work
    buf = base / SAC_RUN / "checkpoints" / f"rl_model_replay_buffer_{STEPS}_steps.pkl"
    data = buf.read_bytes()
    buf.unlink()
    with pytest.raises(RunFileError, match=buf.name):
        _resume(base, hp, "sac")
    buf.write_bytes(data[: len(data) // 2])
    with pytest.raises(RunFileError, match=buf.name):
        _resume(base, hp, "sac")


def test_resume_of_an_intact_run_continues(work):
    base, hp = work
    progress = _resume(base, hp)
    assert progress["resumes"] == [STEPS] and progress["num_timesteps"] == STEPS + 128


# ---- 2. --trained-agent: loaded whole or refused ----------------------------------------------
def _continue(base, hp, algo="ppo", parent="ppo-resid-s0", **kw):
    kw.setdefault("residual", algo == "ppo")
    return train.main(_args(base, hp, algo, trained_agent=base / "models" / parent,
                            run_name="cont", **kw))


def test_trained_agent_with_another_algorithm_names_config_json_and_both(work):
    base, hp = work
    with pytest.raises(RunFileError, match=r"config\.json.*'ppo'.*'sac'") as err:
        _continue(base, hp, "sac", residual=True)
    assert err.value.path == base / "models" / "ppo-resid-s0" / "config.json"
    assert not (base / "runs" / "cont").exists()


def test_a_ppo_model_zip_is_refused_as_sac(work):
    """Even with a config.json claiming SAC, the PPO zip itself is refused by name (the case
    ``'ActorCriticPolicy' object has no attribute 'actor'``)."""
    base, hp = work
    folder = base / "models" / "ppo-resid-s0"
    zip_path = folder / "model.zip"
    assert model_algo(zip_path) == "ppo" and model_algo(base / "models" / "sac-pure-s0" / "model.zip") == "sac"
    with pytest.raises(RunFileError, match=r"model\.zip.*PPO.*SAC"):
        load_sb3_model(zip_path, "sac")
    with pytest.raises(RunFileError, match=r"model\.zip.*PPO.*SAC"):
        check_model_algo(zip_path, "sac")
    cfg = json.loads((folder / "config.json").read_text())
    cfg["args"]["algo"] = "sac"
    cfg["hyperparams"].pop("normalize", None)
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(RunFileError, match=r"model\.zip.*PPO.*SAC"):
        _continue(base, hp, "sac", residual=True)


@pytest.mark.parametrize("name", ["config.json", "model.zip", "vecnormalize.pkl"])
@pytest.mark.parametrize("how", ["corrupt", "missing"])
def test_trained_agent_refuses_a_corrupt_or_missing_file(work, name, how):
    base, hp = work
    path = base / "models" / "ppo-resid-s0" / name
    if how == "corrupt":
        path.write_bytes(b"\x80\x04garbage" if name.endswith(".pkl") else b"{not json or zip")
    else:
        path.unlink()
    if how == "missing" and name != "vecnormalize.pkl":  # TrainArgs' own check names the field
        with pytest.raises(ValueError, match=rf"trained_agent.*{re.escape(name)}"):
            train.TrainArgs(trained_agent=str(path.parent))
    else:
        with pytest.raises(RunFileError, match=name.replace(".", r"\.")):
            _continue(base, hp)
    assert not (base / "runs" / "cont").exists()


def test_trained_agent_on_another_env_or_normalisation_is_refused(work):
    base, hp = work
    with pytest.raises(RunFileError, match=r"config\.json.*QuadSMC-Residual-v0.*QuadSMC-v0"):
        _continue(base, hp, residual=False)
    table = yaml.safe_load(hp["ppo"].read_text())
    table[train.RESIDUAL_ENV]["normalize"] = False
    other = base / "nonorm.yml"
    other.write_text(yaml.safe_dump(table))
    with pytest.raises(RunFileError, match=r"config\.json.*normalize"):
        _continue(base, dict(hp, ppo=other))


# ---- the safe loaders of baselines.runfiles ---------------------------------------------------
def test_runfile_loaders_name_the_file(work, tmp_path):
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    base, _ = work
    stats = base / "models" / "ppo-resid-s0" / "vecnormalize.pkl"
    pure = DummyVecEnv([lambda: gym.make("QuadSMC-v0")])
    with pytest.raises(RunFileError, match=r"vecnormalize\.pkl.*shape"):
        load_vecnormalize(stats, pure)  # residual stats (57 entries) on the pure env (obs 24)
    resid = DummyVecEnv([lambda: gym.make("QuadSMC-Residual-v0")])
    assert load_vecnormalize(stats, resid).obs_rms.mean.shape == resid.observation_space.shape
    not_vn = tmp_path / "list.pkl"
    import pickle

    not_vn.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(RunFileError, match=r"list\.pkl.*VecNormalize"):
        load_vecnormalize(not_vn)
    empty = tmp_path / "empty.pkl"
    empty.write_bytes(b"")
    with pytest.raises(RunFileError, match=r"empty\.pkl"):
        read_pickle(empty)
    text = tmp_path / "model.zip"
    text.write_text("hello")
    with pytest.raises(RunFileError, match=r"model\.zip.*not a zip"):
        read_model_data(text)
    import zipfile

    with zipfile.ZipFile(tmp_path / "other.zip", "w") as zf:
        zf.writestr("readme.txt", "x")
    with pytest.raises(RunFileError, match=r"other\.zip.*'data'"):
        load_sb3_model(tmp_path / "other.zip", "ppo")
    with pytest.raises(ValueError, match="algo"):
        load_sb3_model(text, "a2c")
    model = SAC("MlpPolicy", pure, buffer_size=10, device="cpu")
    with pytest.raises(RunFileError, match=r"list\.pkl.*ReplayBuffer"):
        load_replay_buffer(model, not_vn)


def test_hyperparameter_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(RunFileError, match=r"bad\.yml.*YAML"):
        train.load_hyperparams(train.TrainArgs(hyperparams=str(bad)))
    bad.write_text("Other-v0: {}\n")
    with pytest.raises(RunFileError, match=r"bad\.yml.*QuadSMC-Residual-v0"):
        train.load_hyperparams(train.TrainArgs(hyperparams=str(bad)))
    with pytest.raises(RunFileError, match=r"nowhere\.yml.*missing"):
        train.load_hyperparams(train.TrainArgs(hyperparams=str(tmp_path / "nowhere.yml")))


# ---- 6. progress ------------------------------------------------------------------------------
def test_training_prints_progress_unless_quiet(tmp_path, capsys):
    hp = _tiny_hyperparams(tmp_path)
    argv = [a for a in _args(tmp_path, hp, "ppo") if a != "--quiet"]
    train.main(argv + ["--timesteps", "192", "--eval-freq", "64", "--checkpoint-freq", "128"])
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert lines[0].startswith("training ppo-resid-s0: PPO on QuadSMC-Residual-v0, 192 steps")
    progress = [ln for ln in lines if ln.startswith("ppo-resid-s0: ")]
    # one line per evaluation (64, 128, 192) -- the one at 128 also a checkpoint
    assert [ln.split(" ")[1] for ln in progress] == ["64/192", "128/192", "192/192"]
    assert all("elapsed, ETA" in ln and "eval reward" in ln for ln in progress)
    assert "[eval+checkpoint]" in progress[1]
    assert any(ln.startswith("finished ppo-resid-s0: 192 steps") for ln in lines)
    assert f"wrote {tmp_path / PPO_RUN / 'final_model.zip'}" in lines
    assert captured.out == ""
    train.main(argv + ["--timesteps", "128", "--quiet", "--overwrite"])
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out == ""


def test_progress_line_eta_is_the_remaining_steps_at_this_process_rate():
    line = progress_line("r", 300, 1000, 100, 20.0, event="eval")
    # 200 steps in 20 s = 10 steps/s; 700 left -> 70 s
    assert line.startswith("r: 300/1000 steps (30%), 20.0s elapsed, ETA 1m10s, 10 steps/s [eval]")
    assert "ETA ?" in progress_line("r", 100, 1000, 100, 5.0)
    assert hms(3725) == "1h02m05s"


# ================================================================================================
# Sweeps: real signals, real workers, the per-trial lock, read-back errors
# ================================================================================================

LINUX = sys.platform.startswith("linux") and Path("/proc/self/stat").exists()
needs_proc = pytest.mark.skipif(not LINUX, reason="reads the process table from /proc")
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


# ---- helpers ---------------------------------------------------------------------------------
def _stat(pid: int) -> tuple[str, int, int] | None:
    """``(state, ppid, starttime)`` of ``pid`` from ``/proc``, ``None`` if there is no such
    process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1]), int(fields[19])


def _alive(pid: int, starttime: int) -> bool:
    """The process ``pid`` started at ``starttime`` exists and is not a zombie."""
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X") and st[2] == starttime


def _descendants(root: int) -> dict[int, int]:
    """``{pid: starttime}`` of every live descendant of ``root``."""
    children: dict[int, list[int]] = {}
    starts = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and st[0] not in ("Z", "X"):
                children.setdefault(st[1], []).append(int(entry.name))
                starts[int(entry.name)] = st[2]
    out, todo = {}, [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out[c] = starts[c]
            todo.append(c)
    return out


def _wait(pred, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.time() + timeout
    while not pred():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep exited ({proc.returncode}) before {what}: "
                                 f"{proc.stderr.read().decode()[-3000:]}")
        assert time.time() < deadline, f"timeout ({timeout} s) waiting for {what}"
        time.sleep(0.05)


def _tiny_ppo(tmp_path: Path) -> str:
    table = yaml.safe_load((train.HYPERPARAMS_DIR / "ppo.yml").read_text())
    for block in table.values():
        block.update(n_envs=1, n_steps=64, batch_size=64, n_epochs=1)
    path = tmp_path / "tiny-ppo.yml"
    path.write_text(yaml.safe_dump(table))
    return str(path)


def _config(tmp_path: Path, seeds=(0,), timesteps=100_000, env_kwargs=None) -> str:
    spec = {"name": "faults", "train": {"checkpoint_freq": 128, "eval_freq": 100_000},
            "evaluate": {"scenarios": ["paper-abrupt"], "episodes": 1},
            "resources": {"max_retries": 0},
            "grid": {"algo": "ppo", "residual": True, "seed": list(seeds),
                     "timesteps": timesteps, "hyperparams": _tiny_ppo(tmp_path),
                     "env_kwargs": env_kwargs or {"duration": 1.0}}}
    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump(spec))
    return str(path)


def _start(cfg: str, out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "experiments.sweep", cfg, "--out", str(out), *extra]
    return subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)


def _holder_pid(out: Path, trial: sweep.Trial) -> int | None:
    """The pid recorded in the trial's lock file while a process trains it."""
    holder = sweep.lock_holder(out, trial)
    return holder.get("pid") if holder else None


def _wait_unlocked(out: Path, trial: sweep.Trial, timeout: float = 20.0) -> None:
    """The lock goes with the last open handle of its holder; say who keeps it if it stays."""
    deadline = time.time() + timeout
    while (holder := sweep.lock_holder(out, trial)) is not None:
        if time.time() > deadline:
            pid = holder.get("pid")
            st = _stat(pid) if pid else None
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()[:200] if st else b""
            raise AssertionError(f"lock still held after {timeout} s: {holder}, {st}, {cmd!r}")
        time.sleep(0.05)


def _kill_tree(proc: subprocess.Popen, procs: dict[int, int]) -> None:
    """Test cleanup: whatever the assertions said, leave nothing running."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)
    for pid, start in procs.items():
        if _alive(pid, start):
            os.kill(pid, signal.SIGKILL)


# ---- the death of the sweep --------------------------------------------------------------------
@needs_proc
def test_sigkilled_sweep_leaves_no_worker_and_a_rerun_resumes(tmp_path):
    """SIGKILL the sweep (its process only) while two workers train: the workers die with it,
    their locks are free, and a rerun resumes both trials from their checkpoints."""
    total = 1024
    cfg = _config(tmp_path, seeds=(0, 1), timesteps=total)
    trials = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--max-parallel", "2")
    procs: dict[int, int] = {}
    try:
        markers = [out / t.trial_id / "train" / "checkpoints" / "latest.json" for t in trials]
        _wait(lambda: all(m.exists() for m in markers), 150, "a checkpoint of both trials", proc)
        workers = [_holder_pid(out, t) for t in trials]
        procs = _descendants(proc.pid)
        assert all(w in procs for w in workers), (workers, procs)  # the sweep's own children
        killed_at = [json.loads(m.read_text())["steps"] for m in markers]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        _wait(lambda: not any(_alive(p, s) for p, s in procs.items()), 20,
              "every process of the killed sweep to end")
    finally:
        _kill_tree(proc, procs)
    for t in trials:
        _wait_unlocked(out, t)  # released by the kernel with its holder
        assert sweep.trial_state(out, t) == "resume"
    result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=2))
    assert result["states"] == {t.trial_id: "resume" for t in trials}
    assert result["failed"] == [] and result["running_elsewhere"] == {}
    for t, k in zip(trials, killed_at, strict=True):
        done = json.loads((out / t.trial_id / "done.json").read_text())
        assert done["state_at_start"] == "resume" and done["num_timesteps"] == total
        assert done["resumes"][0] >= k > 0  # continued from the checkpoint, not from 0


@needs_proc
@pytest.mark.parametrize("signame, to_group", [("SIGTERM", False), ("SIGINT", True)])
def test_terminated_sweep_stops_its_workers_and_exits_nonzero(tmp_path, signame, to_group):
    """SIGTERM to the sweep, or Ctrl-C (SIGINT to the whole foreground group): the sweep stops
    its workers, says so, and exits with 128 + signal."""
    signum = getattr(signal, signame)
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--max-parallel", "1")
    procs: dict[int, int] = {}
    try:
        _wait(lambda: _holder_pid(out, trial) is not None, 120, "the worker to take the lock",
              proc)
        worker = _holder_pid(out, trial)
        procs = _descendants(proc.pid)
        assert worker in procs
        if to_group:
            os.killpg(proc.pid, signum)
        else:
            os.kill(proc.pid, signum)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 128 + signum, err.decode()[-2000:]
        assert f"stopped by {signame}" in err.decode() and trial.trial_id in err.decode()
        _wait(lambda: not any(_alive(p, s) for p, s in procs.items()), 10,
              "every process of the stopped sweep to end")
    finally:
        _kill_tree(proc, procs)
    _wait_unlocked(out, trial)
    assert not (out / trial.trial_id / "done.json").exists()


@needs_proc
def test_second_sweep_on_the_same_folder_leaves_a_running_trial_alone(tmp_path):
    """While a sweep trains a trial, a second sweep (and a direct run_trial) on the same folder
    report it as running elsewhere -- not failed -- and touch none of its files."""
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--max-parallel", "1")
    procs: dict[int, int] = {}
    try:
        _wait(lambda: _holder_pid(out, trial) is not None, 120, "the worker to take the lock",
              proc)
        worker = _holder_pid(out, trial)
        procs = _descendants(proc.pid)
        tdir = out / trial.trial_id
        (tdir / "trial.json").exists() or _wait(lambda: (tdir / "trial.json").exists(), 30,
                                                "trial.json", proc)
        record_before = (tdir / "trial.json").read_bytes()
        # the worker side of the lock: race-free, whatever the caller checked before
        res = sweep.run_trial(trial, str(out))
        assert res["running_elsewhere"] and res["holder"]["pid"] == worker
        # a whole second sweep in this process
        result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=1))
        assert result["states"] == {trial.trial_id: "running"}
        assert result["failed"] == [] and result["failures"] == {}
        assert result["running_elsewhere"][trial.trial_id]["pid"] == worker
        # and a second sweep process: exit 0, says why it did nothing
        second = subprocess.run([sys.executable, "-m", "experiments.sweep", cfg, "--out",
                                 str(out)], cwd=ROOT, env=ENV, capture_output=True, text=True,
                                timeout=120)
        assert second.returncode == 0, second.stderr[-2000:]
        assert f"{trial.trial_id}: running elsewhere (pid {worker}" in second.stdout
        assert _alive(worker, procs[worker])  # the first sweep's worker trains on
        assert (tdir / "trial.json").read_bytes() == record_before
        assert not (tdir / "done.json").exists()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            proc.wait(60)
        _kill_tree(proc, procs)


def test_trial_lock_is_released_when_its_holder_is_killed(tmp_path):
    trial = sweep.expand({"grid": {"algo": "ppo", "seed": 0}}).trials[0]
    code = ("import sys, time; from experiments.sweep import TrialLock; "
            "lock = TrialLock(sys.argv[1]); assert lock.acquire(); lock.write_holder(); "
            "print('locked', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / trial.trial_id)],
                              cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert sweep.lock_holder(tmp_path, trial)["pid"] == holder.pid
        mine = sweep.TrialLock(tmp_path / trial.trial_id)
        assert not mine.acquire()
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        assert sweep.lock_holder(tmp_path, trial) is None
        assert mine.acquire()
        with pytest.raises(RuntimeError, match="already held"):
            mine.acquire()
        mine.release()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(10)


@needs_proc
@pytest.mark.parametrize("how", ["_die_with_parent", "_watch_parent"])
def test_worker_dies_with_its_parent(tmp_path, how):
    """The two mechanisms that tie a worker to the sweep: prctl's death signal (Linux) and the
    getppid watchdog (the fallback elsewhere).  The parent is SIGKILLed; the child must end."""
    child = (f"import os, time; from experiments import sweep; "
             f"r = sweep.{how}(os.getppid()); print(os.getpid(), flush=True); "
             f"assert '{how}' != '_die_with_parent' or r == 'pdeathsig', r; time.sleep(120)")
    parent = ("import subprocess, sys, time; "
              "p = subprocess.Popen([sys.executable, '-c', sys.argv[1]]); time.sleep(120)")
    proc = subprocess.Popen([sys.executable, "-c", parent, child], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, text=True)
    pid = None
    try:
        pid = int(proc.stdout.readline())
        st = _stat(pid)
        assert st is not None and st[1] == proc.pid
        proc.kill()
        proc.wait(10)
        _wait(lambda: not _alive(pid, st[2]), 10, "the orphaned child to end")
    finally:
        if proc.poll() is None:
            proc.kill()
        if pid is not None and _stat(pid) is not None and _stat(pid)[0] != "Z":
            os.kill(pid, signal.SIGKILL)


@needs_proc
@pytest.mark.parametrize("signame", ["SIGKILL", "SIGTERM"])
def test_ray_driver_killed_leaves_no_worker(tmp_path, signame):
    """SIGKILL or SIGTERM of a sweep driving its own local Ray instance: the task's worker (the
    lock holder) and every process Ray started for the driver end; SIGTERM exits 143."""
    pytest.importorskip("ray")
    signum = getattr(signal, signame)
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--backend", "ray", "--num-cpus", "1")
    procs: dict[int, int] = {}
    try:
        _wait(lambda: _holder_pid(out, trial) is not None, 150,
              "the Ray worker to take the lock", proc)
        worker = _holder_pid(out, trial)
        procs = _descendants(proc.pid)
        assert worker in procs  # a Ray worker process under the driver's raylet
        os.kill(proc.pid, signum)
        _, err = proc.communicate(timeout=60)
        if signum != signal.SIGKILL:
            assert proc.returncode == 128 + signum, err.decode()[-2000:]
            assert f"stopped by {signame}" in err.decode()
        _wait(lambda: not _alive(worker, procs[worker]), 40, "the Ray worker to end")
        _wait(lambda: not any(_alive(p, s) for p, s in procs.items()), 40,
              "every Ray process of the killed driver to end")
    finally:
        _kill_tree(proc, procs)
    _wait_unlocked(out, trial)


# ---- failures name the trial's parameters ------------------------------------------------------
def test_failed_trial_is_reported_with_its_parameters(tmp_path, capsys):
    cfg = _config(tmp_path, seeds=(3,), timesteps=256,
                  env_kwargs={"duration": 1.0, "scenario": "no-such-scenario"})
    (trial,) = sweep.load(cfg).trials
    with pytest.raises(sweep.SweepFailed) as info:
        sweep.main(sweep.SweepArgs(config=cfg, out=str(tmp_path / "out"), max_parallel=1))
    msg = str(info.value)
    for part in (trial.trial_id, "algo=ppo", "residual=true", "seed=3", "timesteps=256",
                 "scenario=no-such-scenario", "duration=1.0", "no-such-scenario"):
        assert part in msg, (part, msg)
    summary = info.value.summary
    assert summary["failed"] == [trial.trial_id]
    assert summary["failures"][trial.trial_id]["params"] == sweep.trial_params(trial)
    assert summary["failures"][trial.trial_id]["params"]["scenario"] == "no-such-scenario"
    assert "no-such-scenario" in summary["failures"][trial.trial_id]["error"]
    log = capsys.readouterr().out
    assert f"FAILED {trial.trial_id} (algo=ppo residual=true seed=3" in log


# ---- read-back errors name the file ------------------------------------------------------------
def _one_trial(tmp_path: Path) -> tuple[str, sweep.Trial, Path]:
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    (out / trial.trial_id / "train").mkdir(parents=True)
    return cfg, trial, out


@pytest.mark.parametrize("content, problem", [
    ("{not json", "not valid JSON"),
    ('["a list"]', "must be a JSON object"),
    ('{"trial_id": "x"}', "lacks the key(s) 'evaluate'"),
])
def test_corrupt_done_json_names_the_file(tmp_path, content, problem):
    cfg, trial, out = _one_trial(tmp_path)
    path = out / trial.trial_id / "done.json"
    path.write_text(content)
    with pytest.raises(RunFileError, match="delete it") as info:
        sweep.trial_state(out, trial)
    assert str(path) in str(info.value) and problem in str(info.value)
    assert info.value.path == path
    with pytest.raises(RunFileError, match=str(path)):  # the sweep refuses up front
        sweep.main(sweep.SweepArgs(config=cfg, out=str(out), dry_run=True))


def test_corrupt_progress_json_names_the_file(tmp_path):
    _, trial, out = _one_trial(tmp_path)
    path = out / trial.trial_id / "train" / "progress.json"
    path.write_text('{"finished": tr')
    with pytest.raises(RunFileError, match="not valid JSON") as info:
        sweep.trial_state(out, trial)
    assert info.value.path == path and str(path) in str(info.value)


@pytest.mark.parametrize("content, problem", [
    ("{cut sh", "not valid JSON"),
    ('{"trial_id": "x"}', "lacks the key(s) 'config'"),
    ('{"config": {"algo": "sac"}}', "describes another config"),
])
def test_corrupt_trial_json_names_the_file(tmp_path, content, problem):
    _, trial, out = _one_trial(tmp_path)
    path = out / trial.trial_id / "trial.json"
    path.write_text(content)
    with pytest.raises(RunFileError) as info:
        sweep.run_trial(trial, str(out))
    assert str(path) in str(info.value) and problem in str(info.value)
    assert sweep.lock_holder(out, trial) is None  # released on the error


@pytest.mark.parametrize("content, problem", [
    ("grid: [unclosed", "not valid YAML"),
    ("- just\n- a list\n", "must be a YAML mapping"),
    ("grid: {algo: a2c}\n", "TrainArgs.algo must be one of"),
    ("grid: {seed: 0}\nevaluate: {scenarios: [nope]}\n", "nope"),
    ("grid: {seed: 0, lr: 1}\n", "unknown keys ['lr']"),
    ("nmae: x\ngrid: {seed: 0}\n", "unknown keys ['nmae']"),
])
def test_bad_sweep_file_names_the_file_and_the_field(tmp_path, content, problem):
    path = tmp_path / "bad.yaml"
    path.write_text(content)
    with pytest.raises(RunFileError) as info:
        sweep.load(path)
    assert info.value.path == path and str(path) in str(info.value)
    assert problem in str(info.value)
    assert isinstance(info.value, ValueError)


def test_missing_sweep_file_names_the_file(tmp_path):
    with pytest.raises(RunFileError, match=r"nothere\.yaml: sweep file is missing"):
        sweep.main(sweep.SweepArgs(config=str(tmp_path / "nothere.yaml")))


# ---- relative paths are taken from the working directory ---------------------------------------
def test_relative_paths_resolve_against_the_working_directory(tmp_path, monkeypatch):
    cfg = Path(_config(tmp_path))
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    (elsewhere / "sw.yaml").write_text(cfg.read_text())
    monkeypatch.chdir(elsewhere)
    assert sweep.load("sw.yaml").source == str(elsewhere / "sw.yaml")
    res = sweep.main(sweep.SweepArgs(config="sw.yaml", out="o", dry_run=True))
    assert res["out"] == elsewhere / "o"
    res = sweep.main(sweep.SweepArgs(config="sw.yaml", dry_run=True))  # the file's default out
    assert res["out"] == elsewhere / "runs" / "sweeps" / "faults"
    # the command line, from a folder that is not the repository
    run = subprocess.run([sys.executable, "-m", "experiments.sweep", "sw.yaml", "--out", "o2",
                          "--dry-run"], cwd=elsewhere, env=ENV, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"in {elsewhere / 'o2'} " in run.stdout
    assert not (ROOT / "sw.yaml").exists() and not (ROOT / "o2").exists()
    # no argument: the shipped benchmark sweep, wherever the command runs
    assert sweep.load().source == str(ROOT / "experiments" / "sweeps" / "benchmark.yaml")
