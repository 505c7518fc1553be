"""Closed-loop runner: a batched controller on the batched simulator, recorded as a tidy
time series.

One code path for every controller and every table (STYLE.md 7)::

    from baselines import BarrierAdaptiveNTSMC, run_closed_loop, metrics
    ts = run_closed_loop(BarrierAdaptiveNTSMC, "paper-abrupt", control_dt=1e-3)
    m = metrics(ts)                      # one row per episode

At every control step ``t_k = k * control_dt`` the controller is called with the measured
state ``z(t_k)`` and ``scenario.reference.evaluate(t_k)``; its input is held over
``[t_k, t_{k+1})`` while the simulator integrates eq. (6) with RK4 at ``sim_dt``.  The
controller never sees the disturbance; the runner records it (at ``t_k``) for analysis.

An episode stops cleanly when the step from ``t_k`` ends in a non-finite state or beyond the
:class:`~quadsmc_gym.simulator.Limits` (status codes of ``quadsmc_gym._layout.TERMINATION_REASONS``),
or when the controller returns a non-finite input at ``t_k`` (status :data:`STATUS_BAD_INPUT`):
row ``k`` is its last row and carries the status.  A stopped row is parked (finite state, reset
controller row, trim input) so the rest of the batch runs on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from quadsmc_gym._layout import AXES, INPUT_NAMES, O_STATUS, O_U, STATE_NAMES, TERMINATION_REASONS
from quadsmc_gym.scenarios import Scenario, get_scenario
from quadsmc_gym.simulator import ActionBounds, Limits, Simulator

__all__ = ["run_closed_loop", "STATUS_BAD_INPUT", "STATUS_REASONS", "columns"]

STATUS_BAD_INPUT = 6
"""Status of a row whose controller input was non-finite (the step was not taken)."""
STATUS_REASONS: dict[int, str | None] = {**TERMINATION_REASONS,
                                         STATUS_BAD_INPUT: "non-finite control input"}


def columns(prefix: str) -> list[str]:
    """The six per-axis column names ``f"{prefix}_{axis}"`` (``prefix="u"`` gives the inputs)."""
    if prefix == "u":
        return list(INPUT_NAMES)
    return [f"{prefix}_{a}" for a in AXES]


def _resolve(controller, scenario: Scenario):
    if hasattr(controller, "reset") and not isinstance(controller, type):
        ctrl = controller
    elif callable(controller):
        ctrl = controller(scenario.params, dt=scenario.control_dt)
    else:
        raise ValueError(f"controller must be a controller or a factory(params, dt=...), "
                         f"got {controller!r}")
    dt = getattr(ctrl, "dt", None)
    if dt is not None and not math.isclose(dt, scenario.control_dt, rel_tol=1e-9):
        raise ValueError(f"controller.dt must equal control_dt={scenario.control_dt!r} (it "
                         f"integrates its internal states once per call), got {dt!r}")
    return ctrl


def run_closed_loop(
    controller: Any | Callable[..., Any],
    scenario: str | Scenario = "paper-abrupt",
    *,
    control_dt: float | None = None,
    sim_dt: float = 1e-3,
    duration: float | None = None,
    n: int = 1,
    seeds: int | Sequence[int] | None = None,
    saturate: bool = False,
    record: bool = True,
    bounds: ActionBounds | None = None,
    limits: Limits | None = None,
) -> pd.DataFrame:
    """Run ``n`` episodes of ``scenario`` under ``controller`` at once; return the time series.

    Parameters
    ----------
    controller : controller or factory
        A controller instance (``reset(num)``, ``__call__(t, state, reference)``, ``dt``
        equal to ``control_dt``), or a factory called as ``factory(params, dt=control_dt)``
        with the scenario's parameters as the nominal model -- e.g. the class
        :class:`~baselines.BarrierAdaptiveNTSMC` itself or
        ``functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains(switching="tanh"))``.
        For model mismatch pass a factory that ignores ``params``.
    scenario : str or Scenario
    control_dt : float, optional
        Controller period [s]; default the scenario's (``1e-2`` for the registered ones).
        The paper reproduction uses ``1e-3``.
    sim_dt : float
        RK4 step [s]; ``control_dt`` must be a multiple of it.
    duration : float, optional
        Episode length [s]; default the scenario's (20 s).
    n : int
        Episodes, run as one batch (row ``i`` of the simulator and of the controller).
    seeds : int or sequence of ``n`` ints, optional
        Episode ``i`` draws its disturbance and initial state from
        ``np.random.default_rng(seeds[i])``; an int ``s`` means ``s, s+1, ...``; default
        ``0..n-1``.  Deterministic scenarios ignore it.
    saturate : bool
        Clip the inputs to ``bounds`` (the env always does; the paper does not).
    record : bool
        ``True``: every column below.  ``False``: only what :func:`~baselines.metrics.metrics`
        needs (``episode, seed, t, e_*, u_*, excursions_*, Qhat_*, n_saturated, status``).
    bounds, limits
        :class:`~quadsmc_gym.simulator.ActionBounds` (saturation and the saturation count)
        and :class:`~quadsmc_gym.simulator.Limits` (episode stop).

    Returns
    -------
    pandas.DataFrame
        One row per (episode, control step ``t_k``), long in time, sorted by ``episode, t``:

        ``episode, seed, t``; the state ``x, dx, y, dy, ..., psi, dpsi`` at ``t_k``; the
        reference ``x_d..psi_d``, ``dx_d..``, ``ddx_d..``; the errors ``e_*`` (``E``, eq. (7))
        and ``de_*`` (``E'``); the applied inputs ``u_x..u_psi`` on ``[t_k, t_{k+1})``;
        ``disturbance_*`` at ``t_k``; the controller's signals when it has them (``s_*,
        sigma_*, Qhat_*, mode_*, excursions_*, u_eq_*, u_N_*``, see
        :data:`baselines.base.SIGNALS`); ``n_saturated`` (inputs at or beyond ``bounds``,
        whether or not ``saturate``); ``status`` (0, or the stop code on an episode's last
        row, :data:`STATUS_REASONS`).

        ``attrs`` holds the run's metadata: ``scenario, control_dt, sim_dt, duration,
        saturate, controller, hover_thrust, disturbance_onset, disturbance_offset`` (lists
        per episode; ``inf`` if the disturbance has no window) and ``steps`` (recorded rows
        per episode).
    """
    over: dict[str, Any] = {"sim_dt": sim_dt}
    if control_dt is not None:
        over["control_dt"] = control_dt
    if duration is not None:
        over["duration"] = duration
    sc = get_scenario(scenario, **over)
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if seeds is None:
        seeds = list(range(n))
    elif isinstance(seeds, (int, np.integer)):
        seeds = [int(seeds) + i for i in range(n)]
    else:
        seeds = [int(s) for s in seeds]
        if len(seeds) != n:
            raise ValueError(f"seeds must hold n={n} values, got {len(seeds)}")

    ctrl = _resolve(controller, sc)
    sim = Simulator(sc, n, bounds=bounds, limits=limits, saturate=saturate)
    for i in range(n):
        sim.reset_env(i, np.random.default_rng(seeds[i]))
    ctrl.reset(n)
    z_park = np.array(sc.initial_state)
    trim = sim.u_trim

    steps = sc.max_steps
    dt = sc.control_dt
    t_grid = np.arange(steps) * dt  # the simulator's k * control_dt, bit for bit
    q_d, dq_d, ddq_d = sc.reference.evaluate(t_grid)
    signals = [s for s in getattr(ctrl, "signals", ()) if record or s in ("excursions", "Qhat")]

    zbuf = np.empty((steps, n, 12))
    ubuf = np.empty((steps, n, 6))
    sbuf = {s: np.empty((steps, n, 6), dtype=np.asarray(getattr(ctrl, s)).dtype) for s in signals}
    status = np.zeros(n, dtype=np.int64)
    last = np.full(n, steps, dtype=np.int64)  # recorded rows per episode
    alive = np.ones(n, dtype=bool)

    for k in range(steps):
        z = sim.z
        zbuf[k] = z
        u = ctrl(t_grid[k], z, (q_d[k], dq_d[k], ddq_d[k]))
        for s in signals:
            sbuf[s][k] = getattr(ctrl, s)
        bad = alive & ~np.all(np.isfinite(u), axis=1)
        if bad.any():
            status[bad] = STATUS_BAD_INPUT
            last[bad] = k + 1
            alive &= ~bad
        u_apply = np.where(alive[:, None], u, trim)
        out = sim.step(u_apply, normalized=False)
        ubuf[k] = np.where(bad[:, None], u, out[:, O_U : O_U + 6])
        code = out[:, O_STATUS].astype(np.int64)
        stop = alive & (code != 0)
        if stop.any():
            status[stop] = code[stop]
            last[stop] = k + 1
            alive &= ~stop
        if not alive.all():
            if not alive.any():
                break
            sim.z[~alive] = z_park
            ctrl.reset_rows(~alive)

    return _frame(sc, sim, ctrl, seeds, t_grid, (q_d, dq_d, ddq_d), zbuf, ubuf, sbuf, last,
                  status, record, saturate)


def _frame(sc, sim, ctrl, seeds, t_grid, ref, zbuf, ubuf, sbuf, last, status, record, saturate):
    n = len(seeds)
    q_d, dq_d, ddq_d = ref
    cols: dict[str, list[np.ndarray]] = {}

    def add(name: str, values: np.ndarray) -> None:
        cols.setdefault(name, []).append(values)

    for i in range(n):
        m = int(last[i])
        add("episode", np.full(m, i, dtype=np.int64))
        add("seed", np.full(m, seeds[i], dtype=np.int64))
        add("t", t_grid[:m])
        z = zbuf[:m, i]
        u = ubuf[:m, i]
        err = z[:, 0::2] - q_d[:m]
        derr = z[:, 1::2] - dq_d[:m]
        if record:
            for j, name in enumerate(STATE_NAMES):
                add(name, z[:, j])
            for j, a in enumerate(AXES):
                add(f"{a}_d", q_d[:m, j])
            for j, a in enumerate(AXES):
                add(f"d{a}_d", dq_d[:m, j])
            for j, a in enumerate(AXES):
                add(f"dd{a}_d", ddq_d[:m, j])
        for j, name in enumerate(columns("e")):
            add(name, err[:, j])
        if record:
            for j, name in enumerate(columns("de")):
                add(name, derr[:, j])
        for j, name in enumerate(INPUT_NAMES):
            add(name, u[:, j])
        if record:
            dist = sim.disturbances[i].evaluate(t_grid[:m])
            for j, name in enumerate(columns("disturbance")):
                add(name, dist[:, j])
        for s, buf in sbuf.items():
            for j, name in enumerate(columns(s)):
                add(name, buf[:m, i, j])
        sat = (u <= sim.u_lo) | (u >= sim.u_hi)
        add("n_saturated", sat.sum(axis=1).astype(np.int64))
        st = np.zeros(m, dtype=np.int64)
        if m:
            st[-1] = status[i]
        add("status", st)

    df = pd.DataFrame({k: np.concatenate(v) for k, v in cols.items()})
    onset = [float(getattr(d, "t_on", math.inf)) for d in sim.disturbances]
    offset = [float(getattr(d, "t_off", math.inf)) for d in sim.disturbances]
    df.attrs.update(
        scenario=sc.name, control_dt=sc.control_dt, sim_dt=sc.sim_dt, duration=sc.duration,
        saturate=bool(saturate), controller=repr(ctrl), hover_thrust=sc.params.hover_thrust,
        disturbance_onset=onset, disturbance_offset=offset, steps=[int(v) for v in last],
        u_lo=[float(v) for v in sim.u_lo], u_hi=[float(v) for v in sim.u_hi],
    )
    return df
