"""Model mismatch, domain randomisation, observation noise and input delay (beyond the paper).

Each option at its neutral value must leave the env bit for bit as without it (and draw
nothing from the generator); at a non-zero value it must change what it claims to change and
be reproducible from the seed.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import quadsmc_gym  # noqa: F401
from quadsmc_gym import REFERENCE
from quadsmc_gym._layout import C_PARAMS, P_INERTIA, P_KFA, P_KFD, P_MASS
from quadsmc_gym.randomization import check_randomize, sample_params
from quadsmc_gym.vector import QuadSMCVectorEnv

SCEN = "paper-abrupt-reference"


def rollout(env, seed, steps=60, options=None):
    obs, info = env.reset(seed=seed, options=options)
    rng = np.random.default_rng(123)
    obs_l, rew_l, st_l = [obs], [], [info["state"]]
    for _ in range(steps):
        a = rng.uniform(-0.2, 0.2, env.action_space.shape).astype(np.float32)
        obs, r, te, tr, info = env.step(a)
        obs_l.append(obs)
        rew_l.append(r)
        st_l.append(info["state"])
        if te or tr:
            break
    return np.array(obs_l), np.array(rew_l), np.array(st_l)


def assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y, equal_nan=True)


def random_scenario():
    """A scenario that draws its disturbance from the generator at each reset."""
    return "heldout-random-sinusoid"


# ---------------------------------------------------------------------------------------------
# Neutral values are the plain env exactly
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", [dict(randomize=None), dict(randomize={}),
                                    dict(randomize={"mass": 0, "inertia": 0.0, "drag": 0}),
                                    dict(obs_noise_std=0.0), dict(input_delay=0),
                                    dict(obs_noise_std=np.zeros(33), input_delay=0,
                                         randomize={"mass": 0.0})])
@pytest.mark.parametrize("scenario", [SCEN, "random"])
def test_neutral_options_equal_the_plain_env(kwargs, scenario):
    scenario = random_scenario() if scenario == "random" else scenario
    plain = gym.make("QuadSMC-v0", scenario=scenario)
    other = gym.make("QuadSMC-v0", scenario=scenario, **kwargs)
    for seed in (0, 7):  # two episodes: the generator streams stay aligned
        assert_same(rollout(plain, seed), rollout(other, seed))


def test_reset_params_option_equal_to_the_nominal_is_the_plain_env():
    plain = gym.make("QuadSMC-v0", scenario=SCEN)
    other = gym.make("QuadSMC-v0", scenario=SCEN)
    assert_same(rollout(plain, 3), rollout(other, 3, options={"params": REFERENCE}))


# ---------------------------------------------------------------------------------------------
# Model mismatch and randomisation
# ---------------------------------------------------------------------------------------------
def test_reset_params_sets_the_plant_for_one_episode():
    env = gym.make("QuadSMC-v0", scenario=SCEN)
    heavy = dataclasses.replace(REFERENCE, mass=0.6)
    env.reset(seed=0, options={"params": heavy})
    assert env.unwrapped.plant_params is heavy
    assert env.unwrapped.sim.cfg[0, C_PARAMS + P_MASS] == 0.6
    assert env.unwrapped.physical_to_action(np.array([0, 0, REFERENCE.hover_thrust, 0, 0, 0]))[2] == 0
    heavy_run = rollout(env, 0, options={"params": heavy})
    plain_run = rollout(env, 0)  # the next plain reset restores the nominal plant
    assert env.unwrapped.plant_params is REFERENCE
    assert not np.array_equal(heavy_run[2], plain_run[2])
    # the heavier plant falls: z'' = (u_z - M g)/M smaller with the nominal hover thrust
    assert heavy_run[2][-1, 4] < plain_run[2][-1, 4]
    with pytest.raises(ValueError, match="QuadParams"):
        env.reset(options={"params": "reference"})


def test_randomize_draws_within_the_widths_from_np_random():
    widths = {"mass": 0.1, "inertia": 0.2, "drag": 0.5}
    env = gym.make("QuadSMC-v0", scenario=SCEN, randomize=widths)
    seen = []
    for seed in range(20):
        env.reset(seed=seed)
        p = env.unwrapped.plant_params
        row = env.unwrapped.sim.cfg[0, C_PARAMS:]
        assert row[P_MASS] == p.mass and tuple(row[P_INERTIA:P_INERTIA + 3]) == p.inertia
        assert tuple(row[P_KFD:P_KFD + 3]) == p.k_fd and tuple(row[P_KFA:P_KFA + 3]) == p.k_fa
        assert abs(p.mass / REFERENCE.mass - 1) <= 0.1
        assert np.all(np.abs(np.array(p.inertia) / REFERENCE.inertia - 1) <= 0.2)
        assert np.all(np.abs(np.array(p.k_fd + p.k_fa) / np.array(REFERENCE.k_fd + REFERENCE.k_fa) - 1) <= 0.5)
        seen.append(p.mass)
    assert len(set(seen)) == 20
    # same seed, same plant; the generator is the env's
    env.reset(seed=4)
    a = env.unwrapped.plant_params
    env.reset(seed=4)
    assert env.unwrapped.plant_params == a
    assert a == sample_params(REFERENCE, check_randomize(widths), gym.utils.seeding.np_random(4)[0])


@pytest.mark.parametrize("bad", [{"mas": 0.1}, {"mass": 1.0}, {"mass": -0.1},
                                 {"drag": float("nan")}, {"inertia": "x"}, [0.1]])
def test_bad_randomize_raises_naming_the_field(bad):
    with pytest.raises(ValueError, match="randomize"):
        gym.make("QuadSMC-v0", scenario=SCEN, randomize=bad)


def test_vector_env_randomizes_like_single_envs():
    widths = {"mass": 0.1, "drag": 0.5}
    vec = QuadSMCVectorEnv(3, SCEN, randomize=widths)
    vec.reset(seed=10)
    for i in range(3):
        e = gym.make("QuadSMC-v0", scenario=SCEN, randomize=widths)
        e.reset(seed=10 + i)
        assert vec.sim.plant_params[i] == e.unwrapped.plant_params
    heavy = dataclasses.replace(REFERENCE, mass=0.6)
    vec.reset(seed=0, options={"params": [heavy, REFERENCE, heavy]})
    assert [p.mass for p in vec.sim.plant_params] == [0.6, REFERENCE.mass, 0.6]


def test_rotor_mode_plant_lift_factor_follows_the_params():
    env = gym.make("QuadSMC-v0", scenario=SCEN, action_mode="rotor")
    weak = dataclasses.replace(REFERENCE, lift_factor=0.9 * REFERENCE.lift_factor)
    env.reset(seed=0, options={"params": weak})
    from quadsmc_gym._layout import C_LIFT
    assert env.unwrapped.sim.cfg[0, C_LIFT] == weak.lift_factor
    with pytest.raises(ValueError, match="lift_factor"):
        env.reset(options={"params": quadsmc_gym.PAPER})


# ---------------------------------------------------------------------------------------------
# Observation noise and input delay
# ---------------------------------------------------------------------------------------------
def test_observation_noise_is_seeded_and_leaves_info_true():
    env = gym.make("QuadSMC-v0", scenario=SCEN, obs_noise_std=0.01)
    plain = gym.make("QuadSMC-v0", scenario=SCEN)
    a, b, p = rollout(env, 5), rollout(env, 5), rollout(plain, 5)
    assert_same(a, b)  # same seed, same noisy trajectory
    assert not np.array_equal(a[0], p[0])
    # the plant does not see the noise (open loop actions): true states are the plain ones
    assert np.array_equal(a[2], p[2])
    diff = (a[0] - p[0]).ravel()
    assert 0.007 < diff.std() < 0.013 and abs(diff.mean()) < 0.002
    assert np.all(np.abs(a[0]) <= env.observation_space.high)
    c = rollout(env, 6)
    assert not np.array_equal(a[0][1:3], c[0][1:3])


def test_observation_noise_per_component():
    std = np.zeros(33)
    std[0] = 0.1
    env = gym.make("QuadSMC-v0", scenario=SCEN, obs_noise_std=std)
    plain = gym.make("QuadSMC-v0", scenario=SCEN)
    a, p = rollout(env, 1), rollout(plain, 1)
    assert np.array_equal(a[0][:, 1:], p[0][:, 1:]) and not np.array_equal(a[0][:, 0], p[0][:, 0])
    for bad in (-0.1, np.ones(5), float("inf")):
        with pytest.raises(ValueError, match="obs_noise_std"):
            gym.make("QuadSMC-v0", scenario=SCEN, obs_noise_std=bad)


@pytest.mark.parametrize("mode", ["virtual", "rotor"])
def test_input_delay_applies_the_previous_action(mode):
    delayed = gym.make("QuadSMC-v0", scenario=SCEN, input_delay=1, action_mode=mode)
    plain = gym.make("QuadSMC-v0", scenario=SCEN, action_mode=mode)
    delayed.reset(seed=0)
    plain.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.3, 0.3, (20,) + plain.action_space.shape).astype(np.float32)
    hover = delayed.unwrapped.physical_to_action(quadsmc_gym.env.hover_input(plain.unwrapped.sim))
    applied = [hover] + list(acts[:-1])  # the initial hover action is float64
    for a_new, a_old in zip(acts, applied, strict=True):
        o1, r1, _, _, i1 = delayed.step(a_new)
        o2, r2, _, _, i2 = plain.step(a_old)
        assert np.array_equal(o1, o2) and r1 == r2
        assert np.array_equal(i1["input"], i2["input"])
    with pytest.raises(ValueError, match="NaN"):
        delayed.step(np.full(plain.action_space.shape, np.nan, np.float32))
    for bad in (2, -1, True, 0.5):
        with pytest.raises(ValueError, match="input_delay"):
            gym.make("QuadSMC-v0", scenario=SCEN, input_delay=bad)


# ---------------------------------------------------------------------------------------------
# The vector env: the same options, per env, bit for bit as the sync vector env
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["next_step", "same_step"])
@pytest.mark.parametrize("kwargs", [
    dict(obs_noise_std=0.01, input_delay=1, randomize={"mass": 0.1, "drag": 0.5}),
    dict(obs_noise_std=0.02, action_mode="rotor", scenario=SCEN, input_delay=1)])
def test_vector_options_equal_sync_vector_env(mode, kwargs):
    from gymnasium.vector import AutoresetMode
    from test_vector import N, actions, assert_same, make_native, make_sync

    mode = AutoresetMode.NEXT_STEP if mode == "next_step" else AutoresetMode.SAME_STEP
    kw = {"scenario": "heldout-random-sinusoid", "duration": 0.3, **kwargs}
    native = make_native(autoreset_mode=mode, **kw)
    sync = make_sync(autoreset_mode=mode, **kw)
    assert_same(native.reset(seed=3), sync.reset(seed=3))
    rng = np.random.default_rng(0)
    ended = 0
    n_act = native.single_action_space.shape[0]
    for _ in range(70):
        a = actions(rng)[:, :n_act]
        out_native, out_sync = native.step(a), sync.step(a)
        assert_same(out_native, out_sync)
        ended += int(np.sum(out_native[2] | out_native[3]))
    assert ended >= N  # autoresets happened
    with pytest.raises(ValueError, match="NaN"):
        native.step(np.full((N, n_act), np.nan, np.float32))
