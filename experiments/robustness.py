"""Robustness of the expert beyond the paper: ``python -m experiments.robustness``.

Two controllers on ``paper-abrupt-reference`` (the ``reference`` vehicle, z(0) = [0.5, 0.1] x 6,
the abrupt ``2.5 sin 2t`` on [10, 15) s), 100 Hz control, plant RK4 at 1 kHz, inputs saturated
as in the env:

* ``expert-virtual``: :class:`baselines.BarrierAdaptiveNTSMC` (Table 3 gains, ``tanh``) on the
  six virtual inputs (``action_mode="virtual"``);
* ``cascade-rotor``: :class:`baselines.CascadeNTSMC` on the four rotor speeds
  (``action_mode="rotor"``, docs/derivation.md section 8).

Both keep the *nominal* ``reference`` model while the plant is changed (docs/derivation.md
section 9): mass, inertia and drag mismatch (``reset(options={"params": ...})``), domain
randomisation (``randomize``, ``episodes`` seeds), Gaussian observation noise
(``obs_noise_std``) and a one-step input delay (``input_delay=1``).  Every row comes from one
code path, :func:`run_episode`: the controller gets the *measured* state rebuilt from the
observation and the known reference (``q = E + q_d``, ``q' = E' + q_d'``; the attitude is
observed directly), so observation noise reaches it, and its output goes through the env's
action map.

Writes ``results/robustness.csv`` (one row per controller x condition x episode) and
``results/robustness.md`` (means over episodes).  Columns: ``rmse_pos`` (x, y, z together, m),
``rmse_yaw`` (rad), ``max_pos_error`` after 5 s (m), ``saturation`` (mean fraction of inputs
at a bound), ``failed`` / ``steps`` (the episode ended early: limits or non-finite state).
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

import quadsmc_gym  # noqa: F401
from baselines import BarrierAdaptiveNTSMC, CascadeNTSMC, NTSMCGains
from quadsmc_gym import REFERENCE
from quadsmc_gym._layout import OBS

from ._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    provenance_markdown,
    resolve_out,
    write_csv_atomic,
    write_text_atomic,
)
from .reproduce_paper import md_table

MODULE = "experiments.robustness"
SCENARIO = "paper-abrupt-reference"
CONTROLLERS = ("expert-virtual", "cascade-rotor")


@dataclass
class RobustnessArgs:
    """Arguments of ``python -m experiments.robustness`` (one ``--flag`` per field)."""

    out: str = "results"
    """Output folder (``robustness.csv/.md``), relative to the repository root."""
    episodes: int = 8
    """Seeds of the randomised condition (the others are deterministic: one episode)."""
    duration: float = 20.0
    """Episode length [s]."""
    mass_error: float = 0.2
    """Relative mass mismatch of the ``mass +/-`` conditions."""
    inertia_error: float = 0.3
    """Relative inertia mismatch of the ``inertia +`` condition."""
    drag_factor: float = 3.0
    """Factor on ``K_fd`` and ``K_fa`` of the ``drag x`` condition."""
    noise_std: float = 0.002
    """Standard deviation of the observation noise (every component, its units)."""
    seed: int = 0
    """First seed."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes!r}")
        if not self.duration > 0:
            raise ValueError(f"duration must be > 0, got {self.duration!r}")


def conditions(args: RobustnessArgs) -> list[dict[str, Any]]:
    """``(name, env kwargs, reset params, seeds)`` of every condition."""
    r = REFERENCE
    one = [args.seed]
    return [
        dict(name="nominal", env={}, params=None, seeds=one),
        dict(name=f"mass +{args.mass_error:.0%}", env={},
             params=dataclasses.replace(r, mass=r.mass * (1 + args.mass_error)), seeds=one),
        dict(name=f"mass -{args.mass_error:.0%}", env={},
             params=dataclasses.replace(r, mass=r.mass * (1 - args.mass_error)), seeds=one),
        dict(name=f"inertia +{args.inertia_error:.0%}", env={},
             params=dataclasses.replace(r, inertia=tuple(np.array(r.inertia) * (1 + args.inertia_error))),
             seeds=one),
        dict(name=f"drag x{args.drag_factor:g}", env={},
             params=dataclasses.replace(r, k_fd=tuple(np.array(r.k_fd) * args.drag_factor),
                                        k_fa=tuple(np.array(r.k_fa) * args.drag_factor)),
             seeds=one),
        dict(name="randomized (m 0.1, I 0.2, drag 0.5)",
             env={"randomize": {"mass": 0.1, "inertia": 0.2, "drag": 0.5}}, params=None,
             seeds=list(range(args.seed, args.seed + args.episodes))),
        dict(name=f"obs noise {args.noise_std:g}", env={"obs_noise_std": args.noise_std},
             params=None, seeds=list(range(args.seed, args.seed + args.episodes))),
        dict(name="input delay 1 step", env={"input_delay": 1}, params=None, seeds=one),
    ]


def make_controller(name: str, dt: float):
    if name == "expert-virtual":
        return BarrierAdaptiveNTSMC("reference", NTSMCGains(switching="tanh"), dt=dt), "virtual"
    if name == "cascade-rotor":
        return CascadeNTSMC("reference", dt=dt), "rotor"
    raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")


def run_episode(controller: str, env_kwargs: dict, params, seed: int,
                duration: float) -> dict[str, Any]:
    """One episode; the controller sees the measured state rebuilt from the observation."""
    ctrl, mode = make_controller(controller, 0.01)
    env = gym.make("QuadSMC-v0", scenario=SCENARIO, action_mode=mode, duration=duration,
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
                row = run_episode(controller, cond["env"], cond["params"], seed, args.duration)
                rows.append({"condition": cond["name"], **row})
    return pd.DataFrame(rows)


def render(df: pd.DataFrame, args: RobustnessArgs, prov: dict[str, Any], wall: float) -> str:
    lines = ["# Robustness beyond the paper", "",
             f"Regenerate with `{prov['command']}` from the repository root ({wall:.0f} s).", "",
             f"`{SCENARIO}`, 100 Hz control, {args.duration:g} s, inputs saturated; the "
             "controllers keep the nominal `reference` model. *expert-virtual*: "
             "BarrierAdaptiveNTSMC (Table 3, tanh) on the six virtual inputs; *cascade-rotor*: "
             "CascadeNTSMC on the four rotor speeds. Means over the episodes of a condition "
             "(randomised and noisy conditions: "
             f"{args.episodes} seeds; the others are deterministic). pos RMSE over x, y, z "
             "together; max |E_pos| after 5 s; failures: episodes ended by the limits.", ""]
    hdr = ["condition", "controller", "episodes", "pos RMSE [m]", "yaw RMSE [rad]",
           "max pos error t>5 s [m]", "saturation", "failures"]
    out = []
    for (cond, ctrl), g in df.groupby(["condition", "controller"], sort=False):
        out.append([cond, ctrl, str(len(g)), g.rmse_pos.mean(), g.rmse_yaw.mean(),
                    g.max_pos_error.mean(), g.saturation.mean(), str(int(g.failed.sum()))])
    lines.append(md_table(hdr, out, align="lll" + "r" * 5))
    lines += ["", provenance_markdown(prov)]
    return "\n".join(lines) + "\n"


def main(args: RobustnessArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Run the study; write ``robustness.csv`` and ``robustness.md``."""
    if not isinstance(args, RobustnessArgs):
        args = parse_args(args)
    t0 = time.perf_counter()
    out = resolve_out(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance(command_line(MODULE, args), list(range(args.seed, args.seed + args.episodes)))
    df = run_all(args)
    csv = write_csv_atomic(df, out / "robustness.csv", prov, notes={
        "contents": "one row per condition x controller x episode; columns in the docstring of "
                    "experiments/robustness.py"})
    md = write_text_atomic(out / "robustness.md", render(df, args, prov, time.perf_counter() - t0))
    print(f"wrote {csv.name}, {md.name} to {out} in {time.perf_counter() - t0:.1f} s")
    return {"table": df, "files": [csv, md]}


def parse_args(argv: Sequence[str] | None = None) -> RobustnessArgs:
    """``argv`` -> :class:`RobustnessArgs`."""
    return parse_dataclass_args(RobustnessArgs, argv, prog=f"python -m {MODULE}",
                                description=__doc__)


if __name__ == "__main__":
    main(parse_args(sys.argv[1:]))
