"""Section ``scenarios``: what composable disturbances cost, the slow path of Python callables,
and ``paper-abrupt`` against the package before composable disturbance terms."""

from __future__ import annotations

import inspect
import io
import json
import math
import os
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from quadsmc_gym import Simulator, get_scenario
from quadsmc_gym import disturbances as dist
from quadsmc_gym.diagnostics import compiled_step
from quadsmc_gym.scenarios import Scenario

from .child import _child
from .common import ROOT, BenchArgs, Row, Timing, _layer_run, measured
from .single import _timed_run, action_stream

SAME_RATE_TOLERANCE = 0.10
"""Target: this code's ``paper-abrupt`` rates at most this fraction below the rates of the
package before composable disturbance terms (same run)."""
TERMS_COST_TARGET = 1.25
"""Target: a disturbance of 8 terms per axis costs at most this factor of ``paper-abrupt``'s
time per step."""

_AMPLITUDE = np.array([0.5, 0.4, 0.3, 0.2, 0.15, 0.1])
"""Per-axis amplitudes of the benchmark's disturbance terms (x, y, z, phi, theta, psi)."""


# ---- the disturbances timed --------------------------------------------------------------------
def _mixed_terms(amplitude: np.ndarray, shift: int = 0) -> list[dist.Term]:
    """Eight terms of eight types with the per-axis ``amplitude``, every one active from
    ``t = 0`` (the timed episodes are short: random actions end them within ~0.2 s, and a term
    outside its window costs less); ``shift`` varies the parameters (a different term for
    each axis of the 48-term case)."""
    s = 0.1 * shift
    tt = np.linspace(0.0, 2.0, 21)
    return [
        dist.Harmonic(amplitude=amplitude, omega=3.0 + s, phase=0.2),
        dist.square(amplitude, period=0.05 + 0.01 * s, duty=0.3),
        dist.ramp(amplitude, t_start=0.0, t_hold=0.5 + s),
        dist.step(amplitude, t_on=0.0),
        dist.pulse(amplitude, t_on=0.0, width=10.0 + s),
        dist.Gust(amplitude, t0=0.0, duration=2.0 + s),
        dist.table(tt, np.sin(tt + s), amplitude),
        dist.Noise(amplitude, tau=1.0, dt=0.1, duration=4.0),
    ]


def benchmark_disturbances() -> dict[str, tuple[dist.Disturbance, str]]:
    """The disturbances of section ``scenarios`` with 8 terms per axis: ``label -> (the
    disturbance, what it is)``."""
    harmonics = [dist.Harmonic(amplitude=_AMPLITUDE * (1.0 - 0.05 * k), omega=0.7 * (k + 1),
                               phase=0.3 * k) for k in range(8)]
    single_axis = [term for i in range(6)
                   for term in _mixed_terms(np.where(np.arange(6) == i, _AMPLITUDE, 0.0), i + 1)]
    return {
        "8 mixed terms on all six axes": (
            dist.Disturbance(_mixed_terms(_AMPLITUDE), name="mixed-8"),
            "harmonic, square wave, ramp with hold, step, pulse, 1-cosine gust, "
            "piecewise-linear table, first-order noise (tau 1 s, drawn at each reset on a "
            "0.1 s grid over [0, 4] s)"),
        "8 harmonic terms on all six axes": (
            dist.Disturbance(harmonics, name="harmonic-8"),
            "distinct frequencies 0.7 ... 5.6 rad/s (the step tables of the kernel's grid)"),
        "48 single-axis terms (8 per axis)": (
            dist.Disturbance(single_axis, name="single-axis-48"),
            "the 8 mixed types as separate terms on each axis (6 noise terms)"),
    }


def paper_abrupt_callable(t: float) -> tuple[float, ...]:
    """``paper-abrupt``'s disturbance as a Python callable ``f(t) -> 6 values`` (the slow
    path): ``1 - 0.1 sin(2t)`` on every axis, ``2.5 sin(2t)`` on ``[10, 15)``."""
    v = 2.5 * math.sin(2.0 * t) if 10.0 <= t < 15.0 else 1.0 + -0.1 * math.sin(2.0 * t)
    return (v,) * 6


def paper_reference_callable(t: float) -> tuple[tuple[float, ...], ...]:
    """The paper's reference (``quadsmc_gym.references.paper()``) as a Python callable
    ``f(t) -> (q_d, q_d', q_d'')`` (the slow path): position ``(0.25, 0.25, 0.5)``,
    ``phi_d = 0.5 (sin(t + 2) + cos(t + 2))``, ``theta_d = 0.5 sin(t + 2)``, ``psi_d = pi/5``."""
    s, c = math.sin(t + 2.0), math.cos(t + 2.0)
    return ((0.25, 0.25, 0.5, 0.5 * (s + c), 0.5 * s, math.pi / 5.0),
            (0.0, 0.0, 0.0, 0.5 * (c - s), 0.5 * c, 0.0),
            (0.0, 0.0, 0.0, -0.5 * (s + c), -0.5 * s, 0.0))


def _kernel_rows(sc: Scenario) -> int:
    d = dist.draw(sc.disturbance, np.random.default_rng(0), sc.duration)
    return int(d.pack()[0])


# ---- the package before composable disturbance terms, in fresh interpreters ------------------
def _version_child(spec: dict) -> dict:
    """The measurement of a fresh interpreter for :func:`bench_scenarios`' comparison of two
    versions of ``quadsmc_gym``.  Its source is sent to the child, so it imports nothing but
    gymnasium, numpy, numba (for its thread count) and the ``quadsmc_gym`` on the child's
    path, and uses only what both versions have: ``gym.make`` and
    ``gym.make_vec(..., "vector_entry_point")``.

    The single env: ``warmup`` untimed then ``steps`` timed uniform random actions (drawn
    before the loop), reset on termination or truncation inside the timed loop.  The vector env
    at ``N = n``: ``vector_warmup`` untimed then ``vector_steps`` timed steps cycling through
    16 pre-drawn batches of uniform random actions (autoreset inside).  Both are timed in the
    process's CPU time (``time.process_time``; the child runs one kernel thread), so that other
    processes on a shared machine count little."""
    import time

    import gymnasium as gym
    import numba
    import numpy as np

    import quadsmc_gym

    seed = spec["seed"]
    out = {"file": quadsmc_gym.__file__, "threads": numba.get_num_threads()}
    env = gym.make("QuadSMC-v0", scenario=spec["scenario"])
    space = env.action_space
    rng = np.random.default_rng(seed)
    warm = rng.uniform(space.low, space.high, (spec["warmup"], *space.shape)).astype(space.dtype)
    rng = np.random.default_rng(seed)
    acts = rng.uniform(space.low, space.high, (spec["steps"], *space.shape)).astype(space.dtype)

    def run(actions):
        step, reset = env.step, env.reset
        reset(seed=seed)
        ended = 0
        t0 = time.process_time()
        for a in actions:
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                reset()
                ended += 1
        return time.process_time() - t0, ended

    run(warm)
    elapsed, ended = run(acts)
    out["single"], out["single_ended"] = len(acts) / elapsed, ended
    env.close()
    n = spec["n"]
    venv = gym.make_vec("QuadSMC-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        scenario=spec["scenario"])
    venv.reset(seed=seed)
    batches = np.random.default_rng(seed).uniform(-1.0, 1.0, (16, n, 6)).astype(np.float32)

    def vrun(steps):
        ended = 0
        t0 = time.process_time()
        for j in range(steps):
            _, _, terminated, truncated, _ = venv.step(batches[j % 16])
            ended += int(np.count_nonzero(terminated | truncated))
        return time.process_time() - t0, ended

    vrun(spec["vector_warmup"])
    elapsed, ended = vrun(spec["vector_steps"])
    out["vector"], out["vector_ended"] = n * spec["vector_steps"] / elapsed, ended
    venv.close()
    return out


def _fresh(spec: dict, pythonpath: Path, cwd: Path, env: dict[str, str],
           timeout: float = 600.0) -> dict:
    """:func:`_version_child` in a fresh interpreter importing ``quadsmc_gym`` from
    ``pythonpath`` (run in ``cwd``, which must not hold a ``quadsmc_gym``); raises
    ``RuntimeError`` if it fails or imported the package from anywhere else."""
    code = (inspect.getsource(_version_child)
            + "\nimport json, sys\nprint(json.dumps(_version_child(json.loads(sys.argv[1]))))\n")
    path = os.pathsep.join(p for p in (str(pythonpath), os.environ.get("PYTHONPATH", "")) if p)
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], cwd=cwd,
                          env={**os.environ, **env, "PYTHONPATH": path},
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess (quadsmc_gym from {pythonpath}) failed:\n"
                           f"{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if "NUMBA_NUM_THREADS" in env and out["threads"] != int(env["NUMBA_NUM_THREADS"]):
        raise RuntimeError(f"benchmark subprocess ran {out['threads']} kernel threads, asked "
                           f"for {env['NUMBA_NUM_THREADS']}")
    expected = (pythonpath / "quadsmc_gym" / "__init__.py").resolve()
    if Path(out["file"]).resolve() != expected:
        raise RuntimeError(f"benchmark subprocess imported quadsmc_gym from {out['file']}, "
                           f"expected {expected}")
    return out


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, timeout=120)


def _extract(commit: str, dest: Path) -> tuple[str | None, str]:
    """Extract ``quadsmc_gym`` at ``commit`` of the repository at :data:`ROOT` into ``dest``:
    ``(full commit hash, "")``, or ``(None, why not)``."""
    if not commit:
        return None, "no reference commit given (reference_commit is empty)"
    try:
        top = _git("rev-parse", "--show-toplevel")
    except (OSError, subprocess.SubprocessError) as e:
        return None, f"git is not available ({type(e).__name__}: {e})"
    if top.returncode != 0:
        return None, f"{ROOT} is not a git checkout"
    found = _git("rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}")
    if found.returncode != 0:
        return None, f"commit {commit!r} not found in the repository at {ROOT}"
    full = found.stdout.decode().strip()
    archive = _git("archive", "--format=tar", full, "quadsmc_gym")
    if archive.returncode != 0:
        return None, (f"commit {full[:7]} has no quadsmc_gym package: "
                      f"{archive.stderr.decode().strip()[-300:]}")
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        if hasattr(tarfile, "data_filter"):
            tar.extractall(dest, filter="data")
        else:  # pragma: no cover - Python without extraction filters
            tar.extractall(dest)
    if not (dest / "quadsmc_gym" / "__init__.py").is_file():
        return None, f"commit {full[:7]} has no quadsmc_gym/__init__.py"
    return full, ""


def _commit_rows(args: BenchArgs) -> tuple[list[Row], str]:
    """Single and vector env rates of ``paper-abrupt``: the package at ``reference_commit``
    against this code, in interleaved fresh interpreters; ``(rows, why there are none)``."""
    n = args.scenario_size
    spec = {"scenario": "paper-abrupt", "seed": args.seed, "steps": args.scenario_steps,
            "warmup": args.warmup, "n": n, "vector_steps": args.scenario_vector_steps,
            "vector_warmup": args.scenario_vector_warmup}
    # one kernel thread in both versions: the comparison is of the code, not of how two
    # threads share the cores at that moment (the threaded rate moved by +-25 % run to run)
    threads = {"OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE"),
               "NUMBA_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory(prefix="quadsmc-bench-") as tmp:
        tmp = Path(tmp)
        (tmp / "package").mkdir()
        (tmp / "run").mkdir()
        full, why = _extract(args.reference_commit, tmp / "package")
        if full is None:
            return [], why
        versions = {"before": (tmp / "package", {**threads,
                                                  "NUMBA_CACHE_DIR": str(tmp / "numba")}),
                    "now": (ROOT, threads)}
        warm = {**spec, "steps": 10, "warmup": 0, "vector_steps": 2, "vector_warmup": 0}
        for name, (path, env) in versions.items():  # compiles / loads the numba caches
            try:
                _fresh(warm, path, tmp / "run", env)
            except RuntimeError as e:
                if name == "now" or "imported quadsmc_gym from" in str(e):
                    raise
                return [], (f"the package at commit {full[:7]} could not be measured: "
                            f"{str(e).strip().splitlines()[-1]}")
        res: dict[str, list[dict]] = {name: [] for name in versions}
        for r in range(args.scenario_repeats):
            for name, (path, env) in versions.items():
                res[name].append(_fresh({**spec, "seed": args.seed + r}, path, tmp / "run", env))
    short = full[:7]
    before = f"{short} (the package before composable disturbance terms)"
    rows = []
    for key, what, unit, steps in (
            ("single", "single env (`gym.make`), random actions", "steps/s",
             f"{args.warmup} warm-up + {args.scenario_steps} steps"),
            ("vector", f"vector env, N = {n}, one thread, random actions", "env-steps/s",
             f"{args.scenario_vector_warmup} warm-up + {args.scenario_vector_steps} steps")):
        ref_case = f"paper-abrupt, {what}, {before}"
        ended = {name: [o[f"{key}_ended"] for o in res[name]] for name in versions}
        ref = measured("scenarios", ref_case, [o[key] for o in res["before"]], unit, vs=ref_case,
                       note=f"commit {full}; {steps} x {args.scenario_repeats} fresh "
                            f"interpreters, CPU time; episodes ended: {ended['before']}")
        cur = measured("scenarios", f"paper-abrupt, {what}, this code", [o[key] for o in res["now"]],
                       unit, vs=ref_case)
        ok = cur.value >= (1.0 - SAME_RATE_TOLERANCE) * ref.value
        cur.note = (f"{steps} x {args.scenario_repeats} fresh interpreters, interleaved with "
                    f"{short}'s; episodes ended: {ended['now']}"
                    f"{' (as before)' if ended['now'] == ended['before'] else ' (NOT as before)'}"
                    f"; target >= {1 - SAME_RATE_TOLERANCE:.2f}x {short}: "
                    f"{'met' if ok else 'NOT met'}")
        rows += [ref, cur]
    return rows, ""


# ---- this code, in this process ----------------------------------------------------------------
@dataclass
class _Case:
    label: str
    scenario: Scenario
    steps: int
    note: str = ""


def _kernel_call(sc: Scenario, n: int, seed: int) -> tuple[Callable[[], object],
                                                           Callable[[], None]]:
    """The compiled step alone (one thread) on ``n`` rows of ``sc`` at a = 0, each row reset
    from its own generator, and the restore of the states (``t`` back to 0)."""
    sim = Simulator(sc, n)
    for i in range(n):
        sim.reset_env(i, np.random.default_rng(seed + i))
    z0, i0 = sim.z.copy(), sim.integ.copy()

    def restore():
        sim.z[:] = z0
        sim.k[:] = 0
        sim.integ[:] = i0

    return compiled_step(sim, np.zeros((n, 6))), restore


def _calls_per_step(base: Scenario, callables: dict[str, Callable], steps: int = 10) -> str:
    """How many times the simulator calls the Python ``callables`` (``f(t)``, by the
    scenario field they replace) per control step (counted on ``steps`` hover steps after a
    reset, untimed)."""
    count = [0]

    def counted(fn):
        def wrapped(t):
            count[0] += 1
            return fn(t)
        return wrapped

    env = gym.make("QuadSMC-v0", scenario=base.replace(
        **{name: counted(fn) for name, fn in callables.items()}))
    env.reset(seed=0)
    count[0] = 0
    for _ in range(steps):
        env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
    env.close()
    return f"{count[0] / steps:g}"


def _cost_note(row: Row, ref: Row) -> str:
    cost = ref.value / row.value
    ok = cost <= TERMS_COST_TARGET
    return (f"time per step {cost:.2f}x paper-abrupt's; target <= {TERMS_COST_TARGET:g}x: "
            f"{'met' if ok else 'NOT met'}")


def bench_scenarios(args: BenchArgs) -> list[Row]:
    """What a scenario's disturbance and reference cost, in one run.

    *Against the package before composable disturbance terms* (the ``quadsmc_gym`` of git
    commit ``reference_commit``, extracted with ``git archive`` into a temporary folder with
    its own numba cache): ``paper-abrupt`` in fresh interpreters, one per version and repeat,
    interleaved (before, now, before, ...; one untimed interpreter per version first compiles
    or loads the numba cache) -- the single env (``gym.make``) on ``scenario_steps`` uniform
    random actions after ``warmup`` untimed ones, reset on termination or truncation inside the
    timed loop, and the native vector env (``gym.make_vec(..., vectorization_mode=
    "vector_entry_point")``) at ``N = scenario_size`` on random actions,
    ``scenario_vector_warmup`` untimed steps then ``scenario_vector_steps`` timed ones; both
    on one kernel thread, timed in CPU time (``time.process_time``: what the process itself
    spent, so other processes on a shared machine count little), with
    ``OMP_WAIT_POLICY=PASSIVE`` unless it is set.  This code's rows are against the
    commit's (target: at most 10 % slower); equal episode counts mean the same trajectories.
    Without git or the commit the section says why and skips these rows.

    *Terms* (this process, interleaved repeats): the single env (the same loop) and the
    compiled kernel alone (one thread, ``scenario_kernel_calls`` calls on ``N =
    scenario_size`` rows, a = 0, ``t`` in [0, 1) s: the states are restored every 100 calls) on ``paper-abrupt`` (the reference row) and
    on disturbances of 8 terms per axis, each term active from ``t = 0`` with per-axis
    amplitudes: 8 terms of mixed types, 8 harmonics, and the 8 mixed types as 48 single-axis
    terms (target: at most 25 % more time per step than ``paper-abrupt``).  With random
    actions episodes end within ~0.2 s, so the single-env rows include a reset every ~20
    steps (noise terms are drawn at each reset).  Then the native vector env at ``N =
    scenario_size`` (threaded) on the same four disturbances in steady state, as section
    ``steady`` times it (random actions, ``steady_warmup`` untimed steps, ``steady_steps``
    timed ones, a fresh interpreter per repeat, ``scenario_repeats`` repeats interleaved):
    rows with the scenario's own
    deterministic disturbance share its evaluation per step index (docs/design.md), a
    disturbance with a noise term is drawn per episode and evaluated by every row.

    *The slow path*: the single env with ``paper-abrupt``'s disturbance and the paper's
    reference as Python callables (``f(t) -> 6 values``, ``f(t) -> (q_d, q_d', q_d'')``;
    the same functions as the compiled terms), ``scenario_slow_steps`` steps, against the
    compiled ``paper-abrupt`` row."""
    commit_rows, why = _commit_rows(args)
    reps = args.scenario_repeats
    base = get_scenario("paper-abrupt")
    ref_label = "paper-abrupt, single env (`gym.make`), random actions"
    cases = [_Case(ref_label, base, args.scenario_steps,
                   f"{len(base.disturbance.terms)} terms, {_kernel_rows(base)} kernel rows")]
    for label, (d, what) in benchmark_disturbances().items():
        sc = base.replace(name=d.name, disturbance=d)
        cases.append(_Case(f"{label}, single env (`gym.make`), random actions", sc,
                           args.scenario_steps,
                           f"{len(d.terms)} terms, {_kernel_rows(sc)} kernel rows: {what}"))
    slow = {"disturbance": {"disturbance": paper_abrupt_callable},
            "reference": {"reference": paper_reference_callable},
            "disturbance and reference": {"disturbance": paper_abrupt_callable,
                                          "reference": paper_reference_callable}}
    for what, fns in slow.items():
        sc = base.replace(name=f"paper-abrupt, callable {what}", **fns)
        cases.append(_Case(f"paper-abrupt with a Python callable {what}, single env "
                           "(`gym.make`), random actions", sc, args.scenario_slow_steps,
                           f"slow path: {_calls_per_step(base, fns)} calls of the Python "
                           "callables per control step"))
    envs = [gym.make("QuadSMC-v0", scenario=c.scenario) for c in cases]
    streams = [action_stream(e.action_space, c.steps, "random", args.seed)
               for e, c in zip(envs, cases, strict=True)]
    for e, c in zip(envs, cases, strict=True):
        if args.warmup:
            warm = min(args.warmup, c.steps)
            _timed_run(e, action_stream(e.action_space, warm, "random", args.seed + 1), args.seed)
    n = args.scenario_size
    kernels = [(c, *_kernel_call(c.scenario, n, args.seed)) for c in cases[:4]]
    for _, call, restore in kernels:
        _layer_run(call, restore, 2)
    timings = [Timing() for _ in cases]
    k_rates: list[list[float]] = [[] for _ in kernels]
    for r in range(reps):
        for e, acts, tm in zip(envs, streams, timings, strict=True):
            elapsed, ended = _timed_run(e, acts, args.seed + r)
            tm.rates.append(len(acts) / elapsed)
            tm.episodes.append(ended)
        for (_, call, restore), kr in zip(kernels, k_rates, strict=True):
            kr.append(n * _layer_run(call, restore, args.scenario_kernel_calls))
    for e in envs:
        e.close()
    rows = [tm.row("scenarios", c.label, reference=(i == 0),
                   note=f"{c.note}; {c.steps} steps x {reps}")
            for i, (c, tm) in enumerate(zip(cases, timings, strict=True))]
    for row in rows[1:]:
        row.vs = ref_label
    for row in rows[1:4]:
        row.note += "; " + _cost_note(row, rows[0])
    for row in rows[4:]:
        extra = 1e6 / row.value - 1e6 / rows[0].value
        row.note += f"; {extra:.3g} us more per step than the compiled paper-abrupt"
    if why:
        rows[0].note += (f"; no comparison with the package before composable disturbance "
                         f"terms: {why}")
    v_rows = _vector_rows(args, cases[:4])
    k_rows = []
    for (c, _, _), kr in zip(kernels, k_rates, strict=True):
        label = f"{c.label.split(', single env')[0]}, kernel alone, N = {n}, 1 thread"
        row = measured("scenarios", label, kr, "env-steps/s",
                       vs=k_rows[0].case if k_rows else label,
                       note=f"{args.scenario_kernel_calls} calls x {reps}")
        row.note += f"; {1e6 / row.value:.3g} us/env-step"
        if k_rows:
            row.note += "; " + _cost_note(row, k_rows[0])
        k_rows.append(row)
    return commit_rows + rows + v_rows + k_rows


def _vector_rows(args: BenchArgs, cases: list[_Case]) -> list[Row]:
    """The native vector env at ``N = scenario_size`` in steady state on the disturbances of
    ``cases`` (``paper-abrupt`` first), fresh interpreters, repeats interleaved
    (:func:`bench_scenarios`)."""
    n = args.scenario_size
    labels = [""] + list(benchmark_disturbances())
    rates: list[list[float]] = [[] for _ in labels]
    for _ in range(args.scenario_repeats):
        for label, r in zip(labels, rates, strict=True):
            spec = {"what": "steady", "n": n, "scenario": "paper-abrupt", "disturbance": label,
                    "steps": args.steady_steps, "warmup": args.steady_warmup, "repeats": 1,
                    "seed": args.seed}
            r.extend(_child(spec, {}))
    rows: list[Row] = []
    for c, r in zip(cases, rates, strict=True):
        label = f"{c.label.split(', single env')[0]}, vector env, N = {n}, steady state"
        row = measured("scenarios", label, r, "env-steps/s",
                       vs=rows[0].case if rows else label,
                       note=f"{args.steady_warmup} warm-up + {args.steady_steps} steps x "
                            f"{args.scenario_repeats} fresh interpreters, random actions")
        row.note += f"; {1e6 / row.value:.3g} us/env-step"
        if rows:
            row.note += "; " + _cost_note(row, rows[0])
        rows.append(row)
    return rows
