"""Throughput benchmarks: ``python -m experiments.bench``.

Every section is a benchmark function ``f(args) -> list[Row]`` registered in
:data:`BENCHMARKS`; :func:`main` runs the selected sections, prints a table per section with
each row's ratio to its section's reference row (measured in the same run, with the same
loop), and writes them with the machine description to ``args.output`` (atomically).

Section ``single`` (DESIGN.md section 8): steps/s of one ``gym.make("QuadSMC-v0")`` against
``gym.make("Pendulum-v1")``.  Both go through the same loop (:func:`_timed_run`): the
actions are drawn before the timed loop, the env is reset on termination or truncation inside
it (resets are part of the cost), the repeats of all cases are interleaved
(:func:`time_cases`), and the median over ``repeats`` runs is reported.  QuadSMC is
timed with a zero (hover) action stream and with uniform random actions (which end episodes
far more often: every reset is in the timing).

Section ``layers``: the same hover step timed at each layer (compiled kernel,
``Simulator.step``, ``QuadSMCEnv.step``, ``gym.make`` wrappers), and Pendulum-v1 without and
with its wrappers: where a step's time goes.

To add a section (vector env, expert, ...): write ``def bench_x(args) -> list[Row]`` and add it
to :data:`BENCHMARKS`; the table, ratios and machine header come for free.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)

ROOT = Path(__file__).resolve().parents[1]
"""Repository root: every path of this module is relative to it, never to the cwd."""


@dataclass
class BenchArgs:
    """Arguments of ``python -m experiments.bench``."""

    sections: tuple[str, ...] = ("single", "layers")
    """Benchmark sections to run, in order (keys of :data:`BENCHMARKS`)."""
    steps: int = 20_000
    """Timed env steps per repeat (per row)."""
    repeats: int = 7
    """Timed repeats per row; the median is reported (min and max alongside)."""
    warmup: int = 2_000
    """Untimed steps before the first repeat (JIT cache load, allocator, branch predictors)."""
    seed: int = 0
    """Seed of the action streams and of the first reset of each repeat."""
    scenario: str = "paper-abrupt"
    """QuadSMC scenario of the single-env section."""
    output: str = "results/bench_single.md"
    """Markdown report, relative to the repository root."""


@dataclass
class Row:
    """One measured case of a benchmark section."""

    section: str
    case: str
    steps_per_s: float
    """Median over the repeats."""
    low: float
    high: float
    episodes: float
    """Episodes ended (terminated or truncated) per repeat, median."""
    reference: bool = False
    """The row the section's ratios are taken against."""
    note: str = ""


@dataclass
class Timing:
    rates: list[float] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)

    def row(self, section: str, case: str, *, reference: bool = False, note: str = "") -> Row:
        return Row(section, case, statistics.median(self.rates), min(self.rates),
                   max(self.rates), statistics.median(self.episodes), reference, note)


def parse_args(argv: Sequence[str] | None = None) -> BenchArgs:
    """Parse ``argv`` into :class:`BenchArgs` (one ``--flag`` per field, same names)."""
    parser = argparse.ArgumentParser(prog="python -m experiments.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    defaults = BenchArgs()
    for f in dataclasses.fields(BenchArgs):
        default = getattr(defaults, f.name)
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, tuple):
            parser.add_argument(flag, nargs="+", default=list(default), choices=sorted(BENCHMARKS))
        else:
            parser.add_argument(flag, type=type(default), default=default)
    ns = parser.parse_args(argv)
    kw = {f.name: getattr(ns, f.name) for f in dataclasses.fields(BenchArgs)}
    kw["sections"] = tuple(kw["sections"])
    args = BenchArgs(**kw)
    if args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        parser.error("--steps and --repeats must be >= 1 and --warmup >= 0")
    return args


# =============================================================================================
# The timing loop (the same for every env)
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
# Sections
# =============================================================================================
def bench_single(args: BenchArgs) -> list[Row]:
    """One env, ``gym.make`` with its default wrappers, vs Pendulum-v1 (same loop)."""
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
    timings = [Timing() for _ in layers]
    for _, fn, restore_fn in layers:  # warm-up
        _layer_run(fn, restore_fn, max(args.warmup, 1))
    for _ in range(args.repeats):
        for (_, fn, restore_fn), tm in zip(layers, timings, strict=True):
            tm.rates.append(_layer_run(fn, restore_fn, args.steps))
            tm.episodes.append(0)
    rows = [tm.row("layers", label, reference=(i == 0))
            for i, ((label, _, _), tm) in enumerate(zip(layers, timings, strict=True))]
    for r in rows:
        r.note = f"{1e6 / r.steps_per_s:.2f} us/call"
    return rows


BENCHMARKS: dict[str, Callable[[BenchArgs], list[Row]]] = {
    "single": bench_single,
    "layers": bench_layers,
}
"""Section name -> benchmark function; later sections (vector env, expert) are added here."""


# =============================================================================================
# Report
# =============================================================================================
def _run(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine_info(argv: Sequence[str]) -> dict[str, str]:
    """CPU, cores, versions, commit and the command, for the report header."""
    import numba

    cpu = platform.processor() or "unknown"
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
    commit = _run(["git", "rev-parse", "HEAD"])
    dirty = _run(["git", "status", "--porcelain", "--untracked-files=no"])
    return {
        "CPU": cpu,
        "cores": f"{os.cpu_count()} logical, {usable} usable by this process",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "gymnasium": gym.__version__,
        "quadsmc_gym": quadsmc_gym.__version__,
        "git commit": commit + (" (with uncommitted changes)" if dirty not in ("", "unknown") else ""),
        "command": " ".join(["python -m experiments.bench", *argv]),
    }


def section_table(rows: list[Row]) -> list[str]:
    ref = next((r for r in rows if r.reference), rows[0])
    lines = [
        f"| case | steps/s (median) | min - max | episodes ended / repeat | "
        f"x {re.split(r'[,(]', ref.case)[0].strip()} | note |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(f"| {r.case} | {r.steps_per_s:,.0f} | {r.low:,.0f} - {r.high:,.0f} | "
                     f"{r.episodes:g} | {r.steps_per_s / ref.steps_per_s:.2f} | {r.note} |")
    return lines


def render_report(results: dict[str, list[Row]], info: dict[str, str], args: BenchArgs) -> str:
    out = ["# Benchmarks", "",
           f"Regenerate with `{info['command']}` (paths relative to the repository root).", ""]
    out += [f"- {k}: {v}" for k, v in info.items()]
    out += ["", f"Each row: {args.repeats} repeats of {args.steps} `env.step` calls "
            f"(after {args.warmup} warm-up steps); actions drawn before the timed loop; reset "
            "on termination or truncation inside it.", ""]
    for name, rows in results.items():
        out += [f"## {name}", "", inspect.cleandoc(BENCHMARKS[name].__doc__ or ""), ""]
        out += section_table(rows)
        out.append("")
    return "\n".join(out)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(args: BenchArgs, argv: Sequence[str] = ()) -> dict[str, list[Row]]:
    """Run ``args.sections``, print each table, write ``args.output``; return the rows."""
    results: dict[str, list[Row]] = {}
    for name in args.sections:
        results[name] = BENCHMARKS[name](args)
        print(f"## {name}")
        print("\n".join(section_table(results[name])), flush=True)
    single = results.get("single")
    if single:
        ref = next(r for r in single if r.reference)
        for r in single:
            if r.case.startswith("QuadSMC"):
                print(f"ratio {r.case} / {ref.case}: {r.steps_per_s / ref.steps_per_s:.2f}")
    info = machine_info(list(argv))
    out = ROOT / args.output
    write_atomic(out, render_report(results, info, args))
    print(f"wrote {out}")
    return results


if __name__ == "__main__":
    main(parse_args(sys.argv[1:]), sys.argv[1:])
