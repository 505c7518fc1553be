"""The generalisation table on the held-out suite: ``python -m experiments.generalise``.

Every registered classical controller of the six virtual inputs and every learned policy
shipped in ``results/models/`` (plus the runs of any further ``--models-dir``) is scored by
:func:`baselines.evaluate` on every family of :data:`quadsmc_gym.suite.SUITE`, on the same
fixed evaluation seeds (:func:`quadsmc_gym.suite.suite_seeds`: ``SUITE_EPISODES`` episodes
from ``SUITE_FIRST_SEED``, a range no training run seeds).  A line per controller x family
reports progress with an ETA (``--quiet`` silences it).

The episodes of a controller x family cell run together as the rows of the native vector env
(``evaluate(..., batched=True)``: one ``predict`` on the batch of observations per step).
The classical controllers give the numbers of the one-episode-at-a-time path bit for bit; a
learned policy's batched torch forward pass differs from its one-row pass in the last float32
bits of some actions (by up to about 1e-6), which moves its metrics by rounding (more where a
residual's barrier expert switches mode on it).  ``--no-batched`` runs every episode alone on ``gym.make``, as
``experiments.evaluate`` does; ``suite-sensor`` (sensor noise, which only the single env
simulates) always does.

Outputs (``--out-dir``, default ``results/``):

* ``generalisation.csv`` -- one row per (controller, training seed, family, episode): every
  column of :func:`baselines.metrics`, ``rmse_all`` (the RMS of the error over the six axes
  and the episode) and the identifying columns of :func:`baselines.evaluate`;
* ``generalisation.md`` -- per family x controller the interquartile mean (IQM) of
  ``rmse_all`` over every run (training seeds x episodes) with its 95 % stratified bootstrap
  interval (strata: the episodes; :func:`baselines.stats.summarize`), the probability of
  improvement over the tanh expert, and the failure rate; and per family who wins: the
  controller with the fewest failures, ties broken by the lowest IQM RMSE (a failed
  episode's RMSE runs only to the failure, so it is not compared alone).

``--models-dir`` takes one or more folders of run folders (``results/models``), run folders
themselves, or glob patterns of either (``"runs/suite-*"``), so a second generation of
policies joins the table; a learned controller whose name is already taken by a run of an
earlier folder is listed as ``<name>@<folder>``.  ``--controllers`` as in
``experiments.evaluate`` (names, ``learned``, ``all``); ``--families`` a subset of the suite.
"""

from __future__ import annotations

import glob
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

import quadsmc_gym  # noqa: F401  (registers the env ids and the suite)
from baselines import controller_names, evaluate
from baselines.runfiles import RunFileError
from baselines.stats import add_rmse_all, markdown_cells, summarize
from experiments._entries import Entry, learned_entries
from experiments._provenance import (
    check_integers,
    check_subset,
    command_line,
    provenance,
    provenance_markdown,
    resolve_out,
    run_cli,
    write_csv_atomic,
    write_text_atomic,
)
from quadsmc_gym.suite import SUITE, SUITE_EPISODES, SUITE_FIRST_SEED, suite_seeds

MODULE = "experiments.generalise"
REFERENCE = "expert-tanh"
"""The controller the probability of improvement is measured against."""
STATS_SEED = 0
"""Seed of the bootstrap resampling."""
POLICY_FORWARD = ("stable-baselines3 model.predict (torch float32) on the run's frozen "
                  "VecNormalize observation statistics")
"""How the learned rows were computed (recorded in ``generalisation.csv``)."""
BATCHED_FORWARD = ("; batched: one predict per step on a family's episodes, the rows of the "
                   "native vector env (suite-sensor: one episode at a time)")
"""Appended to :data:`POLICY_FORWARD` when the cells ran batched."""


def evaluate_entry(entry: Entry, family: str, seeds: Sequence[int], *,
                   batched: bool = True) -> pd.DataFrame:
    """The metrics of ``entry`` on ``family`` (one row per episode seed); ``batched``: the
    episodes together on the native vector env (:func:`baselines.evaluate`'s ``batched``)."""
    return evaluate(entry.target, family, list(seeds), name=entry.name, batched=batched)


@dataclass
class GeneraliseArgs:
    """Arguments of ``python -m experiments.generalise``."""

    families: tuple[str, ...] = SUITE
    """Suite families to evaluate on (:data:`quadsmc_gym.suite.SUITE`, in its order)."""
    episodes: int = SUITE_EPISODES
    """Evaluation episodes per controller and family."""
    first_seed: int = SUITE_FIRST_SEED
    """Episode seeds are ``first_seed, first_seed + 1, ...``."""
    controllers: tuple[str, ...] = ("all",)
    """Registered classical controllers by name, ``learned`` (every run of the models
    folders) or ``all`` (both; the classical ones of the six virtual inputs)."""
    models_dir: tuple[str, ...] = ("results/models",)
    """Folders of run folders, run folders, or glob patterns of either."""
    out_dir: str = "results"
    """Where ``generalisation.csv`` and ``generalisation.md`` are written."""
    jobs: int = 1
    """Worker processes (each evaluates whole controller x family cells; the table is the
    same for any number)."""
    batched: bool = True
    """Run a cell's episodes together on the native vector env (``--no-batched``: one
    episode at a time on ``gym.make``; the learned rows then move by float32 rounding)."""
    quiet: bool = False
    """Do not print a progress line per controller x family."""

    def __post_init__(self) -> None:
        check_integers(self, 1, "episodes", "jobs")
        check_subset(self, "families", SUITE)
        check_subset(self, "controllers", [*controller_names(), "learned", "all"])
        if not self.families:
            raise ValueError("GeneraliseArgs.families must name at least one family")


def _run_folders(pattern: str) -> list[Path]:
    """The folders ``pattern`` names (a glob, or a path; relative to the working directory)."""
    matches = sorted(glob.glob(str(resolve_out(pattern)))) if glob.has_magic(pattern) else \
        [str(resolve_out(pattern))]
    return [Path(m) for m in matches if Path(m).is_dir()]


def learned(args: GeneraliseArgs) -> list[Entry]:
    """Every run of every ``--models-dir`` (a folder of runs, a run folder or a glob); a
    name already taken by an earlier folder's run gets ``@<folder>`` appended."""
    out: list[Entry] = []
    owner: dict[str, Path] = {}
    for pattern in args.models_dir:
        folders = _run_folders(pattern)
        if not folders:
            raise RunFileError(resolve_out(pattern), "no such folder of trained runs "
                               "(--models-dir)")
        for folder in folders:
            is_run = (folder / "model.zip").exists() or (folder / "config.json").exists()
            runs = learned_entries(folder.parent) if is_run else learned_entries(folder)
            if is_run:
                runs = [e for e in runs if e.model_dir == folder]
            home = folder.parent if is_run else folder
            for e in runs:
                if e.name in owner and owner[e.name] != home:
                    e = replace(e, name=f"{e.name}@{home.name}")
                owner.setdefault(e.name, home)
                out.append(e)
    return out


def entries(args: GeneraliseArgs) -> list[Entry]:
    """The classical entries (registry order; ``all``: those of the virtual inputs) and, with
    ``learned`` / ``all``, the runs of the models folders."""
    names = set(args.controllers)
    virtual = set(controller_names("virtual"))
    out = [Entry(name=n, kind="classical", target=n) for n in controller_names()
           if n in names or ("all" in names and n in virtual)]
    if names & {"learned", "all"}:
        out += learned(args)
    return out


def winners(summary: pd.DataFrame, failure: pd.Series) -> pd.DataFrame:
    """Per family the winner (fewest failures, then the lowest IQM RMSE), its IQM and the
    runner-up's: ``family, winner, iqm, failed, runner_up, runner_up_iqm``."""
    rows = []
    for fam, d in summary.groupby("scenario", sort=False):
        d = d.assign(failed=[failure[(fam, c)] for c in d["controller"]])
        d = d.sort_values(["failed", "iqm"], kind="stable")
        first = d.iloc[0]
        second = d.iloc[1] if len(d) > 1 else None
        rows.append({"family": fam, "winner": first["controller"], "iqm": first["iqm"],
                     "failed": first["failed"],
                     "runner_up": "" if second is None else second["controller"],
                     "runner_up_iqm": np.nan if second is None else second["iqm"]})
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame, prov: dict, args: GeneraliseArgs) -> str:
    """``generalisation.md``: the per-family tables and the winners."""
    summary = summarize(table, "rmse_all", reference=REFERENCE, strata="episode",
                        seed=STATS_SEED)
    failure = table.groupby(["scenario", "controller"], sort=False)["failed"].mean()
    kinds = table.groupby("controller", sort=False)["kind"].first()
    lines = ["# Generalisation on the held-out suite", "",
             f"Every controller on every family of `quadsmc_gym.suite` ({len(args.families)} "
             f"families), {args.episodes} episodes each from the fixed seeds "
             f"{args.first_seed}..{args.first_seed + args.episodes - 1}; learned rows pool "
             "their training seeds. RMSE: the RMS of the tracking error over the six axes "
             "and the episode (a failed episode's runs to the failure). IQM with its 95 % "
             "stratified bootstrap interval (strata: the episodes); P(improve): the "
             f"probability of improvement over `{REFERENCE}` with its interval.", "",
             "## Who wins", "",
             "The fewest failures, ties broken by the lowest IQM RMSE.", "",
             "| family | winner | IQM RMSE | failure rate | runner-up | its IQM RMSE |",
             "|---|---|---|---|---|---|"]
    for _, w in winners(summary, failure).iterrows():
        lines.append(f"| {w['family']} | {w['winner']} | {w['iqm']:.4g} | {w['failed']:.2f} | "
                     f"{w['runner_up']} | {w['runner_up_iqm']:.4g} |")
    for fam in args.families:
        d = summary[summary["scenario"] == fam]
        lines += ["", f"## {fam}", "",
                  "| controller | kind | runs | IQM RMSE (all 6) [95 % CI] | P(improve) | "
                  "failure rate |", "|---|---|---|---|---|---|"]
        for _, r in d.iterrows():
            cell, poi = markdown_cells(r, digits=3)
            n = int(r["n_seeds"]) * int(r["n_episodes"])
            lines.append(f"| {r['controller']} | {kinds[r['controller']]} | {n} | {cell} | "
                         f"{poi} | {failure[(fam, r['controller'])]:.2f} |")
    lines += ["", provenance_markdown(prov), ""]
    return "\n".join(lines)


_TODO: list[Entry] = []


def _cell(fam: str, k: int, seeds: list[int], batched: bool) -> pd.DataFrame:
    """One controller x family cell in a worker process."""
    return evaluate_entry(_TODO[k], fam, seeds, batched=batched)


def main(args: GeneraliseArgs | Sequence[str] | None = None) -> pd.DataFrame:
    """Evaluate every entry on every family; write the CSV and the Markdown; return the
    per-episode table."""
    return run_cli(GeneraliseArgs, _study, args, refusals=(RunFileError,))


def _study(args: GeneraliseArgs) -> pd.DataFrame:
    out_dir = resolve_out(args.out_dir)
    if set(args.controllers) & {"learned", "all"}:
        import torch

        torch.set_num_threads(1)  # one small MLP per step: threads only add overhead
    todo = entries(args)  # loads every run first: an incomplete one stops here
    if not todo:
        raise RunFileError(resolve_out(args.models_dir[0]), "holds no trained run and no "
                           "classical controller was asked for: nothing to evaluate")
    seeds = suite_seeds(args.episodes, args.first_seed)
    cells = [(fam, k) for fam in args.families for k in range(len(todo))]
    tables: dict[tuple[str, int], pd.DataFrame] = {}
    t0 = time.perf_counter()

    def report(cell, table) -> None:
        tables[cell] = table
        if not args.quiet:
            done, total = len(tables), len(cells)
            elapsed = time.perf_counter() - t0
            eta = elapsed / done * (total - done)
            entry = todo[cell[1]]
            print(f"[{done:3d}/{total}] {cell[0]:16s} {entry.name:18s} {entry.run:14s} "
                  f"rmse_phi={table['rmse_phi'].mean():.4f} failed={table['failed'].mean():.2f}"
                  f"  elapsed {elapsed:.0f} s, ETA {eta:.0f} s", flush=True)

    if args.jobs == 1:
        for fam, k in cells:
            report((fam, k), evaluate_entry(todo[k], fam, seeds, batched=args.batched))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        global _TODO
        _TODO = todo  # inherited by the forked workers (the loaded runs are not pickled)
        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("fork")) as pool:
            futures = {pool.submit(_cell, fam, k, seeds, args.batched): (fam, k)
                       for fam, k in cells}
            for fut in as_completed(futures):
                report(futures[fut], fut.result())
    table = add_rmse_all(pd.concat([tables[c] for c in cells], ignore_index=True))
    table["failed"] = table["failed"].astype(bool)
    prov = provenance(command_line(MODULE, args), seeds)
    notes = {"control_rate_hz": 100,
             "rows": "one per (controller, train_seed, family, episode); train_seed -1 for "
                     "classical controllers; scenario is the family",
             "definitions": "baselines.metrics (docs/design.md); rmse_all over the six axes",
             "families": "quadsmc_gym.suite",
             "policy_forward": POLICY_FORWARD + (BATCHED_FORWARD if args.batched else "")}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv_atomic(table, out_dir / "generalisation.csv", prov, notes=notes)
    write_text_atomic(out_dir / "generalisation.md", markdown(table, prov, args))
    return table


if __name__ == "__main__":
    main()
