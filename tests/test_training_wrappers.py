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


def test_tracking_reward_precision_term_is_the_documented_formula():
    scale, prec = 0.5, np.array([0.05, 0.05, 0.1, 0.02, 0.02, 0.05])
    env = TrackingReward(gym.make(ENV_ID, scenario="paper-nominal"), error_scale=scale,
                         precision_weight=0.4, precision_scale=prec)
    base = TrackingReward(gym.make(ENV_ID, scenario="paper-nominal"), error_scale=scale)
    env.reset(seed=0)
    base.reset(seed=0)
    for _ in range(20):
        _, r, _, _, info = env.step(_A)
        _, r0, _, _, _ = base.step(_A)
        bonus = 0.4 / 6 * np.sum(np.exp(-(info["error"] / prec) ** 2))
        assert r == pytest.approx(r0 + bonus, rel=1e-12, abs=1e-12)
    # on the reference the term is worth its whole weight; far from it, nothing
    zero_err = {"error": np.zeros(6), "state": np.zeros(12), "reference_velocity": np.zeros(6)}
    assert env.tracking_reward(zero_err) == pytest.approx(1.4, abs=1e-15)
    far = dict(zero_err, error=np.full(6, 1.0))
    assert env.tracking_reward(far) == pytest.approx(base.tracking_reward(far), abs=1e-12)
    # its gradient at 3 cm is larger than the quadratic's: it rewards closing the last centimetres
    near = [dict(zero_err, error=np.full(6, e)) for e in (0.03, 0.031)]
    d_prec = env.tracking_reward(near[0]) - env.tracking_reward(near[1])
    d_base = base.tracking_reward(near[0]) - base.tracking_reward(near[1])
    assert d_prec > 2 * d_base > 0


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
    ({"precision_weight": -0.1}, "precision_weight"),
    ({"precision_scale": 0.0}, "precision_scale"),
    ({"precision_scale": [0.05] * 5}, "precision_scale"),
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
    from experiments._training import make_venv

    spec = [{"quadsmc_gym.wrappers.EarlyTermination": {"angular_rate": 0.3}},
            {"quadsmc_gym.wrappers.TrackingReward": {"termination_penalty": 5.0}}]
    venv = make_venv(ENV_ID, {"scenario": "paper-nominal"}, spec, 1, 0, None)
    venv.reset()
    total = 0.0
    for k in range(300):  # noqa: B007 (k is read after the loop)
        _, rew, done, infos = venv.step(np.array([[0, 0, 0, 1, 0, 0]], np.float32))
        total += float(rew[0])
        if done[0]:
            break
    assert done[0] and k < 20
    assert infos[0]["termination_reason"] == "early termination: angular rate > 0.3 rad/s"
    assert infos[0]["episode"]["l"] == k + 1
    assert infos[0]["episode"]["r"] == pytest.approx(total, rel=1e-5)  # the shaped reward


# ---- reset(options={"start_step"}) and ReferenceStateInit -------------------------------------
def test_start_step_continues_the_trajectory_bit_for_bit():
    # the expert's applied actions (it flies through the burst; an open-loop action would
    # leave the limits long before t = 10 s), replayed on the plain env
    expert = gym.make("QuadSMC-Residual-v0", scenario="paper-abrupt")
    expert.reset(seed=0)
    actions = [expert.step(np.zeros(6, np.float32))[4]["applied_action"] for _ in range(1100)]
    env = gym.make(ENV_ID, scenario="paper-abrupt")
    env.reset(seed=0)
    for a in actions[:700]:
        *_, info = env.step(a)
    z, k = info["state"].copy(), 700
    later = [env.step(a)[4]["state"] for a in actions[700:]]  # crosses the burst at t = 10 s
    restart = gym.make(ENV_ID, scenario="paper-abrupt")
    _, info0 = restart.reset(seed=0, options={"start_step": k, "state": z})
    assert info0["time"] == pytest.approx(7.0, abs=1e-12)
    for a, want in zip(actions[700:], later, strict=True):
        obs, _, terminated, truncated, info = restart.step(a)
        assert not (terminated or truncated)
        np.testing.assert_array_equal(info["state"], want)


def test_start_step_episode_still_ends_at_the_duration():
    env = gym.make(ENV_ID, scenario="paper-nominal")
    env.reset(seed=0, options={"start_step": 1997})
    flags = [env.step(np.zeros(6, np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]


@pytest.mark.parametrize("bad", [-1, 2000, 1.5, True, "3"])
def test_bad_start_step_raises(bad):
    env = gym.make(ENV_ID, scenario="paper-nominal")
    with pytest.raises(ValueError, match=r"start_step must be an integer in \[0, 2000\)"):
        env.reset(seed=0, options={"start_step": bad})


def test_vector_env_start_steps_match_single_envs():
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                       scenario="paper-abrupt")
    obs, info = vec.reset(seed=5, options={"start_step": [0, 999, 1500]})
    np.testing.assert_allclose(info["time"], [0.0, 9.99, 15.0], atol=1e-12)
    for i, k in enumerate([0, 999, 1500]):
        single = gym.make(ENV_ID, scenario="paper-abrupt")
        o, _ = single.reset(seed=5 + i, options={"start_step": k})
        np.testing.assert_array_equal(o, obs[i])
    with pytest.raises(ValueError, match="start_step"):
        vec.reset(seed=5, options={"start_step": [0, 1, 2000]})


def _rsi(**kw):
    from quadsmc_gym.wrappers import ReferenceStateInit

    return ReferenceStateInit(gym.make(ENV_ID, scenario="paper-abrupt"), **kw)


def test_reference_state_init_starts_near_the_reference_at_random_times():
    env = _rsi(default_probability=0.0, max_start_fraction=0.5, position_std=0.01,
               angle_std=0.02, rate_std=0.03)
    times, errors = [], []
    for s in range(60):
        _, info = env.reset(seed=s)
        times.append(info["time"])
        errors.append(info["error"])
        k = round(info["time"] / 1e-2)
        assert info["time"] == pytest.approx(k * 1e-2, abs=1e-12) and 0 <= k < 1000
        rate_err = info["state"][1::2] - info["reference_velocity"]
        assert np.all(np.abs(rate_err) < 5 * 0.03)
    errors = np.abs(np.array(errors))
    assert np.all(errors[:, :3] < 5 * 0.01) and np.all(errors[:, 3:] < 5 * 0.02)
    assert errors[:, :3].std() > 0 and len(set(times)) > 40 and max(times) > 7.0
    # seeded resets are reproducible
    o1, i1 = env.reset(seed=11)
    o2, i2 = env.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    assert i1["time"] == i2["time"]


def test_reference_state_init_on_a_mixture_starts_on_the_drawn_components_reference():
    """A mixture draws its component at reset: RSI's state is on that component's reference
    (the callable ``state`` reset option), not on the first component's."""
    from quadsmc_gym.scenarios import mixture
    from quadsmc_gym.wrappers import ReferenceStateInit

    mix = mixture("rsi-mix", ["paper-abrupt", "circle-abrupt"])
    env = ReferenceStateInit(gym.make(ENV_ID, scenario=mix), default_probability=0.0,
                             position_std=0.0, angle_std=0.0, rate_std=0.0)
    drawn = set()
    for s in range(12):
        _, info = env.reset(seed=s)
        ep = env.unwrapped.sim.episode_scenarios[0]
        drawn.add(ep.name)
        q, dq, _ = ep.reference.evaluate(info["time"])
        np.testing.assert_allclose(info["state"][0::2], q, atol=1e-12)
        np.testing.assert_allclose(info["state"][1::2], dq, atol=1e-12)
    assert drawn == {"paper-abrupt", "circle-abrupt"}


def test_reset_state_callable_gets_the_episode_scenario_and_is_checked():
    env = gym.make(ENV_ID, scenario="paper-abrupt")
    seen = []
    _, info = env.reset(seed=0, options={"state": lambda sc: seen.append(sc.name) or np.ones(12)})
    assert seen == ["paper-abrupt"] and np.array_equal(info["state"], np.ones(12))
    with pytest.raises(ValueError, match="returned by the callable"):
        env.reset(seed=0, options={"state": lambda sc: np.full(12, np.nan)})


def test_reference_state_init_default_and_explicit_options_are_the_plain_reset():
    plain = gym.make(ENV_ID, scenario="paper-abrupt")
    o_plain, i_plain = plain.reset(seed=3)
    o, i = _rsi(default_probability=1.0).reset(seed=3)
    np.testing.assert_array_equal(o, o_plain)
    assert i["time"] == 0.0
    o, i = _rsi(default_probability=0.0).reset(seed=3, options={"start_step": 0})
    np.testing.assert_array_equal(o, o_plain)


@pytest.mark.parametrize("kwargs, field", [
    ({"max_start_fraction": 0.0}, "max_start_fraction"),
    ({"default_probability": 1.5}, "default_probability"),
    ({"rate_std": -0.1}, "rate_std"),
])
def test_reference_state_init_bad_arguments_raise(kwargs, field):
    with pytest.raises(ValueError, match=f"ReferenceStateInit.{field}"):
        _rsi(**kwargs)


# ---- ScenarioMix ------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", [ENV_ID, "QuadSMC-Residual-v0"])
def test_scenario_mix_of_one_scenario_is_that_scenario_bit_for_bit(env_id):
    from quadsmc_gym.wrappers import ScenarioMix

    mixed = ScenarioMix(gym.make(env_id, scenario="paper-abrupt"), scenarios=["paper-nominal"])
    plain = gym.make(env_id, scenario="paper-nominal")
    actions = [_A * 0.1] * 1200
    if env_id == ENV_ID:  # the expert's applied actions keep the plain env alive to t = 12 s
        expert = gym.make("QuadSMC-Residual-v0", scenario="paper-nominal")
        expert.reset(seed=4)
        actions = [expert.step(np.zeros(6, np.float32))[4]["applied_action"] for _ in actions]
    o1, _ = mixed.reset(seed=4)
    o2, _ = plain.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    for a in actions:  # past t = 10 s, where the abrupt burst would start
        r1 = mixed.step(a)
        r2 = plain.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1] == r2[1]
        assert not (r1[2] or r1[3] or r2[2] or r2[3])


def test_scenario_mix_keeps_the_envs_plant_and_duration():
    from quadsmc_gym.wrappers import ScenarioMix

    env = ScenarioMix(gym.make(ENV_ID, duration=0.05, params="reference"),
                      scenarios=["paper-nominal", "paper-abrupt-reference"])
    for s in range(4):
        env.reset(seed=s)
        assert env.unwrapped.plant_params.name == "reference"
        flags = [env.step(np.zeros(6, np.float32))[3] for _ in range(5)]
        assert flags == [False] * 4 + [True]


def test_scenario_mix_draws_both_scenarios_reproducibly():
    from quadsmc_gym.wrappers import ScenarioMix

    env = ScenarioMix(gym.make(ENV_ID), scenarios=["paper-nominal", "paper-abrupt"],
                      probabilities=[0.25, 0.75])
    starts = [env.reset(seed=s)[1]["state"][0] for s in range(200)]
    assert set(np.round(starts, 12)) == {0.1, 0.5}
    assert 0.6 < np.mean(np.isclose(starts, 0.5)) < 0.9
    assert starts == [env.reset(seed=s)[1]["state"][0] for s in range(200)]


@pytest.mark.parametrize("kwargs, match", [
    ({"scenarios": ["paper-nominal", "circle-abrupt"]}, "different reference"),
    ({"scenarios": []}, "ScenarioMix.scenarios"),
    ({"scenarios": "paper-nominal"}, "ScenarioMix.scenarios"),
    ({"probabilities": [0.5, 0.6]}, "ScenarioMix.probabilities"),
    ({"scenarios": ["no-such"]}, "no-such"),
])
def test_scenario_mix_bad_arguments_raise(kwargs, match):
    from quadsmc_gym.wrappers import ScenarioMix

    with pytest.raises(ValueError, match=match):
        ScenarioMix(gym.make(ENV_ID), **kwargs)



def test_scenario_mix_inside_reference_state_init_composes():
    """RSI outside ScenarioMix: random start times on the reference, and the disturbance of
    the drawn scenario (only ``paper-abrupt`` has the 2.5 sin 2t burst on [10, 15) s)."""
    from quadsmc_gym.scenarios import get_scenario
    from quadsmc_gym.wrappers import ReferenceStateInit, ScenarioMix

    mix = ScenarioMix(gym.make(ENV_ID, scenario="paper-nominal"),
                      scenarios=["paper-nominal", "paper-abrupt"])
    env = ReferenceStateInit(mix, default_probability=0.0)
    nominal = gym.make(ENV_ID, scenario="paper-nominal")
    times, burst = [], []
    for s in range(200):
        _, info = env.reset(seed=s)
        times.append(info["time"])
        if 10.5 < info["time"] < 14.5:
            _, i_nom = nominal.reset(options={"start_step": round(info["time"] / 1e-2)})
            burst.append(not np.allclose(info["disturbance"], i_nom["disturbance"]))
    assert len(set(times)) > 100
    assert len(burst) > 10 and 0 < np.mean(burst) < 1  # both disturbances were drawn
    # options that give both keys win over the draw: the plain env's reset
    sc = get_scenario("paper-abrupt")
    opts = {"disturbance": sc.disturbance, "state": sc.initial_state}
    o1, _ = mix.reset(seed=1, options=opts)
    o2, _ = gym.make(ENV_ID, scenario="paper-nominal").reset(seed=1, options=opts)
    np.testing.assert_array_equal(o1, o2)
