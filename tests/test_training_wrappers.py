"""The pure-RL training wrappers: TrackingReward and EarlyTermination (quadsmc_gym.wrappers)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import quadsmc_gym  # noqa: F401
from quadsmc_gym.disturbances import zero
from quadsmc_gym.wrappers import EarlyTermination, TrackingReward

ENV_ID = "QuadSMC-v0"
_A = np.array([0.05, -0.1, 0.2, 0.01, -0.02, 0.03], np.float32)


def _z0(z: float = 0.0) -> np.ndarray:
    s = np.zeros(12)
    s[4] = z
    return s


def test_tracking_reward_is_the_documented_formula():
    scale = np.array([0.5, 0.5, 1.0, 2.0, 2.0, 1.0])
    env = TrackingReward(gym.make(ENV_ID, scenario="paper-nominal"), error_scale=scale,
                         rate_weight=0.3, floor=-5.0, termination_penalty=7.0)
    env.reset(seed=0)
    for _ in range(20):
        _, r, terminated, _, info = env.step(_A)
        e = info["error"] / scale
        rate = info["state"][1::2] - info["reference_velocity"]
        want = max(-5.0, 1.0 - np.sum(e ** 2) - 0.3 * np.sum(rate ** 2)) - (7.0 if terminated else 0)
        assert r == pytest.approx(want, rel=1e-12, abs=1e-12)
    # the rate term is really there: without it the same step earns more
    plain = TrackingReward(gym.make(ENV_ID, scenario="paper-nominal"), error_scale=scale,
                           floor=-5.0, termination_penalty=7.0)
    plain.reset(seed=0)
    env.reset(seed=0)
    assert plain.step(_A)[1] > env.step(_A)[1]


def test_tracking_reward_floor_and_termination_penalty():
    # full thrust from hover with no disturbance: z error reaches the 10 m limit at t = 1.43 s
    env = TrackingReward(gym.make(ENV_ID, scenario="paper-abrupt-reference"), error_scale=2.0,
                         floor=-2.0, termination_penalty=40.0)
    env.reset(seed=0, options={"disturbance": zero(), "state": _z0(0.5)})
    rewards, terminated = [], False
    while not terminated:
        _, r, terminated, truncated, info = env.step(np.array([0, 0, 1, 0, 0, 0], np.float32))
        assert not truncated
        rewards.append(r)
    assert info["termination_reason"] == "position error limit exceeded"
    assert rewards[-1] == -2.0 - 40.0  # floor (huge error) minus the penalty
    assert max(rewards) <= 1.0 and min(rewards[:-1]) >= -2.0
    assert rewards[0] > 0.5 and rewards[100] == -2.0  # E_z = 4.9 m at t = 1 s: the floor


def test_tracking_reward_of_a_non_finite_info_is_the_floor():
    env = TrackingReward(gym.make(ENV_ID), floor=-3.0, rate_weight=1.0)
    info = {"error": np.full(6, np.nan), "state": np.full(12, np.inf),
            "reference_velocity": np.zeros(6)}
    assert env.tracking_reward(info) == -3.0


@pytest.mark.parametrize("kwargs, field", [
    ({"error_scale": 0.0}, "error_scale"),
    ({"error_scale": [1.0, 1.0]}, "error_scale"),
    ({"rate_weight": -1.0}, "rate_weight"),
    ({"floor": 2.0}, "floor"),
    ({"termination_penalty": float("nan")}, "termination_penalty"),
])
def test_tracking_reward_bad_arguments_raise(kwargs, field):
    with pytest.raises(ValueError, match=f"TrackingReward.{field}"):
        TrackingReward(gym.make(ENV_ID), **kwargs)


def test_early_termination_position_bound():
    """z'' = g from hover (full thrust, no disturbance): |E_z| = 1 m at t = sqrt(2/g) = 0.45 s."""
    env = EarlyTermination(gym.make(ENV_ID, scenario="paper-abrupt-reference"), position_error=1.0)
    env.reset(seed=0, options={"disturbance": zero(), "state": _z0(0.5)})
    k, terminated = 0, False
    while not terminated:
        _, _, terminated, truncated, info = env.step(np.array([0, 0, 1, 0, 0, 0], np.float32))
        k += 1
        assert not truncated
    assert info["termination_reason"] == "early termination: position error > 1 m"
    assert abs(info["error"][2]) > 1.0
    assert k == int(np.ceil(np.sqrt(2 / 9.81) / 1e-2))  # 46


def test_early_termination_rate_bound_and_disabled_bounds():
    # full roll authority (50 rad/s^2) from rest: |phi'| > 2 rad/s after 0.04 s
    a = np.array([0, 0, 0, 1, 0, 0], np.float32)
    env = EarlyTermination(gym.make(ENV_ID, scenario="paper-abrupt-reference"), angular_rate=2.0)
    env.reset(seed=0, options={"disturbance": zero(), "state": _z0(0.5)})
    steps = 0
    while True:
        _, _, terminated, _, info = env.step(a)
        steps += 1
        if terminated:
            break
    assert info["termination_reason"] == "early termination: angular rate > 2 rad/s"
    assert 4 <= steps <= 5 and abs(info["state"][7]) > 2.0
    # no bound: the same episode runs on to the env's own tilt limit
    free = EarlyTermination(gym.make(ENV_ID, scenario="paper-abrupt-reference"))
    free.reset(seed=0, options={"disturbance": zero(), "state": _z0(0.5)})
    n = 0
    while True:
        _, _, terminated, _, info = free.step(a)
        n += 1
        if terminated:
            break
    assert n > steps and info["termination_reason"] == "tilt limit exceeded"


@pytest.mark.parametrize("kwargs, field", [
    ({"position_error": 0.0}, "position_error"),
    ({"angular_rate": -1.0}, "angular_rate"),
    ({"angular_rate": True}, "angular_rate"),
])
def test_early_termination_bad_arguments_raise(kwargs, field):
    with pytest.raises(ValueError, match=f"EarlyTermination.{field}"):
        EarlyTermination(gym.make(ENV_ID), **kwargs)


def test_training_venv_monitor_sees_wrapper_terminations():
    """experiments.train puts its Monitor outside the YAML wrappers: an episode ended by
    EarlyTermination is an episode for the Monitor (and so for EvalCallback)."""
    from experiments.train import make_venv

    spec = [{"quadsmc_gym.wrappers:EarlyTermination": {"angular_rate": 0.3}},
            {"quadsmc_gym.wrappers:TrackingReward": {"termination_penalty": 5.0}}]
    venv = make_venv(ENV_ID, {"scenario": "paper-nominal"}, spec, 1, 0, None)
    venv.reset()
    total = 0.0
    for k in range(300):
        _, rew, done, infos = venv.step(np.array([[0, 0, 0, 1, 0, 0]], np.float32))
        total += float(rew[0])
        if done[0]:
            break
    assert done[0] and k < 20
    assert infos[0]["termination_reason"] == "early termination: angular rate > 0.3 rad/s"
    assert infos[0]["episode"]["l"] == k + 1
    assert infos[0]["episode"]["r"] == pytest.approx(total, rel=1e-5)  # the shaped reward
