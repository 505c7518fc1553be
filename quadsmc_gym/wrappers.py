r"""Residual RL on top of a classical controller: ``QuadSMC-Residual-v0`` (docs/design.md).

The residual env :class:`ResidualEnv` is a :class:`gymnasium.Env` that *composes* a
:class:`~quadsmc_gym.env.QuadSMCEnv`: it owns the base env as :attr:`ResidualEnv.base_env` and drives it through its public API, re-implementing
none of its dynamics, reward or termination (a wrapper by composition, not a fork).
It is not a :class:`gymnasium.Wrapper` because the residual problem is an MDP of its own (its
own observation and action spaces and reward): ``env.unwrapped`` of a residual env is the
residual env itself, so :func:`gymnasium.utils.env_checker.check_env` checks the residual MDP
(with no "different from the unwrapped version" warning) and ``gym.make`` sets its ``spec``.
The attributes that code reads through ``env.unwrapped`` of a QuadSMC env -- ``scenario``,
``sim``, ``plant_params``, ``action_mode``, ``control_dt``, ``time``, ``state``,
``physical_to_action`` and ``action_to_physical`` -- are read-only delegations to the base env
(the action maps are the base env's, i.e. between physical inputs and the *applied* action
``a``, not the residual ``a_R``); ``reset(seed=..., options=...)``, ``render()``, ``close()``,
``render_mode``, ``metadata`` and the random generator ``np_random`` are the base env's too
(the residual env draws no random numbers of its own).

``gym.make_vec("QuadSMC-Residual-v0", N, vectorization_mode="vector_entry_point")`` is its
native vector env, :class:`quadsmc_gym.residual_vector.QuadSMCResidualVectorEnv` (one kernel
call and one batched expert call per step), equal to ``vectorization_mode="sync"`` bit for
bit; both envs share :func:`expert_step` and :func:`sum_squares`.

At every control step the *expert* (by default the
paper's barrier-function adaptive NTSMC with ``tanh(sigma / h)`` switching, ``h = 0.01``,
Remark 3) computes its input ``u_E`` from the observation -- exactly what a real controller
sees: the tracking error, its rate, the reference derivatives and the attitude, never the
disturbance -- and the agent's action ``a_R in [-1, 1]^6`` is added in the env's normalised
action space:

.. math::

    a_E = \mathrm{clip}\big((u_E - u_{trim}) / u_{half},\,-1,\,1\big), \qquad
    a = \mathrm{clip}(a_E + \lambda\, a_R,\,-1,\,1), \qquad
    u = u_{trim} + u_{half}\, a ,

i.e. ``u = clip(u_E + lambda a_R u_half)``: ``lambda`` (``residual_scale``, in ``(0, 1]``) is
the fraction of each input's half-range (``ActionBounds``) the residual can add or remove.
With ``residual_gate=(lo, hi)`` the residual is gated by the expert's own sliding variable,
per axis ``a = clip(a_E + lambda g a_R, -1, 1)`` with
``g = clip((|sigma| / eps - lo) / (hi - lo), 0, 1)`` (``eps`` the expert's barrier band,
eq. (30); ``g = 1`` where ``sigma`` is NaN): while the expert keeps ``|sigma| <= lo eps`` the
residual has no authority and the trajectory is the expert's, so a policy cannot add error
where the expert already tracks; it gets full authority from ``|sigma| >= hi eps`` (the
expert outside its band).
With ``residual_guard=True`` the residual is also dropped on every axis where it has the sign
of ``sigma`` (``sigma a_R > 0``): every axis's input raises ``sigma'`` (``b > 0``), so what is
left can only speed ``sigma``'s return toward 0, never oppose the expert's reaching law
(``docs/design.md`` section 4.8).
With ``a_R = 0`` the residual env applies exactly the action that
:class:`baselines.ControllerPolicy` would (same float32 action), so the trajectory is the
expert's, bit for bit (``tests/test_residual.py``).

Observation (float32, finite ``Box``)
-------------------------------------
=========  ==================================================  ===================
slice      quantity                                            bound
=========  ==================================================  ===================
0:33       the base observation (``QuadSMCEnv``, its table)     its bounds
33:39      the expert's normalised action ``a_E`` (clipped)     [-1, 1]
39:45      the expert's surface ``s`` (eq. (8), normalised)     +-``signal_bound``
45:51      the expert's terminal surface ``sigma`` (eq. (11))   +-``signal_bound``
51:57      the expert's robust gain ``Qhat`` (eq. (28)-(30))    [0, ``signal_bound``]
=========  ==================================================  ===================

The last block exists only with ``include_qhat=True`` (default) and for experts exposing
``Qhat``; signals an expert does not have are 0.  The expert's signals are those of the call
that produced ``a_E`` in the same observation (i.e. computed from the base observation in
slices 0:33).

Reward
------
``r = -sum_i w_i E_i^2 - residual_weight * |a_R|^2``: the base env's tracking term
(:class:`~quadsmc_gym.simulator.RewardConfig` ``error_weights``) and a penalty on the
*residual* only.  The base env is built with ``action_weight = 0`` unless a ``reward`` is
passed, so the expert's own (large, e.g. hover-thrust) action is not penalised: the agent is
asked to improve tracking with as small a correction as possible, and at ``a_R = 0`` its reward
is exactly the expert's tracking reward.

``info`` adds ``expert_action`` (``a_E`` applied in this step), ``residual_action``
(``clip(a_R)``), ``applied_action`` (``a``) and the expert's signals of this step
(``expert_s, expert_sigma, expert_Qhat, expert_excursions`` when it has them).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._layout import N_OBS, OBS
from ._validate import boolean, real
from .env import QuadSMCEnv, check_action, spec_with_horizon
from .simulator import RewardConfig

__all__ = ["ResidualEnv", "SurvivalBonus", "TrackingReward", "EarlyTermination",
           "ReferenceStateInit", "ScenarioMix",
           "make_residual_env",
           "load_entry_point", "DEFAULT_EXPERT", "DEFAULT_EXPERT_KWARGS", "EXPERT_BACKEND"]

DEFAULT_EXPERT = "expert-tanh"
"""The default expert: the registered ``expert-tanh`` of :mod:`baselines.registry` (the
barrier-adaptive NTSMC with ``tanh(sigma/h)``, ``h = 0.01``, Remark 3), the expert that stays
in its barrier band at the env's 100 Hz (docs/design.md).  ``baselines`` is imported lazily:
``quadsmc_gym`` never imports it at import time."""
DEFAULT_EXPERT_KWARGS: Mapping[str, Any] = {}
"""Keyword arguments of the default expert (none: the registry entry holds its gains)."""
EXPERT_BACKEND = "compiled"
"""The backend (:data:`baselines.ntsmc.BACKENDS`) the residual envs build an NTSMC expert
with when ``expert_kwargs`` names none: the compiled one, bit-identical to the numpy reference
(:mod:`baselines.ntsmc`, *Backends*) and the same in the single and the vector env."""

_SIGNALS = ("s", "sigma")


def load_entry_point(name: str) -> Any:
    """The object named ``"package.module:attribute"`` (imported on call)."""
    if not isinstance(name, str) or ":" not in name:
        raise ValueError(f"expert entry point must be a 'module:attribute' string, got {name!r}")
    mod, _, attr = name.partition(":")
    obj: Any = importlib.import_module(mod)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def check_residual_config(residual_scale, residual_weight, include_qhat, signal_bound,
                          expert_kwargs) -> tuple[float, float, bool, float]:
    """The residual env's settings validated (``ValueError`` naming the field):
    ``(residual_scale, residual_weight, include_qhat, signal_bound)``."""
    residual_scale = real("residual_scale", residual_scale, low=0.0, low_open=True, high=1.0)
    residual_weight = real("residual_weight", residual_weight, low=0.0)
    signal_bound = real("signal_bound", signal_bound, low=0.0, low_open=True)
    include_qhat = boolean("include_qhat", include_qhat)
    if expert_kwargs is not None and not isinstance(expert_kwargs, Mapping):
        raise ValueError(f"expert_kwargs must be a mapping of keyword arguments or None, got "
                         f"{type(expert_kwargs).__name__} {expert_kwargs!r}")
    return float(residual_scale), float(residual_weight), bool(include_qhat), float(signal_bound)


def check_residual_gate(residual_gate, expert) -> tuple[tuple[float, float] | None,
                                                        np.ndarray | None]:
    """``residual_gate`` validated against the ``expert`` (``ValueError`` naming the field):
    ``((lo, hi), eps)`` with the expert's band ``eps`` ``(6,)``, or ``(None, None)``."""
    if residual_gate is None:
        return None, None
    try:
        lo, hi = (float(v) for v in residual_gate)
    except (TypeError, ValueError):
        raise ValueError(f"residual_gate must be None or two numbers (lo, hi) with "
                         f"0 <= lo < hi, got {residual_gate!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
        raise ValueError(f"residual_gate must be None or two numbers (lo, hi) with "
                         f"0 <= lo < hi, got {residual_gate!r}")
    gains = getattr(expert, "gains", None)
    eps = getattr(gains, "eps", None)
    if eps is None or "sigma" not in getattr(expert, "signals", ()):
        raise ValueError(f"residual_gate needs an expert with a sliding variable 'sigma' and a "
                         f"band 'gains.eps' (a baselines NTSMC controller), got "
                         f"{type(expert).__name__}")
    return (lo, hi), np.broadcast_to(np.asarray(gains.array("eps"), dtype=float), (6,)).copy()


def check_residual_guard(residual_guard, expert) -> bool:
    """``residual_guard`` validated against the ``expert`` (``ValueError`` naming the field):
    a bool; ``True`` needs an expert with a sliding variable ``sigma``."""
    if not isinstance(residual_guard, (bool, np.bool_)):
        raise ValueError(f"residual_guard must be a bool, got {type(residual_guard).__name__} "
                         f"{residual_guard!r}")
    if residual_guard and "sigma" not in getattr(expert, "signals", ()):
        raise ValueError(f"residual_guard needs an expert with a sliding variable 'sigma' (a "
                         f"baselines NTSMC controller), got {type(expert).__name__}")
    return bool(residual_guard)


def gate_values(sigma: np.ndarray, gate: tuple[float, float] | None,
                eps: np.ndarray | None, a_r: np.ndarray | None = None,
                guard: bool = False) -> np.ndarray | float:
    """The residual's factor per axis: the gate ``clip((|sigma|/eps - lo) / (hi - lo), 0, 1)``
    (1 where ``sigma`` is NaN; 1.0 without a gate), and with ``guard`` 0 on every axis where
    the residual ``a_r`` has the sign of ``sigma`` (``sigma a_r > 0``: it would push ``sigma``
    away from 0).  Elementwise: a batch gives each row the bits a batch of one gives it.
    ``sigma`` is ``None`` before the expert's first call (the base env then refuses the
    step)."""
    if sigma is None:
        return 1.0
    if gate is None:
        g = 1.0
    else:
        lo, hi = gate
        g = np.clip((np.abs(sigma) / eps - lo) / (hi - lo), 0.0, 1.0)
        g = np.where(np.isnan(g), 1.0, g)
    if guard:
        g = np.where(sigma * a_r > 0.0, 0.0, g)
    return g


def residual_observation_space(base_space: spaces.Box, include_qhat: bool,
                               signal_bound: float) -> spaces.Box:
    """The residual observation space (module docstring): the base bounds, ``[-1, 1]`` for
    the expert action, ``+-signal_bound`` for ``s`` and ``sigma``, ``[0, signal_bound]`` for
    ``Qhat``."""
    sb = float(signal_bound)
    n_sig = 12 + (6 if include_qhat else 0)
    low = np.concatenate([base_space.low, -np.ones(6), np.full(12, -sb),
                          np.zeros(n_sig - 12)]).astype(np.float32)
    high = np.concatenate([base_space.high, np.ones(6), np.full(n_sig, sb)]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def expert_step(expert, obs: np.ndarray, physical_to_action: Callable[[np.ndarray], np.ndarray],
                space: spaces.Box, include_qhat: bool, *,
                action_map: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """One call of the batched ``expert`` on base observations ``obs`` ``(N, 33)``.

    The expert sees what :class:`baselines.ControllerPolicy` gives it: ``E, E'``, the
    velocities ``E' + q_d'``, ``phi, theta`` and ``q_d''`` of the (float32) observation, in
    float64.  Returns the augmented observations ``(N, 57)`` (float32, clipped to ``space``:
    the signal bound; a NaN signal is 0),
    the expert's clipped float32 actions ``a_E`` ``(N, 6)`` (a non-finite input maps to the
    hover action) and its signals ``s, sigma, Qhat`` ``(N, 6)`` (zeros for those it lacks).
    Every operation is elementwise per row, so a batch gives each row the bits a batch of
    one gives it (the residual env and the residual vector env share this function).

    ``action_map = (trim, half)``, when given, states that ``physical_to_action(u)`` is
    ``(u - trim) / half`` (the env's map of the virtual inputs): an expert with
    ``backend="compiled"`` (:mod:`baselines.ntsmc`) then runs the whole step -- the law, the
    map, the NaN/clip handling and the augmented observation -- in its compiled pass
    (:meth:`baselines.BarrierAdaptiveNTSMC.compiled_expert_step`), with the same bits.
    """
    if action_map is not None and getattr(expert, "backend", None) == "compiled" \
            and callable(getattr(expert, "compiled_expert_step", None)):
        aug, a_e = expert.compiled_expert_step(obs, action_map[0], action_map[1], space.low,
                                               space.high, include_qhat)
        return aug, a_e, {"s": expert.s, "sigma": expert.sigma, "Qhat": expert.Qhat}
    o = np.asarray(obs, dtype=np.float64)
    n = o.shape[0]
    err = o[:, OBS["error"]]
    derr = o[:, OBS["error_rate"]]
    att = o[:, OBS["attitude"]]
    u = expert.compute(err, derr, derr + o[:, OBS["ref_velocity"]],
                       np.ascontiguousarray(att[:, 0]), np.ascontiguousarray(att[:, 1]),
                       o[:, OBS["ref_acceleration"]])
    a = np.asarray(physical_to_action(np.asarray(u).reshape(n, 6)))
    # NaN -> 0 (the hover action), +-inf -> +-1 by the clip
    a_e = np.clip(np.where(np.isnan(a), 0.0, a), -1.0, 1.0).astype(np.float32)
    sig = {name: np.asarray(getattr(expert, name, np.zeros((n, 6))), dtype=float).reshape(n, 6)
           for name in (*_SIGNALS, "Qhat")}
    parts = [o.astype(np.float32).astype(np.float64), a_e.astype(np.float64),
             sig["s"], sig["sigma"]]
    if include_qhat:
        parts.append(sig["Qhat"])
    out = np.concatenate(parts, axis=1)
    np.copyto(out, 0.0, where=np.isnan(out))  # NaN -> 0; +-inf -> the bounds by the clip
    return np.clip(out, space.low, space.high).astype(np.float32), a_e, sig


def sum_squares(a: np.ndarray) -> np.ndarray:
    """``sum_i a_i^2`` over the last axis (six entries), summed left to right: the same bits
    for one row and for a batch (unlike ``np.dot``, whose BLAS kernel may reorder)."""
    q = a * a
    return q[..., 0] + q[..., 1] + q[..., 2] + q[..., 3] + q[..., 4] + q[..., 5]


def build_expert(expert, expert_kwargs: Mapping[str, Any] | None, scenario) -> Any:
    """The residual env's expert: :func:`_build_expert`, with the default expert's keyword
    arguments when ``expert`` is :data:`DEFAULT_EXPERT` and none are given."""
    if isinstance(expert, str) and expert == DEFAULT_EXPERT and expert_kwargs is None:
        expert_kwargs = DEFAULT_EXPERT_KWARGS
    return _build_expert(expert, expert_kwargs, scenario)


def _takes_compiled_backend(factory: Any) -> bool:
    """Whether ``factory`` is (a ``functools.partial`` of) a :mod:`baselines.ntsmc`
    controller class whose gain schedule the compiled backend reproduces."""
    import functools

    while isinstance(factory, functools.partial):
        if "backend" in factory.keywords:
            return False
        factory = factory.func
    return isinstance(factory, type) and callable(getattr(factory, "supports_compiled", None)) \
        and bool(factory.supports_compiled())


def _build_expert(expert, expert_kwargs: Mapping[str, Any] | None, scenario) -> Any:
    """Resolve ``expert`` (registered name, ``"module:attribute"`` entry point, class/factory,
    or instance) to a controller with :func:`baselines.registry.build_controller`.

    A factory is called as ``factory(scenario.model, dt=scenario.control_dt, **kwargs)`` (the
    scenario's nominal model, which differs from its plant in a mismatch scenario).  A
    ``gains`` keyword given as a dict is turned into the factory's ``gains_type`` (e.g.
    :class:`baselines.NTSMCGains`), so the whole expert is described by plain data.  A
    factory of a :mod:`baselines.ntsmc` controller gets ``backend=EXPERT_BACKEND`` unless
    ``kwargs`` (or the partial) names a backend; the two backends give the same bits.
    """
    from baselines.registry import build_controller, get_controller

    if isinstance(expert, str):
        expert = load_entry_point(expert) if ":" in expert else get_controller(expert).factory
    kwargs = dict(expert_kwargs or {})
    if "backend" not in kwargs and _takes_compiled_backend(expert):
        kwargs["backend"] = EXPERT_BACKEND
    ctrl = build_controller(expert, scenario.model, scenario.control_dt, kwargs=kwargs,
                            what="expert", kwargs_name="expert_kwargs")
    if not callable(getattr(ctrl, "compute", None)):
        raise ValueError(f"expert must have a callable 'compute' (the baselines.Controller "
                         f"interface of the six virtual inputs), got {type(ctrl).__name__}")
    return ctrl


class ResidualEnv(gym.Env):
    """Residual policy on top of a classical expert (module docstring for the full contract).

    A :class:`gymnasium.Env` composing the base env (not a :class:`gymnasium.Wrapper`):
    ``env.unwrapped is env``, and the base env is :attr:`base_env`.

    Parameters
    ----------
    env : gymnasium.Env
        A ``QuadSMC-v0`` env (possibly wrapped) with a 33-dim observation and the six virtual
        inputs; it becomes :attr:`base_env` (owned: :meth:`close` closes it).
    expert : str, factory or controller
        A controller name of :mod:`baselines.registry` (default ``"expert-tanh"``), a
        ``"module:attribute"`` entry point or a factory ``f(params, dt=..., **expert_kwargs)``
        (e.g. a :mod:`baselines` controller class), or a controller instance with
        ``reset(num)`` and ``compute(E, E', q', phi, theta, q_d'', t=None)``.
    expert_kwargs : mapping, optional
        Keyword arguments of the factory (``gains`` may be a dict, see :func:`_build_expert`).
        A :mod:`baselines.ntsmc` controller is built with ``backend=EXPERT_BACKEND``
        (compiled, the same bits as the numpy reference) unless they name a ``backend``.
    residual_scale : float in (0, 1]
        ``lambda``: the residual's authority as a fraction of each input's half-range.
    residual_weight : float >= 0
        Weight of ``|a_R|^2`` in the reward.
    include_qhat : bool
        Append the expert's ``Qhat`` (6) to the observation.
    signal_bound : float > 0
        Clip of ``s``, ``sigma`` and ``Qhat`` in the observation.
    residual_gate : (lo, hi) with 0 <= lo < hi, optional
        Gate the residual by the expert's own sliding variable (module docstring): per axis
        the residual is scaled by ``clip((|sigma|/eps - lo) / (hi - lo), 0, 1)``, so it is
        off while the expert holds ``sigma`` inside ``lo`` times its band and fully on beyond
        ``hi`` times it.  Needs an NTSMC expert (``sigma`` and ``gains.eps``).  Default: no
        gate.
    residual_guard : bool
        Drop the residual on every axis where it has the sign of the expert's ``sigma`` (it
        would push ``sigma`` away from 0; module docstring).  Needs an NTSMC expert.  Default
        off.
    """

    def __init__(self, env: gym.Env, expert: str | Callable[..., Any] | Any = DEFAULT_EXPERT,
                 expert_kwargs: Mapping[str, Any] | None = None, *, residual_scale: float = 0.2,
                 residual_weight: float = 1e-3, include_qhat: bool = True,
                 signal_bound: float = 100.0,
                 residual_gate: Sequence[float] | None = None,
                 residual_guard: bool = False) -> None:
        if not isinstance(env, gym.Env):
            raise ValueError(f"env must be a gymnasium.Env (QuadSMC-v0), got {type(env).__name__}")
        cfg = check_residual_config(residual_scale, residual_weight, include_qhat, signal_bound,
                                    expert_kwargs)
        if getattr(env.unwrapped, "action_mode", "virtual") != "virtual" or env.action_space.shape != (6,):
            raise ValueError("ResidualEnv needs the six virtual inputs (action_mode='virtual'), "
                             f"got action_mode={getattr(env.unwrapped, 'action_mode', None)!r}")
        base_space = env.observation_space
        if not (isinstance(base_space, spaces.Box) and base_space.shape == (N_OBS,)):
            raise ValueError(f"env must have the ({N_OBS},) QuadSMC-v0 observation, got {base_space}")
        self.base_env = env
        """The composed ``QuadSMC-v0`` env (as passed, possibly wrapped)."""
        self.expert = build_expert(expert, expert_kwargs, env.unwrapped.scenario)
        self.residual_scale, self.residual_weight, self.include_qhat, self.signal_bound = cfg
        self.residual_gate, self._gate_eps = check_residual_gate(residual_gate, self.expert)
        """The gate ``(lo, hi)`` of the residual (``None``: no gate)."""
        self.residual_guard = check_residual_guard(residual_guard, self.expert)
        """Whether the residual is dropped on axes where it would push ``sigma`` away from 0."""
        self.observation_space = residual_observation_space(base_space, self.include_qhat,
                                                            self.signal_bound)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        self._a_expert = np.zeros(6, dtype=np.float32)
        self._signals: dict[str, np.ndarray] = {}
        self._spec = None

    @property
    def spec(self):
        """The spec set by ``gym.make``, with ``max_episode_steps`` filled in (when unset) by
        the base env's (its scenario's ``duration / control_dt``)."""
        base = self.base_env.spec
        steps = base.max_episode_steps if base is not None else None
        if steps is None:
            steps = getattr(self._base, "max_episode_steps", None)
        return self._spec if steps is None else spec_with_horizon(self._spec, steps)

    @spec.setter
    def spec(self, value) -> None:
        self._spec = value

    # ---- the base env, read-only (what callers read through ``env.unwrapped``) -------------------
    @property
    def _base(self) -> Any:
        """The unwrapped base env (a :class:`~quadsmc_gym.env.QuadSMCEnv`)."""
        return self.base_env.unwrapped

    @property
    def scenario(self) -> Any:
        """The base env's :class:`~quadsmc_gym.scenarios.Scenario`."""
        return self._base.scenario

    @property
    def sim(self) -> Any:
        """The base env's :class:`~quadsmc_gym.simulator.Simulator`."""
        return self._base.sim

    @property
    def plant_params(self) -> Any:
        """The base env's plant parameters of the current episode."""
        return self._base.plant_params

    @property
    def action_mode(self) -> str:
        """The base env's action mode (always ``"virtual"``)."""
        return self._base.action_mode

    @property
    def control_dt(self) -> float:
        """The base env's control period [s] (``scenario.control_dt``)."""
        return float(self._base.scenario.control_dt)

    @property
    def time(self) -> float:
        """The base env's time [s]."""
        return self._base.time

    @property
    def state(self) -> np.ndarray:
        """Copy of the base env's true state (12, paper order)."""
        return self._base.state

    def physical_to_action(self, u: np.ndarray) -> np.ndarray:
        """The base env's inverse action map (physical inputs to the *applied* action ``a``)."""
        return self._base.physical_to_action(u)

    def action_to_physical(self, a: np.ndarray) -> np.ndarray:
        """The base env's action map (the *applied* action ``a`` to physical inputs)."""
        return self._base.action_to_physical(a)

    @property
    def render_mode(self) -> str | None:
        """The base env's render mode."""
        return self.base_env.render_mode

    @property
    def metadata(self) -> dict[str, Any]:
        """The base env's metadata (render modes and fps)."""
        return self.base_env.metadata

    # The residual env draws no random numbers: its generator is the base env's, seeded by
    # ``reset(seed=...)`` there (so ``env.unwrapped.np_random`` is the generator in use, as
    # the checker and docs/design.md expect).
    @property
    def np_random(self) -> np.random.Generator:
        """The base env's generator."""
        return self.base_env.np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self.base_env.np_random = value

    @property
    def np_random_seed(self) -> int | None:
        """The base env's seed."""
        return self.base_env.np_random_seed

    @property
    def _np_random(self) -> np.random.Generator | None:  # read by gymnasium's env checker
        return self._base._np_random

    # ---- expert -------------------------------------------------------------------------------
    def _expert_step(self, obs: np.ndarray) -> np.ndarray:
        """Call the expert on ``obs`` (as :class:`baselines.ControllerPolicy` does), store its
        clipped float32 action and signals, return the augmented observation."""
        base = self._base
        action_map = ((base.sim.action_trim, base.sim.action_half)
                      if type(base).physical_to_action is QuadSMCEnv.physical_to_action else None)
        aug, a_e, sig = expert_step(self.expert, np.asarray(obs).reshape(1, N_OBS),
                                    base.physical_to_action, self.observation_space,
                                    self.include_qhat, action_map=action_map)
        self._a_expert = a_e[0]
        self._signals = {name: v[0] for name, v in sig.items()}
        return aug[0]

    # ---- Gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the base env with ``seed`` and ``options`` (its own, e.g. ``state``,
        ``params``) and the expert; return the augmented observation and the base ``info``."""
        obs, info = self.base_env.reset(seed=seed, options=options)
        self.expert.reset(1)
        return self._expert_step(obs), info

    def step(self, action):
        a_r = check_action(action, (6,))
        if not np.all(np.isfinite(a_r)):
            raise ValueError(f"action must be finite, got {a_r}")
        a_r = np.clip(a_r, -1.0, 1.0)
        a_e = self._a_expert
        sig = self._signals
        gate = gate_values(sig.get("sigma"), self.residual_gate, self._gate_eps, a_r,
                           self.residual_guard)
        a_env = np.clip(a_e + self.residual_scale * (gate * a_r), -1.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = self.base_env.step(a_env)
        reward = float(reward) - self.residual_weight * float(sum_squares(a_r))
        info = dict(info)
        info["expert_action"] = a_e.copy()
        info["residual_action"] = a_r.astype(np.float32)
        info["applied_action"] = a_env
        for name in (*_SIGNALS, "Qhat"):
            info[f"expert_{name}"] = sig[name]
        exc = getattr(self.expert, "excursions", None)
        if exc is not None:
            info["expert_excursions"] = np.asarray(exc).reshape(6).copy()
        return self._expert_step(obs), reward, terminated, truncated, info

    def render(self):
        """The base env's :meth:`render` (the quadrotor's trajectory)."""
        return self.base_env.render()

    def close(self) -> None:
        """Close the base env (idempotent, as the base env's)."""
        self.base_env.close()




def make_residual_env(scenario: str = "paper-abrupt", *, expert=DEFAULT_EXPERT,
                      expert_kwargs: Mapping[str, Any] | None = None,
                      residual_scale: float = 0.2, residual_weight: float = 1e-3,
                      include_qhat: bool = True, signal_bound: float = 100.0,
                      residual_gate: Sequence[float] | None = None,
                      residual_guard: bool = False,
                      reward: RewardConfig | Mapping | None = None, **env_kwargs: Any) -> ResidualEnv:
    """Entry point of ``QuadSMC-Residual-v0``: a :class:`~quadsmc_gym.env.QuadSMCEnv` built
    with ``env_kwargs`` (``reward`` defaults to ``RewardConfig(action_weight=0)``, module
    docstring) composed into a :class:`ResidualEnv`."""
    if reward is None:
        reward = RewardConfig(action_weight=0.0)
    elif isinstance(reward, Mapping):  # a dict of fields: action_weight still defaults to 0
        reward = {"action_weight": 0.0, **reward}
    env = QuadSMCEnv(scenario, reward=reward, **env_kwargs)
    return ResidualEnv(env, expert, expert_kwargs, residual_scale=residual_scale,
                       residual_weight=residual_weight, include_qhat=include_qhat,
                       signal_bound=signal_bound, residual_gate=residual_gate,
                       residual_guard=residual_guard)


class SurvivalBonus(gym.RewardWrapper):
    r"""Reward shaping for *pure* RL: ``r' = r + alive_bonus`` each step, and
    ``- termination_penalty`` on the step that terminates (divergence).

    The base reward ``-sum w E^2 - c |a|^2`` is negative at every step, so an agent that
    diverges early collects *more* reward than one that keeps flying badly; a policy trained
    from scratch then learns to crash.  The bonus makes staying alive worth more than any
    tracking error inside the :class:`~quadsmc_gym.simulator.Limits` of a typical step, and
    the penalty makes termination the worst outcome.  Evaluation never uses this reward (the
    benchmark scores the recorded errors with :func:`baselines.metrics`).

    Parameters
    ----------
    env : gymnasium.Env
    alive_bonus : float >= 0
        Added to every step's reward.
    termination_penalty : float >= 0
        Subtracted on a terminating step.
    """

    def __init__(self, env: gym.Env, alive_bonus: float = 1.0,
                 termination_penalty: float = 100.0) -> None:
        super().__init__(env)
        for name, v in (("alive_bonus", alive_bonus), ("termination_penalty", termination_penalty)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SurvivalBonus.{name} must be in [0, inf), got {v!r}")
        self.alive_bonus = float(alive_bonus)
        self.termination_penalty = float(termination_penalty)
        self._terminated = False

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        r = float(reward) + self.alive_bonus - (self.termination_penalty if terminated else 0.0)
        return obs, r, terminated, truncated, info

    def reward(self, reward):  # required by RewardWrapper; step() above does the work
        return reward


def _check_scale(owner: str, name: str, value) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (6,)).copy() if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if arr.shape != (6,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{owner}.{name} must be a number or 6 numbers in (0, inf), got {value!r}")
    return arr


def _check_nonneg(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)
                                       and value >= 0):
        raise ValueError(f"{owner}.{name} must be in [0, inf), got {value!r}")
    return float(value)


class TrackingReward(gym.Wrapper):
    r"""Bounded tracking reward for *pure* RL (training only; the benchmark never scores it).

    .. math::

        r = \max\Big(r_{floor},\; 1 - \sum_i (E_i / s_i)^2 - w_r \sum_i \dot E_i^2\Big)
            + \frac{w_p}{6} \sum_i e^{-(E_i / p_i)^2} - P\,[\text{terminated}]

    with the true error ``E = q - q_d`` and its rate ``E' = q' - q_d'`` from ``info``
    (``state``, ``reference_velocity``), ``s`` = ``error_scale`` (one number or six: the error
    worth one unit of reward), ``w_r`` = ``rate_weight``.  Every alive step earns at most 1 and
    at least ``floor``, so an alive step is always worth more than a terminating one (``floor -
    P``); in discounted return flying on at the floor forever (``floor / (1 - gamma)``) beats
    terminating (``-P``) only if ``floor > -P (1 - gamma)`` (the shipped recipes' floor -1 is
    below -50 * 0.01 = -0.5: far from the reference, crashing can look better).  The reward
    has a gradient toward the reference at every distance (no plateau, unlike ``exp(-E^2)``),
    and a diverged step is worth ``floor - P`` (never NaN).  The rate term damps the motion: on
    the ``paper`` preset a negative angular rate below about -1.9 rad/s cannot be recovered
    (the printed friction ``-K_fa phi'^2``, docs/derivation.md M15).  The optional precision
    term (``precision_weight`` ``w_p`` > 0, ``precision_scale`` ``p``) adds up to ``w_p`` for
    errors well inside ``p``: the quadratic's gradient vanishes at the reference (``2 E /
    s^2``), the precision term's is largest at ``|E_i| = p_i / sqrt(2)``, so it rewards closing
    the last few centimetres; it is never negative, so an alive step still beats a terminating
    one.

    Parameters
    ----------
    env : gymnasium.Env
        A ``QuadSMC-v0`` env (its ``info`` has ``error``, ``state``, ``reference_velocity``).
    error_scale : float or 6 floats > 0
    rate_weight : float >= 0
    floor : float <= 1
        Lower bound of an alive step's reward.
    termination_penalty : float >= 0
        Subtracted on a terminating step.
    precision_weight : float >= 0
        Weight ``w_p`` of the precision term (0: none).
    precision_scale : float or 6 floats > 0
        Its error scale ``p`` per axis.
    """

    def __init__(self, env: gym.Env, error_scale=1.0, rate_weight: float = 0.0,
                 floor: float = -1.0, termination_penalty: float = 50.0,
                 precision_weight: float = 0.0, precision_scale=0.05) -> None:
        super().__init__(env)
        self.error_scale = _check_scale("TrackingReward", "error_scale", error_scale)
        self.rate_weight = _check_nonneg("TrackingReward", "rate_weight", rate_weight)
        self.termination_penalty = _check_nonneg("TrackingReward", "termination_penalty",
                                                 termination_penalty)
        if isinstance(floor, bool) or not (isinstance(floor, (int, float)) and math.isfinite(floor)
                                           and floor <= 1.0):
            raise ValueError(f"TrackingReward.floor must be in (-inf, 1], got {floor!r}")
        self.floor = float(floor)
        self.precision_weight = _check_nonneg("TrackingReward", "precision_weight",
                                              precision_weight)
        self.precision_scale = _check_scale("TrackingReward", "precision_scale", precision_scale)

    def tracking_reward(self, info: Mapping[str, Any]) -> float:
        """The alive part of the reward for one step's ``info``."""
        with np.errstate(all="ignore"):
            e = np.asarray(info["error"], dtype=float) / self.error_scale
            cost = float(np.sum(e * e))
            if self.rate_weight:
                rate = (np.asarray(info["state"], dtype=float)[1::2]
                        - np.asarray(info["reference_velocity"], dtype=float))
                cost += self.rate_weight * float(np.sum(rate * rate))
        if not math.isfinite(cost):
            return self.floor
        r = max(self.floor, 1.0 - cost)
        if self.precision_weight:
            q = np.asarray(info["error"], dtype=float) / self.precision_scale
            r += self.precision_weight * float(np.mean(np.exp(-q * q)))
        return r

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        r = self.tracking_reward(info) - (self.termination_penalty if terminated else 0.0)
        return obs, r, terminated, truncated, info


class EarlyTermination(gym.Wrapper):
    """Terminate a *training* episode well inside the env's :class:`Limits` (curriculum by
    termination: a policy learns from many short failures instead of long drifts).

    ``terminated`` becomes true when any ``|E_x|, |E_y|, |E_z|`` exceeds ``position_error``
    [m] or any ``|phi'|, |theta'|, |psi'|`` exceeds ``angular_rate`` [rad/s];
    ``info["termination_reason"]`` then names the bound.  ``None`` disables a bound.  The
    benchmark evaluates on the plain env (``experiments.evaluate`` applies no training
    wrapper), so this changes training only.
    """

    def __init__(self, env: gym.Env, position_error: float | None = None,
                 angular_rate: float | None = None) -> None:
        super().__init__(env)
        for name, v in (("position_error", position_error), ("angular_rate", angular_rate)):
            if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float))
                                                              and math.isfinite(v) and v > 0)):
                raise ValueError(f"EarlyTermination.{name} must be None or in (0, inf), got {v!r}")
        self.position_error = None if position_error is None else float(position_error)
        self.angular_rate = None if angular_rate is None else float(angular_rate)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if not terminated:
            reason = None
            with np.errstate(invalid="ignore"):
                if self.position_error is not None and not np.all(
                        np.abs(np.asarray(info["error"], dtype=float)[:3]) <= self.position_error):
                    reason = f"early termination: position error > {self.position_error:g} m"
                elif self.angular_rate is not None and not np.all(
                        np.abs(np.asarray(info["state"], dtype=float)[7::2]) <= self.angular_rate):
                    reason = f"early termination: angular rate > {self.angular_rate:g} rad/s"
            if reason is not None:
                terminated = True
                truncated = False
                info = dict(info)
                info["termination_reason"] = reason
        return obs, reward, terminated, truncated, info


def _seeded_generator(env: gym.Env, seed: int | None) -> np.random.Generator:
    """The env's ``np_random`` for a reset wrapper's own draws, seeded first (by a plain
    ``reset(seed=seed)``) when ``seed`` is given, so a seeded reset is reproducible."""
    if seed is not None:
        env.reset(seed=seed)
    return env.unwrapped.np_random


class ReferenceStateInit(gym.Wrapper):
    """Reference state initialisation (RSI, Peng et al., DeepMimic 2018) for *training*.

    With probability ``1 - default_probability`` a reset starts the episode at a random time
    ``t0 = k0 * control_dt``, ``k0`` uniform in ``[0, max_start_fraction * max_steps)``, in a
    state on the reference: ``q = q_d(t0) + N(0, position_std^2 | angle_std^2)`` and
    ``q' = q_d'(t0) + N(0, rate_std^2)`` (env ``reset(options={"start_step", "state"})``, the
    reference of the episode's scenario: for a mixture, of the component the reset draws);
    otherwise it is the scenario's own reset (``t = 0``, its ``z(0)``).  The agent then meets
    every phase of the reference from the first iterations instead of only the phases it
    has learned to survive to; with :class:`EarlyTermination` this is DeepMimic's pair of
    tricks for tracking tasks.  Uses only the reference (no controller).  Draws from the
    env's ``np_random`` after seeding, so a seeded reset is reproducible.  Explicit
    ``options`` given to :meth:`reset` are passed through unchanged (no RSI).
    """

    def __init__(self, env: gym.Env, max_start_fraction: float = 1.0,
                 default_probability: float = 0.2, position_std: float = 0.05,
                 angle_std: float = 0.05, rate_std: float = 0.05) -> None:
        super().__init__(env)
        if not (isinstance(max_start_fraction, (int, float)) and 0 < max_start_fraction <= 1):
            raise ValueError("ReferenceStateInit.max_start_fraction must be in (0, 1], got "
                             f"{max_start_fraction!r}")
        if not (isinstance(default_probability, (int, float)) and 0 <= default_probability <= 1):
            raise ValueError("ReferenceStateInit.default_probability must be in [0, 1], got "
                             f"{default_probability!r}")
        self.max_start_fraction = float(max_start_fraction)
        self.default_probability = float(default_probability)
        self.position_std = _check_nonneg("ReferenceStateInit", "position_std", position_std)
        self.angle_std = _check_nonneg("ReferenceStateInit", "angle_std", angle_std)
        self.rate_std = _check_nonneg("ReferenceStateInit", "rate_std", rate_std)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options:
            return self.env.reset(seed=seed, options=options)
        rng = _seeded_generator(self.env, seed)
        if rng.random() < self.default_probability:
            return self.env.reset()
        sc = self.env.unwrapped.scenario
        k0 = int(rng.integers(0, max(1, int(self.max_start_fraction * sc.max_steps))))
        std = np.array([self.position_std] * 3 + [self.angle_std] * 3)
        n_pos = rng.normal(0.0, 1.0, 6) * std
        n_rate = rng.normal(0.0, self.rate_std, 6)

        def on_reference(episode):  # the episode's reference (a mixture's drawn component)
            q, dq, _ = episode.reference.evaluate(k0 * episode.control_dt)
            z = np.empty(12)
            z[0::2] = q + n_pos
            z[1::2] = dq + n_rate
            return z

        return self.env.reset(options={"start_step": k0, "state": on_reference})


class ScenarioMix(gym.Wrapper):
    """Train on several scenarios that share the env's plant, reference and timing: each reset
    draws one of ``scenarios`` (with ``probabilities``, default uniform) from the env's
    ``np_random`` and starts the episode with that scenario's disturbance and initial state
    (``reset(options={"disturbance", "state"})``).

    E.g. ``("paper-nominal", "paper-abrupt")``: the two differ only in the disturbance and
    ``z(0)``.  Only those two are taken from the drawn scenario: the env keeps its own plant,
    timing and duration (e.g. a ``duration`` or ``params`` given to ``gym.make``).  A scenario
    with a different ``reference`` (another task) raises ``ValueError``.
    ``options`` given to :meth:`reset` win: the drawn scenario fills in only the
    ``"disturbance"`` / ``"state"`` they lack, so ``ReferenceStateInit(ScenarioMix(env))``
    starts on the reference at a random time under a drawn disturbance (ScenarioMix outside
    RSI would hand RSI explicit options and so turn RSI off).  Works on ``QuadSMC-v0`` and
    ``QuadSMC-Residual-v0`` (both forward reset options to the plant).
    """

    _SHARED = ("reference",)

    def __init__(self, env: gym.Env, scenarios=("paper-nominal", "paper-abrupt"),
                 probabilities=None) -> None:
        super().__init__(env)
        from .scenarios import get_scenario

        if isinstance(scenarios, str) or not scenarios:
            raise ValueError(f"ScenarioMix.scenarios must be a non-empty list of scenario names, "
                             f"got {scenarios!r}")
        base = env.unwrapped.scenario
        self.scenarios = [get_scenario(s) if isinstance(s, str) else s for s in scenarios]
        for sc in self.scenarios:
            for name in self._SHARED:
                if getattr(sc, name) != getattr(base, name):
                    raise ValueError(f"ScenarioMix: scenario {sc.name!r} has a different {name} "
                                     f"from the env's {base.name!r}; only the disturbance and "
                                     "the initial state may differ")
        n = len(self.scenarios)
        p = np.full(n, 1.0 / n) if probabilities is None else np.asarray(probabilities, float)
        if p.shape != (n,) or not np.all(np.isfinite(p)) or np.any(p < 0) or \
                not math.isclose(float(p.sum()), 1.0, rel_tol=1e-9):
            raise ValueError(f"ScenarioMix.probabilities must be {n} numbers >= 0 summing to 1, "
                             f"got {probabilities!r}")
        self.probabilities = p

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        if "disturbance" in options and "state" in options:
            return self.env.reset(seed=seed, options=options)
        rng = _seeded_generator(self.env, seed)
        sc = self.scenarios[int(rng.choice(len(self.scenarios), p=self.probabilities))]
        if "disturbance" not in options:
            options["disturbance"] = sc.disturbance
        if "state" not in options:
            options["state"] = sc.sample_initial_state(rng)
        return self.env.reset(options=options)
