"""Section ``accuracy``: RK4 against ``scipy.integrate.solve_ivp`` (DOP853) on the kernel's own
right-hand side."""

from __future__ import annotations

import math
import warnings

import numpy as np

from .common import BenchArgs, Row
from .expert import expert_factory


def bench_accuracy(args: BenchArgs) -> list[Row]:
    """Integration accuracy on ``paper-nominal`` (``accuracy_duration`` s), unsaturated, driven
    by the tanh expert at 100 Hz: its recorded input ``u_k`` is held over each 10 ms interval
    ``[t_k, t_{k+1})`` by RK4 and by ``solve_ivp(method="DOP853", rtol=1e-11, atol=1e-12)``,
    both on the kernel's own right-hand side (eq. (6) and the disturbance).  Values are the
    max abs state error over the run and all 12 states (units of the worst state).

    * *per interval*: each 10 ms interval starts from the RK4 state at ``t_k`` (so the errors
      do not compound); RK4 at 0.5 to 10 ms against DOP853; the ratio of consecutive step
      sizes gives the observed order (4 for RK4).  This is the integrator's error per control
      step, what a controller that re-measures the state every step sees.
    * *closed loop*: the expert run again with DOP853 as the plant, against the RK4 run.
    * *open-loop replay*: the recorded inputs replayed through DOP853 from ``z(0)``.  On
      ``paper`` parameters the attitude drag ``-K_fa phi'^2 / I_xx`` (``K_fa / I_xx = 14.5``)
      amplifies a difference at ``phi' < 0`` by ``exp(29 |phi'| t)``: open loop, any two
      integrators (RK4 at 0.5 ms too) separate from ~1e-11 to O(1) within 2-3 s, so the 20 s
      figure measures that amplification, not the integrator."""
    from scipy.integrate import solve_ivp

    from baselines import run_closed_loop
    from quadsmc_gym import Simulator, get_scenario
    from quadsmc_gym.diagnostics import plant_rhs, rk4_interval
    from quadsmc_gym.layout import INPUT_NAMES, STATE_NAMES

    fac = expert_factory()
    sc = get_scenario("paper-nominal", duration=args.accuracy_duration)
    ts = run_closed_loop(fac, sc, record=True)
    z_rk = ts[list(STATE_NAMES)].to_numpy()
    u_rec = ts[list(INPUT_NAMES)].to_numpy()
    t = ts["t"].to_numpy()
    m = len(t)
    sim = Simulator(sc, 1, saturate=False)
    sim.reset_env(0, np.random.default_rng(0))
    rhs = plant_rhs(sim)
    dt_ctrl = sc.control_dt

    def dop(z0, k, uk):
        sol = solve_ivp(rhs, (t[k], t[k] + dt_ctrl), z0, method="DOP853", rtol=1e-11,
                        atol=1e-12, args=(uk,))
        return sol.y[:, -1]

    def rk4(z0, k, n_sub):
        return rk4_interval(sim, z0, u_rec[k], t[k], n_sub)

    def worst(err: np.ndarray) -> tuple[float, str]:
        per_state = err.max(axis=0)
        j = int(np.argmax(per_state))
        return float(per_state[j]), STATE_NAMES[j]

    # the RK4 replay at the env's 1 ms reproduces the runner's states (same kernel, same input)
    replay = np.empty_like(z_rk)
    replay[0] = z_rk[0]
    for k in range(m - 1):
        replay[k + 1] = rk4(replay[k], k, sc.n_substeps)
    same = np.array_equal(replay, z_rk)

    ref_next = np.array([dop(z_rk[k], k, u_rec[k]) for k in range(m - 1)])
    rows: list[Row] = []
    prev: tuple[float, float] | None = None
    ref_label = ""
    for n_sub in (20, 10, 5, 2, 1):
        h = dt_ctrl / n_sub
        err = np.abs(np.array([rk4(z_rk[k], k, n_sub) for k in range(m - 1)]) - ref_next)
        value, state = worst(err)
        label = f"per interval: RK4 h = {1e3 * h:g} ms vs DOP853"
        note = f"worst state {state}"
        if n_sub == sc.n_substeps:
            ref_label = label
            note += ("; the runner's RK4 states replayed bit for bit" if same else
                     "; WARNING: the replay differs from the runner's states")
        if prev is not None and prev[1] > 0 and value > 0:
            note += f"; observed order log(e/e_prev)/log(h/h_prev) = " \
                    f"{math.log(value / prev[1]) / math.log(h / prev[0]):.2f}"
        prev = (h, value)
        rows.append(Row("accuracy", label, value, value, value, "max abs",
                        reference=(n_sub == sc.n_substeps), note=note))

    # closed loop with DOP853 as the plant
    ctrl = fac(sc.params, dt=dt_ctrl)
    ctrl.reset(1)
    q_d, dq_d, ddq_d = sc.reference.evaluate(t)
    z = z_rk[0].copy()
    z_cl = np.empty_like(z_rk)
    for k in range(m):
        z_cl[k] = z
        uk = ctrl(t[k], z[None], (q_d[k], dq_d[k], ddq_d[k]))[0]
        if k < m - 1:
            z = dop(z, k, uk)
    value, state = worst(np.abs(z_cl - z_rk))
    rows.append(Row("accuracy", f"closed loop: expert with a DOP853 plant vs with RK4 1 ms, "
                    f"{sc.duration:g} s", value, value, value, "max abs", vs=ref_label,
                    note=f"worst state {state}"))

    # open-loop replay of the recorded inputs (as asked; ill-conditioned, see the docstring)
    z = z_rk[0].copy()
    z_ol = np.empty_like(z_rk)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        for k in range(m):
            z_ol[k] = z
            if k < m - 1:
                z = dop(z, k, u_rec[k]) if np.all(np.isfinite(z)) else z
    err = np.abs(z_ol - z_rk)
    err = np.where(np.isfinite(err), err, np.inf)
    for horizon in sorted({min(1.0, sc.duration), sc.duration}):
        kmax = min(m, int(round(horizon / dt_ctrl)) + 1)
        value, state = worst(err[:kmax])
        rows.append(Row("accuracy", f"open-loop replay of the recorded inputs, DOP853 vs RK4 "
                        f"1 ms, over [0, {horizon:g} s]", value, value, value, "max abs",
                        vs=ref_label, note=f"worst state {state}; amplified open-loop "
                                           "difference (docstring), not integration error"))
    return rows
