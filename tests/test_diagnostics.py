"""quadsmc_gym.diagnostics: the compiled model of a Simulator, as the benchmarks and
verifications use it, is the simulator's own (bit for bit)."""

from __future__ import annotations

import numpy as np
import pytest

from quadsmc_gym import Simulator, get_scenario
from quadsmc_gym.diagnostics import compiled_step, plant_rhs, rk4_interval
from quadsmc_gym.layout import OUT


def _sim(n: int = 2) -> Simulator:
    sim = Simulator(get_scenario("paper-abrupt"), n)
    for i in range(n):
        sim.reset_env(i, np.random.default_rng(i))
    return sim


@pytest.mark.parametrize("threaded", [False, True])
def test_compiled_step_is_the_simulators_step(threaded):
    a, b = _sim(), _sim()
    act = np.array([[0.1, -0.2, 0.3, 0.0, 0.05, -0.1], [0.0] * 6])
    step = compiled_step(a, act, threaded=threaded)
    for _ in range(3):
        np.testing.assert_array_equal(step(), b.step(act))
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.k, b.k)
    with pytest.raises(ValueError, match="shape"):
        compiled_step(a, np.zeros((3, 6)))


def test_rk4_interval_and_rhs_are_the_simulators_model():
    sim = _sim(1)
    sc = sim.scenario
    z0 = sim.z[0].copy()
    u = np.array([0.01, -0.02, 9.0, 0.005, -0.005, 0.05])  # physical inputs
    out = sim.step(u[None], normalized=False)
    np.testing.assert_array_equal(out[0, OUT["u"]], u)  # inside the bounds: applied as given
    np.testing.assert_array_equal(rk4_interval(sim, z0, u, 0.0, sc.n_substeps), sim.z[0])
    # one RK4 step of the right-hand side by hand equals the kernel's single substep
    f, h = plant_rhs(sim), sc.control_dt
    k1 = f(0.0, z0, u)
    k2 = f(h / 2, z0 + h / 2 * k1, u)
    k3 = f(h / 2, z0 + h / 2 * k2, u)
    k4 = f(h, z0 + h * k3, u)
    np.testing.assert_allclose(rk4_interval(sim, z0, u, 0.0, 1),
                               z0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-12, atol=1e-15)
    # the disturbance is part of the right-hand side: inside the abrupt window it differs
    assert not np.allclose(f(12.0, z0, u), f(5.0, z0, u))
    with pytest.raises(ValueError, match="n_sub"):
        rk4_interval(sim, z0, u, 0.0, 0)
