"""Grids of training + evaluation trials, run locally or on Ray: ``python -m experiments.sweep``.

Examples (relative paths -- the sweep file, ``--out``, the file's ``out:`` -- are taken from the
working directory)::

    python -m experiments.sweep experiments/sweeps/benchmark.yaml               # local, all cores
    python -m experiments.sweep experiments/sweeps/benchmark.yaml --dry-run     # list the trials
    python -m experiments.sweep my.yaml --max-parallel 1 --out runs/sweeps/try1
    python -m experiments.sweep my.yaml --backend ray                           # local Ray instance
    python -m experiments.sweep my.yaml --backend ray --address ray://head:10001 --num-cpus 2

A *trial* is one ``experiments.train`` run (:func:`experiments._training.train` with a
:class:`~experiments._training.TrainArgs`) followed by the evaluation of the trained policy on the
listed scenarios through ``experiments.evaluate``'s one code path
(:func:`baselines.load_policy`, :func:`baselines.evaluate`).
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

  - ``trial.json`` -- the trial's config, its :class:`~experiments._training.TrainArgs`, the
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
``local`` (default): one worker process per trial attempt (``multiprocessing``, ``spawn``
context, no server), at most ``--max-parallel`` at once (default ``os.cpu_count() // num_cpus``).
A failed trial is started again up to ``max_retries`` times (it resumes from its checkpoint);
the other trials go on either way.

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

Stopping a sweep, and two sweeps on one folder
----------------------------------------------
* ``SIGINT`` (Ctrl-C), ``SIGTERM`` or ``SIGHUP``: the sweep terminates its running trials
  (local: ``SIGTERM``, then ``SIGKILL`` after 10 s; Ray: ``ray.cancel(force=True)`` and, for an
  instance it started, ``ray.shutdown()``), prints which trials it stopped and exits with
  ``128 + signal`` (130 for Ctrl-C, 143 for ``SIGTERM``).  Local workers ignore ``SIGINT``
  themselves: a Ctrl-C reaching the whole process group is handled by the sweep.
* ``SIGKILL`` (or any death without cleanup): each local worker dies with the sweep (Linux:
  ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; elsewhere a thread that polls ``os.getppid()``).  With
  Ray, the driver's death ends its tasks' workers; for a local instance the sweep started, a
  small watcher process also ends the Ray processes that would outlive it (Linux).
* Every trial folder has a lock, ``<trial_id>/trial.lock`` (``fcntl.flock``), held by the
  process that trains the trial for the trial's whole life and released by the kernel when
  that process ends, however it ends.  A second sweep on the same folder leaves a locked trial
  alone and reports it as *running elsewhere* (with the holder's pid and host, recorded in the
  lock file), not as failed; run it again once that trial is finished to gather it.  The lock
  file stays after the trial; it is not a sign that anything is running (only a held lock is).
  On a shared filesystem the lock needs working ``flock`` (NFSv4 on Linux emulates it).

A rerun after any of these resumes exactly the unfinished trials ("Resumption").  A failed
trial is reported with its parameters (``FAILED <trial_id> (algo=... residual=... seed=...
...)``, and :func:`main`'s summary maps it to :func:`trial_params` and its error).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.runfiles import RunFileError, read_json, read_yaml, require_keys
from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    read_csv,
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
DEFAULT_CONFIG = Path(__file__).resolve().parent / "sweeps" / "benchmark.yaml"
"""The sweep file run when none is given."""
LOCK_NAME = "trial.lock"
"""The per-trial lock file (``<out>/<trial_id>/trial.lock``)."""


@dataclass
class SweepArgs:
    """Arguments of ``python -m experiments.sweep`` (``CONFIG`` may be given positionally)."""

    config: str = ""
    """The sweep file (YAML, schema in the module docstring; a relative path is taken from the
    working directory); empty: the shipped ``experiments/sweeps/benchmark.yaml``."""
    backend: str = "local"
    """``local`` (a process pool on this machine) or ``ray`` (Ray tasks)."""
    address: str = ""
    """Ray cluster address for ``ray.init``; empty: the instance this process started, else a
    new local one."""
    max_parallel: int = 0
    """Trials running at once; 0: local ``os.cpu_count() // num_cpus``, Ray: no limit beyond
    the cluster's resources."""
    out: str = ""
    """Output folder (a relative path is taken from the working directory); empty: the file's
    ``out`` or ``runs/sweeps/<name>``, also from the working directory."""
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
    """The hyperparameter block the trial trains with (``experiments._training.load_hyperparams``)."""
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
        """The :class:`~experiments._training.TrainArgs` of this trial under the sweep folder ``out``."""
        from experiments._training import TrainArgs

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
    from experiments._training import TrainArgs, load_hyperparams

    kw = {k: config[k] for k in ("algo", "residual", "env_id", "hyperparams") if k in config}
    return load_hyperparams(TrainArgs(**kw))


def expand(spec: Mapping[str, Any], source: str = "<dict>") -> Sweep:
    """Expand a parsed sweep file (schema in the module docstring) into its trials.

    Raises
    ------
    ValueError
        For an unknown key, a bad value (every trial's :class:`~experiments._training.TrainArgs`
        is built, so its validation runs here), ``residual_scale`` outside ``(0, 1]``, an
        empty grid or an axis without values.
    """
    from baselines.evaluation import BENCHMARK_SCENARIOS, EPISODES, FIRST_SEED

    spec = _check_keys("sweep file", spec, TOP_KEYS)
    name = str(spec.get("name") or Path(source).stem)
    shared = _check_keys("train", spec.get("train"), TRAIN_KEYS)
    ev = {"scenarios": BENCHMARK_SCENARIOS, "episodes": EPISODES, "first_seed": FIRST_SEED}
    ev.update(_check_keys("evaluate", spec.get("evaluate"), EVAL_KEYS))
    ev["scenarios"] = [ev["scenarios"]] if isinstance(ev["scenarios"], str) else list(ev["scenarios"])
    for key, low in (("episodes", 1), ("first_seed", 0)):
        value = ev[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"evaluate.{key} must be an integer >= {low}, got {value!r}")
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
    from experiments._training import TrainArgs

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


def resolve_path(path: str | os.PathLike) -> Path:
    """``path`` as an absolute path: ``~`` expanded, a relative path taken from the working
    directory (never from the repository)."""
    return Path(path).expanduser().resolve()


def load(path: str | os.PathLike = "") -> Sweep:
    """Read and :func:`expand` a sweep file (a relative path: from the working directory;
    empty: the shipped ``experiments/sweeps/benchmark.yaml``).

    Raises
    ------
    RunFileError
        (a ``ValueError``) naming the file, if it is missing, is not valid YAML, or does not
        expand (unknown key, bad value, unknown scenario, ...: the message says which field).
    """
    p = resolve_path(path) if str(path) else DEFAULT_CONFIG
    spec = read_yaml(p, what="sweep file")
    if spec is not None and not isinstance(spec, Mapping):
        raise RunFileError(p, f"sweep file must be a YAML mapping (name, out, train, evaluate, "
                              f"resources, grid), got {type(spec).__name__}")
    try:
        return expand(spec or {}, source=str(p))
    except RunFileError:
        raise
    except KeyError as exc:  # an unknown scenario or hyperparameter block
        raise RunFileError(p, str(exc.args[0] if exc.args else exc)) from exc
    except (ValueError, TypeError) as exc:
        raise RunFileError(p, str(exc)) from exc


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
    """``done``, ``evaluate`` (trained, not evaluated), ``resume`` (has a checkpoint), ``new``.

    Raises
    ------
    RunFileError
        If the trial's ``done.json`` or a stage's ``progress.json`` exists but is corrupt (the
        message names the file; delete it to redo that part of the trial).
    """
    tdir = Path(out) / trial.trial_id
    done = tdir / "done.json"
    if done.exists() and _read_done(done).get("evaluate") == trial.evaluate:
        return "done"
    states = [_stage_state(run) for run in trial.stage_run_dirs(Path(out))]
    if states[-1] == "finished":
        return "evaluate"
    return "new" if set(states) == {"new"} else "resume"


def _read_done(path: Path) -> dict[str, Any]:
    try:
        return dict(read_json(path, required=("trial_id", "evaluate"), what="trial done.json"))
    except RunFileError as exc:
        raise RunFileError(path, f"{exc.problem}; delete it to redo the trial's evaluation") \
            from None


def _stage_state(run: Path) -> str:
    """``finished``, ``resume`` (has a checkpoint) or ``new`` for one run folder."""
    prog = run / "progress.json"
    if prog.exists():
        try:
            data = read_json(prog, what="training progress.json")
        except RunFileError as exc:
            raise RunFileError(prog, f"{exc.problem}; delete it (the run then resumes from its "
                                     "latest checkpoint)") from None
        require_keys(prog, data, ())
        if data.get("finished"):
            return "finished"
    ckpt = run / "checkpoints"
    if (ckpt / "latest.json").exists() or any(ckpt.glob("rl_model_*_steps.zip")):
        return "resume"
    return "new"


def trial_params(trial: Trial) -> dict[str, Any]:
    """What a trial trains, flat: ``algo, residual, seed, timesteps``, then its env kwargs
    (``scenario``, ``residual_scale``, ...), then the other TrainArgs fields it sets."""
    c = trial.config
    params: dict[str, Any] = {k: c[k] for k in ("algo", "residual", "seed", "timesteps")}
    params.update(c["env_kwargs"])
    params.update({k: v for k, v in c.items() if k not in params and k != "env_kwargs"})
    return params


def describe(trial: Trial) -> str:
    """``<trial_id> (algo=ppo residual=True seed=0 ...)``: a trial named by its parameters."""
    return f"{trial.trial_id} ({' '.join(f'{k}={_short(v)}' for k, v in trial_params(trial).items())})"


def _short(value: Any) -> str:
    return value if isinstance(value, str) else _canonical(value)


# ---- the per-trial lock -------------------------------------------------------------------------
try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover  (Windows)
    fcntl = None  # type: ignore[assignment]


class TrialLock:
    """An exclusive lock on a trial folder (``<trial>/trial.lock``), held by the process that
    trains the trial for the trial's whole life.

    An OS lock (``fcntl.flock``; ``msvcrt.locking`` on Windows) on an open file: the kernel
    releases it when its holder exits, however it exits (``SIGKILL`` included), so a killed
    sweep never leaves a stale lock.  While held, the file holds the holder's ``pid``, host and
    start time (JSON), for the messages of the processes it keeps out.
    """

    def __init__(self, tdir: str | os.PathLike) -> None:
        self.path = Path(tdir) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> bool:
        """Take the lock without waiting; ``False`` if another process holds it."""
        if self._fd is not None:
            raise RuntimeError(f"{self.path}: lock already held by this object")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            else:  # pragma: no cover
                import msvcrt

                msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except BlockingIOError:  # held by another process
            os.close(fd)
            return False
        except OSError as exc:
            os.close(fd)
            if fcntl is None:  # pragma: no cover  (msvcrt: EACCES when held)
                return False
            raise RunFileError(self.path, f"cannot lock the trial folder ({exc})") from exc
        self._fd = fd
        return True

    def write_holder(self, **extra: Any) -> None:
        """Record this process (``pid``, ``host``, ``parent_pid``, ``started_utc``) in the file."""
        if self._fd is None:
            raise RuntimeError(f"{self.path}: write_holder() without the lock")
        info = {"pid": os.getpid(), "host": socket.gethostname(), "parent_pid": os.getppid(),
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **extra}
        data = (json.dumps(info) + "\n").encode()
        os.ftruncate(self._fd, 0)
        os.lseek(self._fd, 0, os.SEEK_SET)
        os.write(self._fd, data)

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the file drops the lock

    def holder(self) -> dict[str, Any]:
        """The holder record written by :meth:`write_holder` (``{}`` if none or unreadable)."""
        try:
            data = json.loads(self.path.read_text(encoding="utf-8") or "{}")
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def __enter__(self) -> TrialLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def lock_holder(out: str | os.PathLike, trial: Trial) -> dict[str, Any] | None:
    """``None`` if no process holds ``trial``'s lock under ``out``, else the holder's record
    (``pid``, ``host``, ...; possibly ``{}``).  A snapshot: the trial may start or end just
    after; :func:`run_trial` takes the lock itself."""
    tdir = Path(out) / trial.trial_id
    if not (tdir / LOCK_NAME).exists():
        return None
    lock = TrialLock(tdir)
    if lock.acquire():
        lock.release()
        return None
    return lock.holder()


def _running_elsewhere(trial: Trial, holder: dict[str, Any]) -> dict[str, Any]:
    return {"trial_id": trial.trial_id, "running_elsewhere": True, "holder": holder,
            "skipped": True}


def _write_trial_json(out: Path, trial: Trial, args: Any, command: str) -> None:
    path = out / trial.trial_id / "trial.json"
    record = {"trial_id": trial.trial_id, "config": trial.config, "seed": trial.config["seed"],
              "evaluate": trial.evaluate, "hyperparams": trial.hyperparams,
              "train_args": dataclasses.asdict(args),
              "train_command": command_line("experiments.train", args),
              "provenance": provenance(command, [trial.config["seed"]])}
    if path.exists():
        old = read_json(path, required=("config",), what="trial.json")
        if old.get("config") != json.loads(_canonical(trial.config)):
            raise RunFileError(path, f"describes another config (hash collision?): "
                                     f"{old.get('config')} != {trial.config}")
        if old.get("evaluate") == trial.evaluate:
            return  # keep the original record (and its provenance)
        record["provenance_first"] = old.get("provenance")
    write_text_atomic(path, json.dumps(record, indent=2, default=str) + "\n")


def _record_then_stage(out: Path, trial: Trial, then: Any) -> None:
    """Add the second stage's TrainArgs and command to ``trial.json`` (known only once the
    first stage is published: ``--trained-agent`` checks its folder)."""
    path = out / trial.trial_id / "trial.json"
    record = dict(read_json(path, required=("config",), what="trial.json"))
    if "then_train_command" not in record:
        record["then_train_args"] = dataclasses.asdict(then)
        record["then_train_command"] = command_line("experiments.train", then)
        write_text_atomic(path, json.dumps(record, indent=2, default=str) + "\n")


def run_trial(trial: Trial, out: str, command: str = "") -> dict[str, Any]:
    """Train (or resume) and evaluate one trial in ``out/<trial_id>/``; return its ``done.json``.

    Safe to call again after any interruption: a finished trial is returned as is, a finished
    training is only evaluated, a checkpointed one resumes (module docstring, "Resumption").
    The trial folder's :class:`TrialLock` is held throughout; if another process holds it, the
    trial is left alone and ``{"trial_id", "running_elsewhere": True, "holder", "skipped"}`` is
    returned.  Runs in a worker process (local pool or Ray task); imports torch / SB3 there.
    """
    root = resolve_path(out)
    tdir = root / trial.trial_id
    lock = TrialLock(tdir)
    if not lock.acquire():
        return _running_elsewhere(trial, lock.holder())
    with lock:
        state = trial_state(root, trial)
        if state == "done":
            return dict(_read_done(tdir / "done.json"), skipped=True)
        lock.write_holder(trial_id=trial.trial_id)
        return _train_and_evaluate(trial, root, state, command)


def _train_and_evaluate(trial: Trial, root: Path, state: str, command: str) -> dict[str, Any]:
    from baselines.evaluation import episode_seeds, evaluate, load_policy
    from experiments import _training as training
    from quadsmc_gym.layout import AXES, INPUT_NAMES

    tdir = root / trial.trial_id
    t0 = time.perf_counter()
    args = trial.train_args(root)
    _write_trial_json(root, trial, args, command or f"python -m {MODULE}")
    if state in ("new", "resume"):
        first = _stage_state(args.run_dir)
        if first != "finished":
            training.train(dataclasses.replace(args, resume=first == "resume"))
        if trial.config.get("then"):
            run_dir = args.run_dir
            training.publish(dataclasses.replace(args, models_dir=str(tdir), run_name="stage1"),
                          run_dir, read_json(run_dir / "config.json", what="config.json"),
                          read_json(run_dir / "progress.json", what="progress.json"))
            then = trial.then_args(root)
            _record_then_stage(root, trial, then)
            training.train(dataclasses.replace(then, resume=_stage_state(then.run_dir) == "resume"))
    if trial.config.get("then"):
        args = trial.then_args(root)
    run_dir = args.run_dir
    config = read_json(run_dir / "config.json", what="config.json")
    progress = read_json(run_dir / "progress.json", what="progress.json")
    dest = training.publish(dataclasses.replace(args, run_name=trial.trial_id), run_dir, config,
                         progress)
    progress = read_json(dest / "config.json", required=("training",),
                         what="published config.json")["training"]  # with the totals
    t_train = time.perf_counter() - t0

    policy = load_policy(dest)
    tables, series, seeds = [], None, {trial.config["seed"]}
    kw = trial.config["env_kwargs"]
    for sc in trial.evaluate["scenarios"]:
        sc_seeds = episode_seeds(sc, int(trial.evaluate["episodes"]),
                                 int(trial.evaluate["first_seed"]))
        seeds.update(sc_seeds)
        table, ts = evaluate(policy, sc, sc_seeds, name=policy.name, timeseries=True)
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
            series.insert(0, "train_seed", policy.train_seed)
            series.insert(0, "controller", policy.name)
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
                     notes={"trial": trial.trial_id, "scenario": trial.evaluate["scenarios"][0]})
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


# ---- stopping cleanly --------------------------------------------------------------------------
class SweepInterrupted(BaseException):
    """The sweep was stopped by a signal (``SIGINT``, ``SIGTERM``, ``SIGHUP``); its running
    trials were stopped first (``stopped``: their ids).  ``exit_code`` is ``128 + signum``, the
    shell convention, with which ``python -m experiments.sweep`` exits."""

    def __init__(self, signum: int, stopped: Sequence[str] = ()) -> None:
        self.signum = int(signum)
        self.stopped = list(stopped)
        self.exit_code = 128 + self.signum
        super().__init__(f"sweep interrupted by {signal.Signals(self.signum).name}")


class SweepFailed(RuntimeError):
    """Some trials failed (after their retries); ``summary`` is what :func:`main` would have
    returned (``failures`` maps each failed trial id to its parameters and error)."""

    def __init__(self, message: str, summary: dict[str, Any]) -> None:
        super().__init__(message)
        self.summary = summary


STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, n))
"""Signals on which a running sweep stops its workers and exits (non-zero)."""
PR_SET_PDEATHSIG = 1
"""``prctl`` option (``<linux/prctl.h>``): the signal a process gets when its parent dies."""


class _StopRequest:
    """Set by the signal handlers of :func:`_stop_on_signals`; the backends' loops check it
    after every wait (at most 1 s) and raise :class:`SweepInterrupted`.  (The handlers do not
    raise themselves: an exception raised inside a C call, such as ``ray.wait``, would not come
    out intact.)"""

    signum: int | None = None

    def check(self) -> None:
        if self.signum is not None:
            raise SweepInterrupted(self.signum)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[_StopRequest]:
    """Within the block, :data:`STOP_SIGNALS` set the yielded :class:`_StopRequest` (main
    thread only: elsewhere Python cannot install handlers, and the request is never set)."""
    request = _StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handler(signum: int, frame: Any) -> None:
        for s in STOP_SIGNALS:  # the cleanup that follows is not interrupted again
            signal.signal(s, signal.SIG_IGN)
        request.signum = signum

    old = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield request
    finally:
        for s, h in old.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)


def _die_with_parent(parent_pid: int) -> str:
    """Make this (worker) process die when its parent, the sweep, dies -- ``SIGKILL``
    included, where no handler of the sweep runs.

    On Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills this process when the
    parent *thread* that started it exits (the local backend starts its workers from the
    thread that waits for them).  Elsewhere (or if ``prctl`` is unavailable) a daemon thread
    polls :func:`os.getppid`.  Either way, if the parent is already gone (the process was
    re-parented), exit at once.  Returns ``"pdeathsig"`` or ``"watchdog"``.
    """
    how = "watchdog"
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import ctypes.util

            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0:
                how = "pdeathsig"
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    if how == "watchdog":
        _watch_parent(parent_pid)
    return how


def _watch_parent(parent_pid: int, interval: float = 1.0) -> threading.Thread:
    """Start a daemon thread that ends this process (``os._exit``) once its parent is no longer
    ``parent_pid``."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(interval)
        os._exit(1)

    thread = threading.Thread(target=watch, name="sweep-parent-watchdog", daemon=True)
    thread.start()
    return thread


def _worker_main(trial: Trial, out: str, command: str, parent_pid: int, conn: Any) -> None:
    """Entry point of a local worker process: one :func:`run_trial`, its result sent back."""
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the sweep stops its workers itself
    try:
        msg: tuple[Any, ...] = ("ok", run_trial(trial, out, command))
    except BaseException as exc:  # noqa: BLE001  (reported to the sweep, which goes on)
        tb = traceback.format_exc()
        sys.stderr.write(f"{trial.trial_id}: worker {os.getpid()} failed:\n{tb}")
        sys.stderr.flush()
        import pickle

        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:  # noqa: BLE001
            exc = RuntimeError(f"{type(exc).__name__}: {exc}")
        msg = ("error", exc)
    conn.send(msg)
    conn.close()


class WorkerDied(RuntimeError):
    """A local worker process ended without reporting a result (killed, out of memory, ...)."""


# ---- backends -------------------------------------------------------------------------------
@dataclass
class _Job:
    trial: Trial
    proc: Any  # multiprocessing.Process
    conn: Any  # read end of the worker's result pipe


def _start(ctx: Any, trial: Trial, out: str, command: str) -> _Job:
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_worker_main, args=(trial, out, command, os.getpid(), send),
                       name=f"sweep-{trial.trial_id}")
    proc.start()
    send.close()  # the worker holds the only write end: EOF if it dies
    return _Job(trial, proc, recv)


def _collect(job: _Job) -> dict[str, Any] | BaseException:
    msg = None
    try:
        if job.conn.poll():
            msg = job.conn.recv()
    except (EOFError, OSError):
        pass
    job.proc.join(timeout=30)
    if job.proc.is_alive():  # reported, then hung on the way out
        job.proc.kill()
        job.proc.join(timeout=10)
    job.conn.close()
    if msg is None:
        code = job.proc.exitcode
        how = (f"killed by {signal.Signals(-code).name}" if code is not None and code < 0
               else f"exit code {code}")
        return WorkerDied(f"worker process {job.proc.pid} died ({how}) before reporting")
    return msg[1]


def _stop_workers(jobs: Sequence[_Job], grace: float = 10.0) -> None:
    """``SIGTERM`` the workers still running, ``SIGKILL`` those alive after ``grace`` s."""
    for job in jobs:
        if job.proc.is_alive():
            job.proc.terminate()
    deadline = time.monotonic() + grace
    for job in jobs:
        job.proc.join(max(0.0, deadline - time.monotonic()))
        if job.proc.is_alive():
            job.proc.kill()
            job.proc.join(5)
        job.conn.close()


def _run_local(trials: Sequence[Trial], out: str, command: str, max_parallel: int,
               max_retries: int) -> dict[str, dict[str, Any] | BaseException]:
    """One ``spawn``-ed worker process per trial attempt, at most ``max_parallel`` at once.

    Each worker dies with the sweep (:func:`_die_with_parent`); on :data:`STOP_SIGNALS` the
    running workers are terminated before :class:`SweepInterrupted` propagates.  A failed
    trial is started again (it resumes from its checkpoint) up to ``max_retries`` times.
    """
    ctx = multiprocessing.get_context("spawn")
    pending = list(trials)
    running: list[_Job] = []
    results: dict[str, dict[str, Any] | BaseException] = {}
    attempts = dict.fromkeys((t.trial_id for t in trials), 0)
    try:
        with _stop_on_signals() as stop:
            while pending or running:
                while pending and len(running) < max_parallel and stop.signum is None:
                    running.append(_start(ctx, pending.pop(0), out, command))
                handles = [j.conn for j in running] + [j.proc.sentinel for j in running]
                ready = set(multiprocessing.connection.wait(handles, timeout=1.0))
                stop.check()
                for job in [j for j in running if j.conn in ready or j.proc.sentinel in ready]:
                    running.remove(job)
                    res, tid = _collect(job), job.trial.trial_id
                    if isinstance(res, BaseException) and attempts[tid] < max_retries:
                        attempts[tid] += 1
                        print(f"{describe(job.trial)}: failed ({_error_line(res)}); retry "
                              f"{attempts[tid]}/{max_retries}", flush=True)
                        pending.insert(0, job.trial)
                    else:
                        results[tid] = res
                        _log(job.trial, res)
    except SweepInterrupted as exc:
        exc.stopped = [j.trial.trial_id for j in running]
        raise
    finally:
        _stop_workers(running)
    return results


def _run_ray(trials: Sequence[Trial], out: str, command: str, max_parallel: int,
             max_retries: int, num_cpus: float, address: str) -> dict[str, dict[str, Any] | BaseException]:
    """One Ray task per trial; on :data:`STOP_SIGNALS` (or any error) the tasks in flight are
    cancelled (``ray.cancel(force=True)`` kills their worker processes) and an instance this
    call started is shut down."""
    import ray  # optional dependency: only this backend needs it

    started, reaper = False, None
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:  # a local instance over this machine's cores
            if sys.platform.startswith("linux"):
                reaper = _RayReaper()
            try:
                ray.init(include_dashboard=False)
            except BaseException:
                if reaper is not None:
                    reaper.close()
                raise
        started = True
    inflight: dict[Any, Trial] = {}
    try:
        with _stop_on_signals() as stop:  # after ray.init: these handlers, not Ray's
            task = ray.remote(num_cpus=num_cpus, max_retries=max_retries,
                              retry_exceptions=True)(run_trial)
            pending = list(trials)
            results: dict[str, dict[str, Any] | BaseException] = {}
            limit = max_parallel or len(trials)
            while pending or inflight:
                while pending and len(inflight) < limit and stop.signum is None:
                    t = pending.pop(0)
                    inflight[task.remote(t, out, command)] = t
                if reaper is not None:
                    reaper.update()
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
                stop.check()
                for ref in ready:
                    t = inflight.pop(ref)
                    try:
                        res: dict[str, Any] | BaseException = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001  (reported, the others go on)
                        res = exc
                    results[t.trial_id] = res
                    _log(t, res)
        return results
    except BaseException as exc:
        if isinstance(exc, SweepInterrupted):
            exc.stopped = [t.trial_id for t in inflight.values()]
        for ref in inflight:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    finally:
        if reaper is not None:
            reaper.close()
        if started:
            ray.shutdown()


def _descendant_pids(root: int) -> list[int]:
    """Live descendants of ``root`` from ``/proc`` (Linux; elsewhere ``[]``)."""
    children: dict[int, list[int]] = {}
    try:
        entries = [e for e in os.listdir("/proc") if e.isdigit()]
    except OSError:
        return []
    for e in entries:
        try:
            with open(f"/proc/{e}/stat", encoding="utf-8", errors="replace") as fh:
                text = fh.read()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2:].split()
        if fields[0] not in ("Z", "X"):
            children.setdefault(int(fields[1]), []).append(int(e))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


_REAPER = """\
import os, signal, sys
pids = []
for line in sys.stdin:
    pids = [int(p) for p in line.split()]
for p in pids:
    try:
        os.kill(p, signal.SIGKILL)
    except OSError:
        pass
"""


class _RayReaper:
    """Ends the local Ray instance a sweep started if the sweep dies without shutting it down.

    When its driver is ``SIGKILL``-ed, Ray ends the driver's task workers, the raylet and the
    GCS, but its dashboard and runtime-env agents can outlive them.  This keeps a small process
    (its own session, so signals to the sweep's group miss it) fed once a second with the pids
    of the sweep's descendants (the Ray processes; only live ones, so no recycled pid is ever
    named); on end-of-file -- the sweep is gone, however it died -- it ``SIGKILL``-s the last
    list.  :meth:`close` stops it without killing anything (before ``ray.shutdown()``).
    """

    def __init__(self) -> None:
        import subprocess

        self._proc = subprocess.Popen([sys.executable, "-c", _REAPER], stdin=subprocess.PIPE,
                                      stdout=subprocess.DEVNULL, start_new_session=True)
        self._last = 0.0

    def update(self, force: bool = False) -> None:
        if not force and time.monotonic() - self._last < 1.0:
            return
        self._last = time.monotonic()
        pids = [p for p in _descendant_pids(os.getpid()) if p != self._proc.pid]
        with contextlib.suppress(OSError):
            self._proc.stdin.write((" ".join(map(str, pids)) + "\n").encode())
            self._proc.stdin.flush()

    def close(self) -> None:
        self._proc.kill()
        self._proc.wait()
        with contextlib.suppress(OSError):
            self._proc.stdin.close()


def _error_line(exc: BaseException) -> str:
    """``Type: last line of the message`` (a Ray error's message ends with the original one)."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[-1].strip() if lines else ''}".rstrip(": ")


def _log(trial: Trial, res: dict[str, Any] | BaseException) -> None:
    tid = trial.trial_id
    if isinstance(res, BaseException):
        print(f"FAILED {describe(trial)}: {_error_line(res)}", flush=True)
    elif res.get("running_elsewhere"):
        print(f"{tid}: running elsewhere ({_holder_text(res.get('holder'))}); left alone",
              flush=True)
    elif res.get("skipped"):
        print(f"{tid}: already done", flush=True)
    else:
        print(f"{tid}: done ({res['state_at_start']}, {res['num_timesteps']} steps, "
              f"{res['trial_wall_time_s']:.0f} s)", flush=True)


def _holder_text(holder: Any) -> str:
    holder = holder if isinstance(holder, Mapping) else {}
    return (f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, since "
            f"{holder.get('started_utc', '?')}")


# ---- gathering ----------------------------------------------------------------------------------
def gather(sweep: Sweep, out: str | os.PathLike, command: str = "") -> Any:
    """Concatenate the finished trials' ``metrics.csv`` into ``<out>/metrics.csv`` (and their
    time series into ``<out>/abrupt_timeseries.csv``) with the ``controller`` labels of
    :func:`controller_labels`; return the table (``None`` if no trial is finished)."""
    import pandas as pd

    root = resolve_path(out)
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
             "definitions": "baselines.metrics"}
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
    """Run (or continue) a sweep.

    Returns ``{"out", "trials", "states", "failed", "failures", "running_elsewhere", "table"}``:
    ``states`` each selected trial's state at the start (:func:`trial_state`, or ``running``
    if another process held its lock), ``failures`` ``{trial_id: {"params", "error"}}`` (the
    trial's :func:`trial_params` and its error), ``running_elsewhere`` ``{trial_id: holder}``
    for the trials another process was training (left alone, not failed).

    Raises
    ------
    SweepFailed
        (a ``RuntimeError``) after gathering the finished trials, if any trial failed (after
        its retries); its ``summary`` is the dict above.
    SweepInterrupted
        On ``SIGINT``/``SIGTERM``/``SIGHUP``, once the running trials are stopped (rerunning
        the same command resumes them).
    RunFileError
        If the sweep file, or a trial's ``done.json`` / ``trial.json`` / ``progress.json``,
        is missing or corrupt (the message names the file).
    """
    if not isinstance(args, SweepArgs):
        args = parse(args)
    cfg_path = resolve_path(args.config) if args.config else DEFAULT_CONFIG
    sweep = load(cfg_path)
    out = resolve_path(args.out or sweep.out)
    num_cpus = args.num_cpus or sweep.num_cpus
    max_retries = sweep.max_retries if args.max_retries < 0 else args.max_retries
    command = command_line(MODULE, dataclasses.replace(
        args, config=str(cfg_path), out=str(out) if args.out else ""))
    todo = _select(sweep.trials, args.trials)
    states = {t.trial_id: trial_state(out, t) for t in todo}
    elsewhere: dict[str, Any] = {}
    for t in todo:
        if states[t.trial_id] != "done" and (h := lock_holder(out, t)) is not None:
            elsewhere[t.trial_id] = h
            states[t.trial_id] = "running"
    print(f"sweep {sweep.name}: {len(sweep.trials)} trials in {out} "
          f"({sum(s == 'done' for s in states.values())} done"
          + (f", {len(elsewhere)} running elsewhere" if elsewhere else "")
          + f"); backend {args.backend}", flush=True)
    if args.dry_run:
        for t in todo:
            print(f"  {states[t.trial_id]:8s} {t.trial_id}  {_canonical(t.config)}")
        return {"out": out, "trials": [t.trial_id for t in todo], "failed": [], "failures": {},
                "running_elsewhere": elsewhere, "table": None, "states": states}
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "sweep.json", json.dumps({
        "name": sweep.name, "source": sweep.source, "backend": args.backend,
        "trials": {t.trial_id: t.config for t in sweep.trials},
        "evaluate": sweep.trials[0].evaluate, "provenance": provenance(
            command, sorted({t.config["seed"] for t in sweep.trials}))},
        indent=2, default=str) + "\n")
    for tid, holder in elsewhere.items():
        print(f"{tid}: running elsewhere ({_holder_text(holder)}); left alone", flush=True)
    pending = [t for t in todo if states[t.trial_id] not in ("done", "running")]
    results: dict[str, Any] = {}
    try:
        if pending and args.backend == "local":
            per = max(1, math.ceil(num_cpus))
            k = args.max_parallel or max(1, (os.cpu_count() or 1) // per)
            results = _run_local(pending, str(out), command, min(k, len(pending)), max_retries)
        elif pending:
            results = _run_ray(pending, str(out), command, args.max_parallel, max_retries,
                               num_cpus, args.address)
    except SweepInterrupted as exc:
        print(f"sweep {sweep.name}: stopped by {signal.Signals(exc.signum).name}; "
              f"{len(exc.stopped)} running trial(s) stopped {exc.stopped}; rerun the same "
              "command to resume them", file=sys.stderr, flush=True)
        raise
    by_id = {t.trial_id: t for t in todo}
    failures = {tid: {"params": trial_params(by_id[tid]), "error": _error_line(r)}
                for tid, r in results.items() if isinstance(r, BaseException)}
    elsewhere.update({tid: r.get("holder", {}) for tid, r in results.items()
                      if isinstance(r, dict) and r.get("running_elsewhere")})
    table = gather(sweep, out, command)
    summary = {"out": out, "trials": [t.trial_id for t in todo], "failed": sorted(failures),
               "failures": failures, "running_elsewhere": elsewhere, "table": table,
               "states": states}
    if elsewhere:
        print(f"sweep {sweep.name}: {len(elsewhere)} trial(s) running elsewhere, not trained "
              f"here: {sorted(elsewhere)}; rerun once they finish to gather them", flush=True)
    if failures:
        lines = "\n".join(f"  {describe(by_id[tid])}: {f['error']}"
                          for tid, f in sorted(failures.items()))
        raise SweepFailed(f"{len(failures)} trial(s) failed:\n{lines}\n(rerun the same command "
                          "to retry them; finished trials are kept)", summary)
    return summary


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

    try:
        _sweep.main(_sweep.parse(sys.argv[1:]))
    except _sweep.SweepInterrupted as exc:
        sys.exit(exc.exit_code)
    except _sweep.SweepFailed as exc:
        print(exc, file=sys.stderr)
        sys.exit(1)
