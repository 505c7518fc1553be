"""Robustness of the classical controllers beyond the paper: ``python -m experiments.robustness``.

Position RMSE of every controller versus the level of model mismatch and of observation noise,
on ``paper-abrupt-reference`` (the ``reference`` vehicle, z(0) = [0.5, 0.1] x 6,
the abrupt ``2.5 sin 2t`` on [10, 15) s), 100 Hz control, plant RK4 at 1 kHz, inputs
saturated as in the env.  Controllers: every one registered in :mod:`baselines.registry`
(``--controllers``, default all: the barrier-adaptive NTSMC expert with ``sgn`` and with
``tanh``, the fixed-gain and adaptive ablations, equivalent control, PID on the six virtual
inputs, and the ``cascade`` on the four rotor speeds, ``action_mode="rotor"``,
docs/derivation.md section 8), each with the nominal ``reference`` model (the scenario's).

The plant conditions (one at a time): mass, inertia and drag mismatch given to the plant at
reset (the controllers keep the nominal model), observation noise, a one-step input delay,
a randomised plant, and a held-out gust (``heldout-gust``: the nominal disturbance plus
``1.25 (1 - cos 2(t - 10))`` on [10, 10 + pi), :func:`quadsmc_gym.disturbances.gust`)
on the same ``reference`` vehicle (``params="reference"``), so only the disturbance differs.

Every row comes from :func:`baselines.evaluate`, the library's one rollout path: the
controller acts on the env's observation (so observation noise reaches it) and its output goes
through the env's action map; :func:`baselines.metrics` scores the episode.

Writes ``results/robustness.csv`` (one row per condition x controller x episode),
``results/robustness.md`` (means over episodes) and ``results/robustness.png`` (from the CSV:
position RMSE vs mass mismatch and vs noise level, one line per controller, ``x`` = a level
with a failed episode).  Columns: ``condition``, ``factor``, ``level``, ``controller``,
``seed``, ``rmse_pos`` (x, y, z together, m), ``rmse_yaw`` (rad), ``max_pos_error`` (max
``|E|`` over x, y, z at the samples ``t_k >= 5 s``, m), ``saturation`` (mean fraction of
inputs at a bound), ``failed`` / ``steps`` / ``termination_reason`` (the episode ended early:
limits or non-finite state).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

import quadsmc_gym  # noqa: F401
from baselines import controller_names, evaluate, get_controller, group_rmse
from quadsmc_gym import REFERENCE

from ._provenance import (
    open_study,
    provenance_markdown,
    run_cli,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from ._report import md_table

MODULE = "experiments.robustness"
SCENARIO = "paper-abrupt-reference"
GUST_SCENARIO = "heldout-gust"
LATE = 5.0
"""``max_pos_error`` is the max position error at the samples ``t_k >= LATE`` [s]."""


@dataclass
class RobustnessArgs:
    """Arguments of ``python -m experiments.robustness`` (one ``--flag`` per field)."""

    out: str = "results"
    """Output folder (``robustness.csv/.md/.png``), relative to the repository root."""
    episodes: int = 8
    """Seeds of the randomised condition."""
    noise_episodes: int = 8
    """Seeds of each noisy condition (the plant conditions are deterministic: one episode)."""
    duration: float = 20.0
    """Episode length [s]."""
    mass_levels: tuple[float, ...] = (-0.2, -0.1, -0.05, 0.05, 0.1, 0.2)
    """Relative mass mismatches of the ``mass`` conditions (0 is the nominal row)."""
    inertia_error: float = 0.3
    """Relative inertia mismatch of the ``inertia`` condition."""
    drag_factor: float = 3.0
    """Factor on ``K_fd`` and ``K_fa`` of the ``drag`` condition."""
    noise_levels: tuple[float, ...] = (0.0005, 0.001, 0.002, 0.005)
    """Observation-noise standard deviations of the ``noise`` conditions (0 is the nominal row)."""
    seed: int = 0
    """First seed."""
    controllers: tuple[str, ...] = ("all",)
    """Registered controllers to compare (:func:`baselines.controller_names`), or ``all``."""
    quiet: bool = False
    """Do not list the files written."""

    def __post_init__(self) -> None:
        for name in ("episodes", "noise_episodes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not self.duration > 0:
            raise ValueError(f"duration must be > 0, got {self.duration!r}")
        if not all(-1.0 < m < np.inf for m in self.mass_levels):
            raise ValueError(f"mass_levels must be in (-1, inf), got {self.mass_levels!r}")
        if not all(0.0 <= n < np.inf for n in self.noise_levels):
            raise ValueError(f"noise_levels must be in [0, inf), got {self.noise_levels!r}")
        allowed = [*controller_names(), "all"]
        bad = [c for c in self.controllers if c not in allowed]
        if bad or not self.controllers:
            raise ValueError(f"controllers must be a non-empty subset of {allowed}, got "
                             f"{self.controllers!r}")

    def names(self) -> tuple[str, ...]:
        """The selected controller names, in registry order."""
        sel = set(self.controllers)
        return tuple(n for n in controller_names() if sel & {n, "all"})


def conditions(args: RobustnessArgs) -> list[dict[str, Any]]:
    """Every condition: ``name, factor, level, scenario, env`` (env kwargs), ``params`` (the
    plant given at reset, ``None``: the scenario's) and ``seeds``."""
    r = REFERENCE
    one = [args.seed]

    def cond(name, factor, level, env=None, params=None, seeds=one, scenario=SCENARIO):
        return dict(name=name, factor=factor, level=float(level), scenario=scenario,
                    env=env or {}, params=params, seeds=list(seeds))

    noisy = range(args.seed, args.seed + args.noise_episodes)
    out = [cond("nominal", "nominal", 0.0)]
    out += [cond(f"mass {m:+.0%}", "mass", m, params=dataclasses.replace(r, mass=r.mass * (1 + m)))
            for m in sorted(args.mass_levels) if m != 0]
    out += [
        cond(f"inertia {args.inertia_error:+.0%}", "inertia", args.inertia_error,
             params=dataclasses.replace(r, inertia=tuple(np.array(r.inertia) * (1 + args.inertia_error)))),
        cond(f"drag x{args.drag_factor:g}", "drag", args.drag_factor,
             params=dataclasses.replace(r, k_fd=tuple(np.array(r.k_fd) * args.drag_factor),
                                        k_fa=tuple(np.array(r.k_fa) * args.drag_factor))),
    ]
    out += [cond(f"obs noise {n:g}", "noise", n, env={"obs_noise_std": n}, seeds=noisy)
            for n in sorted(args.noise_levels) if n != 0]
    out += [
        cond("input delay 1 step", "delay", 1, env={"input_delay": 1}),
        cond("randomized (m 0.1, I 0.2, drag 0.5)", "randomized", 1,
             env={"randomize": {"mass": 0.1, "inertia": 0.2, "drag": 0.5}},
             seeds=range(args.seed, args.seed + args.episodes)),
        cond("held-out gust", "gust", 2.5, env={"params": "reference"}, scenario=GUST_SCENARIO),
    ]
    return out


def run_condition(controller: str, env_kwargs: dict, params, seeds: Sequence[int],
                  duration: float, scenario: str = SCENARIO) -> list[dict[str, Any]]:
    """One row per episode of ``controller`` (a registered name) under one condition.

    ``params`` is the plant given at reset (``None``: the scenario's); the controller keeps the
    scenario's parameters as its nominal model.
    """
    table = evaluate(controller, scenario, list(seeds), env_kwargs={**env_kwargs,
                                                                    "duration": duration},
                     reset_options=None if params is None else {"params": params},
                     window=(LATE, np.inf))
    dt = get_scenario_dt(scenario)
    rows = []
    for _, m in table.iterrows():
        rows.append({
            "controller": controller, "seed": int(m["seed"]),
            "steps": int(round(float(m["duration"]) / dt)), "failed": bool(m["failed"]),
            "termination_reason": m["termination_reason"],
            "rmse_pos": group_rmse(m, "rmse", ("x", "y", "z")),
            "rmse_yaw": float(m["rmse_psi"]),
            "max_pos_error": float(np.max([m[f"maxabs_window_{a}"] for a in ("x", "y", "z")])),
            "saturation": float(m["saturation"])})
    return rows


def get_scenario_dt(scenario: str) -> float:
    """Control period of ``scenario`` [s]."""
    return quadsmc_gym.get_scenario(scenario).control_dt


def run_episode(controller: str, env_kwargs: dict, params, seed: int,
                duration: float, scenario: str = SCENARIO) -> dict[str, Any]:
    """One episode's row (:func:`run_condition` with one seed)."""
    return run_condition(controller, env_kwargs, params, [seed], duration, scenario)[0]


def run_all(args: RobustnessArgs) -> pd.DataFrame:
    rows = []
    for cond in conditions(args):
        for controller in args.names():
            for row in run_condition(controller, cond["env"], cond["params"], cond["seeds"],
                                     args.duration, cond["scenario"]):
                rows.append({"condition": cond["name"], "factor": cond["factor"],
                             "level": cond["level"], **row})
    return pd.DataFrame(rows)


def _cell(g: pd.DataFrame) -> str:
    """Mean position RMSE of one condition x controller, with its failures."""
    text = f"{g.rmse_pos.mean():.3g}"
    n_fail = int(g.failed.sum())
    return text + (f" ({n_fail}/{len(g)} failed)" if n_fail else "")


def render(df: pd.DataFrame, args: RobustnessArgs, prov: dict[str, Any], wall: float) -> str:
    names = list(dict.fromkeys(df.controller))
    lines = ["# Robustness beyond the paper", "",
             f"Regenerate with `{prov['command']}` from the repository root ({wall:.0f} s). "
             "Figure: `robustness.png` (from `robustness.csv`).", "",
             f"`{SCENARIO}`, 100 Hz control, {args.duration:g} s, inputs saturated; every "
             "controller keeps the nominal `reference` model. Controllers (registered in "
             "`baselines.registry`): "
             + "; ".join(f"*{n}* = {get_controller(n).description}" for n in names)
             + ". Means over the episodes of a condition (randomised: "
             f"{args.episodes} seeds, each noise level: {args.noise_episodes} seeds; the others "
             "are deterministic, one episode). *held-out gust*: `heldout-gust` (nominal plus "
             "1.25 (1 - cos 2(t - 10)) on [10, 10 + pi)) on the `reference` vehicle. pos RMSE "
             "over x, y, z together, whole episode; failures: episodes ended by the limits.", "",
             "## Position RMSE [m] per condition and controller", ""]
    wide = []
    for cond, g in df.groupby("condition", sort=False):
        by = {c: _cell(h) for c, h in g.groupby("controller", sort=False)}
        wide.append([cond] + [by.get(c, "-") for c in names])
    lines.append(md_table(["condition", *names], wide, align="l" + "r" * len(names)))
    lines += ["", "## All metrics (means over episodes)", ""]
    hdr = ["condition", "controller", "episodes", "pos RMSE [m]", "yaw RMSE [rad]",
           "max pos error t>5 s [m]", "saturation", "failures"]
    out = []
    for (cond, ctrl), g in df.groupby(["condition", "controller"], sort=False):
        out.append([cond, ctrl, str(len(g)), g.rmse_pos.mean(), g.rmse_yaw.mean(),
                    g.max_pos_error.mean(), g.saturation.mean(), str(int(g.failed.sum()))])
    lines.append(md_table(hdr, out, align="lll" + "r" * 5))
    lines += ["", provenance_markdown(prov)]
    return "\n".join(lines) + "\n"


def level_curves(df: pd.DataFrame, factor: str) -> pd.DataFrame:
    """Mean position RMSE and failure count per ``controller x level`` of ``factor``, with the
    nominal row as level 0 (the data of one panel of :func:`figure`)."""
    sub = df[(df.factor == factor) | (df.factor == "nominal")].copy()
    sub.loc[sub.factor == "nominal", "level"] = 0.0
    return (sub.groupby(["controller", "level"], sort=True)
               .agg(rmse_pos=("rmse_pos", "mean"), failed=("failed", "sum"),
                    episodes=("rmse_pos", "size"))
               .reset_index())


def figure(df: pd.DataFrame) -> Figure:
    """Position RMSE vs mass mismatch and vs observation-noise std, one line per controller
    (from the CSV); ``x``: a level where at least one episode failed."""
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    axes = fig.subplots(1, 2)
    fig.suptitle(f"Robustness on {SCENARIO} (nominal 'reference' model in every controller); "
                 "x = failed episode(s)", fontsize=11)
    panels = (("mass", 100.0, "plant mass mismatch [%]"),
              ("noise", 1.0, "observation noise std [units of each component]"))
    for ax, (factor, scale, xlabel) in zip(axes, panels, strict=True):
        curves = level_curves(df, factor)
        for i, ctrl in enumerate(dict.fromkeys(curves.controller)):
            cur = curves[curves.controller == ctrl]
            x = cur.level.to_numpy() * scale
            y = cur.rmse_pos.to_numpy(dtype=float)
            color = f"C{i}"
            ax.plot(x, y, color=color, marker="o", ms=4, label=ctrl)
            bad = cur.failed.to_numpy() > 0
            if bad.any():
                ax.plot(x[bad], y[bad], ls="none", marker="x", color=color, ms=10, mew=2)
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("position RMSE (x, y, z) [m]")
        ax.grid(True, which="both", alpha=0.3)
    noise = np.unique(level_curves(df, "noise").level.to_numpy())
    positive = noise[noise > 0]
    axes[1].set_xscale("symlog", linthresh=float(positive.min()) if positive.size else 1e-3)
    axes[1].set_xticks(noise, [f"{v:g}" for v in noise])
    axes[1].xaxis.set_minor_locator(NullLocator())
    axes[0].legend(fontsize=8)
    return fig


def main(args: RobustnessArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Run the study; write ``robustness.csv``, ``robustness.md`` and ``robustness.png``."""
    return run_cli(RobustnessArgs, _study, args)


def _study(args: RobustnessArgs) -> dict[str, Any]:
    t0 = time.perf_counter()
    seeds = range(args.seed, args.seed + max(args.episodes, args.noise_episodes))
    out, prov = open_study(MODULE, args, list(seeds))
    df = run_all(args)
    csv = write_csv_atomic(df, out / "robustness.csv", prov, notes={
        "contents": "one row per condition x controller x episode; columns in the docstring of "
                    "experiments/robustness.py"})
    md = write_text_atomic(out / "robustness.md", render(df, args, prov, time.perf_counter() - t0))
    png = save_figure(figure(df), out / "robustness.png", prov)
    return {"table": df, "files": [csv, md, png]}


if __name__ == "__main__":
    main()
