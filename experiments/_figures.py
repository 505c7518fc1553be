"""Figure helpers of the experiment scripts: learning curves, error vs time, performance profiles.

Each function takes a tidy :class:`pandas.DataFrame` and returns a bare
:class:`matplotlib.figure.Figure` (no pyplot state); save it with
:func:`experiments._provenance.save_figure` beside the CSV it was drawn from.  Every axes
carries an x and a y label with units, font sizes read at 100 % zoom, and panels that compare
the same quantity share their axes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["learning_curves", "error_panels", "performance_profiles", "order_controllers",
           "FONT", "COLORS"]

#: Base font size [pt] of every figure (ticks one point smaller, titles one larger).
FONT = 11
#: Display order of the benchmark's controllers (others follow in their frame order).
ORDER = ("expert-sgn", "expert-tanh", "fixed-gain-tanh", "adaptive-tanh", "equivalent-control",
         "pid", "ppo-resid", "sac-resid", "ppo-pure", "sac-pure")
#: Line colours: the tab10 cycle without its grey (grey marks the reference controller).
COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9", "#393b79", "#8c6d31")
_RC = {"font.size": FONT, "axes.labelsize": FONT, "axes.titlesize": FONT + 1,
       "xtick.labelsize": FONT - 1, "ytick.labelsize": FONT - 1, "legend.fontsize": FONT - 1}


def order_controllers(names) -> list[str]:
    """``names`` in :data:`ORDER` first, then the rest in their order of appearance."""
    seen = list(dict.fromkeys(names))
    return [c for c in ORDER if c in seen] + [c for c in seen if c not in ORDER]


def _figure(w: float, h: float):
    import matplotlib
    from matplotlib.figure import Figure

    with matplotlib.rc_context(_RC):
        return Figure(figsize=(w, h), layout="constrained")


def _need(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise KeyError(f"{what} needs columns {missing}; got {list(df.columns)}")
    if df.empty:
        raise ValueError(f"{what}: the frame is empty")


def learning_curves(curves: pd.DataFrame, *, metric: str = "rmse_all", cap: float = 10.0,
                    metric_label: str = "eval RMSE, 6 axes [m | rad]") -> object:
    """Learning curves, one column per learned controller, on shared axes.

    Parameters
    ----------
    curves : DataFrame
        ``controller, train_seed, eval_scenario, timesteps, <metric>, mean_length`` and,
        optionally, ``expert_tanh_<metric>`` (the tanh expert on ``eval_scenario``, drawn as
        a reference line), as ``results/figures/learning_curves.csv``.  ``mean_length`` is in
        control steps of 10 ms.
    metric : str
        Error column of the top row (log scale, clipped at ``cap``: a diverged evaluation
        reaches huge values).

    Returns
    -------
    matplotlib.figure.Figure
        Top row the error, bottom row the time flown [s] before a failure (20 = whole
        episode); thin lines are seeds, the thick line their median.
    """
    import matplotlib

    _need(curves, ["controller", "train_seed", "timesteps", metric, "mean_length"],
          "learning_curves")
    names = order_controllers(curves["controller"])
    ref_col = f"expert_tanh_{metric}"
    with matplotlib.rc_context(_RC):
        fig = _figure(max(3.6 * len(names), 7.0), 6.4)
        axes = np.atleast_2d(fig.subplots(2, len(names), sharex=True, sharey="row",
                                          squeeze=False))
        for k, name in enumerate(names):
            ax, axl = axes[0, k], axes[1, k]
            c = curves[curves["controller"] == name]
            for _, d in c.groupby("train_seed"):
                d = d.sort_values("timesteps")
                ax.semilogy(d["timesteps"], d[metric].clip(upper=cap), color="C0", alpha=0.35,
                            lw=0.9)
                axl.plot(d["timesteps"], d["mean_length"] / 100.0, color="C1", alpha=0.35,
                         lw=0.9)
            g = c.groupby("timesteps")
            ax.semilogy(g[metric].median().index, g[metric].median().clip(upper=cap).values,
                        color="C0", lw=2.2, label="median of seeds")
            axl.plot(g["mean_length"].median().index, g["mean_length"].median().values / 100.0,
                     color="C1", lw=2.2, label="median of seeds")
            if ref_col in c.columns and c[ref_col].notna().any():
                for j, (scen, lvl) in enumerate(c.groupby("eval_scenario")[ref_col].first().items()
                                                if "eval_scenario" in c else []):
                    ax.axhline(lvl, color="k", ls=("--", ":")[j % 2], lw=1.2,
                               label=f"tanh expert ({scen})")
            scen = ", ".join(sorted(set(c["eval_scenario"]))) if "eval_scenario" in c else ""
            ax.set_title(f"{name}\n{c['train_seed'].nunique()} seeds, eval on {scen}")
            ax.set_ylabel(metric_label)
            axl.set_ylabel("flown before failure [s]")
            for a_ in (ax, axl):
                a_.set_xlabel("training env steps")
                a_.xaxis.set_tick_params(labelbottom=True)
            axl.set_ylim(0, 21)
            for a_ in (ax, axl):
                a_.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
                a_.grid(True, which="both", alpha=0.3)
                a_.yaxis.set_tick_params(labelleft=True)
            ax.legend(loc="upper right")
        fig.suptitle(f"Learning curves (evaluation every checkpoint; error clipped at {cap:g})")
    return fig


def _with_norms(ts: pd.DataFrame) -> pd.DataFrame:
    if {"e_pos_norm", "e_att_norm"} <= set(ts.columns):
        return ts
    _need(ts, ["e_x", "e_y", "e_z", "e_phi", "e_theta", "e_psi"], "error_panels")
    out = ts.copy()
    out["e_pos_norm"] = np.sqrt((out[["e_x", "e_y", "e_z"]] ** 2).sum(axis=1))
    out["e_att_norm"] = np.sqrt((out[["e_phi", "e_theta", "e_psi"]] ** 2).sum(axis=1))
    if "train_seed" in out.columns:  # learned rows: mean over training seeds
        out = out.groupby(["controller", "t"], sort=False)[["e_pos_norm", "e_att_norm"]].mean()
        out = out.reset_index()
    return out


def error_panels(ts: pd.DataFrame, *, reference: str = "expert-tanh",
                 window: tuple[float, float] | None = (10.0, 15.0),
                 floor: float = 1e-4) -> object:
    """Position and attitude error norms vs time, one row of panels per controller.

    Parameters
    ----------
    ts : DataFrame
        ``controller, t, e_pos_norm, e_att_norm`` (``results/figures/abrupt_error.csv``), or the
        per-axis errors ``controller, t, e_x .. e_psi`` (``results/eval/abrupt_timeseries.csv``;
        learned rows are averaged over ``train_seed``).
    reference : str
        Controller drawn in grey in every other panel for comparison.
    window : (float, float) or None
        Shaded interval (the abrupt disturbance) [s].
    floor : float
        Lower limit of the log axes.
    """
    import matplotlib

    data = _with_norms(ts)
    _need(data, ["controller", "t", "e_pos_norm", "e_att_norm"], "error_panels")
    names = order_controllers(data["controller"])
    ref = data[data["controller"] == reference] if reference in names else None
    with matplotlib.rc_context(_RC):
        fig = _figure(11.0, 1.55 * len(names) + 1.0)
        axes = np.atleast_2d(fig.subplots(len(names), 2, sharex=True, sharey="col",
                                          squeeze=False))
        for i, name in enumerate(names):
            d = data[data["controller"] == name]
            for j, (col, unit) in enumerate((("e_pos_norm", "m"), ("e_att_norm", "rad"))):
                ax = axes[i, j]
                if window is not None:
                    ax.axvspan(*window, color="0.92", zorder=0)
                if ref is not None and name != reference:
                    ax.semilogy(ref["t"], np.maximum(ref[col], floor), color="0.55", lw=1.0,
                                label=reference)
                ax.semilogy(d["t"], np.maximum(d[col], floor), color=COLORS[i % len(COLORS)], lw=1.4,
                            label=name)
                ax.set_ylim(floor, None)
                ax.grid(True, which="major", alpha=0.3)
                ax.set_ylabel(f"|E_{'pos' if unit == 'm' else 'att'}| [{unit}]")
                ax.set_xlabel("t [s]")
                ax.legend(loc="upper right", ncol=2, fontsize=FONT - 2, handlelength=1.2)
                if i < len(names) - 1:
                    ax.xaxis.label.set_visible(False)  # labelled, drawn once per column
        axes[0, 0].set_title("position error norm")
        axes[0, 1].set_title("attitude error norm")
        note = (f"; shaded: [{window[0]:g}, {window[1]:g}) s abrupt disturbance"
                if window is not None else "")
        fig.suptitle(f"Tracking error vs time (grey: {reference}{note})")
    return fig


def performance_profiles(profile: pd.DataFrame, *,
                         metric_label: str = "RMSE over 6 axes [m | rad]",
                         controllers: Sequence[str] | None = None) -> object:
    """Performance profiles: fraction of runs with error <= tau, with bootstrap bands.

    Parameters
    ----------
    profile : DataFrame
        ``controller, tau, fraction, ci_low, ci_high`` from
        :func:`baselines.stats.performance_profile`.
    metric_label : str
        Name and unit of the error (the x axis, log scale).
    controllers : sequence of str, optional
        Subset and order (default: all, in :data:`ORDER`).
    """
    import matplotlib

    _need(profile, ["controller", "tau", "fraction", "ci_low", "ci_high"], "performance_profiles")
    names = list(controllers) if controllers is not None else order_controllers(profile["controller"])
    with matplotlib.rc_context(_RC):
        fig = _figure(8.0, 5.0)
        ax = fig.subplots()
        styles = ["-", "--", "-.", ":"]
        for i, name in enumerate(names):
            d = profile[profile["controller"] == name].sort_values("tau")
            color = COLORS[i % len(COLORS)]
            ax.fill_between(d["tau"], d["ci_low"], d["ci_high"], step="post", color=color,
                            alpha=0.15, lw=0)
            ax.step(d["tau"], d["fraction"], where="post", color=color,
                    ls=styles[(i // len(COLORS)) % 4], lw=1.8, label=name)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel(f"threshold tau: {metric_label}")
        ax.set_ylabel("fraction of runs with error <= tau [-]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
        ax.set_title("Performance profiles (higher and further left is better; "
                     "bands: 95 % stratified bootstrap)", fontsize=FONT)
    return fig
