"""Direct access to the compiled model of a :class:`~quadsmc_gym.Simulator`, for verification
and benchmarks.

The env and the simulator wrap the compiled kernel in input checks and bookkeeping; these
functions expose the kernel itself on a simulator's own arrays, so that a benchmark can time
the bare step and a verification can integrate the same right-hand side with another solver::

    from scipy.integrate import solve_ivp
    from quadsmc_gym import Simulator, get_scenario
    from quadsmc_gym.diagnostics import plant_rhs

    sim = Simulator(get_scenario("paper-nominal"), 1)
    sim.reset_env(0, np.random.default_rng(0))
    f = plant_rhs(sim)                      # dz/dt = f(t, z, u), eq. (6) + the disturbance
    sol = solve_ivp(f, (0.0, 0.01), sim.z[0], args=(np.zeros(6),), method="DOP853")

Nothing here checks its input: they are for code that already holds valid states and inputs
(for the checked path use :meth:`Simulator.step`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import _kernel
from ._layout import C_DIST, C_OMEGA_BAR, C_PARAMS, N_STATE

__all__ = ["compiled_step", "plant_rhs", "rk4_interval"]


def compiled_step(sim, action: np.ndarray, *, threaded: bool = False,
                  normalized: bool = True) -> Callable[[], np.ndarray]:
    """A no-argument callable running one compiled control step of every row of ``sim`` in
    place (RK4 substeps, observation, reward; what :meth:`Simulator.step` calls after its
    checks) with the fixed ``action`` batch ``(sim.num, sim.n_actions)``; it returns the output
    rows (layout :data:`quadsmc_gym.layout.OUT`).  ``threaded`` picks the parallel kernel (what
    the simulator uses for large batches).  For scenarios whose reference or disturbance is
    tabulated from Python callables use :meth:`Simulator.step`, which refreshes those tables."""
    a = np.ascontiguousarray(action, dtype=np.float64)
    if a.shape != (sim.num, sim.n_actions):
        raise ValueError(f"action must have shape ({sim.num}, {sim.n_actions}), got {a.shape}")
    if threaded:
        return lambda: sim.kernel_step(a, normalized)
    return lambda: _kernel.step_batch(sim.z, sim.k, sim.integ, a, sim.cfg, normalized)


def plant_rhs(sim, i: int = 0) -> Callable[[float, np.ndarray, np.ndarray], np.ndarray]:
    """``f(t, z, u) -> dz/dt`` of row ``i`` of ``sim``: the kernel's own right-hand side of
    eq. (6) with that row's parameters and disturbance ``Delta(t)``, ``u`` the six virtual
    inputs (held by the caller)."""
    row = sim.cfg[i]
    p, d, omega_bar = row[C_PARAMS:], row[C_DIST:], float(row[C_OMEGA_BAR])

    def rhs(t: float, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        delta = np.empty(6)
        out = np.empty(N_STATE)
        _kernel.disturbance(float(t), d, delta)
        _kernel.derivative(np.asarray(z, dtype=np.float64), np.asarray(u, dtype=np.float64),
                           delta, omega_bar, p, out)
        return out

    return rhs


def rk4_interval(sim, z0: np.ndarray, u: np.ndarray, t0: float, n_sub: int,
                 i: int = 0) -> np.ndarray:
    """The state after one control interval ``[t0, t0 + control_dt)`` of row ``i`` of ``sim``
    from ``z0``, by ``n_sub`` RK4 steps with the input ``u`` held (the simulator's integrator
    at step ``control_dt / n_sub``)."""
    if int(n_sub) < 1:
        raise ValueError(f"n_sub must be an integer >= 1, got {n_sub!r}")
    z = np.asarray(z0, dtype=np.float64)[None]
    uu = np.asarray(u, dtype=np.float64)[None]
    return _kernel.integrate(z, uu, np.array([float(t0)]), sim.cfg[i:i + 1], int(n_sub),
                             sim.control_dt / int(n_sub))[0]
