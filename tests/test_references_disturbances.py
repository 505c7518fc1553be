"""References (Section 5) with their analytic derivatives, and the matched disturbances of
Sections 5.1/5.2 and the held-out families (eq. (6))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsmc_gym import disturbances as dist
from quadsmc_gym import references as refs
from quadsmc_gym.disturbances import Disturbance, Harmonic, RandomSinusoid, RandomStep

T = np.linspace(0.0, 20.0, 401)


# ---------------------------------------------------------------------------------------------
# References
# ---------------------------------------------------------------------------------------------
def test_paper_reference_is_section_5():
    q, dq, ddq = refs.paper().evaluate(T)
    want = np.zeros((T.size, 6))
    want[:, :3] = (0.25, 0.25, 0.5)
    want[:, 3] = 0.5 * (np.sin(T + 2) + np.cos(T + 2))
    want[:, 4] = 0.5 * np.sin(T + 2)
    want[:, 5] = math.pi / 5
    np.testing.assert_allclose(q, want, rtol=0, atol=1e-15)
    # analytic derivatives, written here by hand
    np.testing.assert_allclose(dq[:, 3], 0.5 * (np.cos(T + 2) - np.sin(T + 2)), atol=1e-15)
    np.testing.assert_allclose(dq[:, 4], 0.5 * np.cos(T + 2), atol=1e-15)
    np.testing.assert_allclose(ddq[:, 3], -0.5 * (np.sin(T + 2) + np.cos(T + 2)), atol=1e-15)
    np.testing.assert_allclose(ddq[:, 4], -0.5 * np.sin(T + 2), atol=1e-15)
    for a in (dq, ddq):
        assert np.all(a[:, [0, 1, 2, 5]] == 0.0)


ALL_REFERENCES = {
    "paper": refs.paper(),
    "paper-fast": refs.paper(phi_amplitude=0.3, theta_amplitude=0.7, phase=1.0, rate=2.5),
    "hover": refs.hover((0.5, -1.0, 2.0), psi=0.3),
    "step": refs.step((0.0, 0.5, 1.0), (2.0, -1.0, 3.0), t_start=1.0, rise_time=2.0, psi=0.2),
    "circle": refs.circle((0.1, 0.2, 1.0), radius=1.5, rate=0.7, psi=0.1),
    "helix": refs.helix((0.0, 0.0, 0.5), radius=1.0, rate=0.5, climb_rate=0.05),
    "figure8": refs.figure8((0.3, 0.0, 1.0), half_width=1.2, rate=0.6, psi=-0.4),
}


@pytest.mark.parametrize("name", list(ALL_REFERENCES))
def test_reference_derivatives_match_finite_differences(name):
    """Central differences with h = 1e-5: truncation O(h^2 |q'''|) ~ 1e-10, rounding
    ~ eps |q| / h ~ 1e-11; a wrong factor or sign in an analytic derivative is O(1)."""
    ref = ALL_REFERENCES[name]
    t = np.linspace(0.013, 9.7, 157)  # includes the step's rise window [1, 3]
    h = 1e-5
    q, dq, ddq = ref.evaluate(t)
    qp, dqp, _ = ref.evaluate(t + h)
    qm, dqm, _ = ref.evaluate(t - h)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), rtol=0, atol=1e-8)
    np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), rtol=0, atol=1e-8)
    assert np.all(np.isfinite(q))


def test_reference_shapes():
    ref = refs.paper()
    q, dq, ddq = ref.evaluate(1.5)
    assert q.shape == dq.shape == ddq.shape == (6,)
    q, dq, ddq = ref.evaluate(np.zeros((3, 4)))
    assert q.shape == dq.shape == ddq.shape == (3, 4, 6)


def test_step_reference_endpoints_and_monotone():
    ref = refs.step((0.0, 0.5, 1.0), (2.0, -1.0, 3.0), t_start=1.0, rise_time=2.0, psi=0.2)
    q, dq, ddq = ref.evaluate(np.array([0.0, 1.0, 3.0, 10.0]))
    np.testing.assert_array_equal(q[0, :3], (0.0, 0.5, 1.0))
    np.testing.assert_array_equal(q[1, :3], (0.0, 0.5, 1.0))
    np.testing.assert_allclose(q[2, :3], (2.0, -1.0, 3.0), atol=1e-15)
    np.testing.assert_array_equal(q[3, :3], (2.0, -1.0, 3.0))
    assert np.all(q[:, 5] == 0.2)
    assert np.all(dq[[0, 3]] == 0.0) and np.all(ddq[[0, 3]] == 0.0)
    tt = np.linspace(1.0, 3.0, 201)
    x = ref.evaluate(tt)[0][:, 0]
    assert np.all(np.diff(x) >= 0)
    # the midpoint of the quintic 10 t^3 - 15 t^4 + 6 t^5 is exactly half-way
    assert ref.evaluate(2.0)[0][0] == pytest.approx(1.0, abs=1e-15)


def test_circle_and_helix_geometry():
    t = np.linspace(0.0, 12.0, 97)
    q, dq, _ = refs.circle((0.1, 0.2, 1.0), radius=1.5, rate=0.7).evaluate(t)
    np.testing.assert_allclose(np.hypot(q[:, 0] - 0.1, q[:, 1] - 0.2), 1.5, atol=1e-14)
    np.testing.assert_allclose(np.hypot(dq[:, 0], dq[:, 1]), 1.5 * 0.7, atol=1e-14)
    assert np.all(q[:, 2] == 1.0)
    qh = refs.helix((0.0, 0.0, 0.5), radius=1.0, rate=0.5, climb_rate=0.05).evaluate(t)[0]
    np.testing.assert_allclose(qh[:, 2], 0.5 + 0.05 * t, atol=1e-15)


def test_figure8_formula():
    t = np.linspace(0.0, 12.0, 97)
    q = refs.figure8((0.3, 0.0, 1.0), half_width=1.2, rate=0.6).evaluate(t)[0]
    np.testing.assert_allclose(q[:, 0], 0.3 + 1.2 * np.sin(0.6 * t), atol=1e-15)
    np.testing.assert_allclose(q[:, 1], 0.6 * np.sin(1.2 * t), atol=1e-15)


def test_reference_validation():
    with pytest.raises(ValueError, match="kind"):
        refs.Reference("spiral", (1.0,))
    with pytest.raises(ValueError, match="values"):
        refs.Reference("hover", (1.0, math.nan))
    with pytest.raises(ValueError, match="values"):
        refs.Reference("hover", tuple(range(20)))
    with pytest.raises(ValueError, match="rise_time"):
        refs.step(rise_time=0.0)


# ---------------------------------------------------------------------------------------------
# Disturbances
# ---------------------------------------------------------------------------------------------
def test_paper_nominal_is_section_5_1():
    d = dist.paper_nominal().evaluate(T)
    np.testing.assert_allclose(d, np.repeat((1 - 0.1 * np.sin(2 * T))[:, None], 6, 1), atol=1e-15)


def test_paper_abrupt_is_section_5_2():
    d = dist.paper_abrupt()
    t = np.array([0.0, 9.99, 10.0, 12.3, 14.999, 15.0, 17.0])
    got = d.evaluate(t)
    nominal = 1 - 0.1 * np.sin(2 * t)
    burst = 2.5 * np.sin(2 * t)
    inside = (t >= 10.0) & (t < 15.0)
    want = np.where(inside, burst, nominal)
    np.testing.assert_allclose(got, np.repeat(want[:, None], 6, 1), atol=1e-15)
    assert inside.tolist() == [False, False, True, True, True, False, False]


def test_per_axis_harmonic_and_window():
    base = Harmonic(offset=(0, 1, 2, 3, 4, 5), amplitude=(1, 2, 3, 4, 5, 6),
                    omega=(0.5, 1, 1.5, 2, 2.5, 3), phase=(0, 0.1, 0.2, 0.3, 0.4, 0.5))
    burst = Harmonic(offset=-1.0, amplitude=0.5, omega=7.0, phase=(0.0, 1.0, 0.0, 1.0, 0.0, 1.0))
    d = Disturbance(base=base, burst=burst, t_on=2.0, t_off=3.0)
    t = np.array([0.7, 2.5, 3.5])
    got = d.evaluate(t)
    off, amp, om, ph = (np.array(v) for v in (base.offset, base.amplitude, base.omega, base.phase))
    b_ph = np.array(burst.phase)
    np.testing.assert_allclose(got[0], off + amp * np.sin(om * 0.7 + ph), atol=1e-15)
    np.testing.assert_allclose(got[1], -1.0 + 0.5 * np.sin(7.0 * 2.5 + b_ph), atol=1e-15)
    np.testing.assert_allclose(got[2], off + amp * np.sin(om * 3.5 + ph), atol=1e-15)


def test_step_and_impulse():
    s = dist.step(magnitude=(1, -2, 3, -4, 5, -6), t_on=4.0)
    got = s.evaluate(np.array([3.999, 4.0, 100.0]))
    np.testing.assert_array_equal(got[0], np.zeros(6))
    np.testing.assert_array_equal(got[1], (1, -2, 3, -4, 5, -6))
    np.testing.assert_array_equal(got[2], (1, -2, 3, -4, 5, -6))
    imp = dist.impulse(magnitude=8.0, t_on=10.0, width=0.2, base=dist._PAPER_BASE)
    t = np.array([9.99, 10.0, 10.1, 10.2])
    want_nom = 1 - 0.1 * np.sin(2 * t)
    want = want_nom + np.array([0.0, 8.0, 8.0, 0.0])
    np.testing.assert_allclose(imp.evaluate(t)[:, 0], want, atol=1e-14)
    with pytest.raises(ValueError, match="width"):
        dist.impulse(width=0.0)


def test_zero_disturbance():
    assert np.all(dist.zero().evaluate(T) == 0.0)


def test_deterministic_sample_is_itself():
    d = dist.paper_abrupt()
    assert d.sample(np.random.default_rng(0)) is d


def test_disturbance_shapes():
    d = dist.paper_nominal()
    assert d.evaluate(0.3).shape == (6,)
    assert d.evaluate(np.zeros((2, 5))).shape == (2, 5, 6)


@pytest.mark.parametrize("family", [RandomSinusoid(offset=0.5), RandomStep()],
                         ids=["sinusoid", "step"])
def test_random_families_use_only_the_given_generator(family):
    global_state = np.random.get_state()  # noqa: NPY002
    a = family.sample(np.random.default_rng(3))
    b = family.sample(np.random.default_rng(3))
    c = family.sample(np.random.default_rng(4))
    after = np.random.get_state()  # noqa: NPY002  (the global RNG was not touched)
    assert all(np.array_equal(x, y) for x, y in zip(global_state, after, strict=True))
    np.testing.assert_array_equal(a.to_array(), b.to_array())
    assert not np.array_equal(a.to_array(), c.to_array())


def test_random_sinusoid_ranges():
    fam = RandomSinusoid(offset=0.5, amplitude=(0.5, 2.0), omega=(0.5, 4.0))
    rng = np.random.default_rng(11)
    for _ in range(50):
        d = fam.sample(rng)
        assert np.all(np.array(d.base.offset) == 0.5)
        assert np.all((0.5 <= np.array(d.base.amplitude)) & (np.array(d.base.amplitude) <= 2.0))
        assert np.all((0.5 <= np.array(d.base.omega)) & (np.array(d.base.omega) <= 4.0))
        assert np.all((0.0 <= np.array(d.base.phase)) & (np.array(d.base.phase) < 2 * math.pi))
        assert math.isinf(d.t_on)  # no window


def test_random_step_ranges():
    fam = RandomStep(magnitude=(0.5, 2.0), t_on=(5.0, 15.0))
    rng = np.random.default_rng(12)
    signs = []
    for _ in range(50):
        d = fam.sample(rng)
        assert 5.0 <= d.t_on <= 15.0 and math.isinf(d.t_off)
        before, after = d.evaluate(np.array([d.t_on - 1e-9, d.t_on]))
        jump = after - before
        assert np.all((np.abs(jump) >= 0.5 - 1e-6) & (np.abs(jump) <= 2.0 + 1e-6))
        np.testing.assert_allclose(before, 1 - 0.1 * np.sin(2 * (d.t_on - 1e-9)), atol=1e-12)
        signs.append(np.sign(jump))
    assert np.any(np.array(signs) > 0) and np.any(np.array(signs) < 0)


def test_disturbance_validation():
    with pytest.raises(ValueError, match="offset"):
        Harmonic(offset=(1.0, 2.0))
    with pytest.raises(ValueError, match="amplitude"):
        Harmonic(amplitude=math.inf)
    with pytest.raises(ValueError, match="t_on <= t_off"):
        Disturbance(t_on=5.0, t_off=4.0)
    with pytest.raises(ValueError, match="amplitude"):
        RandomSinusoid(amplitude=(2.0, 1.0))
    with pytest.raises(ValueError, match="t_on"):
        RandomStep(t_on=(-1.0, 3.0))


# ---------------------------------------------------------------------------------------------
# Composed scenarios through the public paths
# ---------------------------------------------------------------------------------------------
def _composed_scenario():
    from quadsmc_gym import get_scenario

    t_rec = np.linspace(0.0, 3.0, 13)
    d = (dist.paper_nominal()
         + dist.square([1.5, 0, 0, 0, 0, 0], period=0.5, duty=0.25).during(0.5, 1.5)
         + dist.ramp([0, 0, 0.3, 0, 0, 0], t_start=0.2, t_hold=1.0)
         + dist.Harmonic(amplitude=[0, 0.8, 0, 0, 0, 0], omega=3.0).during(0.3, 0.6)
         + dist.Harmonic(amplitude=[0, 0.8, 0, 0, 0, 0], omega=3.0).during(1.2, 1.5)
         + dist.table(t_rec, 0.2 * np.sin(t_rec), amplitude=[0, 0, 0, 0, 0, 1])
         + dist.noise([0.3, 0.3, 0, 0, 0, 0], tau=0.5, form="dryden"))
    r = (refs.waypoints([0.0, 1.0, 2.0], [[0.25, 0.25, 0.5], [0.5, 0.25, 0.6], [0.5, 0.5, 0.5]])
         + refs.Sinusoid([0, 0, 0, 0, 0, 0.1], omega=0.5))
    return get_scenario("paper-abrupt-reference", disturbance=d, reference=r, duration=2.0)


def test_composed_scenario_runs_through_gym_make_and_run_closed_loop():
    import gymnasium as gym

    from baselines import BarrierAdaptiveNTSMC, run_closed_loop

    sc = _composed_scenario()
    env = gym.make("QuadSMC-v0", scenario=sc)
    obs, info = env.reset(seed=3)
    t = [info["time"]]
    seen = [info["disturbance"]]
    for _ in range(60):
        obs, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))
        seen.append(info["disturbance"])
        t.append(info["time"])
    drawn = env.unwrapped.sim.disturbances[0]
    np.testing.assert_allclose(np.array(seen), drawn.evaluate(np.array(t)), rtol=0, atol=0)
    q, _, _ = sc.reference.evaluate(np.array(t[-1]))
    np.testing.assert_allclose(info["reference"], q, atol=1e-15)
    ts = run_closed_loop(BarrierAdaptiveNTSMC, sc, duration=2.0)
    assert len(ts) >= 200
    err = ts[[c for c in ts.columns if c.startswith("e_")][:3]].to_numpy()
    # the expert flies it: the position error shrinks (paper gains: slowly) and stays finite
    assert np.all(np.isfinite(err))
    assert np.linalg.norm(err[-1]) < 0.6 * np.linalg.norm(err[0])
