"""The native vector env (``QuadSMCVectorEnv``) and its SB3 adapter.

The reference for every behaviour is what Gymnasium / SB3 build from N single envs:
``gym.make_vec(..., vectorization_mode="sync")`` and SB3's ``DummyVecEnv``.  The native env
must equal them bit for bit (observations, rewards, flags, every info array and mask),
through autoresets, for random-disturbance and noisy-start scenarios and for int and list
seeds.  The kernel's threaded path (N >= 256) must equal its serial path and the single env.
"""

from __future__ import annotations

import math
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)
from quadsmc_gym import Simulator, _kernel, get_scenario
from quadsmc_gym.vector import QuadSMCVectorEnv

N = 4
DURATION = 0.3  # 30 control steps: every env truncates (or terminates) several times in 100 steps
N_STEPS = 100
SCENARIOS = ["heldout-random-sinusoid", "hover-nominal", "paper-abrupt"]
"""A random disturbance (reset row by row), a random start (a scatter of initial states drawn
per env) and a deterministic start (one initial state for every reset row)."""
SEEDS = [7, [3, 11, 0, 42]]


def make_native(n=N, **kw) -> QuadSMCVectorEnv:
    return gym.make_vec("QuadSMC-v0", n, vectorization_mode="vector_entry_point", **kw)


def make_sync(n=N, autoreset_mode=AutoresetMode.NEXT_STEP, **kw):
    return gym.make_vec("QuadSMC-v0", n, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": autoreset_mode}, **kw)


def assert_same(a, b, path="") -> None:
    """Bit-for-bit equality of nested (info) dicts, arrays and scalars, dtypes included."""
    if isinstance(a, dict):
        assert isinstance(b, dict), path
        assert set(a) == set(b), f"{path}: keys differ {set(a) ^ set(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
        return
    if isinstance(a, tuple):  # (obs, info) or (obs, reward, terminated, truncated, info)
        assert isinstance(b, tuple) and len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{k}]")
        return
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert (a.dtype, a.shape) == (b.dtype, b.shape), f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        if a.dtype == object:
            for x, y in zip(a.ravel(), b.ravel(), strict=True):
                assert_same(x, y, path)
        else:
            assert a.tobytes() == b.tobytes(), f"{path}: {a} != {b}"
        return
    if isinstance(a, float) and isinstance(b, float):
        assert np.float64(a).tobytes() == np.float64(b).tobytes(), f"{path}: {a!r} != {b!r}"
        return
    assert a == b, f"{path}: {a!r} != {b!r}"


def actions(rng: np.random.Generator, n: int = N) -> np.ndarray:
    """Rows 0 and 1 act uniformly at random (they diverge within ~10-20 steps and terminate),
    the others act gently (they run into the time limit); row 0 always at full thrust."""
    a = rng.uniform(-1.0, 1.0, (n, 6)).astype(np.float32)
    a[2:] *= np.float32(0.05)
    a[0, 2] = 1.0
    return a


# ---- the native env is gym.make_vec(..., "sync"), bit for bit -------------------------------
def test_make_vec_builds_the_native_env():
    env = make_native()
    single = gym.make("QuadSMC-v0")
    assert isinstance(env, QuadSMCVectorEnv)
    assert env.num_envs == N
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space == batch_space(single.observation_space, N)
    assert env.action_space == batch_space(single.action_space, N)
    assert env.spec is not None and env.spec.id == "QuadSMC-v0"


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("seed", SEEDS, ids=["int", "list"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_equals_sync_vector_env(scenario, seed, mode):
    kw = dict(scenario=scenario, duration=DURATION)
    native = make_native(autoreset_mode=mode, **kw)
    sync = make_sync(autoreset_mode=mode, **kw)
    assert_same(native.reset(seed=seed), sync.reset(seed=seed))
    assert native.np_random_seed == sync.np_random_seed
    rng = np.random.default_rng(0)
    ended = np.zeros(N, dtype=int)
    kinds = set()
    for _ in range(N_STEPS):
        a = actions(rng)
        out_native, out_sync = native.step(a), sync.step(a)
        assert_same(out_native, out_sync)
        _, _, terminated, truncated, _ = out_native
        ended += terminated | truncated
        kinds |= {"terminated"} if terminated.any() else set()
        kinds |= {"truncated"} if truncated.any() else set()
    # the run exercised both episode ends and several autoresets of every env
    assert kinds == {"terminated", "truncated"}
    assert np.all(ended >= 2)
    for g_native, g_sync in zip(native.np_random, sync.np_random, strict=True):
        assert g_native.bit_generator.state == g_sync.bit_generator.state


@pytest.mark.parametrize("initial_noise", [0.0, 0.01])
def test_noise_rows_reset_together_equal_sync(initial_noise):
    """A disturbance with first-order noise terms (drawn at every reset) and, optionally, a
    random ``z(0)``: the native env resets its ended rows together
    (``Simulator.reset_noisy``), bit for bit what ``sync`` and the single env do row by row,
    at N = 4 and threaded at N = 256 (rows 0-3 against the N = 4 env), where the rows share
    the grid and step-end sums of the terms before the noise through the step's table."""
    from quadsmc_gym import disturbances as dist
    from quadsmc_gym import get_scenario

    amp = [0.5, 0.4, 0.3, 0.2, 0.15, 0.1]
    sc = get_scenario("paper-abrupt").replace(
        disturbance=dist.paper_abrupt() + dist.noise(amp, tau=0.5, dt=0.05)
        + dist.noise([0, 0, 0.4, 0, 0, 0], tau=1.0, dt=0.02), initial_noise=initial_noise,
        duration=DURATION)
    native, sync = make_native(scenario=sc), make_sync(scenario=sc)
    big = make_native(256, scenario=sc)
    assert_same(native.reset(seed=5), sync.reset(seed=5))
    big.reset(seed=5)
    calls = []
    original = type(big.sim).reset_noisy

    def counted(sim, rows, rngs):
        calls.append(len(rows))
        return original(sim, rows, rngs)

    big.sim.reset_noisy = counted.__get__(big.sim)
    rng = np.random.default_rng(2)
    ended = np.zeros(N, dtype=int)
    for _ in range(N_STEPS):
        a = rng.uniform(-1.0, 1.0, (256, 6)).astype(np.float32)
        a[N:] *= np.float32(0.05)
        a[N::2] = rng.uniform(-1.0, 1.0, (126, 6)).astype(np.float32)  # (many resets a step)
        out_native, out_sync = native.step(a[:N]), sync.step(a[:N])
        assert_same(out_native, out_sync)
        r_big = big.step(a)
        for x, y in zip(r_big[:4], out_native[:4], strict=True):
            assert x[:N].tobytes() == y.tobytes()
        for key in ("state", "disturbance"):
            assert r_big[4][key][:N].tobytes() == out_native[4][key].tobytes(), key
        ended += out_native[2] | out_native[3]
    assert np.all(ended >= 2) and max(calls) > 20  # many rows reset together
    # the threaded rows share the grid of the rows before the noise per step index
    assert big.sim.shares_steps and big.sim._memo.all()
    for g_native, g_sync in zip(native.np_random, sync.np_random, strict=True):
        assert g_native.bit_generator.state == g_sync.bit_generator.state


@pytest.mark.parametrize("n", [1, N, 300])  # 300: the threaded kernel, outside the fused call
def test_info_keys_select_the_full_info(n):
    """A subset of ``info_keys`` returns exactly those entries of the full info (and their
    masks), ``()`` none, through terminations and autoresets; the step masks are read-only."""
    kw = dict(scenario="heldout-random-sinusoid", duration=DURATION)
    full = make_native(n, **kw)
    keys = ("time", "saturation_fraction", "termination_reason", "error", "state")
    part = make_native(n, info_keys=keys, **kw)
    empty = make_native(n, info_keys=(), **kw)
    for env in (full, part, empty):
        env.reset(seed=5)
    rng = np.random.default_rng(1)
    reasons = set()
    for _ in range(60):
        a = actions(rng, n)
        out_full, out_part, out_empty = full.step(a), part.step(a), empty.step(a)
        assert_same(out_full[:4], out_part[:4])
        assert_same(out_full[:4], out_empty[:4])
        info = out_full[4]
        assert set(info) == {*quadsmc_gym.vector.INFO_KEYS,
                             *(f"_{k}" for k in quadsmc_gym.vector.INFO_KEYS)}
        assert_same(out_part[4], {k: v for k, v in info.items() if k.lstrip("_") in keys})
        assert out_empty[4] == {}
        assert not info["_time"].flags.writeable and info["_time"].all()
        assert np.array_equal(info["time"], full.time)
        reasons |= set(info["termination_reason"].tolist())
    assert len(reasons - {None}) >= 1  # some env terminated with a reason on the way


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_disabled_autoreset_with_reset_mask_equals_sync(scenario):
    kw = dict(scenario=scenario, duration=DURATION)
    native = make_native(autoreset_mode="disabled", **kw)
    sync = make_sync(autoreset_mode=AutoresetMode.DISABLED, **kw)
    assert_same(native.reset(seed=5), sync.reset(seed=5))
    rng = np.random.default_rng(1)
    n_masked = 0
    for _ in range(60):
        out_native, out_sync = native.step(a := actions(rng)), sync.step(a)
        assert_same(out_native, out_sync)
        mask = out_native[2] | out_native[3]
        if mask.any() and not mask.all():
            n_masked += 1
        if mask.any():
            with pytest.raises(RuntimeError, match="DISABLED"):
                native.step(a)
            opts = {"reset_mask": mask}
            assert_same(native.reset(options=dict(opts)), sync.reset(options=dict(opts)))
    assert n_masked > 0  # partial resets (masked info, unchanged rows) were compared


def test_reset_options_state_and_mask_equal_sync():
    kw = dict(scenario="hover-nominal", duration=DURATION)
    native, sync = make_native(**kw), make_sync(**kw)
    z0 = np.linspace(-0.2, 0.2, 12)
    assert_same(native.reset(seed=1, options={"state": z0}), sync.reset(seed=1, options={"state": z0}))
    assert np.array_equal(native.state, np.tile(z0, (N, 1)))
    rng = np.random.default_rng(2)
    for _ in range(5):
        assert_same(native.step(a := actions(rng)), sync.step(a))
    mask = np.array([False, True, False, True])
    opts = {"reset_mask": mask, "state": z0}
    assert_same(native.reset(seed=[None, 9, None, 4], options=dict(opts)),
                sync.reset(seed=[None, 9, None, 4], options=dict(opts)))
    for _ in range(5):
        assert_same(native.step(a := actions(rng)), sync.step(a))


def test_per_env_initial_states():
    env = QuadSMCVectorEnv(N, "paper-abrupt")
    z0 = np.arange(N * 12, dtype=float).reshape(N, 12) / 100.0
    _, info = env.reset(seed=0, options={"state": z0})
    assert np.array_equal(info["state"], z0)
    with pytest.raises(ValueError, match="state"):
        env.reset(options={"state": z0[:2]})


@pytest.mark.parametrize("n", [N, 256])
def test_writing_into_returned_arrays_changes_nothing(n):
    """A caller that writes into what a step returns changes nothing in the env: a masked
    reset returns the env's own last observation for the rows it leaves alone, as ``sync``."""
    kw = dict(scenario="hover-nominal", duration=DURATION)
    native, sync = make_native(n, **kw), make_sync(n, **kw)
    assert_same(native.reset(seed=2), sync.reset(seed=2))
    rng = np.random.default_rng(13)
    mask = np.arange(n) % 2 == 0
    for t in range(12):
        res = native.step(a := actions(rng, n))
        assert_same(res, sync.step(a))
        for x in (*res[:4], *(v for v in res[4].values() if v.flags.writeable)):
            x[...] = 7 if x.dtype != object else None
        if t % 4 == 3:
            opts = {"reset_mask": mask}
            assert_same(native.reset(options=dict(opts)), sync.reset(options=dict(opts)))


@pytest.mark.parametrize("scenario", ["hover-nominal", "paper-abrupt"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_time_limit_through_autoresets_equals_sync(scenario, mode):
    """``max_episode_steps`` (each env's ``TimeLimit`` count) restarts at every autoreset."""
    kw = dict(scenario=scenario, max_episode_steps=7)
    native, sync = make_native(autoreset_mode=mode, **kw), make_sync(autoreset_mode=mode, **kw)
    assert_same(native.reset(seed=6), sync.reset(seed=6))
    rng = np.random.default_rng(14)
    truncations = 0
    for _ in range(40):
        out = native.step(a := actions(rng) * np.float32(0.02))
        assert_same(out, sync.step(a))
        truncations += int(out[3].sum())
    assert truncations >= 3 * N


def test_autoresets_after_a_params_reset_equal_sync():
    """A reset with other plant parameters: the autoresets restore each env's plant (the
    scenario's), while the other envs keep theirs -- rows of different ``cfg`` reset together,
    then alike again -- as ``sync`` does."""
    import dataclasses

    kw = dict(scenario="paper-abrupt", duration=DURATION)
    native, sync = make_native(**kw), make_sync(**kw)
    heavy = dataclasses.replace(native.scenario.params, mass=1.3 * native.scenario.params.mass)
    opts = {"params": heavy}
    assert_same(native.reset(seed=3, options=dict(opts)), sync.reset(seed=3, options=dict(opts)))
    rng = np.random.default_rng(12)
    restored = 0
    for _ in range(70):
        out = native.step(a := actions(rng))
        assert_same(out, sync.step(a))
        restored += int((out[2] | out[3]).sum())
    assert restored >= 2 * N
    assert all(p is native.scenario.params for p in native.sim.plant_params)


@pytest.mark.parametrize("n", [1, N, 256])
def test_nan_action_before_an_autoreset_changes_nothing(n):
    """A NaN / inf action in the step that autoresets ended envs (whose initial states are
    drawn from their generators) raises and changes nothing: state, counters, generators,
    flags; float32 and float64 actions alike, on the fused (N < 256) and threaded paths."""
    kw = dict(scenario="hover-nominal", duration=0.05)  # 5 steps: every env truncates
    env, ref = QuadSMCVectorEnv(n, **kw), QuadSMCVectorEnv(n, **kw)
    env.reset(seed=2)
    ref.reset(seed=2)
    a = np.zeros((n, 6), dtype=np.float32)
    for _ in range(5):
        assert_same(env.step(a), ref.step(a))
    assert env._ended.all()  # the next step resets every env
    before = [x.copy() for x in (env.sim.z, env.sim.k, env.sim.integ, env._elapsed, env._ended)]
    states = [g.bit_generator.state for g in env.np_random]
    for dtype in (np.float32, np.float64):
        for bad in (np.nan, np.inf):
            b = np.zeros((n, 6), dtype=dtype)
            b[n - 1, 2] = bad
            with pytest.raises(ValueError, match="NaN or inf"):
                env.step(b)
    after = (env.sim.z, env.sim.k, env.sim.integ, env._elapsed, env._ended)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(before, after, strict=True))
    assert [g.bit_generator.state for g in env.np_random] == states
    for _ in range(3):  # the autoreset step and the ones after it, as if nothing happened
        assert_same(env.step(a), ref.step(a))


def test_actions_of_any_real_layout_give_the_same_step():
    """float32 / float64 C arrays go to the compiled step as they are; other dtypes, layouts
    and lists are converted -- the steps are the same, and the caller's array is unchanged."""
    kw = dict(scenario="hover-nominal", duration=DURATION)
    rng = np.random.default_rng(8)
    base = rng.uniform(-1.5, 1.5, (N, 6))  # (beyond the bounds: clipped by the step)
    variants = [base, base.astype(np.float32).astype(np.float64), np.asfortranarray(base),
                np.hstack([base, base])[:, :6], base.tolist(), np.ones((N, 6), dtype=np.int64)]
    variants[-1][0, 0] = -1
    results = []
    for v in variants:
        env = make_native(**kw)
        env.reset(seed=4)
        keep = np.array(v, copy=True)
        results.append(env.step(v))
        assert np.array_equal(np.asarray(v), keep)
    assert_same(results[0], results[2])
    assert_same(results[0], results[3])
    assert_same(results[0], results[4])
    f32 = make_native(**kw)
    f32.reset(seed=4)
    assert_same(f32.step(base.astype(np.float32)), results[1])
    ref = make_sync(**kw)
    ref.reset(seed=4)
    assert_same(results[-1], ref.step(variants[-1]))


@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_returned_arrays_are_never_written_later(mode):
    """What a step or reset returns is the caller's: later steps, autoresets and masked
    resets never write it, and no two steps' arrays share memory."""
    env = make_native(scenario="hover-nominal", duration=0.05, autoreset_mode=mode)
    rng = np.random.default_rng(9)
    kept = [env.reset(seed=1)]
    copies = [pickle.loads(pickle.dumps(kept[0]))]
    for t in range(12):
        if mode == "disabled" and env._ended.any():
            res = env.reset(options={"reset_mask": env._ended.copy()})
        else:
            res = env.step(actions(rng))
        for old in kept:
            for x in (*old[:-1], *old[-1].values()):
                for y in (*res[:-1], *res[-1].values()):
                    if isinstance(x, np.ndarray) and x.flags.writeable and x.dtype != object:
                        assert not np.shares_memory(x, y)
        kept.append(res)
        copies.append(pickle.loads(pickle.dumps(res)))
        if t == 5:
            env.reset(options={"reset_mask": np.array([True, False, True, False])})
    for res, copy in zip(kept, copies, strict=True):
        assert_same(res, copy)


# ---- the threaded kernel path ----------------------------------------------------------------
def test_parallel_kernel_equals_serial_and_single_env():
    sc = get_scenario("heldout-random-sinusoid", duration=DURATION)
    n = 256  # the Simulator switches to step_batch_parallel here
    par = Simulator(sc, n)
    assert par._parallel
    par.reset([np.random.default_rng(i) for i in range(n)])
    ser_z, ser_k, ser_i = par.z.copy(), par.k.copy(), par.integ.copy()
    singles = []
    for i in (0, 1, 128, 255):
        s = Simulator(sc, 1)
        s.reset([np.random.default_rng(i)])
        singles.append((i, s))
    rng = np.random.default_rng(3)
    for _ in range(25):
        a = rng.uniform(-1.0, 1.0, (n, 6))
        out_par = par.step(a)
        out_ser = _kernel.step_batch(ser_z, ser_k, ser_i, a, par.cfg, True)
        assert out_par.tobytes() == out_ser.tobytes()
        assert par.z.tobytes() == ser_z.tobytes() and par.integ.tobytes() == ser_i.tobytes()
        for i, s in singles:
            assert s.step(a[i : i + 1]).tobytes() == out_par[i : i + 1].tobytes()
    assert np.any(out_par[:, _kernel.O_STATUS] != 0)  # diverged rows were compared too


def test_large_vector_env_equals_small_ones():
    """N = 256 (threaded) rows equal the same rows of an N = 4 (serial) env, seeds s + i."""
    kw = dict(scenario="hover-nominal", duration=DURATION)
    big, small = QuadSMCVectorEnv(256, **kw), QuadSMCVectorEnv(N, **kw)
    obs_big, _ = big.reset(seed=10)
    obs_small, _ = small.reset(seed=10)
    assert obs_big[:N].tobytes() == obs_small.tobytes()
    rng = np.random.default_rng(4)
    for _ in range(40):
        a = actions(rng, 256)
        r_big, r_small = big.step(a), small.step(a[:N])
        for x, y in zip(r_big[:4], r_small[:4], strict=True):
            assert x[:N].tobytes() == y.tobytes()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_threaded_step_with_autoresets_equals_small_env(scenario, mode):
    """N = 256 (the threaded step: kernel, scatter reset and finish in one parallel call; the
    rows reset at a step are not integrated) equals the same rows of an N = 4 env, bit for
    bit, through many autoresets: observations, rewards, flags and the info."""
    kw = dict(scenario=scenario, duration=DURATION, autoreset_mode=mode)
    big, small = make_native(256, **kw), make_native(N, **kw)
    big.reset(seed=3)
    small.reset(seed=3)
    rng = np.random.default_rng(8)
    ended = np.zeros(N, dtype=int)
    for _ in range(N_STEPS):
        a = rng.uniform(-1.0, 1.0, (256, 6)).astype(np.float32)
        a[N:] *= np.float32(0.05)
        r_big, r_small = big.step(a), small.step(a[:N])
        for x, y in zip(r_big[:4], r_small[:4], strict=True):
            assert x[:N].tobytes() == y.tobytes()
        for key in ("state", "error", "input", "disturbance", "time"):
            assert r_big[4][key][:N].tobytes() == r_small[4][key].tobytes(), key
        ended += r_small[2] | r_small[3]
    assert np.all(ended >= 2)
    assert big._threaded and not small._threaded


def test_thread_chooser_keeps_the_faster_count_and_probes_the_other():
    """After ``every`` steps of the current count the chooser alternates the two counts for
    ``PROBE_STEPS`` steps each (the other first), keeps the count whose median step time is
    smaller (all threads only if faster by ``MARGIN``), and doubles ``every`` after a probe
    that confirms the current count; heavy-tailed times do not move a median; with one thread
    it never changes."""
    from quadsmc_gym.vector import ThreadChooser

    P = ThreadChooser.PROBE_STEPS

    def run(times, steps, tail=None):
        c = ThreadChooser(2)
        counts = []
        for j in range(steps):
            k = c.next()
            counts.append(k)
            t = times[k]
            if tail is not None and tail(j, k):
                t *= 20.0  # a descheduled step
            c.record(k, t)
        return c, counts

    def probes(counts, current):
        """Start indices of the probes (runs that alternate, starting off ``current``)."""
        return [j for j in range(2, len(counts))
                if counts[j] != current and counts[j - 1] == counts[j - 2] == current]

    # one thread faster: the first probe switches to it, then probes after 100, 200, 400 steps
    c, counts = run({1: 0.5, 2: 1.0}, 900)
    assert counts[:100] == [2] * 100 and counts[100 : 100 + 2 * P] == [1, 2] * P
    assert c.current == 1 and c.median == {1: 0.5, 2: 1.0}
    assert c.steps == {1: counts.count(1), 2: counts.count(2)}
    a = 100 + 2 * P
    starts = [a + 100, a + 100 + 2 * P + 200, a + 100 + 2 * P + 200 + 2 * P + 400]
    assert probes(counts[a:], 1) == [s - a for s in starts]
    for s in starts:
        assert counts[s : s + 2 * P] == [2, 1] * P
    assert c.every == ThreadChooser.MAX_EVERY
    # all threads faster: they stay, the one-thread probes get rarer
    c, counts = run({1: 1.0, 2: 0.5}, 900)
    assert c.current == 2 and counts[100 : 100 + 2 * P] == [1, 2] * P
    assert counts.count(1) == 3 * P  # probes after 100, 200 and 400 steps of all threads
    # a tie, or all threads faster by less than MARGIN: one thread
    for fast in (1.0, 0.95):
        c, _ = run({1: 1.0, 2: fast}, 200)
        assert c.current == 1
        c, counts = run({1: 1.0, 2: fast}, 600)  # and it does not go back
        assert c.current == 1 and counts[-100:] == [1] * 100
    # one thread faster, with a few very slow one-thread steps in every probe (under load):
    # the median is not moved, one thread is chosen (a mean would keep all threads)
    c, counts = run({1: 0.7, 2: 1.0}, 600, tail=lambda j, k: k == 1 and j % 6 == 0)
    assert c.current == 1 and c.median[1] == 0.7
    # all threads faster than MARGIN while on one thread: back to all
    c = ThreadChooser(2)
    times = {1: 1.0, 2: 1.0}
    for i in range(400):
        if i == 150:
            times = {1: 1.0, 2: 0.5}
        k = c.next()
        c.record(k, times[k])
    assert c.current == 2
    c = ThreadChooser(1)
    for _ in range(300):
        assert c.next() == 1
        c.record(1, 1.0)
    assert c.current == 1 and not c.median


def test_thread_count_changes_no_result():
    """The threaded step with the thread count switched at every step (numba's threads, one)
    equals the step that keeps all threads, bit for bit, through autoresets."""
    kw = dict(scenario="paper-abrupt", duration=DURATION)
    steady, switching = make_native(256, **kw), make_native(256, **kw)

    class Alternate:
        all = steady._threads.all

        def __init__(self):
            self.n = 0

        def next(self):
            self.n += 1
            return 1 if self.n % 2 else self.all

        def record(self, n_threads, seconds):
            pass

    switching._threads = Alternate()
    steady.reset(seed=9)
    switching.reset(seed=9)
    rng = np.random.default_rng(2)
    for _ in range(60):
        a = rng.uniform(-1.0, 1.0, (256, 6)).astype(np.float32)
        for x, y in zip(steady.step(a)[:4], switching.step(a)[:4], strict=True):
            assert x.tobytes() == y.tobytes()
    assert switching._threads.n == 60
    from numba import get_num_threads

    assert get_num_threads() == steady._threads.all  # restored after each step


def test_disturbance_shares_sines_exactly():
    """The kernel reuses one sine for axes with equal (omega, phase): same values as the
    direct formula ``b + a sin(omega t + phase)``, also when they differ."""
    t = np.linspace(0.0, 20.0, 401)
    rng = np.random.default_rng(5)
    for dist in (quadsmc_gym.disturbances.paper_abrupt(),
                 quadsmc_gym.disturbances.RandomSinusoid().sample(rng)):
        got = dist.evaluate(t)
        for harmonic, sel in ((dist.base, (t < dist.t_on) | (t >= dist.t_off)),
                              (dist.burst, (t >= dist.t_on) & (t < dist.t_off))):
            b, amp, w, ph = (np.array(v) for v in (harmonic.offset, harmonic.amplitude,
                                                    harmonic.omega, harmonic.phase))
            want = b + amp * np.array([[math.sin(wi * ti + pi) for wi, pi in zip(w, ph, strict=True)]
                                      for ti in t])
            assert np.array_equal(got[sel], want[sel])


# ---- Gymnasium API sanity (the env_checker's checks, for a vector env) --------------------
def test_api_sanity():
    env = make_native(scenario="hover-nominal")
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in env.observation_space
    assert isinstance(info, dict) and all(info[f"_{k}"].all() for k in info if not k.startswith("_"))
    obs2, _ = env.reset(seed=0)
    assert np.array_equal(obs, obs2)  # same seed, same start
    assert not np.array_equal(obs[0], obs[1])  # noisy start: sub-envs differ
    obs3, _ = env.reset(seed=1)
    assert not np.array_equal(obs, obs3)
    env.action_space.seed(0)
    a = env.action_space.sample()
    o1, r, te, tr, info = env.step(a)
    assert o1 in env.observation_space
    assert r.dtype == np.float64 and r.shape == (N,)
    assert te.dtype == np.bool_ and tr.dtype == np.bool_ and te.shape == tr.shape == (N,)
    kept = o1.copy()
    env.step(env.action_space.sample())
    assert np.array_equal(o1, kept)  # returned data is not reused
    # np_random: the generators the single env would get
    env.reset(seed=[5, 6, 7, 8])
    sim = Simulator(env.scenario, 1)
    for g, s in zip(env.np_random, (5, 6, 7, 8), strict=True):
        f, _ = seeding.np_random(s)
        sim.reset_env(0, f)  # draw what a reset draws
        assert g.bit_generator.state == f.bit_generator.state
    env.close()


def test_gymnasium_vector_wrappers_see_the_same_env():
    kw = dict(scenario="heldout-random-sinusoid", duration=0.1)
    stats = [gym.wrappers.vector.RecordEpisodeStatistics(e) for e in (make_native(**kw), make_sync(**kw))]
    for e in stats:
        e.reset(seed=2)
    rng = np.random.default_rng(10)
    n_episodes = 0
    for _ in range(40):
        a = actions(rng)
        (*_, info_native), (*_, info_sync) = (e.step(a) for e in stats)
        for info in (info_native, info_sync):  # wall-clock episode time differs, of course
            info.get("episode", {}).pop("t", None)
        assert_same(info_native, info_sync)
        n_episodes += int(info_native.get("_episode", np.zeros(N, bool)).sum())
    assert n_episodes >= N


def test_pickle_roundtrip_continues_identically():
    env = QuadSMCVectorEnv(N, "heldout-random-sinusoid", duration=DURATION)
    env.reset(seed=3)
    rng = np.random.default_rng(6)
    for _ in range(20):
        env.step(actions(rng))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(40):  # through autoresets drawing from the copied generators
        a = actions(rng)
        assert_same(env.step(a), clone.step(a))


def test_bad_input():
    env = QuadSMCVectorEnv(N, "heldout-random-sinusoid")
    with pytest.raises(ResetNeeded):
        env.step(np.zeros((N, 6)))
    env.reset(seed=0)
    ref = QuadSMCVectorEnv(N, "heldout-random-sinusoid")
    ref.reset(seed=0)
    before = (env.sim.z.copy(), env.sim.k.copy(), env.sim.integ.copy())
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros((N, 6))
        a[N - 1, 3] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(a)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((N + 1, 6)))
    after = (env.sim.z, env.sim.k, env.sim.integ)
    assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True))
    assert_same(env.step(np.zeros((N, 6))), ref.step(np.zeros((N, 6))))  # nothing changed
    with pytest.raises(ValueError, match="length"):
        env.reset(seed=[1, 2])
    with pytest.raises(TypeError, match="reset_mask"):
        env.reset(options={"reset_mask": [True] * N})
    with pytest.raises(TypeError, match="reset_mask"):
        env.reset(options={"reset_mask": np.ones(N, dtype=int)})
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(N, dtype=bool)})
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.ones(N + 1, dtype=bool)})
    # a bad seed or state in a reset changes nothing either (checked before any row is reset)
    g_before = [g.bit_generator.state for g in env.np_random]
    z_before = env.sim.z.copy()
    with pytest.raises(gym.error.Error):
        env.reset(seed=[1, 2, -3, 4])
    with pytest.raises(ValueError, match="state"):
        env.reset(options={"state": np.full(12, np.nan)})
    assert [g.bit_generator.state for g in env.np_random] == g_before
    assert np.array_equal(env.sim.z, z_before)
    for kwargs, match in (({"num_envs": 0}, "num_envs"), ({"num_envs": 2.0}, "num_envs"),
                          ({"autoreset_mode": "sometimes"}, "autoreset_mode"),
                          ({"render_mode": "human"}, "render_mode"),
                          ({"action_mode": "rotor"}, "action_mode"),
                          ({"scenario": "nope"}, "scenario")):
        with pytest.raises(ValueError, match=match):
            QuadSMCVectorEnv(**{"num_envs": 2, **kwargs})


def test_render_equals_sync():
    kw = dict(scenario="hover-nominal", duration=0.05, render_mode="rgb_array")
    native, sync = make_native(2, **kw), make_sync(2, **kw)
    native.reset(seed=0)
    sync.reset(seed=0)
    rng = np.random.default_rng(7)
    for _ in range(7):  # past one autoreset
        a = rng.uniform(-0.1, 0.1, (2, 6)).astype(np.float32)
        native.step(a)
        sync.step(a)
    frames, want = native.render(), sync.render()
    assert len(frames) == 2
    for f, w in zip(frames, want, strict=True):
        assert f.dtype == np.uint8 and f.ndim == 3 and np.array_equal(f, w)


def test_helpers_are_the_single_env_maps():
    env = QuadSMCVectorEnv(N, "paper-abrupt")
    single = gym.make("QuadSMC-v0").unwrapped
    a = np.random.default_rng(8).uniform(-1.5, 1.5, (N, 6))
    u = env.action_to_physical(a)
    assert np.array_equal(u, np.stack([single.action_to_physical(row) for row in a]))
    assert np.allclose(env.physical_to_action(u), np.clip(a, -1, 1))


def test_package_import_does_not_pull_torch_or_sb3():
    code = ("import sys, quadsmc_gym, quadsmc_gym.vector; "
            "bad = {'torch', 'stable_baselines3'} & set(sys.modules); assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---- SB3 adapter -----------------------------------------------------------------------------
def _sb3_pair(n=N, **kw):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from quadsmc_gym.sb3 import QuadSMCSB3VecEnv

    adapter = QuadSMCSB3VecEnv(num_envs=n, **kw)
    dummy = DummyVecEnv([lambda: gym.make("QuadSMC-v0", **kw) for _ in range(n)])
    return adapter, dummy


def _assert_same_infos(infos_a, infos_b):
    assert len(infos_a) == len(infos_b)
    for ia, ib in zip(infos_a, infos_b, strict=True):
        assert set(ia) == set(ib), set(ia) ^ set(ib)
        for key in ia:
            if isinstance(ib[key], np.ndarray):
                assert ia[key].dtype == ib[key].dtype and ia[key].tobytes() == ib[key].tobytes(), key
            else:
                assert ia[key] == ib[key], (key, ia[key], ib[key])


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sb3_adapter_equals_dummy_vec_env(scenario):
    adapter, dummy = _sb3_pair(scenario=scenario, duration=DURATION)
    assert adapter.seed(21) == dummy.seed(21)
    assert adapter.reset().tobytes() == dummy.reset().tobytes()
    _assert_same_infos(adapter.reset_infos, dummy.reset_infos)
    rng = np.random.default_rng(9)
    n_done = n_time_limit = 0
    for _ in range(N_STEPS):
        a = actions(rng)
        obs_a, rew_a, done_a, infos_a = adapter.step(a)
        obs_d, rew_d, done_d, infos_d = dummy.step(a)
        for x, y in ((obs_a, obs_d), (rew_a, rew_d), (done_a, done_d)):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
        _assert_same_infos(infos_a, infos_d)
        _assert_same_infos(adapter.reset_infos, dummy.reset_infos)
        n_done += int(done_a.sum())
        n_time_limit += sum(i["TimeLimit.truncated"] for i in infos_a)
    assert n_done >= 2 * N and 0 < n_time_limit < n_done  # both kinds of episode end
    # options at the next reset only, per env
    z0 = np.full(12, 0.05)
    for venv in (adapter, dummy):
        venv.seed(4)
        venv.set_options([{"state": z0}] + [{}] * (N - 1))
    assert adapter.reset().tobytes() == dummy.reset().tobytes()
    _assert_same_infos(adapter.reset_infos, dummy.reset_infos)


def test_sb3_adapter_api_and_ppo_smoke():
    adapter, _ = _sb3_pair(scenario="paper-abrupt", duration=DURATION)
    from stable_baselines3 import PPO

    from quadsmc_gym.sb3 import QuadSMCSB3VecEnv

    assert adapter.get_attr("render_mode") == [None] * N
    assert adapter.get_attr("num_envs", indices=[0, 2]) == [N, N]
    assert adapter.env_is_wrapped(gym.Wrapper) == [False] * N
    u = adapter.env_method("action_to_physical", np.zeros((N, 6)), indices=1)
    assert len(u) == 1 and np.array_equal(u[0], np.tile(adapter.env.sim.u_trim, (N, 1)))
    adapter.set_attr("marker", 3)
    assert adapter.get_attr("marker") == [3] * N
    with pytest.raises(ValueError, match="all"):
        adapter.set_attr("marker", 4, indices=[0])
    with pytest.raises(ValueError, match="same_step"):
        QuadSMCSB3VecEnv(QuadSMCVectorEnv(2))
    lean = QuadSMCSB3VecEnv(num_envs=2, info_keys=("time",), scenario="paper-abrupt")
    lean.reset()
    _, _, _, infos = lean.step(np.zeros((2, 6), np.float32))
    assert [set(i) for i in infos] == [{"time", "TimeLimit.truncated"}] * 2
    model = PPO("MlpPolicy", adapter, n_steps=64, batch_size=64, n_epochs=1, device="cpu", seed=0)
    model.learn(256)
    assert model.num_timesteps == 256
