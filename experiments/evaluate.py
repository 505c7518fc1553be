"""Evaluate every controller through one code path: ``python -m experiments.evaluate``.

Every controller -- the classical ones of :mod:`baselines` (through
:class:`baselines.ControllerPolicy`) and every learned policy shipped in ``results/models/``
(pure RL on ``QuadSMC-v0``, residual RL on ``QuadSMC-Residual-v0``) -- is an object with an
SB3-style ``predict``; :func:`rollout` steps its env with it and records each control step
from ``info`` into the tidy time-series format of :func:`baselines.run_closed_loop`
(``episode, seed, t, e_*, u_*, n_saturated, status`` plus ``excursions_*`` and ``Qhat_*``
when the controller has them), which :func:`baselines.metrics` scores.  Row ``k`` holds the
error at ``t_k`` and the input applied on ``[t_k, t_{k+1})``, exactly as in the runner.

Outputs (``results/eval/``):

* ``metrics.csv`` -- one row per (controller, training seed, scenario, episode): every column
  of :func:`baselines.metrics`, plus ``controller, kind, algo, train_seed, run, scenario,
  seed``;
* ``abrupt_timeseries.csv`` -- the ``paper-abrupt`` errors and inputs of every controller
  (the data of ``results/figures/abrupt_error.png``, drawn by ``experiments.tabulate``).

Scenarios: ``paper-abrupt`` (primary), ``paper-nominal`` and the held-out
``heldout-random-sinusoid``, ``heldout-random-step`` (random disturbances drawn at reset from
the episode seed) and ``circle-abrupt`` (another reference).  Deterministic scenarios are
run for one episode, random ones for ``episodes`` seeds.  Learned policies act
deterministically (the mean action).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

import quadsmc_gym  # noqa: F401  (registers the env ids)
from baselines import (
    PID,
    AdaptiveNTSMC,
    BarrierAdaptiveNTSMC,
    ControllerPolicy,
    EquivalentControl,
    FixedGainNTSMC,
    metrics,
)
from baselines.gains import FixedGainNTSMCGains, NTSMCGains
from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    resolve_out,
    write_csv_atomic,
)
from quadsmc_gym._layout import AXES, INPUT_NAMES, TERMINATION_REASONS

MODULE = "experiments.evaluate"
SCENARIOS = ("paper-abrupt", "paper-nominal", "heldout-random-sinusoid", "heldout-random-step",
             "circle-abrupt")
_TANH = {"switching": "tanh", "h": 0.01}
CLASSICAL: dict[str, Any] = {
    "expert-sgn": functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains()),
    "expert-tanh": functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains(**_TANH)),
    "fixed-gain-tanh": functools.partial(FixedGainNTSMC, gains=FixedGainNTSMCGains(**_TANH)),
    "adaptive-tanh": functools.partial(AdaptiveNTSMC, gains=NTSMCGains(**_TANH)),
    "equivalent-control": functools.partial(EquivalentControl, gains=NTSMCGains(**_TANH)),
    "pid": PID,
}
"""The classical rows: the barrier-adaptive NTSMC expert with ``sgn`` (eq. (27)) and with
``tanh(sigma/h)``, ``h = 0.01`` (Remark 3; the residual base), and the ablations with the same
tanh switching (fixed gain, Theorem 1; adaptive without barrier, eq. (29); equivalent control,
eq. (14)), and PID."""
_CODE = {reason: code for code, reason in TERMINATION_REASONS.items()}


@dataclass
class EvalArgs:
    """Arguments of ``python -m experiments.evaluate``."""

    scenarios: tuple[str, ...] = SCENARIOS
    """Scenarios to evaluate on (the first is the primary one, recorded as a time series)."""
    episodes: int = 5
    """Episode seeds per controller on scenarios with a random disturbance or initial state."""
    first_seed: int = 100
    """Episode seeds are ``first_seed, first_seed + 1, ...`` (held out from training)."""
    controllers: tuple[str, ...] = ("all",)
    """Classical controllers by name (:data:`CLASSICAL`), ``learned``, or ``all``."""
    models_dir: str = "results/models"
    """Folder of the shipped learned policies (one sub-folder per run)."""
    out_dir: str = "results/eval"
    """Where ``metrics.csv`` and ``abrupt_timeseries.csv`` are written."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"EvalArgs.episodes must be >= 1, got {self.episodes!r}")
        for name in self.controllers:
            if name not in (*CLASSICAL, "learned", "all"):
                raise ValueError(f"EvalArgs.controllers entries must be in "
                                 f"{[*CLASSICAL, 'learned', 'all']}, got {name!r}")


# ---- policies ------------------------------------------------------------------------------
@dataclass
class Entry:
    """One controller to evaluate: how to build its env and its policy for a scenario."""

    name: str
    kind: str  # "classical", "residual" or "pure"
    algo: str = ""
    train_seed: int = -1
    run: str = ""
    env_id: str = "QuadSMC-v0"
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    factory: Any = None
    model_dir: Path | None = None

    def make_env(self, scenario: str) -> gym.Env:
        return gym.make(self.env_id, **{**self.env_kwargs, "scenario": scenario})

    def make_policy(self, env: gym.Env):
        if self.kind == "classical":
            sc = env.unwrapped.scenario
            return ControllerPolicy(self.factory(sc.params, dt=sc.control_dt), env)
        return LearnedPolicy.load(self.model_dir, self.algo)


def _numpy_layers(modules) -> list[tuple[str, Any, Any]]:
    """``(kind, W, b)`` of a torch ``Sequential`` of ``Linear`` / ``Tanh`` / ``ReLU`` layers."""
    import torch.nn as nn

    layers = []
    for mod in modules:
        if isinstance(mod, nn.Linear):
            layers.append(("linear", mod.weight.detach().numpy().astype(np.float64).T.copy(),
                           mod.bias.detach().numpy().astype(np.float64).copy()))
        elif isinstance(mod, nn.Tanh):
            layers.append(("tanh", None, None))
        elif isinstance(mod, nn.ReLU):
            layers.append(("relu", None, None))
        elif isinstance(mod, (nn.Flatten, nn.Identity)):
            continue
        else:
            raise ValueError(f"unsupported layer {type(mod).__name__} in the actor")
    return layers


def _forward(layers, x: np.ndarray) -> np.ndarray:
    for kind, w, b in layers:
        if kind == "linear":
            x = x @ w + b
        elif kind == "tanh":
            x = np.tanh(x)
        else:
            x = np.maximum(x, 0.0)
    return x


class LearnedPolicy:
    """A saved SB3 model's *deterministic* actor as an SB3-style ``predict``, evaluated in
    numpy (float64) for speed: PPO ``clip(action_net(policy_net(obs)), -1, 1)``, SAC
    ``tanh(mu(latent_pi(obs)))`` -- exactly what ``model.predict(obs, deterministic=True)``
    computes (``tests/test_training.py`` checks the two agree to float32 rounding) -- with
    the run's frozen ``VecNormalize`` observation statistics applied first."""

    def __init__(self, model, obs_norm=None) -> None:
        self.model = model
        self.obs_norm = obs_norm
        pol = model.policy
        if hasattr(pol, "action_net"):  # PPO ActorCriticPolicy
            self._layers = (_numpy_layers(pol.mlp_extractor.policy_net)
                            + _numpy_layers([pol.action_net]))
            self._squash = False
        else:  # SAC policy
            self._layers = _numpy_layers(pol.actor.latent_pi) + _numpy_layers([pol.actor.mu])
            self._squash = True

    @classmethod
    @functools.lru_cache(maxsize=64)
    def load(cls, model_dir: Path, algo: str) -> LearnedPolicy:
        import torch
        from stable_baselines3 import PPO, SAC

        torch.set_num_threads(1)
        model = (PPO if algo == "ppo" else SAC).load(str(model_dir / "model.zip"), device="cpu")
        norm = None
        vn = model_dir / "vecnormalize.pkl"
        if vn.exists():
            import pickle

            with open(vn, "rb") as fh:
                norm = pickle.load(fh)  # a VecNormalize without its venv: only the statistics
        return cls(model, norm)

    def reset(self) -> None:
        """Stateless (MLP) policy: nothing to reset."""

    def normalize(self, observation) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if self.obs_norm is not None:
            obs = self.obs_norm.normalize_obs(obs)
        return np.asarray(obs, dtype=np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Deterministic action (float32) for one observation or a batch."""
        if not deterministic:
            raise ValueError("LearnedPolicy evaluates the deterministic (mean) action only")
        obs = self.normalize(observation).astype(np.float64)
        out = _forward(self._layers, obs)
        out = np.tanh(out) if self._squash else np.clip(out, -1.0, 1.0)
        return out.astype(np.float32), None


def learned_entries(models_dir: Path) -> list[Entry]:
    """One :class:`Entry` per run folder of ``models_dir`` holding ``model.zip`` and
    ``config.json`` (written by ``experiments.train --publish``)."""
    out = []
    for d in sorted(p for p in models_dir.glob("*") if (p / "model.zip").exists()):
        cfg = json.loads((d / "config.json").read_text())
        a = cfg["args"]
        kind = "residual" if cfg["env_id"] == "QuadSMC-Residual-v0" else "pure"
        out.append(Entry(name=f"{a['algo']}-{'resid' if kind == 'residual' else 'pure'}",
                         kind=kind, algo=a["algo"], train_seed=int(a["seed"]), run=d.name,
                         env_id=cfg["env_id"],
                         env_kwargs=cfg.get("env_kwargs", json.loads(a["env_kwargs"])),
                         model_dir=d))
    return out


def entries(args: EvalArgs) -> list[Entry]:
    names = set(args.controllers)
    out = [Entry(name=n, kind="classical", factory=f) for n, f in CLASSICAL.items()
           if names & {n, "all"}]
    if names & {"learned", "all"}:
        out += learned_entries(resolve_out(args.models_dir))
    return out


# ---- the one evaluation path ----------------------------------------------------------------
def rollout(env: gym.Env, policy, seed: int, episode: int = 0) -> pd.DataFrame:
    """One episode of ``policy`` on ``env`` as a :func:`baselines.run_closed_loop`-format frame.

    Row ``k``: ``t_k``, the error ``E(t_k)`` (from the previous ``info``), the physical input
    applied on ``[t_k, t_{k+1})`` (``info["input"]`` of the step), ``n_saturated`` of that
    input, the controller's ``excursions_*`` and ``Qhat_*`` when it has them (a classical
    controller's attributes, or the residual env's ``expert_*`` info), and ``status`` (the
    termination code on the last row of a diverged episode).
    """
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    ctrl = getattr(policy, "controller", None)
    t, err, u, nsat, exc, qhat = [], [], [], [], [], []
    status = 0
    start = True
    while True:
        t.append(float(info["time"]))
        err.append(np.asarray(info["error"], dtype=float))
        action, _ = policy.predict(obs, episode_start=np.array([start]), deterministic=True)
        start = False
        if ctrl is not None and hasattr(ctrl, "excursions"):
            exc.append(np.asarray(ctrl.excursions, dtype=float).reshape(6))
            qhat.append(np.asarray(ctrl.Qhat, dtype=float).reshape(6))
        obs, _, terminated, truncated, info = env.step(action)
        u.append(np.asarray(info["input"], dtype=float))
        nsat.append(int(round(6 * float(info["saturation_fraction"]))))
        if ctrl is None and "expert_excursions" in info:
            exc.append(np.asarray(info["expert_excursions"], dtype=float))
            qhat.append(np.asarray(info["expert_Qhat"], dtype=float))
        if terminated:
            status = _CODE.get(info["termination_reason"], -1)
        if terminated or truncated:
            break
    m = len(t)
    cols: dict[str, Any] = {"episode": np.full(m, episode), "seed": np.full(m, seed),
                            "t": np.asarray(t)}
    e = np.asarray(err)
    uu = np.asarray(u)
    for j, a in enumerate(AXES):
        cols[f"e_{a}"] = e[:, j]
    for j, name in enumerate(INPUT_NAMES):
        cols[name] = uu[:, j]
    if exc:
        ex, qh = np.asarray(exc), np.asarray(qhat)
        for j, a in enumerate(AXES):
            cols[f"excursions_{a}"] = ex[:, j]
            cols[f"Qhat_{a}"] = qh[:, j]
    cols["n_saturated"] = np.asarray(nsat)
    st = np.zeros(m, dtype=np.int64)
    st[-1] = status
    cols["status"] = st
    df = pd.DataFrame(cols)
    base = env.unwrapped
    d = base.sim.disturbances[0]
    df.attrs.update(control_dt=base.scenario.control_dt, scenario=base.scenario.name,
                    hover_thrust=base.scenario.params.hover_thrust,
                    disturbance_onset=[float(getattr(d, "t_on", math.inf))],
                    disturbance_offset=[float(getattr(d, "t_off", math.inf))])
    return df


def scenario_seeds(scenario: str, args: EvalArgs) -> list[int]:
    """One seed for a deterministic scenario, ``args.episodes`` otherwise."""
    sc = quadsmc_gym.get_scenario(scenario)
    random = (not hasattr(sc.disturbance, "evaluate")) or float(getattr(sc, "initial_noise", 0.0)) > 0
    return [args.first_seed + i for i in range(args.episodes if random else 1)]


def evaluate_entry(entry: Entry, scenario: str, seeds: Sequence[int]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Metrics (one row per episode) and the concatenated time series of ``entry``."""
    env = entry.make_env(scenario)
    policy = entry.make_policy(env)
    rows, series = [], []
    for ep, seed in enumerate(seeds):
        ts = rollout(env, policy, seed)  # episode 0: metrics reads one episode's attrs
        m = metrics(ts).reset_index()
        m["episode"] = ep
        m["seed"] = seed
        ts["episode"] = ep
        rows.append(m)
        series.append(ts)
    half = np.asarray(env.unwrapped.sim.u_half, dtype=float).reshape(6)
    env.close()
    table = pd.concat(rows, ignore_index=True)
    # totals in normalised action units (each input divided by its half-range)
    table["effort"] = sum(table[f"effort_{n}"] / half[j] ** 2 for j, n in enumerate(INPUT_NAMES))
    table["chattering"] = sum(table[f"chattering_{n}"] / half[j] for j, n in enumerate(INPUT_NAMES))
    for col, val in (("controller", entry.name), ("kind", entry.kind), ("algo", entry.algo),
                     ("train_seed", entry.train_seed), ("run", entry.run), ("scenario", scenario)):
        table.insert(0, col, val)
    return table, pd.concat(series, ignore_index=True)


def main(args: EvalArgs | Sequence[str] | None = None) -> pd.DataFrame:
    """Evaluate every entry on every scenario; write the CSVs; return the metrics table."""
    if not isinstance(args, EvalArgs):
        args = parse(args)
    out_dir = resolve_out(args.out_dir)
    todo = entries(args)
    tables, abrupt = [], []
    t0 = time.perf_counter()
    all_seeds: set[int] = set()
    for sc in args.scenarios:
        seeds = scenario_seeds(sc, args)
        all_seeds.update(seeds)
        for entry in todo:
            table, ts = evaluate_entry(entry, sc, seeds)
            tables.append(table)
            if sc == args.scenarios[0]:
                keep = ["t", *[f"e_{a}" for a in AXES], *INPUT_NAMES, "status"]
                ts = ts[keep].copy()
                ts.insert(0, "train_seed", entry.train_seed)
                ts.insert(0, "controller", entry.name)
                abrupt.append(ts)
            print(f"{sc:26s} {entry.name:20s} {entry.run:18s} "
                  f"rmse_phi={table['rmse_phi'].mean():.4f} failed={table['failed'].mean():.2f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    metrics_table = pd.concat(tables, ignore_index=True)
    prov = provenance(command_line(MODULE, args), sorted(all_seeds))
    notes = {"control_rate_hz": 100, "rows": "one per (controller, train_seed, scenario, episode); "
             "train_seed -1 for classical controllers",
             "definitions": "baselines.metrics (DESIGN.md section 9)"}
    write_csv_atomic(metrics_table, out_dir / "metrics.csv", prov, notes=notes)
    if abrupt:
        write_csv_atomic(pd.concat(abrupt, ignore_index=True), out_dir / "abrupt_timeseries.csv",
                         prov, notes={"scenario": args.scenarios[0],
                                      "rows": "one per (controller, train_seed, control step)"})
    return metrics_table


def parse(argv: Sequence[str] | None) -> EvalArgs:
    return parse_dataclass_args(EvalArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


if __name__ == "__main__":
    main(parse(sys.argv[1:]))
