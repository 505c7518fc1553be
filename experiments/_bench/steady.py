"""Sections ``steady``, ``residual``, ``load`` and ``profile``: the native vector envs on
random actions with autoresets in steady state, the residual vector env against ``sync``,
threads under load, and where a step goes."""

from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from .child import _child
from .common import BenchArgs, Row, Timing, measured
from .single import _timed_run, action_stream
from .vector import _vector_steps

STEADY_TARGET = 1_500_000.0
"""Target: native vector env env-steps/s at ``N = 4096`` on random actions (steady state)."""
FRESH_STEADY_SIZE = 256
"""Section ``steady`` times the vector env from this ``N`` on (where the simulator spreads the
rows over threads) in fresh interpreters."""
RESIDUAL_TARGET = 300_000.0
"""Target: native residual vector env env-steps/s at ``N = 1024``, expert included."""
RESIDUAL_TARGET_RATIO = 20.0
"""Target: native residual vector env over ``sync`` at ``N = 1024``."""


def _random_batches(n: int, seed: int, k: int = 16) -> np.ndarray:
    """``k`` batches of ``n`` uniform random actions in ``[-1, 1]^6`` (float32), drawn before
    timing and cycled through by :func:`_steady_run`."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (k, n, 6)).astype(np.float32)


def _steady_run(env, batches: np.ndarray, steps: int) -> tuple[float, int]:
    """``steps`` vector steps cycling through the pre-drawn ``batches`` (autoreset inside);
    returns the elapsed time and the number of episodes ended."""
    step = env.step
    k = batches.shape[0]
    ended = 0
    t0 = time.perf_counter()
    for j in range(steps):
        _, _, terminated, truncated, _ = step(batches[j % k])
        ended += int(np.count_nonzero(terminated | truncated))
    return time.perf_counter() - t0, ended


def _steady_rates(n: int, scenario: str, steps: int, warmup: int, repeats: int, seed: int,
                  env_id: str = "QuadSMC-v0", threads: list | None = None,
                  **kwargs: Any) -> tuple[list[float], list[int]]:
    """Env-steps/s of the native vector env ``env_id`` at ``N = n`` on random actions after
    ``warmup`` untimed steps (autoresets in steady state), and the episodes ended per repeat.
    ``threads`` (a list) receives the fraction of the timed steps the thread chooser ran on
    one thread (0 without a chooser)."""
    env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                       scenario=scenario, **kwargs)
    env.reset(seed=seed)
    batches = _random_batches(n, seed)
    _steady_run(env, batches, warmup)
    chooser = getattr(env, "_threads", None)
    one_before = chooser.steps[1] if chooser is not None else 0
    rates, ended = [], []
    for _ in range(repeats):
        elapsed, e = _steady_run(env, batches, steps)
        rates.append(n * steps / elapsed)
        ended.append(e)
    if threads is not None:
        one = chooser.steps[1] - one_before if chooser is not None and chooser.all > 1 else 0
        threads.append(one / (steps * repeats))
    env.close()
    return rates, ended


def bench_steady(args: BenchArgs) -> list[Row]:
    """The native vector env (``gym.make_vec("QuadSMC-v0", N, vectorization_mode=
    "vector_entry_point")``) on uniform random actions at each ``N`` of ``steady_sizes``:
    ``steady_warmup`` untimed steps first, so that episodes end (and are autoreset) at their
    steady-state rate -- random actions end an episode within ~10-20 steps -- then
    ``steady_env_steps`` timed env-steps (at least ``steady_steps`` steps),
    ``vector_repeats`` interleaved repeats, median reported.
    Each ``N`` is timed with the full ``info`` (as ``sync``) and with ``info_keys=()`` (no
    ``info``, what a training loop that reads none needs).  The reference row is the single
    env (``gym.make``, random actions, reset on episode end): the vector env at ``N = 1``
    should not be slower.  The ``N = 1`` rows step the single env's action stream (its
    ``steps`` actions, not the cycled batches), so that both end (and reset) episodes
    alike -- the notes give the fraction of steps that end one.
    From ``N = 256`` on (where the vector env spreads its rows over threads) each repeat runs
    in a fresh interpreter (the same loop after the same warm-up; the numba cache loaded): the
    threads' rate depends on the state of the process -- the OpenMP runtime's threads, and
    other threading runtimes that earlier sections load (torch's) -- which a training
    process does not share with this benchmark."""
    rows: list[Row] = []
    reps = args.vector_repeats
    single = gym.make("QuadSMC-v0", scenario=args.scenario)
    acts = action_stream(single.action_space, args.steps, "random", args.seed)
    _timed_run(single, acts[: args.warmup or 1], args.seed)
    keys = [(n, lean) for n in args.steady_sizes for lean in (False, True)]
    envs = {}
    for n, lean in keys:
        if n >= FRESH_STEADY_SIZE:
            continue
        env = gym.make_vec("QuadSMC-v0", num_envs=n, vectorization_mode="vector_entry_point",
                           scenario=args.scenario, info_keys=() if lean else None)
        env.reset(seed=args.seed)
        # N = 1: the single env's actions (a cycle of 16 random actions ends far fewer
        # episodes than a random stream)
        batches = acts[:, None, :] if n == 1 else _random_batches(n, args.seed)
        _steady_run(env, batches, args.steady_warmup)
        envs[(n, lean)] = (env, batches)
    single_t = Timing()
    rates: dict[tuple[int, bool], list[float]] = {key: [] for key in keys}
    ended: dict[tuple[int, bool], list[int]] = {key: [] for key in keys}
    steps = {n: args.steps if n == 1 else _vector_steps(args.steady_env_steps, n,
                                                        args.steady_steps)
             for n in args.steady_sizes}
    for r in range(reps):
        elapsed, e = _timed_run(single, acts, args.seed + r)
        single_t.rates.append(args.steps / elapsed)
        single_t.episodes.append(e)
        for key in keys:
            n, lean = key
            if key in envs:
                env, batches = envs[key]
                elapsed, e = _steady_run(env, batches, steps[n])
                rates[key].append(n * steps[n] / elapsed)
                ended[key].append(e)
                continue
            spec = {"what": "steady", "n": n, "scenario": args.scenario, "steps": steps[n],
                    "warmup": args.steady_warmup, "repeats": 1, "seed": args.seed,
                    "info_keys": [] if lean else None, "ended": True}
            rate, e = _child(spec, {})
            rates[key].append(rate)
            ended[key].append(int(e))
    single_label = "single env (`gym.make`), random actions"
    per_step = statistics.median(single_t.episodes) / args.steps
    rows.append(single_t.row("steady", single_label, reference=True,
                             note=f"{args.steps} steps x {reps}; {per_step:.3g} episodes end "
                                  f"/ step; {1e6 / statistics.median(single_t.rates):.2f} us/step"))
    for n, lean in keys:
        if (n, lean) in envs:
            envs[(n, lean)][0].close()
        full_label = f"vector env, N = {n}"
        label = f"{full_label}, info_keys=()" if lean else full_label
        row = measured("steady", label, rates[(n, lean)], "env-steps/s",
                       vs=full_label if lean else single_label)
        per_step = statistics.median(ended[(n, lean)]) / steps[n]
        note = (f"{args.steady_warmup} warm-up + {steps[n]} steps x {reps}"
                f"{' fresh interpreters' if n >= FRESH_STEADY_SIZE else ''}; "
                f"{per_step:.3g} episodes end / step ({per_step / n:.1%} of the rows); "
                f"{1e6 / row.value:.2f} us/env-step")
        if n == 1 and not lean:
            note += (f"; target: no slower than the single env: "
                     f"{'met' if row.value >= statistics.median(single_t.rates) else 'NOT met'}")
        if n == 4096 and not lean:
            note += (f"; target >= {STEADY_TARGET:,.0f} env-steps/s: "
                     f"{'met' if row.value >= STEADY_TARGET else 'NOT met'}")
        row.note = note
        rows.append(row)
    single.close()
    return rows


def bench_residual(args: BenchArgs) -> list[Row]:
    """``QuadSMC-Residual-v0`` as a native vector env (``gym.make_vec(...,
    vectorization_mode="vector_entry_point")``: one kernel call and one batched expert call a
    step) against Gymnasium's ``sync`` vector env of ``N`` residual envs (one expert call per
    env), at each ``N`` of ``residual_sizes``, expert included: uniform random residual
    actions (pre-drawn batches), ``steady_warmup`` untimed steps of the native env, then
    ``steady_env_steps`` timed env-steps (at least ``steady_steps`` steps; the ``sync`` env:
    ``sync_env_steps`` env-steps, at least ``sync_min_steps`` steps, after two untimed steps),
    ``vector_repeats`` interleaved repeats, median reported.  Each native row's ratio is against the ``sync`` row of the same
    ``N``; the last row is the native env at the largest ``N`` without ``info``
    (``info_keys=()``)."""
    rows: list[Row] = []
    reps = args.vector_repeats
    env_id = "QuadSMC-Residual-v0"
    for n in args.residual_sizes:
        native = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                              scenario=args.scenario)
        sync = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync",
                            scenario=args.scenario)
        batches = _random_batches(n, args.seed)
        steps_s = _vector_steps(args.sync_env_steps, n, args.sync_min_steps)
        for env, warm in ((native, args.steady_warmup), (sync, 2)):
            env.reset(seed=args.seed)
            _steady_run(env, batches, warm)
        steps_n = _vector_steps(args.steady_env_steps, n, args.steady_steps)
        rates: dict[str, list[float]] = {"native": [], "sync": []}
        ended: dict[str, list[int]] = {"native": [], "sync": []}
        for _ in range(reps):
            for key, env, steps in (("native", native, steps_n),
                                    ("sync", sync, steps_s)):
                elapsed, e = _steady_run(env, batches, steps)
                rates[key].append(n * steps / elapsed)
                ended[key].append(e)
        native.close()
        sync.close()
        sync_label = f"sync, N = {n}"
        native_row = measured("residual", f"native, N = {n}", rates["native"], "env-steps/s",
                              vs=sync_label)
        sync_row = measured("residual", sync_label, rates["sync"], "env-steps/s",
                            reference=(n == args.residual_sizes[0]))
        ratio = native_row.value / sync_row.value
        note = (f"{args.steady_warmup} warm-up + {steps_n} steps x {reps}; "
                f"{statistics.median(ended['native']):g} episodes ended / repeat; "
                f"{1e6 / native_row.value:.2f} us/env-step")
        if n == 1024:
            note += (f"; targets >= {RESIDUAL_TARGET:,.0f} env-steps/s: "
                     f"{'met' if native_row.value >= RESIDUAL_TARGET else 'NOT met'}, >= "
                     f"{RESIDUAL_TARGET_RATIO:g}x sync: "
                     f"{'met' if ratio >= RESIDUAL_TARGET_RATIO else 'NOT met'}")
        native_row.note = note
        sync_row.note = (f"{steps_s} steps x {reps}; {statistics.median(ended['sync']):g} "
                         f"episodes ended / repeat; {1e6 / sync_row.value:.2f} us/env-step")
        rows += [native_row, sync_row]
    n = max(args.residual_sizes)
    r, _ = _steady_rates(n, args.scenario, args.steady_steps, args.steady_warmup, reps,
                         args.seed, env_id, info_keys=())
    rows.append(measured("residual", f"native, N = {n}, info_keys=()", r, "env-steps/s",
                         vs=f"native, N = {n}",
                         note=f"{args.steady_warmup} warm-up + {args.steady_steps} steps x {reps}"))
    return rows


def _busy(k: int) -> list[subprocess.Popen]:
    """``k`` processes that each keep one core busy (a pure-Python loop) until stopped."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
            for _ in range(k)]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _median_interval(x: np.ndarray, seed: int, n: int = 2000) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the median of ``x`` (``n`` resamples, seeded)."""
    rng = np.random.default_rng(seed)
    meds = np.median(x[rng.integers(0, x.size, (n, x.size))], axis=1)
    return float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))


def bench_load(args: BenchArgs) -> list[Row]:
    """The native vector env at ``N = load_size`` on random actions (as section ``steady``)
    with numba's threads (``NUMBA_NUM_THREADS`` = the number of cores, the default) and with
    one thread (``NUMBA_NUM_THREADS=1``), each in a fresh interpreter (``steady_warmup``
    untimed steps, then ``load_steps`` timed ones), first on the machine as it is ("idle")
    and then with one busy process per core (pure-Python loops started and stopped by this
    benchmark): ``load_repeats`` interleaved pairs (threaded, one thread), median reported.
    The threaded env should never be slower than its own single-thread rate when the cores
    are shared: each threaded row's ratio is against the one-thread row of the same load, and
    its note gives the share of the timed steps the thread chooser ran on one thread, the
    ratio of each pair (the two runs next to each other in time, so under the same load),
    their median with its 95 % bootstrap interval, and their range.  The target is that the
    threaded env is not slower than one thread: the interval reaches 1 or above (one run's
    rate under load varies by about +-10 %, so a median of 8 pairs resolves a few percent,
    not less; when the threads lose, the chooser runs one thread and the two rates differ by
    the chooser's probes, about 1 %).  The vector env sets ``OMP_WAIT_POLICY=PASSIVE`` (idle
    OpenMP threads sleep) unless it is set; the ``ACTIVE`` rows (the first
    ``vector_repeats`` pairs) show what spinning threads cost."""
    n = args.load_size
    cores = os.cpu_count() or 1
    spec = {"what": "steady", "n": n, "scenario": args.scenario, "steps": args.load_steps,
            "warmup": args.steady_warmup, "repeats": 1, "seed": args.seed, "threads": True}
    variants = {"threaded": {"NUMBA_NUM_THREADS": str(cores)},
                "threaded, OMP_WAIT_POLICY=ACTIVE": {"NUMBA_NUM_THREADS": str(cores),
                                                     "OMP_WAIT_POLICY": "ACTIVE"},
                "1 thread": {"NUMBA_NUM_THREADS": "1"}}
    active_reps = min(args.vector_repeats, args.load_repeats)
    rates: dict[tuple[str, str], list[float]] = {}
    one_thread: dict[tuple[str, str], list[float]] = {}  # fraction of steps on one thread
    for load in ("idle", "busy"):
        procs = _busy(cores) if load == "busy" else []
        try:
            for rep in range(args.load_repeats):
                for name, env in variants.items():
                    if "ACTIVE" in name and rep >= active_reps:
                        continue
                    rate, frac = _child(spec, env)
                    rates.setdefault((load, name), []).append(rate)
                    one_thread.setdefault((load, name), []).append(frac)
        finally:
            _stop(procs)
    rows = []
    for (load, name), r in rates.items():
        what = "machine as it is" if load == "idle" else f"{cores} busy processes"
        label = f"N = {n}, {name}, {what}"
        one = f"N = {n}, 1 thread, {what}"
        row = measured("load", label, r, "env-steps/s", vs="" if name == "1 thread" else one,
                       reference=(load == "idle" and name == "1 thread"))
        row.note = (f"{args.steady_warmup} warm-up + {args.load_steps} steps x {len(r)} fresh "
                    f"interpreters; {1e6 / row.value:.2f} us/env-step")
        if name == "threaded":
            pairs = np.array([a / b for a, b in zip(r, rates[(load, "1 thread")], strict=True)])
            mid = float(np.median(pairs))
            lo, hi = _median_interval(pairs, args.seed)
            ok = hi >= 1.0
            row.note += (f"; the chooser ran {statistics.median(one_thread[(load, name)]):.0%} "
                         f"of the timed steps on one thread (median over the runs)")
            row.note += (f"; paired ratio to 1 thread: median {mid:.2f}, 95 % interval "
                         f"[{lo:.2f}, {hi:.2f}] (range {pairs.min():.2f} - {pairs.max():.2f}, "
                         f"{len(pairs)} pairs); threaded >= 1 thread: "
                         f"{'met' if ok else 'NOT met'}"
                         f"{' (within the noise)' if ok and mid < 1.0 else ''}")
        elif name != "1 thread":
            row.note += "; spinning OpenMP threads (the vector env's default is PASSIVE)"
        rows.append(row)
    return rows


def _best_time(fn: Callable[[], object], restore: Callable[[], object] | None, calls: int,
               repeats: int = 5) -> float:
    """Smallest mean time of ``calls`` calls of ``fn`` over ``repeats`` (``restore()`` before
    each call, untimed)."""
    best = math.inf
    for _ in range(repeats):
        total = 0.0
        for _ in range(calls):
            if restore is not None:
                restore()
            t0 = time.perf_counter()
            fn()
            total += time.perf_counter() - t0
        best = min(best, total / calls)
    return best


def step_profile(n: int, scenario: str = "paper-abrupt", residual: bool = False,
                 seed: int = 0, warmup: int = 200, calls: int = 20) -> dict[str, float]:
    """Where a native vector env step goes, in seconds per step (best of 5): the whole step,
    and its parts timed one by one on the same states -- the kernel (``Simulator.step``), the
    initial-state draws of the rows autoreset in a steady-state step, the compiled finish
    (reward, flags, observation and the scatter autoreset of those rows, in a compiled call),
    the ``info``, (residual) the expert; ``python`` is the rest (argument checks, the step's
    arrays, the interpreter).  The step makes the kernel and the finish one compiled call (from
    256 rows a parallel one, the kernel part timed here as the threaded kernel), so the two
    parts count one call's entry twice.  Random actions, after
    ``warmup`` steps."""
    from quadsmc_gym.env import observation
    from quadsmc_gym.layout import OUT

    o_status, o_nsat = OUT["status"].start, OUT["n_saturated"].start

    env_id = "QuadSMC-Residual-v0" if residual else "QuadSMC-v0"
    env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                       scenario=scenario)
    env.reset(seed=seed)
    batches = _random_batches(n, seed)
    _steady_run(env, batches, warmup)
    base = env.base_env if residual else env
    sim = base.sim
    ended = max(1, round(_steady_run(env, batches, 20)[1] / 20))  # rows reset per step
    saved = {}
    live = (sim.z, sim.k, sim.integ, base._elapsed, base._ended)

    def save():
        saved["arrays"] = [x.copy() for x in live]

    def restore():
        for x, y in zip(live, saved["arrays"], strict=True):
            x[...] = y

    rows = np.arange(min(ended, n))
    base._ended[:] = False
    base._ended[rows] = True  # the rows the next step resets
    save()
    a = np.asarray(batches[0], dtype=np.float64)
    out = sim.step(a)
    restore()
    z0 = base._reset_states(rows, a)
    if z0 is None:  # (a scenario reset row by row: the finish resets nothing)
        rows, z0 = rows[:0], np.zeros((0, 12))
    step_arrays = base._new_slots()[:3]  # values, flags, observation (not the output rows)
    info_args = (base.time, out[:, o_nsat] / 6.0, int(np.count_nonzero(out[:, o_status])),
                 out[:, o_status].copy())
    parts = {
        "step": _best_time(lambda: env.step(batches[0]), restore, calls),
        "kernel": _best_time(lambda: sim.step(a), restore, calls),
        "autoreset draws": _best_time(lambda: base._reset_states(rows, a), None, calls),
        "finish (reward, flags, observation, autoreset)": _best_time(
            lambda: base._finish(out, rows, z0, *step_arrays), restore, calls),
        "info": _best_time(lambda: base._step_info(out, *info_args), None, calls),
    }
    restore()
    if residual:
        from quadsmc_gym.wrappers import expert_step

        obs = observation(out)
        parts["expert"] = _best_time(lambda: expert_step(
            env.expert, obs, base.physical_to_action, env.single_observation_space,
            env.include_qhat, action_map=(sim.action_trim, sim.action_half)), None, calls)
    parts["python"] = max(0.0, parts["step"] - sum(v for k, v in parts.items() if k != "step"))
    parts["rows reset per step"] = float(ended)
    env.close()
    return parts


def bench_profile(args: BenchArgs) -> list[Row]:
    """Where a step of the native vector env goes (:func:`step_profile`) at the smallest and
    the largest ``N`` of ``steady_sizes`` and of the residual vector env at ``N = 1024``:
    each part's time per step, best of 5; the ratios are fractions of the whole step.  The
    parts are timed separately, so they need not add up to the step exactly (``python`` is the
    remainder, left out when the parts add up to more than the step); the kernel is the rate
    the env can at most reach."""
    rows: list[Row] = []
    cases = [(min(args.steady_sizes), False), (max(args.steady_sizes), False),
             (min(1024, max(args.residual_sizes)), True)]
    for n, residual in dict.fromkeys(cases):
        parts = step_profile(n, args.scenario, residual, args.seed, args.steady_warmup)
        name = f"{'residual vector env' if residual else 'vector env'}, N = {n}"
        whole = f"{name}: whole step"
        rows.append(Row("profile", whole, parts["step"] * 1e6, parts["step"] * 1e6,
                        parts["step"] * 1e6, "us", reference=not rows,
                        note=f"{parts['rows reset per step']:g} rows reset per step"))
        for part, v in parts.items():
            if part in ("step", "rows reset per step") or v <= 0:  # (no remainder: noise)
                continue
            rows.append(Row("profile", f"{name}: {part}", v * 1e6, v * 1e6, v * 1e6, "us",
                            vs=whole))
    return rows
