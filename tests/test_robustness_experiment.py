"""Smoke test of ``python -m experiments.robustness`` (tiny episodes)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import controller_names
from experiments import robustness
from experiments._provenance import parse_dataclass_args, read_csv, read_csv_header


def test_robustness_smoke(tmp_path):
    res = robustness.main(["--out", str(tmp_path), "--episodes", "2", "--noise-episodes", "3",
                           "--duration", "0.3", "--mass-levels", "-0.1", "0", "0.2",
                           "--noise-levels", "0", "0.001", "0.005"])
    df = res["table"]
    args = parse_dataclass_args(robustness.RobustnessArgs, ["--episodes", "2", "--noise-episodes", "3",
                                  "--mass-levels", "-0.1", "0", "0.2",
                                  "--noise-levels", "0", "0.001", "0.005"])
    conds = robustness.conditions(args)
    # level 0 of mass and noise is the nominal row (not run twice)
    assert [c["level"] for c in conds if c["factor"] == "mass"] == [-0.1, 0.2]
    assert [c["level"] for c in conds if c["factor"] == "noise"] == [0.001, 0.005]
    n_episodes = sum(len(c["seeds"]) for c in conds)
    # 2 randomised seeds, 3 seeds per noise level, one episode elsewhere; every controller
    assert n_episodes == (len(conds) - 3) + 2 + 2 * 3
    assert len(df) == len(controller_names()) * n_episodes
    assert set(df.controller) == set(controller_names())
    assert (df.steps == 30).all() and not df.failed.any()
    assert np.isfinite(df[["rmse_pos", "rmse_yaw", "saturation"]].to_numpy()).all()
    on_disk = read_csv(tmp_path / "robustness.csv")
    assert len(on_disk) == len(df)
    assert set(on_disk.factor) == {"nominal", "mass", "inertia", "drag", "noise", "delay",
                                   "randomized", "gust"}
    assert read_csv_header(tmp_path / "robustness.csv")["command"].startswith(
        "python -m experiments.robustness")
    md = (tmp_path / "robustness.md").read_text()
    assert "| nominal |" in md and "| held-out gust | cascade |" in md
    assert (tmp_path / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the plotted curves: nominal as level 0, one point per level and controller
    curve = robustness.level_curves(on_disk, "noise")
    assert sorted(curve.level.unique()) == [0.0, 0.001, 0.005]
    assert (curve.groupby("controller").size() == 3).all()
    assert (curve[curve.level == 0.001].episodes == 3).all()
    # one code path: a row is reproducible, and the conditions really change the plant
    row = robustness.run_episode("expert-tanh", {}, None, 0, 0.3)
    nominal = df[(df.condition == "nominal") & (df.controller == "expert-tanh")].iloc[0]
    assert row["rmse_pos"] == nominal.rmse_pos
    sel = df.controller == "expert-tanh"
    for factor in ("mass", "noise"):
        changed = df[sel & (df.factor == factor)]
        assert (changed.rmse_pos != nominal.rmse_pos).all(), factor
    # the gust starts at 10 s: before it, heldout-gust on the reference vehicle *is* the
    # nominal episode (same plant); after it, it is not
    gust = next(c for c in conds if c["factor"] == "gust")
    assert gust["scenario"] == "heldout-gust"
    assert df[sel & (df.factor == "gust")].rmse_pos.iloc[0] == nominal.rmse_pos
    long = [robustness.run_episode("fixed-gain-tanh", env, None, 0, 10.5, sc)["rmse_pos"]
            for env, sc in (({}, robustness.SCENARIO), (gust["env"], gust["scenario"]))]
    assert long[0] != long[1]
    # the controllers differ (each name builds its own law)
    per_ctrl = df[df.condition == "nominal"].set_index("controller").rmse_pos
    assert per_ctrl.nunique() == len(controller_names())


def test_controller_selection():
    args = robustness.RobustnessArgs(controllers=("pid", "cascade"))
    assert args.names() == ("pid", "cascade")  # registry order
    assert robustness.RobustnessArgs().names() == controller_names()
    with pytest.raises(ValueError, match="controllers"):
        robustness.RobustnessArgs(controllers=("lqr",))


def test_max_pos_error_is_the_late_window():
    """``max_pos_error`` is max |E_pos| over t_k >= 5 s: an episode shorter than 5 s has none,
    and a longer one's is below the whole-run maximum of its initial transient."""
    short = robustness.run_episode("expert-tanh", {}, None, 0, 0.3)
    assert np.isnan(short["max_pos_error"])
    row = robustness.run_episode("expert-tanh", {}, None, 0, 6.0)
    assert 0 < row["max_pos_error"] < 0.1 and row["steps"] == 600  # z(0) starts 0.5 m off


@pytest.mark.parametrize("kw, field", [({"episodes": 0}, "episodes"),
                                       ({"noise_episodes": 0}, "noise_episodes"),
                                       ({"duration": 0.0}, "duration"),
                                       ({"mass_levels": (-1.0,)}, "mass_levels"),
                                       ({"noise_levels": (-0.1,)}, "noise_levels"),
                                       ({"controllers": ()}, "controllers")])
def test_bad_args_raise(kw, field):
    with pytest.raises(ValueError, match=field):
        robustness.RobustnessArgs(**kw)
