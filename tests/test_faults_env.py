"""Bad input to the env and its components: every case raises ``ValueError`` (or, for the
order of calls, Gymnasium's ``ResetNeeded``) naming the field or option and what it expects;
nothing is silently converted, rounded or ignored.  Also the time limits: ``spec``,
``TimeAwareObservation`` and ``max_episode_steps`` the Gymnasium way."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import TimeAwareObservation

import quadsmc_gym  # noqa: F401
from quadsmc_gym import ActionBounds, Limits, QuadParams, RewardConfig, get_scenario
from quadsmc_gym.env import QuadSMCEnv
from quadsmc_gym.vector import QuadSMCVectorEnv
from quadsmc_gym.wrappers import make_residual_env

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
