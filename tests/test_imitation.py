"""The expert imitation of pure policies (``ExpertImitation``, :mod:`experiments._training.
imitation`): the DART data against an independent single-env replay, the regression, the
settings' errors, and the stage inside ``experiments.train`` (record, step-0 checkpoint,
resume) and as an rl-zoo3 callback."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO, SAC  # noqa: E402

import quadsmc_gym  # noqa: E402,F401
from experiments import train  # noqa: E402
from experiments._training import callbacks, hyperparams  # noqa: E402
from experiments._training import imitation as im  # noqa: E402
from quadsmc_gym.suite import SUITE_FIRST_SEED  # noqa: E402

SHORT = {"scenario": "paper-abrupt", "duration": 0.3}


def _replay(seed: int, settings: im.ImitationSettings, env_kwargs: dict):
    """The data of :func:`imitation.collect` for ``envs = 1``, rebuilt on the single residual
    env (``gym.make``) from the documented seeds and draws."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, im.SEED_OFFSET]))
    levels = np.asarray(settings.noise_levels, dtype=np.float32)
    env = gym.make("QuadSMC-Residual-v0", residual_scale=1.0, **env_kwargs)
    xs, ys = [], []
    steps = settings.steps or env.spec.max_episode_steps
    for r in range(settings.rounds):
        obs, _ = env.reset(seed=seed + im.SEED_OFFSET + r)
        sigma = levels[rng.integers(0, len(levels), size=1)][:, None]
        for _ in range(steps):
            xs.append(obs[:33].copy())
            ys.append(obs[33:39].copy())
            noise = (sigma * rng.standard_normal((1, 6))).astype(np.float32)
            obs, _, term, trunc, _ = env.step(np.clip(noise, -1, 1)[0])
            if term or trunc:
                obs, _ = env.reset()
    return np.array(xs), np.array(ys)


@pytest.mark.parametrize("noise", [(0.0,), (0.2,)])
def test_collected_data_is_the_perturbed_experts_flight_labelled_with_its_clean_action(noise):
    s = im.ImitationSettings(rounds=2, envs=1, noise=noise)
    x, y = im.collect(s, SHORT, seed=3)
    assert x.shape == (2 * 30, 33) and y.shape == (2 * 30, 6)
    assert x.dtype == np.float32 and y.dtype == np.float32
    rx, ry = _replay(3, s, SHORT)
    np.testing.assert_array_equal(x, rx)
    np.testing.assert_array_equal(y, ry)
    # the observation is the pure env's: the expert-driven flight seen through QuadSMC-v0
    pure = gym.make("QuadSMC-v0", **SHORT)
    obs, _ = pure.reset(seed=3 + im.SEED_OFFSET)
    np.testing.assert_array_equal(x[0], obs)
    if noise == (0.0,):  # no noise: the applied action is the label itself
        np.testing.assert_array_equal(x[1], pure.step(y[0])[0])


def test_noise_moves_the_flight():
    clean_x, _ = im.collect(im.ImitationSettings(rounds=1, envs=2, noise=(0.0,)), SHORT, 0)
    noisy_x, _ = im.collect(im.ImitationSettings(rounds=1, envs=2, noise=(0.3,)), SHORT, 0)
    np.testing.assert_array_equal(clean_x[:2], noisy_x[:2])  # the same starts
    assert np.abs(noisy_x[-2:] - clean_x[-2:]).max() > 1e-3  # the perturbed flight departs


def test_dagger_rows_fly_the_learner_and_keep_the_teachers_labels():
    s = im.ImitationSettings(rounds=1, envs=2, noise=(0.0,), learner=1.0)
    venv = im.collection_env(s, SHORT)
    rng = np.random.default_rng(0)
    hover = lambda obs: np.zeros((len(obs), 6), np.float32)  # noqa: E731
    x, y = im.collect_round(venv, s, 5, 0, rng, hover, np.array([True, False]))
    pure = gym.make("QuadSMC-v0", **SHORT)
    obs, _ = pure.reset(seed=5 + im.SEED_OFFSET)
    for k in range(30):  # row 0 flies the zero action: the pure env's flight
        np.testing.assert_array_equal(x[2 * k], obs)
        obs = pure.step(np.zeros(6, np.float32))[0]
    clean, clean_y = im.collect(im.ImitationSettings(rounds=1, envs=2, noise=(0.0,)), SHORT, 5)
    np.testing.assert_array_equal(x[1::2], clean[1::2])  # row 1 flies the teacher
    np.testing.assert_array_equal(y[1::2], clean_y[1::2])
    assert np.abs(y[2::2]).max() > 0.01  # row 0's labels are the teacher's, not the zeros flown


def test_dagger_fits_after_every_round():
    env = gym.make("QuadSMC-v0", **SHORT)
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    s = im.ImitationSettings(rounds=3, envs=2, learner=0.5, epochs=2, batch_size=32)
    rec = im.imitate(model, s, SHORT, 0)
    assert len(rec["epoch_loss"]) == 3 and all(len(v) == 2 for v in rec["epoch_loss"])
    assert rec["samples"] == 3 * 2 * 30 and rec["learner"] == 0.5
    dart = im.imitate(PPO("MlpPolicy", env, seed=0, device="cpu"),
                      im.ImitationSettings(rounds=3, envs=2, epochs=2, batch_size=32), SHORT, 0)
    assert len(dart["epoch_loss"]) == 1  # DART: one fit on all the rounds


def test_seeds_stay_clear_of_the_suite():
    s = im.ImitationSettings(rounds=12, envs=128)
    assert 4 + im.SEED_OFFSET + s.rounds * s.envs < SUITE_FIRST_SEED


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_deterministic_action_is_what_predict_returns(algo):
    env = gym.make("QuadSMC-v0", **SHORT)
    model = (PPO if algo == "ppo" else SAC)("MlpPolicy", env, seed=0, device="cpu")
    obs = np.stack([env.reset(seed=k)[0] for k in range(4)]) * 40.0  # some actions saturate
    with torch.no_grad():
        a = im.deterministic_action(model, torch.as_tensor(obs)).numpy()
    pred = model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(np.clip(a, -1, 1), pred, atol=1e-6)


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_fit_regresses_the_actor_and_only_the_actor(algo):
    env = gym.make("QuadSMC-v0", **SHORT)
    model = (PPO if algo == "ppo" else SAC)("MlpPolicy", env, seed=0, device="cpu")
    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.3, (4096, 33)).astype(np.float32)
    y = np.tanh(x[:, :6] - 0.5 * x[:, 6:12]).astype(np.float32)  # a smooth target in the box
    critic = model.critic if algo == "sac" else model.policy.value_net
    critic_before = [p.detach().clone() for p in critic.parameters()]
    with torch.no_grad():
        before = float(torch.mean((im.deterministic_action(model, torch.as_tensor(x))
                                   - torch.as_tensor(y)) ** 2))
    s = im.ImitationSettings(epochs=8, batch_size=256, learning_rate=3e-3)
    losses = im.fit(model, x, y, s, seed=1)
    assert len(losses) == 8 and losses[-1] < 0.1 * before
    for p, q in zip(critic.parameters(), critic_before, strict=True):
        assert torch.equal(p, q)  # the critic is not the regression's
    # same seed and start, same weights
    model2 = (PPO if algo == "ppo" else SAC)("MlpPolicy", env, seed=0, device="cpu")
    assert im.fit(model2, x, y, s, seed=1) == losses
    for p, q in zip(im.actor_parameters(model), im.actor_parameters(model2), strict=True):
        assert torch.equal(p, q)


@pytest.mark.parametrize("kwargs, match", [
    ({"rounds": 0}, r"ExpertImitation.rounds must be an integer in \[1, inf\]"),
    ({"envs": 2.5}, r"ExpertImitation.envs must be an integer"),
    ({"steps": -1}, r"ExpertImitation.steps must be an integer in \[0, inf\]"),
    ({"epochs": 0}, r"ExpertImitation.epochs"),
    ({"learning_rate": 0.0}, r"ExpertImitation.learning_rate must be a finite number in \(0"),
    ({"noise": []}, r"ExpertImitation.noise must be a non-empty list"),
    ({"noise": [0.1, 2.0]}, r"ExpertImitation.noise\[1\] must be a finite number in \[0, 1\]"),
    ({"noise": [float("nan")]}, r"ExpertImitation.noise\[0\]"),
    ({"expert": ""}, r"ExpertImitation.expert must be a registered controller"),
    ({"learner": 1.5}, r"ExpertImitation.learner must be a finite number in \[0, 1\]"),
    ({"epoch": 3}, r"unknown setting\(s\) \['epoch'\]"),
])
def test_bad_settings_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        callbacks.ExpertImitation(**kwargs)


def test_a_residual_policy_is_refused():
    env = gym.make("QuadSMC-Residual-v0", **SHORT)
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    with pytest.raises(ValueError, match="pure policy of the 33-entry observation"):
        im.imitate(model, im.ImitationSettings(rounds=1, envs=1), SHORT, 0)


def _imitation_hyperparams(tmp_path: Path, normalize=False, average: bool = False) -> Path:
    table = {"QuadSMC-v0": {
        "env_kwargs": dict(SHORT), "n_envs": 2, "n_timesteps": 128, "policy": "MlpPolicy",
        "normalize": normalize, "n_steps": 32, "batch_size": 32, "n_epochs": 1,
        "callback": [{"experiments._training.callbacks.ExpertImitation":
                      {"rounds": 2, "envs": 4, "noise": [0.0, 0.1], "epochs": 2,
                       "batch_size": 64}}]}}
    if average:
        table["QuadSMC-v0"]["callback"].append(
            {"experiments._training.callbacks.ActorAverage": {"start": 64}})
    path = tmp_path / "imitate.yml"
    path.write_text(yaml.safe_dump(table))
    return path


def test_train_imitates_then_learns_records_it_and_resumes_from_step_0(tmp_path):
    hp = _imitation_hyperparams(tmp_path, normalize="{'norm_obs': False, 'norm_reward': True}")
    recipe = hyperparams.resolve(hyperparams.load_block(hp, "QuadSMC-v0"))
    assert recipe.imitation == im.ImitationSettings(rounds=2, envs=4, noise=[0.0, 0.1],
                                                    epochs=2, batch_size=64)
    args = train.TrainArgs(algo="ppo", residual=False, seed=1, hyperparams=str(hp),
                           out_dir=str(tmp_path / "runs"), checkpoint_freq=10_000,
                           eval_freq=10_000, quiet=True)
    progress = train.main(args)
    rec = progress["imitation"]
    assert rec["samples"] == 2 * 4 * 30 and len(rec["epoch_loss"]) == 1
    assert len(rec["epoch_loss"][0]) == 2
    assert rec["noise"] == [0.0, 0.1] and rec["wall_time_s"] > 0
    assert progress["num_timesteps"] == 128
    run = tmp_path / "runs" / "ppo-pure-s1"
    ckpt = run / "checkpoints"
    assert json.loads((ckpt / "latest.json").read_text()) == {"steps": 0}
    assert (ckpt / "rl_model_vecnormalize_0_steps.pkl").exists()
    # the step-0 checkpoint is the imitated actor: same data and fit as a fresh imitation
    fresh = PPO.load(ckpt / "rl_model_0_steps.zip", device="cpu")
    ref = PPO("MlpPolicy", gym.make("QuadSMC-v0", **SHORT), seed=1, device="cpu")
    x, y = im.collect(recipe.imitation, SHORT, 1)
    obs = torch.as_tensor(x[:16])
    with torch.no_grad():
        a_ckpt = im.deterministic_action(fresh, obs).numpy()
    assert np.abs(a_ckpt - y[:16]).mean() < np.abs(
        im.deterministic_action(ref, obs).detach().numpy() - y[:16]).mean()
    # a run killed after the imitation resumes from step 0 without fitting again
    (run / "final_model.zip").unlink()
    resumed = train.main(train.TrainArgs(**{**args.__dict__, "resume": True}))
    assert resumed["resumes"] == [0] and resumed["num_timesteps"] == 128
    assert resumed["imitation"] == rec  # the first session's record, not a second fit


def test_train_refuses_normalised_observations_and_averages_without_step_0(tmp_path):
    hp = _imitation_hyperparams(tmp_path, normalize=True)
    args = train.TrainArgs(algo="ppo", residual=False, seed=0, hyperparams=str(hp),
                           out_dir=str(tmp_path / "runs"), quiet=True)
    with pytest.raises(ValueError, match="normalises the observations"):
        train.main(args)
    hp = _imitation_hyperparams(tmp_path, average=True)
    args = train.TrainArgs(algo="ppo", residual=False, seed=0, hyperparams=str(hp),
                           out_dir=str(tmp_path / "runs2"), quiet=True)
    progress = train.main(args)
    assert progress["imitation"]["samples"] == 240 and progress["actor_average"]["snapshots"] > 0
    assert not (tmp_path / "runs2" / "ppo-pure-s0" / "checkpoints" / "rl_model_0_steps.zip").exists()


def test_callback_imitates_as_rl_zoo3_runs_it():
    """In ``model.learn`` (rl-zoo3): the fresh model's actor is fitted at training start, on
    the training env's scenario; a trained model is left alone."""
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(lambda: gym.make("QuadSMC-v0", **SHORT), n_envs=1, seed=0)
    model = PPO("MlpPolicy", venv, seed=0, n_steps=32, batch_size=32, n_epochs=1, device="cpu")
    cb = callbacks.ExpertImitation(rounds=1, envs=2, epochs=1, batch_size=32)
    model.learn(32, callback=cb)
    assert cb.record is not None and cb.record["samples"] == 60
    again = callbacks.ExpertImitation(rounds=1, envs=2, epochs=1)
    model.learn(32, callback=again, reset_num_timesteps=False)
    assert again.record is None
