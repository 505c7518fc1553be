"""Fill numba's on-disk cache with the kernels most tests use, in two parts run side by side.

``python tests/_warm_numba.py single|vector``.  ``tests/conftest.py`` runs both parts, one
process each, before the ``pytest -n`` workers start: otherwise every worker, and every fresh
interpreter a test starts, compiles the same kernels on its own (a cold compile of the single
env's step is about two minutes).  With a warm cache each part takes a few seconds.  The part
that a test needs and these do not cover is compiled by the test, as without the warm-up.
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np

import quadsmc_gym  # noqa: F401  (registers the envs)
from quadsmc_gym import Simulator, get_scenario

SCENARIOS = ("paper-abrupt", "suite-noise")


def _episode_start(env, steps: int = 3) -> None:
    env.reset(seed=0)
    for _ in range(steps):
        env.step(env.action_space.sample())
    env.close()


def single() -> None:
    """The single env, the residual env, simulators of 1 to 300 rows (threaded from a few
    hundred) and the expert's closed loop."""
    from baselines import run_closed_loop

    for env_id in ("QuadSMC-v0", "QuadSMC-Residual-v0"):
        _episode_start(gym.make(env_id))
    for name in SCENARIOS:
        for n in (1, 4, 300):
            sim = Simulator(get_scenario(name), n)
            sim.reset([np.random.default_rng(i) for i in range(n)])
            sim.step(np.zeros((n, 6)))
    run_closed_loop("expert-sgn", "paper-abrupt", duration=0.05, n=2, seeds=[0, 1])


def vector() -> None:
    """The native vector envs (threaded from a few hundred envs)."""
    for n in (4, 300):
        _episode_start(gym.make_vec("QuadSMC-v0", num_envs=n))
    _episode_start(gym.make_vec("QuadSMC-Residual-v0", num_envs=4))


PARTS = {"single": single, "vector": vector}

if __name__ == "__main__":
    for part in sys.argv[1:]:
        PARTS[part]()
