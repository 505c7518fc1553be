"""Named scenarios: plant, nominal model, reference, disturbance, initial state, duration,
rates and sensor noise.

``paper-nominal`` and ``paper-abrupt`` are the paper's Section 5.1 and 5.2 (docs/design.md).
The others are held-out variations for generalisation experiments; none is used for training
by default.  The ``paper-abrupt-*`` mismatch scenarios (``paper-abrupt-mass+15``, ...) run
the plant with changed parameters while controllers, the action map and the residual env's
expert keep the nominal model (:attr:`Scenario.model_params`).  Every named scenario uses the
model forms of eq. (1) as printed (``QuadParams.friction == "printed"``, ``rotor_spin ==
"printed"``; docs/derivation.md, "Two printed terms that are not physical").

:func:`get_scenario` accepts a registered name, a :class:`Scenario`, a mapping
(:meth:`Scenario.from_dict`) or the path of a YAML / JSON scenario file
(:func:`load_scenario`), and raises ``ValueError`` listing the valid names.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import disturbances as dist
from . import references as refs
from ._layout import N_STATE
from ._validate import integer, real, real_array, reals
from .params import PRESETS, QuadParams, get_preset
from .randomization import check_randomize

__all__ = ["Scenario", "SensorNoise", "ScenarioFileError", "get_scenario", "register_scenario",
           "scenario_names", "check_rates", "whole_steps", "load_scenario", "save_scenario",
           "mismatch", "is_random", "mixture"]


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
class SensorNoise:
    """Standard deviations of Gaussian noise on the measured state, per sensor and axis.

    The measurement is ``z_m = z + n``, ``n`` drawn per control step from the env's
    ``np_random`` (the runner: from each episode's generator); the observation's ``E``,
    ``E'``, integral and attitude are all computed from ``z_m``, so they stay consistent.

    Attributes
    ----------
    position : 3 floats (or one for all)  [m], on ``x, y, z``
    velocity : 3 floats                   [m/s], on ``x', y', z'``
    attitude : 3 floats                   [rad], on ``phi, theta, psi``
    rate : 3 floats                       [rad/s], on ``phi', theta', psi'``
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "attitude", "rate"):
            object.__setattr__(self, name, reals(f"SensorNoise.{name}", getattr(self, name), 3,
                                                 low=0.0))

    @property
    def active(self) -> bool:
        """Any standard deviation above zero."""
        return any(v > 0.0 for v in self.std())

    def std(self) -> np.ndarray:
        """The 12 standard deviations in the state's order (``x, x', y, y', ...``)."""
        out = np.empty(N_STATE)
        out[0:6:2] = self.position
        out[1:6:2] = self.velocity
        out[6::2] = self.attitude
        out[7::2] = self.rate
        return out

    def measure(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``z + std * N(0, 1)`` for a state ``z`` ``(..., 12)``: one draw of ``z.shape``
        from ``rng``."""
        return z + self.std() * rng.standard_normal(np.shape(z))

    def to_dict(self) -> dict[str, list[float]]:
        return {k: list(getattr(self, k)) for k in ("position", "velocity", "attitude", "rate")}


def _sensor_noise(value) -> SensorNoise:
    if value is None:
        return SensorNoise()
    if isinstance(value, SensorNoise):
        return value
    if isinstance(value, Mapping):
        allowed = ["position", "velocity", "attitude", "rate"]
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            raise ValueError(f"Scenario.sensor_noise has unknown field(s) {unknown}; allowed: "
                             f"{allowed}")
        return SensorNoise(**dict(value))
    raise ValueError("Scenario.sensor_noise must be a SensorNoise, a mapping of its fields "
                     f"(position, velocity, attitude, rate) or None, got {value!r}")


@dataclass(frozen=True)
class Scenario:
    """Everything that defines an episode except the agent.

    Attributes
    ----------
    name : str
    params : QuadParams or preset name
        The plant (what the simulator integrates).
    model_params : QuadParams, preset name or None
        The nominal model: what controllers (``run_closed_loop``'s factories, the residual
        env's expert), the action map, the input bounds and the rotor-speed limits use.
        ``None`` (default, and what a model equal to the plant is stored as): the plant
        itself, so ``replace(params=...)`` changes both.  A different value is a model
        mismatch; :attr:`model` is the model in either case.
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
    sensor_noise : SensorNoise, mapping or None
        Noise on the measured state (:class:`SensorNoise`); ``None``: exact measurement.
    randomize : mapping, optional
        A plant drawn per episode around :attr:`params` from the env's ``np_random``: relative
        half-widths of uniform perturbations ``{"mass": w, "inertia": w, "drag": w}``, each
        in ``[0, 1)`` (:mod:`quadsmc_gym.randomization`).  The nominal model
        (:attr:`model`) stays fixed, so every episode is a model mismatch.  The env's
        ``randomize`` argument adds to it (its keys win).  Stored as ``(key, width)`` pairs
        in the order of :data:`~quadsmc_gym.randomization.RANDOMIZABLE`; ``dict(sc.randomize)``
        is the mapping.
    initial_spread : float or 12 floats
        Half-widths of a uniform perturbation of ``z(0)``, per state in the paper's order
        (``x, x', y, y', ...``), drawn at reset from the env's ``np_random`` after the
        ``initial_noise`` draw (0: none).
    input_delay : int
        0 or 1 control steps of input delay (the env's ``input_delay``, which overrides it
        when given).
    components : tuple of Scenario
        A mixture (:func:`mixture`): every episode first draws one component (with
        probabilities :attr:`weights`, from the env's ``np_random``) and then runs it -- its
        plant and ``randomize``, reference, disturbance, initial state and input delay.  The
        components share the mixture's rates, duration and nominal model (checked), and have
        no sensor noise and no components of their own.  The mixture's own ``reference``,
        ``disturbance`` and ``initial_state`` are those of its first component.
    weights : tuple of float
        The components' probabilities (normalised; default equal).
    description : str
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
    model_params: QuadParams | None = None
    sensor_noise: SensorNoise | None = None
    randomize: Any = ()
    initial_spread: Any = 0.0
    input_delay: int = 0
    components: tuple[Scenario, ...] = ()
    weights: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str):
            raise ValueError(f"Scenario.name must be a str, got {self.name!r}")
        try:
            set_(self, "params", get_preset(self.params))
            model = None if self.model_params is None else get_preset(self.model_params)
            # stored as None when it is the plant, so replace(params=...) moves both
            set_(self, "model_params", None if model == self.params else model)
        except ValueError as exc:
            raise ValueError(f"Scenario.params / model_params: {exc}") from None
        set_(self, "sensor_noise", _sensor_noise(self.sensor_noise))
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
        width = self.randomize
        if width is None or (isinstance(width, (tuple, list)) and not width):
            width = {}
        elif isinstance(width, (tuple, list)):
            try:
                width = dict(width)
            except (TypeError, ValueError):
                raise ValueError("Scenario.randomize must be a mapping of "
                                 "('mass', 'inertia', 'drag') to relative half-widths in [0, 1), "
                                 f"got {self.randomize!r}") from None
        try:
            set_(self, "randomize", tuple(check_randomize(width).items()))
        except ValueError as exc:
            raise ValueError(f"Scenario.randomize: {exc}") from None
        spread = real_array("Scenario.initial_spread (half-widths of z(0))", self.initial_spread,
                            (N_STATE,), scalar=True, low=0.0)
        set_(self, "initial_spread", tuple(float(v) for v in spread))
        set_(self, "input_delay", integer("Scenario.input_delay (control steps)",
                                          self.input_delay, low=0, high=1))
        _check_components(self)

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

    @property
    def model(self) -> QuadParams:
        """The nominal model: :attr:`model_params`, or the plant if that is ``None``."""
        return self.params if self.model_params is None else self.model_params

    @property
    def mismatched(self) -> bool:
        """The plant differs from the nominal model."""
        return self.model_params is not None

    @property
    def random(self) -> bool:
        """Episodes differ with the seed (see :func:`is_random`)."""
        return is_random(self)

    @property
    def is_mixture(self) -> bool:
        """Every episode draws one of :attr:`components` (:func:`mixture`)."""
        return bool(self.components)

    @property
    def random_start(self) -> bool:
        """``z(0)`` is drawn (``initial_noise`` or ``initial_spread`` above zero)."""
        return self.initial_noise > 0 or any(v > 0 for v in self.initial_spread)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (str, numbers, lists, dicts) that :meth:`from_dict` reads back into an
        equal scenario (YAML / JSON via :func:`save_scenario`).  A Python callable disturbance
        or reference, or a random family other than the package's, raises ``ValueError``."""
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["params"] = _params_to_data(self.params)
        if self.mismatched:
            out["model_params"] = _params_to_data(self.model)
        out["reference"] = _reference_to_data(self.reference)
        out["disturbance"] = _disturbance_to_data(self.disturbance)
        out["initial_state"] = list(self.initial_state)
        out["initial_noise"] = self.initial_noise
        out["duration"] = self.duration
        out["sim_dt"] = self.sim_dt
        out["control_dt"] = self.control_dt
        if self.sensor_noise.active:
            out["sensor_noise"] = self.sensor_noise.to_dict()
        if self.randomize:
            out["randomize"] = dict(self.randomize)
        if any(self.initial_spread):
            out["initial_spread"] = list(self.initial_spread)
        if self.input_delay:
            out["input_delay"] = self.input_delay
        if self.components:
            out["components"] = [c.to_dict() for c in self.components]
            out["weights"] = list(self.weights)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, name: str | None = None) -> Scenario:
        """A scenario from plain data (the keys of :meth:`to_dict`; see :func:`load_scenario`
        for the format).  ``base: <registered name>`` starts from that scenario and replaces
        the fields given.  Unknown keys and bad values raise ``ValueError`` naming the field."""
        return _from_dict(data, name)

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """``z(0)``: :attr:`initial_state`, plus ``N(0, initial_noise^2)`` (12 draws), plus
        ``U(-initial_spread, initial_spread)`` (12 draws), each drawn only when nonzero."""
        z0 = np.array(self.initial_state)
        if self.initial_noise > 0:
            z0 = z0 + rng.normal(0.0, self.initial_noise, size=N_STATE)
        if any(v > 0 for v in self.initial_spread):
            w = np.asarray(self.initial_spread)
            z0 = z0 + w * rng.uniform(-1.0, 1.0, size=N_STATE)
        return z0

    def draw_component(self, rng: np.random.Generator) -> tuple[int, Scenario]:
        """The component of one episode of a mixture (index and scenario, one draw from
        ``rng``); ``(0, self)`` for a scenario that is not a mixture (no draw)."""
        if not self.components:
            return 0, self
        c = int(rng.choice(len(self.components), p=np.asarray(self.weights)))
        return c, self.components[c]


def _check_components(sc: Scenario) -> None:
    """Validate and normalise a mixture's components and weights (in place, frozen)."""
    comps = sc.components
    if comps is None or (isinstance(comps, (tuple, list)) and not comps):
        if sc.weights not in ((), [], None):
            raise ValueError("Scenario.weights needs Scenario.components (a mixture)")
        object.__setattr__(sc, "components", ())
        object.__setattr__(sc, "weights", ())
        return
    if not isinstance(comps, (tuple, list)) or not all(isinstance(c, Scenario) for c in comps):
        raise ValueError(f"Scenario.components must be a sequence of Scenario, got {comps!r}")
    out = []
    for k, c in enumerate(comps):
        if c.components:
            raise ValueError(f"Scenario.components[{k}] ({c.name!r}) is itself a mixture; "
                             "flatten it")
        if c.sensor_noise.active:
            raise ValueError(f"Scenario.components[{k}] ({c.name!r}) has sensor noise, which a "
                             "mixture does not support")
        if isinstance(c.reference, refs.CallableReference):
            raise ValueError(f"Scenario.components[{k}] ({c.name!r}) has a callable reference, "
                             "which a mixture does not support")
        if c.model != sc.model:
            raise ValueError(f"Scenario.components[{k}] ({c.name!r}): every component must "
                             f"have the mixture's nominal model ({sc.model.name!r}), got "
                             f"{c.model.name!r}")
        # the mixture's rates and duration apply to every component
        if (c.sim_dt, c.control_dt, c.duration) != (sc.sim_dt, sc.control_dt, sc.duration):
            c = c.replace(sim_dt=sc.sim_dt, control_dt=sc.control_dt, duration=sc.duration)
        out.append(c)
    w = sc.weights
    if w in ((), [], None):
        w = [1.0] * len(out)
    w = real_array("Scenario.weights (component probabilities)", w, (len(out),), low=0.0)
    if not w.sum() > 0:
        raise ValueError(f"Scenario.weights must have a positive sum, got {list(w)}")
    object.__setattr__(sc, "components", tuple(out))
    object.__setattr__(sc, "weights", tuple(float(v) for v in w / w.sum()))


_Z0_NOMINAL = (0.1,) * 12
_Z0_ABRUPT = (0.5, 0.1) * 6

_REGISTRY: dict[str, Callable[[], Scenario]] = {}


def register_scenario(name: str, factory: Callable[[], Scenario] | Scenario) -> None:
    """Register a scenario under ``name``: a factory (no arguments, returns a
    :class:`Scenario`, called at every :func:`get_scenario`) or a :class:`Scenario` (its
    ``name`` is set to ``name``).  Registering a name again replaces it.

    Example (the ``paper-abrupt`` vehicle under a square-wave burst on the roll axis)::

        import gymnasium as gym
        import quadsmc_gym  # registers QuadSMC-v0
        from quadsmc_gym import disturbances as dist, references as refs
        from quadsmc_gym.scenarios import Scenario, register_scenario

        register_scenario("roll-burst", Scenario(
            name="roll-burst", params="paper", reference=refs.paper(),
            disturbance=dist.paper_nominal()
                + dist.square([0, 0, 0, 3.0, 0, 0], period=0.5).during(8.0, 10.0),
            initial_state=(0.5, 0.1) * 6, duration=12.0))
        env = gym.make("QuadSMC-v0", scenario="roll-burst")
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a scenario name must be a non-empty str, got {name!r}")
    if isinstance(factory, Scenario):
        sc = factory if factory.name == name else factory.replace(name=name)
        _REGISTRY[name] = lambda: sc
    elif callable(factory):
        _REGISTRY[name] = factory
    else:
        raise ValueError(f"register_scenario({name!r}, ...) needs a Scenario or a factory "
                         f"returning one, got {type(factory).__name__}")


def scenario_names() -> list[str]:
    return sorted(_REGISTRY)


_FILE_SUFFIXES = (".yaml", ".yml", ".json")


def get_scenario(name: str | os.PathLike | Scenario | Mapping, **overrides) -> Scenario:
    """A scenario with field overrides such as ``sim_dt=...``: ``name`` is a registered name,
    a :class:`Scenario` (passed through), a mapping (:meth:`Scenario.from_dict`) or the path
    of a ``.yaml`` / ``.yml`` / ``.json`` scenario file (:func:`load_scenario`)."""
    if isinstance(name, Scenario):
        sc = name
    elif isinstance(name, Mapping):
        sc = Scenario.from_dict(name)
    elif isinstance(name, os.PathLike) or (isinstance(name, str) and name not in _REGISTRY
                                           and name.lower().endswith(_FILE_SUFFIXES)):
        sc = load_scenario(name)
    else:
        try:
            sc = _REGISTRY[name]()
        except (KeyError, TypeError):
            raise ValueError(
                f"scenario must be a Scenario, a mapping, a scenario file ({', '.join(_FILE_SUFFIXES)}) "
                f"or one of {scenario_names()}, got {name!r}"
            ) from None
    return sc.replace(**overrides) if overrides else sc


def is_random(scenario: Scenario, *, randomize: Mapping[str, float] | None = None,
              obs_noise_std=0.0) -> bool:
    """Whether episodes of ``scenario`` differ with the seed: a random disturbance family or
    noise term, a drawn initial state (``initial_noise``, ``initial_spread``), sensor noise,
    a drawn plant (``Scenario.randomize``), a mixture of several components, or -- given as
    the env's arguments -- plant randomisation (``randomize`` with a nonzero width) or
    observation noise."""
    d = scenario.disturbance
    if isinstance(d, dist.CallableDisturbance):
        random_dist = False
    elif isinstance(d, (dist.Term, dist.Disturbance)):
        random_dist = dist.Disturbance(d.terms).random
    else:  # a family with sample(rng)
        random_dist = True
    noisy_obs = bool(np.any(np.asarray(obs_noise_std, dtype=float) > 0))
    randomized = bool(randomize) and any(float(v) > 0 for v in dict(randomize).values())
    if len(scenario.components) > 1 or any(is_random(c) for c in scenario.components):
        return True
    return (random_dist or scenario.random_start or scenario.sensor_noise.active
            or bool(scenario.randomize) or randomized or noisy_obs)


def mismatch(base: str | Scenario, *, mass: float = 0.0, inertia: float = 0.0,
             drag: float = 1.0, name: str | None = None) -> Scenario:
    """``base`` with its plant changed and its nominal model kept: mass ``M (1 + mass)``,
    inertias ``I (1 + inertia)``, drags ``K_fd``, ``K_fa`` times ``drag``.  ``name`` defaults
    to ``base``'s name with the changes appended (``paper-abrupt-mass+15``)."""
    sc = get_scenario(base)
    mass = real("mismatch mass (relative)", mass, low=-1.0, low_open=True)
    inertia = real("mismatch inertia (relative)", inertia, low=-1.0, low_open=True)
    drag = real("mismatch drag (factor)", drag, low=0.0)
    p = sc.model
    plant = dataclasses.replace(
        p, mass=p.mass * (1.0 + mass), inertia=tuple(np.asarray(p.inertia) * (1.0 + inertia)),
        k_fd=tuple(np.asarray(p.k_fd) * drag), k_fa=tuple(np.asarray(p.k_fa) * drag),
        name=f"{p.name}-mismatch")
    if name is None:
        parts = [f"mass{100 * mass:+.4g}" if mass else "",
                 f"inertia{100 * inertia:+.4g}" if inertia else "",
                 f"drag-x{drag:g}" if drag != 1.0 else ""]
        name = "-".join([sc.name] + [x for x in parts if x])
    changes = ", ".join(x for x in (f"mass {mass:+.0%}" if mass else "",
                                    f"inertia {inertia:+.0%}" if inertia else "",
                                    f"drag x{drag:g}" if drag != 1.0 else "") if x)
    return sc.replace(name=name, params=plant, model_params=p,
                      description=f"{sc.name} with the plant changed ({changes or 'none'}); "
                                  "controllers keep the nominal model")


# ---- plain data and files -------------------------------------------------------------------
class ScenarioFileError(ValueError):
    """A scenario file is missing, unreadable or holds a bad field; ``path`` is the file and
    the message always names it."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


_KEYS = ("base", "name", "description", "params", "model_params", "reference", "disturbance",
         "initial_state", "initial_noise", "duration", "sim_dt", "control_dt", "sensor_noise",
         "randomize", "initial_spread", "input_delay", "components", "weights")
_PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(QuadParams))


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _params_to_data(p: QuadParams):
    for key, preset in PRESETS.items():
        if p == preset:
            return key
    return {f: _plain(getattr(p, f)) for f in _PARAM_FIELDS}


def _params_from_data(field_name: str, data) -> QuadParams:
    if isinstance(data, (str, QuadParams)):
        return get_preset(data)
    if not isinstance(data, Mapping):
        raise ValueError(f"{field_name} must be a preset name {sorted(PRESETS)} or a mapping of "
                         f"QuadParams fields, got {data!r}")
    data = dict(data)
    base = get_preset(data.pop("preset", "paper"))
    unknown = sorted(set(data) - set(_PARAM_FIELDS))
    if unknown:
        raise ValueError(f"{field_name} has unknown field(s) {unknown}; allowed: "
                         f"{['preset', *_PARAM_FIELDS]}")
    for key in ("inertia", "k_fd", "k_fa", "rotor_speed_limits"):
        if isinstance(data.get(key), list):
            data[key] = tuple(data[key])
    return dataclasses.replace(base, **data)


_WINDOW_DEFAULTS = {"t_on": -math.inf, "t_off": math.inf, "outside_window": False}


def _disturbance_to_data(d):
    if isinstance(d, (dist.Term, dist.Disturbance)):
        out = []
        for spec in dist.Disturbance(d.terms).to_spec():
            out.append({k: _plain(v) for k, v in spec.items()
                        if not (k in _WINDOW_DEFAULTS and v == _WINDOW_DEFAULTS[k])})
        return out
    for family, cls in _FAMILIES.items():
        if type(d) is cls:
            return {"family": family, **{f.name: _plain(getattr(d, f.name))
                                         for f in dataclasses.fields(cls)}}
    raise ValueError(f"Scenario.disturbance: a {type(d).__name__} cannot be written as plain "
                     f"data (terms and the families {sorted(_FAMILIES)} can)")


def _disturbance_from_data(data):
    if isinstance(data, Mapping) and "family" in data:
        kw = dict(data)
        family = kw.pop("family")
        if family not in _FAMILIES:
            raise ValueError(f"disturbance family must be one of {sorted(_FAMILIES)}, got "
                             f"{family!r}")
        cls = _FAMILIES[family]
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(kw) - set(allowed))
        if unknown:
            raise ValueError(f"disturbance family {family!r}: unknown field(s) {unknown}; "
                             f"allowed: {allowed}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()})
    if isinstance(data, str):
        makers = {"zero": dist.zero, "paper-nominal": dist.paper_nominal,
                  "paper-abrupt": dist.paper_abrupt}
        if data not in makers:
            raise ValueError(f"a disturbance given by name must be one of {sorted(makers)}, got "
                             f"{data!r}")
        return makers[data]()
    if isinstance(data, list) and not data:
        return dist.zero()
    return dist.disturbance_from_spec(data)


def _reference_to_data(r):
    if isinstance(r, refs.CallableReference):
        raise ValueError("Scenario.reference: a Python callable cannot be written as plain data")
    if r.kind != "custom" and r.values:
        return {"kind": r.kind, "values": list(r.values)}
    out = []
    for term in r.terms:
        spec: dict[str, Any] = {"type": term.kind}
        for f in dataclasses.fields(term):
            spec[f.name] = _plain(getattr(term, f.name))
        out.append(spec)
    return out


def _reference_from_data(data):
    if isinstance(data, str):
        if data not in refs._KINDS:
            raise ValueError(f"a reference given by name must be one of {list(refs._KINDS)}, got "
                             f"{data!r}")
        return getattr(refs, data)()
    if isinstance(data, Mapping) and "kind" in data:
        unknown = sorted(set(data) - {"kind", "values"})
        if unknown:
            raise ValueError(f"reference: unknown field(s) {unknown}; allowed: ['kind', 'values']")
        return refs.Reference(data["kind"], data.get("values", ()))
    if isinstance(data, Mapping):
        data = [data]
    if not isinstance(data, list):
        raise ValueError("reference must be a name, {kind, values} or a list of term mappings "
                         f"with a 'type' in {sorted(refs.REF_TERM_TYPES)}, got {data!r}")
    terms = []
    for k, item in enumerate(data):
        if not isinstance(item, Mapping) or item.get("type") not in refs.REF_TERM_TYPES:
            raise ValueError(f"reference term {k} must be a mapping with a 'type' in "
                             f"{sorted(refs.REF_TERM_TYPES)}, got {item!r}")
        cls = refs.REF_TERM_TYPES[item["type"]]
        kw = {key: v for key, v in item.items() if key != "type"}
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(kw) - set(allowed))
        if unknown:
            raise ValueError(f"reference term {k} ({item['type']}): unknown field(s) {unknown}; "
                             f"allowed: {allowed}")
        try:
            terms.append(cls(**kw))
        except (ValueError, TypeError) as e:
            raise ValueError(f"reference term {k}: {e}") from None
    return refs.Reference(terms=terms)


def _from_dict(data, name: str | None) -> Scenario:
    if not isinstance(data, Mapping):
        raise ValueError(f"a scenario must be a mapping with keys from {list(_KEYS)}, got "
                         f"{type(data).__name__}")
    unknown = [k for k in data if k not in _KEYS]
    if unknown:
        raise ValueError(f"scenario has unknown key(s) {unknown}; allowed: {list(_KEYS)}")
    data = dict(data)
    base = data.pop("base", None)
    kw: dict[str, Any] = {}
    readers = {"params": _params_from_data, "model_params": _params_from_data,
               "reference": lambda f, v: _reference_from_data(v),
               "disturbance": lambda f, v: _disturbance_from_data(v),
               "components": lambda f, v: _components_from_data(v)}
    for key, value in data.items():
        try:
            if key in readers:
                value = readers[key](key, value)
            elif key in ("initial_state", "initial_spread", "weights") and isinstance(value, list):
                value = tuple(value)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"scenario field {key!r}: {exc}") from None
        kw[key] = value
    if name is not None and "name" not in kw:
        kw["name"] = name
    try:
        if base is not None:
            if base not in _REGISTRY:
                raise ValueError(f"scenario field 'base' must be one of {scenario_names()}, got "
                                 f"{base!r}")
            sc = _REGISTRY[base]()
            return sc.replace(**kw)
        missing = [k for k in ("reference", "disturbance", "initial_state") if k not in kw]
        if missing:
            raise ValueError(f"scenario lacks the key(s) {missing} (or give 'base': a registered "
                             "scenario to start from)")
        kw.setdefault("name", "custom")
        kw.setdefault("params", "paper")
        return Scenario(**kw)
    except TypeError as exc:
        raise ValueError(f"scenario: {exc}") from None


def _components_from_data(data) -> tuple[Scenario, ...]:
    if not isinstance(data, list) or not data:
        raise ValueError("components must be a non-empty list of scenarios (registered names or "
                         f"mappings), got {data!r}")
    out = []
    for k, item in enumerate(data):
        try:
            out.append(get_scenario(item) if isinstance(item, (str, Mapping)) else item)
        except ValueError as exc:
            raise ValueError(f"component {k}: {exc}") from None
    return tuple(out)


def mixture(name: str, components, weights=None, *, description: str = "") -> Scenario:
    """A scenario whose every episode runs one of ``components`` (registered names or
    :class:`Scenario` s), drawn with probabilities ``weights`` (default equal) from the env's
    ``np_random``.  The first component gives the mixture's rates, duration, nominal model,
    and its scenario-wide reference, disturbance and initial state
    (:attr:`Scenario.components`)."""
    comps = tuple(get_scenario(c) for c in components)
    if not comps:
        raise ValueError("mixture needs at least one component")
    first = comps[0]
    return Scenario(name=name, params=first.model, reference=first.reference,
                    disturbance=first.disturbance, initial_state=first.initial_state,
                    duration=first.duration, sim_dt=first.sim_dt, control_dt=first.control_dt,
                    components=comps, weights=() if weights is None else tuple(weights),
                    description=description)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """A scenario from a YAML (``.yaml``, ``.yml``) or JSON (``.json``) file holding one
    mapping (:meth:`Scenario.from_dict`; the name defaults to the file's stem).

    Format (every key but ``reference``, ``disturbance`` and ``initial_state`` optional, or
    ``base: <registered name>`` and only the keys to change)::

        name: paper-abrupt-mass+15
        params: {preset: paper, mass: 0.5589}   # the plant (a preset name, or fields)
        model_params: paper                     # the controllers' model (default: the plant)
        reference: {kind: paper, values: [...]} # or paper, or a list of terms {type: ...}
        disturbance:                            # a list of terms, or {family: ...}
          - {type: harmonic, offset: 1.0, amplitude: -0.1, omega: 2.0, t_off: 10.0}
        initial_state: [0.5, 0.1, 0.5, 0.1, 0.5, 0.1, 0.5, 0.1, 0.5, 0.1, 0.5, 0.1]
        duration: 20.0
        sensor_noise: {position: 0.001, attitude: 0.002}
        randomize: {mass: 0.15}                 # a plant drawn per episode (half-widths)
        initial_spread: [1.5, 0, 1.5, 0, ...]   # uniform z(0) perturbation (12 half-widths)
        input_delay: 1                          # control steps (0 or 1)
        components: [suite-square, suite-mass]  # a mixture (names or mappings), and
        weights: [0.5, 0.5]                     # its probabilities

    A missing or unreadable file, invalid YAML / JSON, or a bad field raise
    :class:`ScenarioFileError` (a ``ValueError``) naming the file and the field.
    """
    p = Path(path)
    if not p.is_file():
        raise ScenarioFileError(p, "scenario file is missing" if not p.exists()
                                else "scenario file is not a file")
    suffix = p.suffix.lower()
    if suffix not in _FILE_SUFFIXES:
        raise ScenarioFileError(p, f"a scenario file must end in one of {list(_FILE_SUFFIXES)}")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioFileError(p, f"scenario file is not UTF-8 text ({exc.reason})") from None
    if suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ScenarioFileError(p, f"not valid JSON (line {exc.lineno}, column {exc.colno}: "
                                       f"{exc.msg})") from None
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ScenarioFileError(p, f"not valid YAML: {' '.join(str(exc).split())}") from None
    try:
        return Scenario.from_dict(data, name=p.stem)
    except ValueError as exc:
        raise ScenarioFileError(p, str(exc)) from None


def save_scenario(scenario: Scenario, path: str | os.PathLike) -> Path:
    """Write :meth:`Scenario.to_dict` to ``path`` (YAML for ``.yaml`` / ``.yml``, JSON for
    ``.json``) atomically (a temporary file renamed into place); return the path."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _FILE_SUFFIXES:
        raise ValueError(f"a scenario file must end in one of {list(_FILE_SUFFIXES)}, got {p}")
    data = scenario.to_dict()
    if suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    else:
        import yaml

        text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, p)
    return p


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
# ---- model mismatch: the plant changed, the nominal model (controllers, action map) kept ----
for _kw in ({"mass": 0.15}, {"mass": -0.15}, {"inertia": 0.25}, {"inertia": -0.25},
            {"drag": 3.0}):
    _sc = mismatch("paper-abrupt", **_kw)
    register_scenario(_sc.name, (lambda kw: lambda: mismatch("paper-abrupt", **kw))(_kw))
del _kw, _sc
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

_FAMILIES = {"random-sinusoid": dist.RandomSinusoid, "random-step": dist.RandomStep,
             "random-burst": dist.RandomBurst}
"""Random disturbance families by their name in a scenario file (``{family: ..., fields}``)."""
