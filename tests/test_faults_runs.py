"""Faults of the training side: what ``experiments.train`` writes, refuses and reports.

* nothing shipped is overwritten by accident (a smoke training from a clean clone leaves
  ``git status`` clean; ``--publish`` onto a published run needs ``--overwrite``);
* a run is loaded whole or refused (``--resume``, ``--trained-agent``): every corrupt or
  missing file and every mismatch of algorithm / env id / residual / normalisation raises a
  :class:`~baselines.runfiles.RunFileError` naming the file and the part, before anything is
  trained or written;
* training prints progress by default and nothing with ``--quiet``.

Every training here is tiny (PPO ``n_steps`` 64, a few hundred steps, one env).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("stable_baselines3")

from baselines.runfiles import (  # noqa: E402
    RunFileError,
    check_model_algo,
    load_replay_buffer,
    load_sb3_model,
    load_vecnormalize,
    model_algo,
    read_model_data,
    read_pickle,
)
from experiments import train  # noqa: E402
from experiments._provenance import repo_root  # noqa: E402
from experiments._training.callbacks import hms, progress_line  # noqa: E402
from experiments._training.hyperparams import (  # noqa: E402
    EVAL_SECTION,
    callback_kwargs,
    remove_callback,
)

ROOT = repo_root()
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
