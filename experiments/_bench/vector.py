"""Section ``vector``: the native vector env against Gymnasium's ``sync`` one, and the
compiled kernel alone."""

from __future__ import annotations

import statistics
import time

import gymnasium as gym
import numpy as np

from quadsmc_gym import Simulator, get_scenario
from quadsmc_gym.diagnostics import compiled_step

from .child import _child
from .common import VECTOR_TARGET, VECTOR_TARGET_RATIO, BenchArgs, Row, _layer_run, measured


def _vector_steps(env_steps: int, n: int, min_steps: int) -> int:
    return max(min_steps, -(-env_steps // n))


def _vector_run(env, action: np.ndarray, steps: int) -> tuple[float, int]:
    """``steps`` vector steps with the one pre-drawn ``action`` batch (autoreset inside);
    returns the elapsed time and the number of episodes ended."""
    step = env.step
    ended = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = step(action)
        ended += int(np.count_nonzero(terminated | truncated))
    return time.perf_counter() - t0, ended


def _kernel_rates(n: int, scenario: str, calls: int, repeats: int, seed: int,
                  threaded: bool) -> list[float]:
    """Env-steps/s of the compiled kernel alone on ``n`` rows (hover action; the states are
    restored every 100 calls so that no row leaves the limits)."""

    sim = Simulator(get_scenario(scenario), n)
    for i in range(n):
        sim.reset_env(i, np.random.default_rng(seed + i))
    z0, i0 = sim.z.copy(), sim.integ.copy()
    call = compiled_step(sim, np.zeros((n, 6)), threaded=threaded)

    def restore():
        sim.z[:] = z0
        sim.k[:] = 0
        sim.integ[:] = i0

    _layer_run(call, restore, 2)
    return [n * _layer_run(call, restore, calls) for _ in range(repeats)]


def _native_rates(n: int, scenario: str, steps: int, repeats: int, seed: int) -> list[float]:
    """Env-steps/s of the native vector env (used in this process and in fresh ones)."""
    env = gym.make_vec("QuadSMC-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       scenario=scenario)
    env.reset(seed=seed)
    a = np.zeros((n, 6), np.float32)
    _vector_run(env, a, 2)
    out = [n * steps / _vector_run(env, a, steps)[0] for _ in range(repeats)]
    env.close()
    return out


def bench_vector(args: BenchArgs) -> list[Row]:
    """Env-steps/s of the native vector env (``gym.make_vec("QuadSMC-v0", N,
    vectorization_mode="vector_entry_point")``) against Gymnasium's ``sync`` vector env of ``N``
    single envs, at each ``N``: hover actions (a = 0, one batch drawn before the loop),
    autoreset inside the loop (the ended episodes are counted), ``vector_repeats`` interleaved
    repeats, median reported; the ``sync`` env is timed on fewer env-steps (it is a rate).
    Each native row's ratio is against the ``sync`` row of the same ``N``.  Then the compiled
    kernel alone at the largest ``N`` (the rate the env can at most reach): one thread
    (:func:`quadsmc_gym.diagnostics.compiled_step`) and threaded (what ``Simulator`` uses for
    ``N >= 256``; numba's threading layer and thread count are in the header), and, with
    ``threading_variants``, the threaded kernel and the native env in a fresh interpreter with
    ``OMP_WAIT_POLICY=PASSIVE`` (the OpenMP threads sleep instead of spinning while they wait;
    the native env in a fresh interpreter as is, for comparison).  On a busy machine the spinning
    threads compete with the other processes for the cores: the threaded kernel can then be
    slower than one thread, which shows at ``N = 1024`` against ``N = 64``."""
    rows: list[Row] = []
    reps = args.vector_repeats
    n_max = max(args.vector_sizes)
    for n in args.vector_sizes:
        native = gym.make_vec("QuadSMC-v0", num_envs=n, vectorization_mode="vector_entry_point",
                              scenario=args.scenario)
        sync = gym.make_vec("QuadSMC-v0", num_envs=n, vectorization_mode="sync",
                            scenario=args.scenario)
        steps_n = _vector_steps(args.vector_env_steps, n, args.vector_min_steps)
        steps_s = _vector_steps(args.sync_env_steps, n, args.sync_min_steps)
        a = np.zeros((n, 6), np.float32)
        rates: dict[str, list[float]] = {"native": [], "sync": []}
        ended: dict[str, list[int]] = {"native": [], "sync": []}
        for env in (native, sync):
            env.reset(seed=args.seed)
            _vector_run(env, a, 2)  # warm-up
        for _ in range(reps):
            for key, env, steps in (("native", native, steps_n), ("sync", sync, steps_s)):
                elapsed, e = _vector_run(env, a, steps)
                rates[key].append(n * steps / elapsed)
                ended[key].append(e)
        native.close()
        sync.close()
        sync_label = f"sync, N = {n}"
        native_row = measured("vector", f"native, N = {n}", rates["native"], "env-steps/s",
                              vs=sync_label)
        sync_row = measured("vector", sync_label, rates["sync"], "env-steps/s",
                            reference=(n == args.vector_sizes[0]))
        ratio = native_row.value / sync_row.value
        targets = ""
        if n == 4096:
            targets = (f"; targets >= {VECTOR_TARGET:,.0f} env-steps/s: "
                       f"{'met' if native_row.value >= VECTOR_TARGET else 'NOT met'}, >= "
                       f"{VECTOR_TARGET_RATIO:g}x sync: "
                       f"{'met' if ratio >= VECTOR_TARGET_RATIO else 'NOT met'}")
        native_row.note = (f"{steps_n} steps x {reps}; {statistics.median(ended['native']):g} "
                           f"episodes ended / repeat; {1e6 / native_row.value:.2f} us/env-step"
                           f"{targets}")
        sync_row.note = (f"{steps_s} steps x {reps}; {statistics.median(ended['sync']):g} "
                         f"episodes ended / repeat; {1e6 / sync_row.value:.2f} us/env-step")
        rows += [native_row, sync_row]
    calls = _vector_steps(4 * args.vector_env_steps, n_max, args.vector_min_steps)
    native_max = f"native, N = {n_max}"
    for threaded, label in ((False, "1 thread (`step_batch`)"),
                            (True, "threaded (`step_batch_parallel`)")):
        r = _kernel_rates(n_max, args.scenario, calls, reps, args.seed, threaded)
        row = measured("vector", f"kernel alone, N = {n_max}, {label}", r, "env-steps/s",
                       vs=native_max)
        row.note = f"{calls} calls x {reps}; {1e6 / row.value:.2f} us/env-step"
        rows.append(row)
    if args.threading_variants:
        passive = {"OMP_WAIT_POLICY": "PASSIVE"}
        spec = {"what": "kernel", "n": n_max, "scenario": args.scenario, "calls": calls,
                "repeats": reps, "seed": args.seed, "threaded": True}
        rows.append(measured("vector", f"kernel alone, N = {n_max}, threaded, fresh "
                             "interpreter with OMP_WAIT_POLICY=PASSIVE", _child(spec, passive),
                             "env-steps/s", vs=native_max, note=f"{calls} calls x {reps}"))
        steps = _vector_steps(args.vector_env_steps, n_max, args.vector_min_steps)
        spec = {"what": "native", "n": n_max, "scenario": args.scenario, "steps": steps,
                "repeats": reps, "seed": args.seed}
        for env, label in (({}, "the default threading"), (passive, "OMP_WAIT_POLICY=PASSIVE")):
            rows.append(measured("vector", f"native, N = {n_max}, fresh interpreter with {label}",
                                 _child(spec, env), "env-steps/s", vs=f"sync, N = {n_max}",
                                 note=f"{steps} steps x {reps}"))
    return rows
