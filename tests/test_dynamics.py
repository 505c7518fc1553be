"""The plant: eq. (1)/(6) right-hand side, RK4 with zero-order hold, and the batched kernel.

The kernel (``quadsmc_gym._kernel.derivative``) is written in the eq. (1) form.  Here the
right-hand side is written again, independently, in the eq. (6) form with the ``rho_k`` and
``q_k`` of eq. (3), and in the paper's state names ``z1 .. z12``.  One correction to the print:
eq. (4)/(6) write ``x'' = rho_1 x' + (u_x / M) u_x``; the correct term is ``u_z u_x / M``, as in
eq. (1) (erratum M1 of docs/derivation.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadsmc_gym import PAPER, REFERENCE, Simulator, _kernel, get_scenario
from quadsmc_gym._layout import C_OMEGA_BAR, N_OUT, O_U
from quadsmc_gym.disturbances import Disturbance, Harmonic, zero

# state indices in the paper's order z1..z12 (0-based), named for the isolated-term tests
X, DX, Y, DY, Z, DZ, PHI, DPHI, TH, DTH, PSI, DPSI = range(12)


# ---------------------------------------------------------------------------------------------
# The independent right-hand side, eq. (6) with eq. (3)
# ---------------------------------------------------------------------------------------------
def rhs_eq6(z, u, delta, omega_bar, params):
    """``z' = f(z, u, Delta)`` of eq. (6), written term by term (with the M1 correction)."""
    r1, r2, r3, r4, r5, r6, r7, r8, r9, r10, r11 = params.rho
    q1, q2, q3 = params.q
    m, g = params.mass, params.gravity
    z1, z2, z3, z4, z5, z6, z7, z8, z9, z10, z11, z12 = z
    u_x, u_y, u_z, u_phi, u_theta, u_psi = u
    d_x, d_y, d_z, d_phi, d_theta, d_psi = delta
    ob = omega_bar
    return np.array([
        z2,
        r1 * z2 + u_z * u_x / m + d_x,
        z4,
        r2 * z4 + u_z * u_y / m + d_y,
        z6,
        r3 * z6 - g + math.cos(z7) * math.cos(z9) / m * u_z + d_z,
        z8,
        r4 * z12 * z10 + r5 * z8**2 + r6 * ob * z10 + q1 * u_phi + d_phi,
        z10,
        r7 * z12 * z8 + r8 * z10**2 + r9 * ob * z8 + q2 * u_theta + d_theta,
        z12,
        r10 * z8 * z10 + r11 * z12**2 + q3 * u_psi + d_psi,
    ])


def nominal_disturbance(t):
    """Section 5.1, written here independently: ``Delta_i = 1 - 0.1 sin(2 t)``, all axes."""
    return np.full(6, 1.0 - 0.1 * math.sin(2.0 * t))


def kernel_derivative(z, u, delta, omega_bar, params):
    out = np.empty(12)
    _kernel.derivative(np.asarray(z, float), np.asarray(u, float), np.asarray(delta, float),
                       float(omega_bar), params.to_array(), out)
    return out


def input_sequence(params, n):
    """A non-trivial physical input per control step: every channel moves, near hover.

    The attitude inputs are scaled by ``I / D`` (``I_zz / C_D``) so that they command
    angular accelerations of order 1 rad/s^2 on either preset.
    """
    k = np.arange(n)[:, None]
    ixx, iyy, izz = params.inertia
    scale = np.array([0.05, 0.04, 0.1 * params.hover_thrust,
                      ixx / params.arm_length, iyy / params.arm_length, izz / params.yaw_coefficient])
    wave = np.sin(0.37 * k + np.arange(6)) + 0.5 * np.cos(0.11 * k * np.arange(1, 7))
    u = scale * wave
    u[:, 2] += params.hover_thrust
    return u


def independent_trajectory(z0, inputs, params, omega_bar, control_dt):
    """Piecewise ``solve_ivp`` over each control interval with the input held (ZOH)."""
    z = np.array(z0, dtype=float)
    states = []
    for k, u in enumerate(inputs):
        t0, t1 = k * control_dt, (k + 1) * control_dt
        sol = solve_ivp(lambda t, y, u=u: rhs_eq6(y, u, nominal_disturbance(t), omega_bar, params),
                        (t0, t1), z, method="DOP853", rtol=1e-10, atol=1e-12)
        assert sol.success
        z = sol.y[:, -1]
        states.append(z)
    return np.array(states)


# ---------------------------------------------------------------------------------------------
# 1. Kernel vs the independent eq. (6)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("params", [PAPER, REFERENCE, "distinct"], ids=["paper", "reference", "distinct"])
def test_derivative_matches_eq6_at_random_states(params, distinct_params, rng):
    params = distinct_params if params == "distinct" else params
    ixx, iyy, izz = params.inertia
    u_scale = np.array([1.0, 1.0, 2 * params.hover_thrust, 50 * ixx / params.arm_length,
                        50 * iyy / params.arm_length, 50 * izz / params.yaw_coefficient])
    for _ in range(200):
        z = rng.uniform(-3.0, 3.0, 12)
        u = rng.uniform(-1.0, 1.0, 6) * u_scale
        delta = rng.uniform(-3.0, 3.0, 6)
        ob = rng.uniform(-300.0, 300.0)
        got = kernel_derivative(z, u, delta, ob, params)
        want = rhs_eq6(z, u, delta, ob, params)
        # only rounding differs (eq. (1) divides a sum, eq. (6) sums quotients): relative
        # 1e-12 of the largest term; any wrong term is O(1) of it
        scale = 1.0 + np.abs(want)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale.max())
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)


def test_derivative_batch_equals_rows(distinct_params, rng):
    n = 7
    z = rng.normal(size=(n, 12))
    u = rng.normal(size=(n, 6))
    delta = rng.normal(size=(n, 6))
    ob = rng.normal(size=n) * 50
    got = _kernel.derivative_batch(z, u, delta, ob, distinct_params.to_array())
    for i in range(n):
        assert np.array_equal(got[i], kernel_derivative(z[i], u[i], delta[i], ob[i], distinct_params))


@pytest.mark.parametrize("params", [PAPER, REFERENCE], ids=["paper", "reference"])
def test_simulator_matches_solve_ivp_with_zero_order_hold(params):
    """50 control steps of 10 ms (RK4 at 1 ms) vs DOP853 at rtol 1e-10 / atol 1e-12.

    Tolerance: classical RK4 has local error O(h^5) and global error O(h^4).  With h = 1e-3
    s, h^4 = 1e-12; the fastest motion here is the gyroscopic coupling at
    ``J_r Omega_bar / I ~ 15 rad/s`` on ``paper`` (h * 15 = 0.015), so the global error is
    about T * (15)^5 * h^4 / 2880 * |z| < 1e-9 over T = 0.5 s.  The reference solution is
    good to ~1e-10.  We allow 2e-8 (absolute, on states of order 0.1-1) -- a wrong sign or
    factor in any term, a wrong stage time of the disturbance (an O(h) global error, ~1e-4)
    or a wrong hold (input changed inside the interval) is orders of magnitude larger.
    """
    control_dt, n_steps, omega_bar = 1e-2, 50, 20.0
    sc = get_scenario("paper-nominal", params=params, sim_dt=1e-3, control_dt=control_dt)
    sim = Simulator(sc, 1, saturate=False)
    sim.reset_env(0, np.random.default_rng(0))
    sim.cfg[:, C_OMEGA_BAR] = omega_bar
    z0 = sim.z[0].copy()
    np.testing.assert_array_equal(z0, np.full(12, 0.1))  # Section 5.1 start
    inputs = input_sequence(params, n_steps)
    got = np.empty((n_steps, 12))
    for k in range(n_steps):
        out = sim.step(inputs[k][None, :], normalized=False)
        np.testing.assert_array_equal(out[0, O_U : O_U + 6], inputs[k])  # applied as given
        got[k] = sim.z[0]
    want = independent_trajectory(z0, inputs, params, omega_bar, control_dt)
    # the motion is not trivial: every state moved by more than the tolerance times 1e3
    assert np.all(np.abs(want[-1] - z0) > 2e-5)
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-8)
    assert sim.k[0] == n_steps


def test_integrate_equals_simulator_physical_step(distinct_params):
    """``_kernel.integrate`` (the pure function) gives the same state as a simulator step."""
    sc = get_scenario("paper-nominal", params=distinct_params)
    sim = Simulator(sc, 1, saturate=False)
    sim.reset_env(0, np.random.default_rng(0))
    sim.cfg[:, C_OMEGA_BAR] = -35.0
    u = input_sequence(distinct_params, 3)
    for k in range(3):
        z_before = sim.z.copy()
        want = _kernel.integrate(z_before, u[k][None, :], sim.time.astype(float), sim.cfg,
                                 sim.n_substeps, sc.sim_dt)
        sim.step(u[k][None, :], normalized=False)
        assert np.array_equal(sim.z, want)


# ---------------------------------------------------------------------------------------------
# 2. Hover equilibrium
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("normalized", [False, True])
def test_hover_is_an_exact_equilibrium(preset, normalized):
    sim = Simulator(get_scenario("paper-nominal", params=preset), 1)
    z0 = np.zeros(12)
    z0[[X, Y, Z, PSI]] = (0.3, -1.2, 2.5, 0.7)  # positions (and yaw) only
    sim.reset_env(0, np.random.default_rng(0), state=z0, disturbance=zero())
    u = np.zeros(6) if normalized else np.array([0.0, 0.0, preset.hover_thrust, 0.0, 0.0, 0.0])
    for _ in range(100):
        out = sim.step(u[None, :], normalized=normalized)
    assert np.array_equal(sim.z[0], z0)
    assert out[0, O_U + 2] == preset.hover_thrust


# ---------------------------------------------------------------------------------------------
# 3. Each term of eq. (1) isolated
# ---------------------------------------------------------------------------------------------
# name: (state entries, u entries, Delta entries, Omega_bar, expected non-kinematic rates as a
# function of (params, M, (I_xx, I_yy, I_zz)); unlisted accelerations are 0, z'' is -g)
_CASES = {
    "phi<-psi'theta'": ({DPSI: 1.7, DTH: -0.9}, {}, {}, 0.0, lambda p, M, inr: {
        DPHI: (inr[1] - inr[2]) / inr[0] * 1.7 * -0.9,
        DTH: -p.k_fa[1] * 0.81 / inr[1],
        DPSI: -p.k_fa[2] * 1.7**2 / inr[2]}),
    "theta<-psi'phi'": ({DPSI: 1.3, DPHI: 0.6}, {}, {}, 0.0, lambda p, M, inr: {
        DTH: (inr[2] - inr[0]) / inr[1] * 1.3 * 0.6,
        DPHI: -p.k_fa[0] * 0.36 / inr[0],
        DPSI: -p.k_fa[2] * 1.69 / inr[2]}),
    "psi<-phi'theta'": ({DPHI: -1.1, DTH: 0.8}, {}, {}, 0.0, lambda p, M, inr: {
        DPSI: (inr[0] - inr[1]) / inr[2] * -1.1 * 0.8,
        DPHI: -p.k_fa[0] * 1.21 / inr[0],
        DTH: -p.k_fa[1] * 0.64 / inr[1]}),
    "gyro theta'": ({DTH: 0.5}, {}, {}, 40.0, lambda p, M, inr: {
        DPHI: -p.rotor_inertia * 40.0 * 0.5 / inr[0],  # -J_r Omega_bar theta' / I_xx
        DTH: -p.k_fa[1] * 0.25 / inr[1]}),
    "gyro phi'": ({DPHI: 0.5}, {}, {}, 40.0, lambda p, M, inr: {
        DTH: +p.rotor_inertia * 40.0 * 0.5 / inr[1],  # +J_r Omega_bar phi' / I_yy
        DPHI: -p.k_fa[0] * 0.25 / inr[0]}),
    "no gyro on psi": ({DPSI: 0.5}, {}, {}, 40.0, lambda p, M, inr: {
        DPSI: -p.k_fa[2] * 0.25 / inr[2]}),
    # eq. (6) prints rho_5 z8^2 (not z8 |z8|): the same sign for negative rates
    "drag -K phi'^2, phi' < 0": (
        {DPHI: -2.0}, {}, {}, 0.0, lambda p, M, inr: {DPHI: -p.k_fa[0] * 4.0 / inr[0]}),
    "drag -K theta'^2, theta' < 0": (
        {DTH: -1.5}, {}, {}, 0.0, lambda p, M, inr: {DTH: -p.k_fa[1] * 2.25 / inr[1]}),
    "drag -K psi'^2, psi' < 0": (
        {DPSI: -0.7}, {}, {}, 0.0, lambda p, M, inr: {DPSI: -p.k_fa[2] * 0.49 / inr[2]}),
    "drag x'": ({DX: 2.0}, {}, {}, 0.0, lambda p, M, inr: {DX: -p.k_fd[0] * 2.0 / M}),
    "drag y'": ({DY: -3.0}, {}, {}, 0.0, lambda p, M, inr: {DY: -p.k_fd[1] * -3.0 / M}),
    "drag z'": ({DZ: 1.5}, {}, {}, 0.0, lambda p, M, inr: {DZ: -p.k_fd[2] * 1.5 / M - p.gravity}),
    "thrust projection": ({PHI: 0.3, TH: -0.4}, {2: 5.0}, {}, 0.0, lambda p, M, inr: {
        DZ: math.cos(0.3) * math.cos(-0.4) * 5.0 / M - p.gravity}),
    "u_z u_x / M (not u_x^2 / M)": ({}, {0: 0.3, 1: -0.2, 2: 4.0}, {}, 0.0, lambda p, M, inr: {
        DX: 4.0 * 0.3 / M, DY: 4.0 * -0.2 / M, DZ: 4.0 / M - p.gravity}),
    "u_x without thrust does nothing": ({}, {0: 0.3, 1: -0.2}, {}, 0.0, lambda p, M, inr: {}),
    "q1 u_phi": ({}, {3: 2e-3}, {}, 0.0, lambda p, M, inr: {DPHI: p.arm_length * 2e-3 / inr[0]}),
    "q2 u_theta": ({}, {4: -3e-3}, {}, 0.0, lambda p, M, inr: {DTH: p.arm_length * -3e-3 / inr[1]}),
    "q3 u_psi": ({}, {5: 4e-3}, {}, 0.0, lambda p, M, inr: {
        DPSI: p.yaw_coefficient * 4e-3 / inr[2]}),
    "matched Delta": ({}, {}, {0: 0.1, 1: 0.2, 2: 0.3, 3: 0.4, 4: 0.5, 5: 0.6}, 0.0,
                      lambda p, M, inr: {DX: 0.1, DY: 0.2, DZ: 0.3 - p.gravity, DPHI: 0.4,
                                       DTH: 0.5, DPSI: 0.6}),
    "positions do not drive accelerations": ({X: 3.0, Y: -2.0, Z: 7.0, PSI: 1.0}, {}, {}, 9.0,
                                             lambda p, M, inr: {}),
}


@pytest.mark.parametrize("case", list(_CASES), ids=list(_CASES))
@pytest.mark.parametrize("which", ["reference", "distinct"])
def test_each_term_of_eq1_isolated(case, which, distinct_params):
    params = REFERENCE if which == "reference" else distinct_params
    state, inputs, dist, ob, expected = _CASES[case]
    z = np.zeros(12)
    for i, v in state.items():
        z[i] = v
    u = np.zeros(6)
    for i, v in inputs.items():
        u[i] = v
    delta = np.zeros(6)
    for i, v in dist.items():
        delta[i] = v
    want = np.zeros(12)
    want[0::2] = z[1::2]  # kinematics z_{2i-1}' = z_{2i}
    want[DZ] = -params.gravity
    for i, v in expected(params, params.mass, params.inertia).items():
        want[i] = v
    got = kernel_derivative(z, u, delta, ob, params)
    # rtol only: the entries that must be exactly zero are exactly zero
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)


def test_coupling_coefficients_are_not_trivially_zero_on_reference():
    """Guard for the isolated tests: on ``reference`` the inertia couplings and the
    gyroscopic terms are really present (I_yy - I_zz != 0, J_r != 0)."""
    i = REFERENCE.inertia
    assert i[1] - i[2] != 0 and i[2] - i[0] != 0 and REFERENCE.rotor_inertia > 0
    z = np.zeros(12)
    z[DPSI], z[DTH] = 1.0, 1.0
    a = kernel_derivative(z, np.zeros(6), np.zeros(6), 0.0, REFERENCE)
    assert a[DPHI] == pytest.approx((i[1] - i[2]) / i[0], rel=1e-13) and a[DPHI] < -0.9


def test_gyroscopic_signs():
    """eq. (1): ``phi'' = ... - J_r Omega_bar theta'``, ``theta'' = ... + J_r Omega_bar phi'``."""
    z = np.zeros(12)
    z[DPHI] = z[DTH] = 1e-3  # small: the quadratic drag is 1e-6 of the gyroscopic term
    a = kernel_derivative(z, np.zeros(6), np.zeros(6), 100.0, REFERENCE)
    assert a[DPHI] < 0 < a[DTH]


# ---------------------------------------------------------------------------------------------
# 4. RK4 order of convergence
# ---------------------------------------------------------------------------------------------
def test_rk4_observed_order_is_four():
    """Error at dt, dt/2, dt/4 over a fixed horizon vs a DOP853 solution at rtol 1e-13:
    the ratio of successive errors must be about 2^4.  A stage evaluated at the wrong time
    or with a wrong weight drops the order to 1-3."""
    params = REFERENCE
    dist = Disturbance(base=Harmonic(offset=(0.5, -0.3, 0.2, 1.0, -1.5, 0.8),
                                     amplitude=(2.0, 1.5, -1.0, 3.0, 2.5, -2.0),
                                     omega=(6.0, 5.0, 7.0, 8.0, 4.0, 9.0),
                                     phase=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6)))
    off, amp, om, ph = (np.array(v) for v in (dist.base.offset, dist.base.amplitude,
                                              dist.base.omega, dist.base.phase))
    sim = Simulator(get_scenario("paper-nominal", params=params), 1, saturate=False)
    z0 = np.array([0.1, 0.5, -0.2, 0.3, 0.4, -0.6, 0.3, 2.0, -0.2, -1.5, 0.5, 2.5])
    sim.reset_env(0, np.random.default_rng(0), state=z0, disturbance=dist)
    omega_bar = 150.0
    sim.cfg[:, C_OMEGA_BAR] = omega_bar
    u = np.array([0.2, -0.1, 1.3 * params.hover_thrust, 5e-2, -4e-2, 3e-2])
    t0, horizon = 0.37, 0.8

    def f(t, y):
        return rhs_eq6(y, u, off + amp * np.sin(om * t + ph), omega_bar, params)

    ref = solve_ivp(f, (t0, t0 + horizon), z0, method="DOP853", rtol=1e-13, atol=1e-14).y[:, -1]
    errors = []
    for n_sub in (20, 40, 80):
        z1 = _kernel.integrate(z0[None, :], u[None, :], np.array([t0]), sim.cfg, n_sub,
                               horizon / n_sub)
        errors.append(np.max(np.abs(z1[0] - ref)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] > 1e-10, errors  # still far above the reference's own error
    assert np.all((orders > 3.6) & (orders < 4.4)), (errors, orders)


# ---------------------------------------------------------------------------------------------
# 5. Batch == loop of singles, bit for bit
# ---------------------------------------------------------------------------------------------
def _batch_setup(n, name="heldout-random-sinusoid"):
    """States, per-row disturbances (a random family: each row different) and inputs."""
    # the ``reference`` plant: on ``paper`` the -K_fa phi'^2 term of eq. (6) (14.5 phi'^2)
    # blows a negative rate up in finite time, and NaN != NaN would hide the comparison
    sc = get_scenario(name, params="reference")
    rngs = [np.random.default_rng(100 + i) for i in range(n)]
    ds = [sc.disturbance.sample(r) for r in rngs]
    states = np.random.default_rng(7).normal(0.0, 0.2, size=(n, 12))
    actions = np.random.default_rng(8).uniform(-0.3, 0.3, size=(20, n, 6))
    return sc, ds, states, actions


@pytest.mark.parametrize("normalized", [True, False])
def test_batch_equals_loop_of_singles(normalized):
    n = 5
    sc, ds, states, actions = _batch_setup(n)
    batch = Simulator(sc, n, saturate=not normalized)
    singles = [Simulator(sc, 1, saturate=not normalized) for _ in range(n)]
    for i in range(n):
        batch.reset_env(i, np.random.default_rng(0), state=states[i], disturbance=ds[i])
        singles[i].reset_env(0, np.random.default_rng(0), state=states[i], disturbance=ds[i])
    assert not np.array_equal(batch.cfg[0], batch.cfg[1])  # the rows really differ
    scale = np.ones(6) if normalized else batch.u_half
    offset = np.zeros(6) if normalized else batch.u_trim
    for a in actions:
        act = offset + scale * a
        out_b = batch.step(act, normalized=normalized)
        for i in range(n):
            out_i = singles[i].step(act[i : i + 1], normalized=normalized)
            assert np.array_equal(out_b[i], out_i[0])
            assert np.array_equal(batch.z[i], singles[i].z[0])
            assert np.array_equal(batch.integ[i], singles[i].integ[0])
    assert np.array_equal(batch.k, np.full(n, len(actions)))
    assert np.all(np.isfinite(batch.z))


def test_parallel_kernel_equals_serial_kernel():
    n = 8
    sc, ds, states, actions = _batch_setup(n)
    sim = Simulator(sc, n)
    for i in range(n):
        sim.reset_env(i, np.random.default_rng(0), state=states[i], disturbance=ds[i])
    z_s, k_s, i_s = sim.z.copy(), sim.k.copy(), sim.integ.copy()
    z_p, k_p, i_p = sim.z.copy(), sim.k.copy(), sim.integ.copy()
    for a in actions[:5]:
        out_s = _kernel.step_batch(z_s, k_s, i_s, a, sim.cfg, True)
        out_p = _kernel.step_batch_parallel(z_p, k_p, i_p, a, sim.cfg, True)
        assert out_s.shape == out_p.shape == (n, N_OUT)
        assert np.array_equal(out_s, out_p)
    assert np.array_equal(z_s, z_p) and np.array_equal(k_s, k_p) and np.array_equal(i_s, i_p)
