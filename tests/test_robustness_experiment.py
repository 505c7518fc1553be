"""Smoke test of ``python -m experiments.robustness`` (tiny episodes)."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import robustness
from experiments._provenance import read_csv, read_csv_header


def test_robustness_smoke(tmp_path):
    res = robustness.main(["--out", str(tmp_path), "--episodes", "2", "--noise-episodes", "3",
                           "--duration", "0.3", "--mass-levels", "-0.1", "0", "0.2",
                           "--noise-levels", "0", "0.001", "0.005"])
    df = res["table"]
    args = robustness.parse_args(["--episodes", "2", "--noise-episodes", "3",
                                  "--mass-levels", "-0.1", "0", "0.2",
                                  "--noise-levels", "0", "0.001", "0.005"])
    conds = robustness.conditions(args)
    # level 0 of mass and noise is the nominal row (not run twice)
    assert [c["level"] for c in conds if c["factor"] == "mass"] == [-0.1, 0.2]
    assert [c["level"] for c in conds if c["factor"] == "noise"] == [0.001, 0.005]
    n_episodes = sum(len(c["seeds"]) for c in conds)
    # 2 randomised seeds, 3 seeds per noise level, one episode elsewhere; every controller
    assert n_episodes == (len(conds) - 3) + 2 + 2 * 3
    assert len(df) == len(robustness.CONTROLLERS) * n_episodes
    assert set(df.controller) == set(robustness.CONTROLLERS)
    assert (df.steps == 30).all() and not df.failed.any()
    assert np.isfinite(df[["rmse_pos", "rmse_yaw", "saturation"]].to_numpy()).all()
    on_disk = read_csv(tmp_path / "robustness.csv")
    assert len(on_disk) == len(df)
    assert set(on_disk.factor) == {"nominal", "mass", "inertia", "drag", "noise", "delay",
                                   "randomized", "gust"}
    assert read_csv_header(tmp_path / "robustness.csv")["command"].startswith(
        "python -m experiments.robustness")
    md = (tmp_path / "robustness.md").read_text()
    assert "| nominal |" in md and "| held-out gust | cascade-rotor |" in md
    assert (tmp_path / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the plotted curves: nominal as level 0, one point per level and controller
    curve = robustness.level_curves(on_disk, "noise")
    assert sorted(curve.level.unique()) == [0.0, 0.001, 0.005]
    assert (curve.groupby("controller").size() == 3).all()
    assert (curve[curve.level == 0.001].episodes == 3).all()
    # one code path: a row is reproducible, and the conditions really change the plant
    row = robustness.run_episode("barrier-virtual", {}, None, 0, 0.3)
    nominal = df[(df.condition == "nominal") & (df.controller == "barrier-virtual")].iloc[0]
    assert row["rmse_pos"] == nominal.rmse_pos
    sel = df.controller == "barrier-virtual"
    for factor in ("mass", "noise"):
        changed = df[sel & (df.factor == factor)]
        assert (changed.rmse_pos != nominal.rmse_pos).all(), factor
    # the gust starts at 10 s: before it, heldout-gust on the reference vehicle *is* the
    # nominal episode (same plant); after it, it is not
    gust = next(c for c in conds if c["factor"] == "gust")
    assert gust["scenario"] == "heldout-gust"
    assert df[sel & (df.factor == "gust")].rmse_pos.iloc[0] == nominal.rmse_pos
    long = [robustness.run_episode("fixed-virtual", env, None, 0, 10.5, sc)["rmse_pos"]
            for env, sc in (({}, robustness.SCENARIO), (gust["env"], gust["scenario"]))]
    assert long[0] != long[1]
    # the controllers differ (each name builds its own law)
    per_ctrl = df[df.condition == "nominal"].set_index("controller").rmse_pos
    assert per_ctrl.nunique() == len(robustness.CONTROLLERS)


def test_make_controller_modes():
    for name in robustness.CONTROLLERS:
        ctrl, mode = robustness.make_controller(name, 0.01)
        assert mode == ("rotor" if name == "cascade-rotor" else "virtual")
    ctrl, _ = robustness.make_controller("barrier-virtual", 0.01)
    assert ctrl.gains.switching == "tanh" and np.all(np.array(ctrl.gains.h) == 0.01)
    with pytest.raises(ValueError, match="controller"):
        robustness.make_controller("lqr", 0.01)


@pytest.mark.parametrize("kw, field", [({"episodes": 0}, "episodes"),
                                       ({"noise_episodes": 0}, "noise_episodes"),
                                       ({"duration": 0.0}, "duration"),
                                       ({"mass_levels": (-1.0,)}, "mass_levels"),
                                       ({"noise_levels": (-0.1,)}, "noise_levels")])
def test_bad_args_raise(kw, field):
    with pytest.raises(ValueError, match=field):
        robustness.RobustnessArgs(**kw)
