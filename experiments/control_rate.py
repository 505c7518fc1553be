"""How the expert degrades with the control rate: ``python -m experiments.control_rate``.

The expert (:class:`baselines.BarrierAdaptiveNTSMC`, Table 3 gains, docs/design.md
options) on both paper scenarios, with the controller at 1000, 500, 200, 100 and 50 Hz while the
plant is integrated by RK4 at 1 kHz (zero-order hold of the input between control steps), with
``sgn`` and ``tanh(sigma / h)`` (``h = 0.01``, Remark 3) switching -- in two blocks: without
input saturation (as the paper) and clipped to the env's default
:class:`~quadsmc_gym.simulator.ActionBounds` (what ``QuadSMC-v0`` does).

Writes ``results/control_rate.csv`` (one row per rate x switching x scenario x block),
``results/control_rate.md`` (the same as tables, plus the findings), and
``results/control_rate.png`` (drawn from the CSV).  Columns (:func:`baselines.metrics`,
docs/design.md):

* ``rmse_pos``, ``rmse_att``: RMSE over the whole run of the position axes (x, y, z) and of the
  attitude axes (phi, theta, psi), ``sqrt(mean over axes and samples of E^2)`` [m, rad];
  ``rmse_window_pos``, ``rmse_window_att``: the same on ``[10, 15)``;
* ``qhat_max``: max over axes and time of ``Qhat``; ``excursions``: barrier-band exits (all axes);
* ``thrust_peak``: max ``u_z / (M g)``; ``chattering_u_z``: total variation of ``u_z`` per second
  [N/s] (``chattering_u_z_over_mg``: the same over the hover thrust [1/s]), ``chattering_norm``: mean over the six inputs of (total variation per second) / (width of
  the input's env bound) [1/s], a unit-free chattering index; ``saturation``: fraction of input
  samples at or beyond the bounds;
* ``failed``, ``failure_time``, ``termination_reason``: the episode stopped (non-finite state or
  :class:`~quadsmc_gym.simulator.Limits`); a run that raises is a failure too (reason
  ``exception: ...``), so a diverging configuration never stops the study; ``warnings``: numpy
  floating-point warnings raised during the run (overflow on the way to divergence).
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from baselines import BarrierAdaptiveNTSMC, NTSMCGains, group_rmse, metrics, run_closed_loop
from baselines.gains import SWITCHINGS
from quadsmc_gym.layout import AXES, INPUT_NAMES
from quadsmc_gym.scenarios import scenario_names

from ._provenance import (
    check_positive,
    check_subset,
    open_study,
    provenance_markdown,
    run_cli,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from ._report import (
    fmt,
    md_table,
)

MODULE = "experiments.control_rate"
BLOCKS = ("unsaturated", "saturated")
POS, ATT = AXES[:3], AXES[3:]


@dataclass
class ControlRateArgs:
    """Arguments of ``python -m experiments.control_rate`` (one ``--flag`` per field)."""

    out: str = "results"
    """Output folder (``control_rate.csv/.md/.png``; a relative path is relative to the working
    directory)."""
    quiet: bool = False
    """Print nothing but errors (no progress lines, no list of the files written)."""
    rates: tuple[int, ...] = (1000, 500, 200, 100, 50)
    """Controller rates [Hz]; ``1 / rate`` must be a multiple of ``sim_dt``."""
    switchings: tuple[str, ...] = ("sgn", "tanh")
    """Switching functions of the robust term."""
    scenarios: tuple[str, ...] = ("paper-nominal", "paper-abrupt")
    """Registered scenarios."""
    blocks: tuple[str, ...] = BLOCKS
    """``unsaturated`` (no input clipping, as the paper) and/or ``saturated`` (env bounds)."""
    h: float = 0.01
    """Boundary layer of ``tanh(sigma / h)`` (Remark 3)."""
    sim_dt: float = 1e-3
    """RK4 step [s]."""
    duration: float = 20.0
    """Simulated time [s] per run."""
    seed: int = 0
    """Seed of the runner's per-episode generator (the paper scenarios draw nothing from it)."""

    def __post_init__(self) -> None:
        check_positive(self, "h", "sim_dt", "duration")
        for r in self.rates:
            n = 1.0 / (r * self.sim_dt) if r > 0 else 0.0
            if r <= 0 or abs(n - round(n)) > 1e-9 or round(n) < 1:
                raise ValueError(f"ControlRateArgs.rates must be positive rates whose period is a "
                                 f"multiple of sim_dt = {self.sim_dt:g} s, got {r!r}")
        check_subset(self, "switchings", SWITCHINGS)
        check_subset(self, "blocks", BLOCKS)
        check_subset(self, "scenarios", scenario_names())



def run_one(args: ControlRateArgs, scenario: str, rate: int, switching: str,
            saturate: bool) -> dict[str, Any]:
    """One configuration: its metrics row (a failure row if the run raises)."""
    control_dt = 1.0 / rate
    row: dict[str, Any] = {"block": "saturated" if saturate else "unsaturated", "rate_hz": rate,
                           "control_dt": control_dt, "switching": switching, "scenario": scenario}
    gains = NTSMCGains(switching=switching, h=args.h)
    factory = functools.partial(BarrierAdaptiveNTSMC, gains=gains)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, np.errstate(all="warn"):
        warnings.simplefilter("always", RuntimeWarning)
        try:
            ts = run_closed_loop(factory, scenario, control_dt=control_dt, sim_dt=args.sim_dt,
                                 duration=args.duration, n=1, seeds=[args.seed],
                                 saturate=saturate, record=False)
            m = metrics(ts).iloc[0]
        except Exception as exc:  # a diverging configuration is a result, not a crash
            row.update(failed=True, failure_time=math.nan,
                       termination_reason=f"exception: {type(exc).__name__}: {exc}"[:200])
            m = None
    row["warnings"] = sum(issubclass(w.category, RuntimeWarning) for w in caught)
    row["wall_s"] = time.perf_counter() - t0
    if m is None:
        return row
    span = np.asarray(ts.attrs["u_hi"]) - np.asarray(ts.attrs["u_lo"])
    chat = np.array([float(m[f"chattering_{u}"]) for u in INPUT_NAMES])
    row.update(
        rmse_pos=group_rmse(m, "rmse", POS), rmse_att=group_rmse(m, "rmse", ATT),
        rmse_window_pos=group_rmse(m, "rmse_window", POS),
        rmse_window_att=group_rmse(m, "rmse_window", ATT),
        qhat_max=max(float(m[f"qhat_max_{a}"]) for a in AXES),
        excursions=float(m["excursions"]), thrust_peak=float(m["thrust_peak"]),
        chattering_u_z=float(m["chattering_u_z"]),
        chattering_u_z_over_mg=float(m["chattering_u_z"]) / float(ts.attrs["hover_thrust"]),
        chattering_norm=float(np.mean(chat / span)),
        saturation=float(m["saturation"]), failed=bool(m["failed"]),
        failure_time=float(m["failure_time"]),
        termination_reason=m["termination_reason"] if m["failed"] else "",
        duration=float(m["duration"]))
    return row


COLUMNS = ["block", "rate_hz", "control_dt", "switching", "scenario", "rmse_pos", "rmse_att",
           "rmse_window_pos", "rmse_window_att", "qhat_max", "excursions", "thrust_peak",
           "chattering_u_z", "chattering_u_z_over_mg", "chattering_norm", "saturation", "failed", "failure_time",
           "termination_reason", "warnings", "duration", "wall_s"]


def run_all(args: ControlRateArgs) -> pd.DataFrame:
    """Every configuration, in table order (block, rate descending, switching, scenario)."""
    rows = []
    for block in args.blocks:
        for rate in sorted(args.rates, reverse=True):
            for sw in args.switchings:
                for sc in args.scenarios:
                    row = run_one(args, sc, rate, sw, block == "saturated")
                    rows.append(row)
                    if not args.quiet:
                        print(f"{block:11s} {rate:5d} Hz {sw:4s} {sc:14s} "
                          + ("FAILED " + str(row.get("termination_reason")) if row.get("failed")
                             else f"pos RMSE [10,15) {fmt(row.get('rmse_window_pos'))}")
                          + f"  ({row['wall_s']:.1f} s)", flush=True)
    return pd.DataFrame(rows).reindex(columns=COLUMNS)


def _failure_text(r: pd.Series) -> str:
    if not r["failed"]:
        return "no"
    t = r["failure_time"]
    return f"**yes**, {r['termination_reason']}" + (f" at {fmt(t)} s" if math.isfinite(t) else "")


def _ratio(x: float) -> str:
    if not math.isfinite(x):
        return fmt(x)
    return f"{x:.2g}" if x < 10 else f"{x:.0f}"


def findings(df: pd.DataFrame, args: ControlRateArgs) -> list[str]:
    """Short, computed statements: where each variant fails and how it degrades."""
    out = []
    top = max(args.rates)
    for block in df["block"].unique():
        for sc in df["scenario"].unique():
            for sw in df["switching"].unique():
                sub = df[(df.block == block) & (df.scenario == sc) & (df.switching == sw)]
                sub = sub.sort_values("rate_hz", ascending=False)
                if sub.empty:
                    continue
                failed = sub[sub["failed"].astype(bool)]
                ref = sub[sub.rate_hz == top]
                ref_rmse = float(ref["rmse_window_pos"].iloc[0]) if len(ref) else math.nan
                parts = []
                for _, r in sub.iterrows():
                    if r.rate_hz == top or r["failed"]:
                        continue
                    ratio = r["rmse_window_pos"] / ref_rmse if ref_rmse and math.isfinite(ref_rmse) else math.nan
                    parts.append(f"{r.rate_hz} Hz x{_ratio(ratio)}")
                txt = (f"- {block}, {sc}, {sw}: position RMSE on [10, 15) relative to {top} Hz "
                       f"({fmt(ref_rmse)} m): " + (", ".join(parts) if parts else "-"))
                if len(failed):
                    txt += "; **fails** at " + ", ".join(f"{int(r)} Hz" for r in failed.rate_hz)
                exc = sub[(~sub["failed"].astype(bool)) & (sub["excursions"] > 0)]
                if len(exc):
                    txt += "; barrier excursions at " + ", ".join(
                        f"{int(r.rate_hz)} Hz ({fmt(r.excursions)})" for _, r in exc.iterrows())
                out.append(txt + ".")
    return out


def render(df: pd.DataFrame, args: ControlRateArgs, prov: dict[str, Any], wall: float) -> str:
    lines = ["# The expert versus the control rate", "",
             f"Regenerate with `{prov['command']}` from the repository root ({wall:.0f} s).", "",
             "Expert `BarrierAdaptiveNTSMC`, Table 3 gains, normalised surface, barrier switch at "
             f"eps/2; tanh boundary layer h = {args.h:g}; plant RK4 at {1 / args.sim_dt:g} Hz with "
             f"the input held between control steps; {args.duration:g} s per run; one run per row "
             "(the paper scenarios are deterministic). *unsaturated*: no input clipping (as the "
             "paper); *saturated*: inputs clipped to the env's default `ActionBounds`. RMSE of "
             "pos / att = over the axes (x, y, z) / (phi, theta, psi); chattering u_z / (M g): "
             "total variation of u_z per second over the hover thrust; chattering (norm.): mean "
             "over the six inputs of total variation per second over the bound's width; saturation: "
             "fraction of input samples at or beyond the env's bounds (clipped only in the "
             "saturated block). A failed run's metrics cover the samples before the failure "
             "(n/a: none in the window).", ""]
    lines += ["## Findings", ""] + findings(df, args) + [""]
    hdr = ["rate [Hz]", "switching", "scenario", "pos RMSE", "att RMSE", "pos RMSE [10,15)",
           "att RMSE [10,15)", "max Qhat", "excursions", "peak u_z/(M g)",
           "chattering u_z/(M g) [1/s]", "chattering (norm.) [1/s]", "saturation", "failure"]
    for block in df["block"].unique():
        sub = df[df.block == block]
        lines += [f"## {block}", ""]
        rows = []
        for _, r in sub.iterrows():
            rows.append([str(int(r.rate_hz)), r.switching, r.scenario, r.rmse_pos, r.rmse_att,
                         r.rmse_window_pos, r.rmse_window_att, r.qhat_max, r.excursions,
                         r.thrust_peak, r.chattering_u_z_over_mg, r.chattering_norm,
                         r.saturation, _failure_text(r)])
        lines.append(md_table(hdr, rows, align="lll" + "r" * 10 + "l"))
        lines.append("")
    lines += ["Figure: `control_rate.png`, drawn from `control_rate.csv`.", ""]
    lines.append(provenance_markdown(prov))
    return "\n".join(lines)


def figure(df: pd.DataFrame) -> Figure:
    """Position RMSE on [10, 15) and u_z chattering versus the rate, per block (from the CSV)."""
    blocks = list(df["block"].unique())
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, len(blocks), sharex=True, squeeze=False)
    fig.suptitle("Expert versus control rate (plant RK4 at 1 kHz); x = failed run", fontsize=11)
    styles = {("paper-nominal", "sgn"): ("C0", "--", "o"), ("paper-nominal", "tanh"): ("C1", "--", "s"),
              ("paper-abrupt", "sgn"): ("C0", "-", "o"), ("paper-abrupt", "tanh"): ("C1", "-", "s")}
    for j, block in enumerate(blocks):
        for i, (col, label) in enumerate((("rmse_window_pos", "position RMSE on [10, 15) [m]"),
                                          ("chattering_u_z_over_mg", "chattering u_z / (M g) [1/s]"))):
            ax = axes[i, j]
            for (sc, sw), sub in df[df.block == block].groupby(["scenario", "switching"]):
                color, ls, marker = styles.get((sc, sw), ("C2", "-", "^"))
                sub = sub.sort_values("rate_hz")
                ok = ~sub["failed"].astype(bool)
                ax.plot(sub.rate_hz[ok], sub[col][ok], color=color, ls=ls, marker=marker, ms=4,
                        label=f"{sc}, {sw}")
                bad = sub[~ok]
                if len(bad):
                    y = np.where(np.isfinite(bad[col]), bad[col], np.nan)
                    finite = df[col].to_numpy(dtype=float)
                    finite = finite[np.isfinite(finite)]
                    top = float(finite.max()) if finite.size else 1.0
                    ax.plot(bad.rate_hz, np.nan_to_num(y, nan=top), ls="none", marker="x",
                            color=color, ms=9, mew=2)
            ax.set_xscale("log")
            vals = df.loc[df.block == block, col].to_numpy(dtype=float)
            if np.any(np.isfinite(vals) & (vals > 0)):
                ax.set_yscale("log")
            ax.set_xticks(sorted(df.rate_hz.unique()), [str(int(r)) for r in sorted(df.rate_hz.unique())])
            ax.minorticks_off()
            ax.set_ylabel(label)
            ax.set_title(block, fontsize=10)
            ax.grid(True, which="major", alpha=0.3)
            if i == 1:
                ax.set_xlabel("control rate [Hz]")
            if i == 0 and j == 0:
                ax.legend(fontsize=8)
    return fig


def main(args: ControlRateArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Run the study; write ``control_rate.csv``, ``.md`` and ``.png``."""
    return run_cli(ControlRateArgs, _study, args)


def _study(args: ControlRateArgs) -> dict[str, Any]:
    t0 = time.perf_counter()
    out, prov = open_study(MODULE, args, [args.seed])
    df = run_all(args)
    csv = write_csv_atomic(df, out / "control_rate.csv", prov, notes={
        "contents": "one row per block x rate x switching x scenario; columns in the docstring "
                    "of experiments/control_rate.py"})
    png = save_figure(figure(df), out / "control_rate.png", prov)
    wall = time.perf_counter() - t0
    md = write_text_atomic(out / "control_rate.md", render(df, args, prov, wall))
    return {"table": df, "files": [csv, md, png]}


if __name__ == "__main__":
    main()
