"""Export trained runs into rl-zoo3's folder layout: ``python -m experiments.export_zoo``.

Examples (relative paths are relative to the working directory)::

    python -m experiments.export_zoo results/models/ppo-resid-s0 --out logs/
    python -m rl_zoo3.enjoy --algo ppo --env QuadSMC-Residual-v0 --gym-packages quadsmc_gym \\
        -f logs/ --no-render -n 2000
    python -m rl_zoo3.record_video --algo ppo --env QuadSMC-Residual-v0 \\
        --gym-packages quadsmc_gym -f logs/ -n 2000

A published run (``results/models/<run>/``) or a run folder of ``experiments.train``
(``runs/<run>/``, its ``final_model.zip``) becomes ``<out>/<algo>/<env>_<n>/`` as
``rl_zoo3.train`` would have left it (``n``: the next free experiment id, or ``--exp-id``):

* ``<env>.zip`` -- the model (``enjoy`` / ``record_video`` load it without ``--exp-id`` as the
  latest experiment, or with ``--exp-id n``);
* ``<env>/vecnormalize.pkl`` -- the observation statistics, if the run normalised;
* ``<env>/config.yml`` -- the run's hyperparameters in rl-zoo3's format; its ``env_wrapper``
  is the run's *evaluation* wrappers (the scenario from its start: the env the learning curve
  and the benchmark measure), and the training-only recipe callbacks are left out;
* ``<env>/args.yml`` -- ``algo``, ``env``, ``env_kwargs`` (the run's ``gym.make`` kwargs),
  ``seed``, ``gym_packages`` and the run folder it came from.

Runs trained with the former ``module:Class`` wrapper names are converted to rl-zoo3's
``module.Class``.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro
import yaml

from baselines.runfiles import RunFileError, read_json, require_file, require_keys
from experiments._provenance import (
    parse_dataclass_args,
    report_written,
    resolve_out,
    write_text_atomic,
)

MODULE = "experiments.export_zoo"
PROJECT_KEYS = ("callback", "eval_env_wrapper", "residual_init", "residual_log_std",
                "warmstart_steps", "warmstart_noise", "actor_delay", "actor_average")
"""Hyperparameters ``rl_zoo3.enjoy`` has no use for (training recipes), left out of config.yml."""


@dataclass
class ExportArgs:
    """Arguments of ``python -m experiments.export_zoo``."""

    runs: tyro.conf.Positional[Annotated[tuple[str, ...], tyro.conf.arg(metavar="RUN")]]
    """Run folders: published (``results/models/<run>``: ``model.zip``) or ``experiments.train``
    run folders (``runs/<run>``: ``final_model.zip``)."""
    out: str = "logs"
    """rl-zoo3's log folder (``-f`` of ``rl_zoo3.enjoy``)."""
    exp_id: int = 0
    """Experiment id ``n`` of ``<env>_<n>``; 0: the next free one per algo and env."""
    overwrite: bool = False
    """Replace an existing ``<env>_<exp_id>`` folder (only with ``exp_id``)."""
    quiet: bool = False
    """Print nothing but errors (no list of the files written)."""

    def __post_init__(self) -> None:
        if not self.runs:
            raise ValueError("ExportArgs.runs: give at least one run folder")
        if self.exp_id < 0:
            raise ValueError(f"ExportArgs.exp_id must be >= 0, got {self.exp_id!r}")
        if self.exp_id and len(self.runs) > 1:
            raise ValueError("ExportArgs.exp_id can only be given for one run")


def _dotted(spec: Any) -> Any:
    """Wrapper entries with rl-zoo3's ``module.Class`` names."""
    if spec is None:
        return None
    items = spec if isinstance(spec, list) else [spec]
    out = []
    for item in items:
        if isinstance(item, dict):
            out.append({str(k).replace(":", "."): v for k, v in item.items()})
        else:
            out.append(str(item).replace(":", "."))
    return out


def zoo_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The ``config.yml`` of a run's ``config.json`` (see the module docstring)."""
    hp = dict(cfg.get("hyperparams") or {})
    train_wrappers = hp.get("env_wrapper")
    hp["env_wrapper"] = _dotted(hp.get("eval_env_wrapper", train_wrappers))
    for key in PROJECT_KEYS + ("env_kwargs",):
        hp.pop(key, None)
    return dict(sorted(hp.items()))


def next_exp_id(folder: Path, env_id: str) -> int:
    """One more than the largest ``n`` of ``folder/<env_id>_<n>`` (rl-zoo3's rule)."""
    ids = [0]
    for p in folder.glob(f"{env_id}_*"):
        tail = p.name[len(env_id) + 1:]
        if p.is_dir() and tail.isdigit():
            ids.append(int(tail))
    return max(ids) + 1


def export_run(run: Path, out: Path, exp_id: int = 0, overwrite: bool = False) -> Path:
    """Export one run folder into ``out``; returns ``<out>/<algo>/<env>_<n>``."""
    cfg_path = run / "config.json"
    cfg = read_json(cfg_path, ["args", "env_id"], "run config")
    algo = require_keys(cfg_path, cfg["args"], ["algo", "seed"], where="args")["algo"]
    env_id = str(cfg["env_id"])
    model = run / "model.zip" if (run / "model.zip").exists() else run / "final_model.zip"
    require_file(model, "model (model.zip or final_model.zip)")
    norm = zoo_config(cfg).get("normalize", False)
    vecnorm = run / "vecnormalize.pkl"
    if norm:
        require_file(vecnorm, "normalisation statistics (hyperparams.normalize is on)")
    folder = out / str(algo)
    n = exp_id or next_exp_id(folder, env_id)
    dest = folder / f"{env_id}_{n}"
    if dest.exists():
        if not overwrite:
            raise FileExistsError(f"{dest} already exists; pass --overwrite to replace it, or "
                                  f"leave --exp-id at 0 for the next free id")
        shutil.rmtree(dest)
    stats = dest / env_id
    stats.mkdir(parents=True)
    shutil.copyfile(model, dest / f"{env_id}.zip")
    if norm:
        shutil.copyfile(vecnorm, stats / "vecnormalize.pkl")
    write_text_atomic(stats / "config.yml", yaml.safe_dump(zoo_config(cfg), sort_keys=True))
    args = {"algo": algo, "env": env_id, "env_kwargs": dict(cfg.get("env_kwargs") or {}),
            "seed": int(cfg["args"]["seed"]), "gym_packages": ["quadsmc_gym"],
            "exported_from": str(run)}
    write_text_atomic(stats / "args.yml", yaml.safe_dump(args, sort_keys=False))
    return dest


def parse(argv: Sequence[str] | None) -> ExportArgs:
    return parse_dataclass_args(ExportArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


def main(args: ExportArgs | Sequence[str] | None = None) -> list[Path]:
    """Export every run of ``args``; returns the experiment folders."""
    if not isinstance(args, ExportArgs):
        args = parse(args)
    out = resolve_out(args.out)
    dests = [export_run(resolve_out(r), out, args.exp_id, args.overwrite) for r in args.runs]
    report_written([p for d in dests for p in sorted(d.rglob("*")) if p.is_file()],
                   quiet=args.quiet)
    return dests


def cli(argv: Sequence[str] | None = None) -> int:
    """The command line: a missing or unreadable run file, or an existing export without
    ``--overwrite``, prints ``error: <message>`` and exits with 2."""
    args = parse(argv)
    try:
        main(args)
    except (RunFileError, FileExistsError) as exc:
        print(f"python -m {MODULE}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
