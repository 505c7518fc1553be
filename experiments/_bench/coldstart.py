"""Section ``coldstart``: import + ``gym.make`` + ``reset`` + first ``step`` in a fresh interpreter."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from .common import COLDSTART_TARGET_S, ROOT, BenchArgs, Row, measured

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
