"""Disturbance and reference terms: each against its closed form (NumPy, written here), random
compositions in the kernel against the same NumPy sums (property-based), derivatives against
finite differences, the slow path (callables) against the compiled terms, the paper scenarios
bit for bit against the kernel they replaced, and bad input."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadsmc_gym import _kernel
from quadsmc_gym import disturbances as dist
from quadsmc_gym import references as refs
from quadsmc_gym._layout import D_TYPE, DT_NOISE, N_DROW
from quadsmc_gym.scenarios import get_scenario, scenario_names
from quadsmc_gym.simulator import Simulator

T = np.linspace(-0.5, 20.0, 4101)
AMP = np.array([1.0, -2.0, 0.5, 3.0, 0.0, -0.25])


def window(t, on, off, outside=False):
    w = (t >= on) & (t < off)
    return ~w if outside else w


# ---------------------------------------------------------------------------------------------
# Each disturbance term against its closed form
# ---------------------------------------------------------------------------------------------
def shape(term: dict, t: np.ndarray) -> np.ndarray:
    """``A_i s(t)`` of one term spec, shape ``(len(t), 6)``, by the formulas of the docs."""
    kind = term["type"]
    a = np.broadcast_to(np.asarray(term.get("amplitude", term.get("slope", 0.0)), float), (6,))
    if kind == "constant":
        s = np.ones_like(t)
    elif kind == "harmonic":
        off = np.broadcast_to(np.asarray(term.get("offset", 0.0), float), (6,))
        w = np.broadcast_to(np.asarray(term.get("omega", 0.0), float), (6,))
        ph = np.broadcast_to(np.asarray(term.get("phase", 0.0), float), (6,))
        v = off + a * np.sin(w * t[:, None] + ph)
        return v * window(t, term.get("t_on", -np.inf), term.get("t_off", np.inf),
                          term.get("outside_window", False))[:, None]
    elif kind == "square":
        x = (t - term.get("t0", 0.0)) / term["period"]
        s = np.where(x - np.floor(x) < term.get("duty", 0.5), 1.0, term.get("low", 0.0))
    elif kind == "ramp":
        t0, th = term.get("t_start", 0.0), term.get("t_hold", np.inf)
        s = np.where(t < t0, 0.0, np.minimum(t, th) - t0)
    elif kind == "gust":
        t0, dur = term["t0"], term["duration"]
        s = np.where((t >= t0) & (t < t0 + dur), 0.5 * (1 - np.cos(2 * np.pi * (t - t0) / dur)), 0)
    elif kind == "table":
        a = np.broadcast_to(np.asarray(term.get("amplitude", 1.0), float), (6,))
        v = np.asarray(term["values"], float)
        cols = v if v.ndim == 2 else np.repeat(v[:, None], 6, 1)
        s6 = np.stack([np.interp(t, term["times"], cols[:, i]) for i in range(6)], axis=1)
        return a * s6 * window(t, term.get("t_on", -np.inf), term.get("t_off", np.inf),
                               term.get("outside_window", False))[:, None]
    else:
        raise AssertionError(kind)
    w = window(t, term.get("t_on", -np.inf), term.get("t_off", np.inf),
               term.get("outside_window", False))
    return (a * s[:, None]) * w[:, None]


CASES = {
    "constant": {"type": "constant", "amplitude": AMP.tolist()},
    "step": {"type": "constant", "amplitude": AMP.tolist(), "t_on": 4.0},
    "pulse": {"type": "constant", "amplitude": 2.0, "t_on": 4.0, "t_off": 4.3},
    "harmonic": {"type": "harmonic", "offset": 0.3, "amplitude": AMP.tolist(),
                 "omega": [0.5, 1, 1.5, 2, 2.5, 3], "phase": 0.4},
    "harmonic-outside": {"type": "harmonic", "offset": 1.0, "amplitude": -0.1, "omega": 2.0,
                         "t_on": 10.0, "t_off": 15.0, "outside_window": True},
    "square": {"type": "square", "amplitude": AMP.tolist(), "period": 1.3, "duty": 0.3, "t0": 0.2},
    "square-bipolar": {"type": "square", "amplitude": 1.5, "period": 2.0, "duty": 0.5, "low": -1.0,
                       "t_on": 3.0, "t_off": 9.0},
    "ramp-hold": {"type": "ramp", "slope": AMP.tolist(), "t_start": 2.0, "t_hold": 5.5},
    "ramp": {"type": "ramp", "slope": 0.2, "t_start": 1.0},
    "gust": {"type": "gust", "amplitude": AMP.tolist(), "t0": 3.0, "duration": 0.8},
    "table": {"type": "table", "times": [0.0, 1.0, 2.5, 7.0, 12.0],
              "values": [0.0, 1.0, -0.5, 2.0, 0.0], "amplitude": AMP.tolist()},
    "table-per-axis": {"type": "table", "times": [1.0, 2.0, 4.0],
                       "values": np.arange(18.0).reshape(3, 6).tolist(), "t_on": 1.5, "t_off": 3.5},
}


@pytest.mark.parametrize("name", list(CASES))
def test_term_matches_closed_form(name):
    spec = CASES[name]
    got = dist.disturbance_from_spec([spec]).evaluate(T)
    np.testing.assert_allclose(got, shape(spec, T), rtol=0, atol=1e-12)


def test_shapes_at_their_corners():
    """Exact values at the switching times (a wrong comparison or an off-by-one shows here)."""
    sq = dist.square(2.0, period=1.0, duty=0.25, t0=0.5)
    np.testing.assert_array_equal(sq.evaluate(np.array([0.5, 0.7499, 0.75, 1.4999, 1.5]))[:, 0],
                                  [2.0, 2.0, 0.0, 0.0, 2.0])
    r = dist.ramp(0.5, t_start=2.0, t_hold=4.0)
    np.testing.assert_allclose(r.evaluate(np.array([1.0, 2.0, 3.0, 4.0, 9.0]))[:, 3],
                               [0.0, 0.0, 0.5, 1.0, 1.0], atol=0)
    g = dist.Gust(3.0, t0=1.0, duration=2.0)
    np.testing.assert_allclose(g.evaluate(np.array([0.99, 1.0, 2.0, 3.0]))[:, 1],
                               [0.0, 0.0, 3.0, 0.0], atol=1e-15)
    p = dist.pulse(4.0, t_on=1.0, width=0.5)
    np.testing.assert_array_equal(p.evaluate(np.array([0.999, 1.0, 1.499, 1.5]))[:, 2],
                                  [0.0, 4.0, 4.0, 0.0])


def test_sum_is_in_order_and_add_composes():
    a = dist.Harmonic(1.0, -0.1, 2.0)
    b = dist.step(0.5, t_on=3.0)
    c = dist.gust(1.0, t_on=5.0, duration=1.0)
    d = a + b + c
    assert isinstance(d, dist.Disturbance) and len(d.terms) == 3
    np.testing.assert_allclose(d.evaluate(T), a.evaluate(T) + b.evaluate(T) + c.evaluate(T),
                               rtol=0, atol=1e-15)
    assert (a + (b + c)) == d and sum([a, b, c]) == d
    assert d.t_on == 3.0 and d.t_off == math.inf  # the event window: first start, last end
    assert pickle.loads(pickle.dumps(d)) == d


# ---- noise -------------------------------------------------------------------------------------
@pytest.mark.parametrize("form", ["first-order", "dryden"])
def test_noise_is_seeded_coloured_and_interpolated(form):
    term = dist.noise(amplitude=[0.5, 1.0, 2.0, 0.0, 1.0, 1.0], tau=0.3, form=form, dt=0.01)
    d = term + dist.Constant(0.0)
    with pytest.raises(ValueError, match="seed"):
        d.pack()  # not drawn: no seed source
    a = d.sample(np.random.default_rng(3), horizon=400.0)
    b = d.sample(np.random.default_rng(3), horizon=400.0)
    c = d.sample(np.random.default_rng(4), horizon=400.0)
    grid = np.arange(0.0, 400.0, 0.01)
    va, vb, vc = a.evaluate(grid), b.evaluate(grid), c.evaluate(grid)
    assert np.array_equal(va, vb) and not np.array_equal(va, vc)  # same seed, same gusts
    assert np.all(va[:, 3] == 0.0)  # zero amplitude, no noise
    # stationary standard deviation = amplitude (40000 correlated samples: ~5 %)
    np.testing.assert_allclose(va[:, [0, 1, 2, 4, 5]].std(axis=0), [0.5, 1, 2, 1, 1], rtol=0.1)
    # linear interpolation of the grid samples in between
    s = a.terms[0].samples
    mid = np.arange(0.005, 10.0, 0.01)
    np.testing.assert_allclose(a.evaluate(mid)[:, 1], 1.0 * 0.5 * (s[:1000, 1] + s[1:1001, 1]),
                               rtol=0, atol=1e-12)
    # autocorrelation against the closed forms: first order exp(-xi/tau), Dryden lateral
    # (1 - xi/(2 tau)) exp(-xi/tau)
    x = va[:, 1]
    for lag in (1, 10, 30):
        xi = 0.01 * lag
        rho = float(np.corrcoef(x[:-lag], x[lag:])[0, 1])
        want = math.exp(-xi / 0.3) * (1.0 if form == "first-order" else 1.0 - xi / 0.6)
        assert abs(rho - want) < 0.03, (lag, rho, want)
    # a seed of its own: the same gusts whatever the generator
    own = dist.noise(1.0, tau=0.5, seed=11) + dist.Constant(0.0)
    e1 = own.sample(np.random.default_rng(0), horizon=5.0).evaluate(grid[:400])
    e2 = own.sample(np.random.default_rng(1), horizon=5.0).evaluate(grid[:400])
    assert np.array_equal(e1, e2) and not own.random


def _reference_noise(w, dt, tau, form):
    """The noise forms' exact discretisation from white noise ``w`` ``(n, k)`` of one axis, by
    scipy (independent of the package's Van Loan and recursion): first order ``x_0 = w_0``,
    ``x_{j+1} = a x_j + sqrt(1 - a^2) w_{j+1}``; Dryden ``(1 + sqrt3 tau s) / (1 + tau s)^2``
    in state form, stationary start, scaled to unit variance."""
    import scipy.linalg

    if form == "first-order":
        a = math.exp(-dt / tau)
        x = np.empty(w.shape[0])
        x[0] = w[0, 0]
        for j in range(1, w.shape[0]):
            x[j] = a * x[j - 1] + math.sqrt(1.0 - a * a) * w[j, 0]
        return x
    A = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    B = np.array([[0.0], [1.0 / tau**2]])
    C = np.array([1.0, math.sqrt(3.0) * tau])
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:], M[2:, 2:] = -A, B @ B.T, A.T
    E = scipy.linalg.expm(M * dt)
    Phi = E[2:, 2:].T
    Q = Phi @ E[:2, 2:]
    P = scipy.linalg.solve_discrete_lyapunov(Phi, 0.5 * (Q + Q.T))
    Lq, Lp = np.linalg.cholesky(0.5 * (Q + Q.T)), np.linalg.cholesky(0.5 * (P + P.T))
    x = np.empty((w.shape[0], 2))
    x[0] = Lp @ w[0]
    for j in range(1, w.shape[0]):
        x[j] = Phi @ x[j - 1] + Lq @ w[j]
    return (x @ C) / math.sqrt(C @ P @ C)


@pytest.mark.parametrize("form", ["first-order", "dryden"])
def test_noise_draws_one_stream_in_term_order_on_the_active_axes(form):
    """A disturbance's noise terms draw, in the terms' order, ``n`` samples of ``k`` filter
    states on each axis they act on (nonzero amplitude) and nothing for the others; the
    samples are the filter's exact discretisation of those draws (against an independent
    scipy construction), and one ``sample`` draws what the terms' own draws would."""
    amps = ([0.5, 1.0, 2.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    terms = [dist.noise(amplitude=amps[0], tau=0.3, form=form, dt=0.01),
             dist.Harmonic(amplitude=0.2, omega=1.0),
             dist.noise(amplitude=amps[1], tau=0.7, form=form, dt=0.05, duration=2.0),
             dist.noise(amplitude=1.0, tau=0.4, form="first-order", dt=0.02, seed=3)]
    d = dist.Disturbance(terms)
    k = 1 if form == "first-order" else 2
    horizon = 3.0
    ns = (int(math.ceil(horizon / 0.01 - 1e-9)) + 2, int(math.ceil(2.0 / 0.05 - 1e-9)) + 2)
    for rep in range(2):  # (the second draw uses the cached plan)
        rng = np.random.default_rng(10 + rep)
        drawn = d.sample(rng, horizon)
        after = rng.standard_normal(4)
        ref = np.random.default_rng(10 + rep)
        w1 = ref.standard_normal((ns[0], k, 5))  # axes 0, 1, 2, 4, 5
        w2 = ref.standard_normal((ns[1], k, 1))  # axis 2
        assert np.array_equal(after, ref.standard_normal(4))  # nothing else drawn
        # the terms' own draws give the same samples
        rng = np.random.default_rng(10 + rep)
        one_by_one = [t.draw(rng, horizon) for t in (terms[0], terms[2])]
        for a, b in zip((drawn.terms[0], drawn.terms[2]), one_by_one, strict=True):
            assert np.array_equal(a.samples, b.samples)
        s1, s2 = drawn.terms[0].samples, drawn.terms[2].samples
        assert s1.shape == (ns[0], 6) and s2.shape == (ns[1], 6)
        assert np.all(s1[:, 3] == 0.0) and np.all(s2[:, [0, 1, 3, 4, 5]] == 0.0)
        for q, axis in enumerate((0, 1, 2, 4, 5)):
            np.testing.assert_allclose(s1[:, axis], _reference_noise(w1[:, :, q], 0.01, 0.3, form),
                                       rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(s2[:, 2], _reference_noise(w2[:, :, 0], 0.05, 0.7, form),
                                   rtol=1e-9, atol=1e-9)
        assert drawn.terms[1] is terms[1]
        seeded = terms[3].draw(None, horizon)
        assert np.array_equal(drawn.terms[3].samples, seeded.samples)
    with pytest.raises(ValueError, match="seed"):
        d.sample(None, horizon)


def test_a_draw_is_a_disturbance_like_any_other():
    """A drawn disturbance (its terms made on first use) packs, evaluates, compares, pickles
    and reports its window like one built from the same terms."""
    amp = [0.5, 0.0, 0.3, 0.0, 0.2, 0.1]
    d = dist.Disturbance([dist.Harmonic(amplitude=amp, omega=2.0).during(1.0, 3.0),
                          dist.noise(amp, tau=0.4, dt=0.02),
                          dist.noise([0, 1, 0, 0, 0, 0], tau=0.4, dt=0.02, form="dryden"),
                          dist.Constant(amp, t_on=0.5)], name="drawn")
    rates = (0.001, 10)
    t = np.linspace(0.0, 4.0, 333)
    for rep in range(3):  # the first draw packs the template, the others copy it
        drawn = d.sample(np.random.default_rng(rep), 4.0)
        block = drawn.pack(rates)
        built = dist.Disturbance(drawn.terms, name="drawn")
        assert np.array_equal(block, built.pack(rates)) and np.array_equal(block[:1], [4.0])
        assert np.array_equal(drawn.evaluate(t), built.evaluate(t))
        assert drawn == built
        assert (drawn.t_on, drawn.t_off) == (0.5, math.inf) == (built.t_on, built.t_off)
        assert drawn.random and built.random
        again = pickle.loads(pickle.dumps(d.sample(np.random.default_rng(rep), 4.0)))
        assert np.array_equal(again.pack(rates), block)  # (noise terms equal by identity)
        assert np.array_equal(again.evaluate(t), drawn.evaluate(t))


def test_noisy_reset_fast_path_equals_the_general_reset():
    """A scenario whose only draws are its noise terms and ``z(0)`` resets through the
    simulator's fast path; the general path (taken when ``params`` is given) draws the same."""
    amp = [0.5, 0.4, 0.3, 0.2, 0.15, 0.1]
    for noise in (0.0, 0.01):
        sc = get_scenario("paper-abrupt").replace(
            disturbance=dist.paper_abrupt() + dist.noise(amp, tau=0.5, dt=0.05),
            initial_noise=noise)
        fast, general = Simulator(sc, 3), Simulator(sc, 3)
        assert fast._noisy is not None
        for rep in range(3):
            for i in range(3):
                fast.reset_env(i, np.random.default_rng(10 * rep + i), start_step=rep)
                general.reset_env(i, np.random.default_rng(10 * rep + i), start_step=rep,
                                  params=sc.params)
            assert np.array_equal(fast.cfg, general.cfg) and np.array_equal(fast.z, general.z)
            assert np.array_equal(fast.k, general.k)
            tt = np.linspace(0.0, 20.0, 501)
            assert all(np.array_equal(a.evaluate(tt), b.evaluate(tt))
                       for a, b in zip(fast.disturbances, general.disturbances, strict=True))
            for _ in range(20):
                fast.step(np.zeros((3, 6)))
                general.step(np.zeros((3, 6)))
            assert np.array_equal(fast.z, general.z)


def test_first_order_batch_equals_the_general_recursion():
    """The compiled first-order filter over several terms gives the bits of the k-state
    recursion with ``k = 1`` on each term (the form the samples had before it)."""

    rng = np.random.default_rng(0)
    terms = [(37, 0.9, (0, 1, 2, 3, 4, 5)), (5, 0.2, (4,)), (60, 0.99, (1, 3))]
    w_parts, spec, axes, lo, at = [], [], [], 0, 0
    for n, a, on in terms:
        w_parts.append(rng.standard_normal(n * len(on)))
        c = math.sqrt(1.0 - a * a)
        spec.append((lo, n, a, c, at, len(on)))
        axes.append(on + (0,) * (6 - len(on)))
        lo += n * len(on)
        at += 6 * n
    x = np.full(at, np.nan)
    _kernel.first_order(np.concatenate(w_parts), np.array(spec), np.array(axes), x)
    at = 0
    for (n, a, on), w in zip(terms, w_parts, strict=True):
        c = math.sqrt(1.0 - a * a)
        want = _kernel.linear_recursion(np.array([[a]]), np.array([[c]]),
                                        w.reshape(n, 1, -1)[0], w.reshape(n, 1, -1))[:, 0]
        got = x[at : at + 6 * n].reshape(n, 6)
        assert np.array_equal(got[:, list(on)], want)
        assert np.all(got[:, [i for i in range(6) if i not in on]] == 0.0)
        at += 6 * n


def test_noise_episode_in_env_is_seeded():
    sc = get_scenario("hover-nominal").replace(
        disturbance=dist.paper_nominal() + dist.noise(0.5, tau=0.2, form="dryden"),
        initial_noise=0.0)
    sim = Simulator(sc, 2)
    sim.reset([np.random.default_rng(5), np.random.default_rng(5)])
    for _ in range(50):
        sim.step(np.zeros((2, 6)))
    assert np.array_equal(sim.z[0], sim.z[1])
    other = Simulator(sc, 1)
    other.reset([np.random.default_rng(6)])
    for _ in range(50):
        other.step(np.zeros((1, 6)))
    assert not np.array_equal(other.z[0], sim.z[0])


# ---------------------------------------------------------------------------------------------
# Random compositions: kernel == NumPy (property-based)
# ---------------------------------------------------------------------------------------------
finite = st.floats(-3.0, 3.0, allow_nan=False)
amp6 = st.lists(finite, min_size=6, max_size=6)
times = st.floats(0.0, 18.0, allow_nan=False)


@st.composite
def windows(draw):
    if draw(st.booleans()):
        return {}
    on = draw(times)
    off = on + draw(st.floats(0.0, 8.0))
    return {"t_on": on, "t_off": off, "outside_window": draw(st.booleans())}


@st.composite
def term_specs(draw):
    kind = draw(st.sampled_from(["constant", "harmonic", "square", "ramp", "gust", "table"]))
    spec: dict = {"type": kind}
    if kind == "constant":
        spec["amplitude"] = draw(amp6)
    elif kind == "harmonic":
        spec.update(offset=draw(amp6), amplitude=draw(amp6),
                    omega=draw(st.lists(st.floats(0.0, 6.0), min_size=6, max_size=6)),
                    phase=draw(st.floats(-3.0, 3.0)))
    elif kind == "square":
        spec.update(amplitude=draw(amp6), period=draw(st.floats(0.1, 5.0)),
                    duty=draw(st.floats(0.05, 0.95)), t0=draw(times),
                    low=draw(st.sampled_from([0.0, -1.0])))
    elif kind == "ramp":
        t0 = draw(times)
        spec.update(slope=draw(amp6), t_start=t0, t_hold=t0 + draw(st.floats(0.0, 10.0)))
    elif kind == "gust":
        spec.update(amplitude=draw(amp6), t0=draw(times), duration=draw(st.floats(0.1, 5.0)))
    else:
        n = draw(st.integers(2, 8))
        gaps = draw(st.lists(st.floats(0.1, 4.0), min_size=n - 1, max_size=n - 1))
        spec.update(times=(draw(times) + np.concatenate([[0.0], np.cumsum(gaps)])).tolist(),
                    values=draw(st.lists(finite, min_size=n, max_size=n)), amplitude=draw(amp6))
    spec.update(draw(windows()))
    return spec


@settings(max_examples=60, deadline=None)
@given(st.lists(term_specs(), min_size=1, max_size=10))
def test_random_compositions_in_the_kernel_equal_numpy(specs):
    t = np.linspace(-1.0, 25.0, 521)
    got = dist.disturbance_from_spec(specs).evaluate(t)
    want = sum(shape(s, t) for s in specs)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11)


# ---------------------------------------------------------------------------------------------
# References: new terms, exact derivatives
# ---------------------------------------------------------------------------------------------
WP_T = [0.0, 2.0, 3.5, 7.0]
WP_P = [[0.0, 0.0, 1.0], [1.0, -0.5, 1.5], [1.0, 1.0, 1.0], [-0.5, 0.0, 2.0]]
TAB_T = np.linspace(0.0, 8.0, 17)
TAB_V = np.stack([np.sin(TAB_T), np.cos(0.5 * TAB_T), 0.1 * TAB_T, 0 * TAB_T, 0 * TAB_T,
                  0.2 * np.sin(TAB_T)], axis=1)
NEW_REFERENCES = {
    "waypoints": refs.waypoints(WP_T, WP_P),
    "table": refs.table(TAB_T, TAB_V),
    "piecewise": refs.piecewise_polynomial([0.0, 1.0, 3.0], [[0.0, 1.0, 0.5, -0.2],
                                                             [1.3, 0.4, -0.1, 0.05]],
                                           amplitude=[1, 2, 0, 0, 0, 0]),
    "polynomial": refs.Reference(terms=(refs.Polynomial((0.1, -0.2, 0.3, 0.05, -0.01, 0.001),
                                                        t0=1.0, amplitude=(1, 0, 2, 0, 0, 1)),)),
    "sum": refs.hover((0.0, 0.0, 1.0)) + refs.Sinusoid((0.3, 0, 0, 0.1, 0, 0), 1.7, 0.2, 0.5, 2.0)
    + refs.SmoothStep((0, 1, 0, 0, 0, 0), 2.0, 3.0),
}


@pytest.mark.parametrize("name", list(NEW_REFERENCES))
def test_reference_derivatives_match_finite_differences(name):
    ref = NEW_REFERENCES[name]
    t = np.linspace(-0.7, 9.3, 263) + 1e-3  # off the breakpoints
    h = 1e-5
    q, dq, ddq = ref.evaluate(t)
    qp, dqp, _ = ref.evaluate(t + h)
    qm, dqm, _ = ref.evaluate(t - h)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), rtol=0, atol=2e-8)
    np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), rtol=0, atol=2e-7)


def test_waypoints_rest_at_each_waypoint_and_table_interpolates():
    q, dq, ddq = NEW_REFERENCES["waypoints"].evaluate(np.array(WP_T))
    np.testing.assert_allclose(q[:, :3], WP_P, atol=1e-15)
    assert np.all(dq == 0.0) and np.all(ddq == 0.0)
    q, dq, ddq = NEW_REFERENCES["table"].evaluate(TAB_T)
    np.testing.assert_allclose(q, TAB_V, atol=1e-12)
    # zero slope at both ends, held (value, zero derivatives) outside
    np.testing.assert_allclose(dq[[0, -1]], 0.0, atol=1e-12)
    qo, dqo, ddqo = NEW_REFERENCES["table"].evaluate(np.array([-1.0, 9.0]))
    np.testing.assert_allclose(qo, TAB_V[[0, -1]], atol=1e-12)
    assert np.all(dqo == 0) and np.all(ddqo == 0)
    # C2 at the interior knots
    eps = 1e-9
    _, d_l, dd_l = NEW_REFERENCES["table"].evaluate(TAB_T[1:-1] - eps)
    _, d_r, dd_r = NEW_REFERENCES["table"].evaluate(TAB_T[1:-1] + eps)
    np.testing.assert_allclose(dd_l, dd_r, atol=1e-6)


def test_piecewise_polynomial_closed_form():
    pp = NEW_REFERENCES["piecewise"]
    t = np.array([0.5, 2.0])
    q, dq, _ = pp.evaluate(t)
    want0 = 0.0 + 1.0 * 0.5 + 0.5 * 0.25 - 0.2 * 0.125
    want1 = 1.3 + 0.4 * 1.0 - 0.1 * 1.0 + 0.05 * 1.0
    np.testing.assert_allclose(q[:, 0], [want0, want1], atol=1e-15)
    np.testing.assert_allclose(q[:, 1], [2 * want0, 2 * want1], atol=1e-15)
    np.testing.assert_allclose(dq[0, 0], 1.0 + 2 * 0.5 * 0.5 - 3 * 0.2 * 0.25, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Bit identity with the recorded trajectories
# ---------------------------------------------------------------------------------------------
FIXTURE = Path(__file__).parent / "data" / "scenario_trajectories.npz"


@pytest.mark.parametrize("name", ["paper-nominal", "paper-abrupt"])
def test_paper_scenarios_bit_identical_states(name):
    from _trajectories import record

    want = np.load(FIXTURE)[f"{name}/z"]
    assert np.array_equal(record(name)["z"][:, 0], want)


def test_every_named_scenario_bit_identical():
    """States, output rows, reference and disturbance of every named scenario hash to the
    values recorded in the fixture (``tests/_trajectories.py``)."""
    from _trajectories import digest, record

    fixture = np.load(FIXTURE)
    names = [k.split("/")[0] for k in fixture.files if k.endswith("/sha256")]
    assert set(names) <= set(scenario_names()) and "paper-abrupt" in names
    for name in names:
        assert digest(record(name)) == str(fixture[f"{name}/sha256"]), name


# ---------------------------------------------------------------------------------------------
# The slow path and the protocol
# ---------------------------------------------------------------------------------------------
def _run(sc, steps=150, rows=1):
    sim = Simulator(sc, rows)
    sim.reset([np.random.default_rng(0) for _ in range(rows)])
    outs = [sim.step(np.full((rows, 6), 0.02)) for _ in range(steps)]
    return sim.z.copy(), np.array(outs)


def test_callable_disturbance_equals_compiled_terms():
    sc = get_scenario("paper-abrupt-reference")

    def f(t):
        if 10.0 <= t < 15.0:
            return [0.0 + 2.5 * math.sin(2.0 * t + 0.0)] * 6
        return [1.0 + -0.1 * math.sin(2.0 * t + 0.0)] * 6

    sc_f = sc.replace(disturbance=f, duration=2.0)
    assert isinstance(sc_f.disturbance, dist.CallableDisturbance)
    z_c, out_c = _run(sc.replace(duration=2.0))
    z_f, out_f = _run(sc_f)
    np.testing.assert_allclose(z_f, z_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out_f, out_c, rtol=0, atol=1e-12)

    seen = []

    def g(t, state):  # the state at the start of each control interval
        seen.append(np.array(state))
        return np.zeros(6)

    sim = Simulator(sc.replace(disturbance=g, duration=1.0), 1)
    sim.reset([np.random.default_rng(0)])
    z0 = sim.z[0].copy()
    seen.clear()
    sim.step(np.zeros((1, 6)))
    assert len(seen) == 2 * sim.n_substeps + 1 and np.array_equal(seen[0], z0)


def test_callable_reference_equals_compiled_reference():
    sc = get_scenario("circle-abrupt").replace(duration=1.5)
    ref = sc.reference
    sc_f = sc.replace(reference=lambda t: [a[0] for a in ref.evaluate(np.array([t]))])
    z_c, out_c = _run(sc, rows=2)
    z_f, out_f = _run(sc_f, rows=2)
    np.testing.assert_array_equal(z_f, z_c)
    np.testing.assert_array_equal(out_f, out_c)


def test_protocol_violations_are_refused_at_construction():
    class SquareBurst:  # sample() returns something that is not a disturbance
        def sample(self, rng):
            return self

    with pytest.raises(ValueError, match="a disturbance must be a Term or Disturbance"):
        get_scenario("paper-nominal", disturbance=SquareBurst())
    with pytest.raises(ValueError, match="a disturbance must be"):
        get_scenario("paper-nominal", disturbance=object())
    with pytest.raises(ValueError, match="6 numbers"):
        get_scenario("paper-nominal", disturbance=lambda t: (1.0, 2.0))
    with pytest.raises(ValueError, match="a reference must be"):
        get_scenario("paper-nominal", reference=42)
    with pytest.raises(ValueError, match="q_d"):
        get_scenario("paper-nominal", reference=lambda t: np.zeros(6))


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec, words", [
    ({"type": "sawtooth"}, ["term 0", "unknown type", "allowed"]),
    ({"type": "square", "amplitude": 1.0}, ["square.period", "required"]),
    ({"type": "square", "period": -1.0}, ["square.period", "(0.0, inf"]),
    ({"type": "square", "period": 1.0, "duty": 1.0}, ["square.duty", "(0.0, 1.0)"]),
    ({"type": "square", "period": 1.0, "duty": 0.0}, ["square.duty"]),
    ({"type": "harmonic", "omega": math.nan}, ["harmonic.omega", "finite"]),
    ({"type": "harmonic", "amplitude": [1.0, 2.0]}, ["harmonic.amplitude", "6 values"]),
    ({"type": "constant", "amplitude": math.inf}, ["constant.amplitude", "finite"]),
    ({"type": "constant", "t_on": 5.0, "t_off": 4.0}, ["constant", "t_on <= t_off"]),
    ({"type": "constant", "t_on": math.nan}, ["constant.t_on"]),
    ({"type": "table", "times": [0.0, 1.0, 1.0], "values": [0, 1, 2]},
     ["table.times", "strictly increasing"]),
    ({"type": "table", "times": [0.0, 1.0]}, ["table.values", "required"]),
    ({"type": "table", "times": [0.0, 1.0], "values": [0.0, math.nan]}, ["table.values", "finite"]),
    ({"type": "ramp", "slope": 1.0, "t_start": 3.0, "t_hold": 2.0}, ["ramp.t_hold", "[3.0, inf"]),
    ({"type": "gust", "amplitude": 1.0, "t0": 1.0, "duration": 0.0}, ["gust.duration"]),
    ({"type": "gust", "amplitude": 1.0, "duration": 1.0}, ["gust.t0", "required"]),
    ({"type": "noise", "amplitude": 1.0}, ["noise.tau", "required"]),
    ({"type": "noise", "tau": 1.0, "form": "pink"}, ["noise.form", "first-order"]),
    ({"type": "noise", "tau": 1.0, "amplitude": -1.0}, ["noise.amplitude", "[0.0, inf"]),
    ({"type": "harmonic", "frequency": 1.0}, ["unknown field", "frequency"]),
])
def test_bad_terms_raise_naming_term_and_field(spec, words):
    with pytest.raises(ValueError) as err:
        dist.disturbance_from_spec([spec])
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_bad_reference_terms():
    with pytest.raises(ValueError, match="waypoints.times"):
        refs.waypoints([0.0, 0.0], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(ValueError, match="waypoints.points"):
        refs.waypoints([0.0, 1.0], [[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="smoothstep.rise_time"):
        refs.SmoothStep(1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="polynomial.coefficients"):
        refs.Polynomial(tuple(range(7)))
    with pytest.raises(ValueError, match="piecewise_polynomial.coefficients"):
        refs.piecewise_polynomial([0.0, 1.0, 2.0], [[1.0, 2.0]])
    with pytest.raises(ValueError, match="table.points"):
        refs.table([0.0, 1.0], [[0.0] * 6, [math.inf] * 6])
    with pytest.raises(ValueError, match="sinusoid.omega"):
        refs.Sinusoid(1.0, omega=math.nan)


# ---------------------------------------------------------------------------------------------
# The step grid: every row over the RK4 times of a control step at once
# ---------------------------------------------------------------------------------------------
def _many_harmonics(seed: int, n: int = 8, per_axis: bool = False):
    rng = np.random.default_rng(seed)
    terms = []
    for j in range(n):
        omega = rng.uniform(0.2, 30.0, 6) if per_axis else rng.uniform(0.2, 30.0)
        term = dist.Harmonic(rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6), omega,
                             rng.uniform(0, 2 * np.pi))
        if j % 3 == 1:  # windows with edges inside control steps, inside and outside
            on = rng.uniform(0.0, 10.0)
            term = term.during(on, on + rng.uniform(0.0005, 3.0)) if j % 2 else \
                term.outside(on, on + rng.uniform(0.0005, 3.0))
        terms.append(term)
    return sum(terms[1:], dist.Disturbance((terms[0],))) + dist.square(0.5, period=0.3)


def _rk4_times(t0: float, dt: float, n_sub: int) -> np.ndarray:
    """The ``2 n_sub + 1`` RK4 times of a control step, by the kernel's expressions."""
    out = []
    for m in range(2 * n_sub + 1):
        t = t0 + (m // 2) * dt
        out.append(t + 0.5 * dt if m % 2 == 1 else t)
    return np.array(out)


def _grids(block: np.ndarray, dt: float, n_sub: int, t_end: float):
    """``(times, grid values)`` of every control step of ``[0, t_end)``, stacked."""
    from quadsmc_gym import _kernel

    grid = np.empty((2 * n_sub + 1, 6))
    ts, gs = [], []
    for k in range(int(round(t_end / (n_sub * dt)))):
        t0 = k * (n_sub * dt)
        _kernel.disturbance_grid(t0, dt, n_sub, block, grid)
        ts.append(_rk4_times(t0, dt, n_sub))
        gs.append(grid.copy())
    return np.concatenate(ts), np.concatenate(gs)


@st.composite
def grid_term_specs(draw):
    """:func:`term_specs`, per-axis tables and seeded noise; windows start in [0, 3] s (their
    edges fall inside control steps of the grids below)."""
    kind = draw(st.sampled_from(["spec", "spec", "spec", "table6", "noise"]))
    if kind == "spec":
        spec = draw(term_specs())
    elif kind == "table6":
        n = draw(st.integers(2, 6))
        gaps = draw(st.lists(st.floats(0.05, 1.0), min_size=n - 1, max_size=n - 1))
        spec = {"type": "table", "times": (draw(st.floats(0.0, 2.0))
                                           + np.concatenate([[0.0], np.cumsum(gaps)])).tolist(),
                "values": draw(st.lists(amp6, min_size=n, max_size=n)), "amplitude": draw(amp6)}
    else:
        spec = {"type": "noise", "amplitude": draw(st.lists(st.floats(0.0, 2.0), min_size=6,
                                                            max_size=6)),
                "tau": draw(st.floats(0.05, 2.0)), "dt": draw(st.sampled_from([0.01, 0.037, 0.1])),
                "duration": 4.0, "seed": draw(st.integers(0, 2**16))}
    for key in ("t0", "t_start"):
        if key in spec:
            spec[key] = spec[key] % 3.0
    if "t_on" in spec:
        width = spec["t_off"] - spec["t_on"]
        spec["t_on"] = spec["t_on"] % 3.0
        spec["t_off"] = spec["t_on"] + min(width, 1.0)
    return spec


def _closed_form(specs, d: dist.Disturbance, t: np.ndarray) -> np.ndarray:
    """NumPy closed forms of the specs; noise terms by their interpolated samples."""
    want = np.zeros((t.size, 6))
    for spec, term in zip(specs, d.terms, strict=True):
        if spec["type"] != "noise":
            want += shape(spec, t)
            continue
        grid_t = np.arange(term.samples.shape[0]) * term.dt
        vals = np.stack([np.interp(t, grid_t, term.samples[:, i]) for i in range(6)], axis=1)
        want += np.asarray(term.amplitude) * vals * window(t, term.t_on, term.t_off,
                                                           term.outside_window)[:, None]
    return want


@settings(max_examples=40, deadline=None)
@given(st.lists(grid_term_specs(), min_size=1, max_size=12))
def test_random_compositions_on_the_grid_equal_numpy(specs):
    """The step grid of every term type (windows with edges inside control steps, at several
    ``dt``): bit for bit the direct evaluation below FAST_TRIG_MIN_ROWS rows, and the closed
    forms to 1e-12 relative at any size."""
    from quadsmc_gym import _kernel

    d = dist.draw(dist.disturbance_from_spec(specs), None, 4.0)
    block = d.pack()
    for dt, n_sub in ((1e-3, 10), (4e-4, 5), (2e-3, 3)):
        t, got = _grids(block, dt, n_sub, 3.5)
        if not _kernel.fast_trig(block):
            np.testing.assert_array_equal(got, d.evaluate(t))
        want = _closed_form(specs, d, t)
        np.testing.assert_allclose(got, want, rtol=1e-12,
                                   atol=1e-11 * max(1.0, np.abs(want).max()))


def test_grid_at_window_edges_on_the_rk4_times():
    """Window and shape edges exactly at RK4 times (``t >= t_on`` inside, ``t >= t_off``
    outside), in a block with the C library's trigonometry (the grid is the direct evaluation
    bit for bit) and in one with the kernel's."""
    dt, n_sub = 1e-3, 10
    t = _rk4_times(0.01, dt, n_sub)
    terms = [dist.Constant(AMP).during(t[3], t[8]),
             dist.Harmonic(0.2, AMP, 3.0).outside(t[1], t[5]),
             dist.ramp(AMP, t_start=t[4], t_hold=t[9]),
             dist.Gust(AMP, t0=t[2], duration=t[12] - t[2]),
             dist.table([t[6], t[10], 1.0], [1.0, -2.0, 0.5], AMP),
             dist.square(AMP, period=0.004, duty=0.25, t0=t[7])]
    few = dist.Disturbance(terms)
    many = dist.Disturbance(terms + [dist.Constant(0.5).outside(t[0], t[20])]
                            + [dist.Harmonic(amplitude=0.1 * AMP, omega=w) for w in (1.0, 2.0)])
    from quadsmc_gym import _kernel

    for d in (few, many):
        block = d.pack()
        assert _kernel.fast_trig(block) == (d is many)
        got = np.empty((2 * n_sub + 1, 6))
        _kernel.disturbance_grid(0.01, dt, n_sub, block, got)
        if d is few:
            np.testing.assert_array_equal(got, d.evaluate(t))
        np.testing.assert_allclose(got, sum(shape(term.to_spec(), t) for term in terms)
                                   + (0.0 if d is few else _closed_form(
                                       [term.to_spec() for term in many.terms[6:]],
                                       dist.Disturbance(many.terms[6:]), t)),
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed, per_axis", [(0, False), (1, True), (2, False)])
def test_fast_trig_grid_agrees_with_direct_evaluation_and_libm(seed, per_axis):
    """Blocks of FAST_TRIG_MIN_ROWS rows or more take the kernel's sine and cosine on the grid:
    the direct evaluation (the C library's) and the closed forms to 1e-12."""
    from quadsmc_gym import _kernel

    d = _many_harmonics(seed, per_axis=per_axis) + dist.Gust(0.4, t0=0.1, duration=0.15)
    block = d.pack()
    assert int(block[0]) >= dist.FAST_TRIG_MIN_ROWS and _kernel.fast_trig(block)
    specs = [term.to_spec() for term in d.terms]
    dt, n_sub = 1e-3, 10
    grid = np.empty((2 * n_sub + 1, 6))
    worst = 0.0
    for k in range(0, 2000, 7):
        t0 = k * 0.01
        _kernel.disturbance_grid(t0, dt, n_sub, block, grid)
        times = _rk4_times(t0, dt, n_sub)
        worst = max(worst, float(np.abs(grid - d.evaluate(times)).max()),
                    float(np.abs(grid - _closed_form(specs, d, times)).max()))
    assert worst < 1e-12


def test_grid_trajectory_equals_direct_and_named_scenarios_use_libm():
    from quadsmc_gym import _kernel
    from quadsmc_gym._layout import C_DIST, O_U

    for name in scenario_names():  # no named scenario takes the kernel's trigonometry
        d = dist.draw(get_scenario(name).disturbance, np.random.default_rng(0), 20.0)
        assert not _kernel.fast_trig(d.pack()), name
    d = _many_harmonics(3) + dist.Gust(0.4, t0=0.1, duration=0.15) + dist.table(
        [0.0, 0.07, 0.2], [[0.1] * 6, [0.5] * 6, [-0.2] * 6]) + dist.noise(0.3, tau=0.5, seed=1,
                                                                        duration=4.0)
    sc = get_scenario("paper-abrupt").replace(disturbance=d, duration=3.0)
    sim = Simulator(sc, 1)
    sim.reset([np.random.default_rng(0)])
    assert _kernel.fast_trig(sim.cfg[0, C_DIST:]) and _kernel.grid_block(sim.cfg[0, C_DIST:])
    rng = np.random.default_rng(5)
    z_direct = sim.z.copy()
    n_sub, dt = sim.n_substeps, sc.sim_dt
    for _ in range(30):  # the simulator (grid) against RK4 with Delta evaluated at each time
        t0 = sim.time.astype(float)
        out = sim.step(0.05 * rng.normal(size=(1, 6)))
        u = out[:, O_U : O_U + 6]
        z_direct = _kernel.integrate(z_direct, u, t0, sim.cfg, n_sub, dt, False)
    assert np.isfinite(sim.z).all()
    np.testing.assert_allclose(sim.z, z_direct, rtol=0, atol=1e-10)
    assert not np.array_equal(sim.z, z_direct)  # (the step tables: not bit for bit)


def test_step_tables_agree_with_direct_evaluation():
    """A block packed with the simulator's rates carries each harmonic and gust row's table of
    cos / sin(omega (t_m - t_0)): its grid is the direct evaluation to 1e-12; for other rates
    the tables are ignored (the grid of the block without them, bit for bit); blocks of fewer
    rows get no tables."""

    d = _many_harmonics(4, per_axis=True) + dist.Gust(AMP, t0=0.03, duration=0.05) \
        + dist.Gust(0.3, t0=0.0, duration=2.0).outside(0.5, 0.8)
    plain = d.pack()
    tabled = d.pack((1e-3, 10))
    assert tabled.size > plain.size and d.pack((1e-3, 10)) is tabled
    n_trig = sum(int(plain[1 + r * 24]) in (1, 4) for r in range(int(plain[0])))
    assert tabled.size - plain.size == n_trig * 2 * 21
    specs = [term.to_spec() for term in d.terms]
    for dt, n_sub, ignored in ((1e-3, 10, False), (1e-3, 5, True), (5e-4, 10, True)):
        t, got = _grids(tabled, dt, n_sub, 2.0)
        _, without = _grids(plain, dt, n_sub, 2.0)
        if ignored:
            np.testing.assert_array_equal(got, without)
        else:
            assert not np.array_equal(got, without)
        np.testing.assert_allclose(got, d.evaluate(t), rtol=0, atol=1e-12)
        np.testing.assert_allclose(got, _closed_form(specs, d, t), rtol=0, atol=1e-12)
    few = dist.Disturbance(d.terms[-3:])
    assert int(few.pack()[0]) < dist.FAST_TRIG_MIN_ROWS
    np.testing.assert_array_equal(few.pack((1e-3, 10)), few.pack())


def test_drawn_blocks_from_the_template_equal_a_fresh_pack():
    """A noisy disturbance re-drawn at each reset copies the block of its first draw and writes
    the new samples in place: the same block as packing every term again, for any rates."""
    d = dist.Disturbance([dist.Harmonic(0.1, AMP, 2.0), dist.noise(np.abs(AMP), tau=0.3, dt=0.02),
                          dist.square(AMP, period=0.3), dist.noise(0.5, tau=1.0, form="dryden"),
                          dist.Gust(AMP, t0=0.1, duration=0.4)]
                         + [dist.Harmonic(amplitude=AMP, omega=w) for w in (1.0, 3.0, 5.0)])
    rng = np.random.default_rng(3)
    for horizon in (2.0, 2.0, 3.0, 2.0):
        drawn = d.sample(rng, horizon)
        for rates in (None, (1e-3, 10), (1e-3, 10)):
            got = drawn.pack(rates)
            want = dist._pack_rows(drawn.terms, rates)
            np.testing.assert_array_equal(got, want)
    first = d.sample(np.random.default_rng(1), 2.0).pack()
    assert not np.array_equal(first, d.sample(np.random.default_rng(2), 2.0).pack())
    np.testing.assert_array_equal(first, d.sample(np.random.default_rng(1), 2.0).pack())


def test_single_axis_terms_of_one_type_share_a_row():
    """From FAST_TRIG_MIN_ROWS rows on, rows of one type, window and shape parameters on
    disjoint axes are merged (steps, tables on one time grid, noise on one sample grid): fewer
    rows, the same values to 1e-12 (closed forms and the direct evaluation), and a re-drawn
    block still the fresh pack."""
    tt = np.linspace(0.0, 2.0, 11)
    terms, specs = [], []
    for i in range(6):
        amp = np.where(np.arange(6) == i, AMP[i] + 0.5, 0.0)
        per_axis = [dist.Harmonic(amplitude=amp, omega=1.0 + i, phase=0.2),
                    dist.step(amp, t_on=0.3), dist.table(tt, np.cos(tt + i), amp),
                    dist.table(tt, np.sin(tt - i), amp).during(0.2, 1.4),
                    dist.noise(np.abs(amp), tau=0.5, dt=0.05)]
        terms += per_axis
    d = dist.Disturbance(terms)
    rng = np.random.default_rng(0)
    drawn = d.sample(rng, 3.0)
    block = drawn.pack()
    # 6 harmonics, 1 step, 1 + 1 tables, 1 noise
    assert int(block[0]) == 10 and int(dist._pack_rows(drawn.terms[:5])[0]) == 5
    # the noise row is summed last (after the rows of later terms): the rows before it are
    # what the draws share in the threaded step
    types = [int(block[1 + r * N_DROW + D_TYPE]) for r in range(10)]
    assert types.count(DT_NOISE) == 1 and types[-1] == DT_NOISE
    assert _kernel.shared_rows(block) == 9
    specs = [term.to_spec() for term in drawn.terms]
    t, got = _grids(block, 1e-3, 10, 2.5)
    np.testing.assert_allclose(got, drawn.evaluate(t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got, _closed_form(specs, drawn, t), rtol=0, atol=1e-12)
    for _ in range(3):
        again = d.sample(rng, 3.0)
        for rates in (None, (1e-3, 10)):
            np.testing.assert_array_equal(again.pack(rates), dist._pack_rows(again.terms, rates))
        np.testing.assert_allclose(again.evaluate(t), _closed_form(specs, again, t), rtol=0,
                                   atol=1e-12)
