"""Interval estimates of baselines.stats: IQM, stratified bootstrap, probability of improvement."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from baselines import stats


def test_iqm_hand_computation_multiple_of_four():
    x = [10.0, 1.0, 7.0, 3.0, 100.0, 5.0, -50.0, 2.0]  # sorted: -50 1 2 3 5 7 10 100
    assert stats.iqm(x) == pytest.approx((2 + 3 + 5 + 7) / 4)
    assert stats.iqm(x, fractional=True) == pytest.approx((2 + 3 + 5 + 7) / 4)


def test_iqm_non_multiple_of_four_follows_trim_mean():
    x = [4.0, 0.0, 100.0, 1.0, 2.0]  # sorted 0 1 2 4 100; floor(5/4) = 1 cut per end
    assert stats.iqm(x) == pytest.approx((1 + 2 + 4) / 3)
    # exact interquartile mean: x_(1) covers [0.2, 0.4] -> 0.15 of the middle half, etc.
    assert stats.iqm(x, fractional=True) == pytest.approx((0.15 * 1 + 0.2 * 2 + 0.15 * 4) / 0.5)
    x7 = np.arange(7.0) ** 2  # 0 1 4 9 16 25 36: cut 1 per end
    assert stats.iqm(x7) == pytest.approx(np.mean([1, 4, 9, 16, 25]))
    w = np.array([0, 2 / 7 - 0.25, 1 / 7, 1 / 7, 1 / 7, 0.75 - 5 / 7, 0])  # overlaps, sum 0.5
    assert stats.iqm(x7, fractional=True) == pytest.approx(float(w @ x7) / 0.5)


def test_iqm_is_robust_and_rejects_nan():
    assert stats.iqm([1.0, 2.0, 3.0, np.inf]) == pytest.approx(2.5)
    with pytest.raises(ValueError, match="NaN"):
        stats.iqm([1.0, np.nan, 2.0])


def test_poi_identical_dominated_and_ties():
    x = np.array([0.1, 0.2, 0.3])
    assert stats.probability_of_improvement(x, x) == 0.5
    assert stats.probability_of_improvement(x, x + 1.0) == 1.0  # lower error is better
    assert stats.probability_of_improvement(x + 1.0, x) == 0.0
    # two of the four pairs win, one ties: (2 + 0.5) / 4
    assert stats.probability_of_improvement([1.0, 3.0], [2.0, 3.0]) == pytest.approx(
        ((1 < 2) + (1 < 3) + (3 < 2) + 0.5 * (3 == 3)) / 4)
    p, lo, hi = stats.bootstrap_poi(x, x + 1.0, n_boot=200)
    assert (p, lo, hi) == (1.0, 1.0, 1.0)


def test_poi_is_averaged_over_strata():
    # stratum a: x wins; stratum b: x loses.  Pooled it would be 0.25 (b's y is small).
    x, sx = [1.0, 10.0], ["a", "b"]
    y, sy = [2.0, 0.5], ["a", "b"]
    assert stats.probability_of_improvement(x, y, sx, sy) == 0.5
    with pytest.raises(ValueError, match="strata"):
        stats.probability_of_improvement(x, y, sx, ["a", "c"])


def test_bootstrap_ci_covers_true_iqm_at_nominal_rate():
    rng = np.random.default_rng(123)
    n_rep, hits = 200, 0
    for k in range(n_rep):  # standard normal: the population IQM is 0 by symmetry
        x = rng.standard_normal(40)
        _, lo, hi = stats.bootstrap_iqm(x, n_boot=500, seed=k)
        hits += lo <= 0.0 <= hi
    assert 0.88 <= hits / n_rep <= 0.99


def test_stratified_resampling_stays_within_strata():
    x = np.r_[np.zeros(3), np.full(5, 100.0)]
    s = np.r_[np.zeros(3, int), np.ones(5, int)]
    idx = stats.stratified_indices(s, 300, np.random.default_rng(0))
    assert np.all(s[idx] == s[None, :])  # every column resampled from its own stratum
    # constant within strata: every stratified replicate is the data itself
    point, lo, hi = stats.bootstrap_iqm(x, s, n_boot=300, seed=1)
    assert lo == hi == point
    _, lo_u, hi_u = stats.bootstrap_iqm(x, None, n_boot=300, seed=1)
    assert hi_u - lo_u > 10.0  # the unstratified bootstrap mixes the strata


def test_same_seed_same_interval_and_seed_matters():
    x = np.random.default_rng(5).lognormal(size=25)
    a = stats.bootstrap_iqm(x, n_boot=300, seed=7)
    assert a == stats.bootstrap_iqm(x, n_boot=300, seed=7)
    assert a != stats.bootstrap_iqm(x, n_boot=300, seed=8)


def _frame() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for ep in range(3):
        rows.append({"controller": "expert-tanh", "scenario": "s", "train_seed": -1,
                     "episode": ep, "rmse_all": 1.0 + ep})
        for seed in range(4):
            rows.append({"controller": "good", "scenario": "s", "train_seed": seed, "episode": ep,
                         "rmse_all": 0.5 + ep + 0.01 * rng.random()})
            rows.append({"controller": "bad", "scenario": "s", "train_seed": seed, "episode": ep,
                         "rmse_all": 2.0 + ep + rng.random()})
    return pd.DataFrame(rows)


def test_summarize_columns_values_and_reproducibility():
    df = _frame()
    s = stats.summarize(df, "rmse_all", n_boot=300, seed=3)
    assert list(s.columns) == stats.SUMMARY_COLUMNS
    r = s.set_index("controller")
    assert r.loc["good", "poi_vs_expert"] == 1.0 and r.loc["bad", "poi_vs_expert"] == 0.0
    assert np.isnan(r.loc["expert-tanh", "poi_vs_expert"])
    assert r.loc["good", "n_seeds"] == 4 and r.loc["good", "n_episodes"] == 3
    good = df[df.controller == "good"]["rmse_all"]
    assert r.loc["good", "iqm"] == pytest.approx(stats.iqm(good))
    assert r.loc["good", "ci_low"] <= r.loc["good", "iqm"] <= r.loc["good", "ci_high"]
    pd.testing.assert_frame_equal(s, stats.summarize(df, "rmse_all", n_boot=300, seed=3))
    # a cell's interval does not depend on the other controllers in the frame
    alone = stats.summarize(df[df.controller != "bad"], "rmse_all", n_boot=300, seed=3)
    assert alone.set_index("controller").loc["good"].equals(r.loc["good"])
    cells = stats.markdown_cells(r.loc["good"])
    assert cells[0].count("[") == 1 and cells[1] == "1.00"
    assert stats.markdown_cells(r.loc["expert-tanh"])[1] == "--"


def test_summarize_errors_name_the_problem():
    df = _frame()
    with pytest.raises(KeyError, match="rmse_zz"):
        stats.summarize(df, "rmse_zz")
    bad = df.copy()
    bad.loc[3, "rmse_all"] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        stats.summarize(bad, "rmse_all", n_boot=10)
    with pytest.raises(ValueError, match="n_boot"):
        stats.summarize(df, "rmse_all", n_boot=0)


def test_performance_profile_fraction_and_bands():
    df = _frame()
    taus = np.array([0.0, 1.0, 2.6, 10.0])
    p = stats.performance_profile(df, "rmse_all", taus, n_boot=200)
    g = p[p.controller == "expert-tanh"].set_index("tau")["fraction"]
    assert list(g) == [0.0, 1 / 3, 2 / 3, 1.0]  # expert errors 1, 2, 3
    assert (p["ci_low"] <= p["fraction"] + 1e-12).all() and (p["fraction"] <= p["ci_high"] + 1e-12).all()
    assert p.groupby("controller")["fraction"].apply(lambda f: f.is_monotonic_increasing).all()
