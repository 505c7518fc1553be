r"""Closed-loop metrics: the one definition every table uses (docs/design.md).

Input: a time series with one row per (episode, control step) as returned by
:func:`baselines.run_closed_loop` -- required columns ``episode, t, e_x..e_psi,
u_x..u_psi``; used when present: ``n_saturated``, ``status``, ``excursions_*``, ``Qhat_*``.
Samples are ``t_k = k dt`` with ``dt`` the control period (``attrs["control_dt"]``, else the
median step of ``t``); every integral is the rectangle rule ``sum_k g(t_k) dt``, which is
exact for the zero-order-held inputs.

Output: one row per episode (wide), columns ``{metric}_{axis}`` for per-axis metrics
(axes ``x, y, z, phi, theta, psi``; inputs ``u_x..u_psi``):

===========================  ===================================================================
column                       definition
===========================  ===================================================================
``rmse_{a}``                 :math:`\sqrt{\mathrm{mean}_k E_a(t_k)^2}` over the whole run
``maxabs_{a}``               :math:`\max_k |E_a(t_k)|` over the whole run
``rmse_window_{a}``,         the same over ``window[0] <= t_k < window[1]`` (default the
``maxabs_window_{a}``        paper's abrupt interval ``[10, 15)``; NaN if no sample)
``iae_{a}``                  :math:`\sum_k |E_a| dt` (whole run)
``itae_{a}``                 :math:`\sum_{t_k \ge t_{on}} (t_k - t_{on}) |E_a| dt`, ``t_on`` the
                             disturbance onset (0 if the disturbance has no window)
``recovery_{a}``             time after the disturbance ends (``t_off``) until ``|E_a|`` is back
                             inside ``band`` for the rest of the run (0 if it never leaves);
                             ``inf`` if it is not back by the end or the episode failed; NaN if
                             the disturbance has no finite end inside the run
``effort_{u}``               :math:`\sum_k u(t_k)^2 dt` per input (units of ``u^2 s``)
``chattering_{u}``           total variation per second :math:`\sum_k |u_{k+1} - u_k| / T`
``saturation``               fraction of input samples at or beyond the action bounds
``excursions_{a}``,          barrier-band exits after ``t_bar`` per axis and in total (NaN for a
``excursions``               controller without a barrier)
``failed``,                  the episode stopped early (non-finite state, :class:`Limits`, or a
``failure_time``,            non-finite input); the time of the stop (NaN if none) and why
``termination_reason``
``duration``                 ``T`` = recorded samples x ``dt``
===========================  ===================================================================

Diagnostics (not among the benchmark metrics above, reported by the paper reproduction): ``qhat_max_{a}`` (max of
the robust gain ``Qhat``, NaN without one) and ``thrust_peak`` (max ``u_z / (M g)`` with the
plant's ``M g`` from ``attrs["hover_thrust"]``).

:func:`summarize` turns the per-episode table into mean, std and the number of episodes.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from quadsmc_gym.layout import AXES, INPUT_NAMES

from .runner import STATUS_REASONS

__all__ = ["metrics", "summarize", "group_rmse", "DEFAULT_WINDOW", "DEFAULT_BAND"]

DEFAULT_WINDOW = (10.0, 15.0)
"""``[t0, t1)`` of the windowed RMSE / max: the abrupt interval of ``paper-abrupt`` [s]."""
DEFAULT_BAND = 0.01
"""Recovery band on ``|E|`` [m or rad]."""


def _per_episode(value, n: int, name: str) -> list[float]:
    if value is None:
        return [math.nan] * n
    if np.ndim(value) == 0:
        return [float(value)] * n
    vals = [float(v) for v in value]
    if len(vals) != n:
        raise ValueError(f"{name} must be a scalar or one value per episode ({n}), got {len(vals)}")
    return vals


def metrics(timeseries: pd.DataFrame, window: tuple[float, float] = DEFAULT_WINDOW, *,
            band: float | tuple[float, ...] = DEFAULT_BAND, onset=None, offset=None,
            dt: float | None = None) -> pd.DataFrame:
    """Per-episode metrics of a closed-loop time series (module docstring for definitions).

    Parameters
    ----------
    timeseries : DataFrame
        From :func:`baselines.run_closed_loop` (or any frame with the required columns).
    window : (t0, t1)
        Window of ``rmse_window_*`` and ``maxabs_window_*`` [s], ``t0 <= t < t1``.
    band : float or 6 floats
        Recovery band on ``|E|`` per axis.
    onset, offset : float or one value per episode, optional
        Disturbance window ``[t_on, t_off)``; default ``attrs["disturbance_onset"/"_offset"]``
        of the time series (``inf`` = no window).
    dt : float, optional
        Sample period; default ``attrs["control_dt"]`` or the median step of ``t``.

    Returns
    -------
    DataFrame
        One row per episode, indexed by ``episode``.
    """
    ts = timeseries
    missing = [c for c in ["episode", "t", *[f"e_{a}" for a in AXES], *INPUT_NAMES]
               if c not in ts.columns]
    if missing:
        raise ValueError(f"timeseries is missing the columns {missing}")
    t0, t1 = (float(v) for v in window)
    if not t0 < t1:
        raise ValueError(f"window must satisfy t0 < t1, got {window!r}")
    band6 = np.broadcast_to(np.asarray(band, dtype=float), (6,))
    if not np.all(band6 > 0):
        raise ValueError(f"band must be in (0, inf) for every axis, got {band!r}")
    if dt is None:
        dt = ts.attrs.get("control_dt")
    if dt is None:
        dt = float(np.median(np.diff(np.unique(ts["t"].to_numpy()))))
    episodes = np.unique(ts["episode"].to_numpy())
    n_ep = int(episodes.max()) + 1 if len(episodes) else 0
    on = _per_episode(ts.attrs.get("disturbance_onset") if onset is None else onset, n_ep, "onset")
    off = _per_episode(ts.attrs.get("disturbance_offset") if offset is None else offset, n_ep,
                       "offset")
    hover = ts.attrs.get("hover_thrust", math.nan)
    e_cols = [f"e_{a}" for a in AXES]
    x_cols = [f"excursions_{a}" for a in AXES]
    q_cols = [f"Qhat_{a}" for a in AXES]
    has_x = all(c in ts.columns for c in x_cols)
    has_q = all(c in ts.columns for c in q_cols)

    rows = []
    for ep, g in ts.groupby("episode", sort=True):
        t = g["t"].to_numpy()
        e = g[e_cols].to_numpy()
        u = g[list(INPUT_NAMES)].to_numpy()
        m = len(t)
        dur = m * dt
        status = g["status"].to_numpy() if "status" in g.columns else np.zeros(m, dtype=int)
        code = int(status[-1]) if m else 0
        failed = code != 0
        ae = np.abs(e)
        row: dict[str, object] = {"episode": int(ep), "duration": dur}
        win = (t >= t0) & (t < t1)
        rmse = np.sqrt(np.mean(e * e, axis=0))
        mx = ae.max(axis=0)
        rmse_w = np.sqrt(np.mean(e[win] ** 2, axis=0)) if win.any() else np.full(6, np.nan)
        mx_w = ae[win].max(axis=0) if win.any() else np.full(6, np.nan)
        iae = ae.sum(axis=0) * dt
        t_on = on[ep] if math.isfinite(on[ep]) else 0.0
        after = t >= t_on
        itae = ((t[after] - t_on)[:, None] * ae[after]).sum(axis=0) * dt
        rec = _recovery(t, ae, band6, off[ep], dt, failed, t[-1] + dt if m else 0.0)
        for j, a in enumerate(AXES):
            row[f"rmse_{a}"] = rmse[j]
            row[f"maxabs_{a}"] = mx[j]
            row[f"rmse_window_{a}"] = rmse_w[j]
            row[f"maxabs_window_{a}"] = mx_w[j]
            row[f"iae_{a}"] = iae[j]
            row[f"itae_{a}"] = itae[j]
            row[f"recovery_{a}"] = rec[j]
        effort = (u * u).sum(axis=0) * dt
        tv = np.abs(np.diff(u, axis=0)).sum(axis=0) / dur
        for j, name in enumerate(INPUT_NAMES):
            row[f"effort_{name}"] = effort[j]
            row[f"chattering_{name}"] = tv[j]
        nsat = g["n_saturated"].to_numpy() if "n_saturated" in g.columns else np.zeros(m)
        row["saturation"] = float(nsat.sum()) / (6 * m)
        exc = g[x_cols].to_numpy()[-1] if has_x else np.full(6, np.nan)
        for j, a in enumerate(AXES):
            row[f"excursions_{a}"] = exc[j]
        row["excursions"] = float(exc.sum())
        row["failed"] = failed
        row["failure_time"] = t[-1] + dt if failed else math.nan
        row["termination_reason"] = STATUS_REASONS.get(code, f"status {code}") if failed else None
        qmax = g[q_cols].to_numpy().max(axis=0) if has_q else np.full(6, np.nan)
        for j, a in enumerate(AXES):
            row[f"qhat_max_{a}"] = qmax[j]
        row["thrust_peak"] = float(u[:, 2].max()) / hover if m else math.nan
        rows.append(row)
    return pd.DataFrame(rows).set_index("episode")


def _recovery(t, ae, band, t_off, dt, failed, t_end) -> np.ndarray:
    """Per axis: time after ``t_off`` until ``|E|`` stays inside ``band`` (module doc)."""
    if not math.isfinite(t_off) or t_off >= t_end:
        return np.full(6, np.nan)
    if failed:
        return np.full(6, np.inf)
    out = np.empty(6)
    post = t >= t_off
    tp, ap = t[post], ae[post]
    for j in range(6):
        bad = np.flatnonzero(ap[:, j] > band[j])
        if bad.size == 0:
            out[j] = 0.0
        elif bad[-1] == tp.size - 1:
            out[j] = np.inf
        else:
            out[j] = tp[bad[-1]] + dt - t_off
    return out


def group_rmse(m, key: str, axes):
    r"""RMS of the per-axis ``{key}_{a}`` over ``axes``: :math:`\sqrt{\mathrm{mean}_a m_a^2}`.

    With ``key="rmse"`` and the axes ``x, y, z`` this is the RMS of the position error over
    the three axes and time.  ``m`` is one row (a Series or mapping: returns a float) or a
    :func:`metrics` table (returns a Series, one value per row).
    """
    if isinstance(m, pd.DataFrame):
        return np.sqrt((m[[f"{key}_{a}" for a in axes]].astype(float) ** 2).mean(axis=1))
    vals = np.array([m[f"{key}_{a}"] for a in axes], dtype=float)
    return float(np.sqrt(np.mean(vals ** 2)))


def summarize(table: pd.DataFrame, by: str | list[str] | None = None) -> pd.DataFrame:
    """Mean, standard deviation (``ddof=1``) and number of episodes of every numeric metric.

    Parameters
    ----------
    table : DataFrame
        From :func:`metrics` (possibly several concatenated, with grouping columns).
    by : column name(s), optional
        Group first (e.g. ``"controller"``); otherwise one summary over all rows.

    Returns
    -------
    DataFrame
        Columns ``(metric, stat)`` with ``stat`` in ``mean, std, n``; ``failed`` becomes the
        failure rate.
    """
    num = table.copy()
    if "failed" in num.columns:
        num["failed"] = num["failed"].astype(float)
    keep = [c for c in num.columns if pd.api.types.is_numeric_dtype(num[c])
            or (by is not None and c in np.atleast_1d(by))]
    num = num[keep]
    with np.errstate(invalid="ignore"):  # std of a column holding inf is NaN
        if by is None:
            agg = num.agg(["mean", "std", "count"]).T
            agg.columns = ["mean", "std", "n"]
            return agg
        res = num.groupby(by).agg(["mean", "std", "count"])
    return res.rename(columns={"count": "n"}, level=1)
