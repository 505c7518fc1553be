"""experiments.sweep: grid expansion, the local and Ray backends on a tiny real sweep, and
resumption after a sweep is killed midway."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from experiments import evaluate, sweep, tabulate, train  # noqa: E402
from experiments._provenance import read_csv, repo_root  # noqa: E402
from experiments._training.hyperparams import EVAL_SECTION, callback_kwargs  # noqa: E402

ROOT = repo_root()
DURATION = 1.0  # s: env episodes (training and evaluation) of 100 control steps


def _tiny_hyperparams(tmp_path: Path, algo: str) -> str:
    """The shipped hyperparameters with tiny rollouts and buffers (same keys and code paths)."""
    table = yaml.safe_load((train.HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    for env_id, block in table.items():
        if env_id == EVAL_SECTION:
            continue
        block["n_envs"] = 1
        if algo == "ppo":
            block.update(n_steps=64, batch_size=64, n_epochs=1)
        else:
            block.update(buffer_size=2000, batch_size=32,
                         learning_starts=min(int(block.get("learning_starts", 0)), 50))
            for name in ("ExpertWarmStart", "ActorDelay"):
                kw = callback_kwargs(block, name)
                if kw is not None:
                    kw["steps"] = min(int(kw["steps"]), 50)
    path = tmp_path / f"tiny-{algo}.yml"
    path.write_text(yaml.safe_dump(table))
    return str(path)


def _spec(tmp_path: Path, algos=("ppo", "sac"), seeds=(0, 1), timesteps=256) -> dict:
    return {
        "name": "tiny",
        "train": {"checkpoint_freq": 128, "eval_freq": 128},
        "evaluate": {"scenarios": ["paper-abrupt", "heldout-random-step"], "episodes": 2},
        "grid": [{"algo": a, "hyperparams": _tiny_hyperparams(tmp_path, a), "residual": True,
                  "seed": list(seeds), "timesteps": timesteps,
                  "env_kwargs": {"duration": DURATION}} for a in algos],
    }


def _write_spec(path: Path, spec: dict) -> str:
    path.write_text(yaml.safe_dump(spec))
    return str(path)


def _mtimes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")
            if p.is_file()}


# ---- expansion (no training) ------------------------------------------------------------------
def test_grid_expansion_and_validation(tmp_path):
    spec = {"grid": {"algo": ["ppo", "sac"], "residual": [True, False],
                     "residual_scale": [0.1, 0.2], "seed": [0, 1], "scenario": "paper-nominal"}}
    s = sweep.expand(spec, "demo.yaml")
    # residual: 2 algos x 2 lambdas x 2 seeds; pure: lambda dropped, duplicates merged
    assert len(s.trials) == 2 * 2 * 2 + 2 * 2
    assert s.name == "demo" and s.out == "runs/sweeps/demo"
    ids = [t.trial_id for t in s.trials]
    assert len(set(ids)) == len(ids)
    for t in s.trials:
        kw = t.config["env_kwargs"]
        assert kw["scenario"] == "paper-nominal"
        assert ("residual_scale" in kw) == t.config["residual"]
        assert t.trial_id.startswith(f"{t.base}-s{t.config['seed']}-")
        args = t.train_args(tmp_path)
        assert json.loads(args.env_kwargs) == kw and not args.publish
        assert args.run_dir == tmp_path / t.trial_id / "train"
    labels = sweep.controller_labels(s.trials)
    assert {labels[t.trial_id] for t in s.trials} == {
        "ppo-resid-lam0.1", "ppo-resid-lam0.2", "sac-resid-lam0.1", "sac-resid-lam0.2",
        "ppo-pure", "sac-pure"}
    # the id depends on the trial's own config only, not on the rest of the grid
    one = sweep.expand({"grid": {"algo": "ppo", "residual_scale": 0.1, "seed": 1,
                                 "scenario": "paper-nominal"}})
    assert one.trials[0].trial_id in ids
    for bad, match in (({"grid": {"algo": "a2c"}}, "algo"),
                       ({"grid": {"seed": [0], "lr": [1e-3]}}, "unknown keys"),
                       ({"grid": {"residual_scale": 1.5}}, "residual_scale"),
                       ({"grid": {"seed": []}}, "empty"),
                       ({"grid": {"run_name": "x"}}, "unknown keys"),
                       ({"grid": []}, "grid"),
                       ({"grid": {"seed": 0}, "evaluate": {"scenarios": ["nope"]}}, "nope")):
        with pytest.raises((ValueError, KeyError), match=match):
            sweep.expand(bad)


def test_benchmark_sweeps_reproduce_the_shipped_runs():
    """experiments/sweeps/benchmark.yaml (the paper-trained runs) and suite.yaml (the
    distribution-trained ones) together train exactly the runs of results/models."""
    def key(c):
        return (c["algo"], c["residual"], c["seed"], c["timesteps"], c["checkpoint_freq"],
                c["eval_freq"], c.get("hyperparams") or "")

    s = sweep.load("experiments/sweeps/benchmark.yaml")
    suite = sweep.load("experiments/sweeps/suite.yaml")
    got = sorted(key(t.config) for t in (*s.trials, *suite.trials))
    shipped = []
    for cfg_path in sorted((ROOT / "results" / "models").glob("*/config.json")):
        a = json.loads(cfg_path.read_text())["args"]
        assert json.loads(a["env_kwargs"]) == {} and a["n_envs"] == 0
        shipped.append(key(a))
    assert shipped and got == sorted(shipped)
    assert {t.config.get("hyperparams") for t in suite.trials} == {
        "experiments/hyperparams/ppo-suite.yml", "experiments/hyperparams/ppo-suite-gated.yml",
        "experiments/hyperparams/ppo-suite-guarded.yml", "experiments/hyperparams/ppo-suite-pure.yml",
        "experiments/hyperparams/sac-suite-guarded.yml",
        "experiments/hyperparams/sac-suite-pure.yml", "experiments/hyperparams/ppo-suite-dagger.yml"}
    assert {t.config["env_kwargs"] == {} for t in s.trials} == {True}
    assert set(sweep.controller_labels(s.trials).values()) == {
        "ppo-resid", "ppo-pure", "sac-resid", "sac-pure"}
    assert s.trials[0].evaluate["scenarios"] == list(evaluate.SCENARIOS)
    assert suite.trials[0].evaluate["scenarios"] == list(evaluate.SCENARIOS)


def test_sweep_module_does_not_import_ray():
    code = ("import sys, experiments.sweep as s; s.load('experiments/sweeps/benchmark.yaml'); "
            "assert 'ray' not in sys.modules")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr


# ---- tiny real sweeps --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    cfg = _write_spec(tmp / "tiny.yaml", _spec(tmp))
    out = tmp / "local"
    t0 = time.perf_counter()
    result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=2))
    return tmp, cfg, out, result, time.perf_counter() - t0


def test_local_sweep(local_sweep):
    tmp, cfg, out, result, _ = local_sweep
    s = sweep.load(cfg)
    assert len(s.trials) == 4 and result["failed"] == []
    table = read_csv(out / "metrics.csv")
    # evaluate's schema, one row per (trial, scenario, episode): 1 + 2 episodes per trial
    for col in ("controller", "kind", "algo", "train_seed", "run", "scenario", "episode", "seed",
                "rmse_x", "rmse_psi", "effort", "chattering", "failed", "trial"):
        assert col in table.columns, col
    assert len(table) == 4 * 3
    assert set(table["trial"]) == {t.trial_id for t in s.trials} == set(table["run"])
    assert set(table["controller"]) == {"ppo-resid", "sac-resid"}
    assert sorted(table.groupby("controller")["train_seed"].nunique()) == [2, 2]
    assert np.isfinite(table["rmse_x"]).all()
    for t in s.trials:
        tdir = out / t.trial_id
        rec = json.loads((tdir / "trial.json").read_text())
        assert rec["config"] == json.loads(json.dumps(t.config)) and rec["seed"] == t.config["seed"]
        assert rec["provenance"]["commit"] and rec["provenance"]["versions"]["torch"]
        assert rec["train_command"].startswith("python -m experiments.train")
        done = json.loads((tdir / "done.json").read_text())
        assert done["num_timesteps"] >= 256 and done["state_at_start"] == "new"
        assert (out / "models" / t.trial_id / "model.zip").exists()
        assert sweep.trial_state(out, t) == "done"
    # tabulate reads the gathered CSV as it reads results/eval/metrics.csv
    tab = tabulate.main(tabulate.TabulateArgs(eval_dir=str(out), models_dir=str(out / "models"),
                                              out_dir=str(tmp / "tab")))
    assert list(tab.index) == ["ppo-resid", "sac-resid"]
    assert (tab["n_seeds"] == 2).all() and (tab["train_steps"] >= 256).all()
    # a rerun skips every finished trial and touches none of its files
    before = {t.trial_id: _mtimes(out / t.trial_id) for t in s.trials}
    again = sweep.main(sweep.SweepArgs(config=cfg, out=str(out)))
    assert set(again["states"].values()) == {"done"}
    assert {t.trial_id: _mtimes(out / t.trial_id) for t in s.trials} == before


def test_ray_backend_matches_local(local_sweep):
    ray = pytest.importorskip("ray")
    tmp, cfg, out_local, _, _ = local_sweep
    out = tmp / "ray"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), backend="ray"))
        assert ray.is_initialized()  # an instance the caller started is left running
    finally:
        ray.shutdown()
    assert result["failed"] == []
    local = read_csv(out_local / "metrics.csv")
    remote = read_csv(out / "metrics.csv")
    assert list(remote.columns) == list(local.columns)
    key = ["trial", "scenario", "episode"]
    local, remote = local.sort_values(key, ignore_index=True), remote.sort_values(key, ignore_index=True)
    assert list(remote["trial"]) == list(local["trial"])
    # same seeds, same code: the same policies and metrics whatever the backend
    np.testing.assert_allclose(remote["rmse_x"], local["rmse_x"], rtol=1e-5)


def test_killed_sweep_resumes_without_redoing_finished_trials(tmp_path):
    """Kill a sweep once one trial is done and the next has a checkpoint; rerun it."""
    total = 2048  # PPO steps of each trial; the kill comes after its first checkpoint (128)
    cfg = _write_spec(tmp_path / "kill.yaml", _spec(tmp_path, algos=("ppo",), timesteps=total))
    first, second = sweep.load(cfg).trials
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "experiments.sweep", cfg, "--out", str(out), "--max-parallel", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)  # its own group: the pool worker dies too
    marker = out / second.trial_id / "train" / "checkpoints" / "latest.json"
    try:
        deadline = time.time() + 80
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.time() < deadline, "no checkpoint of the second trial within 80 s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    deadline = time.time() + 20  # the killed worker's lock goes with its last file handle
    while sweep.lock_holder(out, second) is not None:
        assert time.time() < deadline, "the killed worker still holds the trial's lock"
        time.sleep(0.05)
    assert sweep.trial_state(out, first) == "done"
    assert sweep.trial_state(out, second) == "resume", "the second trial ended before the kill"
    killed_at = json.loads(marker.read_text())["steps"]
    before = _mtimes(out / first.trial_id), _mtimes(out / "models" / first.trial_id)
    result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=1))
    assert result["states"] == {first.trial_id: "done", second.trial_id: "resume"}
    # the finished trial was not redone: none of its files (nor its published model) touched
    assert (_mtimes(out / first.trial_id), _mtimes(out / "models" / first.trial_id)) == before
    done = json.loads((out / second.trial_id / "done.json").read_text())
    assert done["state_at_start"] == "resume" and done["resumes"][0] >= killed_at > 0
    assert done["num_timesteps"] == total
    table = read_csv(out / "metrics.csv")
    assert set(table["trial"]) == {first.trial_id, second.trial_id} and len(table) == 2 * 3


def test_sweep_then_stage_continues_the_first_stage(tmp_path):
    """A grid ``then:`` trains a second stage with ``--trained-agent`` on the first stage's
    policy; the trial publishes the second, counting both stages' steps."""
    tiny = _tiny_hyperparams(tmp_path, "sac")
    table = yaml.safe_load(Path(tiny).read_text())
    table["QuadSMC-Residual-v0"]["learning_rate"] = "lin_1e-5"
    second = tmp_path / "then.yml"
    second.write_text(yaml.safe_dump(table))
    spec = {"name": "chain", "train": {"checkpoint_freq": 128, "eval_freq": 64},
            "evaluate": {"scenarios": ["paper-abrupt"], "episodes": 1},
            "grid": {"algo": "sac", "residual": True, "seed": 0, "timesteps": 128,
                     "hyperparams": tiny, "env_kwargs": {"duration": DURATION},
                     "then": {"hyperparams": str(second), "timesteps": 96}}}
    cfg = _write_spec(tmp_path / "chain.yaml", spec)
    (trial,) = sweep.load(cfg).trials
    assert set(trial.hyperparams) == {"first", "then"}
    assert trial.hyperparams["then"]["learning_rate"] == "lin_1e-5"
    out = tmp_path / "out"
    result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=1))
    assert result["failed"] == []
    published = json.loads((out / "models" / trial.trial_id / "config.json").read_text())
    assert published["args"]["trained_agent"] == str(out / trial.trial_id / "stage1")
    assert published["trained_agent"]["config"]["args"]["timesteps"] == 128
    assert published["training"]["num_timesteps"] == 96
    assert published["training"]["total_timesteps"] == 128 + 96
    done = json.loads((out / trial.trial_id / "done.json").read_text())
    assert done["num_timesteps"] == 128 + 96
    assert set(read_csv(out / "metrics.csv")["timesteps"]) == {128 + 96}
    assert sweep.trial_state(out, trial) == "done"
    record = json.loads((out / trial.trial_id / "trial.json").read_text())
    assert record["train_args"]["timesteps"] == 128 and record["then_train_args"]["timesteps"] == 96
    assert "--trained-agent" in record["then_train_command"]
    assert str(second) in record["then_train_command"]
    with pytest.raises(ValueError, match="grid.then"):
        sweep.expand({"grid": {"algo": "sac", "then": {"seed": 3}}})
