"""Wall time to a tracking target: ``python -m experiments.time_to_target``.

Trains a residual PPO recipe (a hyperparameter file of ``experiments/hyperparams``, its
``QuadSMC-Residual-v0`` block, on :func:`experiments._training.core.make_venv`'s venv) for
``budget_s`` seconds of training wall time per seed (one budget for every recipe, or one per
recipe) and evaluates the deterministic policy
every ``eval_every_s`` seconds of training time -- the clock stops while it evaluates -- on
one ``paper-abrupt`` episode: the tracking RMSE over all six axes and the whole 20 s,
``sqrt(mean_a rmse_a^2)`` (:func:`baselines.evaluation.rollout`, :func:`baselines.metrics`,
:func:`baselines.group_rmse`), the figure of the results table.  At the end of each run the
final policy also flies ``paper-nominal``; a failed episode on either is reported.

Writes ``<output>.csv`` (one row per recipe, seed and evaluation: training seconds, env
steps, RMSE, failed), ``<output>.md`` (per recipe: the wall time to each target per seed
and its median, the final RMSE) and ``<output>.png`` (the wall-clock learning curves: RMSE
against training seconds, a thin line per seed and the median of the seeds per recipe, the
targets as horizontal lines).  Wall-clock figures
mean something only on an otherwise idle machine; the report states the load before and
after.

    python -m experiments.time_to_target                # both recipes, 5 seeds, 60 s / 300 s
    python -m experiments.time_to_target --recipes ppo-fast --seeds 0 --budget-s 20
"""

from __future__ import annotations

import math
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    provenance_markdown,
    report_written,
    resolve_out,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from ._training.timed import (  # noqa: F401  (the script's API)
    ENV_ID,
    evaluate_rmse,
    load_recipe,
    recipe_path,
    time_to,
    train_run,
)

MODULE = "experiments.time_to_target"


@dataclass
class TimeArgs:
    """Arguments of ``python -m experiments.time_to_target``."""

    recipes: tuple[str, ...] = ("ppo-fast", "ppo")
    """Hyperparameter files (``experiments/hyperparams/<name>.yml``, or a path), PPO."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Seeds of each recipe (model, env resets)."""
    budget_s: tuple[float, ...] = (60.0, 300.0)
    """Training wall time per run [s] (evaluations excluded): one value for every recipe, or
    one per recipe (in the order of ``recipes``)."""
    eval_every_s: float = 5.0
    """Training wall time between evaluations [s] (and one at 0 s: the expert)."""
    targets: tuple[float, ...] = (0.050, 0.041)
    """RMSE targets (all six axes, ``paper-abrupt``) whose wall time is reported."""
    torch_threads: int = 1
    """``torch.set_num_threads``."""
    output: str = "results/time_to_target"
    """Output stem: ``<output>.csv`` and ``<output>.md`` (relative to the working directory)."""
    quiet: bool = False
    """Print nothing but errors."""

    def budget(self, recipe: str) -> float:
        """The training wall-time budget of ``recipe`` [s]."""
        if len(self.budget_s) == 1:
            return float(self.budget_s[0])
        return float(self.budget_s[list(self.recipes).index(recipe)])

    def __post_init__(self) -> None:
        if not self.recipes or not self.seeds:
            raise ValueError("TimeArgs.recipes and TimeArgs.seeds must be non-empty")
        if isinstance(self.budget_s, (int, float)):
            self.budget_s = (float(self.budget_s),)
        if len(self.budget_s) not in (1, len(self.recipes)):
            raise ValueError(f"TimeArgs.budget_s must hold one value or one per recipe "
                             f"({len(self.recipes)}), got {list(self.budget_s)}")
        for name, values in (("budget_s", self.budget_s), ("eval_every_s", (self.eval_every_s,))):
            for v in values:
                if not (math.isfinite(v) and v > 0):
                    raise ValueError(f"TimeArgs.{name} must be in (0, inf) seconds, got {v!r}")
        if not self.targets or not all(math.isfinite(t) and t > 0 for t in self.targets):
            raise ValueError(f"TimeArgs.targets must be RMSE values in (0, inf), got "
                             f"{list(self.targets)}")
        if self.torch_threads < 1:
            raise ValueError(f"TimeArgs.torch_threads must be >= 1, got {self.torch_threads!r}")


def render_report(by_run: dict[tuple[str, int], list[dict[str, Any]]], args: TimeArgs,
                  prov: dict[str, Any], before: str, after: str) -> str:
    def fmt(v: float) -> str:
        return "not reached" if math.isinf(v) else f"{v:.1f} s"

    out = ["# Wall time to a tracking target", "",
           f"Regenerate with `{prov['command']}`.  RMSE over all six axes of one deterministic "
           "`paper-abrupt` episode, every "
           f"{args.eval_every_s:g} s of training time (evaluations excluded), torch threads "
           f"{args.torch_threads}; budget per run: "
           + ", ".join(f"{r} {args.budget(r):g} s" for r in args.recipes)
           + f".  Curves: `{Path(args.output).name}.png`.", "",
           f"- machine load before: {before}", f"- machine load after: {after}", ""]
    for recipe in args.recipes:
        runs = {s: by_run[(recipe, s)] for s in args.seeds}
        out += [f"## {recipe}", "",
                "| seed | " + " | ".join(f"time to {t:g}" for t in args.targets)
                + " | final RMSE | steps | paper-nominal RMSE | failed |",
                "|---|" + "---:|" * (len(args.targets) + 4)]
        for s, rows in runs.items():
            last = rows[-1]
            failed = last["failed"] or last.get("nominal_failed", False)
            out.append(f"| {s} | " + " | ".join(fmt(time_to(rows, t)) for t in args.targets)
                       + f" | {last['rmse']:.4f} | {last['steps']} | "
                       f"{last.get('nominal_rmse', math.nan):.4f} | {'yes' if failed else 'no'} |")
        med = [statistics.median(time_to(r, t) for r in runs.values()) for t in args.targets]
        out += ["| median | " + " | ".join(fmt(v) for v in med) + " | "
                + f"{statistics.median(r[-1]['rmse'] for r in runs.values()):.4f} | | | |", ""]
    out.append(provenance_markdown(prov))
    return "\n".join(out)


def curve_figure(frame, args: TimeArgs):
    """The wall-clock learning curves (module doc) as a matplotlib ``Figure``."""
    from ._figures import _figure

    fig = _figure(7.0, 4.2)
    ax = fig.subplots()
    for k, recipe in enumerate(args.recipes):
        color = f"C{k}"
        rec = frame[frame["recipe"] == recipe]
        for _, d in rec.groupby("seed"):
            ax.plot(d["train_s"], d["rmse"], color=color, alpha=0.35, lw=0.9)
        grid = np.arange(0.0, args.budget(recipe) + 1e-9, args.eval_every_s)
        # the median over seeds of each seed's last evaluation at or before each time
        per_seed = [np.interp(grid, d["train_s"], d["rmse"], right=d["rmse"].iloc[-1])
                    for _, d in rec.groupby("seed")]
        ax.plot(grid, np.median(per_seed, axis=0), color=color, lw=2.2,
                label=f"{recipe} (median of {len(per_seed)} seeds)")
    for t, ls in zip(args.targets, ("--", ":", "-."), strict=False):
        ax.axhline(t, color="k", ls=ls, lw=1.0, label=f"target {t:g}")
    ax.set_xscale("symlog", linthresh=10.0)
    ax.set_xlim(left=0.0)
    ax.set_xlabel("training wall time [s] (evaluations excluded)")
    ax.set_ylabel("RMSE, 6 axes, paper-abrupt [m | rad]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right")
    ax.set_title("Residual PPO: tracking error against training wall time")
    return fig


def main(args: TimeArgs | Sequence[str] | None = None) -> dict[tuple[str, int], list[dict]]:
    """Run every recipe and seed, write the CSV and the report; return the rows by run."""
    import pandas as pd

    from ._bench.machine import machine_state

    if not isinstance(args, TimeArgs):
        args = parse_dataclass_args(TimeArgs, args, prog=f"python -m {MODULE}",
                                    description=__doc__)
    for recipe in args.recipes:  # refuse a bad recipe before anything is trained
        load_recipe(recipe)
    before = machine_state()
    by_run: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for seed in args.seeds:  # seeds outermost: the recipes see the same load
        for recipe in args.recipes:
            by_run[(recipe, seed)] = rows = train_run(recipe, seed, args.budget(recipe),
                                                      args.eval_every_s, args.torch_threads)
            if not args.quiet:
                print(f"{recipe} seed {seed}: " + ", ".join(
                    f"{r['train_s']:.0f}s {r['rmse']:.4f}" for r in rows), flush=True)
    after = machine_state()
    prov = provenance(command_line(MODULE, args), list(args.seeds))
    stem = resolve_out(args.output)
    frame = pd.DataFrame([r for rows in by_run.values() for r in rows])
    csv = write_csv_atomic(frame, stem.with_suffix(".csv"), prov)
    md = write_text_atomic(stem.with_suffix(".md"),
                           render_report(by_run, args, prov, before, after))
    png = save_figure(curve_figure(frame, args), stem.with_suffix(".png"), prov)
    report_written([csv, md, png], quiet=args.quiet)
    return by_run


if __name__ == "__main__":
    main(sys.argv[1:])
