"""``evaluate(..., batched=True)``: a scenario's episodes as the rows of the native vector env
give the rows of the one-episode-at-a-time path (``rollout`` on ``gym.make``)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import quadsmc_gym  # noqa: F401
from baselines import evaluate, load_policy
from baselines.evaluation import (
    FrozenObservationNormalization,
    FrozenVectorObservationNormalization,
    rollout_batch,
    vector_supports,
)
from baselines.policy import ControllerPolicy
from baselines.registry import make_controller
from quadsmc_gym.simulator import Limits
from quadsmc_gym.suite import suite_seeds

SEEDS = suite_seeds(3)


# ---- tiny learned runs, in the layout experiments.train publishes ---------------------------
def _make_run(root: Path, name: str, algo: str, env_id: str, env_kwargs: dict,
              normalize: bool, steps: int) -> Path:
    """``model.zip``, ``config.json`` and (``normalize``) ``vecnormalize.pkl`` of a policy
    trained ``steps`` steps (0: untrained) from seed 0 on short ``suite-initial`` episodes."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    run = root / name
    run.mkdir(parents=True)
    train_kw = {**env_kwargs, "scenario": "suite-initial", "duration": 1.0}
    venv = DummyVecEnv([lambda: gym.make(env_id, **train_kw)])
    venv.seed(0)
    if normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True)
    if algo == "ppo":
        model = PPO("MlpPolicy", venv, seed=0, n_steps=64, batch_size=32, n_epochs=1,
                    device="cpu")
    else:
        model = SAC("MlpPolicy", venv, seed=0, learning_starts=10**9, buffer_size=1000,
                    device="cpu")
    model.learn(steps)
    model.save(run / "model.zip")
    if normalize:
        venv.save(str(run / "vecnormalize.pkl"))
    cfg = {"args": {"algo": algo, "seed": 0}, "env_id": env_id, "env_kwargs": env_kwargs,
           "hyperparams": {"normalize": normalize}}
    (run / "config.json").write_text(json.dumps(cfg))
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    import torch

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    return {"ppo-resid": _make_run(root, "tiny-ppo-resid-s0", "ppo", "QuadSMC-Residual-v0",
                                   {}, True, 256),
            "ppo-pure": _make_run(root, "tiny-ppo-pure-s0", "ppo", "QuadSMC-v0", {}, True, 256),
            "sac-resid": _make_run(root, "tiny-sac-resid-s0", "sac", "QuadSMC-Residual-v0",
                                   {"residual_scale": 0.1}, False, 0)}


class _Spy:
    """Records the observation shapes ``predict`` is called with."""

    def __init__(self, predict) -> None:
        self.predict = predict
        self.shapes: set[tuple[int, ...]] = set()

    def __call__(self, observation, *args, **kwargs):
        self.shapes.add(np.shape(observation))
        return self.predict(observation, *args, **kwargs)


def _spied(policy):
    spy = _Spy(policy.predict)
    policy.predict = spy  # an instance attribute of the dataclass: evaluate calls it
    return spy


def _float_columns(table: pd.DataFrame) -> list[str]:
    return [c for c in table.columns if pd.api.types.is_float_dtype(table[c])]


def _assert_close(seq: pd.DataFrame, bat: pd.DataFrame, rtol: float, rmse_rtol: float) -> None:
    """Same columns and identifying values; ``failed``, the failure time, the reason and the
    flown time exactly equal; every float metric to ``rtol``, the whole-run RMSEs to
    ``rmse_rtol``."""
    assert list(bat.columns) == list(seq.columns)
    exact = ["scenario", "run", "train_seed", "algo", "kind", "controller", "episode", "seed",
             "failed", "termination_reason"]
    pd.testing.assert_frame_equal(bat[exact], seq[exact])
    for col in ("failure_time", "duration"):
        np.testing.assert_array_equal(bat[col].to_numpy(), seq[col].to_numpy())
    num = _float_columns(seq)
    np.testing.assert_allclose(bat[num].to_numpy(float), seq[num].to_numpy(float), rtol=rtol,
                               atol=1e-12)
    rmse = [c for c in num if c.startswith("rmse_") and "window" not in c]
    np.testing.assert_allclose(bat[rmse].to_numpy(float), seq[rmse].to_numpy(float),
                               rtol=rmse_rtol, atol=0)


# ---- (1) classical controllers: bit for bit ---------------------------------------------------
@pytest.mark.parametrize(("controller", "family", "duration"), [
    ("expert-tanh", "suite-square", 20.0),  # barrier signals recorded, a drawn burst per row
    ("pid", "suite-mass", 12.0),  # a drawn plant per row: the vector env resets row by row
])
def test_classical_batched_equals_sequential_bit_for_bit(controller, family, duration):
    kw = {"env_kwargs": {"duration": duration}, "timeseries": True}
    seq, seq_ts = evaluate(controller, family, SEEDS, **kw)
    bat, bat_ts = evaluate(controller, family, SEEDS, batched=True, **kw)
    pd.testing.assert_frame_equal(bat, seq, check_exact=True)
    pd.testing.assert_frame_equal(bat_ts, seq_ts, check_exact=True)
    assert seq.rmse_x.nunique() == len(SEEDS)  # the rows are different episodes
    if controller == "expert-tanh":
        assert "excursions_x" in seq_ts.columns and seq.excursions.sum() > 0


def test_batched_classical_steps_one_batch_of_rows():
    env = gym.make_vec("QuadSMC-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       scenario="suite-square", duration=0.5)
    policy = ControllerPolicy(make_controller("expert-tanh", "paper", 0.01), env)
    spy = _spied(policy)
    frames = rollout_batch(env, policy, SEEDS)
    assert spy.shapes == {(3, 33)}
    assert [len(f) for f in frames] == [50, 50, 50]
    assert [int(f.seed.iloc[0]) for f in frames] == SEEDS


# ---- (2) learned policies: to float32 rounding -----------------------------------------------
def test_vector_normalisation_is_the_single_envs(runs):
    policy = load_policy(runs["ppo-resid"])
    venv = policy.make_vec_env("suite-initial", num_envs=3)
    assert isinstance(venv, FrozenVectorObservationNormalization)
    assert venv.single_observation_space == policy.make_env("suite-initial").observation_space
    singles = [policy.make_env("suite-initial") for _ in SEEDS]
    assert isinstance(singles[0], FrozenObservationNormalization)
    obs, _ = venv.reset(seed=SEEDS)
    one = np.stack([env.reset(seed=s)[0] for env, s in zip(singles, SEEDS, strict=True)])
    np.testing.assert_array_equal(obs, one)
    assert not np.array_equal(obs, venv.env.reset(seed=SEEDS)[0])  # it did normalise
    venv.reset(seed=SEEDS)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, (3, 6)).astype(np.float32)
        obs, *_ = venv.step(a)
        one = np.stack([env.step(a[i])[0] for i, env in enumerate(singles)])
        np.testing.assert_array_equal(obs, one)


@pytest.mark.parametrize("run", ["ppo-resid", "ppo-pure", "sac-resid"])
def test_learned_batched_matches_sequential(runs, run):
    """Measured: the batched torch forward differs from the one-row forward in the last
    float32 bits of most actions (|da| <= ~1e-6); on ``suite-initial`` over 3 s (no burst, no
    barrier-mode switch of the residual's expert) the metrics then differ by at most ~1e-5
    relative (the chattering, a sum of sample-to-sample differences), the RMSEs by ~2e-8.
    On a burst (``suite-square``, ``paper-abrupt``) the residual's barrier expert amplifies it
    (``qhat_max`` up to ~1e-2 relative, near a failure more), so this test stays before it."""
    policy = load_policy(runs[run])
    kw = {"env_kwargs": {"duration": 3.0}}
    spy = _spied(policy)
    seq = evaluate(policy, "suite-initial", SEEDS, **kw)
    assert spy.shapes == {policy.model.observation_space.shape}
    spy.shapes.clear()
    bat = evaluate(policy, "suite-initial", SEEDS, batched=True, **kw)
    assert spy.shapes == {(3, *policy.model.observation_space.shape)}  # one batch per step
    _assert_close(seq, bat, rtol=1e-4, rmse_rtol=1e-6)
    if run == "ppo-pure":  # the untrained pure policy falls, each row at its own step
        assert seq.failed.all() and seq.failure_time.nunique() > 1


# ---- (3) a row that ends early is scored to its end and no further ------------------------
def test_a_row_that_fails_early_is_scored_to_its_failure():
    seeds = suite_seeds(6)
    kw = {"env_kwargs": {"duration": 2.0, "limits": Limits(speed=3.0)}, "timeseries": True}
    seq, seq_ts = evaluate("pid", "suite-initial", seeds, **kw)
    bat, bat_ts = evaluate("pid", "suite-initial", seeds, batched=True, **kw)
    # the case: rows failing at different steps while another flies to the end
    assert seq.failed.any() and not seq.failed.all()
    assert seq.failure_time[seq.failed].nunique() > 1
    pd.testing.assert_frame_equal(bat, seq, check_exact=True)
    pd.testing.assert_frame_equal(bat_ts, seq_ts, check_exact=True)
    steps = bat_ts.groupby("episode").size().to_numpy()
    np.testing.assert_allclose(steps * 0.01, bat.duration.to_numpy())
    failed = bat[bat.failed]
    np.testing.assert_allclose(failed.failure_time, failed.duration)
    assert set(failed.termination_reason) == {"speed limit exceeded"}
    assert (bat.loc[~bat.failed, "duration"] == 2.0).all()


# ---- (4) where the vector env does not apply: the sequential path -------------------------
def test_sensor_noise_falls_back_to_the_sequential_path(runs):
    assert not vector_supports("suite-sensor") and vector_supports("suite-square")
    policy = load_policy(runs["ppo-resid"])
    with pytest.raises(ValueError, match="sensor_noise"):
        policy.make_vec_env("suite-sensor", num_envs=3)
    spy = _spied(policy)
    kw = {"env_kwargs": {"duration": 1.0}}
    bat = evaluate(policy, ["suite-sensor", "suite-initial"], SEEDS, batched=True, **kw)
    assert spy.shapes == {(57,), (3, 57)}  # suite-sensor alone, suite-initial batched
    seq = evaluate(policy, "suite-sensor", SEEDS, **kw)
    pd.testing.assert_frame_equal(bat[bat.scenario == "suite-sensor"], seq, check_exact=True)
    classical = evaluate("expert-tanh", "suite-sensor", SEEDS, batched=True, **kw)
    pd.testing.assert_frame_equal(classical, evaluate("expert-tanh", "suite-sensor", SEEDS, **kw),
                                  check_exact=True)


def test_a_controller_on_the_measured_state_falls_back():
    kw = {"env_kwargs": {"duration": 1.0}}
    bat = evaluate("cascade", "paper-abrupt-reference", [0, 1], batched=True, **kw)
    pd.testing.assert_frame_equal(bat, evaluate("cascade", "paper-abrupt-reference", [0, 1], **kw),
                                  check_exact=True)


def test_rollout_batch_refuses_what_it_cannot_score():
    env = gym.make_vec("QuadSMC-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       duration=0.1)
    policy = ControllerPolicy(make_controller("pid", "paper", 0.01), env)
    with pytest.raises(ValueError, match="one seed per row"):
        rollout_batch(env, policy, [0, 1, 2])
    same = gym.make_vec("QuadSMC-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        duration=0.1, autoreset_mode="same_step")
    with pytest.raises(ValueError, match="NEXT_STEP"):
        rollout_batch(same, ControllerPolicy(make_controller("pid", "paper", 0.01), same), [0, 1])


# ---- the generalisation script ------------------------------------------------------------
def test_generalise_runs_batched_unless_told_not_to(tmp_path):
    from experiments import generalise
    from experiments._provenance import read_csv_header

    common = ["--families", "suite-step", "--episodes", "2", "--controllers", "pid", "--quiet"]
    bat = generalise.main([*common, "--out-dir", str(tmp_path / "bat")])
    seq = generalise.main([*common, "--out-dir", str(tmp_path / "seq"), "--no-batched"])
    pd.testing.assert_frame_equal(bat, seq, check_exact=True)  # classical: bit for bit
    head_bat = read_csv_header(tmp_path / "bat" / "generalisation.csv")
    head_seq = read_csv_header(tmp_path / "seq" / "generalisation.csv")
    assert "batched" in str(head_bat["policy_forward"])
    assert "batched" not in str(head_seq["policy_forward"])
    assert "--no-batched" in str(head_seq["command"])
    assert "--no-batched" not in str(head_bat["command"])
