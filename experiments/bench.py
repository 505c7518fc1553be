"""Speed and accuracy benchmarks: ``python -m experiments.bench``.

Every section is a benchmark function ``f(args) -> list[Row]`` of the private package
``experiments._bench`` (one module per section group, plus the machine probing), registered
in its ``BENCHMARKS``; :func:`main` runs the selected sections, prints a table per section with
each row's ratio to another row measured in the same run (the section's reference row unless
the row names another, e.g. the native vector env against the ``sync`` one at the same
``N``), and writes all tables with the machine description, its load before and after, and the
provenance to ``args.output`` (default ``results/bench.md``, atomically).  Machines are noisy, above all when shared: only the same-run
ratios mean much, absolute rates are what this machine gave at that moment.

Sections (``docs/design.md``):

``single``
    steps/s of one ``gym.make("QuadSMC-v0")`` against ``gym.make("Pendulum-v1")``, the same
    loop (``experiments._bench.single``: actions drawn before the timed loop, reset on termination or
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
    it is and with one busy process per core (interleaved pairs of fresh interpreters, judged
    by the median of the pairs' ratios).
``profile``
    where a vector env step and a residual vector env step go (kernel, observation, reward,
    autoreset, info, expert, Python).
``scenarios``
    ``paper-abrupt`` single and vector env rates against the package before composable
    disturbance terms (a git commit, in fresh interpreters), disturbances of 8 terms per axis
    against ``paper-abrupt``, and the Python-callable slow path.
``training``
    training wall time of the fast residual PPO recipe to RMSE 0.050 and 0.041 on
    ``paper-abrupt`` (one seed; ``python -m experiments.time_to_target`` runs five).

To add a section: write ``def bench_x(args) -> list[Row]`` in a module of
``experiments/_bench/`` and add it to ``BENCHMARKS`` there; the table, ratios, machine header
and the smoke test (``tests/test_bench.py``) come for free.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import time
from collections.abc import Sequence
from typing import Any

from ._bench import BENCHMARKS, BenchArgs, Row
from ._bench.expert import bench_controllers, expert_factory, run_expert
from ._bench.machine import machine_info, machine_state
from ._provenance import (
    command_line,
    provenance,
    provenance_markdown,
    resolve_out,
    run_cli,
    write_text_atomic,
)

__all__ = ["BENCHMARKS", "BenchArgs", "Row", "main", "section_table", "render_report",
           "bench_controllers", "expert_factory", "run_expert"]

MODULE = "experiments.bench"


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
    return run_cli(BenchArgs, _study, args)


def _study(args: BenchArgs) -> dict[str, list[Row]]:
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
    write_text_atomic(resolve_out(args.output),
                      render_report(results, machine_info(), prov, args, before, after, wall))
    return results


if __name__ == "__main__":
    main()
