"""Smoke tests of experiments.train / evaluate / tabulate (tiny budgets) and of the shipped
policies (``results/models`` against ``results/eval/metrics.csv``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from baselines.runfiles import RunFileError  # noqa: E402
from experiments import evaluate, train  # noqa: E402
from experiments._provenance import repo_root  # noqa: E402
from experiments._training import callbacks, hyperparams  # noqa: E402
from experiments._training.hyperparams import EVAL_SECTION, callback_kwargs  # noqa: E402

ROOT = repo_root()


def _small_hyperparams(tmp_path: Path, algo: str) -> Path:
    """The shipped hyperparameters with tiny buffers/rollouts (same keys, same code paths)."""
    table = yaml.safe_load((train.HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    for env_id, block in table.items():
        if env_id == EVAL_SECTION:
            continue
        if algo == "ppo":
            block.update(n_steps=128, batch_size=64, n_epochs=2)
        else:
            block.update(buffer_size=5000, batch_size=64,
                         learning_starts=min(int(block.get("learning_starts", 0)), 200))
            for name, steps in (("ExpertWarmStart", 300), ("ActorDelay", 200)):
                kw = callback_kwargs(block, name)
                if kw is not None:
                    kw["steps"] = min(int(kw["steps"]), steps) if name == "ActorDelay" else steps
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump(table))
    return path


@pytest.mark.parametrize("algo", ["ppo", "sac"])
@pytest.mark.parametrize("residual", [True, False])
def test_train_smoke_then_evaluate(tmp_path, algo, residual):
    steps = 1024 if algo == "ppo" else 600
    args = train.TrainArgs(algo=algo, residual=residual, seed=0, timesteps=steps, n_envs=2,
                           out_dir=str(tmp_path / "runs"), models_dir=str(tmp_path / "models"),
                           publish=True, hyperparams=str(_small_hyperparams(tmp_path, algo)),
                           checkpoint_freq=512, eval_freq=512)
    progress = train.main(args)
    assert progress["num_timesteps"] >= steps and progress["finished"]
    if algo == "sac" and residual:
        assert progress["warmstart_steps"] >= 300
    dest = tmp_path / "models" / args.name
    for name in ("model.zip", "config.json", "learning_curve.csv"):
        assert (dest / name).exists(), name
    assert (dest / "vecnormalize.pkl").exists() == (algo == "ppo")
    cfg = json.loads((dest / "config.json").read_text())
    assert cfg["env_id"] == ("QuadSMC-Residual-v0" if residual else "QuadSMC-v0")
    assert cfg["provenance"]["seeds"] == [0] and cfg["hyperparams"]["n_envs"] == 2
    curve = pd.read_csv(dest / "learning_curve.csv", comment="#")
    assert len(curve) >= 1 and np.isfinite(curve["rmse_x"]).all()
    (entry,) = evaluate.learned_entries(tmp_path / "models")
    # the evaluation path acts with SB3's own predict, on the run's frozen normalisation
    policy = entry.target
    assert (policy.vecnormalize is not None) == (algo == "ppo")
    env = entry.make_env("paper-abrupt")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(policy.predict(obs)[0],
                                  policy.model.predict(obs, deterministic=True)[0])
    table, ts = evaluate.evaluate_entry(entry, "paper-nominal", [0])
    assert len(table) == 1 and {"rmse_x", "effort", "chattering", "failed"} <= set(table.columns)
    assert len(ts) == table["duration"].iloc[0] / 0.01


def test_residual_init_starts_at_the_expert(tmp_path):
    """PPO and SAC residual policies output exactly 0 before training."""
    import gymnasium as gym
    from stable_baselines3 import PPO, SAC

    env = gym.make("QuadSMC-Residual-v0")
    obs, _ = env.reset(seed=0)
    ppo = PPO("MlpPolicy", env, seed=0, n_steps=64, batch_size=64)
    sac = SAC("MlpPolicy", env, seed=0, buffer_size=100)
    for model, algo in ((ppo, "ppo"), (sac, "sac")):
        a0, _ = model.predict(obs, deterministic=True)
        assert np.any(a0 != 0)  # a fresh network does not output 0 by itself
        callbacks.residual_init(model, algo, log_std=-2.0)
        a1, _ = model.predict(obs, deterministic=True)
        np.testing.assert_array_equal(a1, np.zeros(6, np.float32))
    import torch

    with torch.no_grad():
        o = torch.as_tensor(obs[None])
        _, log_std, _ = sac.actor.get_action_dist_params(o)
    np.testing.assert_allclose(log_std.numpy(), -2.0)


def test_kill_and_resume(tmp_path):
    """A training killed after its first checkpoint continues from it with --resume."""
    hp = _small_hyperparams(tmp_path, "ppo")
    total = 8192
    cmd = [sys.executable, "-m", "experiments.train", "--algo", "ppo", "--seed", "3",
           "--timesteps", str(total), "--n-envs", "2", "--checkpoint-freq", "1024",
           "--eval-freq", "4096", "--out-dir", str(tmp_path / "runs"), "--no-publish",
           "--hyperparams", str(hp)]
    run = tmp_path / "runs" / "ppo-resid-s3"
    marker = run / "checkpoints" / "latest.json"
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 90
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.time() < deadline, "no checkpoint within 90 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (run / "final_model.zip").exists(), "the run finished before it was killed"
    killed_at = json.loads(marker.read_text())["steps"]
    assert 0 < killed_at < total
    out = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    progress = json.loads((run / "progress.json").read_text())
    assert progress["resumes"][0] >= killed_at > 0  # it restarted from the checkpoint, not 0
    assert progress["num_timesteps"] == total
    from stable_baselines3 import PPO

    assert PPO.load(run / "final_model.zip", device="cpu").num_timesteps == total
    curve = np.load(run / "eval" / "evaluations.npz")["timesteps"]
    assert list(curve) == sorted(curve) and curve[-1] == total  # the curve was continued


@pytest.mark.parametrize("kind", ["pure", "residual"])
def test_shipped_policy_matches_its_eval_row(kind):
    """Re-evaluate one shipped policy of each kind on one seed; it must reproduce its row of
    metrics.csv."""
    metrics_csv = ROOT / "results" / "eval" / "metrics.csv"
    shipped = [e for e in evaluate.learned_entries(ROOT / "results" / "models") if e.kind == kind]
    if not shipped or not metrics_csv.exists():
        pytest.skip("no shipped learned policies / evaluation yet")
    from experiments._provenance import read_csv_header

    if "policy_forward" not in read_csv_header(metrics_csv):  # see tests/test_evaluation.py
        pytest.skip("metrics.csv predates the SB3-forward evaluation; regenerate it")
    table = pd.read_csv(metrics_csv, comment="#")
    entry = shipped[0]
    rows = table[(table["run"] == entry.run) & (table["scenario"] == "paper-abrupt")]
    assert len(rows) >= 1, f"{entry.run} has no paper-abrupt row in {metrics_csv}"
    row = rows.iloc[0]
    fresh, _ = evaluate.evaluate_entry(entry, "paper-abrupt", [int(row["seed"])])
    cols = [c for c in fresh.columns if c.startswith(("rmse_", "maxabs_", "itae_", "effort"))]
    np.testing.assert_allclose(fresh[cols].iloc[0].to_numpy(float), row[cols].to_numpy(float),
                               rtol=2e-6)
    assert bool(fresh["failed"].iloc[0]) == bool(row["failed"])


def test_linear_schedule_is_rl_zoo3s_lin_format():
    sched = hyperparams.schedule("learning_rate", "lin_7.3e-4")
    assert sched(1.0) == pytest.approx(7.3e-4) and sched(0.25) == pytest.approx(7.3e-4 / 4)
    assert sched(0.0) == 0.0
    assert hyperparams.schedule("learning_rate", 3e-4) == 3e-4  # numbers pass through
    for bad in ("lin_", "lin_-1", "exp_3e-4", "lin_nan", "3e-4x"):
        with pytest.raises(ValueError, match="learning_rate"):
            hyperparams.schedule("learning_rate", bad)


def test_scheduled_learning_rate_reaches_the_optimisers(tmp_path):
    """``learning_rate: lin_<x>`` in the YAML decays every SAC optimiser's rate with progress."""
    table = yaml.safe_load(_small_hyperparams(tmp_path, "sac").read_text())
    block = table[train.PURE_ENV]
    block.update(learning_rate="lin_1e-3", learning_starts=100)
    hp = tmp_path / "lin.yml"
    hp.write_text(yaml.safe_dump(table))
    train.main(["--algo", "sac", "--no-residual", "--seed", "0", "--timesteps", "800",
                "--n-envs", "2", "--eval-freq", "100000", "--checkpoint-freq", "100000",
                "--out-dir", str(tmp_path / "runs"), "--no-publish", "--hyperparams", str(hp)])
    from stable_baselines3 import SAC

    model = SAC.load(tmp_path / "runs" / "sac-pure-s0" / "final_model.zip", device="cpu")
    assert model.lr_schedule(0.5) == pytest.approx(5e-4)
    # SB3 sets the rate before each update from the progress so far: the last update of the
    # run is at progress_remaining <= 2 / 400 vector steps (a constant rate would stay at 1e-3)
    for opt in (model.actor.optimizer, model.critic.optimizer, model.ent_coef_optimizer):
        assert 0 <= opt.param_groups[0]["lr"] <= 1e-3 * 2 / 400


def test_learning_curves_draw_the_expert_on_each_curves_own_scenario(tmp_path):
    """Pure runs are evaluated on paper-nominal, residual runs on paper-abrupt: the expert's
    level in the learning-curve CSV is the one of the scenario each curve was measured on."""
    from experiments import tabulate
    from experiments._provenance import provenance

    levels = {"paper-nominal": 0.05, "paper-abrupt": 0.06}
    out = tmp_path / "learning_curves.png"
    assert tabulate.learning_figure(ROOT / "results" / "models", levels, out, provenance("t", [0]))
    curves = pd.read_csv(out.with_suffix(".csv"), comment="#")
    # the distribution-trained runs learn on the suite-train mixture: no single expert level
    mixture = curves["eval_scenario"] == "suite-train"
    assert set(curves.loc[~mixture, "eval_scenario"]) == set(levels)
    assert curves.loc[mixture, "expert_tanh_rmse_all"].isna().all()
    np.testing.assert_array_equal(curves.loc[~mixture, "expert_tanh_rmse_all"],
                                  curves.loc[~mixture, "eval_scenario"].map(levels))
    pure = curves["controller"].str.endswith("-pure")
    assert (curves.loc[pure & ~mixture, "eval_scenario"] == "paper-nominal").all()
    assert (pure & mixture).any()  # ppo-suite-pure learns on the mixture
    assert out.exists()


def test_trained_agent_continues_a_published_run(tmp_path):
    """``--trained-agent``: the continuation starts from the parent's weights, counts the
    parent's steps and wall time, and publishes the parent's curve followed by its own."""
    import torch
    from stable_baselines3 import SAC

    hp = _small_hyperparams(tmp_path, "sac")
    common = ["--algo", "sac", "--no-residual", "--n-envs", "2", "--eval-freq", "200",
              "--checkpoint-freq", "100000", "--out-dir", str(tmp_path / "runs"),
              "--models-dir", str(tmp_path / "models"), "--publish", "--hyperparams", str(hp)]
    train.main(common + ["--seed", "0", "--timesteps", "600"])
    parent = tmp_path / "models" / "sac-pure-s0"
    parent_cfg = json.loads((parent / "config.json").read_text())
    # a continuation with no gradient step (learning_starts beyond its budget) keeps the weights
    table = yaml.safe_load(hp.read_text())
    table[train.PURE_ENV].update(learning_starts=10_000, learning_rate="lin_1e-4")
    hp2 = tmp_path / "continue.yml"
    hp2.write_text(yaml.safe_dump(table))
    cont = common[:-1] + [str(hp2), "--seed", "1", "--timesteps", "400",
                          "--trained-agent", str(parent), "--run-name", "cont"]
    train.main(cont)
    a, b = SAC.load(parent / "model.zip", device="cpu"), SAC.load(tmp_path / "models" / "cont" / "model.zip", device="cpu")
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert torch.equal(a.log_ent_coef, b.log_ent_coef)
    assert b.lr_schedule(0.5) == pytest.approx(5e-5)  # the file's schedule, not the saved one
    cfg = json.loads((tmp_path / "models" / "cont" / "config.json").read_text())
    tr = cfg["training"]
    assert tr["num_timesteps"] == 400
    assert tr["total_timesteps"] == 400 + parent_cfg["training"]["num_timesteps"]
    assert tr["total_wall_time_s"] > parent_cfg["training"]["wall_time_s"]
    assert cfg["trained_agent"]["run"] == "sac-pure-s0"
    assert cfg["trained_agent"]["config"]["args"] == parent_cfg["args"]
    curve = pd.read_csv(tmp_path / "models" / "cont" / "learning_curve.csv", comment="#")
    n_parent = len(pd.read_csv(parent / "learning_curve.csv", comment="#"))
    assert n_parent >= 1 and len(curve) > n_parent
    assert curve["timesteps"].is_monotonic_increasing
    assert curve["timesteps"].iloc[-1] == tr["total_timesteps"]
    from experiments import tabulate

    bud = tabulate.budgets(tmp_path / "models")
    assert bud.loc["sac-pure", "train_steps"] == pytest.approx((600 + 1000) / 2)  # s0 and cont
    with pytest.raises(ValueError, match="trained_agent"):
        train.TrainArgs(trained_agent=str(tmp_path / "nowhere"))


def test_trained_agent_continues_a_ppo_run_with_its_vecnormalize(tmp_path):
    """PPO ``--trained-agent``: the parent's weights and VecNormalize statistics are the start
    (the statistics keep counting from the parent's, not from a fresh normaliser)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    hp = _small_hyperparams(tmp_path, "ppo")
    common = ["--algo", "ppo", "--no-residual", "--n-envs", "2", "--eval-freq", "100000",
              "--checkpoint-freq", "100000", "--out-dir", str(tmp_path / "runs"),
              "--models-dir", str(tmp_path / "models"), "--publish"]
    train.main(common + ["--hyperparams", str(hp), "--seed", "0", "--timesteps", "512"])
    parent = tmp_path / "models" / "ppo-pure-s0"
    # a continuation at a vanishing learning rate: the weights stay the parent's
    table = yaml.safe_load(hp.read_text())
    table[train.PURE_ENV].update(learning_rate=1e-12)
    hp2 = tmp_path / "continue.yml"
    hp2.write_text(yaml.safe_dump(table))
    train.main(common + ["--hyperparams", str(hp2), "--seed", "1", "--timesteps", "256",
                         "--trained-agent", str(parent), "--run-name", "cont"])
    child = tmp_path / "models" / "cont"
    a, b = PPO.load(parent / "model.zip", device="cpu"), PPO.load(child / "model.zip", device="cpu")
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=0, atol=1e-6)
    assert b.learning_rate == pytest.approx(1e-12)

    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    dummy = DummyVecEnv([lambda: gym.make("QuadSMC-v0")])
    n_parent = VecNormalize.load(str(parent / "vecnormalize.pkl"), dummy).obs_rms.count
    n_child = VecNormalize.load(str(child / "vecnormalize.pkl"), dummy).obs_rms.count
    assert n_parent >= 512
    assert n_child >= n_parent + 256  # continued the parent's statistics
    tr = json.loads((child / "config.json").read_text())["training"]
    parent_steps = json.loads((parent / "config.json").read_text())["training"]["num_timesteps"]
    assert tr["total_timesteps"] == tr["num_timesteps"] + parent_steps


def test_actor_average_is_the_uniform_mean_or_the_ema():
    """``ActorAverage`` (``torch.optim.swa_utils.AveragedModel``): SWA is the arithmetic mean
    of the snapshots, an EMA follows its recursion from the first snapshot (numpy in float64,
    float32 tolerance), and a saved state continues exactly, snapshot count included."""
    import torch

    layer = torch.nn.Linear(3, 2)
    rng = np.random.default_rng(0)
    snaps = [(rng.normal(size=(2, 3)).astype(np.float32), rng.normal(size=2).astype(np.float32))
             for _ in range(7)]
    swa, ema = callbacks.ActorAverage(), callbacks.ActorAverage(decay=0.9)
    resumed = callbacks.ActorAverage(decay=0.9)
    for k, (w, b) in enumerate(snaps):
        with torch.no_grad():
            layer.weight.copy_(torch.as_tensor(w))
            layer.bias.copy_(torch.as_tensor(b))
        swa.update(layer)
        ema.update(layer)
        if k == 3:  # a checkpoint: a fresh average loads the state and carries on
            resumed.load_state_dict(ema.state_dict(), layer)
            assert resumed.n == 4
        elif k > 3:
            resumed.update(layer)
    weights = np.array([w for w, _ in snaps], dtype=np.float64)
    np.testing.assert_allclose(swa.average.module.weight.detach().numpy(), weights.mean(axis=0),
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(swa.average.module.bias.detach().numpy(),
                               np.mean([b for _, b in snaps], axis=0, dtype=np.float64),
                               rtol=1e-6, atol=1e-7)
    expect = weights[0]
    for w in weights[1:]:
        expect = 0.9 * expect + 0.1 * w
    np.testing.assert_allclose(ema.average.module.weight.detach().numpy(), expect, rtol=1e-5,
                               atol=1e-7)
    assert swa.n == ema.n == resumed.n == 7
    for a, b in zip(ema.average.module.parameters(), resumed.average.module.parameters(),
                    strict=True):
        assert torch.equal(a, b)
    swa.copy_to(layer)
    np.testing.assert_allclose(layer.weight.detach().numpy(), weights.mean(axis=0), rtol=1e-6,
                               atol=1e-7)
    with pytest.raises(RuntimeError, match="no snapshot"):
        callbacks.ActorAverage().copy_to(layer)
    for bad in (1.0, 0.0, "slow", True):
        with pytest.raises(ValueError, match=r"ActorAverage\.decay"):
            callbacks.ActorAverage(decay=bad)
    for bad in (-5, "many", True, 2.5):
        with pytest.raises(ValueError, match=r"ActorAverage\.start"):
            callbacks.ActorAverage(start=bad)
    assert callbacks.ActorAverage(decay="0.999").decay == 0.999
    assert callbacks.ActorAverage(start="3e5").start == 300000
    with pytest.raises(TypeError):
        callbacks.ActorAverage(begin=5)


def test_averaged_model_against_the_former_running_mean():
    """The former hand-written running mean ``avg += (p - avg) / (n + 1)`` (in float32, the
    one the shipped pure SAC models were averaged with) and ``AveragedModel``'s agree over a
    long run of snapshots (on x86 CPUs bit for bit; the test allows float32 rounding, which
    depends on the kernels)."""
    import torch

    layer = torch.nn.Linear(16, 16)
    rng = np.random.default_rng(1)
    avg = callbacks.ActorAverage()
    mean = None
    for k in range(2000):
        with torch.no_grad():
            layer.weight.copy_(torch.as_tensor(rng.normal(size=(16, 16)).astype(np.float32)))
        avg.update(layer)
        p = layer.weight.detach().clone()
        mean = p if mean is None else mean + (p - mean) / (k + 1)
    np.testing.assert_allclose(avg.average.module.weight.detach().numpy(), mean.numpy(),
                               rtol=0, atol=1e-5)


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_actor_average_is_published_and_survives_a_resume(tmp_path, algo):
    """With ``actor_average`` the published policy is the average (the raw last one stays in
    the run folder, the critics are untouched), and ``--resume`` continues the average from
    the checkpoint (the snapshot count of the resumed run is the uninterrupted run's)."""
    import torch
    from stable_baselines3 import PPO, SAC

    table = yaml.safe_load(_small_hyperparams(tmp_path, algo).read_text())
    table[train.PURE_ENV]["callback"] = [
        {"experiments._training.callbacks.ActorAverage": {"start": 256, "decay": None}}]
    hp = tmp_path / "avg.yml"
    hp.write_text(yaml.safe_dump(table))
    common = ["--algo", algo, "--no-residual", "--n-envs", "2", "--eval-freq", "100000",
              "--checkpoint-freq", "512", "--out-dir", str(tmp_path / "runs"),
              "--models-dir", str(tmp_path / "models"), "--hyperparams", str(hp), "--seed", "0"]
    train.main(common + ["--timesteps", "512"])
    run = tmp_path / "runs" / f"{algo}-pure-s0"
    assert (run / "checkpoints" / "rl_model_actor_average_512_steps.pt").exists()
    progress = train.main(common + ["--timesteps", "1024", "--resume", "--publish"])
    assert progress["resumes"] == [512]
    # vector steps at 256, 258, ..., 1024 env steps
    assert progress["actor_average"] == {"start": 256, "decay": None, "snapshots": (1024 - 256) // 2 + 1}
    cls = SAC if algo == "sac" else PPO
    raw = cls.load(run / "final_model_raw.zip", device="cpu")
    pub = cls.load(tmp_path / "models" / f"{algo}-pure-s0" / "model.zip", device="cpu")
    module = callbacks.averaged_module
    assert any(not torch.equal(a, b) for a, b in zip(module(raw).parameters(),
                                                     module(pub).parameters(), strict=True))
    if algo == "sac":
        for a, b in zip(raw.critic.parameters(), pub.critic.parameters(), strict=True):
            assert torch.equal(a, b)
    cfg = json.loads((tmp_path / "models" / f"{algo}-pure-s0" / "config.json").read_text())
    assert cfg["training"]["actor_average"]["snapshots"] == progress["actor_average"]["snapshots"]
    (run / "checkpoints" / "rl_model_actor_average_1024_steps.pt").unlink()
    with pytest.raises(RunFileError, match="rl_model_actor_average_1024_steps.pt"):
        train.main(common + ["--timesteps", "1536", "--resume"])


def _flat_resolution(block: dict) -> dict:
    """The settings the former flat block format resolved to (its project keys at the top of
    the block, wrappers as ``module:Class``), as ``experiments.train`` read it."""
    from quadsmc_gym.wrappers import load_entry_point

    hp = dict(block)
    out = {"n_envs": int(hp.pop("n_envs", 1)), "timesteps": int(float(hp.pop("n_timesteps")))}
    wrappers = hp.pop("env_wrapper", None)
    out["env_wrapper"] = wrappers
    out["eval_env_wrapper"] = hp.pop("eval_env_wrapper", wrappers)
    out["env_kwargs"] = dict(hp.pop("env_kwargs", None) or {})
    out["policy"] = hp.pop("policy", "MlpPolicy")
    out["normalize"] = hyperparams.normalize_kwargs(hp)
    hp.pop("normalize", None)
    out["residual_init"] = bool(hp.pop("residual_init", False))
    out["residual_log_std"] = hp.pop("residual_log_std", None)
    out["warmstart_steps"] = int(hp.pop("warmstart_steps", 0))
    out["actor_delay"] = int(hp.pop("actor_delay", 0))
    out["warmstart_noise"] = float(hp.pop("warmstart_noise", 0.0))
    spec = hp.pop("actor_average", None)
    out["actor_average"] = None if not spec else {"start": int(float(spec["start"])),
                                                  "decay": spec.get("decay")}
    out["imitation"] = None  # no former-format key: imitation came with the rl-zoo3 format
    if isinstance(hp.get("policy_kwargs"), str):
        hp["policy_kwargs"] = hyperparams.eval_expr(hp["policy_kwargs"])
    for key in hyperparams.SCHEDULED_KEYS:
        if key in hp:
            hp[key] = hyperparams.schedule(key, hp[key])
    out["algo_kwargs"] = hp
    for key in ("env_wrapper", "eval_env_wrapper"):
        out[key] = [(load_entry_point(name), kw) for name, kw in hyperparams.entries(out[key], key)]
    return out


@pytest.mark.parametrize("algo", ["ppo", "sac"])
@pytest.mark.parametrize("env_id", ["QuadSMC-Residual-v0", "QuadSMC-v0"])
def test_rlzoo_format_resolves_to_the_former_settings(algo, env_id):
    """Every shipped block in rl-zoo3's callback format gives SB3 and the training the same
    hyperparameters, wrappers (same classes and kwargs) and recipe settings as the former
    flat format (tests/data/hyperparams-flat, the files the shipped models were trained with)."""
    import dataclasses

    old = yaml.safe_load((ROOT / "tests" / "data" / "hyperparams-flat" / f"{algo}.yml").read_text())
    expect = _flat_resolution(old[env_id])
    new = dataclasses.asdict(hyperparams.resolve(
        hyperparams.load_block(hyperparams.HYPERPARAMS_DIR / f"{algo}.yml", env_id)))
    assert new.pop("callbacks") == []
    # the shipped recipes vectorise as before (native == DummyVecEnv bit for bit), unstaggered
    assert (new.pop("vec_env"), new.pop("stagger_starts")) == ("native", False)
    for key in ("env_wrapper", "eval_env_wrapper"):
        new[key] = [(hyperparams.import_name(name, key), kw)
                    for name, kw in hyperparams.entries(new[key], key) if name != hyperparams.MONITOR]
    assert new == expect
    assert expect["algo_kwargs"]  # the comparison saw the SB3 kwargs


def test_hyperparameter_file_errors_name_the_entry(tmp_path):
    """rl-zoo3 names only: a ``module:Class`` wrapper or callback, an unknown class, a bad
    callback argument are ``ValueError``s naming the entry."""
    block = {"n_timesteps": 10, "env_wrapper": ["quadsmc_gym.wrappers:TrackingReward"]}
    with pytest.raises(ValueError, match=r"env_wrapper must be named 'module.Class'"):
        hyperparams.resolve(block)
    with pytest.raises(ValueError, match="quadsmc_gym.wrappers.NoSuchWrapper"):
        hyperparams.resolve({"n_timesteps": 10, "env_wrapper": "quadsmc_gym.wrappers.NoSuchWrapper"})
    with pytest.raises(ValueError, match=r"ExpertWarmStart\.steps"):
        hyperparams.resolve({"n_timesteps": 10, "callback": [
            {"experiments._training.callbacks.ExpertWarmStart": {"steps": -1}}]})
    with pytest.raises(ValueError, match="callback entries"):
        hyperparams.resolve({"n_timesteps": 10, "callback": [{"a.B": {}, "c.D": {}}]})
    other = hyperparams.resolve({"n_timesteps": 10, "callback": [
        "stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes"]})
    assert other.callbacks == [("stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes", {})]
    path = tmp_path / "both.yml"
    path.write_text(yaml.safe_dump({"QuadSMC-v0": {"n_timesteps": 1, "eval_env_wrapper": None},
                                    EVAL_SECTION: {"QuadSMC-v0": None}}))
    with pytest.raises(RunFileError, match="both"):
        hyperparams.load_block(path, "QuadSMC-v0")
    with pytest.raises(ValueError, match="n_timesteps"):
        hyperparams.resolve({"n_envs": 2})
    with pytest.raises(ValueError, match="vec_env"):
        hyperparams.resolve({"n_timesteps": 10, "vec_env": {"type": "subproc"}})
    with pytest.raises(ValueError, match="vec_env"):
        hyperparams.resolve({"n_timesteps": 10, "vec_env": {"stagger": True}})


def test_recipe_callbacks_act_on_untrained_models_only():
    """As rl-zoo3 runs them: ``ResidualInit`` zeroes a fresh policy at training start but not a
    trained one; ``ExpertWarmStart`` fills an empty buffer with expert transitions and leaves
    the envs where it stopped; ``ActorDelay`` freezes SAC's actor until its step."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env

    import quadsmc_gym  # noqa: F401

    venv = make_vec_env(lambda: gym.make("QuadSMC-Residual-v0", duration=0.2), n_envs=1, seed=0)
    ppo = PPO("MlpPolicy", venv, seed=0, n_steps=64, batch_size=64, n_epochs=1)
    sac = SAC("MlpPolicy", venv, seed=0, buffer_size=500, learning_starts=10_000)
    obs = venv.reset()
    for model in (ppo, sac):
        cb = callbacks.ResidualInit(log_std=-1.5)
        model._setup_learn(10)
        cb.init_callback(model)
        model._n_updates = 3  # a trained model: left alone
        cb.on_training_start({}, {})
        assert np.any(model.predict(obs, deterministic=True)[0] != 0)
        model._n_updates = 0
        cb.on_training_start({}, {})
        np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0],
                                      np.zeros((1, 6), np.float32))
    warm = callbacks.ExpertWarmStart(steps=30, noise=0.3)
    delay = callbacks.ActorDelay(steps=40)
    sac.learn(35, callback=[warm, delay])
    assert warm.taken == 30 and sac.replay_buffer.size() == 30 + 35
    acts = sac.replay_buffer.actions[:30, 0]
    assert np.all(acts[0::2] == 0) and np.all(np.abs(acts[1::2]).max(axis=-1) > 0)
    assert not any(p.requires_grad for p in sac.actor.parameters())  # 35 < 40 steps
    with torch.no_grad():
        assert float(sac.actor.log_std.bias.mean()) == pytest.approx(-1.5)
