"""Closed-loop runner: a batched controller on the batched simulator, recorded as a tidy
time series.

The batched fast path of the classical controllers (:func:`baselines.evaluate` is the
env-stepping path of every controller and policy; both give the same metrics)::

    from baselines import BarrierAdaptiveNTSMC, run_closed_loop, metrics
    ts = run_closed_loop(BarrierAdaptiveNTSMC, "paper-abrupt", control_dt=1e-3)
    m = metrics(ts)                      # one row per episode

At every control step ``t_k = k * control_dt`` the controller is called with the measured
state ``z(t_k)`` and ``scenario.reference.evaluate(t_k)``; its input is held over
``[t_k, t_{k+1})`` while the simulator integrates eq. (6) with RK4 at ``sim_dt``.  The
controller never sees the disturbance; the runner records it (at ``t_k``) for analysis.

An episode stops cleanly when the step from ``t_k`` ends in a non-finite state or beyond the
:class:`~quadsmc_gym.simulator.Limits` (status codes of ``quadsmc_gym.layout.TERMINATION_REASONS``),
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

from quadsmc_gym.layout import AXES, INPUT_NAMES, OUT, POS, STATE_NAMES, TERMINATION_REASONS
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
    from .registry import build_controller

    return build_controller(controller, scenario.model, scenario.control_dt)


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
    measured: bool = True,
) -> pd.DataFrame:
    """Run ``n`` episodes of ``scenario`` under ``controller`` at once; return the time series.

    Parameters
    ----------
    controller : str, controller or factory
        A registered name (:func:`baselines.controller_names`), a controller instance (``reset(num)``, ``__call__(t, state, reference)``, ``dt``
        equal to ``control_dt``), or a factory called as ``factory(params, dt=control_dt)``
        with the scenario's nominal model (:attr:`~quadsmc_gym.scenarios.Scenario.model`:
        its ``model_params``, else its plant) -- e.g. the class
        :class:`~baselines.BarrierAdaptiveNTSMC` itself or
        ``functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains(switching="tanh"))``.
        Model mismatch is a scenario whose plant differs from its model (e.g.
        ``"paper-abrupt-mass+15"``).
    scenario : str, Scenario, mapping or path
        A registered name, a :class:`~quadsmc_gym.scenarios.Scenario`, its plain data or a
        YAML / JSON scenario file (:func:`~quadsmc_gym.scenarios.get_scenario`).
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
    measured : bool
        With the scenario's ``sensor_noise``: ``True`` (default) gives the controller the
        measured state ``z + n`` (drawn per step from episode ``i``'s generator after its
        reset draws, as the env draws its measurement), ``False`` the true state.  Without
        sensor noise both are the true state.  The recorded state and errors are true.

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
    if sc.is_mixture or sc.input_delay:
        raise ValueError(f"run_closed_loop does not run {'a mixture scenario' if sc.is_mixture else 'an input delay'} "
                         f"({sc.name!r}); evaluate it through the env (baselines.evaluate)")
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
    rngs = [np.random.default_rng(s) for s in seeds]
    for i in range(n):
        sim.reset_env(i, rngs[i])
    sensor = sc.sensor_noise if (measured and sc.sensor_noise.active) else None
    ctrl.reset(n)
    z_park = np.array(sc.initial_state)
    trim = sim.u_trim

    steps = sc.max_steps
    dt = sc.control_dt
    t_grid = np.arange(steps) * dt  # the simulator's k * control_dt, bit for bit
    q_d, dq_d, ddq_d = sc.reference.evaluate(t_grid)
    signals = [s for s in getattr(ctrl, "signals", ()) if record or s in ("excursions", "Qhat")]

    # episode-major buffers (row i, step k): an episode's rows are one contiguous block, so
    # the frame is a gather, not n concatenations.  Without ``record`` only the errors are
    # kept (``z[:, POS] - q_d``, the same subtraction the full record does afterwards).
    zbuf = np.empty((n, steps, 12)) if record else None
    ebuf = None if record else np.empty((n, steps, 6))
    ubuf = np.empty((n, steps, 6))
    sbuf = {s: np.empty((n, steps, 6), dtype=np.asarray(getattr(ctrl, s)).dtype) for s in signals}
    status = np.zeros(n, dtype=np.int64)
    last = np.full(n, steps, dtype=np.int64)  # recorded rows per episode
    alive = np.ones(n, dtype=bool)
    all_alive = True

    for k in range(steps):
        z = sim.z
        if record:
            zbuf[:, k] = z
        else:
            np.subtract(z[:, POS], q_d[k], out=ebuf[:, k])
        if sensor is not None:  # one draw per row from its own generator, as the env does
            z_meas = np.stack([sensor.measure(z[i], rngs[i]) for i in range(n)])
            u = ctrl(t_grid[k], z_meas, (q_d[k], dq_d[k], ddq_d[k]))
        else:
            u = ctrl(t_grid[k], z, (q_d[k], dq_d[k], ddq_d[k]))
        for s in signals:
            sbuf[s][:, k] = getattr(ctrl, s)
        finite = np.isfinite(u).all(axis=1)
        if all_alive and finite.all():  # the common case: nothing to mask
            out = sim.step(u, normalized=False)
            ubuf[:, k] = out[:, OUT["u"]]
        else:
            bad = alive & ~finite
            if bad.any():
                status[bad] = STATUS_BAD_INPUT
                last[bad] = k + 1
                alive &= ~bad
            u_apply = np.where(alive[:, None], u, trim)
            out = sim.step(u_apply, normalized=False)
            ubuf[:, k] = np.where(bad[:, None], u, out[:, OUT["u"]])
        code = out[:, OUT["status"].start]
        if code.any():
            stop = alive & (code != 0)
            if stop.any():
                status[stop] = code[stop].astype(np.int64)
                last[stop] = k + 1
                alive &= ~stop
        if not alive.all():
            all_alive = False
            if not alive.any():
                break
            sim.z[~alive] = z_park
            ctrl.reset_rows(~alive)

    return _frame(sc, sim, ctrl, seeds, t_grid, (q_d, dq_d, ddq_d), zbuf, ebuf, ubuf, sbuf,
                  last, status, record, saturate)


def _frame(sc, sim, ctrl, seeds, t_grid, ref, zbuf, ebuf, ubuf, sbuf, last, status, record,
           saturate):
    n = len(seeds)
    steps = t_grid.shape[0]
    q_d, dq_d, ddq_d = ref
    # rows kept: episode i's first last[i] steps, episode-major (the order of the frame)
    full = bool(np.all(last == steps))
    keep = None if full else np.arange(steps)[None, :] < last[:, None]

    def rows(buf: np.ndarray) -> np.ndarray:
        """``(n, steps, ...)`` -> the kept rows ``(total, ...)``, episode-major."""
        return buf.reshape(n * steps, *buf.shape[2:]) if full else buf[keep]

    def per_step(a: np.ndarray) -> np.ndarray:
        """A per-step array ``(steps, ...)`` (the same for every episode) at the kept rows."""
        return rows(np.broadcast_to(a, (n, *a.shape)))

    cols: dict[str, np.ndarray] = {}
    cols["episode"] = np.repeat(np.arange(n, dtype=np.int64), last)
    cols["seed"] = np.repeat(np.asarray(seeds, dtype=np.int64), last)
    cols["t"] = per_step(t_grid)
    if record:
        qd = per_step(q_d)
        z = rows(zbuf)
        dqd = per_step(dq_d)
        for j, name in enumerate(STATE_NAMES):
            cols[name] = z[:, j]
        for j, a in enumerate(AXES):
            cols[f"{a}_d"] = qd[:, j]
        for j, a in enumerate(AXES):
            cols[f"d{a}_d"] = dqd[:, j]
        ddqd = per_step(ddq_d)
        for j, a in enumerate(AXES):
            cols[f"dd{a}_d"] = ddqd[:, j]
        err = z[:, 0::2] - qd
    else:
        err = rows(ebuf)
    for j, name in enumerate(columns("e")):
        cols[name] = err[:, j]
    if record:
        derr = z[:, 1::2] - dqd
        for j, name in enumerate(columns("de")):
            cols[name] = derr[:, j]
    u = rows(ubuf)
    for j, name in enumerate(INPUT_NAMES):
        cols[name] = u[:, j]
    if record:
        dist = np.empty((n, steps, 6))
        series: dict[int, np.ndarray] = {}  # deterministic disturbances are shared by all rows
        for i, d in enumerate(sim.disturbances):
            m = int(last[i])
            if id(d) not in series:
                series[id(d)] = d.evaluate(t_grid)  # elementwise in t: [:m] is evaluate(t[:m])
            dist[i, :m] = series[id(d)][:m]
        dist = rows(dist)
        for j, name in enumerate(columns("disturbance")):
            cols[name] = dist[:, j]
    for s, buf in sbuf.items():
        sig = rows(buf)
        for j, name in enumerate(columns(s)):
            cols[name] = sig[:, j]
    sat = (u <= sim.u_lo) | (u >= sim.u_hi)
    cols["n_saturated"] = sat.sum(axis=1).astype(np.int64)
    st = np.zeros(cols["episode"].shape[0], dtype=np.int64)
    st[np.cumsum(last) - 1] = status  # each episode's last row (every episode has >= 1 row)
    cols["status"] = st

    df = pd.DataFrame(cols)
    onset = [float(getattr(d, "t_on", math.inf)) for d in sim.disturbances]
    offset = [float(getattr(d, "t_off", math.inf)) for d in sim.disturbances]
    df.attrs.update(
        scenario=sc.name, control_dt=sc.control_dt, sim_dt=sc.sim_dt, duration=sc.duration,
        saturate=bool(saturate), controller=repr(ctrl), hover_thrust=sc.params.hover_thrust,
        disturbance_onset=onset, disturbance_offset=offset, steps=[int(v) for v in last],
        u_lo=[float(v) for v in sim.u_lo], u_hi=[float(v) for v in sim.u_hi],
    )
    return df
