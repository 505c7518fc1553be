"""Smoke test of ``python -m experiments.robustness`` (tiny episodes)."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import robustness
from experiments._provenance import read_csv


def test_robustness_smoke(tmp_path):
    res = robustness.main(["--out", str(tmp_path), "--episodes", "2", "--duration", "0.3"])
    df = res["table"]
    n_cond = len(robustness.conditions(robustness.RobustnessArgs()))
    # two conditions (randomised, noisy) with 2 seeds, the others one, for both controllers
    assert len(df) == 2 * (n_cond + 2)
    assert set(df.controller) == set(robustness.CONTROLLERS)
    assert (df.steps == 30).all() and not df.failed.any()
    assert np.isfinite(df[["rmse_pos", "rmse_yaw", "saturation"]].to_numpy()).all()
    on_disk = read_csv(tmp_path / "robustness.csv")
    assert len(on_disk) == len(df)
    assert "| nominal | cascade-rotor |" in (tmp_path / "robustness.md").read_text()
    # one code path: a row is reproducible, and the conditions really change the plant
    row = robustness.run_episode("expert-virtual", {}, None, 0, 0.3)
    nominal = df[(df.condition == "nominal") & (df.controller == "expert-virtual")].iloc[0]
    assert row["rmse_pos"] == nominal.rmse_pos
    heavy = df[df.condition.str.startswith("mass +") & (df.controller == "expert-virtual")].iloc[0]
    assert heavy.rmse_pos != nominal.rmse_pos


def test_bad_args_raise():
    with pytest.raises(ValueError, match="episodes"):
        robustness.RobustnessArgs(episodes=0)
