"""The maths of the controllers and the metrics, pinned against independent computations.

* The controllers' nominal model (:class:`baselines.NominalModel`) against the compiled plant
  (:func:`quadsmc_gym._kernel.derivative`) for every parameter preset and for a parameter set in
  which every value differs, so that every coupling coefficient ``rho_k`` of eq. (3) is non-zero
  and no two coincide (a sign or an index error in any term shows).
* The gain schedule of eq. (27)-(30), mode by mode (fixed, adaptive, barrier, reverted), on a
  scripted ``|sigma|`` sequence against a scalar recursion written out here.
* The metrics windows ``t0 <= t < t1`` with samples exactly at both edges whose values differ
  from those inside.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest

from baselines import (
    AdaptiveNTSMC,
    BarrierAdaptiveNTSMC,
    FixedGainNTSMC,
    FixedGainNTSMCGains,
    NTSMCGains,
    metrics,
    sig_power,
)
from baselines.base import MODE_ADAPTIVE, MODE_BARRIER, MODE_FIXED, MODE_REVERTED, NominalModel
from quadsmc_gym import PRESETS, QuadParams
from quadsmc_gym._kernel import derivative
from quadsmc_gym.layout import AXES, INPUT_NAMES, VEL

ALL_DIFFERENT = QuadParams(
    mass=0.61,
    gravity=9.79,
    inertia=(2.3e-3, 4.1e-3, 5.9e-3),
    k_fd=(3.7e-2, 5.3e-2, 7.1e-2),
    k_fa=(1.1e-3, 1.9e-3, 2.7e-3),
    arm_length=0.27,
    rotor_inertia=4.3e-4,
    yaw_coefficient=8.3e-3,
    name="all-different",
)
"""Every parameter a different value (not a physical vehicle): all of rho_1..rho_11 and
q_1..q_3 are non-zero and pairwise distinct (checked below)."""

PARAMETER_SETS = {**PRESETS, "all-different": ALL_DIFFERENT}


@pytest.fixture(params=sorted(PARAMETER_SETS))
def params(request) -> QuadParams:
    """Each preset and the all-different set in turn."""
    return PARAMETER_SETS[request.param]


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` states: positions, velocities and rates of order 1-10, angles within +-1.3 rad."""
    z = np.empty((n, 12))
    z[:, 0:6:2] = rng.uniform(-5.0, 5.0, (n, 3))
    z[:, 1:6:2] = rng.uniform(-8.0, 8.0, (n, 3))
    z[:, 6:12:2] = rng.uniform(-1.3, 1.3, (n, 3))
    z[:, 7:12:2] = rng.uniform(-12.0, 12.0, (n, 3))
    return z


def _kernel_accel(params: QuadParams, z: np.ndarray, u: np.ndarray,
                  omega_bar: float = 0.0) -> np.ndarray:
    """``q''`` ``(n, 6)`` of the compiled plant, no disturbance."""
    p = params.to_array()
    out = np.empty(12)
    acc = np.empty((len(z), 6))
    for i in range(len(z)):
        derivative(z[i], u[i], np.zeros(6), omega_bar, p, out)
        acc[i] = out[VEL]
    return acc


def _assert_close(actual, expected, rel=1e-12):
    scale = 1.0 + np.max(np.abs(expected))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rel * scale)


# =============================================================================================
# Nominal model against the kernel
# =============================================================================================
def test_all_different_parameter_set_separates_every_coefficient():
    values = [ALL_DIFFERENT.mass, ALL_DIFFERENT.gravity, *ALL_DIFFERENT.inertia,
              *ALL_DIFFERENT.k_fd, *ALL_DIFFERENT.k_fa, ALL_DIFFERENT.arm_length,
              ALL_DIFFERENT.rotor_inertia, ALL_DIFFERENT.yaw_coefficient]
    assert len(set(values)) == len(values)
    coeffs = np.concatenate([ALL_DIFFERENT.rho, ALL_DIFFERENT.q])
    assert np.all(coeffs != 0.0)
    for a, b in itertools.combinations(coeffs, 2):  # also no two equal up to sign
        assert not math.isclose(abs(a), abs(b), rel_tol=1e-3), (a, b)
    # the couplings the presets cannot see
    assert PRESETS["paper"].rho[[3, 6, 9]].tolist() == [0.0, 0.0, 0.0]
    assert PRESETS["reference"].rho[9] == 0.0


@pytest.mark.parametrize("omega_bar", [0.0, 37.0])
def test_nominal_drift_is_the_kernel_derivative(params, omega_bar, rng):
    """``f(z)`` of the controllers' model equals the plant's ``q''`` at ``u = 0``, ``Delta = 0``
    (eq. (6)), for every axis, at random states; with ``Omega_bar != 0`` the gyroscopic terms
    ``rho_6 Ob theta'`` and ``rho_9 Ob phi'`` too."""
    z = _random_states(rng, 200)
    expected = _kernel_accel(params, z, np.zeros((len(z), 6)), omega_bar)
    drift = NominalModel(params, omega_bar=omega_bar).drift(z[:, VEL])
    _assert_close(drift, expected)


def test_input_gain_is_the_kernel_derivative(params, rng):
    """``q'' - f(z) = b(z) u`` with ``b = (u_z/M, u_z/M, cos(phi) cos(theta)/M, q_1, q_2, q_3)``
    (module doc of :mod:`baselines.base`): the plant is affine in ``u`` with this gain."""
    z = _random_states(rng, 200)
    u = rng.uniform(-3.0, 3.0, (len(z), 6))
    u[:, 2] = rng.uniform(0.2, 3.0, len(z)) * params.hover_thrust
    acc = _kernel_accel(params, z, u)
    drift = NominalModel(params).drift(z[:, VEL])
    m = params.mass
    b = np.empty_like(u)
    b[:, 0] = b[:, 1] = u[:, 2] / m
    b[:, 2] = np.cos(z[:, 6]) * np.cos(z[:, 8]) / m
    b[:, 3:] = params.q
    _assert_close(acc - drift, b * u)


def test_law_cancels_the_drift_for_every_parameter_set(params, rng):
    """Eq. (14)+(27) on the kernel's eq. (6) with the controller's nominal model equal to the
    plant: ``lam E' + q'' - q_d'' = -alpha sig(s)^(p/q) - (Qhat + mu) sw(sigma)`` on every axis
    (``Delta = 0``, normalised surface), at random states and references."""
    gains = NTSMCGains(switching="tanh", h=0.3)
    for _ in range(30):
        z = _random_states(rng, 1)[0]
        ref = tuple(rng.uniform(-2.0, 2.0, 6) for _ in range(3))
        ctrl = BarrierAdaptiveNTSMC(params, gains, dt=1e-3)
        u = ctrl(0.0, z, ref)
        assert abs(u[2]) > ctrl.thrust_floor * params.hover_thrust  # thrust guard inactive
        acc = _kernel_accel(params, z[None], u[None])[0]
        lam = 1.0  # c1 / c2 of Table 3
        lhs = lam * (z[VEL] - ref[1]) + acc - ref[2]
        rhs = (-0.1 * sig_power(ctrl.s[0], gains.exponent)
               - (ctrl.Qhat[0] + 1.5) * np.tanh(ctrl.sigma[0] / 0.3))
        drift = NominalModel(params).drift(z[VEL][None])[0]
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10 * (1.0 + np.abs(drift).max()))


# =============================================================================================
# Gain schedule eq. (27)-(30), mode by mode
# =============================================================================================
DT = 0.01
EPS = np.array([0.03, 0.05, 0.08, 0.11, 0.17, 0.23])
ELL = np.array([3.0, 5.0, 7.0, 11.0, 13.0, 17.0])
QA0 = np.array([0.2, 0.4, 0.6, 0.8, 1.0, 1.2])
MU = np.array([1.5, 1.3, 1.1, 0.9, 0.7, 0.5])
ALPHA = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
FIXED_Q = np.array([2.0, 3.0, 5.0, 7.0, 11.0, 13.0])

# |sigma| / eps: adaptive (above the band, then inside the band but above eps/2), switch to the
# barrier, barrier, leave (reverted), reverted inside the band above eps/2, back to the barrier,
# leave again, back again
SCRIPT = ([3.0] * 5 + [0.7] * 3 + [0.3] + [0.8] * 3 + [1.5] + [2.0] * 4 + [0.8] * 3 + [0.2]
          + [0.6] * 2 + [1.2] * 2 + [0.1] * 2)
EXPECTED_MODES = ([MODE_ADAPTIVE] * 8 + [MODE_BARRIER] * 4 + [MODE_REVERTED] * 8
                  + [MODE_BARRIER] * 3 + [MODE_REVERTED] * 2 + [MODE_BARRIER] * 2)


def _scripted_abs_sigma(num: int) -> np.ndarray:
    """``|sigma|`` ``(K, num, 6)``: the script in units of each axis's ``eps``, shifted by a
    different number of samples per axis and row, so the axes are in different modes at the
    same sample."""
    script = np.array(SCRIPT)
    k = len(script)
    out = np.empty((k, num, 6))
    for row in range(num):
        for j in range(6):
            shift = 2 * j + 5 * row
            padded = np.concatenate([np.full(shift, 3.0), script])[:k]
            out[:, row, j] = padded * EPS[j] * (1.0 + 0.01 * j)
    return out


def _gains(cls, **over):
    kw = dict(c1=0.8, c2=0.5, alpha=ALPHA, mu=MU, ell=ELL, eps=EPS, q_a0=QA0, **over)
    if cls is FixedGainNTSMC:
        return FixedGainNTSMCGains(Q=FIXED_Q, **kw)
    return NTSMCGains(**kw)


def _drive(ctrl, abs_sigma: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Call the controller so that its ``sigma`` follows ``+-abs_sigma`` (random signs).

    With ``E = 0`` the surface is ``s = E'`` (normalised, ``kappa = 1``) and ``sigma = s + alpha
    I`` with ``I`` the integral of ``sig(s)^(p/q)``, tracked here: ``E'_k = sigma_k - alpha
    I_k``.  Level attitude, zero velocity and zero reference acceleration."""
    k, num, _ = abs_sigma.shape
    sigma_target = abs_sigma * rng.choice([-1.0, 1.0], abs_sigma.shape)
    integral = np.zeros((num, 6))
    zero6, zero1 = np.zeros((num, 6)), np.zeros(num)
    rec: dict[str, list] = {n: [] for n in ("sigma", "s", "Qhat", "mode", "excursions",
                                            "t_bar", "u", "u_N")}
    exponent = ctrl.gains.exponent
    for i in range(k):
        s = sigma_target[i] - ALPHA * integral
        u = ctrl.compute(zero6, s, zero6, zero1, zero1, zero6, t=i * DT)
        integral = integral + DT * sig_power(s, exponent)
        rec["s"].append(s)
        rec["u"].append(u)
        for name in ("sigma", "Qhat", "mode", "excursions", "t_bar", "u_N"):
            rec[name].append(np.array(getattr(ctrl, name)))
    out = {n: np.array(v) for n, v in rec.items()}
    np.testing.assert_allclose(out["sigma"], sigma_target, rtol=1e-12, atol=0)
    return out


def _expected_schedule(abs_sigma: np.ndarray, kind: str, revert_gain: str = "adaptive"):
    """``Qhat``, ``mode``, ``excursions``, ``t_bar`` by a scalar recursion of eq. (28)-(30)
    (rules of :mod:`baselines.ntsmc`), one axis at a time."""
    k, num, _ = abs_sigma.shape
    qhat = np.empty((k, num, 6))
    mode = np.empty((k, num, 6), dtype=int)
    exc = np.zeros((k, num, 6), dtype=int)
    t_bar = np.full((k, num, 6), np.nan)
    for r, j in itertools.product(range(num), range(6)):
        eps, ell = EPS[j], ELL[j]
        q_a = QA0[j]
        m = MODE_FIXED if kind == "fixed" else MODE_ADAPTIVE
        n_exc, tb, last = 0, math.nan, math.nan
        for i in range(k):
            a = abs_sigma[i, r, j]
            if kind == "fixed":
                q = FIXED_Q[j]
            elif kind == "adaptive":
                q = q_a
                q_a += DT * ell * a  # eq. (29), forward Euler
            else:
                if m == MODE_BARRIER and a >= eps:  # barrier undefined: adaptive law again
                    m = MODE_REVERTED
                    n_exc += 1
                    if revert_gain == "barrier":
                        q_a = last
                if m != MODE_BARRIER and a < 0.5 * eps:  # t_bar (first time) / back in band
                    m = MODE_BARRIER
                    if math.isnan(tb):
                        tb = i * DT
                if m == MODE_BARRIER:
                    q = a / (eps - a)  # eq. (30)
                else:
                    q = q_a  # eq. (28), first case
                    q_a += DT * ell * a  # eq. (29)
            last = q
            qhat[i, r, j], mode[i, r, j], exc[i, r, j], t_bar[i, r, j] = q, m, n_exc, tb
    return qhat, mode, exc, t_bar


def _check_robust_term(rec, params):
    """Eq. (27): ``b u_N = -((Qhat + mu) sgn(sigma) + alpha sig(s)^(p/q))`` with the recorded
    ``Qhat`` (``b_z = 1/M`` level, ``b_x = b_y = u_z/M``, ``b_i = q_i`` on attitude)."""
    robust = -((rec["Qhat"] + MU) * np.sign(rec["sigma"]) + ALPHA * sig_power(rec["s"], 5 / 3))
    m = params.mass
    b = np.empty_like(robust)
    b[..., 0] = b[..., 1] = rec["u"][..., 2] / m
    b[..., 2] = 1.0 / m
    b[..., 3:] = params.q
    np.testing.assert_allclose(rec["u_N"] * b, robust, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind, cls, revert_gain", [
    ("fixed", FixedGainNTSMC, "adaptive"),
    ("adaptive", AdaptiveNTSMC, "adaptive"),
    ("barrier", BarrierAdaptiveNTSMC, "adaptive"),
    ("barrier", BarrierAdaptiveNTSMC, "barrier"),
])
def test_gain_schedule_on_a_scripted_sigma(kind, cls, revert_gain, rng):
    num = 2
    params = PRESETS["reference"]
    ctrl = cls(params, _gains(cls, revert_gain=revert_gain), dt=DT, num=num)
    abs_sigma = _scripted_abs_sigma(num)
    rec = _drive(ctrl, abs_sigma, rng)
    qhat, mode, exc, t_bar = _expected_schedule(abs_sigma, kind, revert_gain)
    np.testing.assert_array_equal(rec["mode"], mode)
    np.testing.assert_allclose(rec["Qhat"], qhat, rtol=1e-12, atol=0)
    if kind == "barrier":
        np.testing.assert_array_equal(rec["excursions"], exc)
        np.testing.assert_array_equal(rec["t_bar"], t_bar)
    _check_robust_term(rec, params)


def test_scripted_sigma_walks_every_mode_of_the_barrier_schedule(rng):
    """The script visits adaptive -> barrier -> reverted -> barrier -> reverted -> barrier on
    the unshifted axis, and the reverted gain keeps integrating eq. (29) from the held ``Q_a``."""
    ctrl = BarrierAdaptiveNTSMC(PRESETS["reference"], _gains(BarrierAdaptiveNTSMC), dt=DT)
    abs_sigma = np.array(SCRIPT)[:, None, None] * EPS * (1.0 + 0.01 * np.arange(6))
    rec = _drive(ctrl, abs_sigma, rng)
    assert rec["mode"][:, 0, 0].tolist() == EXPECTED_MODES
    assert rec["excursions"][-1, 0, 0] == 2
    assert rec["t_bar"][-1, 0, 0] == 8 * DT  # the first switch, not a later one
    a, q = abs_sigma[:, 0, 0], rec["Qhat"][:, 0, 0]
    q_a_held = QA0[0] + DT * ELL[0] * a[:8].sum()  # end of the adaptive phase
    np.testing.assert_allclose(q[12], q_a_held, rtol=1e-12)  # first reverted sample
    np.testing.assert_allclose(np.diff(q[12:20]), DT * ELL[0] * a[12:19], rtol=1e-12)
    np.testing.assert_allclose(q[8:12], a[8:12] / (EPS[0] - a[8:12]), rtol=1e-12)


# =============================================================================================
# Metrics windows: samples exactly at the edges
# =============================================================================================
def _series(e: np.ndarray, t: np.ndarray, dt: float) -> pd.DataFrame:
    df = pd.DataFrame({"episode": 0, "t": t})
    for j, a in enumerate(AXES):
        df[f"e_{a}"] = e[:, j]
    for name in INPUT_NAMES:
        df[name] = 0.0
    df.attrs["control_dt"] = dt
    return df


@pytest.mark.parametrize("window", [(10.0, 15.0), (0.37, 1.25)])
def test_metrics_window_includes_its_start_and_excludes_its_end(window):
    """``rmse_window`` / ``maxabs_window`` over ``t0 <= t_k < t1`` on the runner's time grid
    ``t_k = k dt`` (``dt = 0.01``, both edges are samples): the value at ``t0`` is in, the
    value at ``t1`` and the one just before ``t0`` are out."""
    dt = 0.01
    t = np.arange(2000) * dt
    t0, t1 = window
    k0, k1 = np.flatnonzero(t == t0), np.flatnonzero(t == t1)
    assert k0.size == 1 and k1.size == 1  # the edges are samples
    k0, k1 = int(k0[0]), int(k1[0])
    scale = np.arange(1, 7, dtype=float)
    e = np.full((len(t), 6), 0.5) * scale
    e[k0 + 1:k1] = 1.0 * scale  # inside
    e[k0] = -2.0 * scale  # first sample of the window: in
    e[k1] = 100.0 * scale  # the end: out
    e[k0 - 1] = -50.0 * scale  # just before the start: out
    row = metrics(_series(e, t, dt), window=window).iloc[0]
    inside = np.concatenate([[4.0], np.ones(k1 - k0 - 1)])  # squares / scale^2
    for j, a in enumerate(AXES):
        assert row[f"maxabs_window_{a}"] == pytest.approx(2.0 * scale[j], rel=1e-12)
        assert row[f"rmse_window_{a}"] == pytest.approx(scale[j] * math.sqrt(inside.mean()),
                                                        rel=1e-12)
        assert row[f"maxabs_{a}"] == pytest.approx(100.0 * scale[j], rel=1e-12)


def test_metrics_window_without_samples_is_nan():
    dt = 0.25
    t = np.arange(8) * dt  # 0 .. 1.75
    row = metrics(_series(np.ones((8, 6)), t, dt), window=(1.80, 1.95)).iloc[0]
    assert all(math.isnan(row[f"rmse_window_{a}"]) for a in AXES)
    assert all(math.isnan(row[f"maxabs_window_{a}"]) for a in AXES)
    # a window that holds exactly one sample, at its start
    row = metrics(_series(np.arange(48.0).reshape(8, 6), t, dt), window=(1.5, 1.75)).iloc[0]
    for j, a in enumerate(AXES):
        assert row[f"maxabs_window_{a}"] == 36.0 + j
        assert row[f"rmse_window_{a}"] == pytest.approx(36.0 + j, rel=1e-12)


def test_recovery_counts_the_sample_at_the_disturbance_end():
    """``recovery`` looks at ``t_k >= t_off``: an error outside the band exactly at ``t_off``
    (then inside) is a recovery time of one sample, ``dt``; outside only before ``t_off``, 0."""
    dt = 0.25
    t = np.arange(40) * dt  # 0 .. 9.75
    e = np.zeros((40, 6))
    k_off = 20  # t_off = 5.0
    e[k_off - 1] = 1.0  # before t_off: ignored
    e[k_off, 1:] = 1.0  # at t_off: counted (not on x)
    row = metrics(_series(e, t, dt), onset=2.0, offset=5.0, band=0.01).iloc[0]
    assert row["recovery_x"] == 0.0
    for a in AXES[1:]:
        assert row[f"recovery_{a}"] == dt
