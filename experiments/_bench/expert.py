"""Section ``expert``: batched closed-loop episodes of a registered controller, profiled."""

from __future__ import annotations

import cProfile
import pstats
import time
from pathlib import Path

from .child import _child
from .common import EXPERT_TARGET_S, BenchArgs, Row, measured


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
