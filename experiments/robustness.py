"""Robustness of the classical controllers beyond the paper: ``python -m experiments.robustness``.

Position RMSE of every controller versus the level of model mismatch and of observation noise
(issue 6), on ``paper-abrupt-reference`` (the ``reference`` vehicle, z(0) = [0.5, 0.1] x 6,
the abrupt ``2.5 sin 2t`` on [10, 15) s), 100 Hz control, plant RK4 at 1 kHz, inputs
saturated as in the env.  Controllers (:data:`CONTROLLERS`):

* ``barrier-virtual``: :class:`baselines.BarrierAdaptiveNTSMC`, the paper's expert (eq. (7)-(30),
  Table 3 gains, ``tanh`` with ``h = 0.01``, Remark 3), on the six virtual inputs
  (``action_mode="virtual"``);
* ``fixed-virtual``: :class:`baselines.FixedGainNTSMC` (Theorem 1, eq. (16), ``Q = 2.5``, tanh);
* ``adaptive-virtual``: :class:`baselines.AdaptiveNTSMC` (eq. (29) forever, tanh);
* ``pid-virtual``: :class:`baselines.PID` (default :class:`baselines.PIDGains`);
* ``cascade-rotor``: :class:`baselines.CascadeNTSMC` on the four rotor speeds
  (``action_mode="rotor"``, docs/derivation.md section 8).

All keep the *nominal* ``reference`` model while the plant or the measurement is changed
(docs/derivation.md section 9).  Conditions (:func:`conditions`; ``factor`` and ``level``
columns of the CSV):

* ``nominal`` (level 0 of every factor);
* ``mass``: relative mass mismatch in :attr:`RobustnessArgs.mass_levels` (default
  +-5, +-10, +-20 %), ``reset(options={"params": ...})``;
* ``inertia``: +30 %; ``drag``: ``K_fd`` and ``K_fa`` x3;
* ``noise``: Gaussian observation noise (``obs_noise_std``, every component, its units) of
  std in :attr:`RobustnessArgs.noise_levels` (default 0.0005, 0.001, 0.002, 0.005),
  ``noise_episodes`` seeds each;
* ``delay``: a one-step input delay (``input_delay=1``);
* ``randomized``: domain randomisation (mass 0.1, inertia 0.2, drag 0.5; ``episodes`` seeds);
* ``gust``: the held-out disturbance shape ``heldout-gust`` (paper nominal plus a 1-cosine
  gust ``1.25 (1 - cos 2(t - 10))`` on [10, 10 + pi), :func:`quadsmc_gym.disturbances.gust`)
  on the same ``reference`` vehicle (``params="reference"``), so only the disturbance differs.

Every row comes from one code path, :func:`run_episode`: the controller gets the *measured*
state rebuilt from the observation and the known reference (``q = E + q_d``,
``q' = E' + q_d'``; the attitude is observed directly), so observation noise reaches it, and
its output goes through the env's action map.

Writes ``results/robustness.csv`` (one row per condition x controller x episode),
``results/robustness.md`` (means over episodes) and ``results/robustness.png`` (from the CSV:
position RMSE vs mass mismatch and vs noise level, one line per controller, ``x`` = a level
with a failed episode).  Columns: ``condition``, ``factor``, ``level``, ``controller``,
``seed``, ``rmse_pos`` (x, y, z together, m), ``rmse_yaw`` (rad), ``max_pos_error`` after 5 s
(m), ``saturation`` (mean fraction of inputs at a bound), ``failed`` / ``steps`` /
``termination_reason`` (the episode ended early: limits or non-finite state).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

import quadsmc_gym  # noqa: F401
from baselines import (
    PID,
    AdaptiveNTSMC,
    BarrierAdaptiveNTSMC,
    CascadeNTSMC,
    FixedGainNTSMC,
    FixedGainNTSMCGains,
    NTSMCGains,
)
from quadsmc_gym import REFERENCE
from quadsmc_gym._layout import OBS

from ._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    provenance_markdown,
    resolve_out,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from .reproduce_paper import md_table

MODULE = "experiments.robustness"
SCENARIO = "paper-abrupt-reference"
GUST_SCENARIO = "heldout-gust"
CONTROLLERS = ("barrier-virtual", "fixed-virtual", "adaptive-virtual", "pid-virtual",
               "cascade-rotor")
"""Controller names (module docstring); ``*-virtual`` in virtual mode, the cascade in rotor mode."""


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


def make_controller(name: str, dt: float):
    """``(controller, action_mode)`` of a name in :data:`CONTROLLERS`, nominal ``reference`` model."""
    tanh = {"switching": "tanh"}  # h = 0.01, the NTSMCGains default
    factories = {
        "barrier-virtual": lambda: BarrierAdaptiveNTSMC("reference", NTSMCGains(**tanh), dt=dt),
        "fixed-virtual": lambda: FixedGainNTSMC("reference", FixedGainNTSMCGains(**tanh), dt=dt),
        "adaptive-virtual": lambda: AdaptiveNTSMC("reference", NTSMCGains(**tanh), dt=dt),
        "pid-virtual": lambda: PID("reference", dt=dt),
        "cascade-rotor": lambda: CascadeNTSMC("reference", dt=dt),
    }
    if name not in factories:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    return factories[name](), "rotor" if name.endswith("-rotor") else "virtual"


def run_episode(controller: str, env_kwargs: dict, params, seed: int,
                duration: float, scenario: str = SCENARIO) -> dict[str, Any]:
    """One episode; the controller sees the measured state rebuilt from the observation."""
    ctrl, mode = make_controller(controller, 0.01)
    env = gym.make("QuadSMC-v0", scenario=scenario, action_mode=mode, duration=duration,
                   **env_kwargs)
    e = env.unwrapped
    obs, info = env.reset(seed=seed, options=None if params is None else {"params": params})
    ctrl.reset(1)
    errors, sat = [], []
    terminated = False
    while True:
        o = obs.astype(np.float64)
        z = np.empty(12)
        z[0::2] = o[OBS["error"]] + info["reference"]
        z[1::2] = o[OBS["error_rate"]] + info["reference_velocity"]
        z[6:12:2] = o[OBS["attitude"]]
        ref = (info["reference"], info["reference_velocity"], info["reference_acceleration"])
        u = ctrl(info["time"], z, ref)
        obs, _, terminated, truncated, info = env.step(
            np.clip(e.physical_to_action(u), -1, 1).astype(np.float32))
        errors.append(info["error"])
        sat.append(info["saturation_fraction"])
        if terminated or truncated:
            break
    env.close()
    err = np.array(errors)
    late = err[int(5.0 / 0.01):, :3]
    return {"controller": controller, "seed": seed, "steps": len(err), "failed": bool(terminated),
            "termination_reason": info["termination_reason"],
            "rmse_pos": float(np.sqrt(np.mean(err[:, :3] ** 2))),
            "rmse_yaw": float(np.sqrt(np.mean(err[:, 5] ** 2))),
            "max_pos_error": float(np.abs(late).max()) if late.size else float("nan"),
            "saturation": float(np.mean(sat))}


def run_all(args: RobustnessArgs) -> pd.DataFrame:
    rows = []
    for cond in conditions(args):
        for controller in CONTROLLERS:
            for seed in cond["seeds"]:
                row = run_episode(controller, cond["env"], cond["params"], seed, args.duration,
                                  cond["scenario"])
                rows.append({"condition": cond["name"], "factor": cond["factor"],
                             "level": cond["level"], **row})
    return pd.DataFrame(rows)


def _cell(g: pd.DataFrame) -> str:
    """Mean position RMSE of one condition x controller, with its failures."""
    text = f"{g.rmse_pos.mean():.3g}"
    n_fail = int(g.failed.sum())
    return text + (f" ({n_fail}/{len(g)} failed)" if n_fail else "")


def render(df: pd.DataFrame, args: RobustnessArgs, prov: dict[str, Any], wall: float) -> str:
    lines = ["# Robustness beyond the paper", "",
             f"Regenerate with `{prov['command']}` from the repository root ({wall:.0f} s). "
             "Figure: `robustness.png` (from `robustness.csv`).", "",
             f"`{SCENARIO}`, 100 Hz control, {args.duration:g} s, inputs saturated; every "
             "controller keeps the nominal `reference` model. Virtual mode: *barrier* = "
             "BarrierAdaptiveNTSMC (the paper's expert, Table 3, tanh h = 0.01), *fixed* = "
             "FixedGainNTSMC (Theorem 1, Q = 2.5, tanh), *adaptive* = AdaptiveNTSMC (eq. (29) "
             "only, tanh), *pid* = PID; rotor mode: *cascade* = CascadeNTSMC on the four rotor "
             "speeds. Means over the episodes of a condition (randomised: "
             f"{args.episodes} seeds, each noise level: {args.noise_episodes} seeds; the others "
             "are deterministic, one episode). *held-out gust*: `heldout-gust` (nominal plus "
             "1.25 (1 - cos 2(t - 10)) on [10, 10 + pi)) on the `reference` vehicle. pos RMSE "
             "over x, y, z together, whole episode; failures: episodes ended by the limits.", "",
             "## Position RMSE [m] per condition and controller", ""]
    wide = []
    for cond, g in df.groupby("condition", sort=False):
        by = {c: _cell(h) for c, h in g.groupby("controller", sort=False)}
        wide.append([cond] + [by.get(c, "-") for c in CONTROLLERS])
    lines.append(md_table(["condition", *CONTROLLERS], wide, align="l" + "r" * len(CONTROLLERS)))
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
        for i, ctrl in enumerate(c for c in CONTROLLERS if c in set(curves.controller)):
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
    if not isinstance(args, RobustnessArgs):
        args = parse_args(args)
    t0 = time.perf_counter()
    out = resolve_out(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.seed, args.seed + max(args.episodes, args.noise_episodes))
    prov = provenance(command_line(MODULE, args), list(seeds))
    df = run_all(args)
    csv = write_csv_atomic(df, out / "robustness.csv", prov, notes={
        "contents": "one row per condition x controller x episode; columns in the docstring of "
                    "experiments/robustness.py"})
    md = write_text_atomic(out / "robustness.md", render(df, args, prov, time.perf_counter() - t0))
    png = save_figure(figure(df), out / "robustness.png", prov)
    print(f"wrote {csv.name}, {md.name}, {png.name} to {out} in {time.perf_counter() - t0:.1f} s")
    return {"table": df, "files": [csv, md, png]}


def parse_args(argv: Sequence[str] | None = None) -> RobustnessArgs:
    """``argv`` -> :class:`RobustnessArgs`."""
    return parse_dataclass_args(RobustnessArgs, argv, prog=f"python -m {MODULE}",
                                description=__doc__)


if __name__ == "__main__":
    main(parse_args(sys.argv[1:]))
