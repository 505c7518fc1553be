"""rl-zoo3 runs the project's hyperparameter files as they are and loads exported runs.

``python -m rl_zoo3.train --conf-file experiments/hyperparams/<algo>.yml`` on both envs (a
short budget, ``-n``, and few envs), and ``rl_zoo3.enjoy --no-render`` on shipped runs
exported by ``experiments.export_zoo``.  Needs ``rl_zoo3`` (the ``dev`` extra).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import yaml

# rl_zoo3 is not imported here: importing it replaces Gymnasium's TimeLimit process-wide
# (rl_zoo3.gym_patches), which would change what every later test's gym.make builds
pytestmark = pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None,
                                reason="needs rl_zoo3 (the dev extra)")
pytest.importorskip("stable_baselines3")

from experiments import export_zoo  # noqa: E402
from experiments._provenance import repo_root  # noqa: E402

ROOT = repo_root()
ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")


@pytest.fixture
def get_wrapper_class():
    """``rl_zoo3.utils.get_wrapper_class``, with Gymnasium's ``TimeLimit`` restored afterwards
    (importing rl_zoo3 patches it process-wide)."""
    import gymnasium
    import gymnasium.envs.registration as registration
    import gymnasium.wrappers.common as common

    modules = (gymnasium.wrappers, common, registration)
    saved = [m.__dict__.get("TimeLimit", None) for m in modules]
    from rl_zoo3.utils import get_wrapper_class

    try:
        yield get_wrapper_class
    finally:
        for module, value in zip(modules, saved, strict=True):
            if value is None:
                module.__dict__.pop("TimeLimit", None)
            else:
                module.TimeLimit = value


def _zoo(module: str, *argv: str, timeout: float = 600) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", module, *argv], cwd=ROOT, env=ENV,
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


@pytest.mark.parametrize("algo", ["ppo", "sac"])
@pytest.mark.parametrize("env_id", ["QuadSMC-Residual-v0", "QuadSMC-v0"])
def test_rl_zoo3_trains_with_the_project_files(tmp_path, algo, env_id):
    """rl-zoo3 reads the file's wrappers (``module.Class``), callbacks and kwargs and trains;
    the saved config is the file's block."""
    logs = tmp_path / "logs"
    n_envs = "1" if (algo, env_id) == ("sac", "QuadSMC-Residual-v0") else "2"
    _zoo("rl_zoo3.train", "--algo", algo, "--env", env_id, "--gym-packages", "quadsmc_gym",
         "--conf-file", f"experiments/hyperparams/{algo}.yml", "-n", "2000",
         "--eval-freq", "-1", "--seed", "0", "--num-threads", "1", "-f", str(logs),
         "-params", f"n_envs:{n_envs}")
    exp = logs / algo / f"{env_id}_1"
    assert (exp / f"{env_id}.zip").is_file()
    saved = yaml.unsafe_load((exp / env_id / "config.yml").read_text())
    block = yaml.safe_load((ROOT / "experiments" / "hyperparams" / f"{algo}.yml").read_text())[env_id]
    saved = dict(saved)
    assert saved.pop("n_envs") == int(n_envs)
    block.pop("n_envs")
    assert saved == block
    if (algo, env_id) == ("sac", "QuadSMC-Residual-v0"):
        import torch
        from stable_baselines3 import SAC

        model = SAC.load(exp / f"{env_id}.zip", device="cpu")
        # ResidualInit zeroed the mean layer and ActorDelay (5000 steps > 2000) kept it there
        assert torch.count_nonzero(model.actor.mu.weight) == 0
        assert torch.count_nonzero(model.actor.mu.bias) == 0
        np.testing.assert_allclose(model.actor.log_std.bias.detach().numpy(), -1.5)
        # ExpertWarmStart's 10000 steps went through the envs before the 2000 trained ones
        monitor = pd.read_csv(next(exp.glob("*.monitor.csv")), skiprows=1)
        assert monitor["l"].sum() >= 10_000


def test_exported_shipped_runs_load_in_rl_zoo3_enjoy(tmp_path):
    """``experiments.export_zoo`` writes rl-zoo3's layout; ``rl_zoo3.enjoy --no-render`` loads
    a normalised residual PPO run and a pure SAC run and plays them."""
    logs = tmp_path / "logs"
    runs = [ROOT / "results" / "models" / r for r in ("ppo-resid-s0", "sac-pure-s0")]
    dests = export_zoo.main([str(r) for r in runs] + ["--out", str(logs), "--quiet"])
    ppo, sac = dests
    assert ppo == logs / "ppo" / "QuadSMC-Residual-v0_1"
    assert (ppo / "QuadSMC-Residual-v0" / "vecnormalize.pkl").is_file()
    assert not (sac / "QuadSMC-v0" / "vecnormalize.pkl").exists()
    cfg = yaml.safe_load((sac / "QuadSMC-v0" / "config.yml").read_text())
    assert [next(iter(w)) for w in cfg["env_wrapper"]] == ["quadsmc_gym.wrappers.TrackingReward"]
    assert not set(export_zoo.PROJECT_KEYS) & set(cfg)
    args = yaml.safe_load((sac / "QuadSMC-v0" / "args.yml").read_text())
    assert args["env_kwargs"] == {"scenario": "paper-nominal"} and args["algo"] == "sac"
    for algo, env_id in (("ppo", "QuadSMC-Residual-v0"), ("sac", "QuadSMC-v0")):
        out = _zoo("rl_zoo3.enjoy", "--algo", algo, "--env", env_id, "--gym-packages",
                   "quadsmc_gym", "-f", str(logs), "--no-render", "-n", "50", timeout=300)
        assert f"{env_id}_1" in out.stdout
    # a second export takes the next id; an explicit existing id needs --overwrite
    assert export_zoo.main([str(runs[1]), "--out", str(logs), "--quiet"])[0].name == "QuadSMC-v0_2"
    with pytest.raises(FileExistsError, match="--overwrite"):
        export_zoo.main([str(runs[1]), "--out", str(logs), "--exp-id", "1", "--quiet"])
    export_zoo.main([str(runs[1]), "--out", str(logs), "--exp-id", "1", "--overwrite", "--quiet"])


def test_export_refuses_a_folder_without_a_model(tmp_path):
    from baselines.runfiles import RunFileError

    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(RunFileError, match="config.json"):
        export_zoo.export_run(run, tmp_path / "logs")
    (run / "config.json").write_text('{"args": {"algo": "ppo", "seed": 0}, "env_id": "QuadSMC-v0"}')
    with pytest.raises(RunFileError, match="final_model.zip"):
        export_zoo.export_run(run, tmp_path / "logs")
    assert export_zoo.cli([str(run), "--out", str(tmp_path / "logs")]) == 2
    assert not (tmp_path / "logs").exists()


def test_zoo_config_converts_the_former_wrapper_names():
    cfg = {"hyperparams": {"env_wrapper": [{"quadsmc_gym.wrappers:EarlyTermination": {}}],
                           "residual_init": True, "actor_average": {"start": 1}, "gamma": 0.9}}
    assert export_zoo.zoo_config(cfg) == {
        "env_wrapper": [{"quadsmc_gym.wrappers.EarlyTermination": {}}], "gamma": 0.9}


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_rl_zoo3_envs_count_the_episodes_early_termination_ends(algo, get_wrapper_class):
    """rl-zoo3 builds its envs with its ``Monitor`` innermost; the pure blocks' wrapper lists
    end with a ``Monitor`` so that an episode ended by ``EarlyTermination`` is an episode (in
    ``info["episode"]``, what rl-zoo3's evaluation and logs count)."""
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    import quadsmc_gym  # noqa: F401

    block = yaml.safe_load((ROOT / "experiments" / "hyperparams" / f"{algo}.yml").read_text())["QuadSMC-v0"]
    for kw in block["env_wrapper"]:  # a tight limit, so that the episode ends within steps
        if isinstance(kw, dict) and "quadsmc_gym.wrappers.EarlyTermination" in kw:
            kw["quadsmc_gym.wrappers.EarlyTermination"]["angular_rate"] = 0.3
    venv = make_vec_env(lambda **k: gym.make("QuadSMC-v0", **k), n_envs=1, seed=0,
                        env_kwargs=block["env_kwargs"], wrapper_class=get_wrapper_class(block))
    venv.reset()
    for k in range(300):  # noqa: B007 (k is read after the loop)
        _, _, done, infos = venv.step(np.array([[0, 0, 0, 1, 0, 0]], np.float32))
        if done[0]:
            break
    assert done[0] and k < 20 and infos[0]["termination_reason"].startswith("early termination")
    assert infos[0]["episode"]["l"] == k + 1
