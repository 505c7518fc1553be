"""``python -m experiments.time_to_target``: a two-second run of the fast recipe, its
report and refusals (the wall-clock figures themselves need an idle machine)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("stable_baselines3")

from experiments import time_to_target as ttt  # noqa: E402


def test_short_run_writes_curve_and_report(tmp_path):
    out = tmp_path / "ttt"
    by_run = ttt.main(["--recipes", "ppo-fast", "--seeds", "0", "--budget-s", "2",
                       "--eval-every-s", "1", "--output", str(out), "--quiet"])
    rows = by_run[("ppo-fast", 0)]
    assert rows[0]["train_s"] == 0.0 and rows[0]["steps"] == 0
    assert rows[0]["rmse"] == pytest.approx(0.0578, abs=5e-4)  # the expert (zero residual)
    assert rows[-1]["train_s"] >= 2.0 and rows[-1]["steps"] > 0
    assert all(b["train_s"] > a["train_s"] for a, b in zip(rows, rows[1:], strict=False))
    assert "nominal_rmse" in rows[-1] and math.isfinite(rows[-1]["nominal_rmse"])
    text = (tmp_path / "ttt.md").read_text()
    assert "## ppo-fast" in text and "time to 0.041" in text and "| median |" in text
    assert (tmp_path / "ttt.csv").read_text().count("\n") > len(rows)
    assert (tmp_path / "ttt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "ppo-fast 2 s" in text
    assert ttt.time_to(rows, 1.0) == 0.0 and ttt.time_to(rows, 1e-6) == math.inf


def test_bad_arguments_and_recipes_are_refused(tmp_path):
    with pytest.raises(ValueError, match="budget_s"):
        ttt.TimeArgs(budget_s=(0.0,))
    with pytest.raises(ValueError, match="one value or one per recipe"):
        ttt.TimeArgs(recipes=("ppo-fast", "ppo"), budget_s=(1.0, 2.0, 3.0))
    both = ttt.TimeArgs(recipes=("ppo-fast", "ppo"), budget_s=(60.0, 300.0))
    assert both.budget("ppo-fast") == 60.0 and both.budget("ppo") == 300.0
    assert ttt.TimeArgs(recipes=("ppo-fast", "ppo"), budget_s=(5.0,)).budget("ppo") == 5.0
    with pytest.raises(ValueError, match="targets"):
        ttt.TimeArgs(targets=(-1.0,))
    bad = tmp_path / "bad.yml"
    bad.write_text("QuadSMC-Residual-v0:\n  n_envs: 2\n  n_timesteps: 100\n  callback:\n"
                   "    - experiments._training.callbacks.ExpertWarmStart: {steps: 10}\n")
    with pytest.raises(ValueError, match="only the ResidualInit callback"):
        ttt.load_recipe(str(bad))
