"""Named scenarios: model, reference, disturbance, initial state, duration and rates.

``paper-nominal`` and ``paper-abrupt`` are the paper's Section 5.1 and 5.2 (docs/design.md).  The others are held-out variations for generalisation experiments; none is used for
training by default.  :func:`get_scenario` raises ``ValueError`` listing the valid names.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import disturbances as dist
from . import references as refs
from ._layout import N_STATE
from ._validate import real, real_array
from .params import QuadParams, get_preset

__all__ = ["Scenario", "get_scenario", "register_scenario", "scenario_names", "check_rates",
           "whole_steps"]


def check_rates(sim_dt: float, control_dt: float) -> int:
    """Validate the two rates; return the number of RK4 substeps per control step."""
    sim_dt = real("sim_dt", sim_dt, low=0.0, low_open=True, unit="seconds")
    control_dt = real("control_dt", control_dt, low=0.0, low_open=True, unit="seconds")
    n = round(control_dt / sim_dt)
    if n < 1 or abs(n * sim_dt - control_dt) > 1e-9 * control_dt:
        raise ValueError(
            f"control_dt must be a positive integer multiple of sim_dt, got control_dt="
            f"{control_dt!r}, sim_dt={sim_dt!r}"
        )
    return n


def whole_steps(duration: float, control_dt: float) -> int:
    """``duration / control_dt`` as an int, or ``ValueError`` if ``duration`` is not a whole
    number of control steps (relative tolerance ``1e-9`` for float noise such as
    ``20.0 / 0.01``)."""
    steps = duration / control_dt
    n = round(steps)
    if n < 1 or abs(steps - n) > 1e-9 * max(1.0, steps):
        raise ValueError(
            f"duration must be a whole number (>= 1) of control steps, got duration="
            f"{duration!r} s with control_dt={control_dt!r} s ({steps:.6g} steps)"
        )
    return int(n)


@dataclass(frozen=True)
class Scenario:
    """Everything that defines an episode except the agent.

    Attributes
    ----------
    name : str
    params : QuadParams
        The plant.
    reference : Reference
        Or a callable ``f(t) -> (q_d, q_d', q_d'')`` (the slow path).
    disturbance : Term, Disturbance, random family or callable
        A sum of terms (:mod:`quadsmc_gym.disturbances`), anything with ``sample(rng)``
        returning one, or a callable ``f(t)`` / ``f(t, state)`` -> 6 values (the slow path).
    initial_state : tuple of 12 floats
        ``z(0)`` in the paper's order (eq. (5)).
    initial_noise : float
        Standard deviation of a Gaussian perturbation of ``z(0)`` drawn at reset from the
        env's ``np_random`` (0: deterministic start, as in the paper).
    duration : float
        Episode length [s] (the paper gives none; 20 s): a whole number of control steps
        (``duration / control_dt`` within a relative ``1e-9``; else ``ValueError``).
    sim_dt, control_dt : float
        RK4 step and zero-order-hold interval [s]; ``control_dt`` a multiple of ``sim_dt``.
    """

    name: str
    params: QuadParams
    reference: refs.Reference
    disturbance: Any
    initial_state: tuple[float, ...]
    initial_noise: float = 0.0
    duration: float = 20.0
    sim_dt: float = 1e-3
    control_dt: float = 1e-2
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str):
            raise ValueError(f"Scenario.name must be a str, got {self.name!r}")
        set_(self, "params", get_preset(self.params))
        z0 = real_array("Scenario.initial_state", self.initial_state, (N_STATE,))
        set_(self, "initial_state", tuple(float(v) for v in z0))
        set_(self, "initial_noise", real("Scenario.initial_noise", self.initial_noise, low=0.0))
        set_(self, "duration", real("Scenario.duration", self.duration, low=0.0, low_open=True,
                                    unit="seconds"))
        for name in ("sim_dt", "control_dt"):
            set_(self, name, real(f"Scenario.{name}", getattr(self, name), low=0.0,
                                  low_open=True, unit="seconds"))
        check_rates(self.sim_dt, self.control_dt)
        whole_steps(self.duration, self.control_dt)
        for name, check in (("disturbance", dist.as_disturbance), ("reference", refs.as_reference)):
            try:
                object.__setattr__(self, name, check(getattr(self, name)))
            except ValueError as exc:
                raise ValueError(f"Scenario.{name}: {exc}") from None

    @property
    def n_substeps(self) -> int:
        return check_rates(self.sim_dt, self.control_dt)

    @property
    def max_steps(self) -> int:
        """Control steps in one episode: ``duration / control_dt`` (a whole number, checked on
        construction)."""
        return whole_steps(self.duration, self.control_dt)

    def replace(self, **changes) -> Scenario:
        return dataclasses.replace(self, **changes)

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        z0 = np.array(self.initial_state)
        if self.initial_noise > 0:
            z0 = z0 + rng.normal(0.0, self.initial_noise, size=N_STATE)
        return z0


_Z0_NOMINAL = (0.1,) * 12
_Z0_ABRUPT = (0.5, 0.1) * 6

_REGISTRY: dict[str, Callable[[], Scenario]] = {}


def register_scenario(name: str, factory: Callable[[], Scenario]) -> None:
    """Register ``factory`` (no arguments, returns a :class:`Scenario`) under ``name``."""
    _REGISTRY[name] = factory


def scenario_names() -> list[str]:
    return sorted(_REGISTRY)


def get_scenario(name: str | Scenario, **overrides) -> Scenario:
    """A registered scenario by name (or a :class:`Scenario` passed through), with field
    overrides such as ``sim_dt=...``."""
    if isinstance(name, Scenario):
        sc = name
    else:
        try:
            sc = _REGISTRY[name]()
        except (KeyError, TypeError):
            raise ValueError(
                f"scenario must be a Scenario or one of {scenario_names()}, got {name!r}"
            ) from None
    return sc.replace(**overrides) if overrides else sc


def _paper(name: str, disturbance, z0, description: str, **kw) -> Scenario:
    return Scenario(name=name, params=kw.pop("params", "paper"), reference=refs.paper(),
                    disturbance=disturbance, initial_state=z0, description=description, **kw)


register_scenario("paper-nominal", lambda: _paper(
    "paper-nominal", dist.paper_nominal(), _Z0_NOMINAL,
    "Section 5.1: Delta_i = 1 - 0.1 sin 2t, z(0) = 0.1, Table 2 parameters"))
register_scenario("paper-abrupt", lambda: _paper(
    "paper-abrupt", dist.paper_abrupt(), _Z0_ABRUPT,
    "Section 5.2: nominal, 2.5 sin 2t on [10, 15), z(0) = [0.5, 0.1] x 6, Table 2 parameters"))
register_scenario("paper-abrupt-reference", lambda: _paper(
    "paper-abrupt-reference", dist.paper_abrupt(), _Z0_ABRUPT,
    "paper-abrupt on the consistent 'reference' vehicle parameters", params="reference"))
# ---- held-out scenarios (not used for training by default) ----------------------------------
register_scenario("heldout-random-sinusoid", lambda: _paper(
    "heldout-random-sinusoid", dist.RandomSinusoid(offset=0.5), _Z0_ABRUPT,
    "paper reference; per-axis sinusoid, amplitude U(0.5, 2), omega U(0.5, 4), random phase"))
register_scenario("heldout-random-step", lambda: _paper(
    "heldout-random-step", dist.RandomStep(), _Z0_ABRUPT,
    "paper reference; nominal plus a step of +-U(0.5, 2) per axis at t ~ U(5, 15)"))
register_scenario("heldout-impulse", lambda: _paper(
    "heldout-impulse", dist.impulse(magnitude=8.0, t_on=10.0, width=0.2, base=dist._PAPER_BASE),
    _Z0_ABRUPT, "paper reference; nominal plus an 8 m/s^2 (rad/s^2) pulse on [10, 10.2)"))
register_scenario("heldout-gust", lambda: _paper(
    "heldout-gust", dist.gust(2.5, t_on=10.0, duration=math.pi, base=dist._PAPER_BASE),
    _Z0_ABRUPT, "paper reference; nominal plus a 1-cosine gust 1.25 (1 - cos 2(t - 10)) on "
    "[10, 10 + pi) (peak 2.5), exact (same frequency as the nominal sine)"))
register_scenario("hover-nominal", lambda: Scenario(
    name="hover-nominal", params="paper", reference=refs.hover((0.0, 0.0, 1.0)),
    disturbance=dist.paper_nominal(), initial_state=(0.0,) * 12, initial_noise=0.05,
    description="hold (0, 0, 1) level under the nominal disturbance, noisy start"))
register_scenario("circle-abrupt", lambda: Scenario(
    name="circle-abrupt", params="paper", reference=refs.circle((0.0, 0.0, 1.0), 1.0, 0.5),
    disturbance=dist.paper_abrupt(), initial_state=(1.0, 0.0, 0.0, 0.5, 1.0) + (0.0,) * 7,
    description="circle r = 1 m at 0.5 rad/s, paper abrupt disturbance"))
register_scenario("figure8-nominal", lambda: Scenario(
    name="figure8-nominal", params="paper", reference=refs.figure8((0.0, 0.0, 1.0), 1.0, 0.5),
    disturbance=dist.paper_nominal(), initial_state=(0.0, 0.5, 0.0, 0.25, 1.0) + (0.0,) * 7,
    description="figure-8, half-width 1 m at 0.5 rad/s, nominal disturbance"))
register_scenario("helix-step", lambda: Scenario(
    name="helix-step", params="paper", reference=refs.helix((0.0, 0.0, 0.5), 1.0, 0.5, 0.05),
    disturbance=dist.step(1.5, t_on=8.0, base=dist._PAPER_BASE),
    initial_state=(1.0, 0.0, 0.0, 0.5, 0.5, 0.05) + (0.0,) * 6,
    description="climbing helix, nominal disturbance plus a 1.5 step at t = 8 s"))
