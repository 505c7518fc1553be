"""Evaluate every controller through one code path: ``python -m experiments.evaluate``.

Every controller -- each one registered in :mod:`baselines.registry` and every learned policy
shipped in ``results/models/`` (pure RL on ``QuadSMC-v0``, residual RL on
``QuadSMC-Residual-v0``, loaded whole by :func:`baselines.load_policy`, which refuses a run with
a missing or corrupt file) -- is scored by :func:`baselines.evaluate`, the library's one rollout
path: it steps the env with the controller or policy and scores each episode with
:func:`baselines.metrics`.  Learned policies act with stable-baselines3's own
``model.predict``.  A line per controller x scenario reports progress with an ETA
(``--quiet`` silences it).

Outputs (``results/eval/``):

* ``metrics.csv`` -- one row per (controller, training seed, scenario, episode): every column
  of :func:`baselines.metrics`, plus ``controller, kind, algo, train_seed, run, scenario,
  seed``;
* ``abrupt_timeseries.csv`` -- the ``paper-abrupt`` errors and inputs of every controller
  (the data of ``results/figures/abrupt_error.png``, drawn by ``experiments.tabulate``).

Scenarios: ``paper-abrupt`` (primary), ``paper-nominal`` and the held-out
``heldout-random-sinusoid``, ``heldout-random-step`` (random disturbances drawn at reset from
the episode seed) and ``circle-abrupt`` (another reference).  Deterministic scenarios are
run for one episode, random ones (any source of randomness: disturbance, initial state,
sensor noise) for ``episodes`` seeds (:func:`baselines.evaluation.episode_seeds`).
``--scenarios`` also takes the mismatch scenarios (``paper-abrupt-mass+15``, ...) and
scenario files (``--scenarios paper-abrupt my-case.yaml``); a bad file is an error exit (2)
naming the file and the field.
Learned policies act deterministically (the mean action).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

import quadsmc_gym  # noqa: F401  (registers the env ids)
from baselines import controller_names, evaluate
from baselines.evaluation import BENCHMARK_SCENARIOS, EPISODES, FIRST_SEED, episode_seeds
from baselines.runfiles import RunFileError
from experiments._entries import Entry, learned_entries
from experiments._provenance import (
    check_integers,
    command_line,
    provenance,
    resolve_out,
    run_cli,
    write_csv_atomic,
)
from quadsmc_gym.layout import AXES, INPUT_NAMES
from quadsmc_gym.scenarios import ScenarioFileError

MODULE = "experiments.evaluate"
SCENARIOS = BENCHMARK_SCENARIOS
POLICY_FORWARD = ("stable-baselines3 model.predict (torch float32) on the run's frozen "
                  "VecNormalize observation statistics")
"""How the learned rows were computed (recorded in ``metrics.csv``)."""


@dataclass
class EvalArgs:
    """Arguments of ``python -m experiments.evaluate``."""

    scenarios: tuple[str, ...] = SCENARIOS
    """Scenarios to evaluate on (the first is the primary one, recorded as a time series):
    registered names (e.g. the mismatch case ``paper-abrupt-mass+15``) or YAML / JSON scenario
    files (``path.yaml``; :func:`quadsmc_gym.scenarios.load_scenario`), listed in the
    ``scenario`` column by their names."""
    episodes: int = EPISODES
    """Episode seeds per controller on scenarios whose episodes differ with the seed (a random
    disturbance or noise term, a noisy initial state, sensor noise)."""
    first_seed: int = FIRST_SEED
    """Episode seeds are ``first_seed, first_seed + 1, ...`` (held out from training)."""
    controllers: tuple[str, ...] = ("all",)
    """Registered classical controllers by name (:func:`baselines.controller_names`),
    ``learned``, or ``all`` (every controller of the six virtual inputs and every shipped run;
    a rotor-mode controller such as ``cascade`` needs a plant with rotor constants, e.g.
    ``paper-abrupt-reference``, and runs only when named)."""
    models_dir: str = "results/models"
    """Folder of the shipped learned policies (one sub-folder per run)."""
    out_dir: str = "results/eval"
    """Where ``metrics.csv`` and ``abrupt_timeseries.csv`` are written."""
    quiet: bool = False
    """Do not print a progress line per controller x scenario."""

    def __post_init__(self) -> None:
        check_integers(self, 1, "episodes")
        allowed = [*controller_names(), "learned", "all"]
        for name in self.controllers:
            if name not in allowed:
                raise ValueError(f"EvalArgs.controllers entries must be in {allowed}, got {name!r}")


def entries(args: EvalArgs) -> list[Entry]:
    """The classical entries (registry order; ``all``: those of the virtual inputs) and, with
    ``learned``/``all``, the shipped runs."""
    names = set(args.controllers)
    virtual = set(controller_names("virtual"))
    out = [Entry(name=n, kind="classical", target=n) for n in controller_names()
           if n in names or ("all" in names and n in virtual)]
    if names & {"learned", "all"}:
        out += learned_entries(resolve_out(args.models_dir))
    return out


def scenario_seeds(scenario: str, args: EvalArgs) -> list[int]:
    """One seed for a deterministic scenario, ``args.episodes`` otherwise."""
    return episode_seeds(scenario, args.episodes, args.first_seed)


def evaluate_entry(entry: Entry, scenario: str,
                   seeds: Sequence[int]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Metrics (one row per episode) and the concatenated time series of ``entry``."""
    return evaluate(entry.target, scenario, list(seeds), name=entry.name, timeseries=True)


def main(args: EvalArgs | Sequence[str] | None = None) -> pd.DataFrame:
    """Evaluate every entry on every scenario; write the CSVs; return the metrics table."""
    return run_cli(EvalArgs, _study, args, refusals=(RunFileError, ScenarioFileError))


def _study(args: EvalArgs) -> pd.DataFrame:
    out_dir = resolve_out(args.out_dir)
    if set(args.controllers) & {"learned", "all"}:
        import torch

        torch.set_num_threads(1)  # one small MLP per step: threads only add overhead
    todo = entries(args)  # loads every run first: an incomplete one stops here
    if not todo:
        raise RunFileError(resolve_out(args.models_dir), "holds no trained run (a folder with "
                           "config.json and model.zip): nothing to evaluate")
    tables, abrupt = [], []
    t0 = time.perf_counter()
    all_seeds: set[int] = set()
    plan = {sc: scenario_seeds(sc, args) for sc in args.scenarios}
    total, done = len(todo) * len(args.scenarios), 0
    episodes_total = len(todo) * sum(len(v) for v in plan.values())
    episodes_done = 0  # the ETA weighs each line by its episodes
    for sc in args.scenarios:
        seeds = plan[sc]
        all_seeds.update(seeds)
        for entry in todo:
            table, ts = evaluate_entry(entry, sc, seeds)
            tables.append(table)
            if sc == args.scenarios[0]:
                keep = ["t", *[f"e_{a}" for a in AXES], *INPUT_NAMES, "status"]
                ts = ts[keep].copy()
                ts.insert(0, "train_seed", table["train_seed"].iloc[0])
                ts.insert(0, "controller", entry.name)
                abrupt.append(ts)
            done += 1
            episodes_done += len(seeds)
            if not args.quiet:
                elapsed = time.perf_counter() - t0
                eta = elapsed / episodes_done * (episodes_total - episodes_done)
                print(f"[{done:3d}/{total}] {sc:24s} {entry.name:18s} {entry.run:14s} "
                      f"rmse_phi={table['rmse_phi'].mean():.4f} failed={table['failed'].mean():.2f}"
                      f"  elapsed {elapsed:.0f} s, ETA {eta:.0f} s", flush=True)
    metrics_table = pd.concat(tables, ignore_index=True)
    prov = provenance(command_line(MODULE, args), sorted(all_seeds))
    notes = {"control_rate_hz": 100, "rows": "one per (controller, train_seed, scenario, episode); "
             "train_seed -1 for classical controllers",
             "definitions": "baselines.metrics (docs/design.md)",
             "policy_forward": POLICY_FORWARD}
    write_csv_atomic(metrics_table, out_dir / "metrics.csv", prov, notes=notes)
    if abrupt:
        write_csv_atomic(pd.concat(abrupt, ignore_index=True), out_dir / "abrupt_timeseries.csv",
                         prov, notes={"scenario": args.scenarios[0],
                                      "rows": "one per (controller, train_seed, control step)"})
    return metrics_table


if __name__ == "__main__":
    main()
