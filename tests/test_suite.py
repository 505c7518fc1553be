"""The held-out generalisation suite (quadsmc_gym.suite), its training mixture and the
generalisation script."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import quadsmc_gym  # noqa: F401
from baselines import run_closed_loop
from baselines.evaluation import FIRST_SEED, episode_seeds
from quadsmc_gym import disturbances as dist
from quadsmc_gym.params import PAPER
from quadsmc_gym.scenarios import (
    Scenario,
    SensorNoise,
    get_scenario,
    is_random,
    load_scenario,
    mixture,
    save_scenario,
)
from quadsmc_gym.suite import (
    SUITE,
    SUITE_EPISODES,
    SUITE_FIRST_SEED,
    TRAIN_FAMILIES,
    TRAIN_SCENARIO,
    suite_scenarios,
    suite_seeds,
)


def _drawn(sim, i: int = 0) -> tuple:
    """What a reset of row ``i`` drew: the component (index and name), the plant, the
    disturbance's terms (without noise samples: their drawn parameters) and ``z(0)``."""
    return (int(sim.component[i]), sim.episode_scenarios[i].name,
            tuple(sim.plant_params[i].to_array()), repr(sim.disturbances[i].to_spec()),
            tuple(sim.z[i]))


def _episode(family: str, seed: int, steps: int = 5):
    env = gym.make("QuadSMC-v0", scenario=family)
    obs, _ = env.reset(seed=seed)
    drawn = _drawn(env.unwrapped.sim)
    trace = [obs]
    for _ in range(steps):
        obs, *_ = env.step(np.zeros(6, dtype=np.float32))
        trace.append(obs)
    return drawn, np.array(trace)


# ---- the families ------------------------------------------------------------------------
def test_suite_names_constants_and_seeds():
    assert len(SUITE) == len(set(SUITE)) >= 15
    assert all(f.startswith("suite-") for f in SUITE)
    assert set(TRAIN_FAMILIES) == set(SUITE) - {"suite-sensor"}
    assert suite_seeds() == list(range(SUITE_FIRST_SEED, SUITE_FIRST_SEED + SUITE_EPISODES))
    assert quadsmc_gym.SUITE is SUITE
    for sc in suite_scenarios():
        assert is_random(sc), sc.name
        assert sc.model == PAPER and sc.duration == 20.0
        assert episode_seeds(sc.name, SUITE_EPISODES, SUITE_FIRST_SEED) == suite_seeds()
    with pytest.raises(ValueError, match="unknown suite families"):
        suite_scenarios(["suite-nope"])
    with pytest.raises(ValueError, match="episodes"):
        suite_seeds(0)


@pytest.mark.parametrize("family", SUITE)
def test_family_same_seed_same_episode_other_seed_other_episode(family):
    a_drawn, a_obs = _episode(family, SUITE_FIRST_SEED)
    b_drawn, b_obs = _episode(family, SUITE_FIRST_SEED)
    assert a_drawn == b_drawn
    assert np.array_equal(a_obs, b_obs)  # bit for bit
    c_drawn, c_obs = _episode(family, SUITE_FIRST_SEED + 1)
    assert c_drawn != a_drawn or not np.array_equal(c_obs, a_obs)
    if family != "suite-sensor":  # the sensor family draws its noise per step
        assert c_drawn != a_drawn


def test_mismatch_families_plant_in_range_model_nominal():
    widths = {"suite-mass": ("mass", 0.15), "suite-inertia": ("inertia", 0.25),
              "suite-drag": ("k_fd", 0.25)}
    for family, (name, w) in widths.items():
        env = gym.make("QuadSMC-v0", scenario=family)
        base = env.unwrapped
        trim = base.sim.action_trim.copy()
        ratios = []
        for seed in range(SUITE_FIRST_SEED, SUITE_FIRST_SEED + 60):
            env.reset(seed=seed)
            plant = base.plant_params
            ratios.append(np.asarray(getattr(plant, name), dtype=float)
                          / np.asarray(getattr(PAPER, name), dtype=float))
            # the controllers' model, the action map and bounds stay nominal
            assert base.scenario.model == PAPER
            assert np.array_equal(base.sim.action_trim, trim)
        r = np.concatenate([np.atleast_1d(x) for x in ratios])
        assert np.all(np.abs(r - 1.0) <= w + 1e-12), family
        assert r.min() < 1 - 0.7 * w and r.max() > 1 + 0.7 * w, family  # the range is used
        if name == "mass":
            others = {f.name for f in dataclasses.fields(PAPER)} - {"mass", "name"}
            assert all(getattr(plant, f) == getattr(PAPER, f) for f in others)
    # the classical controllers are built on the nominal model in the evaluation path
    assert get_scenario("suite-mass").model == PAPER


def test_initial_error_family_in_range():
    sc = get_scenario("suite-initial")
    start = np.array(sc.initial_state)
    q, dq, _ = sc.reference.evaluate(0.0)
    assert np.allclose(start[0::2], q) and np.allclose(start[1::2], dq)
    env = gym.make("QuadSMC-v0", scenario="suite-initial")
    offs = []
    for seed in range(SUITE_FIRST_SEED, SUITE_FIRST_SEED + 80):
        env.reset(seed=seed)
        offs.append(env.unwrapped.state - start)
    off = np.array(offs)
    assert np.all(np.abs(off[:, 0:6:2]) <= 1.5) and np.all(np.abs(off[:, 6::2]) <= 0.3)
    assert np.all(off[:, 1::2] == 0.0)  # velocities and rates start on the reference
    assert np.abs(off[:, 0:6:2]).max() > 1.2 and np.abs(off[:, 6::2]).max() > 0.24


def test_disturbance_families_draw_in_their_ranges():
    rng = np.random.default_rng(0)
    step = get_scenario("suite-step").disturbance
    for _ in range(50):
        d = dist.draw(step, rng, 20.0)
        consts = [t for t in d.terms if isinstance(t, dist.Constant)]
        assert len(consts) == 1
        amp = np.abs(consts[0].amplitude)
        assert np.all((amp >= 0.5) & (amp <= 1.6)) and 5.0 <= consts[0].t_on <= 15.0
        t = np.array([consts[0].t_on - 1e-6, 19.0])
        base = 1.0 - 0.1 * np.sin(2.0 * t)
        delta = d.evaluate(t) - base[:, None]
        assert np.allclose(delta[0], 0.0) and np.allclose(delta[1], consts[0].amplitude)
    harmonic = get_scenario("suite-harmonic").disturbance
    for _ in range(50):
        d = dist.draw(harmonic, rng, 20.0)
        burst = [t for t in d.terms if t.kind == "harmonic" and not t.outside_window][0]
        assert 3.0 <= burst.omega[0] <= 6.0 and all(2.0 <= a <= 5.0 for a in burst.amplitude)
        mid = 0.5 * (burst.t_on + burst.t_off)
        assert np.allclose(d.evaluate(mid), np.asarray(burst.amplitude)
                           * np.sin(np.asarray(burst.omega) * mid + np.asarray(burst.phase)))


def test_sensor_and_delay_families():
    assert get_scenario("suite-sensor").sensor_noise.active
    env = gym.make("QuadSMC-v0", scenario="suite-delay")
    env.reset(seed=SUITE_FIRST_SEED)
    assert env.unwrapped.input_delay == 1
    hover = env.unwrapped._hover_action
    _, _, _, _, info = env.step(np.ones(6, dtype=np.float32))
    assert np.allclose(info["input"], env.unwrapped.action_to_physical(hover))  # delayed
    # the env argument overrides the scenario's delay
    env0 = gym.make("QuadSMC-v0", scenario="suite-delay", input_delay=0)
    env0.reset(seed=SUITE_FIRST_SEED)
    assert env0.unwrapped.input_delay == 0
    with pytest.raises(ValueError, match="input delay"):
        run_closed_loop("expert-tanh", "suite-delay")
    with pytest.raises(ValueError, match="mixture"):
        run_closed_loop("expert-tanh", TRAIN_SCENARIO)


def test_suite_scenarios_round_trip_through_files(tmp_path):
    for name in (*SUITE, TRAIN_SCENARIO):
        sc = get_scenario(name)
        assert Scenario.from_dict(sc.to_dict()) == sc, name
    for suffix in (".yaml", ".json"):
        for name in ("suite-square", "suite-mass", "suite-initial", "suite-delay",
                     TRAIN_SCENARIO):
            path = save_scenario(get_scenario(name), tmp_path / f"{name}{suffix}")
            assert load_scenario(path) == get_scenario(name)
    # a file through gym.make draws the same episode as the registered family
    path = save_scenario(get_scenario("suite-square"), tmp_path / "sq.yaml")
    assert _episode(str(path), 7)[0] == _episode("suite-square", 7)[0]


def test_new_scenario_fields_validated():
    sc = get_scenario("paper-abrupt")
    for kw, match in (({"randomize": {"mas": 0.1}}, "randomize"),
                      ({"randomize": {"mass": 1.0}}, r"randomize.*\[0"),
                      ({"initial_spread": -0.1}, "initial_spread"),
                      ({"initial_spread": [0.1] * 5}, "initial_spread"),
                      ({"initial_spread": math.nan}, "initial_spread"),
                      ({"input_delay": 2}, "input_delay"),
                      ({"weights": (1.0,)}, "weights")):
        with pytest.raises(ValueError, match=match):
            sc.replace(**kw)
    noisy = sc.replace(sensor_noise=SensorNoise(position=0.01))
    with pytest.raises(ValueError, match="sensor noise"):
        mixture("m", [sc, noisy])
    with pytest.raises(ValueError, match="nominal model"):
        mixture("m", [sc, get_scenario("paper-abrupt-reference")])
    with pytest.raises(ValueError, match="weights"):
        mixture("m", [sc, sc], weights=[1.0, -1.0])
    with pytest.raises(ValueError, match="itself a mixture"):
        mixture("m", [sc, get_scenario(TRAIN_SCENARIO)])
    for kw, match in (({"shape": "triangle"}, "shape"), ({"amplitude": (2.0, 1.0)}, "amplitude"),
                      ({"shape": "pulse", "duration": (math.inf, math.inf)}, "duration"),
                      ({"shape": "square", "omega": (0.0, 1.0)}, "omega")):
        with pytest.raises(ValueError, match=match):
            dist.RandomBurst(**kw)


def test_mixture_weights_and_component_frequencies():
    m = mixture("m", ["paper-abrupt", "suite-step"], weights=[3.0, 1.0])
    assert m.weights == (0.75, 0.25)
    rng = np.random.default_rng(1)
    picks = [m.draw_component(rng)[0] for _ in range(4000)]
    assert abs(np.mean(picks) - 0.25) < 0.03
    assert get_scenario("paper-abrupt").draw_component(rng) == (0, get_scenario("paper-abrupt"))


# ---- training never sees the suite's evaluation draws -----------------------------------
def test_training_seeds_and_draws_disjoint_from_the_suite():
    # experiments.train seeds its envs seed + i (and its evaluation envs seed + 10_000 + i)
    train_seeds = {s + i + off for s in range(100) for i in range(64) for off in (0, 10_000)}
    eval_seeds = set(suite_seeds())
    assert not train_seeds & eval_seeds
    assert not set(range(FIRST_SEED, FIRST_SEED + 1000)) & eval_seeds  # the benchmark's
    # the first few hundred training episodes (8 native vector envs seeded 0..7 and their
    # streams, autoreset) against every evaluation episode of every family
    venv = gym.make_vec("QuadSMC-v0", num_envs=8, vectorization_mode="vector_entry_point",
                        scenario=TRAIN_SCENARIO, duration=0.05, info_keys=())
    venv.reset(seed=0)
    sim = venv.unwrapped.sim
    train = {_drawn(sim, i) for i in range(8)}
    zeros = np.zeros((8, 6), dtype=np.float32)
    while len(train) < 300:
        venv.step(zeros)
        for i in np.flatnonzero(sim.k == 0):
            train.add(_drawn(sim, i))
    components = {d[0] for d in train}
    assert len(components) == len(TRAIN_FAMILIES) + 1  # every family was drawn
    evaluation = set()
    for family in TRAIN_FAMILIES:
        k = ("paper-abrupt", *TRAIN_FAMILIES).index(family)  # its component index
        env = gym.make("QuadSMC-v0", scenario=family, duration=0.05)
        for seed in suite_seeds():
            env.reset(seed=seed)
            d = _drawn(env.unwrapped.sim)
            evaluation.add((k, *d[1:]))
    assert len(evaluation) == len(TRAIN_FAMILIES) * SUITE_EPISODES
    assert not train & evaluation
    # and the comparison is sharp: a training env that happened to use an evaluation seed
    # on a family draws exactly that family's evaluation episode
    env = gym.make("QuadSMC-v0", scenario="suite-step", duration=0.05)
    env.reset(seed=suite_seeds()[0])
    k = ("paper-abrupt", *TRAIN_FAMILIES).index("suite-step")
    assert (k, *_drawn(env.unwrapped.sim)[1:]) in evaluation


# ---- the training mixture in the native vector envs -------------------------------------
@pytest.mark.parametrize("env_id", ["QuadSMC-v0", "QuadSMC-Residual-v0"])
def test_vector_env_runs_suite_train_with_autoreset(env_id):
    n = 4
    kw = dict(num_envs=n, scenario=TRAIN_SCENARIO, duration=0.3)
    native = gym.make_vec(env_id, vectorization_mode="vector_entry_point", **kw)
    sync = gym.make_vec(env_id, vectorization_mode="sync", **kw)
    o1, _ = native.reset(seed=11)
    o2, _ = sync.reset(seed=11)
    assert np.array_equal(o1, o2)
    base = native.unwrapped if env_id == "QuadSMC-v0" else native.unwrapped.base_env
    rng = np.random.default_rng(0)
    seen = [set() for _ in range(n)]
    delays = set()
    for _ in range(240):  # 30 steps per episode: 8 episodes per row
        a = rng.uniform(-1, 1, (n, native.single_action_space.shape[0])).astype(np.float32)
        r1, r2 = native.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y)  # native == sync, bit for bit, through autoresets
        for i in range(n):
            seen[i].add(_drawn(base.sim, i)[:4])
        delays.update(base.delays.tolist())
    assert all(len(s) >= 6 for s in seen)  # each row drew a new episode at each autoreset
    assert delays == {0, 1}  # suite-delay episodes among the others, per row


def test_single_env_suite_train_episode_follows_its_component():
    env = gym.make("QuadSMC-v0", scenario=TRAIN_SCENARIO)
    base = env.unwrapped
    names = set()
    for seed in range(40):
        env.reset(seed=seed)
        ep = base.sim.episode_scenarios[0]
        names.add(ep.name)
        assert base.input_delay == ep.input_delay
        assert base.plant_params.mass == pytest.approx(ep.params.mass, rel=0.15)
        _, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
        assert np.allclose(info["reference"], ep.reference.evaluate(0.01)[0])
    assert len(names) >= 10


# ---- the generalisation script -----------------------------------------------------------
def test_generalise_script_tiny(tmp_path, capsys):
    from experiments import generalise

    args = generalise.GeneraliseArgs(families=("suite-step",), episodes=1,
                                     controllers=("expert-tanh", "pid"),
                                     out_dir=str(tmp_path))
    table = generalise.main(args)
    csv = tmp_path / "generalisation.csv"
    md = tmp_path / "generalisation.md"
    assert csv.exists() and md.exists()
    back = pd.read_csv(csv, comment="#")
    assert len(back) == 2 and set(back["controller"]) == {"expert-tanh", "pid"}
    assert set(back["scenario"]) == {"suite-step"} and set(back["seed"]) == {SUITE_FIRST_SEED}
    assert np.allclose(back["rmse_all"], table["rmse_all"])
    text = md.read_text()
    assert "## Who wins" in text and "## suite-step" in text and "## Provenance" in text
    winner = back.sort_values(["failed", "rmse_all"]).iloc[0]["controller"]
    assert f"| suite-step | {winner} |" in text
    assert "[  2/2] suite-step" in capsys.readouterr().out
    with pytest.raises(ValueError, match="families"):
        generalise.GeneraliseArgs(families=("paper-abrupt",))
