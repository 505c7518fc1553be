"""Timed training runs: a residual PPO recipe trained for a wall-time budget and evaluated on a
schedule of training seconds (what ``python -m experiments.time_to_target`` and the benchmark's
``training`` section measure)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from .._provenance import resolve_out

ENV_ID = "QuadSMC-Residual-v0"


def recipe_path(name: str):
    """``experiments/hyperparams/<name>.yml``, or ``name`` itself if it is a file."""
    from .hyperparams import HYPERPARAMS_DIR

    path = resolve_out(name)
    return path if path.is_file() else HYPERPARAMS_DIR / f"{name}.yml"


def load_recipe(name: str):
    """The resolved ``QuadSMC-Residual-v0`` block of recipe ``name``
    (:class:`experiments._training.hyperparams.Recipe`); ``ValueError`` for what the timed
    runs do not implement (training wrappers, recipe callbacks other than ``ResidualInit``), which
    would be ignored silently otherwise."""
    from .hyperparams import load_block, resolve

    recipe = resolve(load_block(recipe_path(name), ENV_ID))
    if recipe.env_wrapper:
        raise ValueError(f"recipe {name!r}: env_wrapper is not supported by the timed runs")
    if (recipe.warmstart_steps or recipe.actor_delay or recipe.actor_average
            or recipe.imitation is not None or recipe.callbacks):
        raise ValueError(f"recipe {name!r}: only the ResidualInit callback is supported by "
                         "the timed runs")
    return recipe


class _NormalizedPolicy:
    """``predict`` of ``model`` on observations normalised by the training ``VecNormalize``."""

    def __init__(self, model, vecnorm) -> None:
        self.model, self.vecnorm = model, vecnorm

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        o = np.asarray(obs, dtype=np.float32)
        if self.vecnorm is not None:
            o = self.vecnorm.normalize_obs(o)
        return self.model.predict(o, deterministic=True)


def evaluate_rmse(policy, scenario: str = "paper-abrupt", seed: int = 0) -> tuple[float, bool]:
    """RMSE over all six axes of one deterministic episode of ``policy`` on ``scenario`` and
    whether it failed."""
    import gymnasium as gym

    import quadsmc_gym  # noqa: F401
    from baselines import group_rmse, metrics
    from baselines.evaluation import rollout
    from quadsmc_gym import AXES

    env = gym.make(ENV_ID, scenario=scenario)
    frame = rollout(env, policy, seed)
    env.close()
    m = metrics(frame).iloc[0]
    return float(group_rmse(m, "rmse", AXES)), bool(m["failed"])


def train_run(recipe: str, seed: int, budget_s: float, eval_every_s: float = 5.0,
              torch_threads: int = 1) -> list[dict[str, Any]]:
    """One timed run of ``recipe``: ``budget_s`` seconds of training wall time, the
    deterministic policy evaluated on ``paper-abrupt`` at 0 s (the expert: the residual starts
    at zero) and every ``eval_every_s`` seconds of training time, the clock stopped while it
    evaluates; the evaluation rows ``(recipe, seed, train_s, steps, rmse, failed)``, the last
    one with the final policy's ``paper-nominal`` RMSE and failure added."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from .callbacks import residual_init
    from .core import make_venv

    torch.set_num_threads(torch_threads)
    rec = load_recipe(recipe)
    norm_kw = rec.normalize
    n_envs = rec.n_envs
    venv = make_venv(ENV_ID, rec.env_kwargs, None, n_envs, seed, None, vec_env=rec.vec_env,
                     stagger=rec.stagger_starts, info_keys=())
    policy, hp = rec.policy, dict(rec.algo_kwargs)
    vecnorm = None
    if norm_kw is not None:
        venv = vecnorm = VecNormalize(venv, **norm_kw)
    model = PPO(policy, venv, seed=seed, device="cpu", verbose=0, **hp)
    if rec.residual_init:
        residual_init(model, "ppo", rec.residual_log_std)
    pol = _NormalizedPolicy(model, vecnorm)
    rows: list[dict[str, Any]] = []
    budget = float(budget_s)

    def record(train_s: float) -> None:
        if vecnorm is not None:
            vecnorm.training = False
        rmse, failed = evaluate_rmse(pol, "paper-abrupt", seed)
        if vecnorm is not None:
            vecnorm.training = True
        rows.append({"recipe": recipe, "seed": seed, "train_s": train_s,
                     "steps": int(model.num_timesteps), "rmse": rmse, "failed": failed})

    class Clock(BaseCallback):
        """Stops training after the recipe's budget of training time; evaluates on a
        schedule."""

        def _on_training_start(self) -> None:
            self.paused = 0.0
            self.t0 = time.perf_counter()
            self.next_eval = eval_every_s

        def elapsed(self) -> float:
            return time.perf_counter() - self.t0 - self.paused

        def _on_step(self) -> bool:
            t = self.elapsed()
            if t >= self.next_eval or t >= budget:
                t_pause = time.perf_counter()
                record(t)
                self.paused += time.perf_counter() - t_pause
                self.next_eval += eval_every_s
            return t < budget

    record(0.0)  # the zero-initialised residual: the expert
    model.learn(total_timesteps=10**12, callback=Clock())
    rmse_n, failed_n = evaluate_rmse(pol, "paper-nominal", seed)
    rows[-1]["nominal_rmse"] = rmse_n
    rows[-1]["nominal_failed"] = failed_n
    venv.close()
    return rows


def time_to(rows: list[dict[str, Any]], target: float) -> float:
    """Training seconds of the first evaluation at or below ``target`` (``inf`` if none)."""
    return next((r["train_s"] for r in rows if r["rmse"] <= target and not r["failed"]),
                math.inf)
