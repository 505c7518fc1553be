"""Speed and accuracy benchmarks: ``python -m experiments.bench``.

Every section is a benchmark function ``f(args) -> list[Row]`` registered in
:data:`BENCHMARKS`; :func:`main` runs the selected sections, prints a table per section with
each row's ratio to another row measured in the same run (the section's reference row unless
the row names another, e.g. the native vector env against the ``sync`` one at the same
``N``), and writes all tables with the machine description, its load before and after, and the
provenance to ``args.output`` (default ``results/bench.md``, atomically; it replaces the former
``results/bench_single.md``).  Machines are noisy, above all when shared: only the same-run
ratios mean much, absolute rates are what this machine gave at that moment.

Sections (DESIGN.md section 8):

``single``
    steps/s of one ``gym.make("QuadSMC-v0")`` against ``gym.make("Pendulum-v1")``, the same
    loop (:func:`_timed_run`: actions drawn before the timed loop, reset on termination or
    truncation inside it, repeats of all cases interleaved, median reported).
``layers``
    the same hover step timed at each layer (compiled kernel, ``Simulator.step``,
    ``QuadSMCEnv.step``, ``gym.make`` wrappers), and Pendulum-v1 without and with its wrappers.
``vector``
    env-steps/s of the native vector env against Gymnasium's ``sync`` vector env at each
    ``N`` of ``vector_sizes``, and the compiled kernel alone (one thread and threaded).
``expert``
    wall time of ``expert_episodes`` batched closed-loop episodes of the tanh expert, where it
    goes (profiled), and the same run unbatched (extrapolated).
``coldstart``
    import + ``gym.make`` + ``reset`` + first ``step`` in a fresh interpreter, numba cache
    warm and cold, against the same for Pendulum-v1.
``accuracy``
    RK4 at 1 ms against ``scipy.integrate.solve_ivp`` (DOP853, ``rtol = 1e-11``) on
    ``paper-nominal`` with the expert's input held over each 10 ms interval.
``sb3``
    Stable-Baselines3 PPO training throughput on :class:`~quadsmc_gym.sb3.QuadSMCSB3VecEnv`
    against ``DummyVecEnv`` of single envs.
``steady``
    the native vector env on random actions with autoresets in steady state, at each ``N``
    of ``steady_sizes``, with and without ``info``, against the single env.
``residual``
    the native residual vector env (expert included) against ``sync`` at each ``N`` of
    ``residual_sizes``.
``load``
    the native vector env at ``N = load_size``, threaded and on one thread, on the machine as
    it is and with one busy process per core.
``profile``
    where a vector env step and a residual vector env step go (kernel, observation, reward,
    autoreset, info, expert, Python).

To add a section: write ``def bench_x(args) -> list[Row]`` and add it to :data:`BENCHMARKS`;
the table, ratios, machine header and the smoke test (``tests/test_bench.py``) come for free.
"""

from __future__ import annotations

import cProfile
import dataclasses
import functools
import inspect
import json
import math
import os
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)

from ._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    provenance_markdown,
    repo_root,
    report_written,
    resolve_out,
    write_text_atomic,
)

MODULE = "experiments.bench"
ROOT = repo_root()
"""Repository root: every path of this module is relative to it, never to the cwd."""

EXPERT_TARGET_S = 10.0
"""Issue 5 target: 1,000 batched expert episodes of ``paper-abrupt`` within this wall time [s]."""
VECTOR_TARGET = 1_000_000.0
"""Issue 5 target: native vector env env-steps/s at ``N = 4096``."""
VECTOR_TARGET_RATIO = 20.0
"""Issue 5 target: native vector env over ``sync`` at the same ``N``."""
COLDSTART_TARGET_S = 2.0
"""Issue 5 target: warm-cache cold start (fresh interpreter) [s]."""
STEADY_TARGET = 1_500_000.0
"""Target: native vector env env-steps/s at ``N = 4096`` on random actions (steady state)."""
RESIDUAL_TARGET = 300_000.0
"""Target: native residual vector env env-steps/s at ``N = 1024``, expert included."""
RESIDUAL_TARGET_RATIO = 20.0
"""Target: native residual vector env over ``sync`` at ``N = 1024``."""


@dataclass
class BenchArgs:
    """Arguments of ``python -m experiments.bench``."""

    sections: tuple[str, ...] = ("single", "layers", "vector", "expert", "coldstart",
                                 "accuracy", "sb3", "steady", "residual", "load", "profile")
    """Benchmark sections to run, in order (keys of :data:`BENCHMARKS`)."""
    steps: int = 20_000
    """single/layers: timed env steps per repeat (per row)."""
    repeats: int = 7
    """single/layers: timed repeats per row; the median is reported (min and max alongside)."""
    warmup: int = 2_000
    """single/layers: untimed steps before the first repeat (JIT cache load, allocator)."""
    seed: int = 0
    """Seed of the action streams, the resets and the PPO runs."""
    scenario: str = "paper-abrupt"
    """QuadSMC scenario of the single, layers, vector and sb3 sections."""
    vector_sizes: tuple[int, ...] = (1, 64, 1024, 4096)
    """vector: the batch sizes ``N``."""
    vector_env_steps: int = 50_000
    """vector: env-steps per repeat of the native vector env (``ceil(this / N)`` vector steps,
    at least ``vector_min_steps``; the kernel alone gets four times as many)."""
    sync_env_steps: int = 10_000
    """vector: env-steps per repeat of the ``sync`` vector env (it is a rate: fewer steps)."""
    vector_min_steps: int = 50
    """vector: fewest vector steps per repeat of the native vector env and the kernel."""
    sync_min_steps: int = 5
    """vector: fewest vector steps per repeat of the ``sync`` vector env."""
    vector_repeats: int = 3
    """vector: timed repeats per row (interleaved native / sync / kernel), median reported."""
    steady_sizes: tuple[int, ...] = (1, 64, 1024, 4096)
    """steady, profile: the batch sizes ``N`` of the vector env on random actions."""
    residual_sizes: tuple[int, ...] = (1, 64, 1024, 4096)
    """residual: the batch sizes ``N`` of the residual vector env (and its ``sync`` twin)."""
    steady_steps: int = 200
    """steady, residual, load: fewest timed vector steps per repeat (random actions)."""
    steady_env_steps: int = 20_000
    """steady, residual: timed env-steps per repeat of a native env (``ceil(this / N)`` vector
    steps, at least ``steady_steps``: small ``N`` are timed long enough to average the load)."""
    steady_warmup: int = 200
    """steady, residual, load, profile: untimed vector steps first, so that autoresets are
    in steady state."""
    load_size: int = 4096
    """load: ``N`` of the vector env timed idle and with a busy process per core."""
    expert_episodes: int = 1000
    """expert: batched episodes (rows of one simulator and one controller)."""
    expert_scenario: str = "paper-abrupt"
    """expert: scenario (20 s, 100 Hz control, 1 kHz RK4 for the registered ones)."""
    expert_repeats: int = 2
    """expert: timed batched runs (median reported), plus one profiled run."""
    expert_controller: str = "expert-tanh"
    """expert: the registered controller timed (one of :func:`bench_controllers`)."""
    threading_variants: bool = True
    """vector, expert: also measure in fresh interpreters with ``OMP_WAIT_POLICY=PASSIVE`` and
    (expert) ``NUMBA_NUM_THREADS=1``: how much of the threaded kernel's time is spin-waiting
    for a core when the machine is busy."""
    coldstart_repeats: int = 3
    """coldstart: fresh interpreters per warm-cache row (median reported)."""
    cold_repeats: int = 1
    """coldstart: fresh interpreters with an empty numba cache (each compiles everything)."""
    accuracy_duration: float = 20.0
    """accuracy: episode length [s] of ``paper-nominal``."""
    sb3_timesteps: int = 8192
    """sb3: PPO ``total_timesteps`` per run."""
    sb3_n_steps: int = 512
    """sb3: PPO ``n_steps`` (rollout length per env)."""
    sb3_envs: int = 8
    """sb3: number of envs of each ``VecEnv``."""
    sb3_repeats: int = 2
    """sb3: PPO runs per ``VecEnv`` (interleaved, seeds ``seed + r``), median reported."""
    output: str = "results/bench.md"
    """Markdown report (a relative path is relative to the working directory)."""
    quiet: bool = False
    """Print nothing but errors (no progress lines, no list of the files written)."""

    def __post_init__(self) -> None:
        if self.expert_controller not in bench_controllers():
            raise ValueError(f"BenchArgs.expert_controller must be one of {bench_controllers()}, "
                             f"got {self.expert_controller!r}")
        unknown = [s for s in self.sections if s not in BENCHMARKS]
        if unknown or not self.sections:
            raise ValueError(f"BenchArgs.sections must be a non-empty subset of "
                             f"{sorted(BENCHMARKS)}, got {list(self.sections)}")
        positive = ("steps", "repeats", "vector_env_steps", "sync_env_steps", "vector_min_steps",
                    "sync_min_steps",
                    "vector_repeats", "steady_steps", "steady_env_steps", "load_size",
                    "expert_episodes", "expert_repeats", "coldstart_repeats",
                    "sb3_timesteps", "sb3_n_steps", "sb3_envs", "sb3_repeats")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"BenchArgs.{name} must be an integer >= 1, got "
                                 f"{getattr(self, name)!r}")
        for name in ("steady_sizes", "residual_sizes"):
            if not getattr(self, name) or min(getattr(self, name)) < 1:
                raise ValueError(f"BenchArgs.{name} must be integers >= 1, got "
                                 f"{list(getattr(self, name))}")
        for name in ("warmup", "cold_repeats", "steady_warmup"):
            if getattr(self, name) < 0:
                raise ValueError(f"BenchArgs.{name} must be an integer >= 0, got "
                                 f"{getattr(self, name)!r}")
        if not self.vector_sizes or min(self.vector_sizes) < 1:
            raise ValueError(f"BenchArgs.vector_sizes must be integers >= 1, got "
                             f"{list(self.vector_sizes)}")
        if not (math.isfinite(self.accuracy_duration) and self.accuracy_duration >= 0.02):
            raise ValueError(f"BenchArgs.accuracy_duration must be in [0.02, inf) s, got "
                             f"{self.accuracy_duration!r}")


@dataclass
class Row:
    """One measured case of a benchmark section."""

    section: str
    case: str
    value: float
    """Median over the repeats (or the single measurement)."""
    low: float
    high: float
    unit: str = "steps/s"
    reference: bool = False
    """The row the section's ratios are taken against (by default)."""
    vs: str = ""
    """``case`` of the row this row's ratio is taken against; empty: the reference row."""
    note: str = ""


def measured(section: str, case: str, values: Sequence[float], unit: str, **kw) -> Row:
    """A :class:`Row` of the median, min and max of ``values``."""
    v = [float(x) for x in values]
    return Row(section, case, statistics.median(v), min(v), max(v), unit, **kw)


@dataclass
class Timing:
    rates: list[float] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)

    def row(self, section: str, case: str, *, reference: bool = False, note: str = "") -> Row:
        ended = f"{statistics.median(self.episodes):g} episodes ended / repeat"
        return measured(section, case, self.rates, "steps/s", reference=reference,
                        note=f"{note}; {ended}" if note else ended)


def parse_args(argv: Sequence[str] | None = None) -> BenchArgs:
    """Parse ``argv`` into :class:`BenchArgs` (one ``--flag`` per field, same names)."""
    return parse_dataclass_args(BenchArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


# =============================================================================================
# The timing loop of single envs (the same for every env)
# =============================================================================================
def action_stream(space: gym.spaces.Box, n: int, kind: str, seed: int) -> np.ndarray:
    """``n`` actions drawn before timing: ``"zero"`` (hover for QuadSMC) or ``"random"``
    (uniform in the action space, from its own generator)."""
    if kind == "zero":
        return np.zeros((n, *space.shape), dtype=space.dtype)
    if kind == "random":
        rng = np.random.default_rng(seed)
        return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(space.dtype)
    raise ValueError(f"action stream kind must be 'zero' or 'random', got {kind!r}")


@dataclass
class Case:
    """One env and action stream to time."""

    label: str
    make: Callable[[], gym.Env]
    actions: str
    """``"zero"`` or ``"random"`` (see :func:`action_stream`)."""
    reference: bool = False
    note: str = ""


def _timed_run(env: gym.Env, actions: np.ndarray, seed: int) -> tuple[float, int]:
    """The one timing loop: ``len(actions)`` steps, reset on termination or truncation."""
    step, reset = env.step, env.reset
    reset(seed=seed)
    ended = 0
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = step(a)
        if terminated or truncated:
            reset()
            ended += 1
    return time.perf_counter() - t0, ended


def time_cases(section: str, cases: list[Case], args: BenchArgs) -> list[Row]:
    """Steps/s of each case, ``args.repeats`` runs of ``args.steps`` steps each.

    The repeats are interleaved (repeat r of every case, then repeat r + 1), so a change of
    the machine's load during the run affects every case alike.
    """
    envs = [c.make() for c in cases]
    streams = [action_stream(e.action_space, args.steps, c.actions, args.seed)
               for e, c in zip(envs, cases, strict=True)]
    for e, c in zip(envs, cases, strict=True):  # warm-up (untimed)
        if args.warmup:
            warm = action_stream(e.action_space, args.warmup, c.actions, args.seed + 1)
            _timed_run(e, warm, args.seed)
    timings = [Timing() for _ in cases]
    for r in range(args.repeats):
        for e, acts, tm in zip(envs, streams, timings, strict=True):
            elapsed, ended = _timed_run(e, acts, args.seed + r)
            tm.rates.append(args.steps / elapsed)
            tm.episodes.append(ended)
    for e in envs:
        e.close()
    return [tm.row(section, c.label, reference=c.reference, note=c.note)
            for c, tm in zip(cases, timings, strict=True)]


# =============================================================================================
# Section single
# =============================================================================================
def bench_single(args: BenchArgs) -> list[Row]:
    """One env, ``gym.make`` with its default wrappers, vs Pendulum-v1 (same loop:
    ``repeats`` interleaved runs of ``steps`` steps after ``warmup`` untimed ones; actions
    drawn before the timed loop; reset on termination or truncation inside it, so resets are
    part of the cost).  QuadSMC is timed with a zero (hover) action stream and with uniform
    random actions (which end episodes far more often)."""
    quad = lambda: gym.make("QuadSMC-v0", scenario=args.scenario)  # noqa: E731
    pend = lambda: gym.make("Pendulum-v1")  # noqa: E731
    sc = quad().unwrapped.scenario
    rk4 = f"RK4 {sc.n_substeps} x {sc.sim_dt:g} s per {sc.control_dt:g} s step"
    return time_cases("single", [
        Case("Pendulum-v1, random actions", pend, "random", reference=True,
             note="200-step TimeLimit"),
        Case("Pendulum-v1, zero actions", pend, "zero"),
        Case(f"QuadSMC-v0 ({args.scenario}), hover (a = 0)", quad, "zero", note=rk4),
        Case(f"QuadSMC-v0 ({args.scenario}), random actions", quad, "random",
             note="terminates often: the resets are timed"),
    ], args)


# =============================================================================================
# Section layers
# =============================================================================================
def _layer_run(fn: Callable[[], object], restore: Callable[[], object], n: int) -> float:
    """Calls/s of ``n`` calls of ``fn``; ``restore()`` every 100 calls (in the timing; < 1 %
    of it) keeps the state away from the limits so that no layer ever resets."""
    restore()
    t0 = time.perf_counter()
    for j in range(n):
        fn()
        if j % 100 == 99:
            restore()
    return n / (time.perf_counter() - t0)


def bench_layers(args: BenchArgs) -> list[Row]:
    """Where one step's time goes: the same hover step timed at each layer (QuadSMC on
    ``paper-abrupt-reference``, inside the limits for 100 steps at a = 0; its state is
    restored every 100 calls), and Pendulum-v1 without and with its wrappers (reset every 100
    calls); then one ``reset()`` of each (what random-action episodes add).  Repeats
    interleaved across the layers."""
    from quadsmc_gym import _kernel

    env = gym.make("QuadSMC-v0", scenario="paper-abrupt-reference")
    raw = env.unwrapped
    sim = raw.sim
    env.reset(seed=args.seed)
    z0, i0 = sim.z.copy(), sim.integ.copy()
    a32 = np.zeros(6, np.float32)
    a64 = np.zeros((1, 6))

    def restore():
        sim.z[:] = z0
        sim.k[:] = 0
        sim.integ[:] = i0

    pend = gym.make("Pendulum-v1")
    pend.reset(seed=args.seed)
    p_raw = pend.unwrapped
    p_act = np.zeros(1, np.float32)

    def p_restore():
        pend.reset(seed=args.seed)

    layers = [
        ("QuadSMC `_kernel.step_batch` (compiled RK4 + observation + reward)",
         lambda: _kernel.step_batch(sim.z, sim.k, sim.integ, a64, sim.cfg, True), restore),
        ("QuadSMC `Simulator.step` (+ input checks)", lambda: sim.step(a64), restore),
        ("QuadSMC `QuadSMCEnv.step` (+ obs, info, termination)", lambda: raw.step(a32), restore),
        ("QuadSMC `gym.make` env.step (+ wrappers)", lambda: env.step(a32), restore),
        ("Pendulum-v1 unwrapped step", lambda: p_raw.step(p_act), p_restore),
        ("Pendulum-v1 `gym.make` env.step (+ wrappers)", lambda: pend.step(p_act), p_restore),
        ("QuadSMC `gym.make` env.reset() (unseeded; calls/s)", lambda: env.reset(), lambda: None),
        ("Pendulum-v1 `gym.make` env.reset() (unseeded; calls/s)", lambda: pend.reset(),
         lambda: None),
    ]
    rates: list[list[float]] = [[] for _ in layers]
    for _, fn, restore_fn in layers:  # warm-up
        _layer_run(fn, restore_fn, max(args.warmup, 1))
    for _ in range(args.repeats):
        for (_, fn, restore_fn), r in zip(layers, rates, strict=True):
            r.append(_layer_run(fn, restore_fn, args.steps))
    rows = []
    for i, ((label, _, _), r) in enumerate(zip(layers, rates, strict=True)):
        row = measured("layers", label, r, "calls/s", reference=(i == 0))
        row.note = f"{1e6 / row.value:.2f} us/call"
        rows.append(row)
    return rows


# =============================================================================================
# Section vector
# =============================================================================================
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
    from quadsmc_gym import _kernel
    from quadsmc_gym.scenarios import get_scenario
    from quadsmc_gym.simulator import Simulator

    sim = Simulator(get_scenario(scenario), n)
    for i in range(n):
        sim.reset_env(i, np.random.default_rng(seed + i))
    z0, i0 = sim.z.copy(), sim.integ.copy()
    a = np.zeros((n, 6))
    fn = _kernel.step_batch_parallel if threaded else _kernel.step_batch

    def restore():
        sim.z[:] = z0
        sim.k[:] = 0
        sim.integ[:] = i0

    call = lambda: fn(sim.z, sim.k, sim.integ, a, sim.cfg, True)  # noqa: E731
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
    (``_kernel.step_batch``) and threaded (``step_batch_parallel``, what ``Simulator`` uses for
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


# =============================================================================================
# Fresh interpreters (threading variants)
# =============================================================================================
def _child(spec: dict[str, Any], env: dict[str, str], timeout: float = 600.0) -> list[float]:
    """Run :func:`_child_main` on ``spec`` in a fresh interpreter with ``env`` added to the
    environment; return its list of measurements."""
    code = f"import json, experiments.bench as b; print(json.dumps(b._child_main({spec!r})))"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **env},
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess {spec} failed:\n{proc.stderr[-2000:]}")
    return [float(v) for v in json.loads(proc.stdout.strip().splitlines()[-1])]


def _child_main(spec: dict[str, Any]) -> list[float]:
    """The measurement a fresh interpreter makes for :func:`_child`."""
    what = spec["what"]
    if what == "kernel":
        return _kernel_rates(spec["n"], spec["scenario"], spec["calls"], spec["repeats"],
                             spec["seed"], spec["threaded"])
    if what == "steady":
        return _steady_rates(spec["n"], spec["scenario"], spec["steps"], spec["warmup"],
                             spec["repeats"], spec["seed"])[0]
    if what == "native":
        return _native_rates(spec["n"], spec["scenario"], spec["steps"], spec["repeats"],
                             spec["seed"])
    if what == "expert":
        fac = expert_factory(spec.get("controller", "expert-tanh"))
        run_expert(fac, spec["scenario"], 2, duration=0.1)  # JIT cache load
        return [run_expert(fac, spec["scenario"], spec["episodes"])[0]
                for _ in range(spec["repeats"])]
    raise ValueError(f"unknown child measurement {what!r}")


# =============================================================================================
# Section expert
# =============================================================================================
def bench_controllers() -> tuple[str, ...]:
    """The registered controllers the batched runner can time (those of the six virtual
    inputs, :func:`baselines.controller_names`)."""
    from baselines import controller_names

    return controller_names("virtual")


def expert_factory(name: str = "expert-tanh"):
    """Factory of the registered controller ``name``; default the tanh expert of the env's
    default rate (:mod:`baselines.registry`)."""
    from baselines import get_controller

    return get_controller(name).factory


def run_expert(factory, scenario: str, n: int, duration: float | None = None):
    """Wall time [s] and frame of ``n`` batched episodes (``record=False``)."""
    from baselines import run_closed_loop

    t0 = time.perf_counter()
    df = run_closed_loop(factory, scenario, n=n, duration=duration, record=False)
    return time.perf_counter() - t0, df


def _profile_parts(stats: pstats.Stats) -> dict[str, float]:
    """Cumulative times of the runner's parts from a profile of one ``run_closed_loop``."""
    wanted = {
        ("simulator.py", "step"): "kernel (`Simulator.step`: RK4 + observation, compiled)",
        ("base.py", "__call__"): "controller (`BarrierAdaptiveNTSMC.__call__`, numpy)",
        ("runner.py", "_frame"): "frame (gather + `pandas.DataFrame`)",
        ("runner.py", "run_closed_loop"): "total",
    }
    parts = {v: 0.0 for v in wanted.values()}
    for (filename, _, name), (_, _, _, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
        key = (Path(filename).name, name)
        if key in wanted and (key[0] != "base.py" or "baselines" in filename):
            parts[wanted[key]] += cumtime
    return parts


def bench_expert(args: BenchArgs) -> list[Row]:
    """Batched expert closed loop: ``expert_episodes`` episodes of ``expert_scenario`` (20 s,
    100 Hz control, 1 kHz RK4) with the tanh expert (``NTSMCGains(switching="tanh",
    h=0.01)``) through :func:`baselines.run_closed_loop` (``record=False``: the columns
    :func:`baselines.metrics` needs), wall time including building the result frame.  Then one
    profiled run (``cProfile``) split into the compiled kernel, the numpy controller, the
    result frame and the runner's own loop (buffers, masks); ratios of those rows are fractions
    of the profiled run.  One episode alone times ``expert_episodes`` is the unbatched cost.
    With ``threading_variants`` the batched run is repeated in fresh interpreters: as is, with
    ``OMP_WAIT_POLICY=PASSIVE`` and with ``NUMBA_NUM_THREADS=1``.  In a fresh process the
    first touch of the result's memory is part of the time (large on a VM)."""
    fac = expert_factory(args.expert_controller)
    sc, n = args.expert_scenario, args.expert_episodes
    run_expert(fac, sc, 2, duration=0.1)  # JIT cache load, untimed
    t_one, one = run_expert(fac, sc, 1)
    steps = len(one)
    walls = [run_expert(fac, sc, n)[0] for _ in range(args.expert_repeats)]
    ref_label = f"{n} episodes, batched (one simulator, one controller)"
    ref = measured("expert", ref_label, walls, "s", reference=True)
    ref.note = (f"{n * steps:,} control steps, {n * steps * 10:,} RK4 steps: "
                f"{n * steps / ref.value:,.0f} env-steps/s; target <= {EXPERT_TARGET_S:g} s: "
                f"{'met' if ref.value <= EXPERT_TARGET_S else 'NOT met'}")
    rows = [ref, Row("expert", f"1 episode alone x {n} (extrapolated)", t_one * n, t_one * n,
                     t_one * n, "s", note=f"one episode: {t_one:.3f} s, {steps} control steps")]
    prof = cProfile.Profile()
    prof.enable()
    run_expert(fac, sc, n)
    prof.disable()
    parts = _profile_parts(pstats.Stats(prof))
    total = parts.pop("total")
    prof_label = f"{n} episodes, batched, under cProfile"
    rows.append(Row("expert", prof_label, total, total, total, "s",
                    note="the breakdown below is of this run"))
    for label, sec in parts.items():
        rows.append(Row("expert", f"of which {label}", sec, sec, sec, "s", vs=prof_label,
                        note=f"{1e3 * sec / steps:.3f} ms per control step"))
    rest = total - sum(parts.values())
    rows.append(Row("expert", "of which the runner loop itself (buffers, masks)", rest, rest,
                    rest, "s", vs=prof_label))
    if args.threading_variants:
        for env, label in (({}, "the default threading"),
                           ({"OMP_WAIT_POLICY": "PASSIVE"}, "OMP_WAIT_POLICY=PASSIVE"),
                           ({"NUMBA_NUM_THREADS": "1"}, "NUMBA_NUM_THREADS=1 (one thread)")):
            spec = {"what": "expert", "scenario": sc, "episodes": n, "repeats": 1,
                    "controller": args.expert_controller}
            r = _child(spec, env)
            rows.append(measured("expert", f"{n} episodes, batched, fresh interpreter with "
                                 f"{label}", r, "s",
                                 note=f"target <= {EXPERT_TARGET_S:g} s: "
                                      f"{'met' if min(r) <= EXPERT_TARGET_S else 'NOT met'}"))
    return rows


# =============================================================================================
# Section coldstart
# =============================================================================================
_COLD_SCRIPT = """
import json, time
t0 = time.perf_counter()
import gymnasium as gym
{extra_import}
t1 = time.perf_counter()
env = gym.make({env_id!r})
t2 = time.perf_counter()
env.reset(seed=0)
t3 = time.perf_counter()
env.step(env.action_space.sample())
t4 = time.perf_counter()
print(json.dumps({{"import": t1 - t0, "make": t2 - t1, "reset": t3 - t2, "step": t4 - t3}}))
"""


def _coldstart(env_id: str, extra_import: str, env: dict[str, str]) -> tuple[float, dict]:
    """Wall time of a fresh interpreter running :data:`_COLD_SCRIPT`, and its own split."""
    code = _COLD_SCRIPT.format(env_id=env_id, extra_import=extra_import)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **env},
                          capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"cold-start subprocess failed:\n{proc.stderr[-2000:]}")
    return wall, json.loads(proc.stdout.strip().splitlines()[-1])


def bench_coldstart(args: BenchArgs) -> list[Row]:
    """Cold start: a fresh interpreter (``python -c``) that imports gymnasium (and
    ``quadsmc_gym``), calls ``gym.make``, ``reset(seed=0)`` and one ``step``; the value is the
    wall time of the whole subprocess (interpreter start-up included), the note splits the
    in-process part.  Warm: numba's cache as this process has it (one untimed run first fills
    it if needed); cold: ``NUMBA_CACHE_DIR`` set to a new empty folder, so every kernel
    function is compiled.  Pendulum-v1 through the same script is the reference."""

    def split(parts: dict[str, float]) -> str:
        return ", ".join(f"{k} {v:.3f}" for k, v in parts.items()) + " s in-process"

    rows: list[Row] = []
    quad_import = "import quadsmc_gym"
    _coldstart("QuadSMC-v0", quad_import, {})  # fills the cache if it is empty
    for env_id, imp, label, ref in (("Pendulum-v1", "", "Pendulum-v1", True),
                                    ("QuadSMC-v0", quad_import, "QuadSMC-v0, numba cache warm",
                                     False)):
        runs = [_coldstart(env_id, imp, {}) for _ in range(args.coldstart_repeats)]
        row = measured("coldstart", label, [w for w, _ in runs], "s", reference=ref)
        best = min(runs, key=lambda r: r[0])
        row.note = f"fastest: {split(best[1])}"
        if not ref:
            row.note += (f"; target <= {COLDSTART_TARGET_S:g} s: "
                         f"{'met' if row.value <= COLDSTART_TARGET_S else 'NOT met'}")
        rows.append(row)
    cold = []
    for _ in range(args.cold_repeats):
        cache = tempfile.mkdtemp(prefix="quadsmc-numba-cold-")
        try:
            cold.append(_coldstart("QuadSMC-v0", quad_import, {"NUMBA_CACHE_DIR": cache}))
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    if cold:
        row = measured("coldstart", "QuadSMC-v0, numba cache cold (empty NUMBA_CACHE_DIR)",
                       [w for w, _ in cold], "s")
        row.note = f"fastest: {split(min(cold, key=lambda r: r[0])[1])}"
        rows.append(row)
    return rows


# =============================================================================================
# Section accuracy
# =============================================================================================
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
    from quadsmc_gym import _kernel
    from quadsmc_gym._layout import C_DIST, C_OMEGA_BAR, C_PARAMS, INPUT_NAMES, STATE_NAMES
    from quadsmc_gym.scenarios import get_scenario
    from quadsmc_gym.simulator import Simulator

    fac = expert_factory()
    sc = get_scenario("paper-nominal", duration=args.accuracy_duration)
    ts = run_closed_loop(fac, sc, record=True)
    z_rk = ts[list(STATE_NAMES)].to_numpy()
    u_rec = ts[list(INPUT_NAMES)].to_numpy()
    t = ts["t"].to_numpy()
    m = len(t)
    sim = Simulator(sc, 1, saturate=False)
    sim.reset_env(0, np.random.default_rng(0))
    cfg = sim.cfg
    p, d, ob = cfg[0, C_PARAMS:], cfg[0, C_DIST:], cfg[0, C_OMEGA_BAR]
    dt_ctrl = sc.control_dt

    def rhs(tt, z, uk):
        delta = np.empty(6)
        out = np.empty(12)
        _kernel.disturbance(tt, d, delta)
        _kernel.derivative(z, uk, delta, ob, p, out)
        return out

    def dop(z0, k, uk):
        sol = solve_ivp(rhs, (t[k], t[k] + dt_ctrl), z0, method="DOP853", rtol=1e-11,
                        atol=1e-12, args=(uk,))
        return sol.y[:, -1]

    def rk4(z0, k, n_sub):
        return _kernel.integrate(z0[None], u_rec[k][None], t[k:k + 1], cfg, n_sub,
                                 dt_ctrl / n_sub)[0]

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


# =============================================================================================
# Section sb3
# =============================================================================================
def _rollout_timer():
    """An SB3 callback summing the wall time of ``collect_rollouts`` (``seconds``): between
    its rollout-start and rollout-end hooks; the rest of ``learn`` is the gradient updates."""
    from stable_baselines3.common.callbacks import BaseCallback

    class RolloutTimer(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.seconds = 0.0
            self._t0 = 0.0

        def _on_rollout_start(self) -> None:
            self._t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.seconds += time.perf_counter() - self._t0

        def _on_step(self) -> bool:
            return True

    return RolloutTimer()


def bench_sb3(args: BenchArgs) -> list[Row]:
    """Stable-Baselines3 PPO training throughput (``model.learn(sb3_timesteps)`` env-steps per
    wall second: rollouts and gradient updates; ``MlpPolicy``, ``n_steps = sb3_n_steps``,
    ``batch_size = min(64, n_steps * envs)``, 10 epochs, CPU, ``torch.set_num_threads(1)``)
    with ``sb3_envs`` envs: ``DummyVecEnv`` of ``gym.make("QuadSMC-v0")`` (the reference)
    against :class:`~quadsmc_gym.sb3.QuadSMCSB3VecEnv` (all info keys, as ``DummyVecEnv``;
    and with ``info_keys=()``).  Then the same ``VecEnv`` s stepped alone with uniform random
    actions drawn before the loop (``sb3_timesteps / envs`` steps): the env side of the
    training loop.  PPO learns from scratch in each run; its gradient updates, not the env,
    dominate the wall time, so the ``learn`` ratios are mostly noise: the rollout rows (the
    ``collect_rollouts`` part of the same runs: policy forward passes + env steps) and the
    ``VecEnv.step`` rows show what the env changes."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from quadsmc_gym.sb3 import QuadSMCSB3VecEnv

    n_envs = args.sb3_envs
    make_single = functools.partial(gym.make, "QuadSMC-v0", scenario=args.scenario)
    makers = [
        ("`DummyVecEnv` of single envs", lambda: DummyVecEnv([make_single] * n_envs)),
        ("`QuadSMCSB3VecEnv`", lambda: QuadSMCSB3VecEnv(num_envs=n_envs,
                                                        scenario=args.scenario)),
        ("`QuadSMCSB3VecEnv(info_keys=())`",
         lambda: QuadSMCSB3VecEnv(num_envs=n_envs, scenario=args.scenario, info_keys=())),
    ]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows: list[Row] = []
    try:
        batch = min(64, args.sb3_n_steps * n_envs)
        rates: list[list[float]] = [[] for _ in makers]
        rollout_rates: list[list[float]] = [[] for _ in makers]
        walls: list[list[float]] = [[] for _ in makers]
        for rep in range(args.sb3_repeats):  # interleaved: a load change hits every case
            for i, (_, make) in enumerate(makers):
                venv = make()
                venv.seed(args.seed + rep)
                model = PPO("MlpPolicy", venv, n_steps=args.sb3_n_steps, batch_size=batch,
                            seed=args.seed + rep, device="cpu", verbose=0)
                timer = _rollout_timer()
                t0 = time.perf_counter()
                model.learn(total_timesteps=args.sb3_timesteps, callback=timer)
                wall = time.perf_counter() - t0
                rates[i].append(model.num_timesteps / wall)
                rollout_rates[i].append(model.num_timesteps / timer.seconds)
                walls[i].append(wall)
                venv.close()
        for i, (label, _) in enumerate(makers):
            rows.append(measured("sb3", f"PPO.learn on {label}", rates[i], "env-steps/s",
                                 reference=(i == 0),
                                 note=f"{args.sb3_repeats} x {args.sb3_timesteps} steps, "
                                      f"median {statistics.median(walls[i]):.2f} s each"))
        for i, (label, _) in enumerate(makers):
            rows.append(measured("sb3", f"PPO rollouts alone (policy + env) on {label}",
                                 rollout_rates[i], "env-steps/s",
                                 vs=f"PPO rollouts alone (policy + env) on {makers[0][0]}",
                                 note="`collect_rollouts` time, from the rollout callbacks"))
        steps = max(1, args.sb3_timesteps // n_envs)
        for label, make in makers:
            venv = make()
            venv.seed(args.seed)
            venv.reset()
            acts = np.random.default_rng(args.seed).uniform(
                -1, 1, size=(steps, n_envs, 6)).astype(np.float32)
            t0 = time.perf_counter()
            for a in acts:
                venv.step(a)
            rate = steps * n_envs / (time.perf_counter() - t0)
            rows.append(Row("sb3", f"VecEnv.step alone on {label}", rate, rate, rate,
                            "env-steps/s", vs=f"VecEnv.step alone on {makers[0][0]}",
                            note=f"{steps} steps x {n_envs} envs, random actions"))
            venv.close()
    finally:
        torch.set_num_threads(threads)
    return rows


# =============================================================================================
# Sections steady, residual, load, profile (random actions, autoresets in steady state)
# =============================================================================================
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
                  env_id: str = "QuadSMC-v0", **kwargs: Any) -> tuple[list[float], list[int]]:
    """Env-steps/s of the native vector env ``env_id`` at ``N = n`` on random actions after
    ``warmup`` untimed steps (autoresets in steady state), and the episodes ended per repeat."""
    env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                       scenario=scenario, **kwargs)
    env.reset(seed=seed)
    batches = _random_batches(n, seed)
    _steady_run(env, batches, warmup)
    rates, ended = [], []
    for _ in range(repeats):
        elapsed, e = _steady_run(env, batches, steps)
        rates.append(n * steps / elapsed)
        ended.append(e)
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
    env (``gym.make``, the same random actions, reset on episode end): the vector env at
    ``N = 1`` should not be slower."""
    rows: list[Row] = []
    reps = args.vector_repeats
    single = gym.make("QuadSMC-v0", scenario=args.scenario)
    acts = action_stream(single.action_space, args.steps, "random", args.seed)
    _timed_run(single, acts[: args.warmup or 1], args.seed)
    envs = {}
    for n in args.steady_sizes:
        for lean in (False, True):
            env = gym.make_vec("QuadSMC-v0", num_envs=n, vectorization_mode="vector_entry_point",
                               scenario=args.scenario, info_keys=() if lean else None)
            env.reset(seed=args.seed)
            batches = _random_batches(n, args.seed)
            _steady_run(env, batches, args.steady_warmup)
            envs[(n, lean)] = (env, batches)
    single_t = Timing()
    rates: dict[tuple[int, bool], list[float]] = {key: [] for key in envs}
    ended: dict[tuple[int, bool], list[int]] = {key: [] for key in envs}
    steps = {n: _vector_steps(args.steady_env_steps, n, args.steady_steps)
             for n in args.steady_sizes}
    for r in range(reps):
        elapsed, e = _timed_run(single, acts, args.seed + r)
        single_t.rates.append(args.steps / elapsed)
        single_t.episodes.append(e)
        for key, (env, batches) in envs.items():
            elapsed, e = _steady_run(env, batches, steps[key[0]])
            rates[key].append(key[0] * steps[key[0]] / elapsed)
            ended[key].append(e)
    single_label = "single env (`gym.make`), random actions"
    rows.append(single_t.row("steady", single_label, reference=True,
                             note=f"{args.steps} steps x {reps}"))
    for (n, lean), (env, _) in envs.items():
        env.close()
        full_label = f"vector env, N = {n}"
        label = f"{full_label}, info_keys=()" if lean else full_label
        row = measured("steady", label, rates[(n, lean)], "env-steps/s",
                       vs=full_label if lean else single_label)
        per_step = statistics.median(ended[(n, lean)]) / steps[n]
        note = (f"{args.steady_warmup} warm-up + {steps[n]} steps x {reps}; "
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


def bench_load(args: BenchArgs) -> list[Row]:
    """The native vector env at ``N = load_size`` on random actions (as section ``steady``)
    with numba's threads (``NUMBA_NUM_THREADS`` = the number of cores, the default) and with
    one thread (``NUMBA_NUM_THREADS=1``), each in a fresh interpreter, first on the machine as
    it is ("idle") and then with one busy process per core (pure-Python loops started and
    stopped by this benchmark), ``vector_repeats`` interleaved repeats, median reported.  The
    threaded env should never be slower than its own single-thread rate when the cores are
    shared: each threaded row's ratio is against the one-thread row of the same load.  The
    vector env sets ``OMP_WAIT_POLICY=PASSIVE`` (idle OpenMP threads sleep) unless it is set;
    the ``ACTIVE`` rows show what spinning threads cost."""
    n = args.load_size
    cores = os.cpu_count() or 1
    spec = {"what": "steady", "n": n, "scenario": args.scenario, "steps": args.steady_steps,
            "warmup": args.steady_warmup, "repeats": 1, "seed": args.seed}
    variants = {"threaded": {"NUMBA_NUM_THREADS": str(cores)},
                "threaded, OMP_WAIT_POLICY=ACTIVE": {"NUMBA_NUM_THREADS": str(cores),
                                                     "OMP_WAIT_POLICY": "ACTIVE"},
                "1 thread": {"NUMBA_NUM_THREADS": "1"}}
    rates: dict[tuple[str, str], list[float]] = {}
    for load in ("idle", "busy"):
        procs = _busy(cores) if load == "busy" else []
        try:
            for _ in range(args.vector_repeats):
                for name, env in variants.items():
                    rates.setdefault((load, name), []).extend(_child(spec, env))
        finally:
            _stop(procs)
    rows = []
    for (load, name), r in rates.items():
        what = "machine as it is" if load == "idle" else f"{cores} busy processes"
        label = f"N = {n}, {name}, {what}"
        one = f"N = {n}, 1 thread, {what}"
        row = measured("load", label, r, "env-steps/s", vs="" if name == "1 thread" else one,
                       reference=(load == "idle" and name == "1 thread"))
        row.note = (f"{args.steady_warmup} warm-up + {args.steady_steps} steps x "
                    f"{args.vector_repeats}; {1e6 / row.value:.2f} us/env-step")
        if name == "threaded":
            ok = row.value >= statistics.median(rates[(load, "1 thread")])
            row.note += f"; threaded >= 1 thread: {'met' if ok else 'NOT met'}"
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
    observation, reward and flags, the autoreset of the rows ended in a steady-state step,
    the ``info``, (residual) the expert; ``python`` is the rest (argument checks, masks,
    copies, the interpreter).  Random actions, after ``warmup`` steps."""
    from quadsmc_gym._layout import O_REWARD, O_STATUS
    from quadsmc_gym.env import observation
    from quadsmc_gym.vector import _scatter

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

    def save():
        saved.update(z=sim.z.copy(), k=sim.k.copy(), integ=sim.integ.copy())

    def restore():
        sim.z[:] = saved["z"]
        sim.k[:] = saved["k"]
        sim.integ[:] = saved["integ"]

    save()
    a = np.asarray(batches[0], dtype=np.float64)
    out = sim.step(a)
    restore()
    rows = np.arange(min(ended, n))
    parts = {
        "step": _best_time(lambda: env.step(batches[0]), None, calls),
        "kernel": _best_time(lambda: sim.step(a), restore, calls),
        "observation": _best_time(lambda: observation(out), None, calls),
        "reward and flags": _best_time(lambda: (out[:, O_REWARD].copy(), out[:, O_STATUS] != 0,
                                                sim.k >= base._max_steps), None, calls),
        "autoreset": _best_time(lambda: (base._reset_rows(rows), base._observe(rows)), restore,
                                calls),
        "info": _best_time(lambda: _scatter(base._info(out, None), None, n), None, calls),
    }
    if residual:
        from quadsmc_gym.wrappers import expert_step

        obs = observation(out)
        parts["expert"] = _best_time(lambda: expert_step(
            env.expert, obs, base.physical_to_action, env.single_observation_space,
            env.include_qhat), None, calls)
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


BENCHMARKS: dict[str, Callable[[BenchArgs], list[Row]]] = {
    "single": bench_single,
    "layers": bench_layers,
    "vector": bench_vector,
    "expert": bench_expert,
    "coldstart": bench_coldstart,
    "accuracy": bench_accuracy,
    "sb3": bench_sb3,
    "steady": bench_steady,
    "residual": bench_residual,
    "load": bench_load,
    "profile": bench_profile,
}
"""Section name -> benchmark function."""


# =============================================================================================
# Report
# =============================================================================================
def _proc_times() -> tuple[dict[int, tuple[str, int]], list[int]]:
    """CPU ticks (user + system) of every process by pid with its name, and the ``cpu`` line
    of ``/proc/stat``."""
    procs: dict[int, tuple[str, int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                text = fh.read()
        except OSError:
            continue
        close = text.rindex(")")
        fields = text[close + 2:].split()  # fields 3.. of proc(5): utime, stime are 14, 15
        procs[int(d)] = (text[text.index("(") + 1 : close], int(fields[11]) + int(fields[12]))
    with open("/proc/stat") as fh:
        cpu = [int(v) for v in fh.readline().split()[1:]]
    return procs, cpu


def machine_state(interval: float = 1.0, k: int = 3) -> str:
    """The machine's load now: load averages, the CPU busy over ``interval`` seconds (in
    cores) and the ``k`` busiest other processes (name, % of one core), from ``/proc``."""
    try:
        load = "load average " + " / ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        load = "load average unknown"
    try:
        p0, c0 = _proc_times()
        time.sleep(interval)
        p1, c1 = _proc_times()
    except (OSError, ValueError, IndexError):
        return load
    total = sum(c1) - sum(c0)
    idle = (c1[3] + c1[4]) - (c0[3] + c0[4])  # idle + iowait
    cores = os.cpu_count() or 1
    busy = cores * (total - idle) / total if total > 0 else float("nan")
    tick = os.sysconf("SC_CLK_TCK")
    use = sorted(((p1[pid][1] - p0[pid][1]) / tick / interval, p1[pid][0])
                 for pid in p1 if pid in p0 and pid != os.getpid())[::-1][:k]
    top = ", ".join(f"{name} {100 * u:.0f}%" for u, name in use if u >= 0.05) or "none >= 5%"
    return f"{load}; CPU busy {busy:.2f} of {cores} cores over {interval:g} s; busiest: {top}"


def machine_info() -> dict[str, str]:
    """CPU, cores, numba's threading set-up, for the report header."""
    import numba

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        layer = "not initialised"
    return {
        "CPU": cpu,
        "cores": f"{os.cpu_count()} logical, {usable} usable by this process",
        "numba threads": f"{numba.get_num_threads()}, threading layer {layer}, "
                         f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}",
    }


def _fmt(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return str(value)
    if unit.endswith("/s"):
        return f"{value:,.0f}"
    if unit == "s":
        return f"{value:.3f}"
    return f"{value:.3g}" if 1e-3 <= abs(value) < 1e4 or value == 0 else f"{value:.2e}"


def _ratio(a: float, b: float) -> str:
    if b == 0 or not (math.isfinite(a) and math.isfinite(b)):
        return "n/a"
    r = a / b
    return f"{r:.2f}" if 0.01 <= abs(r) < 1e4 else f"{r:.3g}"


def section_table(rows: list[Row]) -> list[str]:
    """Markdown table of one section: each row's value, spread and ratio against its ``vs``
    row (or the section's reference row)."""
    ref = next((r for r in rows if r.reference), rows[0])
    by_case = {r.case: r for r in rows}
    lines = ["| case | value | unit | min - max | ratio | against | note |",
             "|---|---:|---|---:|---:|---|---|"]
    for r in rows:
        other = by_case.get(r.vs, ref) if r.vs else ref
        spread = (f"{_fmt(r.low, r.unit)} - {_fmt(r.high, r.unit)}" if r.low != r.high else "")
        lines.append(f"| {r.case} | {_fmt(r.value, r.unit)} | {r.unit} | {spread} | "
                     f"{_ratio(r.value, other.value)} | {other.case} | {r.note} |")
    return lines


def render_report(results: dict[str, list[Row]], info: dict[str, str], prov: dict[str, Any],
                  args: BenchArgs, before: str, after: str, wall: float) -> str:
    out = ["# Benchmarks", "",
           f"Regenerate with `{prov['command']}` (from the repository root; paths are "
           "relative to it).  Ratios are against another row of the same run (column "
           "*against*); only they are comparable across machines and loads.", ""]
    out += [f"- {k}: {v}" for k, v in info.items()]
    out += [f"- machine load before the run: {before}",
            f"- machine load after the run: {after}",
            f"- wall time of the whole run: {wall:.0f} s",
            "- arguments: " + ", ".join(f"{f.name}={getattr(args, f.name)!r}"
                                        for f in dataclasses.fields(args)), ""]
    for name, rows in results.items():
        out += [f"## {name}", "", inspect.cleandoc(BENCHMARKS[name].__doc__ or ""), ""]
        out += section_table(rows)
        out.append("")
    out.append(provenance_markdown(prov))
    return "\n".join(out)


def main(args: BenchArgs | Sequence[str] | None = None) -> dict[str, list[Row]]:
    """Run ``args.sections``, print each table, write ``args.output``; return the rows."""
    if not isinstance(args, BenchArgs):
        args = parse_args(args)
    before = machine_state()
    t0 = time.perf_counter()
    results: dict[str, list[Row]] = {}
    for name in args.sections:
        ts = time.perf_counter()
        results[name] = BENCHMARKS[name](args)
        if not args.quiet:
            print(f"## {name} ({time.perf_counter() - ts:.1f} s)")
            print("\n".join(section_table(results[name])), flush=True)
    wall = time.perf_counter() - t0
    after = machine_state()
    prov = provenance(command_line(MODULE, args), [args.seed])
    out = write_text_atomic(resolve_out(args.output),
                            render_report(results, machine_info(), prov, args, before, after,
                                          wall))
    report_written([out], quiet=args.quiet, wall_s=wall)
    return results


if __name__ == "__main__":
    main(parse_args(sys.argv[1:]))
