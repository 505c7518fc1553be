"""Shared fixtures of the environment-package tests.

* ``preset``: both parameter presets of docs/design.md (``paper``, ``reference``).
* ``distinct_params``: a made-up parameter set in which every coefficient of eq. (3) has a
  different value (all three inertias, drags and friction factors differ), so that a swapped
  index or a wrong inertia in any coupling term changes the result.  Neither preset can do
  that alone: ``paper`` has ``I_xx = I_yy = I_zz`` (all rho_4, rho_7, rho_10 are zero) and
  ``reference`` has ``I_xx = I_yy`` (rho_10 = 0, equal x/y drags).
* ``rng``: a fresh seeded generator per test (no global RNG anywhere).
* ``make_sim``: a :class:`~quadsmc_gym.simulator.Simulator` of a named scenario, reset.

Hypothesis runs a modest number of examples with no deadline (the first call of a numba
function loads it from the cache, which would trip the default 200 ms deadline).

Under ``pytest -n`` the controller first fills numba's cache (``tests/_warm_numba.py``, two
processes side by side), so that the workers and the fresh interpreters the tests start load
the kernels instead of each compiling them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import quadsmc_gym
from quadsmc_gym import QuadParams, Simulator, get_scenario

settings.register_profile(
    "quadsmc",
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
settings.load_profile("quadsmc")


def pytest_configure(config: pytest.Config) -> None:
    """Under ``-n`` (in the controller, before the workers start): warm numba's cache."""
    if (hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None)
            or config.option.collectonly):
        return
    script = Path(__file__).with_name("_warm_numba.py")
    procs = [subprocess.Popen([sys.executable, str(script), part], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
             for part in ("single", "vector")]
    for proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:  # the tests that need those kernels compile them and fail
            print(f"numba cache warm-up failed ({proc.args[-1]}):\n{err[-2000:]}",
                  file=sys.stderr)

DISTINCT_PARAMS = QuadParams(
    mass=0.7,
    gravity=9.81,
    inertia=(2.1e-3, 3.7e-3, 5.3e-3),
    k_fd=(4.1e-2, 6.3e-2, 8.9e-2),
    k_fa=(1.3e-3, 2.9e-3, 4.7e-3),
    arm_length=0.23,
    rotor_inertia=3.1e-4,
    yaw_coefficient=7.9e-3,
    name="distinct",
)
"""Every coefficient different (see the module docstring); not a physical vehicle."""


@pytest.fixture(params=["paper", "reference"])
def preset(request) -> QuadParams:
    """Each parameter preset in turn."""
    return quadsmc_gym.get_preset(request.param)


@pytest.fixture
def distinct_params() -> QuadParams:
    return DISTINCT_PARAMS


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20220613)


@pytest.fixture
def make_sim():
    """``make_sim(name, num=1, seed=0, saturate=True, **scenario_overrides)`` -> reset sim."""

    def _make(name: str = "paper-nominal", num: int = 1, seed: int = 0, saturate: bool = True,
              **overrides) -> Simulator:
        sim = Simulator(get_scenario(name, **overrides), num, saturate=saturate)
        sim.reset([np.random.default_rng(seed + i) for i in range(num)])
        return sim

    return _make
