"""Train a pure or residual PPO / SAC policy: ``python -m experiments.train``.

Examples (from anywhere; paths are anchored at the repository)::

    python -m experiments.train --algo ppo --residual --seed 0 --timesteps 400000
    python -m experiments.train --algo sac --no-residual --seed 1
    python -m experiments.train --algo ppo --seed 0 --resume        # continue a killed run
    python -m experiments.train --algo sac --no-residual --seed 0 \\
        --trained-agent results/models/sac-pure-s0 --hyperparams FILE   # train a policy further

A run lives in ``runs/<algo>-<resid|pure>-s<seed>/`` (gitignored):

* ``config.json`` -- the arguments, the hyperparameters actually used, provenance;
* ``checkpoints/`` -- ``CheckpointCallback`` every ``checkpoint_freq`` env steps: model,
  ``VecNormalize`` statistics (PPO) and replay buffer (SAC); ``--resume`` loads the latest and
  continues with the model's own timestep counter (``reset_num_timesteps=False``);
* ``eval/evaluations.npz`` and ``eval/learning_curve.csv`` -- ``EvalCallback`` on the training
  scenario every ``eval_freq`` steps (one deterministic episode: the paper scenarios are
  deterministic), with the eval episode's tracking RMSE recorded from ``info["error"]``;
* ``monitor/`` -- per-env ``Monitor`` CSVs; ``tb/`` -- TensorBoard logs;
* ``final_model.zip`` (+ ``vecnormalize.pkl``) and ``progress.json`` (timesteps, wall time,
  resumes).  With the ``actor_average`` hyperparameter the final model's policy is the average
  of its weights (SWA or EMA, :class:`ActorAverage`; saved with every checkpoint as
  ``rl_model_actor_average_<steps>_steps.pt``) and the raw last policy is
  ``final_model_raw.zip``; the learning curve is always the raw policy's.

With ``--publish`` (default) the final artefacts are copied to ``results/models/<run>/``:
``model.zip``, ``vecnormalize.pkl`` (PPO), ``config.json``, ``learning_curve.csv``.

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
import yaml

from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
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
    """Folder of the run folders (relative to the repository root)."""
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
    """Show SB3's progress bar (needs tqdm and rich)."""
    publish: bool = True
    """Copy the final artefacts to ``results/models/<run>/``."""
    models_dir: str = "results/models"
    """Where ``publish`` copies to (relative to the repository root)."""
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


# ---- hyperparameters (rl-zoo3 format) --------------------------------------------------------
def load_hyperparams(args: TrainArgs) -> dict[str, Any]:
    """The hyperparameter block of ``args.env`` from the algo's YAML file (a copy)."""
    path = Path(args.hyperparams) if args.hyperparams else HYPERPARAMS_DIR / f"{args.algo}.yml"
    path = path if path.is_absolute() else resolve_out(path)
    with open(path, encoding="utf-8") as fh:
        table = yaml.safe_load(fh)
    if args.env not in table:
        raise ValueError(f"{path} has no entry for env id {args.env!r} (has {sorted(table)})")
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
              monitor_dir: Path | None, append_monitor: bool = False):
    """``n_envs`` ``gym.make(env_id, **env_kwargs)`` in a ``DummyVecEnv``, each wrapped by the
    rl-zoo3 ``env_wrapper`` spec and then a ``Monitor`` (outermost: it records the episodes and
    rewards the agent sees), seeded ``seed, seed + 1, ...``."""
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    import quadsmc_gym  # noqa: F401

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


def _latest_checkpoint(ckpt_dir: Path) -> tuple[int, Path] | None:
    """The newest *complete* checkpoint: the one named by ``latest.json`` (written atomically
    after the model, VecNormalize and replay buffer files), else the highest step count."""
    marker = ckpt_dir / "latest.json"
    if marker.exists():
        steps = int(json.loads(marker.read_text())["steps"])
        path = ckpt_dir / f"rl_model_{steps}_steps.zip"
        if path.exists():
            return steps, path
    best = None
    for p in ckpt_dir.glob("rl_model_*_steps.zip"):
        try:
            steps = int(p.stem.split("_")[-2])
        except ValueError:
            continue
        if best is None or steps > best[0]:
            best = (steps, p)
    return best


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
    latest = _latest_checkpoint(ckpt_dir) if args.resume else None
    if args.resume and latest is None:
        raise FileNotFoundError(f"--resume: no checkpoint in {ckpt_dir}")
    if not args.resume and run_dir.exists():
        shutil.rmtree(run_dir)  # a fresh run never mixes with an old one
    run_dir.mkdir(parents=True, exist_ok=True)
    prog_path = run_dir / "progress.json"
    progress = json.loads(prog_path.read_text()) if args.resume and prog_path.exists() else {
        "resumes": [], "wall_time_s": 0.0, "warmstart_steps": 0}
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
                     append_monitor=args.resume)
    eval_env = make_venv(args.env, env_kwargs, eval_wrapper_spec, 1, args.seed + 10_000, None)
    algo_cls = PPO if args.algo == "ppo" else SAC
    t_start = time.perf_counter()
    if latest is not None:
        steps0, path = latest
        if norm_kw is not None:
            venv = VecNormalize.load(str(ckpt_dir / f"rl_model_vecnormalize_{steps0}_steps.pkl"), venv)
            venv.training = True
        model = algo_cls.load(str(path), env=venv, device="cpu",
                              tensorboard_log=str(run_dir / "tb"))
        if args.algo == "sac":
            model.load_replay_buffer(str(ckpt_dir / f"rl_model_replay_buffer_{steps0}_steps.pkl"))
        progress["resumes"].append(int(model.num_timesteps))
    elif args.trained_agent:
        if norm_kw is not None:
            stats = parent_dir / "vecnormalize.pkl"
            venv = (VecNormalize.load(str(stats), venv) if stats.exists()
                    else VecNormalize(venv, **norm_kw))
            venv.training = True
        # rl-zoo3 --trained-agent: the file's hyperparameters replace the saved ones; the
        # network is the saved one (SB3 raises if policy_kwargs differ)
        over = {k: v for k, v in hp.items() if k != "policy_kwargs"}
        model = algo_cls.load(str(parent_dir / "model.zip"), env=venv, device="cpu",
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
        data = np.load(npz)
        keep = data["timesteps"] <= latest[0]
        previous = {k: data[k][keep] for k in ("timesteps", "results", "ep_lengths")}
        rm = run_dir / "eval" / "rmse_history.json"
        if rm.exists():
            previous["rmse"] = json.loads(rm.read_text())[: int(keep.sum())]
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
            if not saved.exists():
                raise FileNotFoundError(f"--resume: {saved} is missing (actor_average is on)")
            avg.load_state_dict(torch.load(saved, weights_only=True))
        callbacks.append(_AverageCallback(avg, avg_spec["start"],
                                          lambda m: averaged_module(m, args.algo), ckpt_cb, ckpt_dir))
    callbacks.append(_SaveRmse())  # last: its latest.json marks the checkpoint complete
    if actor_delay > 0 and args.algo == "sac":
        callbacks.append(_ActorDelay(actor_delay))
    remaining = timesteps - int(model.num_timesteps)
    if remaining > 0:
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
    if args.publish:
        publish(args, run_dir, config, progress)
    venv.close()
    eval_env.close()
    return progress


def _copy_parent(src: Path, dest: Path) -> None:
    """Copy a published run folder (``--trained-agent``) into the run's ``parent/``."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("model.zip", "config.json", "vecnormalize.pkl", "learning_curve.csv"):
        if (src / name).exists():
            shutil.copyfile(src / name, dest / name)


def _parent_record(args: TrainArgs, parent_dir: Path) -> dict[str, Any]:
    """What ``config.json`` says of the ``--trained-agent`` parent (its totals include its own
    parents: chains add up)."""
    cfg = json.loads((parent_dir / "config.json").read_text())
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
    """Copy the final artefacts of ``run_dir`` to ``results/models/<run>/`` (atomically per file)."""
    dest = resolve_out(args.models_dir) / args.name
    dest.mkdir(parents=True, exist_ok=True)
    parent = config.get("trained_agent")
    curve = run_dir / "eval" / "learning_curve.csv"
    for src, name in ((run_dir / "final_model.zip", "model.zip"),
                      (run_dir / "vecnormalize.pkl", "vecnormalize.pkl"),
                      (curve, "learning_curve.csv")):
        if src.exists() and not (parent and name == "learning_curve.csv"):
            tmp = dest / f".{name}.tmp"
            shutil.copyfile(src, tmp)
            os.replace(tmp, dest / name)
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


if __name__ == "__main__":
    main(parse(sys.argv[1:]))
