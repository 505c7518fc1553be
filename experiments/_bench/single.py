"""Sections ``single`` (one env against Pendulum-v1, the same loop) and ``layers`` (the same
step timed at each layer of the stack)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from quadsmc_gym.diagnostics import compiled_step

from .common import BenchArgs, Row, Timing, _layer_run, measured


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


def bench_layers(args: BenchArgs) -> list[Row]:
    """Where one step's time goes: the same hover step timed at each layer (QuadSMC on
    ``paper-abrupt-reference``, inside the limits for 100 steps at a = 0; its state is
    restored every 100 calls), and Pendulum-v1 without and with its wrappers (reset every 100
    calls); then one ``reset()`` of each (what random-action episodes add).  Repeats
    interleaved across the layers."""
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
         compiled_step(sim, a64), restore),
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
