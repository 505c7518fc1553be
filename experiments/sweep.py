"""Grids of training + evaluation trials, run locally or on Ray: ``python -m experiments.sweep``.

Examples (from anywhere; relative paths are anchored at the repository)::

    python -m experiments.sweep experiments/sweeps/benchmark.yaml               # local, all cores
    python -m experiments.sweep experiments/sweeps/benchmark.yaml --dry-run     # list the trials
    python -m experiments.sweep my.yaml --max-parallel 1 --out runs/sweeps/try1
    python -m experiments.sweep my.yaml --backend ray                           # local Ray instance
    python -m experiments.sweep my.yaml --backend ray --address ray://head:10001 --num-cpus 2

A *trial* is one ``experiments.train`` run (:func:`experiments.train.main` with a
:class:`~experiments.train.TrainArgs`) followed by the evaluation of the trained policy on the
listed scenarios through ``experiments.evaluate``'s one code path
(:func:`~experiments.evaluate.learned_entries`, :func:`~experiments.evaluate.evaluate_entry`).
Rerunning the same command skips the finished trials and resumes the interrupted ones.

Sweep file (YAML)
-----------------
::

    name: demo                    # optional; default: the file's stem
    out: runs/sweeps/demo         # optional; default runs/sweeps/<name>; --out overrides
    train:                        # optional TrainArgs fields shared by every trial
      checkpoint_freq: 50000
      eval_freq: 20000
    evaluate:                     # optional EvalArgs fields (defaults: experiments.evaluate's)
      scenarios: [paper-abrupt, paper-nominal]   # the first one is also kept as a time series
      episodes: 5                 # seeds per random scenario
      first_seed: 100
    resources:                    # optional; the command line overrides them
      num_cpus: 1                 # CPUs per trial (Ray resource; local: cores / num_cpus workers)
      max_retries: 1              # re-runs of a failed trial (it resumes from its checkpoint)
    grid:                         # one mapping or a list of mappings
      - algo: [ppo, sac]          # a list is an axis; a scalar is one value
        residual: [true, false]
        residual_scale: [0.1, 0.2]  # lambda of the residual env (residual trials only)
        seed: [0, 1, 2]
        scenario: paper-abrupt    # training scenario (env kwarg ``scenario``)
        timesteps: 100000         # 0: the hyperparameter file's n_timesteps
        env_kwargs: {duration: 10.0}   # gym.make kwargs; a list of mappings is an axis

Each mapping of ``grid`` is expanded to the cartesian product of its axes (in the order the keys
are written), the mappings' trials are concatenated, and duplicates are dropped (first kept).
Allowed grid keys: ``algo, residual, residual_scale, seed, scenario, timesteps, env_kwargs`` and
the TrainArgs fields ``env_id, n_envs, hyperparams, checkpoint_freq, eval_freq`` (the same keys
may appear under ``train:``; a grid value wins).  ``scenario`` and ``residual_scale`` are put
into the trial's env kwargs; ``residual_scale`` is dropped from pure-RL trials (whose env has no
residual), so ``residual: [true, false] x residual_scale: [0.1, 0.2]`` gives 2 residual
configurations and 1 pure one per seed.  The paths, ``resume`` and ``publish`` are managed by
the sweep and cannot be set.

A grid mapping may end its trials with a second training stage, ``then:`` (a mapping, not an
axis, of ``hyperparams, timesteps, n_envs, checkpoint_freq, eval_freq``): after the first
stage (``train/``) the trial publishes it to ``<trial_id>/stage1/`` and continues it with
``experiments.train --trained-agent <trial_id>/stage1`` in ``then/``, the ``then:`` fields
replacing the first stage's; the trial's policy is the second stage's, and its config counts
both stages' steps and wall time (``training.total_timesteps``).  Both stages' hyperparameter
blocks are hashed into the trial id.

Layout of ``<out>/``
--------------------
* ``<trial_id>/`` -- one folder per trial, ``trial_id = <algo>-<resid|pure>-s<seed>-<hash>``,
  ``hash`` the first 8 hex digits of the SHA-1 of the trial's canonical config (its axes, the
  shared train fields, and the *content* of the hyperparameter block it trains with, so an
  edited hyperparameter file makes new trials):

  - ``trial.json`` -- the trial's config, its :class:`~experiments.train.TrainArgs`, the
    evaluation settings, the ``experiments.train`` command that retrains it (and, with
    ``then:``, the second stage's ``then_train_args`` / ``then_train_command``, added when
    that stage starts), and provenance (commit, versions, seeds;
    :func:`experiments._provenance.provenance`);
  - ``train/`` -- the ``experiments.train`` run folder (``config.json``, ``checkpoints/``,
    ``eval/``, ``progress.json``, ``final_model.zip``, ...);
  - ``metrics.csv`` -- ``experiments.evaluate``'s per-episode metrics table of this policy on
    every listed scenario, plus the sweep columns ``trial, residual_scale, train_scenario,
    timesteps, env_kwargs``;
  - ``timeseries.csv`` -- errors and inputs on the first listed scenario;
  - ``done.json`` -- written atomically, last: the trial is finished.
* ``models/<trial_id>/`` -- the trained policy as ``experiments.train --publish`` ships it
  (``model.zip``, ``vecnormalize.pkl``, ``config.json``, ``learning_curve.csv``);
* ``metrics.csv`` -- every finished trial's rows in one tidy CSV, the schema of
  ``results/eval/metrics.csv``, so ``python -m experiments.tabulate --eval-dir <out>
  --models-dir <out>/models --out-dir <out>`` tabulates the sweep; ``abrupt_timeseries.csv``
  likewise; ``sweep.json`` -- the expanded trials and the run's provenance.

The ``controller`` column is ``<algo>-<resid|pure>`` (the names of the benchmark table), with a
suffix naming the axes that vary between the trials of that algorithm and kind, the seed
excepted (e.g. ``ppo-resid-lam0.1``): the table then has one row per configuration, with the
mean +- std over its seeds.

Resumption
----------
A trial whose ``done.json`` exists (with the same evaluation settings) is skipped untouched.
Otherwise: a finished training (``train/progress.json`` says ``finished``) is re-published and
only the evaluation is redone; a training with a checkpoint continues from it
(``TrainArgs(resume=True)``: model, ``VecNormalize`` statistics and SAC replay buffer); else the
trial starts afresh.  A killed sweep is therefore continued by running the same command again.

Backends
--------
``local`` (default): a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` context, no
server) with ``--max-parallel`` workers (default ``os.cpu_count() // num_cpus``).  A failed
trial is resubmitted up to ``max_retries`` times; the other trials go on either way.

``ray``: one Ray *task* per trial (``ray.remote(num_cpus=..., max_retries=...,
retry_exceptions=True)``), on ``ray.init(address=--address)`` or, without an address, on the
instance this process already started or a new local one; at most ``--max-parallel`` tasks are
in flight (0: as many as the cluster's CPUs allow).  Tasks, not Ray Tune: the sweep is a fixed
grid whose identity and resumability live in the trial folders (a rerun must skip finished
trials by their ``done.json`` and continue a killed training from its own checkpoint), with no
search, scheduler or early stopping; Tune's experiment state, trial naming and restore logic
would duplicate that and tie the results to Ray.  A retried task resumes from the trial's
checkpoint, since it runs the same :func:`run_trial`.  On a multi-node cluster the project must
be installed on every node and ``--out`` must be on a filesystem they share.  Ray is imported
only inside the Ray backend: nothing else needs it (``pip install -e ".[ray]"``).
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    read_csv,
    resolve_out,
    write_csv_atomic,
    write_text_atomic,
)

MODULE = "experiments.sweep"
BACKENDS = ("local", "ray")
AXIS_KEYS = ("algo", "residual", "residual_scale", "seed", "scenario", "timesteps", "env_kwargs",
             "then")
"""Grid keys of the sweep file that are not TrainArgs fields of the same name or meaning."""
TRAIN_KEYS = ("algo", "residual", "seed", "timesteps", "env_kwargs", "env_id", "n_envs",
              "hyperparams", "checkpoint_freq", "eval_freq")
"""TrainArgs fields a sweep file may set (under ``train:`` or as grid axes)."""
GRID_KEYS = tuple(dict.fromkeys(AXIS_KEYS + TRAIN_KEYS))
THEN_KEYS = ("hyperparams", "timesteps", "n_envs", "checkpoint_freq", "eval_freq")
"""Keys of a grid's ``then:`` mapping (the second training stage)."""
EVAL_KEYS = ("scenarios", "episodes", "first_seed")
"""EvalArgs fields a sweep file may set under ``evaluate:``."""
TOP_KEYS = ("name", "out", "train", "evaluate", "resources", "grid")
RESOURCE_KEYS = ("num_cpus", "max_retries")
SHORT = {"residual_scale": "lam", "scenario": "train=", "timesteps": "T"}
"""Short names of axes in the ``controller`` label suffix."""


@dataclass
class SweepArgs:
    """Arguments of ``python -m experiments.sweep`` (``CONFIG`` may be given positionally)."""

    config: str = "experiments/sweeps/benchmark.yaml"
    """The sweep file (YAML, schema in the module docstring)."""
    backend: str = "local"
    """``local`` (a process pool on this machine) or ``ray`` (Ray tasks)."""
    address: str = ""
    """Ray cluster address for ``ray.init``; empty: the instance this process started, else a
    new local one."""
    max_parallel: int = 0
    """Trials running at once; 0: local ``os.cpu_count() // num_cpus``, Ray: no limit beyond
    the cluster's resources."""
    out: str = ""
    """Output folder (relative to the repository root); empty: the file's ``out`` or
    ``runs/sweeps/<name>``."""
    num_cpus: float = 0.0
    """CPUs per trial; 0: the file's ``resources.num_cpus`` or 1."""
    max_retries: int = -1
    """Re-runs of a failed trial; -1: the file's ``resources.max_retries`` or 1."""
    trials: tuple[str, ...] = ()
    """Run only these trials (ids or name prefixes such as ``ppo-resid-s0``); empty: all."""
    dry_run: bool = False
    """Print the trials and their state, run nothing."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"SweepArgs.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.max_parallel < 0:
            raise ValueError(f"SweepArgs.max_parallel must be >= 0, got {self.max_parallel!r}")
        if not (math.isfinite(self.num_cpus) and self.num_cpus >= 0):
            raise ValueError(f"SweepArgs.num_cpus must be in [0, inf), got {self.num_cpus!r}")
        if self.max_retries < -1:
            raise ValueError(f"SweepArgs.max_retries must be >= -1, got {self.max_retries!r}")


# ---- the sweep file -------------------------------------------------------------------------
@dataclass(frozen=True)
class Trial:
    """One expanded grid point: what to train and how to evaluate it."""

    trial_id: str
    """``<algo>-<resid|pure>-s<seed>-<hash8>``: the trial's folder name."""
    config: dict[str, Any]
    """Canonical config: ``algo, residual, seed, timesteps, env_kwargs`` and the other TrainArgs
    fields set by the file (hashed into ``trial_id`` together with the hyperparameters)."""
    hyperparams: dict[str, Any]
    """The hyperparameter block the trial trains with (``experiments.train.load_hyperparams``)."""
    evaluate: dict[str, Any]
    """``scenarios, episodes, first_seed`` of the evaluation."""

    @property
    def kind(self) -> str:
        return "resid" if self.config["residual"] else "pure"

    @property
    def base(self) -> str:
        """``<algo>-<resid|pure>``: the controller name of the benchmark table."""
        return f"{self.config['algo']}-{self.kind}"

    def train_args(self, out: Path) -> Any:
        """The :class:`~experiments.train.TrainArgs` of this trial under the sweep folder ``out``."""
        from experiments.train import TrainArgs

        cfg = dict(self.config)
        cfg.pop("then", None)
        cfg["env_kwargs"] = json.dumps(cfg["env_kwargs"], sort_keys=True)
        return TrainArgs(**cfg, out_dir=str(out / self.trial_id), run_name="train",
                         publish=False, models_dir=str(out / "models"))

    def stage_run_dirs(self, out: Path) -> list[Path]:
        """The ``experiments.train`` run folders of the trial's stages (``train/``, ``then/``)."""
        tdir = out / self.trial_id
        return [tdir / "train"] + ([tdir / "then"] if self.config.get("then") else [])

    def then_args(self, out: Path) -> Any:
        """The second stage's TrainArgs: ``--trained-agent <trial>/stage1`` (the first stage as
        published there) with the ``then:`` fields replacing the first stage's."""
        import dataclasses as dc

        first = self.train_args(out)
        return dc.replace(first, **self.config["then"], run_name="then",
                          trained_agent=str(out / self.trial_id / "stage1"))


@dataclass(frozen=True)
class Sweep:
    """An expanded sweep file."""

    name: str
    out: str
    trials: tuple[Trial, ...]
    num_cpus: float
    max_retries: int
    source: str


def _as_axis(key: str, value: Any) -> list[Any]:
    if key == "then":
        if value is None:
            return [None]
        return [_check_keys("grid.then", value, THEN_KEYS)]
    if key == "env_kwargs":
        if value is None:
            return [{}]
        if isinstance(value, Mapping):
            return [dict(value)]
        if isinstance(value, list) and all(isinstance(v, Mapping) for v in value):
            return [dict(v) for v in value]
        raise ValueError(f"grid.env_kwargs must be a mapping or a list of mappings, got {value!r}")
    if isinstance(value, Mapping):
        raise ValueError(f"grid.{key} must be a scalar or a list of scalars, got {value!r}")
    return list(value) if isinstance(value, list) else [value]


def _check_keys(where: str, block: Any, allowed: Sequence[str]) -> dict[str, Any]:
    if block is None:
        return {}
    if not isinstance(block, Mapping):
        raise ValueError(f"{where} must be a mapping, got {block!r}")
    bad = sorted(set(block) - set(allowed))
    if bad:
        raise ValueError(f"{where} has unknown keys {bad}; allowed: {list(allowed)}")
    return dict(block)


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def _hyperparams(config: dict[str, Any]) -> dict[str, Any]:
    from experiments.train import TrainArgs, load_hyperparams

    kw = {k: config[k] for k in ("algo", "residual", "env_id", "hyperparams") if k in config}
    return load_hyperparams(TrainArgs(**kw))


def expand(spec: Mapping[str, Any], source: str = "<dict>") -> Sweep:
    """Expand a parsed sweep file (schema in the module docstring) into its trials.

    Raises
    ------
    ValueError
        For an unknown key, a bad value (every trial's :class:`~experiments.train.TrainArgs`
        is built, so its validation runs here), ``residual_scale`` outside ``(0, 1]``, an
        empty grid or an axis without values.
    """
    from experiments.evaluate import EvalArgs

    spec = _check_keys("sweep file", spec, TOP_KEYS)
    name = str(spec.get("name") or Path(source).stem)
    shared = _check_keys("train", spec.get("train"), TRAIN_KEYS)
    ev_defaults = EvalArgs()
    ev = {k: getattr(ev_defaults, k) for k in EVAL_KEYS}
    ev.update(_check_keys("evaluate", spec.get("evaluate"), EVAL_KEYS))
    ev["scenarios"] = [ev["scenarios"]] if isinstance(ev["scenarios"], str) else list(ev["scenarios"])
    EvalArgs(scenarios=tuple(ev["scenarios"]), episodes=int(ev["episodes"]),
             first_seed=int(ev["first_seed"]))  # validation
    if not ev["scenarios"]:
        raise ValueError("evaluate.scenarios must list at least one scenario, got []")
    import quadsmc_gym

    for sc in ev["scenarios"]:
        quadsmc_gym.get_scenario(sc)  # an unknown name raises here, not after training
    res = _check_keys("resources", spec.get("resources"), RESOURCE_KEYS)
    grid = spec.get("grid")
    blocks = [grid] if isinstance(grid, Mapping) else list(grid or [])
    if not blocks:
        raise ValueError("grid must be a mapping or a non-empty list of mappings, got "
                         f"{grid!r}")
    trials: dict[str, Trial] = {}
    for i, block in enumerate(blocks):
        block = _check_keys(f"grid[{i}]", block, GRID_KEYS)
        merged = {**shared, **block}
        keys = list(merged)
        axes = [_as_axis(k, merged[k]) for k in keys]
        for k, ax in zip(keys, axes, strict=True):
            if not ax:
                raise ValueError(f"grid[{i}].{k} is an empty list (an axis needs >= 1 value)")
        for values in itertools.product(*axes):
            point = dict(zip(keys, values, strict=True))
            trial = _make_trial(point, ev)
            trials.setdefault(trial.trial_id, trial)
    return Sweep(name=name, out=str(spec.get("out") or f"runs/sweeps/{name}"),
                 trials=tuple(trials.values()), num_cpus=float(res.get("num_cpus", 1)),
                 max_retries=int(res.get("max_retries", 1)), source=source)


def _make_trial(point: dict[str, Any], ev: dict[str, Any]) -> Trial:
    from experiments.train import TrainArgs

    point = copy.deepcopy(point)
    kwargs = dict(point.pop("env_kwargs", {}) or {})
    residual = bool(point.pop("residual", TrainArgs.residual))
    if "scenario" in point:
        kwargs["scenario"] = str(point.pop("scenario"))
    lam = point.pop("residual_scale", None)
    if lam is not None and residual:
        if not (isinstance(lam, (int, float)) and 0.0 < float(lam) <= 1.0):
            raise ValueError(f"grid.residual_scale must be in (0, 1], got {lam!r}")
        kwargs["residual_scale"] = float(lam)
    if not residual:
        kwargs.pop("residual_scale", None)  # the pure env has no residual
    config = {"algo": str(point.pop("algo", TrainArgs.algo)), "residual": residual,
              "seed": int(point.pop("seed", TrainArgs.seed)),
              "timesteps": int(float(point.pop("timesteps", TrainArgs.timesteps))),  # "7e5"
              "env_kwargs": kwargs}
    then = point.pop("then", None)
    config.update(point)
    TrainArgs(**{**config, "env_kwargs": json.dumps(kwargs)})  # validation
    hp = _hyperparams(config)
    if then:
        then = dict(then)
        if "timesteps" in then:
            then["timesteps"] = int(float(then["timesteps"]))
        TrainArgs(**{**config, **then, "env_kwargs": json.dumps(kwargs)})  # validation
        config["then"] = then
        hp = {"first": hp, "then": _hyperparams({**config, **then})}
    digest = hashlib.sha1(_canonical({"config": config, "hyperparams": hp}).encode()).hexdigest()
    kind = "resid" if residual else "pure"
    return Trial(trial_id=f"{config['algo']}-{kind}-s{config['seed']}-{digest[:8]}",
                 config=config, hyperparams=hp, evaluate=dict(ev))


def load(path: str | os.PathLike) -> Sweep:
    """Read and :func:`expand` a sweep file (relative paths: from the repository root)."""
    p = resolve_out(path)
    with open(p, encoding="utf-8") as fh:
        spec = yaml.safe_load(fh)
    return expand(spec or {}, source=str(p))


# ---- labels -----------------------------------------------------------------------------------
def _flat(trial: Trial) -> dict[str, str]:
    out = {k: _canonical(v) for k, v in trial.config.items()
           if k not in ("env_kwargs", "algo", "residual", "seed")}
    out.update({k: _canonical(v) for k, v in trial.config["env_kwargs"].items()})
    return out


def controller_labels(trials: Sequence[Trial]) -> dict[str, str]:
    """``trial_id -> controller`` name: ``<algo>-<resid|pure>`` plus ``-<axis><value>`` for
    every setting that differs between the trials of the same algorithm and kind (the seed
    excepted), so that each configuration is one row of the table."""
    groups: dict[str, list[Trial]] = {}
    for t in trials:
        groups.setdefault(t.base, []).append(t)
    labels = {}
    for base, group in groups.items():
        flats = [_flat(t) for t in group]
        keys = sorted({k for f in flats for k in f})
        varying = [k for k in keys if len({f.get(k, "null") for f in flats}) > 1]
        for t, f in zip(group, flats, strict=True):
            parts = []
            for k in varying:
                v = json.loads(f[k]) if k in f else None
                parts.append(f"{SHORT.get(k, k + '=')}{v}")
            labels[t.trial_id] = "-".join([base, *parts])
    return labels


# ---- one trial ----------------------------------------------------------------------------
def trial_state(out: Path, trial: Trial) -> str:
    """``done``, ``evaluate`` (trained, not evaluated), ``resume`` (has a checkpoint), ``new``."""
    tdir = out / trial.trial_id
    done = tdir / "done.json"
    if done.exists():
        try:
            if json.loads(done.read_text()).get("evaluate") == trial.evaluate:
                return "done"
        except json.JSONDecodeError:
            pass
    states = [_stage_state(run) for run in trial.stage_run_dirs(out)]
    if states[-1] == "finished":
        return "evaluate"
    return "new" if set(states) == {"new"} else "resume"


def _stage_state(run: Path) -> str:
    """``finished``, ``resume`` (has a checkpoint) or ``new`` for one run folder."""
    prog = run / "progress.json"
    if prog.exists():
        try:
            if json.loads(prog.read_text()).get("finished"):
                return "finished"
        except json.JSONDecodeError:
            pass
    ckpt = run / "checkpoints"
    if (ckpt / "latest.json").exists() or any(ckpt.glob("rl_model_*_steps.zip")):
        return "resume"
    return "new"


def _write_trial_json(out: Path, trial: Trial, args: Any, command: str) -> None:
    path = out / trial.trial_id / "trial.json"
    record = {"trial_id": trial.trial_id, "config": trial.config, "seed": trial.config["seed"],
              "evaluate": trial.evaluate, "hyperparams": trial.hyperparams,
              "train_args": dataclasses.asdict(args),
              "train_command": command_line("experiments.train", args),
              "provenance": provenance(command, [trial.config["seed"]])}
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("config") != json.loads(_canonical(trial.config)):
            raise RuntimeError(f"{path} describes another config (hash collision?): "
                               f"{old.get('config')} != {trial.config}")
        if old.get("evaluate") == trial.evaluate:
            return  # keep the original record (and its provenance)
        record["provenance_first"] = old.get("provenance")
    write_text_atomic(path, json.dumps(record, indent=2, default=str) + "\n")


def _record_then_stage(out: Path, trial: Trial, then: Any) -> None:
    """Add the second stage's TrainArgs and command to ``trial.json`` (known only once the
    first stage is published: ``--trained-agent`` checks its folder)."""
    path = out / trial.trial_id / "trial.json"
    record = json.loads(path.read_text())
    if "then_train_command" not in record:
        record["then_train_args"] = dataclasses.asdict(then)
        record["then_train_command"] = command_line("experiments.train", then)
        write_text_atomic(path, json.dumps(record, indent=2, default=str) + "\n")


def run_trial(trial: Trial, out: str, command: str = "") -> dict[str, Any]:
    """Train (or resume) and evaluate one trial in ``out/<trial_id>/``; return its ``done.json``.

    Safe to call again after any interruption: a finished trial is returned as is, a finished
    training is only evaluated, a checkpointed one resumes (module docstring, "Resumption").
    Runs in a worker process (local pool or Ray task); imports torch / SB3 there.
    """
    from experiments import evaluate, train
    from quadsmc_gym._layout import AXES, INPUT_NAMES

    root = resolve_out(out)
    tdir = root / trial.trial_id
    state = trial_state(root, trial)
    if state == "done":
        return dict(json.loads((tdir / "done.json").read_text()), skipped=True)
    t0 = time.perf_counter()
    args = trial.train_args(root)
    _write_trial_json(root, trial, args, command or f"python -m {MODULE}")
    if state in ("new", "resume"):
        first = _stage_state(args.run_dir)
        if first != "finished":
            train.main(dataclasses.replace(args, resume=first == "resume"))
        if trial.config.get("then"):
            run_dir = args.run_dir
            train.publish(dataclasses.replace(args, models_dir=str(tdir), run_name="stage1"),
                          run_dir, json.loads((run_dir / "config.json").read_text()),
                          json.loads((run_dir / "progress.json").read_text()))
            then = trial.then_args(root)
            _record_then_stage(root, trial, then)
            train.main(dataclasses.replace(then, resume=_stage_state(then.run_dir) == "resume"))
    if trial.config.get("then"):
        args = trial.then_args(root)
    run_dir = args.run_dir
    config = json.loads((run_dir / "config.json").read_text())
    progress = json.loads((run_dir / "progress.json").read_text())
    dest = train.publish(dataclasses.replace(args, run_name=trial.trial_id), run_dir, config,
                         progress)
    progress = json.loads((dest / "config.json").read_text())["training"]  # with the totals
    t_train = time.perf_counter() - t0

    (entry,) = [e for e in evaluate.learned_entries(root / "models") if e.run == trial.trial_id]
    ev = evaluate.EvalArgs(scenarios=tuple(trial.evaluate["scenarios"]),
                           episodes=int(trial.evaluate["episodes"]),
                           first_seed=int(trial.evaluate["first_seed"]), controllers=("learned",))
    tables, series, seeds = [], None, {trial.config["seed"]}
    kw = trial.config["env_kwargs"]
    for sc in ev.scenarios:
        sc_seeds = evaluate.scenario_seeds(sc, ev)
        seeds.update(sc_seeds)
        table, ts = evaluate.evaluate_entry(entry, sc, sc_seeds)
        table["trial"] = trial.trial_id
        table["residual_scale"] = (kw.get("residual_scale", _default_residual_scale())
                                   if trial.config["residual"] else math.nan)
        table["train_scenario"] = kw.get("scenario", "paper-abrupt")
        table["timesteps"] = int(progress.get("total_timesteps", trial.config["timesteps"]))
        table["env_kwargs"] = _canonical(kw)
        tables.append(table)
        if series is None:  # the first scenario, as experiments.evaluate keeps it
            keep = ["t", *[f"e_{a}" for a in AXES], *INPUT_NAMES, "status"]
            series = ts[keep].copy()
            series.insert(0, "train_seed", entry.train_seed)
            series.insert(0, "controller", entry.name)
            series.insert(0, "trial", trial.trial_id)
    import pandas as pd

    prov = provenance(command or f"python -m {MODULE}", sorted(seeds))
    metrics = pd.concat(tables, ignore_index=True)
    write_csv_atomic(metrics, tdir / "metrics.csv", prov,
                     notes={"trial": trial.trial_id, "control_rate_hz": 100,
                            "rows": "one per (scenario, episode); experiments.evaluate schema "
                                    "plus trial, residual_scale, train_scenario, timesteps, "
                                    "env_kwargs"})
    write_csv_atomic(series, tdir / "timeseries.csv", prov,
                     notes={"trial": trial.trial_id, "scenario": ev.scenarios[0]})
    done = {"trial_id": trial.trial_id, "evaluate": trial.evaluate, "state_at_start": state,
            "num_timesteps": int(progress.get("total_timesteps", 0)),
            "train_wall_time_s": float(progress.get("total_wall_time_s", math.nan)),
            "resumes": progress.get("resumes", []),
            "trial_wall_time_s": time.perf_counter() - t0, "train_and_publish_s": t_train,
            "rows": len(metrics), "commit": prov["commit"], "time_utc": prov["time_utc"]}
    write_text_atomic(tdir / "done.json", json.dumps(done, indent=2) + "\n")
    return dict(done, skipped=False)


def _default_residual_scale() -> float:
    """``lambda`` of ``QuadSMC-Residual-v0`` when the env kwargs do not set it."""
    import inspect

    from quadsmc_gym.wrappers import make_residual_env

    return float(inspect.signature(make_residual_env).parameters["residual_scale"].default)


# ---- backends -------------------------------------------------------------------------------
def _run_local(trials: Sequence[Trial], out: str, command: str, max_parallel: int,
               max_retries: int) -> dict[str, dict[str, Any] | BaseException]:
    results: dict[str, dict[str, Any] | BaseException] = {}
    attempts = dict.fromkeys((t.trial_id for t in trials), 0)
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=max_parallel, mp_context=ctx) as pool:
        futures = {pool.submit(run_trial, t, out, command): t for t in trials}
        while futures:
            finished, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                trial = futures.pop(fut)
                exc = fut.exception()
                if exc is None:
                    results[trial.trial_id] = fut.result()
                    _log(trial.trial_id, results[trial.trial_id])
                elif attempts[trial.trial_id] < max_retries and not isinstance(
                        exc, BrokenProcessPool):
                    attempts[trial.trial_id] += 1
                    print(f"{trial.trial_id}: failed ({exc!r}); retry "
                          f"{attempts[trial.trial_id]}/{max_retries}", flush=True)
                    futures[pool.submit(run_trial, trial, out, command)] = trial
                else:
                    results[trial.trial_id] = exc
                    print(f"{trial.trial_id}: FAILED ({exc!r})", flush=True)
    return results


def _run_ray(trials: Sequence[Trial], out: str, command: str, max_parallel: int,
             max_retries: int, num_cpus: float, address: str) -> dict[str, dict[str, Any] | BaseException]:
    import ray  # optional dependency: only this backend needs it

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:  # a local instance over this machine's cores
            ray.init(include_dashboard=False)
        started = True
    try:
        task = ray.remote(num_cpus=num_cpus, max_retries=max_retries,
                          retry_exceptions=True)(run_trial)
        pending = list(trials)
        inflight: dict[Any, Trial] = {}
        results: dict[str, dict[str, Any] | BaseException] = {}
        limit = max_parallel or len(trials)
        while pending or inflight:
            while pending and len(inflight) < limit:
                t = pending.pop(0)
                inflight[task.remote(t, out, command)] = t
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                t = inflight.pop(ref)
                try:
                    results[t.trial_id] = ray.get(ref)
                    _log(t.trial_id, results[t.trial_id])
                except Exception as exc:  # noqa: BLE001  (reported, the others go on)
                    results[t.trial_id] = exc
                    print(f"{t.trial_id}: FAILED ({exc!r})", flush=True)
        return results
    finally:
        if started:
            ray.shutdown()


def _log(trial_id: str, done: dict[str, Any]) -> None:
    if done.get("skipped"):
        print(f"{trial_id}: already done", flush=True)
    else:
        print(f"{trial_id}: done ({done['state_at_start']}, {done['num_timesteps']} steps, "
              f"{done['trial_wall_time_s']:.0f} s)", flush=True)


# ---- gathering ----------------------------------------------------------------------------------
def gather(sweep: Sweep, out: str | os.PathLike, command: str = "") -> Any:
    """Concatenate the finished trials' ``metrics.csv`` into ``<out>/metrics.csv`` (and their
    time series into ``<out>/abrupt_timeseries.csv``) with the ``controller`` labels of
    :func:`controller_labels`; return the table (``None`` if no trial is finished)."""
    import pandas as pd

    root = resolve_out(out)
    labels = controller_labels(sweep.trials)
    tables, series, seeds = [], [], set()
    for t in sweep.trials:
        if trial_state(root, t) != "done":
            continue
        m = read_csv(root / t.trial_id / "metrics.csv")
        m["controller"] = labels[t.trial_id]
        tables.append(m)
        seeds.update(int(s) for s in m["seed"].unique())
        seeds.add(int(t.config["seed"]))
        ts_path = root / t.trial_id / "timeseries.csv"
        if ts_path.exists():
            ts = read_csv(ts_path)
            ts["controller"] = labels[t.trial_id]
            series.append(ts.drop(columns="trial"))
    if not tables:
        return None
    table = pd.concat(tables, ignore_index=True)
    prov = provenance(command or f"python -m {MODULE}", sorted(seeds))
    n_done = len(tables)
    notes = {"sweep": sweep.name, "trials_done": f"{n_done}/{len(sweep.trials)}",
             "control_rate_hz": 100,
             "rows": "one per (trial, scenario, episode); experiments.evaluate's metrics.csv "
                     "schema plus trial, residual_scale, train_scenario, timesteps, env_kwargs",
             "definitions": "baselines.metrics (DESIGN.md section 9)"}
    write_csv_atomic(table, root / "metrics.csv", prov, notes=notes)
    if series:
        first = sweep.trials[0].evaluate["scenarios"][0]
        write_csv_atomic(pd.concat(series, ignore_index=True), root / "abrupt_timeseries.csv",
                         prov, notes={"scenario": first,
                                      "rows": "one per (trial, control step)"})
    return table


# ---- main ------------------------------------------------------------------------------------
def _select(trials: Sequence[Trial], names: Sequence[str]) -> list[Trial]:
    if not names:
        return list(trials)
    picked = [t for t in trials if any(t.trial_id.startswith(n) for n in names)]
    if not picked:
        raise ValueError(f"SweepArgs.trials {list(names)} match no trial of the sweep "
                         f"(trials: {[t.trial_id for t in trials]})")
    return picked


def main(args: SweepArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Run (or continue) a sweep; returns ``{"out", "trials", "failed", "table"}``.

    Raises
    ------
    RuntimeError
        After gathering the finished trials, if any trial failed (after its retries).
    """
    if not isinstance(args, SweepArgs):
        args = parse(args)
    sweep = load(args.config)
    out = resolve_out(args.out or sweep.out)
    num_cpus = args.num_cpus or sweep.num_cpus
    max_retries = sweep.max_retries if args.max_retries < 0 else args.max_retries
    command = command_line(MODULE, args)
    todo = _select(sweep.trials, args.trials)
    states = {t.trial_id: trial_state(out, t) for t in todo}
    print(f"sweep {sweep.name}: {len(sweep.trials)} trials in {out} "
          f"({sum(s == 'done' for s in states.values())} done); backend {args.backend}",
          flush=True)
    if args.dry_run:
        for t in todo:
            print(f"  {states[t.trial_id]:8s} {t.trial_id}  {_canonical(t.config)}")
        return {"out": out, "trials": [t.trial_id for t in todo], "failed": [], "table": None,
                "states": states}
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "sweep.json", json.dumps({
        "name": sweep.name, "source": sweep.source, "backend": args.backend,
        "trials": {t.trial_id: t.config for t in sweep.trials},
        "evaluate": sweep.trials[0].evaluate, "provenance": provenance(
            command, sorted({t.config["seed"] for t in sweep.trials}))},
        indent=2, default=str) + "\n")
    pending = [t for t in todo if states[t.trial_id] != "done"]
    results: dict[str, Any] = {}
    if pending:
        if args.backend == "local":
            per = max(1, math.ceil(num_cpus))
            k = args.max_parallel or max(1, (os.cpu_count() or 1) // per)
            results = _run_local(pending, str(out), command, min(k, len(pending)), max_retries)
        else:
            results = _run_ray(pending, str(out), command, args.max_parallel, max_retries,
                               num_cpus, args.address)
    failed = sorted(tid for tid, r in results.items() if isinstance(r, BaseException))
    table = gather(sweep, out, command)
    if failed:
        raise RuntimeError(f"{len(failed)} trial(s) failed: {failed} (rerun the same command "
                           "to retry them; finished trials are kept)")
    return {"out": out, "trials": [t.trial_id for t in todo], "failed": failed, "table": table,
            "states": states}


def parse(argv: Sequence[str] | None) -> SweepArgs:
    """Command line -> :class:`SweepArgs`; a first argument not starting with ``-`` is
    ``--config``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):
        argv = ["--config", argv[0], *argv[1:]]
    return parse_dataclass_args(SweepArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


if __name__ == "__main__":
    # through the imported module, so that worker processes and Ray tasks pickle
    # ``experiments.sweep.run_trial`` by reference, not ``__main__.run_trial``
    from experiments import sweep as _sweep

    _sweep.main(_sweep.parse(sys.argv[1:]))
