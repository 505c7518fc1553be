"""The benchmark sections of ``python -m experiments.bench``, one module per section group.

Every section is a function ``f(args: BenchArgs) -> list[Row]`` registered in
:data:`BENCHMARKS` (name -> function); the script runs the selected ones and writes the
report.  To add a section: write the function in a module here and add one line below.
"""

from __future__ import annotations

from collections.abc import Callable

from .accuracy import bench_accuracy
from .coldstart import bench_coldstart
from .common import BenchArgs, Row, measured
from .expert import bench_expert
from .sb3 import bench_sb3
from .scenarios import bench_scenarios
from .single import bench_layers, bench_single
from .steady import bench_load, bench_profile, bench_residual, bench_steady
from .training import bench_training
from .vector import bench_vector

__all__ = ["BENCHMARKS", "BenchArgs", "Row", "measured"]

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
    "scenarios": bench_scenarios,
    "training": bench_training,
}
"""Section name -> benchmark function (run in the order of ``BenchArgs.sections``)."""
