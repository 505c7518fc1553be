"""Reproduce Section 5 of Alattas et al. (2022): ``python -m experiments.reproduce_paper``.

Runs the expert (:class:`baselines.BarrierAdaptiveNTSMC`, Table 3 gains with the docs/design.md
section 5 options) on ``paper-nominal`` (Section 5.1) and ``paper-abrupt`` (Section 5.2) with
the controller at 1 kHz on the 1 ms RK4 simulator, without input saturation (the paper has
none), and writes to ``results/paper/`` (relative to the repository root):

* the paper's Figures 2-8 (5.1) and 9-14 (5.2) -- 3-D path, position/attitude tracking,
  tracking errors, linear surfaces ``s`` (eq. (8)), terminal surfaces ``sigma`` (eq. (11)),
  control inputs, and the gain ``Qhat`` (eq. (28)-(30)) -- as ``figNN_<scenario>_<what>.png``,
  plus ``extra_abrupt_errors.png`` (the paper shows no error plot for 5.2), each beside the
  CSV it was drawn from (same stem);
* ``summary.md``: the metrics of both scenarios (:func:`baselines.metrics`, docs/design.md
  section 9) and a comparison with what the paper's text claims; ``summary.csv``: the same
  metrics, one row per (scenario, switching).

For the chattering comparison of the summary the same two scenarios are also run with
``tanh(sigma / h)`` (Remark 3) unless ``--no-compare-tanh``.

CSV sampling: the figure CSVs hold the time series in bins of ``1 / csv_rate`` s (default
100 Hz; ``--csv-rate 1000`` keeps every 1 kHz sample).  Smooth signals (states, references,
errors) keep each bin's first sample; the chattering signals (inputs, ``s``, ``sigma``,
``Qhat``) keep the bin mean (the line) and the bin's minimum and maximum (``<col>_min``,
``<col>_max``, the shaded envelope), so neither the chattering band nor a one-sample peak is
lost.  Each CSV's header says so.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from baselines import BarrierAdaptiveNTSMC, NTSMCGains, group_rmse, metrics, run_closed_loop
from baselines.gains import SURFACES, SWITCHINGS
from quadsmc_gym import get_scenario
from quadsmc_gym.layout import AXES, INPUT_NAMES
from quadsmc_gym.params import PRESETS

from ._provenance import (
    check_choice,
    check_positive,
    open_study,
    provenance_markdown,
    run_cli,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from ._report import (
    AXIS_LABEL,
    AXIS_TEX,
    INPUT_UNIT,
    axis_panels,
    decimate,
    decimation_factor,
    disturbance_window,
    entry_time,
    fmt,
    grid_figure,
    md_table,
    plot_signal,
    shade_window,
    t_bar_of,
    total_variation_rate,
)

MODULE = "experiments.reproduce_paper"
SCENARIOS = ("paper-nominal", "paper-abrupt")



@dataclass
class ReproduceArgs:
    """Arguments of ``python -m experiments.reproduce_paper`` (one ``--flag`` per field)."""

    out: str = "results/paper"
    """Output folder (a relative path is relative to the working directory)."""
    quiet: bool = False
    """Print nothing but errors (no progress lines, no list of the files written)."""
    control_dt: float = 1e-3
    """Controller period [s] (the paper's figures need 1 kHz)."""
    sim_dt: float = 1e-3
    """RK4 step [s]; ``control_dt`` must be a multiple of it."""
    duration: float = 20.0
    """Simulated time [s] per scenario (the paper gives none; docs/design.md)."""
    params: str = "paper"
    """Parameter preset of plant and controller (``paper`` = Table 2 as printed)."""
    switching: str = "sgn"
    """Switching function of the robust term: ``sgn`` (eq. (27), the paper's figures) or ``tanh``."""
    h: float = 0.01
    """Boundary layer of ``tanh(sigma / h)`` (Remark 3)."""
    switch_fraction: float = 0.5
    """``t_bar`` when ``|sigma|`` first drops below this fraction of ``eps`` (1.0 = the paper's rule)."""
    surface: str = "normalized"
    """``normalized`` (``s = C2^-1 C1 E + E'``, default) or ``literal`` (eq. (8) as printed)."""
    compare_tanh: bool = True
    """Also run ``tanh(sigma / h)`` for the summary's chattering comparison."""
    csv_rate: float = 100.0
    """Sample rate of the figure CSVs [Hz] (``1 / control_dt`` keeps every sample)."""
    seed: int = 0
    """Seed of the runner's per-episode generator (the paper scenarios draw nothing from it)."""

    def __post_init__(self) -> None:
        check_positive(self, "control_dt", "sim_dt", "duration", "h", "csv_rate")
        check_choice(self, "switching", SWITCHINGS)
        check_choice(self, "surface", SURFACES)
        check_choice(self, "params", sorted(PRESETS))
        if not 0.0 < self.switch_fraction <= 1.0:
            raise ValueError(f"ReproduceArgs.switch_fraction must be in (0, 1], got {self.switch_fraction!r}")

    def gains(self, switching: str | None = None) -> NTSMCGains:
        """Table 3 gains with this run's options."""
        return NTSMCGains(switching=self.switching if switching is None else switching, h=self.h,
                          switch_fraction=self.switch_fraction, surface=self.surface)


@dataclass(frozen=True)
class FigureSpec:
    """One figure of the paper's Section 5."""

    stem: str
    """File stem (PNG and CSV)."""
    scenario: str
    kind: str
    """``path3d``, ``tracking``, ``errors``, ``s``, ``sigma``, ``inputs`` or ``qhat``."""
    title: str
    """The paper's caption (or ours for the extra figure)."""


FIGURES = (
    FigureSpec("fig02_nominal_path3d", "paper-nominal", "path3d",
               "Figure 2: 3-D tracking of the quad-rotor (Section 5.1)"),
    FigureSpec("fig03_nominal_tracking", "paper-nominal", "tracking",
               "Figure 3: position and attitude tracking (Section 5.1)"),
    FigureSpec("fig04_nominal_errors", "paper-nominal", "errors",
               "Figure 4: position and attitude tracking errors E (eq. (7))"),
    FigureSpec("fig05_nominal_linear_surfaces", "paper-nominal", "s",
               "Figure 5: linear sliding surfaces s (eq. (8))"),
    FigureSpec("fig06_nominal_terminal_surfaces", "paper-nominal", "sigma",
               r"Figure 6: non-singular terminal sliding surfaces $\sigma$ (eq. (11))"),
    FigureSpec("fig07_nominal_inputs", "paper-nominal", "inputs",
               "Figure 7: control inputs (eq. (14) + (27))"),
    FigureSpec("fig08_nominal_qhat", "paper-nominal", "qhat",
               r"Figure 8: adaptive / barrier gain $\hat Q_i$ (eq. (28)-(30))"),
    FigureSpec("fig09_abrupt_inputs", "paper-abrupt", "inputs",
               "Figure 9: control inputs under the abrupt change (Section 5.2)"),
    FigureSpec("fig10_abrupt_path3d", "paper-abrupt", "path3d",
               "Figure 10: 3-D tracking under the abrupt change"),
    FigureSpec("fig11_abrupt_tracking", "paper-abrupt", "tracking",
               "Figure 11: position and attitude tracking under the abrupt change"),
    FigureSpec("fig12_abrupt_linear_surfaces", "paper-abrupt", "s",
               "Figure 12: linear sliding surfaces s under the abrupt change"),
    FigureSpec("fig13_abrupt_terminal_surfaces", "paper-abrupt", "sigma",
               r"Figure 13: non-singular sliding surfaces $\sigma$ under the abrupt change"),
    FigureSpec("fig14_abrupt_qhat", "paper-abrupt", "qhat",
               r"Figure 14: $\hat Q_i$ under the abrupt change"),
    FigureSpec("extra_abrupt_errors", "paper-abrupt", "errors",
               "Tracking errors E under the abrupt change (not a figure of the paper)"),
)


# =============================================================================================
# Figures
# =============================================================================================
def figure_data(spec: FigureSpec, ts: pd.DataFrame, factor: int) -> tuple[pd.DataFrame, dict]:
    """The columns a figure is drawn from (decimated) and the header notes of its CSV."""
    kind = spec.kind
    envelope: list[str] = []
    if kind == "path3d":
        cols = ["x", "y", "z", "x_d", "y_d", "z_d"]
    elif kind == "tracking":
        cols = [c for a in AXES for c in (a, f"{a}_d")]
    elif kind == "errors":
        cols = [f"e_{a}" for a in AXES]
    elif kind in ("s", "sigma", "qhat"):
        prefix = {"s": "s", "sigma": "sigma", "qhat": "Qhat"}[kind]
        cols = [f"{prefix}_{a}" for a in AXES]
        envelope = cols
        if kind == "qhat":
            cols = cols + [f"mode_{a}" for a in AXES]
    elif kind == "inputs":
        cols = list(INPUT_NAMES)
        envelope = cols
    else:
        raise ValueError(f"FigureSpec.kind must be a known figure kind, got {kind!r}")
    df = decimate(ts, cols, factor, envelope)
    dt = ts.attrs["control_dt"]
    notes = {
        "figure": spec.title,
        "scenario": spec.scenario,
        "controller": ts.attrs.get("controller", ""),
        "sample_rate_hz": 1.0 / (factor * dt),
        "decimated": (f"yes: bins of {factor} samples of the {1.0 / dt:g} Hz run, t = bin start; "
                      + (f"{', '.join(envelope)} = bin mean, *_min / *_max = the bin's extremes"
                         if envelope else "each value is the bin's first sample")
                      if factor > 1
                      else f"no: every sample of the {1.0 / dt:g} Hz run"),
        "columns": _column_note(kind),
    }
    return df, notes


def _column_note(kind: str) -> str:
    return {
        "path3d": "t [s]; x, y, z [m] measured; x_d, y_d, z_d [m] reference",
        "tracking": "t [s]; each axis q and its reference q_d [m or rad]",
        "errors": "t [s]; e_q = q - q_d (eq. (7)) [m or rad]",
        "s": "t [s]; s_q linear surface (eq. (8), C2-normalised unless stated)",
        "sigma": "t [s]; sigma_q terminal surface (eq. (11))",
        "inputs": "t [s]; u_x, u_y [-], u_z [N], u_phi, u_theta [N], u_psi [N m] (eq. (1)), held over each control period",
        "qhat": "t [s]; Qhat_q robust gain (eq. (28)-(30)); mode_q 0 adaptive, 1 barrier, 2 reverted",
    }[kind]


def draw_figure(spec: FigureSpec, df: pd.DataFrame, ctx: dict[str, Any]) -> Figure:
    """Draw ``spec`` from its CSV frame ``df``; ``ctx`` holds window, eps and hover thrust."""
    window = ctx.get("window")
    if spec.kind == "path3d":
        fig = Figure(figsize=(7.5, 6.5), layout="constrained")
        ax = fig.add_subplot(projection="3d")
        ax.plot(df["x"], df["y"], df["z"], color="C0", lw=1.5, label="quad-rotor")
        ax.plot(df["x_d"], df["y_d"], df["z_d"], color="C3", ls="--", lw=1.5, label="reference")
        ax.scatter([df["x"].iloc[0]], [df["y"].iloc[0]], [df["z"].iloc[0]], color="C2", s=40,
                   label=f"start z(0) = ({df['x'].iloc[0]:.2g}, {df['y'].iloc[0]:.2g}, {df['z'].iloc[0]:.2g})")
        ax.scatter([df["x_d"].iloc[-1]], [df["y_d"].iloc[-1]], [df["z_d"].iloc[-1]], color="C3",
                   marker="*", s=150, label="reference point (0.25, 0.25, 0.5)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.legend(loc="upper left", fontsize=8)
        fig.suptitle(spec.title, fontsize=11)
        return fig

    fig, axes = grid_figure(spec.title)
    panel = axis_panels(axes)
    if spec.kind == "inputs":
        for j, u in enumerate(INPUT_NAMES):
            ax = panel[AXES[j]]
            shade_window(ax, window, label=(j == 0))
            plot_signal(ax, df, u, color="C0", lw=0.7)
            ax.set_ylabel(f"${u.replace('u_', 'u_{')}}}$ {INPUT_UNIT[u]}".replace("phi", r"\phi")
                          .replace("theta", r"\theta").replace("psi", r"\psi"))
            if u == "u_z" and ctx.get("hover") is not None:
                ax.axhline(ctx["hover"], color="C3", ls=":", lw=1, label="M g (hover)")
                ax.legend(loc="upper right", fontsize=8)
        if window is not None:
            panel["x"].legend(loc="upper right", fontsize=8)
    else:
        prefix = {"tracking": "", "errors": "e_", "s": "s_", "sigma": "sigma_", "qhat": "Qhat_"}[spec.kind]
        for j, a in enumerate(AXES):
            ax = panel[a]
            shade_window(ax, window, label=(j == 0))
            if spec.kind == "tracking":
                ax.plot(df["t"], df[a], color="C0", lw=1.2, label="measured")
                ax.plot(df["t"], df[f"{a}_d"], color="C3", ls="--", lw=1.2, label="reference")
                ax.set_ylabel(AXIS_LABEL[a])
            else:
                col = f"{prefix}{a}"
                plot_signal(ax, df, col, color="C0", lw=0.9)
                sym = {"errors": "E", "s": "s", "sigma": r"\sigma", "qhat": r"\hat Q"}[spec.kind]
                ax.set_ylabel(f"${sym}_{{{AXIS_TEX[a]}}}$")
                ax.axhline(0.0, color="0.5", lw=0.5)
            if spec.kind == "sigma":
                _sigma_band(ax, f"sigma_{a}", ctx)
            if spec.kind == "qhat":
                tb = ctx.get("t_bar", np.full(6, np.nan))[j]
                if math.isfinite(tb):
                    ax.axvline(tb, color="C2", ls=":", lw=1,
                               label=rf"$\bar t$ = {tb:.3g} s (barrier on)")
                if ax.get_legend_handles_labels()[0]:
                    ax.legend(loc="upper right", fontsize=8)
        if spec.kind == "tracking" or (window is not None and spec.kind != "sigma"):
            panel["x"].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    return fig


def _sigma_band(ax, col: str, ctx: dict[str, Any]) -> None:
    """Symlog scale, linear inside ``|sigma| < eps`` so the band after ``t_bar`` is as readable
    as the reaching phase; the band ``+-eps`` and the switch threshold are drawn."""
    eps = ctx["eps"]
    frac = ctx["switch_fraction"]
    ax.set_yscale("symlog", linthresh=eps, linscale=1.5)
    for sgn in (1, -1):
        ax.axhline(sgn * eps, color="C3", ls="--", lw=0.8,
                   label=r"$\pm\varepsilon$ (barrier band)" if sgn > 0 else None)
        ax.axhline(sgn * frac * eps, color="C2", ls=":", lw=0.8,
                   label=rf"$\pm${frac:g}$\varepsilon$ (switch to barrier)" if sgn > 0 else None)
    lo, hi = ax.get_ylim()
    lo, hi = min(lo, -1.2 * eps), max(hi, 1.2 * eps)
    ax.set_ylim(lo, hi)
    ticks = [-eps, -frac * eps, 0.0, frac * eps, eps]
    decade = 10.0 ** np.ceil(np.log10(eps * 1.0001))
    while decade <= hi:
        ticks.append(decade)
        decade *= 10.0
    decade = -10.0 ** np.ceil(np.log10(eps * 1.0001))
    while decade >= lo:
        ticks.insert(0, decade)
        decade *= 10.0
    ax.set_yticks(ticks, [f"{v:g}" for v in ticks])
    ax.minorticks_off()
    if col.endswith("_x"):
        ax.legend(loc="upper right", fontsize=8)


# =============================================================================================
# Runs and summary
# =============================================================================================
def run_expert(args: ReproduceArgs, scenario: str, switching: str | None = None) -> pd.DataFrame:
    """One closed-loop run of the expert (1 kHz by default, no saturation, full record)."""
    sc = get_scenario(scenario, params=args.params)
    factory = functools.partial(BarrierAdaptiveNTSMC, gains=args.gains(switching))
    return run_closed_loop(factory, sc, control_dt=args.control_dt, sim_dt=args.sim_dt,
                           duration=args.duration, n=1, seeds=[args.seed], saturate=False,
                           record=True)


def extra_metrics(ts: pd.DataFrame, gains: NTSMCGains, band: float = 0.01) -> dict[str, Any]:
    """Diagnostics beyond :func:`baselines.metrics`: ``t_bar``, ``max |sigma|`` after it,
    settling time into ``|E| < band``, ``|E|`` at the end, max ``|u|``, chattering of ``Qhat``,
    and the fraction of samples outside the env's default action bounds."""
    t = ts["t"].to_numpy()
    dt = ts.attrs["control_dt"]
    T = len(t) * dt
    tb = t_bar_of(ts)
    sig = np.abs(ts[[f"sigma_{a}" for a in AXES]].to_numpy())
    e = np.abs(ts[[f"e_{a}" for a in AXES]].to_numpy())
    u = ts[list(INPUT_NAMES)].to_numpy()
    q = ts[[f"Qhat_{a}" for a in AXES]].to_numpy()
    lo, hi = np.asarray(ts.attrs["u_lo"]), np.asarray(ts.attrs["u_hi"])
    out: dict[str, Any] = {}
    for j, a in enumerate(AXES):
        after = t >= tb[j] if math.isfinite(tb[j]) else np.zeros(len(t), dtype=bool)
        out[f"t_bar_{a}"] = tb[j]
        out[f"sigma_max_after_tbar_{a}"] = float(sig[after, j].max()) if after.any() else math.nan
        out[f"settle_{a}"] = entry_time(t, e[:, j] < band, dt)
        out[f"final_abs_e_{a}"] = float(e[-1, j]) if len(t) else math.nan
    for j, name in enumerate(INPUT_NAMES):
        out[f"maxabs_{name}"] = float(np.abs(u[:, j]).max()) if len(t) else math.nan
        out[f"outside_bounds_{name}"] = float(np.mean((u[:, j] < lo[j]) | (u[:, j] > hi[j])))
    tvq = total_variation_rate(q, T)
    for j, a in enumerate(AXES):
        out[f"qhat_tv_{a}"] = float(tvq[j])
    out["eps"] = float(np.max(gains.array("eps")))
    return out


def run_all(args: ReproduceArgs) -> dict[tuple[str, str], tuple[pd.DataFrame, pd.Series]]:
    """Every run of the reproduction: ``{(scenario, switching): (timeseries, metrics row)}``."""
    variants = [args.switching]
    if args.compare_tanh and args.switching != "tanh":
        variants.append("tanh")
    runs = {}
    for sc in SCENARIOS:
        for sw in variants:
            ts = run_expert(args, sc, sw)
            m = metrics(ts).iloc[0].copy()
            for k, v in extra_metrics(ts, args.gains(sw)).items():
                m[k] = v
            runs[(sc, sw)] = (ts, m)
    return runs


def _per_axis_rows(m: pd.Series) -> list[list[Any]]:
    def row(label: str, key: str) -> list[Any]:
        return [label] + [m.get(f"{key}_{a}", math.nan) for a in AXES]

    return [
        row("RMSE, whole run [m / rad]", "rmse"),
        row("RMSE on [10, 15) [m / rad]", "rmse_window"),
        row("max abs E on [10, 15) [m / rad]", "maxabs_window"),
        row("abs E at the end [m / rad]", "final_abs_e"),
        row("settling: abs E < 0.01 from t = [s]", "settle"),
        row("recovery after 15 s, band 0.01 [s]", "recovery"),
        row("t_bar: barrier on at [s]", "t_bar"),
        row("max abs sigma after t_bar", "sigma_max_after_tbar"),
        row("max Qhat", "qhat_max"),
        row("Qhat total variation [1/s]", "qhat_tv"),
        row("barrier excursions", "excursions"),
    ]


def render_summary(args: ReproduceArgs, runs, prov: dict[str, Any], figures: list[str],
                   wall: float) -> str:
    """``summary.md``: settings, metrics of both scenarios, and the paper's claims checked."""
    sw = args.switching
    g = args.gains()
    eps = float(np.max(g.array("eps")))
    mu = float(np.max(g.array("mu")))
    lines = [
        "# Reproduction of Section 5 (Figures 2-14) of Alattas et al. (2022)",
        "",
        f"Regenerate with `{prov['command']}` from the repository root ({wall:.0f} s on the "
        "machine below).",
        "",
        "Settings: expert `BarrierAdaptiveNTSMC` with Table 3 gains (c1 = c2 = 0.5, alpha = 0.1, "
        f"p/q = {g.p[0]}/{g.q[0]}, mu = {mu:g}, l = {g.ell[0]:g}, eps = {eps:g}, Q_a(0) = {g.q_a0[0]:g}), "
        f"surface `{g.surface}`, switching `{sw}`" + (f" (h = {g.h[0]:g})" if sw == "tanh" else "")
        + f", barrier switch at |sigma| < {g.switch_fraction:g} eps; controller at "
        f"{1 / args.control_dt:g} Hz, RK4 at {1 / args.sim_dt:g} Hz, {args.duration:g} s, "
        f"parameter preset `{args.params}` (Table 2), **no input saturation** (as the paper). "
        "Metrics: `baselines.metrics` (docs/design.md); the window is the abrupt interval "
        "[10, 15) in both scenarios (in 5.1 it is just a steady-state window).",
        "",
    ]
    for sc in SCENARIOS:
        ts, m = runs[(sc, sw)]
        lines += [f"## {sc} ({'Section 5.1' if sc == 'paper-nominal' else 'Section 5.2'}), {sw}", ""]
        lines.append(md_table(["metric", *AXES], _per_axis_rows(m)))
        lines.append("")
        lines.append(md_table(
            ["input", *INPUT_NAMES],
            [["max abs u", *[m[f"maxabs_{u}"] for u in INPUT_NAMES]],
             ["chattering: total variation / s", *[m[f"chattering_{u}"] for u in INPUT_NAMES]],
             ["fraction outside the env's bounds", *[m[f"outside_bounds_{u}"] for u in INPUT_NAMES]]]))
        lines += ["", f"Peak thrust u_z / (M g) = {fmt(m['thrust_peak'])}; barrier excursions "
                  f"(total) = {fmt(m['excursions'])}; failed = {fmt(bool(m['failed']))}"
                  + (f" ({m['termination_reason']} at {fmt(m['failure_time'])} s)" if m["failed"] else "")
                  + ".", ""]
    variants = sorted({k[1] for k in runs})
    if len(variants) > 1:
        lines += ["## sgn versus tanh (Remark 3), same settings", ""]
        rows = []
        for sc in SCENARIOS:
            for v in variants:
                tsv, m = runs[(sc, v)]
                rows.append([sc, v + (f" (h = {g.h[0]:g})" if v == "tanh" else ""),
                             group_rmse(m, "rmse", POS_AXES), group_rmse(m, "rmse", ATT_AXES),
                             group_rmse(m, "rmse_window", POS_AXES),
                             group_rmse(m, "rmse_window", ATT_AXES),
                             max(m[f"qhat_max_{a}"] for a in AXES),
                             m["chattering_u_z"], m["chattering_u_z"] / tsv.attrs["hover_thrust"],
                             m["thrust_peak"], m["excursions"]])
        lines.append(md_table(["scenario", "switching", "pos RMSE", "att RMSE", "pos RMSE [10,15)",
                               "att RMSE [10,15)", "max Qhat", "chattering u_z [N/s]",
                               "chattering u_z / (M g) [1/s]", "peak u_z/(M g)", "excursions"],
                              rows, align="ll" + "r" * 9))
        lines += ["", "pos/att RMSE = sqrt of the mean of the per-axis mean squares over "
                  "(x, y, z) / (phi, theta, psi).", ""]
    lines += ["## The paper's text versus this reproduction", ""]
    lines += claim_lines(args, runs)
    lines += ["", "## Files", "",
              "Each PNG is drawn from the CSV with the same stem (CSV header: provenance, sample "
              "rate, columns).", ""]
    lines.append(md_table(["figure", "PNG", "CSV (same stem)"],
                          [[spec.title.replace("|", "/"), f"`{spec.stem}.png`", f"`{spec.stem}.csv`"]
                           for spec in FIGURES if f"{spec.stem}.png" in figures], align="lll"))
    lines += ["", "`summary.csv`: every metric of every run above (one row per scenario and "
              "switching; columns as in `baselines.metrics` plus `t_bar_*`, "
              "`sigma_max_after_tbar_*`, `settle_*`, `final_abs_e_*`, `maxabs_u_*`, "
              "`outside_bounds_u_*`, `qhat_tv_*`).", ""]
    lines.append(provenance_markdown(prov))
    return "\n".join(lines)


POS_AXES = ("x", "y", "z")
ATT_AXES = ("phi", "theta", "psi")



def claim_lines(args: ReproduceArgs, runs) -> list[str]:
    """Each claim of the paper's Section 5 text with the measured numbers and a verdict."""
    sw = args.switching
    g = args.gains()
    eps = float(np.max(g.array("eps")))
    mu = float(np.max(g.array("mu")))
    tsn, mn = runs[("paper-nominal", sw)]
    tsa, ma = runs[("paper-abrupt", sw)]
    out: list[str] = []

    def worst(m, key, axes=AXES):
        vals = [(float(m[f"{key}_{a}"]), a) for a in axes]
        return max(vals, key=lambda x: (math.isnan(x[0]), x[0]))

    # 1. tracking in finite time (Figs. 2-4, 10-11)
    for name, m in (("5.1", mn), ("5.2", ma)):
        settle = {a: float(m[f"settle_{a}"]) for a in AXES}
        ok = [a for a in AXES if math.isfinite(settle[a])]
        bad = [a for a in AXES if not math.isfinite(settle[a])]
        txt = (f"- **Tracking ({name}, Figs. {'2-4' if name == '5.1' else '10-11'}): \"the quad-rotor "
               f"can track the desired position and attitude in finite time\".** |E| < 0.01 for "
               f"the rest of the run from t = " + ", ".join(f"{a} {fmt(settle[a])} s" for a in ok))
        if bad:
            fe = ", ".join(f"{a} |E(T)| = {fmt(m[f'final_abs_e_{a}'])}" for a in bad)
            txt += (f"; **not** for {', '.join(bad)} within {args.duration:g} s ({fe}). With p/q = "
                    f"{g.p[0]}/{g.q[0]} > 1 the phase on sigma = 0 is not finite-time (eq. (26) "
                    "fails, see `results/claims.md` (c)): the error left when sigma first reaches "
                    "0 decays only algebraically.")
        else:
            txt += ": supported."
        out.append(txt)
    # 2. finite-time convergence of the surfaces (Figs. 5-6, 12-13)
    tb = [float(ma[f"t_bar_{a}"]) for a in AXES]
    tbn = [float(mn[f"t_bar_{a}"]) for a in AXES]
    smax = worst(ma, "sigma_max_after_tbar")
    out.append(
        f"- **Surfaces (Figs. 5-6, 12-13): \"finite-time convergence of the sliding manifolds\".** "
        f"sigma enters the band |sigma| < {g.switch_fraction:g} eps = {g.switch_fraction * eps:g} at "
        f"t_bar = {fmt(np.nanmax(tbn) if np.isfinite(tbn).any() else math.nan)} s (5.1, slowest axis) and "
        f"{fmt(np.nanmax(tb) if np.isfinite(tb).any() else math.nan)} s (5.2), and stays inside "
        f"|sigma| < eps afterwards? max {fmt(smax[0])} on {smax[1]}, {fmt(ma['excursions'])} "
        "excursions: "
        + ("supported for sigma" if smax[0] < eps and ma["excursions"] == 0 and mn["excursions"] == 0
           else "**not** supported")
        + ". The linear surface s reaches a neighbourhood of 0 only as fast as the sigma = 0 "
        "phase allows (previous item).")
    # 3. bounded, appropriate inputs (Figs. 7, 9)
    peak = max(float(mn["thrust_peak"]), float(ma["thrust_peak"]))
    outside = max(float(m[f"outside_bounds_{u}"]) for m in (mn, ma) for u in INPUT_NAMES)
    finite = bool(np.isfinite([mn[f"maxabs_{u}"] for u in INPUT_NAMES]
                              + [ma[f"maxabs_{u}"] for u in INPUT_NAMES]).all())
    inertia = get_scenario("paper-abrupt", params=args.params).params.inertia[0]
    inertia_txt = (f"With Table 2's inertia as printed ({inertia:g} kg m^2, preset `paper`) the "
                   "attitude inputs are tiny" if args.params == "paper"
                   else f"With the `{args.params}` preset's inertia ({inertia:g} kg m^2)")
    out.append(
        f"- **Inputs (Figs. 7, 9): \"the amplitude of the control inputs is appropriate, and the "
        f"control inputs are bounded\".** Bounded: {'yes' if finite else '**no**'}, peak u_z = "
        f"{fmt(peak)} M g over both scenarios; {100 * outside:.3g} % of the samples of the worst "
        f"input lie outside the env's default action bounds. {inertia_txt} "
        f"(max |u_phi| = {fmt(max(mn['maxabs_u_phi'], ma['maxabs_u_phi']))} N, "
        "docs/design.md / erratum M5).")
    # 4. chattering-free barrier gain (Figs. 8, 14)
    qmax = max(float(ma[f"qhat_max_{a}"]) for a in AXES)
    deficit = 2.5 - mu
    chat = float(ma["chattering_u_z"])
    qtv = max(float(ma[f"qhat_tv_{a}"]) for a in AXES)
    t_end = float(tsa["t"].iloc[-1]) if len(tsa) else 0.0
    t_off = tsa.attrs["disturbance_offset"][0]
    q_end = float(tsa[[f"Qhat_{a}" for a in AXES]].iloc[-1].max()) if len(tsa) else math.nan
    down = (f"; after the burst it comes back down (max over axes {fmt(q_end)} at the end; eq. (29) "
            "alone would only grow, `results/claims.md` (b))" if t_end > t_off else "")
    line = (f"- **Barrier gain (Figs. 8, 14): \"these signals are chattering-free, and they act in "
            f"the limited and bounded range around zero\".** Bounded and near zero: "
            f"{'yes' if qmax <= 1.05 * deficit else '**no**'}, max Qhat = "
            f"{fmt(qmax)} in 5.2 (the theory of `docs/derivation.md` section 4 gives max|Delta| - mu "
            f"= {deficit:g}) and {fmt(max(float(mn[f'qhat_max_{a}']) for a in AXES))} in 5.1{down}. "
            f"Chattering: with `{sw}` Qhat = |sigma|/(eps - |sigma|) inherits sigma's sampled "
            f"motion: total variation up to {fmt(qtv)} per second in 5.2, i.e. "
            f"{fmt(qtv * args.control_dt)} per control step on average, on a 0-{fmt(qmax, 2)} "
            f"signal; the total variation of u_z is {fmt(chat)} N/s = "
            f"{fmt(chat / tsa.attrs['hover_thrust'])} M g per second")
    if ("paper-abrupt", "tanh") in runs and sw != "tanh":
        mt = runs[("paper-abrupt", "tanh")][1]
        line += (f". So with `{sw}` the gain is nearly chattering-free but the inputs are not; with "
                 f"tanh(sigma/h), h = {g.h[0]:g} (Remark 3), the u_z total variation is "
                 f"{fmt(mt['chattering_u_z'])} N/s and Qhat's "
                 f"{fmt(max(float(mt[f'qhat_tv_{a}']) for a in AXES))} per second, at a position "
                 f"RMSE on [10, 15) of {fmt(group_rmse(mt, 'rmse_window', POS_AXES))} m ({sw}: "
                 f"{fmt(group_rmse(ma, 'rmse_window', POS_AXES))} m) and max Qhat "
                 f"{fmt(max(float(mt[f'qhat_max_{a}']) for a in AXES))}")
    out.append(line + ".")
    # 5. robustness to the abrupt change (5.2)
    failed = bool(ma["failed"])
    rec = {a: float(ma[f"recovery_{a}"]) for a in AXES}
    out.append(
        f"- **Abrupt change (5.2): \"the system states are stable and robust against an abrupt change "
        f"of the matched disturbances\".** Failed: {fmt(failed)}; barrier excursions "
        f"{fmt(ma['excursions'])}; position RMSE on [10, 15) "
        f"{fmt(group_rmse(ma, 'rmse_window', POS_AXES))} m (5.1 on the same window: "
        f"{fmt(group_rmse(mn, 'rmse_window', POS_AXES))} m); recovery into |E| < 0.01 after 15 s: "
        + ", ".join(f"{a} {fmt(rec[a])} s" for a in AXES)
        + " (inf: not inside the band at the end, see the tracking item).")
    return out


def main(args: ReproduceArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Run the reproduction and write every output; returns the runs and the output paths."""
    return run_cli(ReproduceArgs, _study, args)


def _study(args: ReproduceArgs) -> dict[str, Any]:
    t0 = time.perf_counter()
    out, prov = open_study(MODULE, args, [args.seed])
    runs = run_all(args)
    factor = decimation_factor(args.control_dt, args.csv_rate)
    g = args.gains()
    written: list[str] = []
    for spec in FIGURES:
        ts = runs[(spec.scenario, args.switching)][0]
        df, notes = figure_data(spec, ts, factor)
        csv = write_csv_atomic(df, out / f"{spec.stem}.csv", prov, notes=notes)
        ctx = {"window": disturbance_window(ts), "eps": float(np.max(g.array("eps"))),
               "switch_fraction": g.switch_fraction, "hover": ts.attrs.get("hover_thrust"),
               "t_bar": t_bar_of(ts)}
        fig = draw_figure(spec, df, ctx)
        png = save_figure(fig, out / f"{spec.stem}.png", prov)
        written += [png.name, csv.name]
    table = pd.DataFrame([{"scenario": sc, "switching": sw, **m.to_dict()}
                          for (sc, sw), (_, m) in runs.items()])
    write_csv_atomic(table, out / "summary.csv", prov, notes={
        "contents": "baselines.metrics of each run plus the diagnostics of "
                    "experiments.reproduce_paper.extra_metrics; one row per (scenario, switching)"})
    wall = time.perf_counter() - t0
    write_text_atomic(out / "summary.md", render_summary(args, runs, prov, written, wall))
    return {"runs": runs, "files": [out / f for f in written] + [out / "summary.md", out / "summary.csv"],
            "args": args}


if __name__ == "__main__":
    main()
