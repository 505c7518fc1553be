"""Report helpers of the experiment scripts: Markdown tables, number formatting, the shared
figure layout and the time-series helpers the reports and figures are drawn from.

One place for what several scripts print or draw, so that a table or a figure reads the same
in every report: :func:`fmt` and :func:`md_table` for Markdown, :func:`grid_figure`,
:func:`axis_panels`, :func:`shade_window` and :func:`plot_signal` for the 3 x 2 per-axis
figures, :func:`decimate` and :func:`decimation_factor` for the CSV beside each figure.
Figures of the learned-policy tables (learning curves, error panels, performance profiles)
are in :mod:`experiments._figures`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from quadsmc_gym.layout import AXES

__all__ = [
    "AXIS_LABEL", "AXIS_TEX", "INPUT_UNIT", "decimation_factor", "decimate", "entry_time",
    "t_bar_of", "total_variation_rate", "fmt", "md_table", "grid_figure", "axis_panels",
    "shade_window", "plot_signal", "disturbance_window",
]

AXIS_LABEL = {"x": "x [m]", "y": "y [m]", "z": "z [m]", "phi": r"$\phi$ [rad]",
              "theta": r"$\theta$ [rad]", "psi": r"$\psi$ [rad]"}
AXIS_TEX = {"x": "x", "y": "y", "z": "z", "phi": r"\phi", "theta": r"\theta", "psi": r"\psi"}
INPUT_UNIT = {"u_x": "[-]", "u_y": "[-]", "u_z": "[N]", "u_phi": "[N]", "u_theta": "[N]",
              "u_psi": "[N m]"}
"""Units of the virtual inputs of eq. (1): ``u_x, u_y`` are direction factors (multiplied by
``u_z``), ``u_phi, u_theta`` forces at the arm ``D``, ``u_psi`` the yaw torque factor."""


# =============================================================================================
# Time-series helpers
# =============================================================================================
def decimation_factor(control_dt: float, csv_rate: float) -> int:
    """Samples per CSV row: ``round(1 / (csv_rate * control_dt))``, at least 1."""
    return max(1, int(round(1.0 / (csv_rate * control_dt))))


def decimate(ts: pd.DataFrame, cols: Sequence[str], factor: int,
             envelope: Sequence[str] = ()) -> pd.DataFrame:
    """``ts[["t", *cols]]`` in bins of ``factor`` samples, one row per bin at the bin's first
    time: the first sample of each bin, except for the columns in ``envelope``, whose
    ``<col>`` is the bin mean, with the bin's extremes ``<col>_min`` and ``<col>_max``."""
    t = ts["t"].to_numpy()
    idx = np.arange(0, len(t), factor)
    out: dict[str, np.ndarray] = {"t": t[idx]}
    counts = np.diff(np.append(idx, len(t)))
    for c in cols:
        v = ts[c].to_numpy()
        if c in envelope and factor > 1:
            out[c] = np.add.reduceat(v.astype(float), idx) / counts
            out[f"{c}_min"] = np.minimum.reduceat(v, idx)
            out[f"{c}_max"] = np.maximum.reduceat(v, idx)
        else:
            out[c] = v[idx]
    return pd.DataFrame(out)


def entry_time(t: np.ndarray, inside: np.ndarray, dt: float) -> float:
    """Time from which ``inside`` holds for the rest of the run: ``t`` after the last sample
    outside (0 if always inside, ``inf`` if the last sample is outside, NaN if empty)."""
    if len(t) == 0:
        return math.nan
    bad = np.flatnonzero(~inside)
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return math.inf
    return float(t[bad[-1]] + dt)


def t_bar_of(ts: pd.DataFrame) -> np.ndarray:
    """Per axis, the first time the barrier mode (``mode == 1``) is on (NaN if never)."""
    t = ts["t"].to_numpy()
    out = np.full(6, np.nan)
    for j, a in enumerate(AXES):
        on = np.flatnonzero(ts[f"mode_{a}"].to_numpy() == 1)
        if on.size:
            out[j] = t[on[0]]
    return out


def total_variation_rate(v: np.ndarray, duration: float) -> np.ndarray:
    """``sum |v_{k+1} - v_k| / T`` along axis 0 (the chattering index of ``docs/design.md``)."""
    if len(v) < 2 or duration <= 0:
        return np.full(v.shape[1:], np.nan)
    return np.abs(np.diff(v, axis=0)).sum(axis=0) / duration


def fmt(v: Any, digits: int = 3) -> str:
    """Compact number for tables: 3 significant digits, ``inf``/``nan`` spelled out."""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if v is None:
        return "-"
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x == 0:
        return "0"
    if float(x).is_integer() and abs(x) < 1e6:
        return f"{int(x)}"
    return f"{x:.{digits}g}"


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> str:
    """A Markdown table (cells through :func:`fmt` unless already strings)."""
    cells = [[c if isinstance(c, str) else fmt(c) for c in r] for r in rows]
    al = align or ("l" + "r" * (len(header) - 1))
    sep = ["---:" if a == "r" else ":---" for a in al]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in cells]
    return "\n".join(lines)


# =============================================================================================
# Figure helpers
# =============================================================================================
def grid_figure(title: str, *, rows: int = 3, cols: int = 2, width: float = 11.0,
                height: float = 8.0, sharex: bool = True):
    """A ``rows x cols`` figure (position axes left, attitude axes right for 3 x 2)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    fig.suptitle(title, fontsize=12)
    return fig, axes


def axis_panels(axes) -> dict[str, Any]:
    """Map the 6 axes onto a 3 x 2 grid: x, y, z in the left column, phi, theta, psi right."""
    return {a: axes[j % 3, j // 3] for j, a in enumerate(AXES)}


def shade_window(ax, window: tuple[float, float] | None, label: bool = False) -> None:
    """Grey span of the abrupt-disturbance window ``[t_on, t_off)``."""
    if window is None or not all(math.isfinite(w) for w in window):
        return
    ax.axvspan(window[0], window[1], color="0.85", alpha=0.6, lw=0,
               label=r"abrupt $\Delta$ = 2.5 sin 2t" if label else None)


def plot_signal(ax, df: pd.DataFrame, col: str, *, color: str = "C0", label: str | None = None,
                lw: float = 1.0, ls: str = "-") -> None:
    """``df[col]`` against ``df.t``, with its bin min/max envelope when the CSV has one."""
    if f"{col}_min" in df.columns:
        ax.fill_between(df["t"], df[f"{col}_min"], df[f"{col}_max"], color=color, alpha=0.25,
                        lw=0, step="post", label=None)
    ax.plot(df["t"], df[col], color=color, lw=lw, ls=ls, label=label)


def disturbance_window(ts: pd.DataFrame) -> tuple[float, float] | None:
    """The abrupt-disturbance window ``(t_on, t_off)`` a recorded run carries in its ``attrs``
    (``None`` when the scenario has none)."""
    on = ts.attrs.get("disturbance_onset", [math.inf])[0]
    off = ts.attrs.get("disturbance_offset", [math.inf])[0]
    return (on, off) if math.isfinite(on) and math.isfinite(off) else None
