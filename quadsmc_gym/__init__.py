"""quadsmc-gym: the disturbed 6-DoF quadrotor of Alattas et al. (Sensors 2022) as a
Gymnasium benchmark.

Importing the package registers ``QuadSMC-v0``::

    import gymnasium as gym
    import quadsmc_gym  # noqa: F401
    env = gym.make("QuadSMC-v0", scenario="paper-abrupt")

and ``QuadSMC-Residual-v0``.  An episode lasts its scenario's ``duration / control_dt``
control steps (2000 by default); the env truncates itself there and reports the number as
``env.spec.max_episode_steps``, so no ``max_episode_steps`` is registered (a fixed one would
cut longer scenarios).  ``gym.make(..., max_episode_steps=N)`` adds Gymnasium's ``TimeLimit``
(episodes of ``min(N, duration / control_dt)`` steps).

The held-out generalisation suite (``suite-*`` scenarios, :data:`SUITE`) and its training
mixture ``suite-train`` are in :mod:`quadsmc_gym.suite`.

The names of the state, input, observation and output layouts (``AXES``, ``OBS``, ``POS``,
...) are in :mod:`quadsmc_gym.layout`.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from . import disturbances, layout, references, rotor, suite
from .env import QuadSMCEnv
from .layout import AXES, INPUT_NAMES, OBS, POS, STATE_NAMES, VEL
from .params import PAPER, PRESETS, REFERENCE, QuadParams, get_preset
from .scenarios import Scenario, get_scenario, register_scenario, scenario_names
from .simulator import ActionBounds, Limits, RewardConfig, Simulator
from .suite import SUITE

__version__ = "0.1.0"

__all__ = [
    "AXES", "INPUT_NAMES", "OBS", "POS", "STATE_NAMES", "VEL", "QuadSMCEnv", "PAPER", "PRESETS",
    "REFERENCE", "QuadParams", "get_preset", "Scenario", "get_scenario", "register_scenario",
    "scenario_names", "ActionBounds", "Limits", "RewardConfig", "Simulator", "disturbances",
    "layout", "references", "rotor", "suite", "SUITE", "__version__",
]

if "QuadSMC-v0" not in registry:
    register(
        id="QuadSMC-v0",
        entry_point="quadsmc_gym.env:QuadSMCEnv",
        vector_entry_point="quadsmc_gym.vector:QuadSMCVectorEnv",
    )

if "QuadSMC-Residual-v0" not in registry:
    register(
        id="QuadSMC-Residual-v0",
        entry_point="quadsmc_gym.wrappers:make_residual_env",
        vector_entry_point="quadsmc_gym.residual_vector:QuadSMCResidualVectorEnv",
    )
