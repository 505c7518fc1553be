"""Closed-loop tests: the sampled sliding dynamics, the paper's claims on ``paper-abrupt``,
the runner, the metrics, and SB3's ``evaluate_policy`` on ``QuadSMC-v0``.

Measured values quoted in comments come from this implementation (``paper`` preset,
``sim_dt = 1 ms``); the asserted bounds keep a margin around them.
"""

from __future__ import annotations

import functools
import math

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import quadsmc_gym  # noqa: F401
from baselines import (
    PID,
    AdaptiveNTSMC,
    BarrierAdaptiveNTSMC,
    ControllerPolicy,
    EquivalentControl,
    FixedGainNTSMC,
    NTSMCGains,
    metrics,
    run_closed_loop,
    summarize,
)
from baselines.runner import STATUS_BAD_INPUT, columns
from quadsmc_gym import INPUT_NAMES, PAPER, STATE_NAMES, get_scenario

EPS = 0.03
MU = 1.5
HOVER = PAPER.hover_thrust


def _abrupt(factory=BarrierAdaptiveNTSMC, **kw):
    kw.setdefault("control_dt", 1e-3)
    return run_closed_loop(factory, "paper-abrupt", **kw)


def _col(ts, prefix):
    return ts[columns(prefix)].to_numpy()


@pytest.fixture(scope="module")
def expert_1khz():
    """The default expert on paper-abrupt at 1 kHz (control_dt = sim_dt)."""
    return _abrupt()


# ---- the sampled closed loop: sigma' = kappa Delta - (Qhat + mu) sw(sigma) ----------------
def _sigma_residual(ts, kappa=1.0, h=None, flip=False):
    """(sigma_{k+1} - sigma_k)/dt minus the predicted sigma' at t_k, per sample and axis.

    The disturbance is known to the test (recorded by the runner, never given to the
    controller).  Intervals containing a jump of the disturbance (t_on, t_off) are left out:
    the RK4 stages inside them see both sides of the jump.
    """
    dt = ts.attrs["control_dt"]
    t = ts["t"].to_numpy()
    sigma, qhat, delta = _col(ts, "sigma"), _col(ts, "Qhat"), _col(ts, "disturbance")
    sw = np.sign(sigma) if h is None else np.tanh(sigma / h)
    robust = (qhat + MU) * sw
    pred = kappa * delta - (-robust if flip else robust)
    res = np.diff(sigma, axis=0) / dt - pred[:-1]
    keep = np.ones(len(t) - 1, dtype=bool)
    for tj in (ts.attrs["disturbance_onset"][0], ts.attrs["disturbance_offset"][0]):
        keep &= ~((t[:-1] < tj) & (tj <= t[1:]))
    return res[keep]


# Why O(dt), and the bound.  With the input held over [t_k, t_k + dt), the surface obeys
# s' = g(t) := kappa (lam E' + f(z) + b(z) u_k + Delta - q_d'') with g(t_k) = kappa Delta(t_k)
# - alpha sig(s_k)^(p/q) - (Qhat_k + mu) sw(sigma_k) by construction of u_k, and the
# controller's forward-Euler integral adds exactly alpha sig(s_k)^(p/q) dt to sigma.  So
#     residual_k = (1/dt) int_0^dt (g(t_k + tau) - g(t_k)) dtau,   |residual_k| <= dt/2 sup|g'|
# (plus the RK4 error, O(dt^4)).  g' is dominated on the attitude axes by the drag term
# 2 rho_5 phi' phi'' of eq. (6) (|rho_5| = 14.5 for Table 2, |phi'| <~ 1.5 rad/s, |phi''| <~ 4
# rad/s^2 here, so sup|g'| <~ 200) and on z by b' u_z ~ g (|phi'| + |theta'|).  Hence the
# bound RES_BOUND * dt with RES_BOUND = 100 (dt/2 * 200); measured max |residual| / dt: 42
# (barrier, sgn), 34 (literal), 12 (tanh), 82 (fixed gain Q = 2.5), 44 (adaptive).
# A sign error in the robust term would make the residual 2 (Qhat + mu) >= 3 at every sgn
# sample (checked below against the flipped prediction), a missing 1/c2 in the literal law a
# residual (1 - c2) * Delta ~ 0.5: both are far beyond the bound.
RES_BOUND = 100.0


@pytest.mark.parametrize(
    ("name", "factory", "kappa", "h", "bound"),
    [
        ("barrier", BarrierAdaptiveNTSMC, 1.0, None, RES_BOUND),
        ("literal", functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains(surface="literal")),
         0.5, None, RES_BOUND),
        ("tanh", functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains(switching="tanh")),
         1.0, 0.01, RES_BOUND),
        ("fixed", FixedGainNTSMC, 1.0, None, 1.5 * RES_BOUND),
        ("adaptive", AdaptiveNTSMC, 1.0, None, RES_BOUND),
    ],
)
def test_sampled_sigma_dynamics(name, factory, kappa, h, bound):
    ts = _abrupt(factory, sim_dt=1e-3, duration=12.0)  # covers the onset of the burst
    dt = 1e-3
    res = _sigma_residual(ts, kappa=kappa, h=h)
    assert np.abs(res).max() <= bound * dt
    # the test can fail: the same data against a flipped robust term misses by >= 2 mu
    wrong = _sigma_residual(ts, kappa=kappa, h=h, flip=True)
    assert np.abs(wrong).max() > 20 * bound * dt
    if h is None:
        assert np.abs(wrong).min() > 2.0 * MU * 0.9
    if kappa != 1.0:  # the literal law: only c2 Delta reaches sigma
        assert np.abs(_sigma_residual(ts, kappa=1.0, h=h)).max() > 10 * bound * dt


def test_sampled_sigma_residual_is_first_order_in_dt():
    """Halving control_dt = sim_dt halves the residual (measured ratio 2.01)."""
    r1 = np.abs(_sigma_residual(_abrupt(sim_dt=1e-3, duration=11.0))).max()
    r2 = np.abs(_sigma_residual(_abrupt(control_dt=5e-4, sim_dt=5e-4, duration=11.0))).max()
    assert 1.8 < r1 / r2 < 2.2


# ---- the paper's claims on paper-abrupt at 1 kHz ------------------------------------------------
def test_expert_claims_paper_abrupt_1khz(expert_1khz):
    ts = expert_1khz
    assert len(ts) == 20000 and ts["status"].eq(0).all()
    t = ts["t"].to_numpy()
    sigma, qhat, mode = _col(ts, "sigma"), _col(ts, "Qhat"), _col(ts, "mode")
    after = mode >= 1
    assert after[-1].all()  # every axis reached the band (t_bar: 0.005 .. 1.27 s)
    # every |sigma| < eps after t_bar (measured max 0.5007 eps: the eps/2 switch plus the
    # deficit-1.0 equilibrium |sigma| = eps Qhat/(1+Qhat) = eps/2)
    assert np.abs(sigma[after]).max() < 0.6 * EPS
    assert (mode[after] == 1).all() and _col(ts, "excursions")[-1].sum() == 0
    # Qhat bounded by about the deficit 2.5 - 1.5 = 1.0 (measured max 1.003 on phi), and the
    # deficit is really exercised (measured min over axes 0.9988)
    assert qhat.max() < 1.1 and qhat[(t >= 10) & (t < 15)].max(axis=0).min() > 0.9
    # before the burst and after it the gain is small (measured 0.095)
    assert qhat[t >= 16].max() < 0.15 and qhat[(t >= 2) & (t < 10)].max() < 0.15
    # thrust below 2 M g (measured 1.835 M g) and positive (min 0.78 M g)
    assert 0.5 * HOVER < ts["u_z"].min() and ts["u_z"].max() < 2.0 * HOVER
    # tracking recovers after t = 15 s: the errors on [16, 20) are below those during the
    # burst (measured max |E| on [10,15): 0.0086 0.0086 0.0062 0.0474 0.0087 0.0063, on
    # [16,20): 0.0036 0.0036 0.0008 0.0406 0.0037 0.0009; phi still carries its slow initial
    # transient: on sigma = 0, s' = -alpha sig(s)^{5/3} is not finite-time)
    ae = np.abs(_col(ts, "e"))
    burst, late = ae[(t >= 10) & (t < 15)].max(axis=0), ae[t >= 16].max(axis=0)
    assert np.all(late < burst)
    assert np.all(late[[0, 1, 2, 4, 5]] < 0.5 * burst[[0, 1, 2, 4, 5]])
    assert late[:3].max() < 0.005


def test_adaptive_gain_keeps_growing_barrier_gain_does_not(expert_1khz):
    ts_bar = expert_1khz
    ts = _abrupt(AdaptiveNTSMC)
    t = ts["t"].to_numpy()
    q = _col(ts, "Qhat")
    assert np.all(np.diff(q, axis=0) >= 0.0)  # eq. (29): never decreases
    k10, k15 = np.searchsorted(t, [10.0, 15.0])
    # measured Q_a(15) - Q_a(10) = 0.0256 .. 0.0268 per axis, 10x its growth on [5, 10)
    growth = q[k15] - q[k10]
    assert np.all(growth > 0.02)
    assert np.all(growth > 5 * (q[k10] - q[np.searchsorted(t, 5.0)]))
    assert np.all(q[-1] >= q[k15])
    # the adaptive gain is too slow for the burst: |sigma| reaches 0.43 (14 eps), while the
    # barrier keeps it at eps/2 and its gain returns to the pre-burst level after the burst
    assert np.abs(_col(ts, "sigma")[k10:k15]).max() > 5 * EPS
    tb = ts_bar["t"].to_numpy()
    qb = _col(ts_bar, "Qhat")
    assert qb[tb >= 16].max() <= 1.05 * qb[(tb >= 2) & (tb < 10)].max()


def test_switch_at_eps_gives_larger_gain_spike_and_thrust(expert_1khz):
    ts_half = expert_1khz
    ts_eps = _abrupt(functools.partial(BarrierAdaptiveNTSMC,
                                       gains=NTSMCGains(switch_fraction=1.0)))
    m_half, m_eps = metrics(ts_half).iloc[0], metrics(ts_eps).iloc[0]
    q_half = max(m_half[f"qhat_max_{a}"] for a in quadsmc_gym.AXES)
    q_eps = max(m_eps[f"qhat_max_{a}"] for a in quadsmc_gym.AXES)
    # measured: Qhat max 1.003 vs 220.6; peak thrust 1.83 vs 21.1 M g; 0 vs 5 excursions
    assert q_eps > 20 * q_half
    assert m_eps["thrust_peak"] > 3 * m_half["thrust_peak"]
    assert m_half["excursions"] == 0 and m_eps["excursions"] >= 1


# ---- runner -----------------------------------------------------------------------------------
def test_runner_columns_and_consistency():
    ts = run_closed_loop(BarrierAdaptiveNTSMC, "paper-abrupt", duration=0.5)
    assert len(ts) == 50 and ts.attrs["control_dt"] == 0.01
    for c in ["episode", "seed", "t", *STATE_NAMES, *INPUT_NAMES, "n_saturated", "status",
              *columns("e"), *columns("de"), *columns("s"), *columns("sigma"),
              *columns("Qhat"), *columns("mode"), *columns("disturbance"), "x_d", "dpsi_d"]:
        assert c in ts.columns, c
    np.testing.assert_allclose(ts["e_x"], ts["x"] - ts["x_d"])
    np.testing.assert_allclose(ts["de_phi"], ts["dphi"] - ts["dphi_d"])
    q_d, dq_d, _ = get_scenario("paper-abrupt").reference.evaluate(ts["t"].to_numpy())
    np.testing.assert_array_equal(ts[["x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d"]], q_d)
    np.testing.assert_array_equal(ts["t"], np.arange(50) * 0.01)
    lean = run_closed_loop(BarrierAdaptiveNTSMC, "paper-abrupt", duration=0.5, record=False)
    assert "x" not in lean.columns and "Qhat_x" in lean.columns
    np.testing.assert_array_equal(lean["u_z"], ts["u_z"])
    pd.testing.assert_frame_equal(metrics(lean), metrics(ts))


def test_runner_batch_equals_single_runs_bit_for_bit():
    """n noisy episodes in one batch == each alone (100 Hz sgn: the mode-2 path is used)."""
    sc = get_scenario("paper-abrupt", initial_noise=0.05, duration=4.0)
    batch = run_closed_loop(BarrierAdaptiveNTSMC, sc, n=3, seeds=[7, 8, 9])
    assert _col(batch, "excursions").max() > 0
    assert batch.groupby("episode")["x"].first().nunique() == 3  # different starts
    for i, seed in enumerate([7, 8, 9]):
        one = run_closed_loop(BarrierAdaptiveNTSMC, sc, seeds=[seed])
        part = batch[batch["episode"] == i].drop(columns="episode").reset_index(drop=True)
        pd.testing.assert_frame_equal(part, one.drop(columns="episode"), check_exact=True)


class _Poisoned:
    """Wraps a controller; returns NaN on row 1 from ``t >= 0.3`` (a broken controller)."""

    def __init__(self, params, dt):
        self.inner = BarrierAdaptiveNTSMC(params, dt=dt)
        self.dt = dt
        self.signals = self.inner.signals

    def reset(self, num=1):
        self.inner.reset(num)

    def reset_rows(self, mask):
        self.inner.reset_rows(mask)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __call__(self, t, state, ref):
        u = self.inner(t, state, ref).copy()
        if t >= 0.3:
            u[1] = np.nan
        return u


def test_runner_stops_failed_episodes_cleanly():
    ts = run_closed_loop(_Poisoned, "paper-abrupt", duration=1.0, n=2)
    m = metrics(ts)
    assert ts.attrs["steps"] == [100, 31]
    assert m.loc[1, "failed"] and not m.loc[0, "failed"]
    assert m.loc[1, "termination_reason"] == "non-finite control input"
    assert ts[ts.episode == 1]["status"].iloc[-1] == STATUS_BAD_INPUT
    np.testing.assert_allclose(m.loc[1, "failure_time"], 0.31)
    # the healthy episode is untouched by its failed neighbour
    alone = run_closed_loop(BarrierAdaptiveNTSMC, "paper-abrupt", duration=1.0)
    np.testing.assert_array_equal(ts[ts.episode == 0]["x"].to_numpy(), alone["x"].to_numpy())
    # a diverging plant: equivalent control only (no robust term) leaves the tilt limit
    eq = metrics(run_closed_loop(EquivalentControl, "paper-abrupt", duration=5.0)).iloc[0]
    assert eq["failed"] and eq["termination_reason"] == "tilt limit exceeded"
    assert 1.0 < eq["failure_time"] < 5.0  # measured 2.46 s
    assert math.isinf(eq["recovery_x"]) or math.isnan(eq["recovery_x"])


def test_runner_checks_the_controller_period():
    with pytest.raises(ValueError, match="control_dt"):
        run_closed_loop(BarrierAdaptiveNTSMC(PAPER, dt=1e-3), "paper-abrupt", duration=0.1)
    with pytest.raises(ValueError, match="seeds"):
        run_closed_loop(PID, "paper-abrupt", n=2, seeds=[1], duration=0.1)


# ---- metrics on a hand-made series ---------------------------------------------------------
def _synthetic():
    t = np.arange(10.0)  # dt = 1 s, T = 10 s
    data = {"episode": np.zeros(10, dtype=int), "t": t}
    for a in quadsmc_gym.AXES:
        data[f"e_{a}"] = np.zeros(10)
    data["e_x"] = np.full(10, 0.5)
    data["e_y"] = np.where(t < 7, 1.0, 0.0)  # leaves the band after t_off = 5, back at 7
    data["e_z"] = np.where(t < 9, 0.0, 1.0)  # out of band at the last sample
    for u in INPUT_NAMES:
        data[u] = np.zeros(10)
    data["u_x"] = np.array([1.0, -1.0] * 5)
    data["u_z"] = np.full(10, 2.0)
    data["n_saturated"] = np.array([0, 0, 0, 0, 0, 0, 0, 0, 3, 6])
    data["status"] = np.zeros(10, dtype=int)
    ts = pd.DataFrame(data)
    ts.attrs.update(control_dt=1.0, disturbance_onset=[4.0], disturbance_offset=[5.0],
                    hover_thrust=4.0)
    return ts


def test_metrics_definitions_by_hand():
    m = metrics(_synthetic(), window=(2.0, 5.0)).iloc[0]
    assert m["duration"] == 10.0
    assert m["rmse_x"] == 0.5 and m["maxabs_x"] == 0.5 and m["iae_x"] == 5.0
    assert m["rmse_window_y"] == 1.0 and m["maxabs_window_z"] == 0.0
    np.testing.assert_allclose(m["rmse_y"], math.sqrt(0.7))
    # ITAE from t_on = 4: 0.5 * (0 + 1 + ... + 5) * 1 s
    assert m["itae_x"] == 7.5
    # recovery after t_off = 5: x never inside 0.01 -> inf; y last out at t = 6 -> 7 - 5;
    # z out at the last sample -> inf; phi never out -> 0
    assert math.isinf(m["recovery_x"]) and m["recovery_y"] == 2.0
    assert math.isinf(m["recovery_z"]) and m["recovery_phi"] == 0.0
    assert m["effort_u_z"] == 40.0 and m["effort_u_x"] == 10.0
    assert m["chattering_u_x"] == 2.0 * 9 / 10.0 and m["chattering_u_z"] == 0.0
    assert m["saturation"] == 9 / 60
    assert m["thrust_peak"] == 0.5
    assert math.isnan(m["excursions_x"]) and not m["failed"]
    assert math.isnan(m["failure_time"]) and m["termination_reason"] is None
    # recovery band per axis, and no disturbance end -> NaN
    m2 = metrics(_synthetic(), band=(0.6, 2, 2, 2, 2, 2), offset=math.inf).iloc[0]
    assert math.isnan(m2["recovery_x"])
    m3 = metrics(_synthetic(), band=(0.6, 2, 2, 2, 2, 2)).iloc[0]
    assert m3["recovery_x"] == 0.0 and m3["recovery_z"] == 0.0


def test_metrics_failure_and_validation():
    ts = _synthetic()
    ts.loc[9, "status"] = 4
    m = metrics(ts).iloc[0]
    assert m["failed"] and m["failure_time"] == 10.0
    assert m["termination_reason"] == "tilt limit exceeded" and math.isinf(m["recovery_y"])
    with pytest.raises(ValueError, match="missing"):
        metrics(ts.drop(columns="e_x"))
    with pytest.raises(ValueError, match="window"):
        metrics(ts, window=(5, 5))
    s = summarize(pd.concat([metrics(_synthetic()), metrics(ts)]))
    assert s.loc["failed", "mean"] == 0.5 and s.loc["rmse_x", "n"] == 2


# ---- SB3 evaluate_policy on QuadSMC-v0 (100 Hz) ------------------------------------------------
def _evaluate(ctrl, env, **kw):
    actions = []

    def cb(locals_, _globals):
        actions.append(np.array(locals_["actions"]))

    rewards, lengths = evaluate_policy(ControllerPolicy(ctrl, env), env, callback=cb,
                                       return_episode_rewards=True, **kw)
    a = np.concatenate(actions)
    return np.array(rewards), np.array(lengths), np.abs(np.diff(a, axis=0)).sum(axis=0) / 20.0


# measured returns at 100 Hz: sgn -97.0, tanh -41.8, fixed -32.6, adaptive -77.8, PID -9.33,
# equivalent -1226 (tilt limit after 246 steps)
@pytest.mark.parametrize(
    ("ctrl", "length", "min_return"),
    [
        (BarrierAdaptiveNTSMC(PAPER, dt=0.01), 2000, -150.0),
        (BarrierAdaptiveNTSMC(PAPER, NTSMCGains(switching="tanh"), dt=0.01), 2000, -60.0),
        (FixedGainNTSMC(PAPER, dt=0.01), 2000, -50.0),
        (AdaptiveNTSMC(PAPER, dt=0.01), 2000, -120.0),
        (PID(PAPER, dt=0.01), 2000, -15.0),
        (EquivalentControl(PAPER, dt=0.01), 246, -2000.0),
    ],
    ids=["barrier-sgn", "barrier-tanh", "fixed", "adaptive", "pid", "equivalent"],
)
def test_evaluate_policy_scores_every_controller(ctrl, length, min_return):
    env = Monitor(gym.make("QuadSMC-v0", scenario="paper-abrupt"))
    rewards, lengths, _ = _evaluate(ctrl, env, n_eval_episodes=1)
    assert lengths[0] == length and rewards[0] > min_return


def test_evaluate_policy_with_dummy_vec_env_and_sgn_chatters_at_100hz():
    """docs/design.md: at 100 Hz the sgn expert chatters, tanh(h = 0.01) is the residual base.
    Measured action total variation per second (u_x): sgn 53, tanh 0.24; returns -97 / -41.8."""
    def make():
        return Monitor(gym.make("QuadSMC-v0", scenario="paper-abrupt"))

    venv = DummyVecEnv([make, make])
    tanh = BarrierAdaptiveNTSMC(PAPER, NTSMCGains(switching="tanh"), dt=0.01)
    r_tanh, l_tanh, tv_tanh = _evaluate(tanh, venv, n_eval_episodes=2)
    assert tanh.num == 2 and list(l_tanh) == [2000, 2000]
    np.testing.assert_allclose(r_tanh, r_tanh[0])  # deterministic scenario: both identical
    single = Monitor(gym.make("QuadSMC-v0", scenario="paper-abrupt"))
    r_one, _, _ = _evaluate(BarrierAdaptiveNTSMC(PAPER, NTSMCGains(switching="tanh"), dt=0.01),
                            single, n_eval_episodes=1)
    np.testing.assert_allclose(r_tanh[0], r_one[0], rtol=1e-6)
    r_sgn, _, tv_sgn = _evaluate(BarrierAdaptiveNTSMC(PAPER, dt=0.01), single, n_eval_episodes=1)
    assert np.all(tv_sgn > 20 * tv_tanh) and r_sgn[0] < r_tanh[0]


def test_env_rollout_matches_the_runner():
    """The tanh expert through the env's observation == the runner on the true state, up to
    float32 rounding of the observation (measured max state difference 5e-8 over 20 s)."""
    gains = NTSMCGains(switching="tanh")
    env = gym.make("QuadSMC-v0", scenario="paper-abrupt")
    policy = ControllerPolicy(BarrierAdaptiveNTSMC(PAPER, gains, dt=0.01), env)
    obs, info = env.reset(seed=0)
    states, start = [info["state"]], True
    for _ in range(2000):
        a, _ = policy.predict(obs[None], episode_start=np.array([start]))
        start = False
        obs, _, term, trunc, info = env.step(a[0])
        states.append(info["state"])
        if term or trunc:
            break
    assert trunc and not term
    ts = run_closed_loop(functools.partial(BarrierAdaptiveNTSMC, gains=gains), "paper-abrupt",
                         saturate=True)
    np.testing.assert_allclose(np.array(states)[:-1], ts[list(STATE_NAMES)].to_numpy(),
                               rtol=0, atol=1e-5)
