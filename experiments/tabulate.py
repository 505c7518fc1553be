"""The abrupt-disturbance benchmark table and figures: ``python -m experiments.tabulate``.

Reads what ``experiments.evaluate`` and ``experiments.train`` wrote (no number is typed by
hand) and writes:

* ``results/abrupt_table.csv`` and ``results/abrupt_table.md`` -- one row per controller on
  ``paper-abrupt`` at the env's 100 Hz: per-axis and overall RMSE, RMSE and max |E| on the
  abrupt window [10, 15) s, recovery time after 15 s, ITAE from t = 10 s, control effort,
  chattering index, saturation fraction, failure rate; learned rows as mean +- std over their
  training seeds (one deterministic episode per seed), with the number of seeds and the
  training budget (env steps and wall time per seed);
* ``results/eval/summary.csv`` -- the same aggregates on every evaluated scenario;
* ``results/eval/intervals.csv`` -- per controller x scenario, the interquartile mean (IQM)
  of the whole-run RMSE (all six axes, position, attitude) over every run (training seeds x
  evaluation episodes) with its 95 % stratified bootstrap interval, and the probability of
  improvement over the tanh expert with its interval (:func:`baselines.stats.summarize`,
  after Agarwal et al. 2021); the headline table of ``abrupt_table.md`` and of the README
  shows them;
* ``results/figures/performance_profile.png`` (+ ``.csv``) -- the fraction of each
  controller's runs on ``paper-abrupt`` with RMSE (all 6) below a threshold, with bootstrap
  bands;
* ``results/figures/abrupt_error.png`` (+ ``.csv``) -- position and attitude error norms vs
  time of every controller on ``paper-abrupt``, one row of panels each with the tanh expert
  in grey (learned: mean over training seeds);
* ``results/figures/learning_curves.png`` (+ ``.csv``) -- the EvalCallback tracking RMSE vs
  training steps (mean +- std over seeds) with the tanh expert's level as a line.

Aggregates (from the per-axis columns of :func:`baselines.metrics`):
``rmse_pos = sqrt(mean_{x,y,z} rmse_a^2)`` (the RMS of the position error over axes and time,
m), ``rmse_att`` likewise over ``phi, theta, psi`` (rad), ``rmse_all`` over all six;
``maxabs_window_pos/att`` the max over the axes; ``recovery_pos/att`` the max over the axes
(the time after 15 s until *every* axis of the group is back inside 0.01 for good; ``inf`` if
one never is); ``itae_pos/att``
sums over the axes (NaN for a failed episode, whose sum stops at the failure);
``effort``/``chattering`` sums over the six inputs each divided by its
half-range (squared for the effort), i.e. in normalised action units, and the thrust's
``effort_u_z`` [N^2 s] and ``chattering_u_z`` [N/s] in physical units.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from baselines import controller_names, group_rmse
from baselines.runfiles import read_json, require_file
from baselines.stats import markdown_cells, performance_profile, summarize
from experiments._figures import error_panels, learning_curves, performance_profiles
from experiments._provenance import (
    command_line,
    provenance,
    provenance_markdown,
    read_csv,
    read_csv_header,
    resolve_out,
    run_cli,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from experiments._report import md_table
from quadsmc_gym.layout import AXES

MODULE = "experiments.tabulate"
POS_AXES, ATT_AXES = AXES[:3], AXES[3:]
LEARNED_ORDER = ("ppo-resid", "sac-resid", "ppo-pure", "sac-pure")
REFERENCE = "expert-tanh"
"""The controller the probability of improvement is measured against."""
STAT_METRICS = [("rmse_all", "RMSE all 6"), ("rmse_pos", "RMSE pos [m]"),
                ("rmse_att", "RMSE att [rad]")]
"""Metrics with interval estimates (whole-run RMSE: defined for every run, failed ones too)."""
STATS_SEED = 0
"""Seed of the bootstrap (each table cell draws from its own generator derived from it)."""
STATS_METHOD = (
    "Interval estimates after Agarwal et al., *Deep Reinforcement Learning at the Edge of the "
    "Statistical Precipice*, NeurIPS 2021 (arXiv:2108.13264), computed by `baselines.stats`: "
    "IQM = interquartile mean (25 % trimmed mean) of every run (training seeds x evaluation "
    "episodes); [95 % CI] = percentile interval of 2000 stratified bootstrap replicates "
    "(strata: the evaluation episode, the same initial state and disturbance draw for every "
    "controller; the training seeds are resampled within it); P(better than expert-tanh) = "
    "probability of improvement, P(X < Y) + P(X = Y) / 2 for a run X of the row and a run Y of "
    "the tanh expert on the same episode (errors: lower is better), with its bootstrap "
    "interval. A classical controller is one deterministic run per episode: its interval is a "
    "point.")


def order() -> tuple[str, ...]:
    """Row order: the registered classical controllers (registry order), then the learned."""
    return (*controller_names(), *LEARNED_ORDER)
MAIN_COLUMNS = [
    ("rmse_pos", "RMSE pos [m]"), ("rmse_att", "RMSE att [rad]"),
    ("rmse_window_pos", "RMSE pos [10,15)"), ("rmse_window_att", "RMSE att [10,15)"),
    ("maxabs_window_pos", "max abs E pos [10,15)"),
    ("maxabs_window_att", "max abs E att [10,15)"),
    ("recovery_pos", "recovery pos [s]"), ("recovery_att", "recovery att [s]"), ("itae_pos", "ITAE pos"), ("itae_att", "ITAE att"),
    ("effort", "effort (norm.)"), ("chattering", "chattering (norm./s)"),
    ("saturation", "saturation"), ("failed", "failure rate"),
]
AXIS_COLUMNS = [(f"rmse_{a}", f"RMSE {a}") for a in AXES]


@dataclass
class TabulateArgs:
    """Arguments of ``python -m experiments.tabulate``."""

    eval_dir: str = "results/eval"
    """Folder of ``metrics.csv`` and ``abrupt_timeseries.csv`` (from experiments.evaluate)."""
    models_dir: str = "results/models"
    """Folder of the shipped runs (their ``config.json`` and ``learning_curve.csv``)."""
    out_dir: str = "results"
    """Where ``abrupt_table.*`` and ``figures/`` are written."""
    scenario: str = "paper-abrupt"
    """Scenario of the table and the error figure."""
    readme: bool = False
    """Also rewrite the headline table of ``README.md`` (between its ``<!-- headline:start -->``
    and ``<!-- headline:end -->`` markers) from the same numbers."""
    quiet: bool = False
    """Do not list the files written."""


def aggregate(table: pd.DataFrame) -> pd.DataFrame:
    """Add the aggregate columns of the module docstring to a :func:`baselines.metrics` table."""
    t = table.copy()
    for name, axes in (("pos", POS_AXES), ("att", ATT_AXES), ("all", AXES)):
        t[f"rmse_{name}"] = group_rmse(t, "rmse", axes)
        t[f"rmse_window_{name}"] = group_rmse(t, "rmse_window", axes)
        t[f"maxabs_window_{name}"] = t[[f"maxabs_window_{a}" for a in axes]].max(axis=1)
        t[f"itae_{name}"] = t[[f"itae_{a}" for a in axes]].sum(axis=1)
        t[f"recovery_{name}"] = t[[f"recovery_{a}" for a in axes]].max(axis=1)
    failed = t["failed"].astype(bool)
    for name in ("pos", "att", "all"):  # a failed episode's ITAE stops at the failure: not comparable
        t.loc[failed, f"itae_{name}"] = np.nan
    t["failed"] = failed.astype(float)
    return t


def per_controller(table: pd.DataFrame, columns: Sequence[str]) -> pd.DataFrame:
    """Mean and std over training seeds (each seed first averaged over its episodes)."""
    per_seed = table.groupby(["controller", "train_seed"], sort=False)[list(columns)].mean()
    with np.errstate(invalid="ignore"):
        g = per_seed.groupby(level="controller", sort=False)
        mean, std, n = g.mean(), g.std(ddof=1), g.size()
    out = pd.concat({"mean": mean, "std": std}, axis=1)
    out.columns = [f"{c}_{s}" for s, c in out.columns]
    out["n_seeds"] = n
    known = order()
    rows = [c for c in known if c in out.index] + [c for c in out.index if c not in known]
    return out.loc[rows]


def _run_name(cfg: dict, run: str) -> str:
    """Table name of the shipped run folder ``run`` from its ``config.json`` (the name
    :func:`baselines.load_policy` gives it)."""
    from baselines.evaluation import run_controller_name

    return run_controller_name(run, cfg["args"]["algo"], cfg["env_id"])


def budgets(models_dir: Path) -> pd.DataFrame:
    """Training budget per learned controller: env steps and wall time per seed (mean)."""
    rows = []
    for cfg_path in sorted(models_dir.glob("*/config.json")):
        cfg = read_json(cfg_path, required=("args", "env_id"), what="run config")
        a, tr = cfg["args"], cfg.get("training", {})
        name = _run_name(cfg, cfg_path.parent.name)
        # total_*: a --trained-agent run counts its parents' steps and wall time too
        rows.append({"controller": name, "train_seed": int(a["seed"]),
                     "train_steps": tr.get("total_timesteps", tr.get("num_timesteps", math.nan)),
                     "warmstart_steps": tr.get("total_warmstart_steps", tr.get("warmstart_steps", 0)),
                     "imitation_samples": (tr.get("imitation") or {}).get("samples", 0),
                     "train_wall_min": tr.get("total_wall_time_s",
                                              tr.get("wall_time_s", math.nan)) / 60.0})
    if not rows:
        return pd.DataFrame(columns=["train_steps", "warmstart_steps", "imitation_samples",
                                     "train_wall_min", "train_wall_min_total"])
    df = pd.DataFrame(rows)
    g = df.groupby("controller")
    out = g[["train_steps", "warmstart_steps", "imitation_samples", "train_wall_min"]].mean()
    out["train_wall_min_total"] = g["train_wall_min"].sum()
    return out


def _fmt(mean: float, std: float, digits: int) -> str:
    if not np.isfinite(mean):
        return "inf" if mean == np.inf else "n/a"
    if not np.isfinite(std) or std == 0:
        return f"{mean:.{digits}g}"
    return f"{mean:.{digits}g} ± {std:.2g}"


def _lead_cells(name: str, r: pd.Series) -> list[str]:
    """The first four cells of a table row: controller, seeds, training steps and wall time."""
    steps = r.get("train_steps", math.nan)
    wall = r.get("train_wall_min", math.nan)
    return [name, "-" if r["kind"] == "classical" else str(int(r["n_seeds"])),
            "-" if not np.isfinite(steps) else f"{steps:,.0f}"
            + (f" (+{r['warmstart_steps']:,.0f} expert)" if r.get("warmstart_steps", 0) else "")
            + (f" (+{r['imitation_samples']:,.0f} imitated)" if r.get("imitation_samples", 0)
               else ""),
            "-" if not np.isfinite(wall) else f"{wall:.1f}"]


def markdown(tab: pd.DataFrame, scenario: str, prov: dict, head: str = "",
             intervals: str = "") -> str:
    """The Markdown rendering of :func:`main`'s table."""

    def render(columns):
        head = ["controller", "seeds", "train steps/seed", "wall min/seed"] + [c[1] for c in columns]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for name, r in tab.iterrows():
            cells = _lead_cells(name, r) + [_fmt(r[f"{c}_mean"], r[f"{c}_std"], 3) for c, _ in columns]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    return "\n".join([
        f"# Abrupt-disturbance benchmark ({scenario}, 100 Hz control)", "",
        "Generated by `python -m experiments.tabulate` from `results/eval/metrics.csv`; "
        "definitions in `baselines/metrics.py` and `experiments/tabulate.py`. Learned rows: "
        "mean ± std over training seeds (one deterministic episode each); classical rows: one "
        "deterministic episode. Budget = training env steps and wall-clock minutes per seed "
        "(2 shared CPU cores). A failed episode (failure rate > 0) contributes its metrics up "
        "to the failure; its ITAE is left out (n/a if every seed failed); `inf` recovery: "
        "some axis never returns inside 0.01 for good.", "",
        *(["## Headline (also in README.md)", "", head, ""] if head else []),
        *([intervals, ""] if intervals else []),
        "## Summary (mean ± std over training seeds)", "", render(MAIN_COLUMNS), "",
        "## RMSE per axis (whole run, m or rad)", "", render(AXIS_COLUMNS), "",
        provenance_markdown(prov)])


HEADLINE_START, HEADLINE_END = "<!-- headline:start -->", "<!-- headline:end -->"


def _interval_cells(stats: pd.DataFrame, name: str, scenario: str,
                   metric: str = "rmse_all") -> list[str]:
    """``[IQM [95 % CI], P(improvement over the expert)]`` of ``name`` on ``scenario``."""
    row = stats[(stats["controller"] == name) & (stats["scenario"] == scenario)
                & (stats["metric"] == metric)]
    if row.empty:
        return ["n/a", "n/a"]
    return list(markdown_cells(row.iloc[0]))


def headline(summary: pd.DataFrame, tab: pd.DataFrame, stats: pd.DataFrame, scenario: str,
             nominal: str = "paper-nominal") -> str:
    """The README's compact table on ``scenario`` and ``nominal``: budget, the IQM of the RMSE
    over all six axes with its 95 % stratified bootstrap interval, the probability of
    improvement over the tanh expert (:func:`baselines.stats.summarize`), the attitude RMSE
    during the burst (mean ± std over seeds) and the failure rates."""
    nom = summary[summary["scenario"] == nominal]
    head = ["controller", "seeds", "train steps/seed", "wall min/seed",
            f"RMSE all 6, IQM [95 % CI] ({scenario})", f"P(better than {REFERENCE})",
            "RMSE att [10,15)", "failure rate",
            f"RMSE all 6, IQM [95 % CI] ({nominal})", f"P(better than {REFERENCE}) ({nominal})",
            f"failure rate ({nominal})"]
    rows = []
    for name, r in tab.iterrows():
        cells = _lead_cells(name, r) + _interval_cells(stats, name, scenario)
        cells += [_fmt(r[f"{c}_mean"], r[f"{c}_std"], 3) for c in ("rmse_window_att", "failed")]
        cells += _interval_cells(stats, name, nominal)
        cells.append(_fmt(nom.loc[name, "failed_mean"], nom.loc[name, "failed_std"], 3)
                     if name in nom.index else "n/a")
        rows.append(cells)
    return md_table(head, rows, align="l" + "r" * (len(head) - 1))


def intervals_markdown(stats: pd.DataFrame, tab: pd.DataFrame, scenario: str) -> str:
    """The section of ``abrupt_table.md`` with the interval estimates on ``scenario`` and the
    method (Agarwal et al. 2021)."""
    metrics = [m for m, _ in STAT_METRICS]
    head = ["controller", "seeds x episodes"]
    for _, label in STAT_METRICS:
        head += [f"{label}, IQM [95 % CI]", f"P(better than {REFERENCE})"]
    rows = []
    for name in tab.index:
        part = stats[(stats["controller"] == name) & (stats["scenario"] == scenario)]
        if part.empty:
            continue
        first = part.iloc[0]
        cells = [name, f"{int(first['n_seeds'])} x {int(first['n_episodes'])}"]
        for m in metrics:
            cells += _interval_cells(stats, name, scenario, m)
        rows.append(cells)
    return "\n".join([
        "## Interval estimates", "",
        STATS_METHOD, "",
        md_table(head, rows, align="l" + "r" * (len(head) - 1)), "",
        f"Performance profile (every run on {scenario}): `figures/performance_profile.png`."])


def replace_headline(text: str, table: str) -> str:
    """``text`` with the block between the headline markers replaced by ``table``."""
    i, j = text.find(HEADLINE_START), text.find(HEADLINE_END)
    if i < 0 or j < i:
        raise ValueError(f"README.md has no {HEADLINE_START} ... {HEADLINE_END} block")
    return text[: i + len(HEADLINE_START)] + "\n" + table + "\n" + text[j:]


# ---- figures --------------------------------------------------------------------------------
def error_figure(ts: pd.DataFrame, out: Path, prov: dict) -> None:
    """``out`` (PNG) and its CSV: the position and attitude error norms vs time of every
    controller (learned: mean over training seeds), one row of panels each
    (:func:`experiments._figures.error_panels`)."""
    ts = ts.copy()
    ts["e_pos_norm"] = np.sqrt((ts[[f"e_{a}" for a in POS_AXES]] ** 2).sum(axis=1))
    ts["e_att_norm"] = np.sqrt((ts[[f"e_{a}" for a in ATT_AXES]] ** 2).sum(axis=1))
    g = ts.groupby(["controller", "t"], sort=False)
    data = g[["e_pos_norm", "e_att_norm"]].mean()
    data["n_seeds"] = g["train_seed"].nunique()
    data = data.reset_index()
    write_csv_atomic(data, out.with_suffix(".csv"), prov,
                     notes={"columns": "norms of the position / attitude error [m, rad]; mean "
                                       "over training seeds for learned controllers"})
    save_figure(error_panels(data, reference=REFERENCE), out, prov)


def learning_figure(models_dir: Path, expert_rmse: dict[str, float], out: Path,
                    prov: dict) -> bool:
    """Learning curves of the shipped runs (:func:`experiments._figures.learning_curves`) and
    their CSV; ``expert_rmse`` maps a scenario to the tanh expert's RMSE (all 6) there, drawn
    in each panel at the scenario its curves were evaluated on.  False if no run has a curve."""
    frames = []
    for path in sorted(models_dir.glob("*/learning_curve.csv")):
        cfg = read_json(path.parent / "config.json", required=("args", "env_id"), what="run config")
        df = pd.read_csv(path, comment="#")
        df["controller"] = _run_name(cfg, path.parent.name)
        df["train_seed"] = int(cfg["args"]["seed"])
        df["eval_scenario"] = (cfg.get("env_kwargs") or {}).get("scenario", "paper-abrupt")
        frames.append(df)
    if not frames:
        return False
    curves = pd.concat(frames, ignore_index=True)
    curves["rmse_all"] = group_rmse(curves, "rmse", AXES)
    curves["expert_tanh_rmse_all"] = curves["eval_scenario"].map(expert_rmse)
    keep = ["controller", "train_seed", "eval_scenario", "timesteps", "mean_reward", "mean_length",
            "rmse_all", *[f"rmse_{a}" for a in AXES], "expert_tanh_rmse_all"]
    write_csv_atomic(curves[keep], out.with_suffix(".csv"), prov,
                     notes={"columns": "EvalCallback evaluations (one deterministic episode of the "
                                       "training env's scenario, eval_scenario, on the plain env); "
                                       "mean_length in control steps (2000 = the whole 20 s); "
                                       "rmse_all = RMS over the six axes and time (a diverged "
                                       "episode includes its diverging state); "
                                       "expert_tanh_rmse_all: the tanh expert on eval_scenario, "
                                       "results/eval/summary.csv"})
    save_figure(learning_curves(curves[keep]), out, prov)
    return True


def profile_figure(table: pd.DataFrame, scenario: str, out: Path, prov: dict) -> None:
    """``out`` (PNG) and its CSV: the performance profile of the RMSE over all six axes of every
    run on ``scenario`` (:func:`baselines.stats.performance_profile`)."""
    prof = performance_profile(table, "rmse_all", scenario=scenario, seed=STATS_SEED)
    write_csv_atomic(prof, out.with_suffix(".csv"), prov, notes={
        "scenario": scenario, "metric": "rmse_all (RMS over the six axes and time)",
        "columns": "fraction of a controller's runs with rmse_all <= tau; ci_low/ci_high: "
                   "pointwise 95 % stratified bootstrap band (strata: episode)"})
    save_figure(performance_profiles(prof), out, prov)


def main(args: TabulateArgs | Sequence[str] | None = None) -> pd.DataFrame:
    """Write the tables, the summaries and the figures; return the table."""
    return run_cli(TabulateArgs, _study, args)


def _study(args: TabulateArgs) -> pd.DataFrame:
    eval_dir, models_dir, out_dir = (resolve_out(p) for p in (args.eval_dir, args.models_dir,
                                                              args.out_dir))
    src = require_file(eval_dir / "metrics.csv", "metrics table (python -m experiments.evaluate)")
    table = aggregate(read_csv(src))
    header = read_csv_header(src)
    prov = provenance(command_line(MODULE, args), header.get("seeds", []))
    try:
        shown = src.relative_to(resolve_out("."))
    except ValueError:
        shown = src
    prov["source"] = f"{shown} (commit {header.get('commit', '?')})"
    cols = sorted({c for c, _ in MAIN_COLUMNS + AXIS_COLUMNS} | {"rmse_all", "excursions",
                  "effort_u_z", "chattering_u_z"}
                  | {f"{m}_{a}" for m in ("rmse_window", "maxabs_window", "recovery", "itae")
                     for a in AXES})
    kinds = table.groupby("controller")["kind"].first()
    summaries = []
    for sc, part in table.groupby("scenario", sort=False):
        s = per_controller(part, cols)
        s.insert(0, "scenario", sc)
        summaries.append(s)
    summary = pd.concat(summaries)
    summary.insert(1, "kind", kinds.reindex(summary.index).values)
    write_csv_atomic(summary.reset_index(), eval_dir / "summary.csv", prov,
                     notes={"rows": "one per (scenario, controller)"})
    stats = summarize(table, [m for m, _ in STAT_METRICS], reference=REFERENCE, seed=STATS_SEED)
    write_csv_atomic(stats, eval_dir / "intervals.csv", prov, notes={
        "rows": "one per (controller, scenario, metric)", "method": STATS_METHOD})
    tab = summary[summary["scenario"] == args.scenario].drop(columns="scenario")
    tab = tab.join(budgets(models_dir))
    write_csv_atomic(tab.reset_index(), out_dir / "abrupt_table.csv", prov,
                     notes={"scenario": args.scenario, "control_rate_hz": 100,
                            "definitions": "experiments/tabulate.py module docstring"})
    head = headline(summary, tab, stats, args.scenario)
    write_text_atomic(out_dir / "abrupt_table.md",
                      markdown(tab, args.scenario, prov, head,
                               intervals_markdown(stats, tab, args.scenario)))
    if args.readme:
        readme = resolve_out("README.md")
        write_text_atomic(readme, replace_headline(readme.read_text(encoding="utf-8"), head))
    figures = out_dir / "figures"
    if (table["scenario"] == args.scenario).any():
        profile_figure(table, args.scenario, figures / "performance_profile.png", prov)
    ts_path = eval_dir / "abrupt_timeseries.csv"
    if ts_path.exists():
        error_figure(read_csv(ts_path), figures / "abrupt_error.png", prov)
    expert = summary[summary.index == REFERENCE]
    if len(expert):
        levels = dict(zip(expert["scenario"], expert["rmse_all_mean"].astype(float), strict=True))
        learning_figure(models_dir, levels, figures / "learning_curves.png", prov)
    return tab


if __name__ == "__main__":
    main()
