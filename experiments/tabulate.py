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
* ``results/figures/abrupt_error.png`` (+ ``.csv``) -- position and attitude error norms vs
  time of every controller on ``paper-abrupt`` (learned: mean over training seeds);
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
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from baselines import controller_names, group_rmse
from baselines.runfiles import read_json
from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    provenance_markdown,
    read_csv_header,
    resolve_out,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)
from quadsmc_gym._layout import AXES

MODULE = "experiments.tabulate"
POS_AXES, ATT_AXES = AXES[:3], AXES[3:]
LEARNED_ORDER = ("ppo-resid", "sac-resid", "ppo-pure", "sac-pure")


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


def budgets(models_dir) -> pd.DataFrame:
    """Training budget per learned controller: env steps and wall time per seed (mean)."""
    rows = []
    for cfg_path in sorted(models_dir.glob("*/config.json")):
        cfg = read_json(cfg_path, required=("args", "env_id"), what="run config")
        a, tr = cfg["args"], cfg.get("training", {})
        name = f"{a['algo']}-{'resid' if cfg['env_id'] == 'QuadSMC-Residual-v0' else 'pure'}"
        # total_*: a --trained-agent run counts its parents' steps and wall time too
        rows.append({"controller": name, "train_seed": int(a["seed"]),
                     "train_steps": tr.get("total_timesteps", tr.get("num_timesteps", math.nan)),
                     "warmstart_steps": tr.get("total_warmstart_steps", tr.get("warmstart_steps", 0)),
                     "train_wall_min": tr.get("total_wall_time_s",
                                              tr.get("wall_time_s", math.nan)) / 60.0})
    if not rows:
        return pd.DataFrame(columns=["train_steps", "warmstart_steps", "train_wall_min",
                                     "train_wall_min_total"])
    df = pd.DataFrame(rows)
    g = df.groupby("controller")
    out = g[["train_steps", "warmstart_steps", "train_wall_min"]].mean()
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
            + (f" (+{r['warmstart_steps']:,.0f} expert)" if r.get("warmstart_steps", 0) else ""),
            "-" if not np.isfinite(wall) else f"{wall:.1f}"]


def markdown(tab: pd.DataFrame, scenario: str, prov: dict, head: str = "") -> str:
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
        "## Summary", "", render(MAIN_COLUMNS), "",
        "## RMSE per axis (whole run, m or rad)", "", render(AXIS_COLUMNS), "",
        provenance_markdown(prov)])


HEADLINE_START, HEADLINE_END = "<!-- headline:start -->", "<!-- headline:end -->"


def headline(summary: pd.DataFrame, tab: pd.DataFrame, scenario: str,
             nominal: str = "paper-nominal") -> str:
    """The README's compact table: budget, RMSE over all six axes, the attitude RMSE during the
    burst and the failure rate on ``scenario``, and RMSE / failure rate on ``nominal``."""
    nom = summary[summary["scenario"] == nominal]
    head = ["controller", "seeds", "train steps/seed", "wall min/seed",
            f"RMSE all 6 ({scenario})", "RMSE att [10,15)", "failure rate",
            f"RMSE all 6 ({nominal})", f"failure rate ({nominal})"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in tab.iterrows():
        cells = _lead_cells(name, r) + [_fmt(r[f"{c}_mean"], r[f"{c}_std"], 3)
                                        for c in ("rmse_all", "rmse_window_att", "failed")]
        if name in nom.index:
            n = nom.loc[name]
            cells += [_fmt(n[f"{c}_mean"], n[f"{c}_std"], 3) for c in ("rmse_all", "failed")]
        else:
            cells += ["n/a", "n/a"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_headline(text: str, table: str) -> str:
    """``text`` with the block between the headline markers replaced by ``table``."""
    i, j = text.find(HEADLINE_START), text.find(HEADLINE_END)
    if i < 0 or j < i:
        raise ValueError(f"README.md has no {HEADLINE_START} ... {HEADLINE_END} block")
    return text[: i + len(HEADLINE_START)] + "\n" + table + "\n" + text[j:]


# ---- figures --------------------------------------------------------------------------------
def error_figure(ts: pd.DataFrame, out, prov) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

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
    fig = Figure(figsize=(10, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    names = [c for c in order() if c in set(data["controller"])]
    for name in names:
        d = data[data["controller"] == name]
        style = "-" if name in LEARNED_ORDER else "--"
        for ax, col in zip(axes, ("e_pos_norm", "e_att_norm"), strict=True):
            ax.semilogy(d["t"], np.maximum(d[col], 1e-6), style, lw=1.0, label=name)
    for ax, lab in zip(axes, ("|E_pos| [m]", "|E_att| [rad]"), strict=True):
        ax.axvspan(10, 15, color="0.9", zorder=0)
        ax.set_ylabel(lab)
        ax.set_ylim(1e-4, None)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(ncol=5, fontsize=7, loc="upper right")
    axes[1].set_xlabel("t [s]  (shaded: abrupt disturbance 2.5 sin 2t)")
    fig.suptitle("paper-abrupt at 100 Hz: tracking error norms")
    save_figure(fig, out, prov)


def learning_figure(models_dir, expert_rmse: dict[str, float], out, prov) -> bool:
    """Learning curves of the shipped runs; ``expert_rmse`` maps a scenario to the tanh expert's
    RMSE (all 6) there, drawn in each panel at the scenario its curves were evaluated on."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    frames = []
    for path in sorted(models_dir.glob("*/learning_curve.csv")):
        cfg = read_json(path.parent / "config.json", required=("args", "env_id"), what="run config")
        a = cfg["args"]
        df = pd.read_csv(path, comment="#")
        df["controller"] = f"{a['algo']}-{'resid' if cfg['env_id'] == 'QuadSMC-Residual-v0' else 'pure'}"
        df["train_seed"] = int(a["seed"])
        df["eval_scenario"] = (cfg.get("env_kwargs") or {}).get("scenario", "paper-abrupt")
        frames.append(df)
    if not frames:
        return False
    curves = pd.concat(frames, ignore_index=True)
    curves["rmse_all"] = np.sqrt((curves[[f"rmse_{a}" for a in AXES]] ** 2).mean(axis=1))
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
    names = [c for c in order() if c in set(curves["controller"])]
    fig = Figure(figsize=(max(5.0 * len(names), 8.0), 7.0), layout="constrained")
    axes = np.atleast_2d(fig.subplots(2, len(names), squeeze=False))
    cap = 10.0  # diverged episodes reach 1e100: the RMSE panel is clipped there
    for k, name in enumerate(names):
        ax, axl = axes[0, k], axes[1, k]
        c = curves[curves["controller"] == name]
        sc = ", ".join(sorted(set(c["eval_scenario"])))
        for _, d in c.groupby("train_seed"):
            ax.semilogy(d["timesteps"], d["rmse_all"].clip(upper=cap), color="C0", alpha=0.3, lw=0.8)
            axl.plot(d["timesteps"], d["mean_length"] / 100.0, color="C1", alpha=0.3, lw=0.8)
        g = c.groupby("timesteps")
        med = g["rmse_all"].median().clip(upper=cap)
        ax.semilogy(med.index, med.values, color="C0", lw=2, label="median over seeds")
        axl.plot(g["mean_length"].median().index, g["mean_length"].median().values / 100.0,
                 color="C1", lw=2, label="median over seeds")
        for j, scen in enumerate(sorted(set(c["eval_scenario"]))):
            if scen in expert_rmse:
                ax.axhline(expert_rmse[scen], color="k", ls=("--", ":")[j % 2], lw=1,
                           label=f"tanh expert ({scen})")
        ax.set_title(f"{name} ({c['train_seed'].nunique()} seeds; eval on {sc})")
        axl.set_xlabel("training env steps")
        for a_ in (ax, axl):
            a_.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            a_.grid(True, which="both", alpha=0.3)
        axl.set_ylim(0, 21)
    axes[0, 0].set_ylabel(f"eval RMSE over 6 axes (clipped at {cap:g})")
    axes[1, 0].set_ylabel("eval episode flown [s] (20 = no failure)")
    for ax in axes[0]:
        ax.legend(fontsize=8)
    save_figure(fig, out, prov)
    return True


def _print_written(paths) -> None:
    for p in paths:
        print(f"wrote {p}", flush=True)


def main(args: TabulateArgs | Sequence[str] | None = None) -> pd.DataFrame:
    """Write the table, the summary and the two figures; return the table."""
    if not isinstance(args, TabulateArgs):
        args = parse(args)
    eval_dir, models_dir, out_dir = (resolve_out(p) for p in (args.eval_dir, args.models_dir,
                                                              args.out_dir))
    src = eval_dir / "metrics.csv"
    table = aggregate(pd.read_csv(src, comment="#"))
    header = read_csv_header(src)
    prov = provenance(command_line(MODULE, args), header.get("seeds", []))
    try:
        shown = src.relative_to(resolve_out("."))
    except ValueError:
        shown = src
    prov["source"] = f"{shown} (commit {header.get('commit', '?')})"
    cols = sorted({c for c, _ in MAIN_COLUMNS + AXIS_COLUMNS} | {"rmse_all", "excursions",
                  "effort_u_z", "chattering_u_z"} | {f"{m}_{a}" for m in ("rmse_window", "maxabs_window", "recovery", "itae") for a in AXES})
    kinds = table.groupby("controller")["kind"].first()
    summaries = []
    for sc, part in table.groupby("scenario", sort=False):
        s = per_controller(part, cols)
        s.insert(0, "scenario", sc)
        summaries.append(s)
    summary = pd.concat(summaries)
    summary.insert(1, "kind", kinds.reindex(summary.index).values)
    written = [write_csv_atomic(summary.reset_index(), eval_dir / "summary.csv", prov,
                     notes={"rows": "one per (scenario, controller)"})]
    tab = summary[summary["scenario"] == args.scenario].drop(columns="scenario")
    tab = tab.join(budgets(models_dir))
    written.append(write_csv_atomic(tab.reset_index(), out_dir / "abrupt_table.csv", prov,
                     notes={"scenario": args.scenario, "control_rate_hz": 100,
                            "definitions": "experiments/tabulate.py module docstring"}))
    head = headline(summary, tab, args.scenario)
    written.append(write_text_atomic(out_dir / "abrupt_table.md",
                                     markdown(tab, args.scenario, prov, head)))
    if args.readme:
        readme = resolve_out("README.md")
        written.append(write_text_atomic(readme, replace_headline(readme.read_text(encoding="utf-8"),
                                                                  head)))
    ts_path = eval_dir / "abrupt_timeseries.csv"
    if ts_path.exists():
        fig_path = out_dir / "figures" / "abrupt_error.png"
        error_figure(pd.read_csv(ts_path, comment="#"), fig_path, prov)
        written += [fig_path.with_suffix(".csv"), fig_path]
    expert = summary[summary.index == "expert-tanh"]
    if len(expert):
        levels = dict(zip(expert["scenario"], expert["rmse_all_mean"].astype(float), strict=True))
        fig_path = out_dir / "figures" / "learning_curves.png"
        if learning_figure(models_dir, levels, fig_path, prov):
            written += [fig_path.with_suffix(".csv"), fig_path]
    if not args.quiet:
        _print_written(written)
    return tab


def parse(argv: Sequence[str] | None) -> TabulateArgs:
    return parse_dataclass_args(TabulateArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


if __name__ == "__main__":
    main(parse(sys.argv[1:]))
