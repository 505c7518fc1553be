"""Section ``sb3``: Stable-Baselines3 PPO training throughput on the project's ``VecEnv``
against ``DummyVecEnv``."""

from __future__ import annotations

import functools
import statistics
import time

import gymnasium as gym
import numpy as np

from .common import BenchArgs, Row, measured


def _rollout_timer():
    """An SB3 callback summing the wall time of ``collect_rollouts`` (``seconds``): between
    its rollout-start and rollout-end hooks; the rest of ``learn`` is the gradient updates."""
    from stable_baselines3.common.callbacks import BaseCallback

    class RolloutTimer(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.seconds = 0.0
            self._t0 = 0.0

        def _on_rollout_start(self) -> None:
            self._t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.seconds += time.perf_counter() - self._t0

        def _on_step(self) -> bool:
            return True

    return RolloutTimer()


def bench_sb3(args: BenchArgs) -> list[Row]:
    """Stable-Baselines3 PPO training throughput (``model.learn(sb3_timesteps)`` env-steps per
    wall second: rollouts and gradient updates; ``MlpPolicy``, ``n_steps = sb3_n_steps``,
    ``batch_size = min(64, n_steps * envs)``, 10 epochs, CPU, ``torch.set_num_threads(1)``)
    with ``sb3_envs`` envs: ``DummyVecEnv`` of ``gym.make("QuadSMC-v0")`` (the reference)
    against :class:`~quadsmc_gym.sb3.QuadSMCSB3VecEnv` (all info keys, as ``DummyVecEnv``;
    and with ``info_keys=()``).  Then the same ``VecEnv`` s stepped alone with uniform random
    actions drawn before the loop (``sb3_timesteps / envs`` steps): the env side of the
    training loop.  PPO learns from scratch in each run; its gradient updates, not the env,
    dominate the wall time, so the ``learn`` ratios are mostly noise: the rollout rows (the
    ``collect_rollouts`` part of the same runs: policy forward passes + env steps) and the
    ``VecEnv.step`` rows show what the env changes."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from quadsmc_gym.sb3 import QuadSMCSB3VecEnv

    n_envs = args.sb3_envs
    make_single = functools.partial(gym.make, "QuadSMC-v0", scenario=args.scenario)
    makers = [
        ("`DummyVecEnv` of single envs", lambda: DummyVecEnv([make_single] * n_envs)),
        ("`QuadSMCSB3VecEnv`", lambda: QuadSMCSB3VecEnv(num_envs=n_envs,
                                                        scenario=args.scenario)),
        ("`QuadSMCSB3VecEnv(info_keys=())`",
         lambda: QuadSMCSB3VecEnv(num_envs=n_envs, scenario=args.scenario, info_keys=())),
    ]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows: list[Row] = []
    try:
        batch = min(64, args.sb3_n_steps * n_envs)
        rates: list[list[float]] = [[] for _ in makers]
        rollout_rates: list[list[float]] = [[] for _ in makers]
        walls: list[list[float]] = [[] for _ in makers]
        for rep in range(args.sb3_repeats):  # interleaved: a load change hits every case
            for i, (_, make) in enumerate(makers):
                venv = make()
                venv.seed(args.seed + rep)
                model = PPO("MlpPolicy", venv, n_steps=args.sb3_n_steps, batch_size=batch,
                            seed=args.seed + rep, device="cpu", verbose=0)
                timer = _rollout_timer()
                t0 = time.perf_counter()
                model.learn(total_timesteps=args.sb3_timesteps, callback=timer)
                wall = time.perf_counter() - t0
                rates[i].append(model.num_timesteps / wall)
                rollout_rates[i].append(model.num_timesteps / timer.seconds)
                walls[i].append(wall)
                venv.close()
        for i, (label, _) in enumerate(makers):
            rows.append(measured("sb3", f"PPO.learn on {label}", rates[i], "env-steps/s",
                                 reference=(i == 0),
                                 note=f"{args.sb3_repeats} x {args.sb3_timesteps} steps, "
                                      f"median {statistics.median(walls[i]):.2f} s each"))
        for i, (label, _) in enumerate(makers):
            rows.append(measured("sb3", f"PPO rollouts alone (policy + env) on {label}",
                                 rollout_rates[i], "env-steps/s",
                                 vs=f"PPO rollouts alone (policy + env) on {makers[0][0]}",
                                 note="`collect_rollouts` time, from the rollout callbacks"))
        steps = max(1, args.sb3_timesteps // n_envs)
        for label, make in makers:
            venv = make()
            venv.seed(args.seed)
            venv.reset()
            acts = np.random.default_rng(args.seed).uniform(
                -1, 1, size=(steps, n_envs, 6)).astype(np.float32)
            t0 = time.perf_counter()
            for a in acts:
                venv.step(a)
            rate = steps * n_envs / (time.perf_counter() - t0)
            rows.append(Row("sb3", f"VecEnv.step alone on {label}", rate, rate, rate,
                            "env-steps/s", vs=f"VecEnv.step alone on {makers[0][0]}",
                            note=f"{steps} steps x {n_envs} envs, random actions"))
            venv.close()
    finally:
        torch.set_num_threads(threads)
    return rows
