"""Fault injection for the evaluation path: a run is loaded whole or refused, naming the file."""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from baselines import RunFileError, load_policy

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "results" / "models" / "ppo-resid-s0"
pytestmark = pytest.mark.skipif(not (SHIPPED / "vecnormalize.pkl").exists(),
                                reason="no shipped normalising run")


@pytest.fixture
def run(tmp_path) -> Path:
    """A copy of a shipped PPO run (it normalises its observations)."""
    dest = tmp_path / "models" / SHIPPED.name
    dest.mkdir(parents=True)
    for name in ("model.zip", "config.json", "vecnormalize.pkl"):
        shutil.copy2(SHIPPED / name, dest / name)
    return dest


def _refused(run: Path, name: str, match: str) -> RunFileError:
    with pytest.raises(RunFileError, match=match) as info:
        load_policy(run)
    assert info.value.path == run / name and str(run / name) in str(info.value)
    return info.value


def test_the_intact_copy_loads(run):
    assert load_policy(run).vecnormalize is not None


def test_missing_vecnormalize(run):
    (run / "vecnormalize.pkl").unlink()
    _refused(run, "vecnormalize.pkl", "normalisation statistics are missing.*normalize")


@pytest.mark.parametrize("size", [0, 1, 100])
def test_truncated_vecnormalize(run, size):
    p = run / "vecnormalize.pkl"
    p.write_bytes(p.read_bytes()[:size])
    _refused(run, "vecnormalize.pkl", "cut short|corrupt")


def test_garbage_vecnormalize(run):
    (run / "vecnormalize.pkl").write_bytes(b"not a pickle at all")
    _refused(run, "vecnormalize.pkl", "corrupt")


def test_vecnormalize_of_something_else(run):
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps({"mean": [0.0]}))
    _refused(run, "vecnormalize.pkl", "not a VecNormalize")


def test_vecnormalize_of_another_observation_size(run):
    import numpy as np

    vn = pickle.loads((run / "vecnormalize.pkl").read_bytes())
    vn.obs_rms.mean = np.zeros(33)
    vn.obs_rms.var = np.ones(33)
    vn.venv, vn.class_attributes, vn.returns = None, {}, None  # what __getstate__ drops
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(vn))
    _refused(run, "vecnormalize.pkl", r"shape \(33,\)")


def test_corrupt_config(run):
    p = run / "config.json"
    p.write_text(p.read_text()[:200])
    _refused(run, "config.json", "not valid JSON")


def test_config_without_args(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    del cfg["args"]
    p.write_text(json.dumps(cfg))
    _refused(run, "config.json", "'args'")


def test_config_with_an_unknown_algorithm(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    cfg["args"]["algo"] = "dqn"
    p.write_text(json.dumps(cfg))
    _refused(run, "config.json", "args.algo must be one of")


def test_config_with_a_bad_normalize(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    cfg["hyperparams"]["normalize"] = "maybe"
    p.write_text(json.dumps(cfg))
    _refused(run, "config.json", "hyperparams.normalize")


def test_missing_model(run):
    (run / "model.zip").unlink()
    _refused(run, "model.zip", "missing")


def test_truncated_model(run):
    p = run / "model.zip"
    p.write_bytes(p.read_bytes()[:1000])
    _refused(run, "model.zip", "not a zip archive")


def test_model_of_another_algorithm(run):
    p = run / "config.json"
    cfg = json.loads(p.read_text())
    cfg["args"]["algo"] = "sac"
    p.write_text(json.dumps(cfg))
    _refused(run, "model.zip", "holds a PPO policy, but the algorithm asked for is SAC")


def test_missing_run_folder(tmp_path):
    with pytest.raises(RunFileError, match="run folder is missing"):
        load_policy(tmp_path / "nowhere")


def test_evaluate_exits_non_zero_naming_the_file(run, tmp_path):
    (run / "vecnormalize.pkl").unlink()
    out = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--controllers", "learned",
                          "--scenarios", "paper-abrupt", "--models-dir", str(run.parent),
                          "--out-dir", str(tmp_path / "eval"), "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr
    assert str(run / "vecnormalize.pkl") in out.stderr and "missing" in out.stderr
    assert not (tmp_path / "eval" / "metrics.csv").exists()
