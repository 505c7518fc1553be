"""Figure helpers: each draws from a small frame and labels every axes with units."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from baselines import stats
from experiments import _figures as F
from experiments._provenance import save_figure

UNIT = re.compile(r"\[[^\]]+\]")


def _check_labels(fig) -> None:
    axes = fig.get_axes()
    assert axes
    for ax in axes:
        xl, yl = ax.get_xlabel(), ax.get_ylabel()
        assert xl and yl, f"axes {ax} lacks a label: x={xl!r} y={yl!r}"
        assert UNIT.search(yl), f"y label without a unit: {yl!r}"
        assert UNIT.search(xl) or "steps" in xl, f"x label without a unit: {xl!r}"


def _curves() -> pd.DataFrame:
    rows = []
    for ctrl, scen in (("ppo-resid", "paper-abrupt"), ("sac-pure", "paper-nominal")):
        for seed in range(2):
            for k, ts in enumerate((1000, 2000, 3000)):
                rows.append({"controller": ctrl, "train_seed": seed, "eval_scenario": scen,
                             "timesteps": ts, "rmse_all": 1.0 / (k + 1) + 0.1 * seed,
                             "mean_length": 2000 if k else 500,
                             "expert_tanh_rmse_all": 0.05})
    return pd.DataFrame(rows)


def test_learning_curves_share_axes_and_draw_the_expert(tmp_path):
    fig = F.learning_curves(_curves())
    _check_labels(fig)
    top = [ax for ax in fig.get_axes() if ax.get_yscale() == "log"]
    assert len(top) == 2
    assert top[0].get_xlim() == top[1].get_xlim()  # same x scale in every column
    assert top[0].get_ylim() == top[1].get_ylim()  # same y scale along the row
    for ax in top:  # the expert's level is a horizontal reference line
        assert any(np.allclose(line.get_ydata(), 0.05) for line in ax.get_lines())
        assert ax.get_title()
    assert save_figure(fig, tmp_path / "lc.png").stat().st_size > 1000


def _timeseries() -> pd.DataFrame:
    t = np.arange(0, 2, 0.01)
    frames = []
    for i, ctrl in enumerate(("expert-tanh", "pid", "ppo-resid")):
        for seed in ((-1,) if i < 2 else (0, 1)):
            d = pd.DataFrame({"controller": ctrl, "train_seed": seed, "t": t})
            for k, a in enumerate(("x", "y", "z", "phi", "theta", "psi")):
                d[f"e_{a}"] = 0.1 * np.exp(-t) * (k + 1) / (i + 1)
            frames.append(d)
    return pd.concat(frames, ignore_index=True)


def test_error_panels_one_row_per_controller_with_reference():
    fig = F.error_panels(_timeseries(), window=(0.5, 1.0))
    _check_labels(fig)
    axes = fig.get_axes()
    assert len(axes) == 3 * 2
    pid_pos = axes[2]  # rows follow ORDER: expert-tanh, pid, ppo-resid
    labels = [line.get_label() for line in pid_pos.get_lines()]
    assert labels == ["expert-tanh", "pid"]
    assert "[m]" in axes[0].get_ylabel() and "[rad]" in axes[1].get_ylabel()
    with pytest.raises(KeyError, match="e_x"):
        F.error_panels(pd.DataFrame({"controller": ["a"], "t": [0.0]}))


def test_performance_profiles_from_stats():
    rng = np.random.default_rng(0)
    df = pd.DataFrame({"controller": np.repeat(["expert-tanh", "ppo-pure"], 10),
                       "train_seed": np.tile(np.arange(10), 2), "episode": 0,
                       "rmse_all": rng.lognormal(-3, 0.5, 20)})
    prof = stats.performance_profile(df, "rmse_all", n_boot=100)
    fig = F.performance_profiles(prof)
    _check_labels(fig)
    (ax,) = fig.get_axes()
    assert ax.get_xscale() == "log" and len(ax.get_lines()) == 2
