"""The kernel's lockstep lanes (:mod:`quadsmc_gym._lanes`): a row's step gives the same bits
whether it is integrated in a lane group, alone (a batch of one, as the single env steps it),
row by row, or on threads -- on a mixed batch of scenarios, disturbance blocks evaluated
directly, on the grid and by the recurrence, odd friction, rotor mode and two substep
counts, with ``N`` not a multiple of the lanes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quadsmc_gym import _kernel, _lanes
from quadsmc_gym import disturbances as dist
from quadsmc_gym.params import PAPER, REFERENCE
from quadsmc_gym.scenarios import get_scenario
from quadsmc_gym.simulator import Simulator


def _many_harmonics(seed: int, n: int = 8):
    rng = np.random.default_rng(seed)
    terms = [dist.Harmonic(rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6), rng.uniform(0.2, 30.0),
                           rng.uniform(0, 2 * np.pi)) for _ in range(n)]
    return sum(terms[1:], dist.Disturbance((terms[0],)))


def _mixed_batch():
    """``(z, k, integ, cfg, action_rows)`` of a shuffled mixture of rows: per kind a
    simulator, the config rows padded to one width."""
    odd = get_scenario("paper-abrupt").replace(params=dataclasses.replace(PAPER, friction="odd"))
    kinds = [
        (get_scenario("paper-abrupt"), {}, 9),  # 2 rows: evaluated at each time
        (get_scenario("paper-nominal"), {}, 5),
        (get_scenario("heldout-random-sinusoid"), {}, 7),  # 6 rows: on the grid
        (get_scenario("heldout-gust"), {}, 3),
        (get_scenario("paper-abrupt").replace(disturbance=_many_harmonics(1)), {}, 6),
        (odd, {}, 6),  # odd friction, mixed into the same lane groups
        (get_scenario("paper-abrupt", sim_dt=0.002), {}, 6),  # n_sub = 5
        (get_scenario("hover-nominal", params=REFERENCE), {"action_mode": "rotor"}, 3),
    ]
    parts = []
    seed = 0
    for sc, kw, n in kinds:
        sim = Simulator(sc, n, **kw)
        sim.reset([np.random.default_rng(seed + i) for i in range(n)])
        seed += n
        parts.append(sim)
    width = max(s.cfg.shape[1] for s in parts)
    cfg = np.concatenate([np.pad(s.cfg, ((0, 0), (0, width - s.cfg.shape[1]))) for s in parts])
    z = np.concatenate([s.z for s in parts])
    k = np.concatenate([s.k for s in parts])
    integ = np.concatenate([s.integ for s in parts])
    perm = np.random.default_rng(0).permutation(len(z))
    return (np.ascontiguousarray(z[perm]), np.ascontiguousarray(k[perm]),
            np.ascontiguousarray(integ[perm]), np.ascontiguousarray(cfg[perm]))


def _same(x: np.ndarray, y: np.ndarray) -> bool:
    """Bit for bit where finite, NaN where NaN (a NaN's sign is not an IEEE result)."""
    nan = np.isnan(x)
    return bool(np.array_equal(nan, np.isnan(y))
                and x[~nan].tobytes() == y[~nan].tobytes())


def test_mixed_batch_is_the_rows_alone_bit_for_bit():
    z, k, integ, cfg = _mixed_batch()
    n = len(z)
    assert n % _lanes.LANES != 0 and n > 2 * _lanes.LANES
    virtual = cfg[:, _kernel.C_ROTOR_MODE] == 0.0
    assert virtual.sum() >= 2 * _lanes.LANES and not virtual.all()
    assert len(set(cfg[:, _kernel.C_NSUB])) == 2
    states = {name: (z.copy(), k.copy(), integ.copy()) for name in
              ("lanes", "rows", "threads", "alone")}
    rng = np.random.default_rng(1)
    finished = np.zeros(n, bool)
    for _ in range(40):
        a = rng.uniform(-1.0, 1.0, (n, 6)) * np.where(np.arange(n) % 4 == 0, 1.0, 0.05)[:, None]
        outs = {
            "lanes": _kernel.step_batch(*states["lanes"], a, cfg, True),
            "rows": _kernel.step_batch(*states["rows"], a, cfg, True, False),
            "threads": _kernel.step_batch_parallel(*states["threads"], a, cfg, True),
        }
        zs, ks, ist = states["alone"]
        outs["alone"] = np.concatenate([
            _kernel.step_batch(zs[i : i + 1], ks[i : i + 1], ist[i : i + 1], a[i : i + 1],
                               cfg[i : i + 1], True) for i in range(n)])
        for name in ("rows", "threads", "alone"):
            assert _same(outs[name], outs["lanes"]), name
            for x, y in zip(states[name], states["lanes"], strict=True):
                assert _same(x, y), name
        finished |= outs["lanes"][:, _kernel.O_STATUS] != 0
    assert finished.any() and not finished.all()  # diverged and healthy rows both compared
    assert np.isfinite(states["lanes"][0][~finished]).all()


def test_lanes_equal_the_physical_action_path_and_integrate():
    """Physical (not normalised) actions, and :func:`_kernel.integrate` (the scalar RK4 of
    the Simulator API) on the same held inputs: the same states."""
    sc = get_scenario("heldout-random-sinusoid")
    n = 2 * _lanes.LANES + 3
    sim = Simulator(sc, n)
    sim.reset([np.random.default_rng(i) for i in range(n)])
    z, k, integ = sim.z.copy(), sim.k.copy(), sim.integ.copy()
    rng = np.random.default_rng(2)
    for _ in range(10):
        u = sim.u_lo + (sim.u_hi - sim.u_lo) * rng.uniform(0.45, 0.55, (n, 6))
        t0 = k * sc.control_dt
        want = _kernel.integrate(z, u, t0, sim.cfg, sim.n_substeps, sc.sim_dt)
        out = _kernel.step_batch(z, k, integ, u, sim.cfg, False)
        assert z.tobytes() == want.tobytes()
        assert out[:, _kernel.O_U : _kernel.O_U + 6].tobytes() == u.tobytes()


def test_derivative_is_the_lanes_right_hand_side():
    """:func:`_kernel.derivative` (the public right-hand side) and one lane of the RK4
    give the same bits as :func:`_lanes.substep` written out with it."""
    rng = np.random.default_rng(3)
    p = dataclasses.replace(PAPER, friction="odd").to_array()
    for _ in range(20):
        z = rng.uniform(-2, 2, 12)
        u = rng.uniform(-1, 1, 6)
        dn, dm, de = (rng.uniform(-1, 1, 6) for _ in range(3))
        ob, dt = rng.uniform(-100, 100), 1e-3
        k = []
        for zs, d in ((z, dn), (None, dm), (None, dm), (None, de)):
            if zs is None:
                zs = z + (dt if len(k) == 3 else 0.5 * dt) * k[-1]
            out = np.empty(12)
            _kernel.derivative(zs, u, d, ob, p, out)
            k.append(out)
        want = z + dt / 6.0 * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
        s = np.zeros(_lanes.N_LANE_ROWS * _lanes.LANES)
        lanes = _lanes.LANES

        def put(q, v, s=s):
            s[q * _lanes.LANES : (q + 1) * _lanes.LANES] = v

        for i in range(12):
            put(_lanes.L_Z + i, z[i])
        for i in range(6):
            put(_lanes.L_U + i, u[i])
        for q, v in ((_lanes.L_MASS, PAPER.mass), (_lanes.L_IXX, PAPER.inertia[0]),
                     (_lanes.L_IYY, PAPER.inertia[1]), (_lanes.L_IZZ, PAPER.inertia[2]),
                     (_lanes.L_JR, PAPER.rotor_inertia), (_lanes.L_ARM, PAPER.arm_length),
                     (_lanes.L_CD, PAPER.yaw_coefficient), (_lanes.L_G, PAPER.gravity),
                     (_lanes.L_OMEGA_BAR, ob), (_lanes.L_ODD, 1.0), (_lanes.L_DT, dt)):
            put(q, v)
        for i in range(3):
            put(_lanes.L_KFD + i, PAPER.k_fd[i])
            put(_lanes.L_KFA + i, PAPER.k_fa[i])
        grid = np.repeat(np.concatenate([dn, dm, de]), lanes)
        _lanes.rk4_lanes(s, grid, 1)
        got = s[: 12 * lanes].reshape(12, lanes)
        assert np.all(got == want[:, None]) and got.tobytes() == np.repeat(want, lanes).tobytes()


@pytest.mark.parametrize("n", [1, _kernel.LANE_MIN_ROWS - 1, _kernel.LANE_MIN_ROWS, 17])
def test_any_batch_size_is_the_single_env(n):
    sc = get_scenario("paper-abrupt")
    big = Simulator(sc, n)
    big.reset([np.random.default_rng(i) for i in range(n)])
    one = Simulator(sc, 1)
    one.reset([np.random.default_rng(n - 1)])
    rng = np.random.default_rng(4)
    for _ in range(20):
        a = 0.05 * rng.normal(size=(n, 6))
        assert big.step(a)[-1:].tobytes() == one.step(a[-1:]).tobytes()


@pytest.mark.parametrize("disturbance", [None, "harmonics"], ids=["paper-abrupt", "on-the-grid"])
def test_shared_disturbance_grids_are_each_rows_own_bit_for_bit(disturbance):
    """A large batch (threaded) whose rows hold the scenario's deterministic disturbance
    evaluates its grid once per distinct step index (``step_batch_parallel_memo``); rows with
    their own disturbance (a reset option) and rows past the episode's last index evaluate
    their own.  The states and outputs are those of the unshared kernel, bit for bit."""
    sc = get_scenario("paper-abrupt")
    if disturbance == "harmonics":
        sc = sc.replace(disturbance=_many_harmonics(3))
    n = 300
    sim = Simulator(sc, n)
    assert sim.parallel and sim._shared_source is not None
    rng = np.random.default_rng(4)
    for i in range(n):
        own = dist.Harmonic(0.5, 1.0, 3.0) if i % 7 == 0 else None
        start = (int(sc.max_steps - 5) if i % 11 == 0
                 else max(0, int(rng.integers(0, 200)) * 10 - int(rng.integers(0, 6))))
        sim.reset_env(i, np.random.default_rng(100 + i), disturbance=own, start_step=start)
    assert 0 < sim._memo.sum() < n
    ref = (sim.z.copy(), sim.k.copy(), sim.integ.copy())
    for _ in range(12):  # windows crossed, rows past max_steps
        a = rng.uniform(-0.05, 0.05, (n, 6))
        out = sim.step(a)
        want = _kernel.step_batch(*ref, a, sim.cfg, True)
        assert _same(out, want)
        for x, y in zip((sim.z, sim.k, sim.integ), ref, strict=True):
            assert _same(x, y)
    assert (sim.k > sc.max_steps).any()
    assert len(set(ref[1].tolist())) > 100  # many distinct step indices shared
