"""Interval estimates for benchmark results: IQM, probability of improvement, performance
profiles.

The estimators follow Agarwal et al., "Deep Reinforcement Learning at the Edge of the
Statistical Precipice", NeurIPS 2021 (arXiv:2108.13264):

* **IQM** (interquartile mean): the 25 % trimmed mean of all runs, defined as in that paper's
  library -- ``scipy.stats.trim_mean(x, 0.25)``, which drops ``floor(n / 4)`` values from each
  end (for ``n = 5`` the mean of the middle three).  :func:`iqm` with ``fractional=True`` gives
  the exact mean of the quantile function over ``[0.25, 0.75]`` instead (boundary values
  weighted by the fraction of them inside the interquartile range).
* **Stratified bootstrap**: every bootstrap replicate resamples the runs *within* each stratum
  with replacement, keeping the number of runs per stratum.  The paper stratifies by task; here
  a stratum is an evaluation condition -- by default the ``episode`` index of the tidy metrics
  frame, which is the same evaluation seed (initial state, disturbance draw) for every
  controller -- and the runs inside it are the training seeds.  The interval is the percentile
  interval (the paper's default).
* **Probability of improvement** of ``X`` over ``Y``: ``P(X < Y) + P(X = Y) / 2`` for errors
  (lower is better), the Mann-Whitney statistic divided by ``n_x n_y``, computed per stratum
  and averaged over strata; its interval resamples ``X`` and ``Y`` independently within strata.
* **Performance profile**: the fraction of runs with ``score <= tau`` for a grid of ``tau``
  (errors: higher curve is better), with pointwise stratified-bootstrap bands.

Why plain numpy rather than a library: ``rliable`` (the paper's library) is archived and pulls
in its own plotting stack; ``scipy.stats.bootstrap`` is maintained but resamples each sample as
a whole -- it has no strata, so it cannot express the stratified bootstrap.  The resampling
here is a few lines of numpy on a seeded :class:`numpy.random.Generator`; each (controller,
scenario, metric) cell draws from its own generator, seeded from ``seed`` and the cell's
names, so an interval is reproducible bit for bit and does not change when other controllers
are added to the frame.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np
import pandas as pd
import scipy.stats

from .metrics import group_rmse

__all__ = [
    "iqm",
    "stratified_indices",
    "bootstrap_iqm",
    "probability_of_improvement",
    "bootstrap_poi",
    "performance_profile",
    "summarize",
    "add_rmse_all",
    "format_interval",
    "markdown_cells",
    "SUMMARY_COLUMNS",
]

#: Columns of :func:`summarize`'s result, in order.
SUMMARY_COLUMNS = ["controller", "scenario", "metric", "iqm", "ci_low", "ci_high",
                   "poi_vs_expert", "poi_ci_low", "poi_ci_high", "n_seeds", "n_episodes"]


# ---- point estimates -------------------------------------------------------------------------
def _finite_1d(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        raise ValueError(f"{name} is empty")
    if np.isnan(a).any():
        raise ValueError(f"{name} contains NaN; drop or fill those runs explicitly")
    return a


def iqm(x, axis: int | None = None, *, fractional: bool = False):
    """Interquartile mean of ``x``.

    Parameters
    ----------
    x : array_like
        Scores (``inf`` is allowed: a value in the middle half makes the IQM ``inf``; NaN raises).
    axis : int or None
        Axis to reduce (``None``: all values).
    fractional : bool
        ``False`` (default): ``scipy.stats.trim_mean(x, 0.25)``, dropping ``floor(n/4)`` values
        at each end -- the definition of Agarwal et al.'s library.  ``True``: the mean of the
        empirical quantile function over ``[0.25, 0.75]``; the sorted value ``x_(i)`` covering
        ``[i/n, (i+1)/n]`` is weighted by its overlap with ``[0.25, 0.75]``.  Both agree when
        ``n`` is a multiple of 4.
    """
    a = _finite_1d(x, "x")
    if axis is None:
        a, axis = a.ravel(), 0
    if not fractional:
        return scipy.stats.trim_mean(a, 0.25, axis=axis)
    a = np.sort(np.moveaxis(a, axis, -1), axis=-1)
    n = a.shape[-1]
    lo, hi = np.arange(n) / n, np.arange(1, n + 1) / n
    w = np.clip(np.minimum(hi, 0.75) - np.maximum(lo, 0.25), 0.0, None) / 0.5
    with np.errstate(invalid="ignore"):  # 0 * inf outside the middle half
        terms = np.where(w > 0, a * w, 0.0)
    return terms.sum(axis=-1)


def probability_of_improvement(x, y, strata_x=None, strata_y=None) -> float:
    """``P(X < Y) + P(X = Y) / 2`` (lower is better), averaged over strata.

    ``x`` and ``y`` are errors of two controllers; ``strata_x``/``strata_y`` label each run's
    stratum (``None``: one stratum).  Every stratum must hold runs of both.
    """
    x, y = _finite_1d(x, "x"), _finite_1d(y, "y")
    sx = np.zeros(x.size, int) if strata_x is None else np.asarray(strata_x)
    sy = np.zeros(y.size, int) if strata_y is None else np.asarray(strata_y)
    keys = _common_strata(sx, sy)
    vals = [_poi_matrix(x[sx == k][None], y[sy == k][None])[0] for k in keys]
    return float(np.mean(vals))


def _poi_matrix(xb: np.ndarray, yb: np.ndarray) -> np.ndarray:
    """Row-wise ``P(X < Y) + P(X = Y)/2`` of ``xb (B, nx)`` against ``yb (B, ny)``."""
    less = (xb[:, :, None] < yb[:, None, :]).mean(axis=(1, 2))
    ties = (xb[:, :, None] == yb[:, None, :]).mean(axis=(1, 2))
    return less + 0.5 * ties


def _common_strata(sx: np.ndarray, sy: np.ndarray) -> list:
    kx, ky = list(pd.unique(sx)), set(pd.unique(sy))
    missing = [k for k in kx if k not in ky] + [k for k in ky if k not in set(kx)]
    if missing:
        raise ValueError(f"strata {missing} hold runs of only one of the two samples; "
                         "probability of improvement compares runs within a stratum")
    return kx


# ---- bootstrap -------------------------------------------------------------------------------
def _check_boot(n_boot: int, confidence: float) -> None:
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise ValueError(f"n_boot must be an int >= 1, got {n_boot!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def stratified_indices(strata, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """``(n_boot, n)`` indices resampling every stratum with replacement within itself.

    Column ``j`` of a replicate always comes from the stratum of run ``j``, so each replicate
    has as many runs of each stratum as the data.
    """
    s = np.asarray(strata)
    out = np.empty((n_boot, s.size), dtype=np.intp)
    for key in pd.unique(s):
        members = np.flatnonzero(s == key)
        out[:, members] = members[rng.integers(0, members.size, size=(n_boot, members.size))]
    return out


def _percentile(reps: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(reps, [alpha, 1.0 - alpha], axis=0)
    return float(lo), float(hi)


def bootstrap_iqm(x, strata=None, *, n_boot: int = 2000, confidence: float = 0.95,
                  seed: int | np.random.Generator = 0,
                  fractional: bool = False) -> tuple[float, float, float]:
    """``(iqm, ci_low, ci_high)``: the IQM and its stratified percentile bootstrap interval.

    Parameters
    ----------
    x : array_like
        One score per run.
    strata : array_like, optional
        Stratum label of each run (``None``: one stratum, the plain bootstrap).
    n_boot, confidence : int, float
        Bootstrap replicates and interval level.
    seed : int or Generator
        Same seed, same interval, bit for bit.
    """
    _check_boot(n_boot, confidence)
    a = _finite_1d(x, "x").ravel()
    s = np.zeros(a.size, int) if strata is None else np.asarray(strata).ravel()
    if s.size != a.size:
        raise ValueError(f"strata has {s.size} labels for {a.size} scores")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    reps = iqm(a[stratified_indices(s, n_boot, rng)], axis=1, fractional=fractional)
    return (float(iqm(a, fractional=fractional)), *_percentile(reps, confidence))


def bootstrap_poi(x, y, strata_x=None, strata_y=None, *, n_boot: int = 2000,
                  confidence: float = 0.95,
                  seed: int | np.random.Generator = 0) -> tuple[float, float, float]:
    """``(poi, ci_low, ci_high)`` of :func:`probability_of_improvement` of ``x`` over ``y``;
    ``x`` and ``y`` are resampled independently within each stratum."""
    _check_boot(n_boot, confidence)
    x, y = _finite_1d(x, "x").ravel(), _finite_1d(y, "y").ravel()
    sx = np.zeros(x.size, int) if strata_x is None else np.asarray(strata_x).ravel()
    sy = np.zeros(y.size, int) if strata_y is None else np.asarray(strata_y).ravel()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    keys = _common_strata(sx, sy)
    point = float(np.mean([_poi_matrix(x[sx == k][None], y[sy == k][None])[0] for k in keys]))
    reps = np.zeros(n_boot)
    for k in keys:
        xk, yk = x[sx == k], y[sy == k]
        xb = xk[rng.integers(0, xk.size, size=(n_boot, xk.size))]
        yb = yk[rng.integers(0, yk.size, size=(n_boot, yk.size))]
        reps += _poi_matrix(xb, yb)
    reps /= len(keys)
    return (point, *_percentile(reps, confidence))


def _cell_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator per table cell: ``seed`` plus a stable hash of the cell's names."""
    key = zlib.crc32("\x1f".join(names).encode("utf-8"))
    return np.random.default_rng([int(seed), key])


# ---- tidy frames -----------------------------------------------------------------------------
def add_rmse_all(df: pd.DataFrame, axes: Sequence[str] = ("x", "y", "z", "phi", "theta", "psi"),
                 name: str = "rmse_all") -> pd.DataFrame:
    """A copy of ``df`` with ``name = sqrt(mean_a rmse_a^2)`` (the RMS over the axes and time)."""
    cols = [f"rmse_{a}" for a in axes]
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise KeyError(f"metrics frame has no columns {missing}")
    out = df.copy()
    out[name] = group_rmse(out, "rmse", axes)
    return out


def _check_frame(df: pd.DataFrame, metrics: Sequence[str], by: Sequence[str],
                 strata: Sequence[str]) -> None:
    need = [*by, *strata, *metrics, "train_seed"]
    missing = [c for c in dict.fromkeys(need) if c not in df.columns]
    if missing:
        raise KeyError(f"metrics frame has no columns {missing} (has {list(df.columns)})")


def _strata_labels(d: pd.DataFrame, strata: Sequence[str]) -> np.ndarray:
    if not strata:
        return np.zeros(len(d), int)
    return d[list(strata)].astype(str).agg("\x1f".join, axis=1).to_numpy()


def summarize(df: pd.DataFrame, metrics: Sequence[str] | str = ("rmse_all",), *,
              reference: str = "expert-tanh", strata: Sequence[str] | str | None = ("episode",),
              n_boot: int = 2000, confidence: float = 0.95, seed: int = 0,
              fractional: bool = False) -> pd.DataFrame:
    """IQM with its stratified bootstrap interval and the probability of improvement over
    ``reference``, per controller x scenario x metric of a tidy metrics frame.

    Parameters
    ----------
    df : DataFrame
        One row per controller x scenario x training seed x episode, as
        ``results/eval/metrics.csv`` (columns ``controller, scenario, train_seed, episode`` and
        the metrics; :func:`add_rmse_all` adds ``rmse_all``).
    metrics : str or sequence of str
        Error columns (lower is better).
    reference : str
        Controller the probability of improvement is measured against (its own row and the
        scenarios without it get NaN).
    strata : str, sequence of str or None
        Columns whose combinations are the bootstrap strata (default ``episode``: the shared
        evaluation condition; the training seeds are resampled within it).  ``None``: no strata.
    n_boot, confidence, seed, fractional
        See :func:`bootstrap_iqm`.

    Returns
    -------
    DataFrame
        :data:`SUMMARY_COLUMNS`, in the frame's order of controllers and scenarios.
    """
    _check_boot(n_boot, confidence)
    metrics = [metrics] if isinstance(metrics, str) else list(metrics)
    strata = [] if strata is None else ([strata] if isinstance(strata, str) else list(strata))
    _check_frame(df, metrics, ["controller", "scenario"], strata)
    rows = []
    for (scen, ctrl), d in df.groupby(["scenario", "controller"], sort=False):
        ref = df[(df["scenario"] == scen) & (df["controller"] == reference)]
        s = _strata_labels(d, strata)
        for m in metrics:
            where = f"{m} of {ctrl} on {scen}"
            vals = d[m].to_numpy(dtype=float)
            if np.isnan(vals).any():
                raise ValueError(f"{where} has NaN in {int(np.isnan(vals).sum())} run(s)")
            point, lo, hi = bootstrap_iqm(vals, s, n_boot=n_boot, confidence=confidence,
                                          seed=_cell_rng(seed, "iqm", scen, ctrl, m),
                                          fractional=fractional)
            poi = (np.nan, np.nan, np.nan)
            if ctrl != reference and len(ref):
                poi = bootstrap_poi(vals, ref[m].to_numpy(dtype=float), s,
                                    _strata_labels(ref, strata), n_boot=n_boot,
                                    confidence=confidence,
                                    seed=_cell_rng(seed, "poi", scen, ctrl, m))
            rows.append({"controller": ctrl, "scenario": scen, "metric": m, "iqm": point,
                         "ci_low": lo, "ci_high": hi, "poi_vs_expert": poi[0],
                         "poi_ci_low": poi[1], "poi_ci_high": poi[2],
                         "n_seeds": int(d["train_seed"].nunique()),
                         "n_episodes": int(d["episode"].nunique()) if "episode" in d else 1})
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


def performance_profile(df: pd.DataFrame, metric: str, taus=None, *,
                        scenario: str | None = None, strata: Sequence[str] | str | None = ("episode",),
                        n_boot: int = 2000, confidence: float = 0.95, seed: int = 0,
                        n_tau: int = 101) -> pd.DataFrame:
    """Fraction of runs with ``metric <= tau`` per controller, with pointwise bootstrap bands.

    Parameters
    ----------
    df : DataFrame
        Tidy metrics frame (see :func:`summarize`); ``scenario`` selects one scenario
        (``None``: all rows, strata then include the scenario).
    metric : str
        Error column (lower is better).
    taus : array_like, optional
        Thresholds; default ``n_tau`` points log-spaced over the finite range of ``metric``.

    Returns
    -------
    DataFrame
        ``controller, tau, fraction, ci_low, ci_high, n_runs``.
    """
    _check_boot(n_boot, confidence)
    strata = [] if strata is None else ([strata] if isinstance(strata, str) else list(strata))
    if scenario is not None:
        df = df[df["scenario"] == scenario]
        if df.empty:
            raise ValueError(f"no rows of scenario {scenario!r}")
    elif "scenario" in df.columns and "scenario" not in strata:
        strata = ["scenario", *strata]
    _check_frame(df, [metric], ["controller"], strata)
    vals_all = df[metric].to_numpy(dtype=float)
    if np.isnan(vals_all).any():
        raise ValueError(f"{metric} has NaN in {int(np.isnan(vals_all).sum())} run(s)")
    if taus is None:
        fin = vals_all[np.isfinite(vals_all) & (vals_all > 0)]
        if fin.size == 0:
            raise ValueError(f"{metric} has no finite positive value to place thresholds")
        taus = np.geomspace(fin.min() / 1.5, fin.max() * 1.5, n_tau)
    taus = np.asarray(taus, dtype=float)
    rows = []
    for ctrl, d in df.groupby("controller", sort=False):
        v = d[metric].to_numpy(dtype=float)
        rng = _cell_rng(seed, "profile", str(scenario), str(ctrl), metric)
        idx = stratified_indices(_strata_labels(d, strata), n_boot, rng)
        reps = (v[idx][:, :, None] <= taus[None, None, :]).mean(axis=1)  # (B, n_tau)
        alpha = (1.0 - confidence) / 2.0
        lo, hi = np.quantile(reps, [alpha, 1.0 - alpha], axis=0)
        frac = (v[:, None] <= taus[None, :]).mean(axis=0)
        rows.append(pd.DataFrame({"controller": ctrl, "tau": taus, "fraction": frac,
                                  "ci_low": lo, "ci_high": hi, "n_runs": v.size}))
    return pd.concat(rows, ignore_index=True)


# ---- formatting ------------------------------------------------------------------------------
def format_interval(value: float, low: float, high: float, digits: int = 3) -> str:
    """``"v [lo, hi]"`` with ``digits`` significant digits (``inf``/NaN spelled out)."""

    def f(x: float) -> str:
        if x is None or (isinstance(x, float) and np.isnan(x)):
            return "n/a"
        if np.isinf(x):
            return "inf" if x > 0 else "-inf"
        return f"{x:.{digits}g}"

    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "n/a"
    if low == high == value:
        return f(value)
    return f"{f(value)} [{f(low)}, {f(high)}]"


def markdown_cells(row: pd.Series | dict, digits: int = 3) -> tuple[str, str]:
    """``(iqm_cell, poi_cell)`` of one :func:`summarize` row for a Markdown table.

    The IQM cell is ``"iqm [ci_low, ci_high]"`` (a single run: the value alone); the POI cell
    ``"p [lo, hi]"`` with two decimals (the value alone when the interval is a point, e.g. one
    deterministic run per stratum on both sides), or ``"--"`` for the reference row.
    """
    r = dict(row)
    cell = format_interval(r["iqm"], r["ci_low"], r["ci_high"], digits)
    p = r["poi_vs_expert"]
    if p is None or not np.isfinite(p):
        return cell, "--"
    lo, hi = r["poi_ci_low"], r["poi_ci_high"]
    if lo == hi == p:
        return cell, f"{p:.2f}"
    return cell, f"{p:.2f} [{lo:.2f}, {hi:.2f}]"
