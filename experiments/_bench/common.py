"""What every benchmark section shares: the arguments, the measured rows, the targets and
the timing loop of repeated calls."""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)

from .._provenance import check_choice, check_integers, check_subset, repo_root

ROOT = repo_root()
"""Repository root: the working folder of the fresh interpreters the benchmarks start."""

EXPERT_TARGET_S = 10.0
"""Target: 1,000 batched expert episodes of ``paper-abrupt`` within this wall time [s]."""
VECTOR_TARGET = 1_000_000.0
"""Target: native vector env env-steps/s at ``N = 4096``."""
VECTOR_TARGET_RATIO = 20.0
"""Target: native vector env over ``sync`` at the same ``N``."""
COLDSTART_TARGET_S = 2.0
"""Target: warm-cache cold start (fresh interpreter) [s]."""


@dataclass
class BenchArgs:
    """Arguments of ``python -m experiments.bench``."""

    sections: tuple[str, ...] = ("single", "layers", "vector", "expert", "coldstart",
                                 "accuracy", "sb3", "steady", "residual", "load", "profile",
                                 "scenarios", "training")
    """Benchmark sections to run, in order (keys of :data:`BENCHMARKS`)."""
    steps: int = 20_000
    """single/layers: timed env steps per repeat (per row)."""
    repeats: int = 7
    """single/layers: timed repeats per row; the median is reported (min and max alongside)."""
    warmup: int = 2_000
    """single/layers/scenarios: untimed steps before the first repeat (JIT cache load,
    allocator)."""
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
    load_steps: int = 600
    """load: timed vector steps per fresh interpreter (after ``steady_warmup`` untimed ones);
    longer than ``steady_steps``: under load a step's time is heavy-tailed."""
    load_repeats: int = 8
    """load: interleaved pairs of fresh interpreters (threaded, one thread) per load; the
    spinning-thread variant runs in the first ``vector_repeats`` of them."""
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
    reference_commit: str = "73ed600"
    """scenarios: the git commit whose ``quadsmc_gym`` is the package before composable
    disturbance terms; ``paper-abrupt`` is timed with it and with this code in the same run
    (empty: no comparison)."""
    scenario_size: int = 4096
    """scenarios: ``N`` of the vector env and of the kernel alone."""
    scenario_steps: int = 20_000
    """scenarios: timed single-env steps per repeat (compiled disturbances and references)."""
    scenario_slow_steps: int = 2_000
    """scenarios: timed single-env steps per repeat with a Python callable (the slow path)."""
    scenario_vector_steps: int = 200
    """scenarios: timed vector steps per repeat at ``N = scenario_size`` (one kernel thread in
    the comparison with ``reference_commit``)."""
    scenario_vector_warmup: int = 50
    """scenarios: untimed vector steps first, so that autoresets are in steady state."""
    scenario_kernel_calls: int = 25
    """scenarios: timed calls of the compiled kernel alone per repeat (``N = scenario_size``
    rows each)."""
    scenario_repeats: int = 7
    """scenarios: timed repeats per row, interleaved (against ``reference_commit``: one fresh
    interpreter per version and repeat), median reported."""
    training_recipe: str = "ppo-fast"
    """training: the residual PPO recipe (``experiments/hyperparams/<name>.yml`` or a path)."""
    training_budget_s: float = 30.0
    """training: training wall time of the run [s] (evaluations excluded)."""
    training_eval_s: float = 5.0
    """training: training wall time between evaluations [s]."""
    output: str = "results/bench.md"
    """Markdown report (a relative path is relative to the working directory)."""
    quiet: bool = False
    """Print nothing but errors (no progress lines, no list of the files written)."""

    def __post_init__(self) -> None:
        from . import BENCHMARKS
        from .expert import bench_controllers

        check_choice(self, "expert_controller", bench_controllers())
        check_subset(self, "sections", BENCHMARKS)
        check_integers(self, 1, "steps", "repeats", "vector_env_steps", "sync_env_steps",
                       "vector_min_steps", "sync_min_steps", "vector_repeats", "expert_episodes",
                       "expert_repeats", "coldstart_repeats", "sb3_timesteps", "sb3_n_steps",
                       "sb3_envs", "sb3_repeats", "steady_steps", "steady_env_steps",
                       "load_size", "load_steps", "load_repeats", "scenario_size",
                       "scenario_steps", "scenario_slow_steps",
                       "scenario_vector_steps", "scenario_kernel_calls", "scenario_repeats")
        for name in ("training_budget_s", "training_eval_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"BenchArgs.{name} must be in (0, inf) seconds, got {v!r}")
        check_integers(self, 0, "warmup", "cold_repeats", "steady_warmup",
                       "scenario_vector_warmup")
        c = self.reference_commit
        if not isinstance(c, str) or c.startswith("-") or any(ch.isspace() for ch in c):
            raise ValueError("BenchArgs.reference_commit must be a git revision (a commit hash "
                             f"or name, no whitespace, not starting with '-') or empty, got {c!r}")
        for name in ("steady_sizes", "residual_sizes"):
            if not getattr(self, name) or min(getattr(self, name)) < 1:
                raise ValueError(f"BenchArgs.{name} must be integers >= 1, got "
                                 f"{list(getattr(self, name))}")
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
