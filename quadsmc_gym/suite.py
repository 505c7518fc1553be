r"""The held-out generalisation suite: named families of scenarios, each a distribution with
fixed evaluation seeds, and the training distribution over the same families.

Every family is an ordinary registered scenario (``suite-square``, ``suite-mass``, ...) whose
random parts are drawn per episode from the env's ``np_random``, so ``gym.make("QuadSMC-v0",
scenario="suite-square")``, :func:`baselines.evaluate`, ``python -m experiments.evaluate
--scenarios suite-square`` and :func:`baselines.evaluation.episode_seeds` take it as they take
any scenario.  All families fly the nominal ``paper`` model with the paper's ``z(0) = [0.5,
0.1] x 6`` on the paper's reference unless they vary one of those; each varies one thing:

==================  ==========================================================================
family              what is drawn per episode (``U(a, b)`` uniform; signs ``+-1`` per axis)
==================  ==========================================================================
suite-harmonic      a harmonic burst replacing the nominal disturbance on ``[t_on, t_on + T)``:
                    amplitude U(2, 5) per axis, omega U(3, 6) rad/s (the paper's is 2),
                    a random phase, ``t_on`` U(6, 12), ``T`` U(2, 5)
suite-square        a square-wave burst train (half-period on, half off) of +-U(0.5, 2.25),
                    period ``2 pi / omega``, omega U(2, 6); ``t_on`` U(6, 12), ``T`` U(2, 5)
suite-ramp          ramp-then-hold: 0 to +-U(0.5, 1.7) over ``T`` U(1, 4) from ``t_on`` U(5, 12)
suite-step          a step of +-U(0.5, 1.6) at ``t_on`` U(5, 15)
suite-pulse         a pulse of +-U(4, 10) on ``[t_on, t_on + T)``, ``T`` U(0.05, 0.2)
suite-gust          a 1-cosine gust of peak +-U(1, 3), ``T`` U(0.5, 3), ``t_on`` U(5, 15)
suite-noise         Dryden-form coloured noise over the whole episode, standard deviation
                    U(0.3, 1) per axis, time constant U(0.2, 1) s
suite-mass          the plant's mass ``M (1 + U(-0.15, 0.15))``; the controllers' model nominal
suite-inertia       the plant's inertias ``I_jj (1 + U(-0.25, 0.25))`` each; model nominal
suite-drag          the plant's drags ``K_fd, K_fa`` times ``1 + U(-0.25, 0.25)`` each
suite-sensor        sensor noise on the measured state (position 5 mm, velocity 2 cm/s,
                    attitude 5 mrad, rate 20 mrad/s standard deviations, per control step)
suite-delay         one control step of input delay
suite-initial       ``z(0)`` on the reference's start plus U(-1.5, 1.5) m per position axis and
                    U(-0.3, 0.3) rad per angle
suite-circle        the circle ``r = 1`` m at 0.5 rad/s around ``(0, 0, 1)``
suite-figure8       the figure-8 of half-width 1 m at 0.5 rad/s around ``(0, 0, 1)``
suite-helix         the climbing helix ``r = 1`` m, 0.5 rad/s, 0.05 m/s from ``(0, 0, 0.5)``
suite-waypoints     six waypoints joined by minimum-jerk segments
==================  ==========================================================================

The families from ``suite-mass`` on keep the paper's kind of burst with its amplitude and
timing drawn (:data:`PAPER_LIKE_BURST`: ``A`` U(1.5, 2.5) per axis, ``omega = 2``, ``t_on``
U(8, 12), ``T`` U(3, 5)), so what they vary is the only new condition; the reference families
start on their reference, ``z(0)`` spread by U(-0.1, 0.1) m and rad.

Evaluation episodes are seeded :data:`SUITE_FIRST_SEED` ``+ k``, ``k < SUITE_EPISODES``
(:func:`suite_seeds`); nothing else in the project seeds a generator there (training seeds
its envs ``seed + i`` for small ``seed`` and ``i``, its evaluation envs ``seed + 10_000 + i``,
and then follows each generator's stream).

``suite-train`` is the training distribution: a mixture (:func:`~quadsmc_gym.scenarios.mixture`)
that draws, per episode from the env's own generator, one of ``paper-abrupt`` and the
families' training versions (:data:`TRAIN_FAMILIES`: the same definitions, so the same
distributions, with the episodes drawn from the training env's seed stream).  It runs on the
native vector envs (``gym.make_vec("QuadSMC-Residual-v0", num_envs=N,
vectorization_mode="vector_entry_point", scenario="suite-train")``), whose autoreset draws a
new component and episode per row.  ``suite-sensor`` is left out of it: the vector envs do
not simulate sensor noise.

Adding a family: write a factory returning a :class:`~quadsmc_gym.scenarios.Scenario` with
the paper's model, rates and duration (so it can join the mixture), register it with
:func:`~quadsmc_gym.scenarios.register_scenario` under ``suite-<name>``, and append the name
to :data:`SUITE` (and to :data:`TRAIN_FAMILIES` if the vector env supports it).
"""

from __future__ import annotations

import math

import numpy as np

from . import disturbances as dist
from . import references as refs
from .scenarios import Scenario, SensorNoise, get_scenario, mixture, register_scenario

__all__ = ["SUITE", "SUITE_EPISODES", "SUITE_FIRST_SEED", "TRAIN_FAMILIES", "TRAIN_SCENARIO",
           "PAPER_LIKE_BURST", "suite_seeds", "suite_scenarios"]

SUITE_FIRST_SEED = 1_000_000
"""First evaluation seed of the suite (a range no training run seeds)."""
SUITE_EPISODES = 5
"""Evaluation episodes per family and controller."""

_Z0 = (0.5, 0.1) * 6  # the paper-abrupt initial state
_DURATION = 20.0

PAPER_LIKE_BURST = dist.RandomBurst("harmonic", amplitude=(1.5, 2.5), omega=(2.0, 2.0),
                                    t_on=(8.0, 12.0), duration=(3.0, 5.0))
"""The paper's abrupt burst (``A sin 2t`` replacing the nominal disturbance on a window) with
its amplitude, phase and window drawn: the disturbance of the non-disturbance families."""


def _on_reference(reference: refs.Reference) -> tuple[float, ...]:
    """``z(0)`` on ``reference`` at ``t = 0`` (positions and rates of the six axes)."""
    q, dq, _ = reference.evaluate(0.0)
    z = np.empty(12)
    z[0::2], z[1::2] = q, dq
    return tuple(float(v) for v in z)


def _scenario(name: str, description: str, **kw) -> Scenario:
    kw.setdefault("params", "paper")
    kw.setdefault("reference", refs.paper())
    kw.setdefault("disturbance", PAPER_LIKE_BURST)
    kw.setdefault("initial_state", _Z0)
    return Scenario(name=name, duration=_DURATION, description=description, **kw)


def _burst(shape: str, **ranges) -> dist.RandomBurst:
    return dist.RandomBurst(shape, **ranges)


_INF = (math.inf, math.inf)
_ANGLES = (0.0, 0.0) * 3 + (0.3, 0.0) * 3
_WAYPOINTS = refs.waypoints(
    [0.0, 3.0, 7.0, 11.0, 15.0, 19.0],
    [[0.0, 0.0, 1.0], [1.0, 0.0, 1.2], [1.0, 1.0, 1.0], [0.0, 1.0, 0.8], [-0.5, 0.5, 1.0],
     [0.0, 0.0, 1.0]])

_FACTORIES = {
    # ---- disturbance shapes (on the paper's reference, z(0) and nominal disturbance) ----------
    "suite-harmonic": lambda: _scenario(
        "suite-harmonic", "harmonic burst at other frequencies: A U(2, 5), omega U(3, 6), "
        "t_on U(6, 12), T U(2, 5), replacing the nominal disturbance on the window",
        disturbance=_burst("harmonic", amplitude=(2.0, 5.0), omega=(3.0, 6.0),
                           t_on=(6.0, 12.0), duration=(2.0, 5.0))),
    "suite-square": lambda: _scenario(
        "suite-square", "square-wave burst train +-U(0.5, 2.25), omega U(2, 6), t_on U(6, 12), "
        "T U(2, 5), on the nominal disturbance",
        disturbance=_burst("square", amplitude=(0.5, 2.25), omega=(2.0, 6.0), t_on=(6.0, 12.0),
                           duration=(2.0, 5.0))),
    "suite-ramp": lambda: _scenario(
        "suite-ramp", "ramp-then-hold to +-U(0.5, 1.7) over U(1, 4) s from t_on U(5, 12), on "
        "the nominal disturbance",
        disturbance=_burst("ramp-hold", amplitude=(0.5, 1.7), t_on=(5.0, 12.0),
                           duration=(1.0, 4.0))),
    "suite-step": lambda: _scenario(
        "suite-step", "step +-U(0.5, 1.6) at t_on U(5, 15), on the nominal disturbance",
        disturbance=_burst("step", amplitude=(0.5, 1.6), t_on=(5.0, 15.0))),
    "suite-pulse": lambda: _scenario(
        "suite-pulse", "pulse +-U(4, 10) of U(0.05, 0.2) s at t_on U(5, 15), on the nominal "
        "disturbance",
        disturbance=_burst("pulse", amplitude=(4.0, 10.0), t_on=(5.0, 15.0),
                           duration=(0.05, 0.2))),
    "suite-gust": lambda: _scenario(
        "suite-gust", "1-cosine gust of peak +-U(1, 3), U(0.5, 3) s long, at t_on "
        "U(5, 15), on the nominal disturbance",
        disturbance=_burst("gust", amplitude=(1.0, 3.0), t_on=(5.0, 15.0),
                           duration=(0.5, 3.0))),
    "suite-noise": lambda: _scenario(
        "suite-noise", "Dryden-form coloured noise, std U(0.3, 1) per axis, tau U(0.2, 1) s, "
        "on the nominal disturbance",
        disturbance=_burst("noise", amplitude=(0.3, 1.0), tau=(0.2, 1.0), t_on=(0.0, 0.0),
                           duration=_INF)),
    # ---- plant vs model (the paper-like burst; the controllers keep the nominal model) -------
    "suite-mass": lambda: _scenario(
        "suite-mass", "plant mass M (1 + U(-0.15, 0.15)), model nominal; paper-like burst",
        randomize={"mass": 0.15}),
    "suite-inertia": lambda: _scenario(
        "suite-inertia", "plant inertias I (1 + U(-0.25, 0.25)) each, model nominal; "
        "paper-like burst", randomize={"inertia": 0.25}),
    "suite-drag": lambda: _scenario(
        "suite-drag", "plant drags K_fd, K_fa times 1 + U(-0.25, 0.25) each, model nominal; "
        "paper-like burst", randomize={"drag": 0.25}),
    # ---- measurement and actuation ---------------------------------------------------------
    "suite-sensor": lambda: _scenario(
        "suite-sensor", "sensor noise (5 mm, 2 cm/s, 5 mrad, 20 mrad/s); paper-like burst",
        sensor_noise=SensorNoise(position=0.005, velocity=0.02, attitude=0.005, rate=0.02)),
    "suite-delay": lambda: _scenario(
        "suite-delay", "one control step of input delay; paper-like burst", input_delay=1),
    "suite-initial": lambda: _scenario(
        "suite-initial", "z(0) on the reference's start plus U(-1.5, 1.5) m per position and "
        "U(-0.3, 0.3) rad per angle; paper-like burst",
        initial_state=_on_reference(refs.paper()),
        initial_spread=(1.5, 0.0) * 3 + (0.3, 0.0) * 3),
}
_REFERENCES = {
    "suite-circle": (refs.circle((0.0, 0.0, 1.0), 1.0, 0.5), "circle r = 1 m at 0.5 rad/s"),
    "suite-figure8": (refs.figure8((0.0, 0.0, 1.0), 1.0, 0.5),
                      "figure-8, half-width 1 m at 0.5 rad/s"),
    "suite-helix": (refs.helix((0.0, 0.0, 0.5), 1.0, 0.5, 0.05),
                    "helix r = 1 m, 0.5 rad/s, climbing 0.05 m/s"),
    "suite-waypoints": (_WAYPOINTS, "six waypoints joined by minimum-jerk segments"),
}


def _reference_family(name: str, reference: refs.Reference, text: str):
    return lambda: _scenario(
        name, f"{text}; starts on it (spread U(-0.1, 0.1) m and rad); paper-like burst",
        reference=reference, initial_state=_on_reference(reference),
        initial_spread=(0.1, 0.0) * 6)


for _name, (_ref, _text) in _REFERENCES.items():
    _FACTORIES[_name] = _reference_family(_name, _ref, _text)
del _name, _ref, _text

SUITE: tuple[str, ...] = tuple(_FACTORIES)
"""The families of the held-out suite, in table order."""

TRAIN_FAMILIES: tuple[str, ...] = tuple(f for f in SUITE if f != "suite-sensor")
"""The families of the training mixture (``suite-sensor`` is left out: the native vector envs
do not simulate sensor noise)."""

TRAIN_SCENARIO = "suite-train"
"""The training distribution: ``paper-abrupt`` and :data:`TRAIN_FAMILIES`, equally likely."""

for _name, _factory in _FACTORIES.items():
    register_scenario(_name, _factory)
del _name, _factory

register_scenario(TRAIN_SCENARIO, lambda: mixture(
    TRAIN_SCENARIO, ("paper-abrupt", *TRAIN_FAMILIES),
    description="training mixture: paper-abrupt and the suite's families (not suite-sensor), "
                "equally likely, one per episode"))


def suite_seeds(episodes: int = SUITE_EPISODES, first_seed: int = SUITE_FIRST_SEED) -> list[int]:
    """The evaluation seeds of every family: ``first_seed .. first_seed + episodes - 1``."""
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    return [int(first_seed) + k for k in range(int(episodes))]


def suite_scenarios(families=None) -> list[Scenario]:
    """The scenarios of ``families`` (default :data:`SUITE`); an unknown name raises
    ``ValueError`` listing the families."""
    names = SUITE if families is None else tuple(families)
    unknown = [f for f in names if f not in SUITE]
    if unknown:
        raise ValueError(f"unknown suite families {unknown}; the families are {list(SUITE)}")
    return [get_scenario(f) for f in names]
