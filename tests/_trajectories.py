"""Trajectories of every named scenario, for the bit-identity fixture of ``test_terms.py``.

``PYTHONPATH=. python tests/_trajectories.py OUT.npz`` writes them (the fixture
``tests/data/scenario_trajectories.npz``: written by the lane kernel with the branch-free
cosine, ``docs/derivation.md``; rewrite it only where a change of the arithmetic is meant);
:func:`record` uses only the public API.
"""

from __future__ import annotations

import hashlib
import sys

import numpy as np

STEPS = 300
SEEDS = (0, 1, 2)


def record(name: str) -> dict[str, np.ndarray]:
    """States and kernel output rows of 3 envs of ``name`` over ``STEPS`` steps of small random
    actions (seeded), and the reference and the drawn disturbance on a time grid."""
    from quadsmc_gym.scenarios import get_scenario
    from quadsmc_gym.simulator import Simulator

    sc = get_scenario(name)
    sim = Simulator(sc, len(SEEDS), saturate=(name != "paper-nominal"))
    outs = [sim.reset([np.random.default_rng(s) for s in SEEDS])]
    zs = [sim.z.copy()]
    rng = np.random.default_rng(123)
    for _ in range(STEPS):
        outs.append(sim.step(0.05 * rng.normal(size=(len(SEEDS), 6))))
        zs.append(sim.z.copy())
    t = np.linspace(0.0, 20.0, 2001)
    return {"z": np.array(zs), "out": np.array(outs),
            "ref": np.stack(sc.reference.evaluate(t)),
            "dist": sc.disturbance.sample(np.random.default_rng(7)).evaluate(t)}


def digest(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of the arrays' bytes, zeros of either sign counted as +0 (a reference rate of
    ``-0.0`` is the same number as ``0.0``)."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        h.update(key.encode())
        h.update((np.ascontiguousarray(arrays[key], dtype=np.float64) + 0.0).tobytes())
    return h.hexdigest()


if __name__ == "__main__":
    from quadsmc_gym.scenarios import scenario_names

    data = {}
    for name in scenario_names():
        rec = record(name)
        data[f"{name}/sha256"] = np.array(digest(rec))
        if name in ("paper-nominal", "paper-abrupt"):
            data[f"{name}/z"] = rec["z"][:, 0]
    np.savez_compressed(sys.argv[1], **data)
