r"""Domain randomisation of the plant: relative, uniform perturbations of a parameter set.

``randomize={"mass": 0.1, "inertia": 0.2, "drag": 0.5}`` (an env / simulator keyword) draws, at
every reset and from the env's ``np_random`` only, a plant

.. math::

    M = \bar M (1 + \delta_M), \quad I_{jj} = \bar I_{jj} (1 + \delta_{I,j}), \quad
    K_{fd,j} = \bar K_{fd,j} (1 + \delta_{d,j}), \quad K_{fa,j} = \bar K_{fa,j} (1 + \delta_{a,j}),

each ``delta ~ U(-w, w)`` independently with ``w`` the field's relative half-width (one draw for
the mass, three for the inertias, six for the drags: ``"drag"`` covers both the translational
``K_fd`` and the rotational ``K_fa`` of eq. (1)).  Half-widths are in ``[0, 1)`` so every
parameter stays positive.  Only the plant changes: controllers keep their nominal model
(model mismatch), and the action map, input bounds and rotor limits are those of the nominal
parameters (the actuators are the same).  Keys with width 0 draw nothing, so ``randomize=None``
or all zeros leaves the generator's stream -- and every episode -- exactly as without it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from ._validate import real
from .params import QuadParams

__all__ = ["RANDOMIZABLE", "check_randomize", "sample_params"]

RANDOMIZABLE = ("mass", "inertia", "drag")
"""Keys of ``randomize``, in the order they are drawn."""


def check_randomize(randomize: Mapping[str, float] | None) -> dict[str, float]:
    """Validated ``{key: half_width}`` with only non-zero widths (``{}`` for ``None``)."""
    if randomize is None:
        return {}
    if not isinstance(randomize, Mapping):
        raise ValueError(f"randomize must be None or a mapping of {RANDOMIZABLE} to relative "
                         f"half-widths, got {randomize!r}")
    out: dict[str, float] = {}
    for key, value in randomize.items():
        if not isinstance(key, str) or key not in RANDOMIZABLE:
            raise ValueError(f"randomize keys must be in {RANDOMIZABLE}, got {key!r}")
        w = real(f"randomize[{key!r}] (relative half-width)", value, low=0.0, high=1.0,
                 high_open=True)
        if w > 0.0:
            out[key] = w
    return {k: out[k] for k in RANDOMIZABLE if k in out}


def sample_params(nominal: QuadParams, randomize: Mapping[str, float],
                  rng: np.random.Generator) -> QuadParams:
    """A plant drawn around ``nominal`` (module doc); ``randomize`` from :func:`check_randomize`."""
    if not randomize:
        return nominal
    changes: dict[str, object] = {}
    if "mass" in randomize:
        changes["mass"] = nominal.mass * (1.0 + rng.uniform(-1.0, 1.0) * randomize["mass"])
    if "inertia" in randomize:
        f = 1.0 + rng.uniform(-1.0, 1.0, 3) * randomize["inertia"]
        changes["inertia"] = tuple(np.asarray(nominal.inertia) * f)
    if "drag" in randomize:
        f = 1.0 + rng.uniform(-1.0, 1.0, 6) * randomize["drag"]
        changes["k_fd"] = tuple(np.asarray(nominal.k_fd) * f[:3])
        changes["k_fa"] = tuple(np.asarray(nominal.k_fa) * f[3:])
    return dataclasses.replace(nominal, **changes)
