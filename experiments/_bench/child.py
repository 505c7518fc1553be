"""Measurements in a fresh interpreter (the threading variants of ``vector`` and ``expert``, the
threaded rows of ``steady``, ``load``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

from .common import ROOT


def _child(spec: dict[str, Any], env: dict[str, str], timeout: float = 600.0) -> list[float]:
    """Run :func:`_child_main` on ``spec`` in a fresh interpreter with ``env`` added to the
    environment; return its list of measurements."""
    code = (f"import json; from experiments._bench.child import _child_main; "
            f"print(json.dumps(_child_main({spec!r})))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **env},
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess {spec} failed:\n{proc.stderr[-2000:]}")
    return [float(v) for v in json.loads(proc.stdout.strip().splitlines()[-1])]


def _child_main(spec: dict[str, Any]) -> list[float]:
    """The measurement a fresh interpreter makes for :func:`_child`."""
    from .expert import expert_factory, run_expert
    from .vector import _kernel_rates, _native_rates

    what = spec["what"]
    if what == "kernel":
        return _kernel_rates(spec["n"], spec["scenario"], spec["calls"], spec["repeats"],
                             spec["seed"], spec["threaded"])
    if what == "steady":
        from .steady import _steady_rates

        kwargs = {} if spec.get("info_keys") is None else {"info_keys": tuple(spec["info_keys"])}
        scenario = spec["scenario"]
        if spec.get("disturbance"):  # one of the scenarios section's on paper-abrupt
            from quadsmc_gym.scenarios import get_scenario

            from .scenarios import benchmark_disturbances

            d = benchmark_disturbances()[spec["disturbance"]][0]
            scenario = get_scenario(scenario).replace(name=d.name, disturbance=d)
        threads: list[float] = []
        rates, ended = _steady_rates(spec["n"], scenario, spec["steps"],
                                     spec["warmup"], spec["repeats"], spec["seed"],
                                     threads=threads, **kwargs)
        if spec.get("threads"):  # the rates, then the fraction of steps on one thread
            return rates + threads
        return rates + [float(e) for e in ended] if spec.get("ended") else rates
    if what == "native":
        return _native_rates(spec["n"], spec["scenario"], spec["steps"], spec["repeats"],
                             spec["seed"])
    if what == "expert":
        fac = expert_factory(spec.get("controller", "expert-tanh"))
        run_expert(fac, spec["scenario"], 2, duration=0.1)  # JIT cache load
        return [run_expert(fac, spec["scenario"], spec["episodes"])[0]
                for _ in range(spec["repeats"])]
    raise ValueError(f"unknown child measurement {what!r}")
