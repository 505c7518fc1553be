"""Train a pure or residual PPO / SAC policy: ``python -m experiments.train``.

Examples (relative paths are relative to the working directory)::

    python -m experiments.train --algo ppo --residual --seed 0 --timesteps 400000
    python -m experiments.train --algo sac --no-residual --seed 1
    python -m experiments.train --algo ppo --seed 0 --resume        # continue a killed run
    python -m experiments.train --algo sac --no-residual --seed 0 \\
        --trained-agent results/models/sac-pure-s0 --hyperparams FILE   # train a policy further
    python -m experiments.train --algo ppo --seed 0 --publish        # ship into results/models

A run lives in ``runs/<algo>-<resid|pure>-s<seed>/`` under the working directory (``--out-dir``
and ``--run-name`` change it; ``runs/`` is gitignored), and training writes nothing else:

* ``config.json`` -- the arguments, the hyperparameters actually used, provenance;
* ``checkpoints/`` -- ``CheckpointCallback`` every ``checkpoint_freq`` env steps: model,
  ``VecNormalize`` statistics (PPO) and replay buffer (SAC); ``--resume`` loads the latest and
  continues with the model's own timestep counter (``reset_num_timesteps=False``);
* ``eval/evaluations.npz`` and ``eval/learning_curve.csv`` -- ``EvalCallback`` on the training
  scenario every ``eval_freq`` steps (one deterministic episode: the paper scenarios are
  deterministic), with the eval episode's tracking RMSE recorded from ``info["error"]``;
* ``monitor/`` -- the episodes' ``Monitor`` CSVs (one ``vec.monitor.csv`` of the native vector
  env, or one per env of a ``DummyVecEnv``); ``tb/`` -- TensorBoard logs;
* ``final_model.zip`` (+ ``vecnormalize.pkl``) and ``progress.json`` (timesteps, wall time,
  resumes).  With the ``actor_average`` hyperparameter the final model's policy is the average
  of its weights (SWA or EMA, :class:`ActorAverage`; saved with every checkpoint as
  ``rl_model_actor_average_<steps>_steps.pt``) and the raw last policy is
  ``final_model_raw.zip``; the learning curve is always the raw policy's.

With ``--publish`` the final artefacts are also copied to ``results/models/<run>/``
(``--models-dir``): ``model.zip``, ``vecnormalize.pkl`` (PPO), ``config.json``,
``learning_curve.csv``.  If that folder already holds a run, training refuses to start unless
``--overwrite`` is given too; likewise a fresh (not ``--resume``) run refuses to replace a run
folder holding a checkpoint or a final model without ``--overwrite``.

``--resume`` and ``--trained-agent`` load a run whole or not at all: the saved ``config.json``
must name the same algorithm, env id and residual setting, and every file the continuation
needs (checkpoint or ``model.zip``, ``VecNormalize`` statistics when normalisation is on, SAC's
replay buffer, ``latest.json``, ``progress.json``) must be present and readable; otherwise a
:class:`~baselines.runfiles.RunFileError` names the file and what is wrong before anything is
trained.

Progress: one line on stderr when training starts, at every evaluation and checkpoint (and at
least every ``progress_interval`` seconds) with the steps done, the elapsed time and an ETA,
and a list of the files written at the end; ``--quiet`` silences all of it.

Hyperparameters come from ``experiments/hyperparams/<algo>.yml`` (rl-zoo3's format, keyed by
env id; see the comments there for the project's extension keys).  Residual policies start at
the expert: the last layer of the actor mean is zero (PPO: ``action_net``; SAC: ``mu``) and
the initial noise is small (PPO ``log_std_init``; SAC a constant ``log_std`` layer); SAC's
replay buffer is first filled with ``warmstart_steps`` expert (zero-residual) transitions.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.runfiles import (
    RunFileError,
    check_model_algo,
    load_replay_buffer,
    load_sb3_model,
    load_vecnormalize,
    read_json,
    read_yaml,
    require_file,
    require_keys,
)
from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    report_written,
    resolve_out,
    write_csv_atomic,
    write_text_atomic,
)

MODULE = "experiments.train"
ALGOS = ("ppo", "sac")
RESIDUAL_ENV = "QuadSMC-Residual-v0"
PURE_ENV = "QuadSMC-v0"
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


@dataclass
class TrainArgs:
    """Arguments of ``python -m experiments.train``."""

    algo: str = "ppo"
    """Algorithm: ``ppo`` or ``sac``."""
    residual: bool = True
    """Residual policy on the tanh barrier NTSMC expert (``QuadSMC-Residual-v0``) or pure RL
    (``QuadSMC-v0``)."""
    env_id: str = ""
    """Env id; empty: ``QuadSMC-Residual-v0`` if ``residual`` else ``QuadSMC-v0``."""
    env_kwargs: str = "{}"
    """JSON dict of ``gym.make`` keyword arguments (e.g. ``{"scenario": "paper-abrupt"}``)."""
    seed: int = 0
    """Seed of the model, the env resets and the eval env."""
    timesteps: int = 0
    """Training env steps (excluding SAC's expert warm start); 0: ``n_timesteps`` of the
    hyperparameter file."""
    n_envs: int = 0
    """Parallel envs (``DummyVecEnv``); 0: ``n_envs`` of the hyperparameter file."""
    out_dir: str = "runs"
    """Folder of the run folders (a relative path is relative to the working directory)."""
    run_name: str = ""
    """Run folder name; empty: ``<algo>-<resid|pure>-s<seed>``."""
    hyperparams: str = ""
    """YAML file of hyperparameters; empty: ``experiments/hyperparams/<algo>.yml``."""
    checkpoint_freq: int = 50_000
    """Env steps between checkpoints (model + VecNormalize + SAC replay buffer)."""
    eval_freq: int = 20_000
    """Env steps between evaluations (``EvalCallback``)."""
    resume: bool = False
    """Continue from the run folder's latest checkpoint (error if there is none)."""
    trained_agent: str = ""
    """A published run folder (``results/models/<run>/``) to continue training, as rl-zoo3's
    ``--trained-agent``: its weights, optimiser states and entropy coefficient (and VecNormalize
    statistics) are loaded, the hyperparameter file's values replace the saved ones (the
    network must match), the replay buffer starts empty and this run's timestep counter, eval
    curve and learning-rate schedule start at 0.  The parent is copied into ``parent/`` of the
    run folder; the published ``config.json`` counts its steps and wall time, and the published
    learning curve is the parent's followed by this run's."""
    progress_bar: bool = False
    """Show SB3's progress bar (needs tqdm and rich) instead of the progress lines."""
    quiet: bool = False
    """Print nothing while training (no progress lines, no list of written files)."""
    progress_interval: float = 60.0
    """Longest wait in seconds between two progress lines (besides one per evaluation and
    checkpoint)."""
    publish: bool = False
    """Also copy the final artefacts to ``<models_dir>/<run>/`` (the shipped models)."""
    overwrite: bool = False
    """Allow replacing an existing published run (``publish``) or a run folder that holds a
    checkpoint or a final model (a fresh run without ``resume``)."""
    models_dir: str = "results/models"
    """Where ``publish`` copies to (a relative path is relative to the working directory)."""
    torch_threads: int = 1
    """``torch.set_num_threads`` (the machine is shared)."""
    verbose: int = 0
    """SB3 verbosity."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"TrainArgs.algo must be one of {ALGOS}, got {self.algo!r}")
        for name in ("timesteps", "n_envs"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainArgs.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("checkpoint_freq", "eval_freq", "torch_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainArgs.{name} must be >= 1, got {getattr(self, name)!r}")
        if not float(self.progress_interval) > 0:
            raise ValueError(f"TrainArgs.progress_interval must be > 0 seconds, got "
                             f"{self.progress_interval!r}")
        try:
            kw = json.loads(self.env_kwargs)
        except json.JSONDecodeError as exc:
            raise ValueError(f"TrainArgs.env_kwargs must be a JSON dict, got {self.env_kwargs!r} "
                             f"({exc})") from None
        if not isinstance(kw, dict):
            raise ValueError(f"TrainArgs.env_kwargs must be a JSON dict, got {self.env_kwargs!r}")
        if self.trained_agent:
            folder = resolve_out(self.trained_agent)
            missing = [n for n in ("model.zip", "config.json") if not (folder / n).is_file()]
            if missing:
                raise ValueError(f"TrainArgs.trained_agent must be a published run folder with "
                                 f"model.zip and config.json, {folder} lacks {missing}")

    @property
    def env(self) -> str:
        return self.env_id or (RESIDUAL_ENV if self.residual else PURE_ENV)

    @property
    def name(self) -> str:
        return self.run_name or f"{self.algo}-{'resid' if self.residual else 'pure'}-s{self.seed}"

    @property
    def run_dir(self) -> Path:
        return resolve_out(self.out_dir) / self.name

    @property
    def publish_dir(self) -> Path:
        """Where ``publish`` copies the final artefacts: ``<models_dir>/<run>/``."""
        return resolve_out(self.models_dir) / self.name


# ---- hyperparameters (rl-zoo3 format) --------------------------------------------------------
def load_hyperparams(args: TrainArgs) -> dict[str, Any]:
    """The hyperparameter block of ``args.env`` from the algo's YAML file (a copy)."""
    path = resolve_out(args.hyperparams) if args.hyperparams else HYPERPARAMS_DIR / f"{args.algo}.yml"
    table = read_yaml(path, "hyperparameter file")
    if not isinstance(table, dict):
        raise RunFileError(path, f"hyperparameter file must map env ids to blocks, got "
                                 f"{type(table).__name__}")
    if args.env not in table:
        raise RunFileError(path, f"hyperparameter file has no entry for env id {args.env!r} "
                                 f"(has {sorted(table)})")
    if not isinstance(table[args.env], dict):
        raise RunFileError(path, f"hyperparameter block {args.env!r} must be a mapping, got "
                                 f"{type(table[args.env]).__name__}")
    return dict(table[args.env])


def _eval_expr(text: str) -> Any:
    """rl-zoo3 stores ``policy_kwargs`` / ``normalize`` as Python expressions."""
    import torch.nn as nn

    return eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn, "True": True, "False": False})  # noqa: S307


class LinearSchedule:
    """rl-zoo3's ``lin_<value>``: ``value * progress_remaining`` (SB3 passes 1 -> 0 over the run;
    a resumed run keeps the original total, so the schedule continues where it stopped)."""

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * float(progress_remaining)

    def __repr__(self) -> str:
        return f"lin_{self.initial:g}"


SCHEDULED_KEYS = ("learning_rate", "clip_range")


def _schedule(key: str, value: Any) -> Any:
    """A string ``lin_<float>`` becomes a :class:`LinearSchedule` (rl-zoo3's format)."""
    if not isinstance(value, str):
        return value
    kind, _, number = value.partition("_")
    try:
        initial = float(number)
    except ValueError:
        initial = None
    if kind != "lin" or initial is None or not np.isfinite(initial) or initial <= 0:
        raise ValueError(f"hyperparameter {key} must be a positive number or 'lin_<positive "
                         f"float>' (rl-zoo3's linear schedule), got {value!r}")
    return LinearSchedule(initial)


def _wrapper_factory(spec):
    """rl-zoo3 ``env_wrapper``: a list of ``{"module:Class": kwargs}`` (or strings)."""
    from quadsmc_gym.wrappers import load_entry_point

    if not spec:
        return None
    items = spec if isinstance(spec, list) else [spec]
    wrappers = []
    for item in items:
        if isinstance(item, str):
            wrappers.append((load_entry_point(item), {}))
        else:
            ((name, kw),) = item.items()
            wrappers.append((load_entry_point(name), dict(kw or {})))

    def wrap(env):
        for cls, kw in wrappers:
            env = cls(env, **kw)
        return env

    return wrap


# ---- environments -----------------------------------------------------------------------------
def make_venv(env_id: str, env_kwargs: dict[str, Any], wrapper_spec, n_envs: int, seed: int,
              monitor_dir: Path | None, append_monitor: bool = False, vec_env: str = "native",
              stagger: bool = False, info_keys: Sequence[str] | None = None):
    """``n_envs`` ``gym.make(env_id, **env_kwargs)`` in a ``DummyVecEnv``, each wrapped by the
    rl-zoo3 ``env_wrapper`` spec and then a ``Monitor`` (outermost: it records the episodes and
    rewards the agent sees), seeded ``seed, seed + 1, ...``.

    ``vec_env="native"`` (the default; hyperparameter ``vec_env``) builds the same envs, when
    no ``env_wrapper`` is given and ``env_id`` is ``QuadSMC-v0`` or ``QuadSMC-Residual-v0``,
    as one native vector env (:class:`quadsmc_gym.sb3.QuadSMCSB3VecEnv`, equal to the
    ``DummyVecEnv`` bit for bit) in a ``VecMonitor``; ``"dummy"`` always builds the
    ``DummyVecEnv``.  ``stagger`` (native only; hyperparameter ``stagger_starts``): the first
    episode of env ``i`` starts on the reference at step ``i * max_steps // n_envs`` (its
    state ``q_d, q_d'`` there), so that the envs, which would otherwise fly the same
    deterministic episode in lockstep, cover the whole episode in every rollout; their later
    episodes start from the scenario's ``t = 0`` as usual.  ``info_keys`` (native only): the
    ``info`` keys of each step (default all; ``()`` for none, when nothing reads them)."""
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    import quadsmc_gym  # noqa: F401

    if vec_env not in ("native", "dummy"):
        raise ValueError(f"vec_env must be 'native' or 'dummy', got {vec_env!r}")
    if vec_env == "native" and not wrapper_spec and env_id in (RESIDUAL_ENV, PURE_ENV):
        from stable_baselines3.common.vec_env import VecMonitor

        from quadsmc_gym.sb3 import QuadSMCSB3VecEnv

        venv = QuadSMCSB3VecEnv(num_envs=n_envs, residual=env_id == RESIDUAL_ENV,
                                info_keys=info_keys, **env_kwargs)
        venv.seed(seed)
        if stagger:
            venv.set_options(staggered_starts(venv.env.scenario, n_envs))
        filename = None
        if monitor_dir is not None:  # never overwrite the file of an earlier (resumed) run
            monitor_dir.mkdir(parents=True, exist_ok=True)
            k = len(list(monitor_dir.glob("vec*.monitor.csv"))) if append_monitor else 0
            filename = str(monitor_dir / (f"vec-{k}.monitor.csv" if k else "vec.monitor.csv"))
        return VecMonitor(venv, filename=filename)

    wrap = _wrapper_factory(wrapper_spec)

    def make(**kw):
        env = gym.make(env_id, **kw)
        return env if wrap is None else wrap(env)

    # the wrappers go *inside* the Monitor (make_vec_env would put its Monitor innermost): a
    # wrapper that ends episodes (EarlyTermination) must end the Monitor's episode too, or
    # EvalCallback (which counts the Monitor's episodes) never finishes an evaluation
    return make_vec_env(make, n_envs=n_envs, seed=seed, env_kwargs=dict(env_kwargs),
                        monitor_dir=None if monitor_dir is None else str(monitor_dir),
                        monitor_kwargs={"override_existing": not append_monitor},
                        vec_env_cls=DummyVecEnv)


def staggered_starts(scenario, n_envs: int) -> list[dict[str, Any]]:
    """Reset options of :func:`make_venv`'s ``stagger``: env ``i`` starts at step
    ``k_i = i * max_steps // n_envs`` in the reference's state there."""
    import numpy as np

    out = []
    for i in range(n_envs):
        k = i * scenario.max_steps // n_envs
        q, dq, _ = scenario.reference.evaluate(k * scenario.control_dt)
        z = np.empty(12)
        z[0::2], z[1::2] = q, dq
        out.append({"start_step": k, "state": z} if k else {})
    return out


def _normalize_kwargs(hp: dict[str, Any]) -> dict[str, Any] | None:
    norm = hp.get("normalize", False)
    if isinstance(norm, str):
        norm = _eval_expr(norm)
    if norm is True:
        return {}
    if not norm:
        return None
    return dict(norm)


# ---- residual initialisation ------------------------------------------------------------------
def residual_init(model, algo: str, log_std: float | None = None) -> None:
    """Make the policy's mean output exactly 0 (the residual starts at the expert).

    PPO: zero weight and bias of ``policy.action_net`` (the log-std is ``log_std_init``).
    SAC: zero ``actor.mu``; zero the weight of ``actor.log_std`` and set its bias to
    ``log_std`` (a constant, state-independent initial noise).
    """
    import torch

    with torch.no_grad():
        if algo == "ppo":
            layer = model.policy.action_net
            layer.weight.zero_()
            layer.bias.zero_()
        else:
            model.actor.mu.weight.zero_()
            model.actor.mu.bias.zero_()
            if log_std is not None:
                model.actor.log_std.weight.zero_()
                model.actor.log_std.bias.fill_(float(log_std))


def warmstart_replay(model, venv, steps: int, noise: float = 0.0, seed: int = 0) -> int:
    """Fill SAC's replay buffer with ``steps`` expert transitions.

    The residual action is 0 (the expert alone) and, if ``noise > 0``, on every other step
    ``clip(N(0, noise^2))`` instead, so that the critics see how
    the return depends on the residual around 0 (with only zero actions in the buffer the
    action-gradient of Q is pure extrapolation, which the actor then follows).  Returns the
    number of env steps taken.  Terminal observations of ended episodes are stored as
    ``next_obs`` and time-limit truncations are flagged (SB3's own ``_store_transition`` rules,
    without VecNormalize).
    """
    n = venv.num_envs
    obs = venv.reset()
    taken = 0
    rng = np.random.default_rng(seed)
    shape = (n,) + venv.action_space.shape
    k = 0
    while taken < steps:
        zero = np.zeros(shape, dtype=np.float32)
        if noise > 0 and k % 2 == 1:
            zero = np.clip(rng.normal(0.0, noise, shape), -1, 1).astype(np.float32)
        k += 1
        new_obs, rewards, dones, infos = venv.step(zero)
        next_obs = new_obs.copy()
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, next_obs, zero, rewards, dones, infos)
        obs = new_obs
        taken += n
    return taken


# ---- callbacks ----------------------------------------------------------------------------------
def _make_eval_callback(eval_env, run_dir: Path, eval_freq: int, n_envs: int, previous=None):
    from stable_baselines3.common.callbacks import EvalCallback

    class TrackingEvalCallback(EvalCallback):
        """``EvalCallback`` that also records the eval episode's tracking RMSE (all six axes,
        from ``info["error"]``) and writes ``learning_curve.csv`` after each evaluation."""

        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self._sq: list[np.ndarray] = []
            self.rmse_history: list[list[float]] = []

        def _log_success_callback(self, locals_, globals_):
            super()._log_success_callback(locals_, globals_)
            info = locals_["info"]
            if "error" in info:
                self._sq.append(np.square(np.asarray(info["error"], dtype=float)))

        def _on_step(self) -> bool:
            before = len(self.evaluations_timesteps)
            self._sq = []
            cont = super()._on_step()
            if len(self.evaluations_timesteps) > before:
                sq = np.asarray(self._sq) if self._sq else np.full((1, 6), np.nan)
                self.rmse_history.append(list(np.sqrt(sq.mean(axis=0))))
                self.write_curve()
            return cont

        def write_curve(self) -> None:
            import pandas as pd

            rows = []
            for k, ts in enumerate(self.evaluations_timesteps):
                r = np.asarray(self.evaluations_results[k], dtype=float)
                ln = np.asarray(self.evaluations_length[k], dtype=float)
                rm = self.rmse_history[k] if k < len(self.rmse_history) else [np.nan] * 6
                row = {"timesteps": int(ts), "mean_reward": r.mean(), "std_reward": r.std(),
                       "mean_length": ln.mean()}
                row.update({f"rmse_{a}": v for a, v in zip(
                    ("x", "y", "z", "phi", "theta", "psi"), rm, strict=True)})
                rows.append(row)
            df = pd.DataFrame(rows)
            df["rmse_position"] = np.sqrt((df[["rmse_x", "rmse_y", "rmse_z"]] ** 2).mean(axis=1))
            df["rmse_attitude"] = np.sqrt((df[["rmse_phi", "rmse_theta", "rmse_psi"]] ** 2).mean(axis=1))
            cfg = json.loads((run_dir / "config.json").read_text())
            write_csv_atomic(df, run_dir / "eval" / "learning_curve.csv", cfg["provenance"],
                             notes={"run": run_dir.name,
                                    "columns": "EvalCallback on the training scenario; rmse_* "
                                               "over the eval episode's control steps"})

    cb = TrackingEvalCallback(eval_env, n_eval_episodes=1, eval_freq=max(eval_freq // n_envs, 1),
                              log_path=str(run_dir / "eval"), best_model_save_path=None,
                              deterministic=True, render=False, verbose=0)
    if previous is not None:  # resume: keep the curve of the killed run
        cb.evaluations_timesteps = [int(v) for v in previous["timesteps"]]
        cb.evaluations_results = [list(v) for v in previous["results"]]
        cb.evaluations_length = [list(v) for v in previous["ep_lengths"]]
        cb.rmse_history = [list(v) for v in previous.get("rmse", [])]
    return cb


def _ActorDelay(steps: int):
    """Callback freezing SAC's actor for its first ``steps`` env steps (critic burn-in).

    With the actor's parameters not requiring gradients, SB3's actor update is a no-op, so
    the residual policy stays at its zero initialisation while the critics learn the value of
    the expert from the warm-start buffer and the first transitions.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class ActorDelay(BaseCallback):
        def _set(self, flag: bool) -> None:
            for p in self.model.actor.parameters():
                p.requires_grad_(flag)

        def _on_training_start(self) -> None:
            self._set(self.model.num_timesteps >= steps)

        def _on_step(self) -> bool:
            if self.model.num_timesteps == steps:
                self._set(True)
            return True

    return ActorDelay()


class ActorAverage:
    """A running average of a module's parameters: SWA (uniform mean) or an EMA.

    ``update(module)`` adds the module's current parameters: with ``decay=None`` the average is
    the arithmetic mean of every snapshot so far (stochastic weight averaging, Izmailov et al.
    2018; Nikishin et al. 2018 for RL), else ``avg <- decay * avg + (1 - decay) * p`` starting at
    the first snapshot.  ``copy_to(module)`` writes the average into the module.  The state
    (``state_dict``/``load_state_dict``) is what a checkpoint needs to continue exactly.
    """

    def __init__(self, decay: float | None = None) -> None:
        if decay is not None and not (0.0 < float(decay) < 1.0):
            raise ValueError(f"actor_average.decay must be in (0, 1) or null (uniform SWA), "
                             f"got {decay!r}")
        self.decay = None if decay is None else float(decay)
        self.n = 0
        self.avg: dict[str, Any] = {}

    def update(self, module) -> None:
        import torch

        with torch.no_grad():
            for name, p in module.named_parameters():
                if self.n == 0:
                    self.avg[name] = p.detach().clone()
                elif self.decay is None:
                    self.avg[name] += (p.detach() - self.avg[name]) / (self.n + 1)
                else:
                    self.avg[name].mul_(self.decay).add_(p.detach(), alpha=1.0 - self.decay)
        self.n += 1

    def copy_to(self, module) -> None:
        import torch

        if self.n == 0:
            raise RuntimeError("ActorAverage.copy_to: no snapshot was averaged")
        with torch.no_grad():
            for name, p in module.named_parameters():
                p.copy_(self.avg[name])

    def state_dict(self) -> dict[str, Any]:
        return {"decay": self.decay, "n": self.n, "avg": {k: v.clone() for k, v in self.avg.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.decay, self.n = state["decay"], int(state["n"])
        self.avg = {k: v.clone() for k, v in state["avg"].items()}


def actor_average_spec(spec: Any) -> dict[str, Any] | None:
    """Validate the ``actor_average`` hyperparameter: ``{start: <env steps>, decay: <float|null>}``."""
    if spec is None or spec is False:
        return None
    if not isinstance(spec, dict) or set(spec) - {"start", "decay"} or "start" not in spec:
        raise ValueError(f"hyperparameter actor_average must be a dict with 'start' (env steps "
                         f">= 0) and optional 'decay' (in (0, 1); null: uniform SWA), got {spec!r}")
    try:
        start = float(spec["start"])  # YAML reads 3e5 as a string
    except (TypeError, ValueError):
        start = float("nan")
    if isinstance(spec["start"], bool) or not start.is_integer() or start < 0:
        raise ValueError(f"actor_average.start must be an integer number of env steps >= 0, "
                         f"got {spec['start']!r}")
    try:
        decay = ActorAverage(spec.get("decay")).decay
    except (TypeError, ValueError):
        raise ValueError(f"actor_average.decay must be in (0, 1) or null (uniform SWA), "
                         f"got {spec.get('decay')!r}") from None
    return {"start": int(start), "decay": decay}


def averaged_module(model, algo: str):
    """What ``actor_average`` averages: SAC's actor (all ``predict`` uses), PPO's policy."""
    return model.actor if algo == "sac" else model.policy


def _AverageCallback(avg: ActorAverage, start: int, module_of, ckpt_cb, ckpt_dir: Path):
    """Adds the policy's weights to ``avg`` at every vector step once ``num_timesteps >=
    start`` (SB3's off-policy loop trains between steps, so with ``train_freq`` 1 that is once
    per update), and saves the average next to every checkpoint (before ``latest.json``)."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    class AverageCallback(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps >= start:
                avg.update(module_of(self.model))
            if ckpt_cb.n_calls % ckpt_cb.save_freq == 0:
                steps = int(self.model.num_timesteps)
                path = ckpt_dir / f"rl_model_actor_average_{steps}_steps.pt"
                tmp = path.with_name(f".{path.name}.tmp")
                torch.save(avg.state_dict(), tmp)
                os.replace(tmp, path)
            return True

    return AverageCallback()


def _checkpoint_needs(algo: str, normalize: bool, average: bool) -> tuple[str, ...]:
    """File name patterns (``{}``: the step count) a checkpoint must have beside its model."""
    needs = []
    if normalize:
        needs.append("rl_model_vecnormalize_{}_steps.pkl")
    if algo == "sac":
        needs.append("rl_model_replay_buffer_{}_steps.pkl")
    if average:
        needs.append("rl_model_actor_average_{}_steps.pt")
    return tuple(needs)


def _latest_checkpoint(ckpt_dir: Path, needs: Sequence[str] = ()) -> tuple[int, Path] | None:
    """The newest *complete* checkpoint ``(steps, model zip)``.

    The one named by ``latest.json`` (written atomically after the model, VecNormalize, replay
    buffer and average files): a corrupt ``latest.json`` or a missing file of the checkpoint it
    names is a :class:`RunFileError`.  Without ``latest.json`` (a run killed while writing its
    first checkpoint) the highest step count whose ``needs`` files (patterns of
    :func:`_checkpoint_needs`) all exist; ``None`` if there is none.
    """
    marker = ckpt_dir / "latest.json"
    if marker.exists():
        steps = read_json(marker, ["steps"], "checkpoint marker")["steps"]
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise RunFileError(marker, f"checkpoint marker: 'steps' must be an integer >= 0, "
                                       f"got {steps!r}")
        path = require_file(ckpt_dir / f"rl_model_{steps}_steps.zip",
                            f"checkpoint model named by {marker.name}")
        for pattern in needs:
            require_file(ckpt_dir / pattern.format(steps), f"checkpoint file named by {marker.name}")
        return steps, path
    best = None
    for p in ckpt_dir.glob("rl_model_*_steps.zip"):
        try:
            steps = int(p.stem.split("_")[-2])
        except ValueError:
            continue
        if all((ckpt_dir / pat.format(steps)).is_file() for pat in needs) and (
                best is None or steps > best[0]):
            best = (steps, p)
    return best


def _run_holds_results(run_dir: Path) -> list[str]:
    """What of a finished or checkpointed run ``run_dir`` holds (empty: nothing to lose)."""
    ckpt = run_dir / "checkpoints"
    found = [n for n in ("final_model.zip", "checkpoints/latest.json") if (run_dir / n).exists()]
    found += sorted(f"checkpoints/{p.name}" for p in ckpt.glob("rl_model_*_steps.zip"))
    return found


def check_outputs(args: TrainArgs) -> None:
    """Refuse, before anything is trained, to replace what a user may not want to lose.

    A fresh run (no ``resume``) whose run folder holds a checkpoint or a final model, and a
    ``publish`` onto a published run folder that is not empty, raise ``FileExistsError``
    naming the folder and ``--overwrite`` unless ``args.overwrite``.
    """
    if args.overwrite:
        return
    if not args.resume:
        held = _run_holds_results(args.run_dir)
        if held:
            raise FileExistsError(
                f"run folder {args.run_dir} already holds a run ({', '.join(held[:3])}); pass "
                f"--resume to continue it, --overwrite to start it again (deletes the folder), "
                f"or --run-name/--out-dir for another folder")
    dest = args.publish_dir
    if args.publish and dest.is_dir() and any(dest.iterdir()):
        names = sorted(p.name for p in dest.iterdir())
        raise FileExistsError(
            f"published run folder {dest} already exists ({', '.join(names[:4])}); pass "
            f"--overwrite to replace it, or --run-name/--models-dir to publish elsewhere")


def _check_config(path: Path, args: TrainArgs, what: str) -> dict[str, Any]:
    """Read a run's ``config.json`` and refuse it if its algorithm, env id or residual setting
    differ from ``args``'s."""
    cfg = read_json(path, ["args", "env_id"], what)
    saved = require_keys(path, cfg["args"], ["algo", "residual"], where="args")
    if saved["algo"] != args.algo:
        raise RunFileError(path, f"{what}: the run was trained with algo {saved['algo']!r}, this "
                                 f"command asks for algo {args.algo!r}; pass --algo "
                                 f"{saved['algo']} (a {str(saved['algo']).upper()} model cannot "
                                 f"be loaded as {args.algo.upper()})")
    if cfg["env_id"] != args.env:
        raise RunFileError(path, f"{what}: the run was trained on env id {cfg['env_id']!r}, this "
                                 f"command trains on {args.env!r} (--residual/--no-residual, "
                                 f"--env-id)")
    if bool(saved["residual"]) != bool(args.residual):
        raise RunFileError(path, f"{what}: the run has residual={saved['residual']!r}, this "
                                 f"command residual={args.residual!r}")
    return cfg


def _saved_normalize(path: Path, cfg: dict[str, Any]) -> bool:
    """Whether the run of ``config.json`` (``path``, content ``cfg``) normalised observations."""
    hp = require_keys(path, cfg.get("hyperparams", {}), [], where="hyperparams")
    try:
        return _normalize_kwargs(dict(hp)) is not None
    except Exception as exc:  # an unreadable normalize expression
        raise RunFileError(path, f"'hyperparams.normalize' cannot be read: {exc}") from None


def _check_normalize(path: Path, cfg: dict[str, Any], norm_on: bool, what: str) -> bool:
    saved = _saved_normalize(path, cfg)
    if saved != norm_on:
        raise RunFileError(path, f"{what}: the run was trained with normalize "
                                 f"{'on' if saved else 'off'}, this command's hyperparameters "
                                 f"have it {'on' if norm_on else 'off'} (hyperparameter "
                                 f"'normalize'); the policy would see other observations")
    return saved


def check_resume(args: TrainArgs, norm_on: bool, average: bool,
                 env_kwargs: dict[str, Any]) -> tuple[int, Path]:
    """Everything ``--resume`` needs, checked before anything is trained: the run's
    ``config.json`` (same algorithm, env id, residual setting, env kwargs and normalisation),
    a complete checkpoint (model of the right algorithm, VecNormalize statistics, SAC replay
    buffer, actor average), and readable ``latest.json`` / ``progress.json``.  Returns the
    checkpoint ``(steps, model zip)``; raises :class:`RunFileError` or ``FileNotFoundError``."""
    run_dir = args.run_dir
    ckpt_dir = run_dir / "checkpoints"
    cfg_path = run_dir / "config.json"
    if not cfg_path.exists() and not ckpt_dir.is_dir():
        raise FileNotFoundError(f"--resume: there is no run in {run_dir} (start it without "
                                f"--resume)")
    cfg = _check_config(cfg_path, args, "run config")
    _check_normalize(cfg_path, cfg, norm_on, "run config")
    saved_kw = cfg.get("env_kwargs", {})
    if json.dumps(saved_kw, sort_keys=True, default=str) != json.dumps(env_kwargs, sort_keys=True,
                                                                         default=str):
        raise RunFileError(cfg_path, f"run config: the run was trained with env_kwargs "
                                     f"{saved_kw!r}, this command with {env_kwargs!r}")
    latest = _latest_checkpoint(ckpt_dir, _checkpoint_needs(args.algo, norm_on, average))
    if latest is None:
        raise FileNotFoundError(f"--resume: no complete checkpoint in {ckpt_dir} (start the run "
                                f"again with --overwrite)")
    steps, path = latest
    check_model_algo(path, args.algo)
    if norm_on:
        load_vecnormalize(ckpt_dir / f"rl_model_vecnormalize_{steps}_steps.pkl")
    prog = run_dir / "progress.json"
    if prog.exists() or (ckpt_dir / "latest.json").exists():
        _read_progress(prog)
    return latest


def _read_progress(path: Path) -> dict[str, Any]:
    data = read_json(path, ["resumes", "wall_time_s", "warmstart_steps"], "progress file")
    if not isinstance(data["resumes"], list):
        raise RunFileError(path, f"progress file: 'resumes' must be a list, got {data['resumes']!r}")
    for key in ("wall_time_s", "warmstart_steps"):
        if isinstance(data[key], bool) or not isinstance(data[key], (int, float)):
            raise RunFileError(path, f"progress file: {key!r} must be a number, got {data[key]!r}")
    return data


def check_trained_agent(args: TrainArgs, folder: Path, norm_on: bool) -> None:
    """Everything ``--trained-agent`` needs of a published run folder, checked before anything
    is trained: ``config.json`` with the same algorithm, env id, residual setting and
    normalisation, ``model.zip`` of that algorithm and, with normalisation on,
    ``vecnormalize.pkl``.  Raises :class:`RunFileError` naming the file."""
    cfg_path = folder / "config.json"
    cfg = _check_config(cfg_path, args, "trained-agent config")
    _check_normalize(cfg_path, cfg, norm_on, "trained-agent config")
    check_model_algo(require_file(folder / "model.zip", "trained-agent model"), args.algo)
    if norm_on:
        load_vecnormalize(folder / "vecnormalize.pkl")


def _prune_checkpoints(ckpt_dir: Path) -> None:
    """Keep only the latest checkpoint (a SAC replay buffer is ~100 MB each)."""
    latest = _latest_checkpoint(ckpt_dir)
    if latest is None:
        return
    tag = f"_{latest[0]}_steps."
    for p in ckpt_dir.glob("rl_model_*_steps.*"):
        if tag not in p.name:
            p.unlink(missing_ok=True)


# ---- main ----------------------------------------------------------------------------------------
def main(args: TrainArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Train one run; returns ``progress.json``'s content."""
    if not isinstance(args, TrainArgs):
        args = parse(args)
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.torch_threads)
    hp = load_hyperparams(args)
    hp_used = dict(hp)
    n_envs = args.n_envs or int(hp.pop("n_envs", 1))
    hp.pop("n_envs", None)
    timesteps = args.timesteps or int(float(hp.pop("n_timesteps")))
    hp.pop("n_timesteps", None)
    wrapper_spec = hp.pop("env_wrapper", None)
    vec_env = str(hp.pop("vec_env", "native"))
    stagger = bool(hp.pop("stagger_starts", False))
    eval_wrapper_spec = hp.pop("eval_env_wrapper", wrapper_spec)
    env_kwargs = {**dict(hp.pop("env_kwargs", None) or {}), **json.loads(args.env_kwargs)}
    policy = hp.pop("policy", "MlpPolicy")
    norm_kw = _normalize_kwargs(hp)
    hp.pop("normalize", None)
    do_residual_init = bool(hp.pop("residual_init", False))
    res_log_std = hp.pop("residual_log_std", None)
    warm_steps = int(hp.pop("warmstart_steps", 0))
    actor_delay = int(hp.pop("actor_delay", 0))
    warm_noise = float(hp.pop("warmstart_noise", 0.0))
    avg_spec = actor_average_spec(hp.pop("actor_average", None))
    if "policy_kwargs" in hp and isinstance(hp["policy_kwargs"], str):
        hp["policy_kwargs"] = _eval_expr(hp["policy_kwargs"])
    for key in SCHEDULED_KEYS:
        if key in hp:
            hp[key] = _schedule(key, hp[key])
    hp_used.update(n_envs=n_envs, n_timesteps=timesteps)

    run_dir = args.run_dir
    ckpt_dir = run_dir / "checkpoints"
    norm_on = norm_kw is not None
    # every refusal happens here, before a file is touched or a step is trained
    check_outputs(args)
    latest = check_resume(args, norm_on, avg_spec is not None, env_kwargs) if args.resume else None
    if args.trained_agent and not args.resume:
        check_trained_agent(args, resolve_out(args.trained_agent), norm_on)
    if not args.resume and run_dir.exists():
        shutil.rmtree(run_dir)  # a fresh run never mixes with an old one
    run_dir.mkdir(parents=True, exist_ok=True)
    prog_path = run_dir / "progress.json"
    progress = _read_progress(prog_path) if args.resume and prog_path.exists() else {
        "resumes": [], "wall_time_s": 0.0, "warmstart_steps": 0}
    say = _Say(args.quiet)
    prov = provenance(command_line(MODULE, args), [args.seed])
    config = {"args": dataclasses.asdict(args), "env_id": args.env, "env_kwargs": env_kwargs,
              "run": args.name,
              "hyperparams": hp_used, "provenance": prov}
    parent_dir = run_dir / "parent"
    if args.trained_agent:
        if not args.resume:
            _copy_parent(resolve_out(args.trained_agent), parent_dir)
        config["trained_agent"] = _parent_record(args, parent_dir)
    write_text_atomic(run_dir / "config.json", json.dumps(config, indent=2, default=str) + "\n")

    venv = make_venv(args.env, env_kwargs, wrapper_spec, n_envs, args.seed, run_dir / "monitor",
                     append_monitor=args.resume, vec_env=vec_env, stagger=stagger)
    eval_env = make_venv(args.env, env_kwargs, eval_wrapper_spec, 1, args.seed + 10_000, None)
    algo_cls = PPO if args.algo == "ppo" else SAC
    t_start = time.perf_counter()
    if latest is not None:
        steps0, path = latest
        if norm_kw is not None:
            venv = load_vecnormalize(ckpt_dir / f"rl_model_vecnormalize_{steps0}_steps.pkl", venv)
            venv.training = True
        model = load_sb3_model(path, args.algo, env=venv, device="cpu",
                               tensorboard_log=str(run_dir / "tb"))
        if args.algo == "sac":
            load_replay_buffer(model, ckpt_dir / f"rl_model_replay_buffer_{steps0}_steps.pkl")
        progress["resumes"].append(int(model.num_timesteps))
    elif args.trained_agent:
        if norm_kw is not None:  # present and readable: check_trained_agent
            venv = load_vecnormalize(parent_dir / "vecnormalize.pkl", venv)
            venv.training = True
        # rl-zoo3 --trained-agent: the file's hyperparameters replace the saved ones; the
        # network is the saved one (SB3 raises if policy_kwargs differ)
        over = {k: v for k, v in hp.items() if k != "policy_kwargs"}
        model = load_sb3_model(parent_dir / "model.zip", args.algo, env=venv, device="cpu",
                               verbose=args.verbose, tensorboard_log=str(run_dir / "tb"), **over)
        model.set_random_seed(args.seed)
        model.num_timesteps = 0  # this run's own counter (learn() resets it too)
    else:
        if norm_kw is not None:
            venv = VecNormalize(venv, **norm_kw)
        model = algo_cls(policy, venv, seed=args.seed, device="cpu", verbose=args.verbose,
                         tensorboard_log=str(run_dir / "tb"), **hp)
        if do_residual_init:
            residual_init(model, args.algo, res_log_std)
        if args.algo == "sac" and warm_steps > 0:
            progress["warmstart_steps"] = warmstart_replay(model, venv, warm_steps, warm_noise,
                                                           args.seed)
    if norm_kw is not None:
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                **{k: v for k, v in norm_kw.items() if k not in ("norm_reward", "training")})
    previous = None
    npz = run_dir / "eval" / "evaluations.npz"
    if latest is not None and npz.exists():
        previous = _read_evaluations(npz, latest[0])
        rm = run_dir / "eval" / "rmse_history.json"
        if rm.exists():
            hist = read_json(rm, what="eval RMSE history")
            if not isinstance(hist, list):
                raise RunFileError(rm, f"eval RMSE history must be a list, got {type(hist).__name__}")
            previous["rmse"] = hist[: len(previous["timesteps"])]
    eval_cb = _make_eval_callback(eval_env, run_dir, args.eval_freq, n_envs, previous)
    ckpt_cb = CheckpointCallback(save_freq=max(args.checkpoint_freq // n_envs, 1),
                                 save_path=str(ckpt_dir), name_prefix="rl_model",
                                 save_replay_buffer=args.algo == "sac",
                                 save_vecnormalize=norm_kw is not None)

    class _SaveRmse(BaseCallback):
        """Persist the eval RMSE history and wall time next to every checkpoint."""

        def _on_step(self) -> bool:
            if ckpt_cb.n_calls % ckpt_cb.save_freq == 0:
                write_text_atomic(run_dir / "eval" / "rmse_history.json",
                                  json.dumps(eval_cb.rmse_history))
                snap = dict(progress, num_timesteps=int(self.model.num_timesteps),
                            wall_time_s=progress["wall_time_s"] + time.perf_counter() - t_start)
                write_text_atomic(prog_path, json.dumps(snap, indent=2) + "\n")
                done = int(self.model.num_timesteps)
                write_text_atomic(ckpt_dir / "latest.json", json.dumps({"steps": done}) + "\n")
                _prune_checkpoints(ckpt_dir)
            return True

    if latest is not None:  # keep the eval / checkpoint grid of the killed run
        eval_cb.n_calls = ckpt_cb.n_calls = int(model.num_timesteps) // n_envs
    callbacks = [eval_cb, ckpt_cb]
    avg = None
    if avg_spec is not None:
        import torch

        avg = ActorAverage(avg_spec["decay"])
        if latest is not None:
            saved = ckpt_dir / f"rl_model_actor_average_{latest[0]}_steps.pt"
            require_file(saved, "actor average (actor_average is on)")
            try:
                avg.load_state_dict(torch.load(saved, weights_only=True))
            except (RuntimeError, EOFError, OSError, KeyError, TypeError, ValueError) as exc:
                raise RunFileError(saved, f"actor average cannot be loaded ({type(exc).__name__}: "
                                          f"{' '.join(str(exc).split())[:200]})") from None
        callbacks.append(_AverageCallback(avg, avg_spec["start"],
                                          lambda m: averaged_module(m, args.algo), ckpt_cb, ckpt_dir))
    callbacks.append(_SaveRmse())  # last: its latest.json marks the checkpoint complete
    if actor_delay > 0 and args.algo == "sac":
        callbacks.append(_ActorDelay(actor_delay))
    remaining = timesteps - int(model.num_timesteps)
    start_steps = int(model.num_timesteps)
    say(f"{'resuming' if latest is not None else 'training'} {args.name}: {args.algo.upper()} on "
        f"{args.env}, {timesteps} steps" + (f" from step {start_steps}" if start_steps else "")
        + f", {n_envs} env(s); run folder {say.path(run_dir)}")
    if remaining > 0:
        if not args.quiet and not args.progress_bar:
            callbacks.append(_ProgressLines(say, args.name, timesteps, eval_cb, ckpt_cb,
                                            args.progress_interval))
        model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                    reset_num_timesteps=latest is None, progress_bar=args.progress_bar,
                    tb_log_name="tb")
    wall = time.perf_counter() - t_start
    progress.update(num_timesteps=int(model.num_timesteps), wall_time_s=progress["wall_time_s"] + wall,
                    n_envs=n_envs, timesteps_target=timesteps, finished=True)
    if avg is not None:
        # the raw last policy is kept in the run folder; the published model is the average
        model.save(str(run_dir / "final_model_raw.zip"))
        progress["actor_average"] = dict(avg_spec, snapshots=avg.n)
        if avg.n > 0:
            avg.copy_to(averaged_module(model, args.algo))
    model.save(str(run_dir / "final_model.zip"))
    if norm_kw is not None:
        venv.save(str(run_dir / "vecnormalize.pkl"))
    write_text_atomic(run_dir / "eval" / "rmse_history.json", json.dumps(eval_cb.rmse_history))
    write_text_atomic(prog_path, json.dumps(progress, indent=2) + "\n")
    say(f"finished {args.name}: {progress['num_timesteps']} steps in {_hms(wall)}")
    written = [p for p in (run_dir / "final_model.zip", run_dir / "final_model_raw.zip",
                           run_dir / "vecnormalize.pkl", run_dir / "eval" / "learning_curve.csv",
                           prog_path, run_dir / "config.json") if p.exists()]
    if args.publish:
        dest = publish(args, run_dir, config, progress)
        written += sorted(p for p in dest.iterdir() if p.is_file())
    report_written(written, quiet=args.quiet, file=sys.stderr)
    venv.close()
    eval_env.close()
    return progress


def _hms(seconds: float) -> str:
    """``1h02m03s`` / ``2m03s`` / ``3.4s``."""
    seconds = max(float(seconds), 0.0)
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, sec = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{sec:02d}s" if h else f"{m}m{sec:02d}s"


class _Say:
    """Print a progress line on stderr (flushed) unless ``quiet``."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def __call__(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    @staticmethod
    def path(p: Path) -> str:
        try:
            return str(p.resolve().relative_to(Path.cwd().resolve()))
        except ValueError:
            return str(p)


def progress_line(name: str, done: int, total: int, start: int, elapsed: float,
                  last_eval: dict[str, float] | None = None, event: str = "") -> str:
    """One progress line: steps done of the total, elapsed time (this process) and the ETA
    from this process' step rate, the event (``eval``/``checkpoint``) and the last evaluation."""
    pct = 100.0 * done / total if total else 100.0
    rate = (done - start) / elapsed if elapsed > 0 and done > start else 0.0
    eta = _hms((total - done) / rate) if rate > 0 else "?"
    text = (f"{name}: {done}/{total} steps ({pct:.0f}%), {_hms(elapsed)} elapsed, ETA {eta}"
            + (f", {rate:.0f} steps/s" if rate > 0 else ""))
    if event:
        text += f" [{event}]"
    if last_eval:
        text += (f"; eval reward {last_eval['reward']:.4g}, rmse position "
                 f"{last_eval['rmse_position']:.4g} attitude {last_eval['rmse_attitude']:.4g}")
    return text


def _ProgressLines(say: _Say, name: str, total: int, eval_cb, ckpt_cb, interval: float):
    """Callback printing :func:`progress_line` after every evaluation and checkpoint, and at
    least every ``interval`` seconds."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressLines(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0 = self.last = time.perf_counter()
            self.start = int(self.model.num_timesteps)
            self.n_evals = len(eval_cb.evaluations_timesteps)

        def _last_eval(self) -> dict[str, float] | None:
            if not eval_cb.evaluations_results or not eval_cb.rmse_history:
                return None
            rm = np.asarray(eval_cb.rmse_history[-1], dtype=float)
            return {"reward": float(np.mean(eval_cb.evaluations_results[-1])),
                    "rmse_position": float(np.sqrt(np.mean(rm[:3] ** 2))),
                    "rmse_attitude": float(np.sqrt(np.mean(rm[3:] ** 2)))}

        def _on_step(self) -> bool:
            now = time.perf_counter()
            events = []
            if len(eval_cb.evaluations_timesteps) > self.n_evals:
                self.n_evals = len(eval_cb.evaluations_timesteps)
                events.append("eval")
            if ckpt_cb.n_calls % ckpt_cb.save_freq == 0:
                events.append("checkpoint")
            if events or now - self.last >= interval:
                self.last = now
                say(progress_line(name, int(self.model.num_timesteps), total, self.start,
                                  now - self.t0, self._last_eval() if "eval" in events else None,
                                  "+".join(events)))
            return True

    return ProgressLines()


def _read_evaluations(npz: Path, upto: int) -> dict[str, np.ndarray]:
    """``EvalCallback``'s ``evaluations.npz`` up to step ``upto`` (errors name the file)."""
    import zipfile

    try:
        with np.load(npz) as data:
            keep = data["timesteps"] <= upto
            return {k: data[k][keep] for k in ("timesteps", "results", "ep_lengths")}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise RunFileError(npz, f"evaluation history is corrupt ({type(exc).__name__}: {exc})") from None
    except KeyError as exc:
        raise RunFileError(npz, f"evaluation history lacks the array {exc}") from None


def _copy_parent(src: Path, dest: Path) -> None:
    """Copy a published run folder (``--trained-agent``) into the run's ``parent/``."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("model.zip", "config.json", "vecnormalize.pkl", "learning_curve.csv"):
        if (src / name).exists():
            shutil.copyfile(src / name, dest / name)


def _parent_record(args: TrainArgs, parent_dir: Path) -> dict[str, Any]:
    """What ``config.json`` says of the ``--trained-agent`` parent (its totals include its own
    parents: chains add up)."""
    cfg = read_json(parent_dir / "config.json", what="trained-agent config")
    tr = cfg.get("training", {})
    return {"path": args.trained_agent, "run": cfg.get("run"),
            "total_timesteps": int(tr.get("total_timesteps", tr.get("num_timesteps", 0))),
            "total_wall_time_s": float(tr.get("total_wall_time_s", tr.get("wall_time_s", 0.0))),
            "total_warmstart_steps": int(tr.get("total_warmstart_steps",
                                                tr.get("warmstart_steps", 0))),
            "config": cfg}  # the parent's whole config.json (args, hyperparams, provenance)


def _joined_curve(parent_dir: Path, own: Path, offset: int):
    """The parent's learning curve followed by this run's, shifted by the parent's steps."""
    import pandas as pd

    parts = []
    if (parent_dir / "learning_curve.csv").exists():
        parts.append(pd.read_csv(parent_dir / "learning_curve.csv", comment="#"))
    if own.exists():
        df = pd.read_csv(own, comment="#")
        df["timesteps"] = df["timesteps"] + offset
        parts.append(df)
    return pd.concat(parts, ignore_index=True) if parts else None


def publish(args: TrainArgs, run_dir: Path, config: dict[str, Any], progress: dict[str, Any]) -> Path:
    """Copy the final artefacts of ``run_dir`` to ``args.publish_dir`` (``<models_dir>/<run>/``),
    atomically per file, and return that folder.

    Replaces what the folder holds (an artefact this run does not have, e.g. a
    ``vecnormalize.pkl`` of an earlier PPO run, is removed); ``main`` refuses to get here onto
    an existing published run without ``overwrite`` (:func:`check_outputs`), a direct call is
    the caller's explicit choice.
    """
    dest = args.publish_dir
    dest.mkdir(parents=True, exist_ok=True)
    parent = config.get("trained_agent")
    curve = run_dir / "eval" / "learning_curve.csv"
    for src, name in ((run_dir / "final_model.zip", "model.zip"),
                      (run_dir / "vecnormalize.pkl", "vecnormalize.pkl"),
                      (curve, "learning_curve.csv")):
        if parent and name == "learning_curve.csv":
            continue
        if src.exists():
            tmp = dest / f".{name}.tmp"
            shutil.copyfile(src, tmp)
            os.replace(tmp, dest / name)
        else:
            (dest / name).unlink(missing_ok=True)  # stale, of an earlier run
    progress = dict(progress)
    if parent:
        joined = _joined_curve(run_dir / "parent", curve, parent["total_timesteps"])
        if joined is not None:
            write_csv_atomic(joined, dest / "learning_curve.csv", config["provenance"],
                             notes={"run": args.name, "columns": "EvalCallback on the training "
                                    "scenario; the --trained-agent parent's rows first, this "
                                    "run's shifted by the parent's total_timesteps"})
    progress.update(
        total_timesteps=int(progress.get("num_timesteps", 0)) + (parent or {}).get("total_timesteps", 0),
        total_wall_time_s=float(progress.get("wall_time_s", 0.0)) + (parent or {}).get("total_wall_time_s", 0.0),
        total_warmstart_steps=int(progress.get("warmstart_steps", 0))
        + (parent or {}).get("total_warmstart_steps", 0))
    cfg = dict(config, training=progress)
    write_text_atomic(dest / "config.json", json.dumps(cfg, indent=2, default=str) + "\n")
    return dest


def parse(argv: Sequence[str] | None) -> TrainArgs:
    return parse_dataclass_args(TrainArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


def cli(argv: Sequence[str] | None = None) -> int:
    """The command line: a refusal (:class:`RunFileError`, an existing output without
    ``--overwrite``, a missing checkpoint) prints ``error: <message>`` and exits with 2."""
    args = parse(argv)
    try:
        main(args)
    except (RunFileError, FileExistsError, FileNotFoundError) as exc:
        print(f"python -m {MODULE}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
