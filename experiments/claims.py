"""Check the expert's claimed properties in simulation: ``python -m experiments.claims``.

Each claim (issue 3, item 6) is measured, compared with its criterion, and written with its
number to ``results/claims.md`` and ``results/claims.csv`` (one row per measured quantity),
with one figure per claim beside the CSV it was drawn from (``results/claims_<x>.png/.csv``).
All runs: controller at 1 kHz on the 1 ms RK4 simulator, no input saturation (as the paper),
Table 3 gains with the docs/design.md options unless a claim changes one.

(a) **The barrier keeps sigma in its band** (eq. (28)-(30), ``docs/derivation.md`` section 4):
    defaults on ``paper-abrupt``: (a1) ``max |sigma| < eps`` after ``t_bar`` on every axis;
    (a2) ``max Qhat`` equals the disturbance deficit ``max |Delta| - mu = 2.5 - 1.5 = 1.0``;
    (a3) no barrier excursion; (a4) the tracking error recovers after the burst ends at 15 s.
(b) **The adaptive law alone only grows** (eq. (29), ablation :class:`baselines.AdaptiveNTSMC`):
    (b1) its gain grows through ``[10, 15)`` and never comes down; (b2) the barrier gain stays
    bounded and returns towards 0 after the burst.  Figure: ``Qhat`` of both.
(c) **Finite-time phase on sigma = 0 needs p/q < 1** (eq. (23)-(26), docs/design.md): on the
    ``paper-abrupt`` initial state with the nominal disturbance (so no burst interrupts the
    phase), for p/q = 3/5 the time ``|s|`` needs to fall below ``s_threshold`` after sigma first
    reaches 0 is compared with the separable solution of ``s' = -alpha sig(s)^(p/q)`` and with
    eq. (26)'s ``t_s = |s0|^(1-p/q) / (alpha (1 - p/q))`` (c1); for p/q = 5/3 eq. (26) is
    negative and ``|s|`` decays only algebraically (c2).  ``t = 0`` of eq. (26) is the first
    sample at which sigma changes sign (sigma starts at ``s(0)`` and reaches 0 at the end of the
    reaching phase), ``s0`` is ``s`` at that sample.  Figure: ``|s|`` on a log scale.
(d) **Where the barrier switches on** (docs/design.md): switching at ``|sigma| < eps`` (the
    paper) versus ``eps/2`` (default): (d1) the paper's rule gives gain spikes and thrust peaks;
    (d2) ``eps/2`` keeps ``Qhat`` at the deficit and ``u_z`` below ``2 M g``.

Why ``|s|`` has a floor in (c): with ``sgn`` at a finite rate sigma does not stay at 0 but in a
limit cycle of amplitude ``~ dt (Qhat + mu + |Delta|)`` (about 2.6e-3 at 1 kHz), which is
asymmetric (``Delta ~ 1`` pushes it up), so ``s = sigma - alpha int sig(s)`` settles where the
mean of ``sig(s)^(p/q)`` over the cycle vanishes, ``|s| ~ 1e-3``, not at 0.  ``s_threshold``
(default 5e-3) sits above that floor; ``|s - sigma| = alpha |int sig(s)^(p/q)|`` is the
chatter-free part of ``s`` and is reported too.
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

from baselines import AdaptiveNTSMC, BarrierAdaptiveNTSMC, NTSMCGains, metrics, run_closed_loop
from baselines.gains import SWITCHINGS
from quadsmc_gym import get_scenario
from quadsmc_gym.disturbances import paper_nominal
from quadsmc_gym.layout import AXES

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
)

MODULE = "experiments.claims"
SCENARIO = "paper-abrupt"
DELTA_MAX = 2.5
"""``max |Delta_i|`` of ``paper-abrupt`` (``2.5 sin 2t`` on ``[10, 15)``)."""


@dataclass
class ClaimsArgs:
    """Arguments of ``python -m experiments.claims`` (one ``--flag`` per field)."""

    out: str = "results"
    """Output folder (a relative path is relative to the working directory)."""
    quiet: bool = False
    """Print nothing but errors (no progress lines, no list of the files written)."""
    control_dt: float = 1e-3
    """Controller period [s]."""
    sim_dt: float = 1e-3
    """RK4 step [s]."""
    duration: float = 20.0
    """Simulated time [s] of every run."""
    switching: str = "sgn"
    """Switching function of every run (the paper's ``sgn`` by default)."""
    s_threshold: float = 5e-3
    """Claim (c): ``|s|`` below which the phase on sigma = 0 counts as finished."""
    qhat_tolerance: float = 0.05
    """Claim (a2): relative tolerance of ``max Qhat`` around the deficit ``max|Delta| - mu``."""
    timing_tolerance: float = 0.15
    """Claim (c1): relative tolerance of the measured versus predicted time to ``s_threshold``."""
    csv_rate: float = 100.0
    """Sample rate of the figure CSVs [Hz] (bins keep mean, min and max of chattering signals)."""
    seed: int = 0
    """Seed of the runner's per-episode generator (the scenarios here are deterministic)."""

    def __post_init__(self) -> None:
        check_positive(self, "control_dt", "sim_dt", "duration", "s_threshold", "qhat_tolerance",
                       "timing_tolerance", "csv_rate")
        check_choice(self, "switching", SWITCHINGS)


class Ledger:
    """Rows of ``claims.csv``: one measured quantity each, with its criterion and verdict."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def add(self, claim: str, quantity: str, value: Any, *, axis: str = "", unit: str = "",
            criterion: str = "", holds: bool | None = None) -> Any:
        self.rows.append({"claim": claim, "quantity": quantity, "axis": axis, "value": value,
                          "unit": unit, "criterion": criterion,
                          "holds": "" if holds is None else bool(holds)})
        return value

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows, columns=["claim", "quantity", "axis", "value", "unit",
                                                "criterion", "holds"])


def verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("**holds**" if ok else "**does not hold**")


def _run(args: ClaimsArgs, factory, scenario=SCENARIO) -> pd.DataFrame:
    return run_closed_loop(factory, scenario, control_dt=args.control_dt, sim_dt=args.sim_dt,
                           duration=args.duration, n=1, seeds=[args.seed], saturate=False,
                           record=True)


def _gains(args: ClaimsArgs, **changes) -> NTSMCGains:
    return NTSMCGains(switching=args.switching, **changes)


def _cols(prefix: str) -> list[str]:
    return [f"{prefix}_{a}" for a in AXES]


def _at(ts: pd.DataFrame, col: str, t: float) -> float:
    """``col`` at the last sample before ``t`` (NaN if none)."""
    tt = ts["t"].to_numpy()
    k = int(np.searchsorted(tt, t - 1e-12)) - 1
    return float(ts[col].iloc[k]) if 0 <= k < len(tt) else math.nan


# =============================================================================================
# (a) barrier band, gain, excursions, recovery
# =============================================================================================
def claim_a(args: ClaimsArgs, ts: pd.DataFrame, led: Ledger) -> dict[str, Any]:
    g = _gains(args)
    eps, mu = g.array("eps"), g.array("mu")
    deficit = DELTA_MAX - mu
    m = metrics(ts).iloc[0]
    t = ts["t"].to_numpy()
    dt = ts.attrs["control_dt"]
    tb = t_bar_of(ts)
    sig = np.abs(ts[_cols("sigma")].to_numpy())
    q = ts[_cols("Qhat")].to_numpy()
    e = np.abs(ts[_cols("e")].to_numpy())
    t_on = ts.attrs["disturbance_onset"][0]
    t_off = ts.attrs["disturbance_offset"][0]
    pre = (t >= t_on - 1.0) & (t < t_on)
    post = t >= t_off
    rows = []
    ok1, ok2, ok4, ok4r = [], [], [], []
    for j, a in enumerate(AXES):
        after = (t >= tb[j]) if math.isfinite(tb[j]) else np.zeros(len(t), dtype=bool)
        smax = float(sig[after, j].max()) if after.any() else math.nan
        h1 = bool(smax < eps[j]) if after.any() else None  # None: the barrier never switched on
        led.add("a1", "t_bar (barrier on)", tb[j], axis=a, unit="s")
        led.add("a1", "max |sigma| after t_bar", smax, axis=a,
                criterion=f"< eps = {eps[j]:g}", holds=h1)
        qmax = float(q[:, j].max()) if len(t) else math.nan
        in_burst = bool(np.any((t >= t_on) & (t < t_off)))
        h2 = abs(qmax - deficit[j]) <= args.qhat_tolerance * deficit[j] if in_burst else None
        led.add("a2", "max Qhat", qmax, axis=a,
                criterion=f"within {100 * args.qhat_tolerance:g} % of max|Delta| - mu = {deficit[j]:g}",
                holds=h2)
        exc = float(m[f"excursions_{a}"])
        led.add("a3", "barrier excursions", exc, axis=a, criterion="= 0", holds=exc == 0)
        rec = float(m[f"recovery_{a}"])
        h4 = None if math.isnan(rec) else math.isfinite(rec)
        led.add("a4", "recovery after t_off, band 0.01", rec, axis=a, unit="s",
                criterion="finite (back inside |E| < 0.01 for good)", holds=h4)
        band_rel = max(0.01, float(e[pre, j].max())) if pre.any() else math.nan
        rec_rel = (entry_time(t[post], e[post, j] < band_rel, dt) - t_off
                   if post.any() and math.isfinite(band_rel) else math.nan)
        h4r = None if math.isnan(rec_rel) else math.isfinite(rec_rel)
        led.add("a4", "recovery after t_off, band max(0.01, max|E| on [t_on - 1, t_on))", rec_rel,
                axis=a, unit="s", criterion="finite", holds=h4r)
        led.add("a4", "pre-disturbance band", band_rel, axis=a)
        rows.append([a, tb[j], smax, eps[j], qmax, deficit[j], exc, rec, band_rel, rec_rel])
        ok1.append(h1)
        ok2.append(h2)
        ok4.append(h4)
        ok4r.append(h4r)
    return {"rows": rows, "a1": _all(ok1), "a2": _all(ok2), "a3": float(m["excursions"]) == 0,
            "a4": _all(ok4), "a4r": _all(ok4r), "failed": bool(m["failed"]),
            "rmse_window": [float(m[f"rmse_window_{a}"]) for a in AXES]}


def _all(flags: Sequence[bool | None]) -> bool | None:
    known = [f for f in flags if f is not None]
    return None if not known else all(known)


def figure_a(args, ts, out, prov, factor) -> str:
    g = _gains(args)
    eps = float(np.max(g.array("eps")))
    df = decimate(ts, _cols("sigma"), factor, envelope=_cols("sigma"))
    stem = "claims_a_sigma"
    write_csv_atomic(df, out / f"{stem}.csv", prov, notes=_notes(ts, factor, _cols("sigma"),
                     "claim (a): sigma per axis, defaults, paper-abrupt"))
    fig, axes = grid_figure(r"(a) $\sigma$ after $\bar t$ stays inside $|\sigma| < \varepsilon$"
                            " (defaults, paper-abrupt, 1 kHz)")
    panel = axis_panels(axes)
    tb = t_bar_of(ts)
    window = disturbance_window(ts)
    for j, a in enumerate(AXES):
        ax = panel[a]
        shade_window(ax, window, label=(j == 0))
        sub = df[df["t"] >= tb[j]] if math.isfinite(tb[j]) else df.iloc[:0]
        if len(sub):
            plot_signal(ax, sub, f"sigma_{a}", lw=0.8, label=rf"$\sigma$ for $t \geq \bar t$ = {tb[j]:.3g} s")
        for s in (1, -1):
            ax.axhline(s * eps, color="C3", ls="--", lw=0.8, label=r"$\pm\varepsilon$" if s > 0 else None)
            ax.axhline(s * g.switch_fraction * eps, color="C2", ls=":", lw=0.8,
                       label=rf"$\pm${g.switch_fraction:g}$\varepsilon$" if s > 0 else None)
        ax.set_ylim(-1.2 * eps, 1.2 * eps)
        ax.set_ylabel(rf"$\sigma_{{{_tex(a)}}}$")
        ax.legend(loc="lower left", fontsize=7, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    save_figure(fig, out / f"{stem}.png", prov)
    return stem


def _tex(a: str) -> str:
    return {"phi": r"\phi", "theta": r"\theta", "psi": r"\psi"}.get(a, a)


def _notes(ts, factor, envelope, what: str) -> dict[str, Any]:
    dt = ts.attrs["control_dt"]
    return {"contents": what, "controller": ts.attrs.get("controller", ""),
            "sample_rate_hz": 1.0 / (factor * dt),
            "decimated": (f"yes: bins of {factor} samples of the {1 / dt:g} Hz run, t = bin start; "
                          f"{', '.join(envelope)} = bin mean with *_min / *_max the bin's extremes"
                          if factor > 1 else "no")}


# =============================================================================================
# (b) adaptive (no barrier) versus barrier gain
# =============================================================================================
def claim_b(args, ts_bar, ts_ad, led: Ledger) -> dict[str, Any]:
    t = ts_ad["t"].to_numpy()
    t_on = ts_ad.attrs["disturbance_onset"][0]
    t_off = ts_ad.attrs["disturbance_offset"][0]
    T = float(t[-1]) + ts_ad.attrs["control_dt"] if len(t) else 0.0
    have_window = T > t_off
    mb, ma = metrics(ts_bar).iloc[0], metrics(ts_ad).iloc[0]
    rows = []
    grow, mono, back = [], [], []
    for a in AXES:
        qa = ts_ad[f"Qhat_{a}"].to_numpy()
        qb = ts_bar[f"Qhat_{a}"].to_numpy()
        a_on, a_off, a_end = _at(ts_ad, f"Qhat_{a}", t_on), _at(ts_ad, f"Qhat_{a}", t_off), float(qa[-1])
        b_max = float(qb.max())
        b_end = float(qb[-1])
        nondecreasing = bool(np.all(np.diff(qa) >= 0.0))
        led.add("b1", "adaptive Qhat at t_on", a_on, axis=a)
        led.add("b1", "adaptive Qhat at t_off", a_off, axis=a)
        g = led.add("b1", "adaptive Qhat growth over [t_on, t_off)", a_off - a_on, axis=a,
                    criterion="> 0", holds=(a_off - a_on > 0) if have_window else None)
        led.add("b1", "adaptive Qhat never decreases", nondecreasing, axis=a,
                criterion="all increments >= 0", holds=nondecreasing)
        led.add("b1", "adaptive Qhat at the end", a_end, axis=a)
        led.add("b1", "adaptive max |sigma| on [t_on, t_off)",
                _window_max(ts_ad, f"sigma_{a}", t_on, t_off), axis=a)
        led.add("b2", "barrier max Qhat", b_max, axis=a)
        led.add("b2", "barrier Qhat at the end", b_end, axis=a,
                criterion="< 0.25 x its max (returns towards 0)",
                holds=(b_end < 0.25 * b_max) if have_window else None)
        grow.append((g > 0) if have_window else None)
        mono.append(nondecreasing)
        back.append((b_end < 0.25 * b_max) if have_window else None)
        rows.append([a, a_on, a_off, a_end, _window_max(ts_ad, f"sigma_{a}", t_on, t_off), b_max, b_end,
                     float(ma[f"rmse_window_{a}"]), float(mb[f"rmse_window_{a}"])])
    return {"rows": rows, "b1": _all(grow) if _all(grow) is None else bool(_all(grow) and all(mono)),
            "b2": _all(back)}


def _window_max(ts, col, t0, t1) -> float:
    t = ts["t"].to_numpy()
    w = (t >= t0) & (t < t1)
    return float(np.abs(ts[col].to_numpy()[w]).max()) if w.any() else math.nan


def figure_b(args, ts_bar, ts_ad, out, prov, factor) -> str:
    n = min(len(ts_bar), len(ts_ad))  # equal unless one run stopped early
    full = pd.DataFrame({"t": ts_bar["t"].to_numpy()[:n]})
    for a in AXES:
        full[f"Qhat_{a}_barrier"] = ts_bar[f"Qhat_{a}"].to_numpy()[:n]
        full[f"Qhat_{a}_adaptive"] = ts_ad[f"Qhat_{a}"].to_numpy()[:n]
    cols = [c for c in full.columns if c != "t"]
    env = [c for c in cols if c.endswith("_barrier")]
    df = decimate(full, cols, factor, envelope=env)
    stem = "claims_b_gain"
    write_csv_atomic(df, out / f"{stem}.csv", prov, notes=_notes(
        ts_bar, factor, env, "claim (b): Qhat_<axis>_barrier (BarrierAdaptiveNTSMC) and "
        "Qhat_<axis>_adaptive (AdaptiveNTSMC, eq. (29) only), paper-abrupt"))
    fig, axes = grid_figure(r"(b) gain $\hat Q$: barrier (eq. (28)-(30)) versus adaptive only "
                            "(eq. (29)), paper-abrupt, 1 kHz")
    panel = axis_panels(axes)
    window = disturbance_window(ts_bar)
    mu = float(np.max(_gains(args).array("mu")))
    for j, a in enumerate(AXES):
        ax = panel[a]
        shade_window(ax, window, label=(j == 0))
        plot_signal(ax, df, f"Qhat_{a}_barrier", color="C0", lw=0.9, label="barrier (expert)")
        ax.plot(df["t"], df[f"Qhat_{a}_adaptive"], color="C1", lw=1.5, label="adaptive only (eq. (29))")
        ax.axhline(DELTA_MAX - mu, color="C3", ls=":", lw=0.8, label=r"max$|\Delta|$ - $\mu$")
        ax.set_ylabel(rf"$\hat Q_{{{_tex(a)}}}$")
        if j == 0:
            ax.legend(loc="upper left", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    save_figure(fig, out / f"{stem}.png", prov)
    return stem


# =============================================================================================
# (c) the phase on sigma = 0: p/q = 5/3 versus 3/5, eq. (26)
# =============================================================================================
def s_phase_scenario():
    """``paper-abrupt``'s initial state with the nominal disturbance: no burst interrupts the
    phase on sigma = 0, and the initial errors (0.25 m, 0.25-0.5 rad) leave a sizeable ``s0``."""
    return get_scenario(SCENARIO).replace(disturbance=paper_nominal(),
                                          name="paper-abrupt-z0-nominal-disturbance")


def predicted_abs_s(s0: float, tau: np.ndarray, alpha: float, r: float) -> np.ndarray:
    r"""Separable solution of ``s' = -alpha sig(s)^r`` from ``|s(0)| = |s0|`` at ``tau >= 0``.

    ``|s|^(1-r) = |s0|^(1-r) - alpha (1-r) tau``: for ``r < 1`` it reaches 0 at eq. (26)'s
    ``t_s`` and stays there; for ``r > 1`` it decays algebraically and never reaches 0.
    """
    base = abs(s0) ** (1.0 - r) - alpha * (1.0 - r) * tau
    if r < 1.0:
        return np.where(base > 0, np.maximum(base, 0.0) ** (1.0 / (1.0 - r)), 0.0)
    return base ** (1.0 / (1.0 - r))


def eq26(s0: float, alpha: float, r: float) -> float:
    """Eq. (26) with absolute values: ``|s0|^(1-r) / (alpha (1-r))`` (negative for ``r > 1``)."""
    return abs(s0) ** (1.0 - r) / (alpha * (1.0 - r))


def time_to(s0: float, delta: float, alpha: float, r: float) -> float:
    """Time for the separable solution to go from ``|s0|`` to ``delta`` (0 if already below)."""
    if abs(s0) <= delta:
        return 0.0
    return (abs(s0) ** (1.0 - r) - delta ** (1.0 - r)) / (alpha * (1.0 - r))


def s_phase(ts: pd.DataFrame, delta: float, alpha: float, r: float) -> list[dict[str, Any]]:
    """Per axis: ``t0`` (first sign change of sigma), ``s0``, eq. (26), the predicted and
    measured times to ``|s| < delta`` (raw ``s`` and chatter-free ``s - sigma``)."""
    t = ts["t"].to_numpy()
    out = []
    for a in AXES:
        s = ts[f"s_{a}"].to_numpy()
        sg = ts[f"sigma_{a}"].to_numpy()
        y = s - sg
        rec: dict[str, Any] = {"axis": a, "t0": math.nan, "s0": math.nan, "eq26": math.nan,
                               "pred_delta": math.nan, "meas_delta": math.nan,
                               "meas_delta_smooth": math.nan, "floor": math.nan,
                               "abs_s_end": math.nan, "pred_abs_s_end": math.nan}
        if len(t) == 0 or sg[0] == 0:
            out.append(rec)
            continue
        cross = np.flatnonzero(np.sign(sg) != np.sign(sg[0]))
        if cross.size == 0:
            out.append(rec)
            continue
        k0 = int(cross[0])
        s0 = float(s[k0])
        rec.update(t0=float(t[k0]), s0=s0, eq26=eq26(s0, alpha, r),
                   pred_delta=time_to(s0, delta, alpha, r))
        below = np.flatnonzero(np.abs(s[k0:]) < delta)
        rec["meas_delta"] = float(t[k0 + below[0]] - t[k0]) if below.size else math.inf
        below = np.flatnonzero(np.abs(y[k0:]) < delta)
        rec["meas_delta_smooth"] = float(t[k0 + below[0]] - t[k0]) if below.size else math.inf
        settle = t >= t[k0] + 0.5
        rec["floor"] = float(np.abs(sg[settle]).max()) if settle.any() else math.nan
        rec["abs_s_end"] = float(abs(y[-1]))
        rec["pred_abs_s_end"] = float(predicted_abs_s(s0, np.array([t[-1] - t[k0]]), alpha, r)[0])
        out.append(rec)
    return out


def claim_c(args, runs: dict[str, pd.DataFrame], led: Ledger) -> dict[str, Any]:
    alpha = float(np.max(_gains(args).array("alpha")))
    delta = args.s_threshold
    res: dict[str, Any] = {}
    ok_timing: list[bool | None] = []
    ok_neg: list[bool | None] = []
    for label, ts in runs.items():
        p, q = (int(v) for v in label.split("/"))
        r = p / q
        recs = s_phase(ts, delta, alpha, r)
        res[label] = recs
        for rec in recs:
            a = rec["axis"]
            led.add("c", f"p/q={label}: t0 (sigma first reaches 0)", rec["t0"], axis=a, unit="s")
            led.add("c", f"p/q={label}: s0 = s(t0)", rec["s0"], axis=a)
            meaningful = math.isfinite(rec["s0"]) and abs(rec["s0"]) > 2 * delta
            if r < 1:
                led.add("c1", f"p/q={label}: eq. (26) t_s", rec["eq26"], axis=a, unit="s")
                led.add("c1", f"p/q={label}: predicted time to |s| < {delta:g}", rec["pred_delta"],
                        axis=a, unit="s")
                rel = (abs(rec["meas_delta_smooth"] - rec["pred_delta"]) / rec["pred_delta"]
                       if meaningful and rec["pred_delta"] > 0 else math.nan)
                h = (rel <= args.timing_tolerance) if meaningful else None
                led.add("c1", f"p/q={label}: measured time to |s| < {delta:g}", rec["meas_delta"],
                        axis=a, unit="s")
                led.add("c1", f"p/q={label}: measured time to |s - sigma| < {delta:g}",
                        rec["meas_delta_smooth"], axis=a, unit="s",
                        criterion=f"within {100 * args.timing_tolerance:g} % of the prediction "
                                  f"(axes with |s0| > {2 * delta:g})", holds=h)
                led.add("c1", f"p/q={label}: relative timing error", rel, axis=a)
                ok_timing.append(h)
            else:
                neg = rec["eq26"] < 0 if math.isfinite(rec["eq26"]) else None
                led.add("c2", f"p/q={label}: eq. (26) t_s", rec["eq26"], axis=a, unit="s",
                        criterion="< 0 (meaningless)", holds=neg)
                led.add("c2", f"p/q={label}: |s - sigma| at the end", rec["abs_s_end"], axis=a)
                led.add("c2", f"p/q={label}: predicted algebraic |s| at the end",
                        rec["pred_abs_s_end"], axis=a)
                led.add("c2", f"p/q={label}: measured time to |s - sigma| < {delta:g}",
                        rec["meas_delta_smooth"], axis=a, unit="s")
                ok_neg.append(neg)
            led.add("c", f"p/q={label}: sigma limit-cycle amplitude (max |sigma| from t0 + 0.5 s)",
                    rec["floor"], axis=a)
    res["c1"] = _all(ok_timing)
    res["c2"] = _all(ok_neg)
    res["alpha"] = alpha
    res["delta"] = delta
    return res


def figure_c(args, runs, res, out, prov, factor, show=("x", "phi")) -> str:
    alpha, delta = res["alpha"], res["delta"]
    frames = []
    for label, ts in runs.items():
        r = eval_ratio(label)
        d = pd.DataFrame({"t": ts["t"].to_numpy()})
        for rec in res[label]:
            a = rec["axis"]
            if a not in show:
                continue
            s = ts[f"s_{a}"].to_numpy()
            y = s - ts[f"sigma_{a}"].to_numpy()
            tag = label.replace("/", "_")
            d[f"abs_s_{a}_{tag}"] = np.abs(s)
            d[f"abs_s_minus_sigma_{a}_{tag}"] = np.abs(y)
            pred = np.full(len(d), np.nan)
            if math.isfinite(rec["t0"]):
                tau = d["t"].to_numpy() - rec["t0"]
                pred[tau >= 0] = predicted_abs_s(rec["s0"], tau[tau >= 0], alpha, r)
            d[f"predicted_abs_s_{a}_{tag}"] = pred
        frames.append(d.set_index("t"))
    full = pd.concat(frames, axis=1).reset_index()
    cols = [c for c in full.columns if c != "t"]
    env = [c for c in cols if c.startswith("abs_s_") and "minus" not in c]
    df = decimate(full, cols, factor, envelope=env)
    stem = "claims_c_s_phase"
    write_csv_atomic(df, out / f"{stem}.csv", prov, notes={
        **_notes(next(iter(runs.values())), factor, env,
                 "claim (c): |s|, |s - sigma| = alpha |int sig(s)^(p/q)| and the separable "
                 "solution of s' = -alpha sig(s)^(p/q) from (t0, s0); scenario "
                 "paper-abrupt-z0-nominal-disturbance"),
        "t0_s0": {lab: {rec["axis"]: [rec["t0"], rec["s0"]] for rec in res[lab] if rec["axis"] in show}
                  for lab in runs}})
    labels = list(runs)
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(len(show), len(labels), sharex=True, squeeze=False)
    fig.suptitle(r"(c) phase on $\sigma = 0$: $|s|$ after $\sigma$ first reaches 0 "
                 r"($s' = -\alpha\,\mathrm{sig}(s)^{p/q}$), paper-abrupt z(0), nominal $\Delta$",
                 fontsize=11)
    for i, a in enumerate(show):
        for j, label in enumerate(labels):
            ax = axes[i, j]
            tag = label.replace("/", "_")
            rec = next(r for r in res[label] if r["axis"] == a)
            sub = df
            col = f"abs_s_{a}_{tag}"
            if f"{col}_min" in sub:
                ax.fill_between(sub["t"], np.maximum(sub[f"{col}_min"], 1e-7), sub[f"{col}_max"],
                                color="C0", alpha=0.2, lw=0, step="post")
            ax.plot(sub["t"], np.maximum(sub[col], 1e-7), color="C0", lw=0.8, label="|s| (bin mean, band = min-max)")
            ax.plot(sub["t"], np.maximum(sub[f"abs_s_minus_sigma_{a}_{tag}"], 1e-7), color="C1",
                    lw=1.2, label=r"$|s - \sigma| = \alpha|\int \mathrm{sig}(s)^{p/q}|$")
            ax.plot(sub["t"], sub[f"predicted_abs_s_{a}_{tag}"], color="k", ls="--", lw=1.0,
                    label="separable solution from (t0, s0)")
            ax.axhline(delta, color="C3", ls=":", lw=0.8, label=f"threshold {delta:g}")
            if math.isfinite(rec["t0"]):
                ax.axvline(rec["t0"], color="0.5", lw=0.6)
                ts_abs = rec["t0"] + rec["eq26"]
                if rec["eq26"] > 0 and ts_abs <= sub["t"].iloc[-1]:
                    ax.axvline(ts_abs, color="C2", ls="--", lw=1.0,
                               label=f"eq. (26): t0 + t_s = {ts_abs:.3g} s")
            ax.set_yscale("log")
            ax.set_ylim(1e-5, 2.0)
            title = (f"{a}, p/q = {label}: s0 = {fmt(rec['s0'])} at t0 = {fmt(rec['t0'])} s; "
                     f"eq. (26) t_s = {fmt(rec['eq26'])} s")
            ax.set_title(title, fontsize=9)
            ax.set_ylabel(rf"$|s_{{{_tex(a)}}}|$")
            ax.legend(loc="lower left", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    save_figure(fig, out / f"{stem}.png", prov)
    return stem


def eval_ratio(label: str) -> float:
    p, q = (int(v) for v in label.split("/"))
    return p / q


# =============================================================================================
# (d) switching at eps versus eps/2
# =============================================================================================
def claim_d(args, runs: dict[str, pd.DataFrame], led: Ledger) -> dict[str, Any]:
    mu = float(np.max(_gains(args).array("mu")))
    deficit = DELTA_MAX - mu
    res: dict[str, Any] = {"rows": []}
    for label, ts in runs.items():
        m = metrics(ts).iloc[0]
        q = ts[_cols("Qhat")].to_numpy()
        t = ts["t"].to_numpy()
        k = np.unravel_index(int(np.argmax(q)), q.shape) if q.size else (0, 0)
        qmax = float(q.max()) if q.size else math.nan
        kz = int(np.argmax(ts["u_z"].to_numpy())) if len(t) else 0
        peak = float(m["thrust_peak"])
        res[label] = {"qmax": qmax, "peak": peak, "exc": float(m["excursions"])}
        led.add("d", f"switch {label}: max Qhat (all axes)", qmax,
                axis=AXES[k[1]] if q.size else "")
        led.add("d", f"switch {label}: time of max Qhat", float(t[k[0]]) if q.size else math.nan, unit="s")
        led.add("d", f"switch {label}: peak u_z / (M g)", peak)
        led.add("d", f"switch {label}: time of peak u_z", float(t[kz]) if len(t) else math.nan, unit="s")
        led.add("d", f"switch {label}: barrier excursions", float(m["excursions"]))
        res["rows"].append([label, qmax, float(t[k[0]]) if q.size else math.nan,
                            AXES[k[1]], peak, float(t[kz]) if len(t) else math.nan,
                            float(m["excursions"]),
                            float(np.sqrt(np.mean([m[f"rmse_window_{a}"] ** 2 for a in AXES[:3]])))])
    half, full = res["eps/2"], res["eps"]
    res["d1"] = led.add("d1", "paper's rule (eps): gain spike > 10 x the eps/2 maximum and thrust "
                        "peak > 5 M g", bool(full["qmax"] > 10 * half["qmax"] and full["peak"] > 5),
                        criterion="spike and peak", holds=bool(full["qmax"] > 10 * half["qmax"]
                                                               and full["peak"] > 5))
    ok2 = bool(half["qmax"] <= (1 + args.qhat_tolerance) * deficit and half["peak"] < 2.0)
    res["d2"] = led.add("d2", "eps/2: max Qhat <= deficit (+tolerance) and u_z < 2 M g", ok2,
                        criterion=f"max Qhat <= {(1 + args.qhat_tolerance) * deficit:g}, peak < 2",
                        holds=ok2)
    return res


def figure_d(args, runs, out, prov, factor) -> str:
    frames = []
    for label, ts in runs.items():
        tag = "half" if label == "eps/2" else "full"
        d = pd.DataFrame({"t": ts["t"].to_numpy(),
                          f"qhat_max_{tag}": ts[_cols("Qhat")].to_numpy().max(axis=1),
                          f"thrust_{tag}": ts["u_z"].to_numpy() / ts.attrs["hover_thrust"]})
        frames.append(d.set_index("t"))
    full = pd.concat(frames, axis=1).reset_index()
    cols = [c for c in full.columns if c != "t"]
    df = decimate(full, cols, factor, envelope=cols)
    stem = "claims_d_switch"
    write_csv_atomic(df, out / f"{stem}.csv", prov, notes=_notes(
        next(iter(runs.values())), factor, cols,
        "claim (d): max over the axes of Qhat and u_z / (M g); *_half = switch at eps/2 "
        "(default), *_full = at eps (paper); paper-abrupt"))
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    fig.suptitle(r"(d) barrier switch at $|\sigma| < \varepsilon$ (paper) versus "
                 r"$\varepsilon/2$ (default), paper-abrupt, 1 kHz", fontsize=11)
    window = disturbance_window(next(iter(runs.values())))
    for tag, color, name in (("full", "C3", r"switch at $\varepsilon$ (paper)"),
                             ("half", "C0", r"switch at $\varepsilon/2$ (default)")):
        for ax, col in zip(axes, (f"qhat_max_{tag}", f"thrust_{tag}"), strict=True):
            if f"{col}_max" in df:
                ax.fill_between(df["t"], df[f"{col}_min"], df[f"{col}_max"], color=color,
                                alpha=0.35, lw=0, step="post")
                ax.plot(df["t"], df[f"{col}_max"], color=color, lw=0.8, label=f"{name}: bin max")
            else:
                ax.plot(df["t"], df[col], color=color, lw=0.8, label=name)
    for ax in axes:
        shade_window(ax, window)
    axes[0].set_yscale("log")
    axes[0].set_ylabel(r"max$_i \hat Q_i$")
    axes[1].set_yscale("log")
    axes[1].set_ylabel(r"$u_z / (M g)$")
    axes[1].axhline(2.0, color="0.3", ls=":", lw=0.8, label="2 M g")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
    save_figure(fig, out / f"{stem}.png", prov)
    return stem


# =============================================================================================
# Report
# =============================================================================================
def render(args, a_res, b_res, c_res, d_res, figures, prov, wall) -> str:
    g = _gains(args)
    eps, mu = float(np.max(g.array("eps"))), float(np.max(g.array("mu")))
    lines = ["# Claims of the expert, checked in simulation", "",
             f"Regenerate with `{prov['command']}` from the repository root ({wall:.0f} s). "
             f"All runs: controller at {1 / args.control_dt:g} Hz, RK4 at {1 / args.sim_dt:g} Hz, "
             f"{args.duration:g} s, `{args.switching}` switching, no input saturation, Table 3 "
             "gains with the docs/design.md options unless stated. Every number below is in "
             "`claims.csv` (one row per quantity, with its criterion and verdict).", "",
             "| claim | statement | verdict |", "| :--- | :--- | :--- |",
             f"| a1 | max abs sigma < eps after t_bar (paper-abrupt, defaults) | {verdict(a_res['a1'])} |",
             f"| a2 | max Qhat = max abs Delta - mu = {DELTA_MAX - mu:g} (within {100 * args.qhat_tolerance:g} %) | {verdict(a_res['a2'])} |",
             f"| a3 | no barrier excursion | {verdict(a_res['a3'])} |",
             f"| a4 | the error recovers after 15 s (band 0.01 / pre-disturbance band) | {verdict(a_res['a4'])} / {verdict(a_res['a4r'])} |",
             f"| b1 | eq. (29) alone: the gain grows during [10, 15) and never decreases | {verdict(b_res['b1'])} |",
             f"| b2 | the barrier gain is bounded and returns towards 0 after 15 s | {verdict(b_res['b2'])} |",
             f"| c1 | p/q = 3/5: measured time to abs s < {args.s_threshold:g} matches s' = -alpha sig(s)^(p/q) (eq. (26)) | {verdict(c_res['c1'])} |",
             f"| c2 | p/q = 5/3: eq. (26) is negative (meaningless) | {verdict(c_res['c2'])} |",
             f"| d1 | switching at eps (paper) gives gain spikes and thrust peaks | {verdict(d_res['d1'])} |",
             f"| d2 | switching at eps/2 keeps Qhat at the deficit and u_z < 2 M g | {verdict(d_res['d2'])} |",
             ""]
    # (a)
    lines += ["## (a) The barrier band, the gain, excursions, recovery (paper-abrupt, defaults)", "",
              f"eps = {eps:g}, mu = {mu:g}, max abs Delta = {DELTA_MAX:g}. Recovery: time after "
              "t_off = 15 s until abs E stays inside the band for the rest of the run (`inf`: not "
              "inside at the end); the pre-disturbance band is max(0.01, max abs E on [9, 10)).", ""]
    lines.append(md_table(["axis", "t_bar [s]", "max abs sigma after t_bar", "eps", "max Qhat",
                           "deficit", "excursions", "recovery, 0.01 [s]", "pre-disturbance band",
                           "recovery, that band [s]"], a_res["rows"], align="l" + "r" * 9))
    lines += ["", f"Figure: `{figures['a']}.png` (data `{figures['a']}.csv`). "
              + ("A recovery of `inf` in the 0.01 band is an axis whose error was already above "
                 "0.01 before the burst: with p/q = 5/3 the phase on sigma = 0 leaves a slowly "
                 "decaying error (claim (c)); measured against its own pre-disturbance level it "
                 "recovers." if a_res["a4"] is False and a_res["a4r"] else ""), ""]
    # (b)
    lines += ["## (b) Adaptive law alone (eq. (29), `AdaptiveNTSMC`) versus the barrier gain", "",
              f"Both on paper-abrupt. The adaptive gain integrates l abs sigma (l = {g.ell[0]:g}), "
              "so it can only grow, and slowly; the barrier gain is a function of abs sigma and "
              "follows the disturbance up and down.", ""]
    lines.append(md_table(["axis", "adaptive Qhat(10)", "adaptive Qhat(15)", "adaptive Qhat(end)",
                           "adaptive max abs sigma [10,15)", "barrier max Qhat", "barrier Qhat(end)",
                           "adaptive RMSE [10,15)", "barrier RMSE [10,15)"], b_res["rows"],
                          align="l" + "r" * 8))
    lines += ["", f"Figure: `{figures['b']}.png` (data `{figures['b']}.csv`).", ""]
    # (c)
    lines += ["## (c) The phase on sigma = 0: p/q = 5/3 (Table 3) versus 3/5, eq. (26)", "",
              "Scenario: paper-abrupt's initial state z(0) = [0.5, 0.1] x 6 with the nominal "
              "disturbance 1 - 0.1 sin 2t (no burst, so nothing interrupts the phase). t0 = the "
              "first sample where sigma changes sign (sigma = s(0) at t = 0 and reaches 0 at the "
              "end of the reaching phase); s0 = s(t0); eq. (26): t_s = abs(s0)^(1-p/q) / "
              f"(alpha (1 - p/q)), alpha = {c_res['alpha']:g}; predicted time to abs s < "
              f"{c_res['delta']:g}: (abs(s0)^(1-p/q) - {c_res['delta']:g}^(1-p/q)) / (alpha (1 - p/q)). "
              "Measured: first time after t0 with abs s below the threshold (raw s, which carries "
              "sigma's sampled limit cycle, and s - sigma = -alpha int sig(s)^(p/q), its chatter-free "
              f"part). Timing is checked on axes with abs s0 > {2 * c_res['delta']:g}.", ""]
    for label in ("3/5", "5/3"):
        recs = c_res.get(label, [])
        lines += [f"p/q = {label}:", ""]
        lines.append(md_table(
            ["axis", "t0 [s]", "s0", "eq. (26) t_s [s]", f"predicted to {c_res['delta']:g} [s]",
             "measured, abs s [s]", "measured, abs(s - sigma) [s]", "abs(s - sigma) at end",
             "separable solution at end", "sigma limit cycle"],
            [[r["axis"], r["t0"], r["s0"], r["eq26"], r["pred_delta"], r["meas_delta"],
              r["meas_delta_smooth"], r["abs_s_end"], r["pred_abs_s_end"], r["floor"]] for r in recs],
            align="l" + "r" * 9))
        lines.append("")
    if c_res["c2"]:
        lines.append("For p/q = 5/3 eq. (26) returns a negative time on every axis: the phase is "
                     "not finite-time; abs s follows the algebraic decay (abs(s0)^(-2/3) + (2/3) "
                     "alpha t)^(-3/2), so an error left when sigma reaches 0 lingers (phi in "
                     "`results/paper/summary.md`).")
    if c_res["c1"]:
        lines.append("For p/q = 3/5 the phase ends in finite time as the separable solution "
                     "(eq. (26)) predicts, down to the floor set by sigma's sampled limit cycle "
                     "(abs(s - sigma) at the end, last columns); the raw abs s crosses the "
                     "threshold earlier because it carries that cycle.")
    lines += ["", f"Figure: `{figures['c']}.png` (data `{figures['c']}.csv`).", ""]
    # (d)
    lines += ["## (d) Switching to the barrier at abs sigma < eps (paper) versus eps/2 (default)", ""]
    lines.append(md_table(["switch at", "max Qhat", "at t [s]", "axis", "peak u_z / (M g)",
                           "at t [s]", "excursions", "pos RMSE [10,15)"], d_res["rows"],
                          align="l" + "r" * 7))
    lines += ["", "With the paper's rule the barrier starts where it is unbounded: the first "
              "barrier samples have abs sigma just below eps, so Qhat = abs sigma / (eps - abs sigma) "
              "spikes, and with it the thrust. With eps/2 the barrier starts at Qhat <= 1.", "",
              f"Figure: `{figures['d']}.png` (data `{figures['d']}.csv`).", ""]
    lines.append(provenance_markdown(prov))
    return "\n".join(lines)


def main(args: ClaimsArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Run every claim's simulations, write ``claims.md``, ``claims.csv`` and the figures."""
    return run_cli(ClaimsArgs, _study, args)


def _study(args: ClaimsArgs) -> dict[str, Any]:
    t0 = time.perf_counter()
    out, prov = open_study(MODULE, args, [args.seed])
    factor = decimation_factor(args.control_dt, args.csv_rate)
    led = Ledger()

    barrier = functools.partial(BarrierAdaptiveNTSMC, gains=_gains(args))
    ts_bar = _run(args, barrier)
    ts_ad = _run(args, functools.partial(AdaptiveNTSMC, gains=_gains(args)))
    ts_eps = _run(args, functools.partial(BarrierAdaptiveNTSMC, gains=_gains(args, switch_fraction=1.0)))
    sc_c = s_phase_scenario()
    c_runs = {f"{p}/{q}": _run(args, functools.partial(BarrierAdaptiveNTSMC, gains=_gains(args, p=p, q=q)),
                               sc_c) for p, q in ((5, 3), (3, 5))}

    a_res = claim_a(args, ts_bar, led)
    b_res = claim_b(args, ts_bar, ts_ad, led)
    c_res = claim_c(args, c_runs, led)
    d_res = claim_d(args, {"eps/2": ts_bar, "eps": ts_eps}, led)
    figures = {"a": figure_a(args, ts_bar, out, prov, factor),
               "b": figure_b(args, ts_bar, ts_ad, out, prov, factor),
               "c": figure_c(args, c_runs, c_res, out, prov, factor),
               "d": figure_d(args, {"eps/2": ts_bar, "eps": ts_eps}, out, prov, factor)}
    table = led.frame()
    write_csv_atomic(table, out / "claims.csv", prov, notes={
        "contents": "one measured quantity per row: claim id (a1..d2, see claims.md), quantity, "
                    "axis, value, unit, criterion, holds (empty: informative only)"})
    wall = time.perf_counter() - t0
    write_text_atomic(out / "claims.md", render(args, a_res, b_res, c_res, d_res, figures, prov, wall))
    return {"a": a_res, "b": b_res, "c": c_res, "d": d_res, "table": table,
            "files": [out / "claims.md", out / "claims.csv"]
            + [out / f"{s}.{ext}" for s in figures.values() for ext in ("png", "csv")]}


if __name__ == "__main__":
    main()
