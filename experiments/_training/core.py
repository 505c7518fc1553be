"""One training run: :class:`TrainArgs` and :func:`train` (what ``python -m experiments.train``
and ``experiments.sweep`` run).

:func:`train` resolves the hyperparameter block (:mod:`experiments._training.hyperparams`),
refuses what it must before touching a file (:mod:`experiments._training.runs`), builds the
envs and the model (fresh, resumed from a checkpoint, or continued from a published run),
trains with the evaluation, checkpoint, averaging and progress callbacks
(:mod:`experiments._training.callbacks`), saves the final model and optionally publishes it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.runfiles import (
    RunFileError,
    load_replay_buffer,
    load_sb3_model,
    load_vecnormalize,
    read_json,
    require_file,
)
from experiments._provenance import (
    command_line,
    provenance,
    report_written,
    resolve_out,
    write_csv_atomic,
    write_text_atomic,
)
from experiments._training import runs
from experiments._training.hyperparams import HYPERPARAMS_DIR, Recipe, load_block, resolve

MODULE = "experiments.train"
ALGOS = ("ppo", "sac")
RESIDUAL_ENV = "QuadSMC-Residual-v0"
PURE_ENV = "QuadSMC-v0"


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


def load_hyperparams(args: TrainArgs) -> dict[str, Any]:
    """The hyperparameter block of ``args.env`` (a copy; ``--hyperparams`` or
    ``experiments/hyperparams/<algo>.yml``), with the file's ``eval_env_wrapper`` for it."""
    path = resolve_out(args.hyperparams) if args.hyperparams else HYPERPARAMS_DIR / f"{args.algo}.yml"
    return load_block(path, args.env)


def resolve_recipe(args: TrainArgs) -> tuple[Recipe, dict[str, Any]]:
    """The resolved block of ``args`` and what ``config.json`` records of it (the block as
    written, with the ``n_envs`` and ``n_timesteps`` actually used)."""
    block = load_hyperparams(args)
    recipe = resolve(block, timesteps=args.timesteps, n_envs=args.n_envs,
                     env_kwargs=json.loads(args.env_kwargs))
    return recipe, dict(block, n_envs=recipe.n_envs, n_timesteps=recipe.timesteps)


# ---- environments -----------------------------------------------------------------------------
def make_venv(env_id: str, env_kwargs: dict[str, Any], wrapper_spec, n_envs: int, seed: int,
              monitor_dir: Path | None, append_monitor: bool = False, vec_env: str = "native",
              stagger: bool = False, info_keys: Sequence[str] | None = None):
    """``n_envs`` ``gym.make(env_id, **env_kwargs)`` in a ``DummyVecEnv``, each wrapped by the
    rl-zoo3 ``env_wrapper`` spec and then a ``Monitor`` (outermost: it records the episodes and
    rewards the agent sees), seeded ``seed, seed + 1, ...``.

    ``vec_env="native"`` (the default; the file's ``vec_env`` section) builds the same envs, when
    no ``env_wrapper`` is given and ``env_id`` is ``QuadSMC-v0`` or ``QuadSMC-Residual-v0``,
    as one native vector env (:class:`quadsmc_gym.sb3.QuadSMCSB3VecEnv`, equal to the
    ``DummyVecEnv`` bit for bit) in a ``VecMonitor``; ``"dummy"`` always builds the
    ``DummyVecEnv``.  ``stagger`` (native only): the first episode of env ``i`` starts on the
    reference at step ``i * max_steps // n_envs`` (:func:`staggered_starts`), so that envs that
    would otherwise fly the same deterministic episode in lockstep cover the whole episode in
    every rollout.  ``info_keys`` (native only): the ``info`` keys of each step (default all)."""
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    import quadsmc_gym  # noqa: F401
    from experiments._training.hyperparams import wrapper_factory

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

    wrap = wrapper_factory(wrapper_spec)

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


# ---- the run -----------------------------------------------------------------------------------
def _start_run(args: TrainArgs, recipe: Recipe, hp_used: dict[str, Any]):
    """Refuse what must be refused, then (re)create the run folder and write ``config.json``.
    Returns ``(config, progress, latest checkpoint or None)``."""
    run_dir = args.run_dir
    norm_on = recipe.normalize is not None
    # every refusal happens here, before a file is touched or a step is trained
    runs.check_outputs(args)
    latest = (runs.check_resume(args, norm_on, recipe.actor_average is not None, recipe.env_kwargs)
              if args.resume else None)
    if args.trained_agent and not args.resume:
        runs.check_trained_agent(args, resolve_out(args.trained_agent), norm_on)
    if not args.resume and run_dir.exists():
        shutil.rmtree(run_dir)  # a fresh run never mixes with an old one
    run_dir.mkdir(parents=True, exist_ok=True)
    prog_path = run_dir / "progress.json"
    progress = runs.read_progress(prog_path) if args.resume and prog_path.exists() else {
        "resumes": [], "wall_time_s": 0.0, "warmstart_steps": 0}
    config = {"args": dataclasses.asdict(args), "env_id": args.env, "env_kwargs": recipe.env_kwargs,
              "run": args.name, "hyperparams": hp_used,
              "provenance": provenance(command_line(MODULE, args), [args.seed])}
    if args.trained_agent:
        if not args.resume:
            runs.copy_parent(resolve_out(args.trained_agent), run_dir / "parent")
        config["trained_agent"] = runs.parent_record(args, run_dir / "parent")
    write_text_atomic(run_dir / "config.json", json.dumps(config, indent=2, default=str) + "\n")
    return config, progress, latest


def _build_model(args: TrainArgs, recipe: Recipe, venv, latest, progress: dict[str, Any]):
    """The model (and its env, wrapped in ``VecNormalize`` if normalisation is on): resumed
    from ``latest``, continued from ``--trained-agent``, or fresh (residual initialisation and
    SAC's expert warm start applied here, before ``learn``)."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import VecNormalize

    from experiments._training.callbacks import residual_init, warmstart_replay

    run_dir, ckpt_dir, norm_kw = args.run_dir, args.run_dir / "checkpoints", recipe.normalize
    tb = str(run_dir / "tb")
    if latest is not None:
        steps0, path = latest
        if norm_kw is not None:
            venv = load_vecnormalize(ckpt_dir / f"rl_model_vecnormalize_{steps0}_steps.pkl", venv)
            venv.training = True
        model = load_sb3_model(path, args.algo, env=venv, device="cpu", tensorboard_log=tb)
        if args.algo == "sac":
            load_replay_buffer(model, ckpt_dir / f"rl_model_replay_buffer_{steps0}_steps.pkl")
        progress["resumes"].append(int(model.num_timesteps))
    elif args.trained_agent:
        parent_dir = run_dir / "parent"
        if norm_kw is not None:  # present and readable: check_trained_agent
            venv = load_vecnormalize(parent_dir / "vecnormalize.pkl", venv)
            venv.training = True
        # rl-zoo3 --trained-agent: the file's hyperparameters replace the saved ones; the
        # network is the saved one (SB3 raises if policy_kwargs differ)
        over = {k: v for k, v in recipe.algo_kwargs.items() if k != "policy_kwargs"}
        model = load_sb3_model(parent_dir / "model.zip", args.algo, env=venv, device="cpu",
                               verbose=args.verbose, tensorboard_log=tb, **over)
        model.set_random_seed(args.seed)
        model.num_timesteps = 0  # this run's own counter (learn() resets it too)
    else:
        if norm_kw is not None:
            venv = VecNormalize(venv, **norm_kw)
        algo_cls = PPO if args.algo == "ppo" else SAC
        model = algo_cls(recipe.policy, venv, seed=args.seed, device="cpu", verbose=args.verbose,
                         tensorboard_log=tb, **recipe.algo_kwargs)
        if recipe.residual_init:
            residual_init(model, args.algo, recipe.residual_log_std)
        if args.algo == "sac" and recipe.warmstart_steps > 0:
            progress["warmstart_steps"] = warmstart_replay(
                model, venv, recipe.warmstart_steps, recipe.warmstart_noise, args.seed)[0]
        if recipe.imitation is not None:
            _imitate(args, recipe, model, venv, progress)
    return model, venv


def _imitate(args: TrainArgs, recipe: Recipe, model, venv, progress: dict[str, Any]) -> None:
    """Fit a fresh pure model's actor to the teacher (``ExpertImitation``), then save it as
    the run's checkpoint at step 0 (unless the recipe averages the actor), so that a run killed
    later resumes without fitting again."""
    from experiments._training.imitation import imitate

    if recipe.normalize is not None and recipe.normalize.get("norm_obs", True):
        raise ValueError("ExpertImitation: the recipe normalises the observations "
                         "(normalize.norm_obs); the actor is fitted on raw observations, set "
                         "normalize: \"{'norm_obs': False, ...}\" or false")
    from experiments._training.callbacks import Say

    say = Say(args.quiet)
    st = recipe.imitation
    say(f"{args.name}: imitating {st.expert} on {recipe.env_kwargs.get('scenario', 'paper-abrupt')}"
        f" ({st.rounds} rounds x {st.envs} envs, {'DAgger' if st.learner > 0 else 'DART'}) "
        f"before {recipe.timesteps} RL steps")
    record = imitate(model, recipe.imitation, recipe.env_kwargs, args.seed,
                     report=lambda line: say(f"{args.name}: {line}"))
    progress["imitation"] = record
    if recipe.actor_average is not None:  # a step-0 checkpoint would lack the average
        return
    ckpt_dir = args.run_dir / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    model.save(str(ckpt_dir / "rl_model_0_steps.zip"))
    if args.algo == "sac":
        model.save_replay_buffer(str(ckpt_dir / "rl_model_replay_buffer_0_steps.pkl"))
    if recipe.normalize is not None:
        venv.save(str(ckpt_dir / "rl_model_vecnormalize_0_steps.pkl"))
    snap = dict(progress, wall_time_s=progress["wall_time_s"] + record["wall_time_s"])
    write_text_atomic(args.run_dir / "progress.json", json.dumps(snap, indent=2) + "\n")
    write_text_atomic(ckpt_dir / "latest.json", json.dumps({"steps": 0}) + "\n")


def _eval_callback(args: TrainArgs, recipe: Recipe, eval_env, latest, config: dict[str, Any]):
    """The ``TrackingEvalCallback`` writing ``eval/learning_curve.csv``; on ``--resume`` it
    starts with the killed run's curve."""
    from experiments._training.callbacks import TrackingEvalCallback

    run_dir = args.run_dir

    def write_curve(cb) -> None:
        write_csv_atomic(cb.curve(), run_dir / "eval" / "learning_curve.csv", config["provenance"],
                         notes={"run": run_dir.name,
                                "columns": "EvalCallback on the training scenario; rmse_* over "
                                           "the eval episode's control steps"})

    cb = TrackingEvalCallback(eval_env, n_eval_episodes=1,
                              eval_freq=max(args.eval_freq // recipe.n_envs, 1),
                              log_path=str(run_dir / "eval"), best_model_save_path=None,
                              deterministic=True, render=False, verbose=0, on_curve=write_curve)
    npz = run_dir / "eval" / "evaluations.npz"
    if latest is not None and npz.exists():  # resume: keep the curve of the killed run
        previous = runs.read_evaluations(npz, latest[0])
        cb.evaluations_timesteps = [int(v) for v in previous["timesteps"]]
        cb.evaluations_results = [list(v) for v in previous["results"]]
        cb.evaluations_length = [list(v) for v in previous["ep_lengths"]]
        rm = run_dir / "eval" / "rmse_history.json"
        if rm.exists():
            hist = read_json(rm, what="eval RMSE history")
            if not isinstance(hist, list):
                raise RunFileError(rm, f"eval RMSE history must be a list, got {type(hist).__name__}")
            cb.rmse_history = [list(v) for v in hist[: len(cb.evaluations_timesteps)]]
    return cb


def _actor_average(args: TrainArgs, recipe: Recipe, model, ckpt_cb, latest):
    """The ``ActorAverage`` callback of the ``actor_average`` setting (``None`` if off), saved
    with every checkpoint; on ``--resume`` it continues the checkpoint's average."""
    import torch

    from experiments._training.callbacks import ActorAverage, averaged_module

    if recipe.actor_average is None:
        return None
    ckpt_dir = args.run_dir / "checkpoints"
    avg = ActorAverage(**recipe.actor_average, apply_at_end=False)
    avg.save_with(ckpt_cb, ckpt_dir)
    avg.bind(averaged_module(model))
    if latest is not None:
        saved = require_file(ckpt_dir / f"rl_model_actor_average_{latest[0]}_steps.pt",
                             "actor average (actor_average is on)")
        try:
            avg.load_state_dict(torch.load(saved, weights_only=True), averaged_module(model))
        except (RuntimeError, EOFError, OSError, KeyError, TypeError, ValueError,
                AttributeError) as exc:
            raise RunFileError(saved, f"actor average cannot be loaded ({type(exc).__name__}: "
                                      f"{' '.join(str(exc).split())[:200]})") from None
    return avg


def _finish(args: TrainArgs, recipe: Recipe, model, venv, eval_cb, avg, config: dict[str, Any],
            progress: dict[str, Any]) -> None:
    """Save the final model (the average, if ``avg``: the raw last policy is
    ``final_model_raw.zip``), the normalisation statistics, the eval RMSE history and
    ``progress.json`` (updated in place with the average's record)."""
    from experiments._training.callbacks import averaged_module

    run_dir = args.run_dir
    if avg is not None:
        # the raw last policy is kept in the run folder; the published model is the average
        model.save(str(run_dir / "final_model_raw.zip"))
        progress["actor_average"] = dict(recipe.actor_average, snapshots=avg.n)
        if avg.n > 0:
            avg.copy_to(averaged_module(model))
    model.save(str(run_dir / "final_model.zip"))
    if recipe.normalize is not None:
        venv.save(str(run_dir / "vecnormalize.pkl"))
    write_text_atomic(run_dir / "eval" / "rmse_history.json", json.dumps(eval_cb.rmse_history))
    write_text_atomic(run_dir / "progress.json", json.dumps(progress, indent=2) + "\n")


def train(args: TrainArgs) -> dict[str, Any]:
    """Train one run; returns ``progress.json``'s content."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

    from experiments._training.callbacks import ActorDelay, ProgressLines, Say, hms
    from experiments._training.hyperparams import import_name

    torch.set_num_threads(args.torch_threads)
    recipe, hp_used = resolve_recipe(args)
    n_envs, timesteps = recipe.n_envs, recipe.timesteps
    config, progress, latest = _start_run(args, recipe, hp_used)
    run_dir, ckpt_dir = args.run_dir, args.run_dir / "checkpoints"
    prog_path = run_dir / "progress.json"
    say = Say(args.quiet)
    venv = make_venv(args.env, recipe.env_kwargs, recipe.env_wrapper, n_envs, args.seed,
                     run_dir / "monitor", append_monitor=args.resume, vec_env=recipe.vec_env,
                     stagger=recipe.stagger_starts)
    eval_env = make_venv(args.env, recipe.env_kwargs, recipe.eval_env_wrapper, 1,
                         args.seed + 10_000, None)
    t_start = time.perf_counter()
    model, venv = _build_model(args, recipe, venv, latest, progress)
    norm_kw = recipe.normalize
    if norm_kw is not None:
        from stable_baselines3.common.vec_env import VecNormalize

        eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                **{k: v for k, v in norm_kw.items() if k not in ("norm_reward", "training")})
    eval_cb = _eval_callback(args, recipe, eval_env, latest, config)
    ckpt_cb = CheckpointCallback(save_freq=max(args.checkpoint_freq // n_envs, 1),
                                 save_path=str(ckpt_dir), name_prefix="rl_model",
                                 save_replay_buffer=args.algo == "sac",
                                 save_vecnormalize=norm_kw is not None)

    class SaveRmse(BaseCallback):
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
                runs.prune_checkpoints(ckpt_dir)
            return True

    if latest is not None:  # keep the eval / checkpoint grid of the killed run
        eval_cb.n_calls = ckpt_cb.n_calls = int(model.num_timesteps) // n_envs
    avg = _actor_average(args, recipe, model, ckpt_cb, latest)
    callbacks = [eval_cb, ckpt_cb] + ([avg] if avg is not None else [])
    callbacks.append(SaveRmse())  # after the average: its latest.json marks the checkpoint complete
    if recipe.actor_delay > 0 and args.algo == "sac":
        callbacks.append(ActorDelay(recipe.actor_delay))
    callbacks += [import_name(name, "callback")(**kw) for name, kw in recipe.callbacks]
    start_steps = int(model.num_timesteps)
    say(f"{'resuming' if latest is not None else 'training'} {args.name}: {args.algo.upper()} on "
        f"{args.env}, {timesteps} steps" + (f" from step {start_steps}" if start_steps else "")
        + f", {n_envs} env(s); run folder {say.path(run_dir)}")
    if timesteps > start_steps:
        if not args.quiet and not args.progress_bar:
            callbacks.append(ProgressLines(say, args.name, timesteps, eval_cb, ckpt_cb,
                                           args.progress_interval))
        model.learn(total_timesteps=timesteps - start_steps, callback=CallbackList(callbacks),
                    reset_num_timesteps=latest is None, progress_bar=args.progress_bar,
                    tb_log_name="tb")
    wall = time.perf_counter() - t_start
    progress.update(num_timesteps=int(model.num_timesteps), wall_time_s=progress["wall_time_s"] + wall,
                    n_envs=n_envs, timesteps_target=timesteps, finished=True)
    _finish(args, recipe, model, venv, eval_cb, avg, config, progress)
    say(f"finished {args.name}: {progress['num_timesteps']} steps in {hms(wall)}")
    written = [p for p in (run_dir / "final_model.zip", run_dir / "final_model_raw.zip",
                           run_dir / "vecnormalize.pkl", run_dir / "eval" / "learning_curve.csv",
                           prog_path, run_dir / "config.json") if p.exists()]
    if args.publish:
        dest = runs.publish(args, run_dir, config, progress)
        written += sorted(p for p in dest.iterdir() if p.is_file())
    report_written(written, quiet=args.quiet, file=sys.stderr)
    venv.close()
    eval_env.close()
    return progress
