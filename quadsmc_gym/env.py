"""``QuadSMC-v0``: the disturbed 6-DoF quadrotor of Alattas et al. (2022) as a Gymnasium env."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import error, spaces

from ._layout import (
    N_OBS,
    O_DDREF,
    O_DIST,
    O_DREF,
    O_ERR,
    O_NSAT,
    O_OBS,
    O_REF,
    O_REWARD,
    O_ROTOR,
    O_STATUS,
    O_U,
    OBS,
    TERMINATION_REASONS,
)
from ._validate import integer, real_array
from .params import QuadParams, get_preset
from .render import HumanWindow, render_fps, renderer_for
from .scenarios import Scenario, get_scenario
from .simulator import ACTION_MODES, ActionBounds, Limits, RewardConfig, Simulator

__all__ = ["QuadSMCEnv", "ACTION_MODES"]
RENDER_MODES = ("rgb_array",)
#: Render modes of the single env (``human``: a matplotlib window, see :mod:`quadsmc_gym.render`).
ENV_RENDER_MODES = ("human", "rgb_array")

_REASONS = np.array([TERMINATION_REASONS[s] for s in range(len(TERMINATION_REASONS))], dtype=object)


def build_scenario(scenario, params: str | QuadParams | None,
                   sim_dt: float | None, control_dt: float | None,
                   duration: float | None, model_params: str | QuadParams | None = None
                   ) -> Scenario:
    """The scenario (a name, :class:`Scenario`, mapping or scenario file) with the env's
    overrides applied (each validated by ``Scenario``).  ``params`` replaces the vehicle
    (plant and nominal model), ``model_params`` then the nominal model alone."""
    over: dict[str, Any] = {}
    if params is not None:
        over["params"] = get_preset(params)
        over["model_params"] = over["params"]
    if model_params is not None:
        over["model_params"] = get_preset(model_params)
    if duration is not None:
        over["duration"] = duration
    over["sim_dt"] = 1e-3 if sim_dt is None else sim_dt
    over["control_dt"] = 1e-2 if control_dt is None else control_dt
    return get_scenario(scenario, **over)


# ---- pieces shared by QuadSMCEnv and QuadSMCVectorEnv (one definition of each) ----------------
def check_modes(action_mode: str, render_mode: str | None,
                render_modes: tuple[str, ...] = RENDER_MODES) -> None:
    """``ValueError`` unless ``action_mode`` is in :data:`ACTION_MODES` and ``render_mode`` is
    ``None`` or in ``render_modes``."""
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be None or one of {list(render_modes)}, got {render_mode!r}")


def make_spaces(sim: Simulator) -> tuple[spaces.Box, spaces.Box]:
    """The (single-env) observation and action spaces of ``sim``'s limits."""
    high = sim.limits.observation_high().astype(np.float32)
    return (spaces.Box(-high, high, dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(sim.n_actions,), dtype=np.float32))


def observation(out: np.ndarray) -> np.ndarray:
    """The float32 observation of kernel output rows ``out`` ``(..., N_OUT)`` -> ``(..., 33)``."""
    return out[..., O_OBS : O_OBS + N_OBS].astype(np.float32)


def termination_reason(status):
    """``info["termination_reason"]`` of a status code (``None`` or a str), or an object array
    of them for an array of codes."""
    if np.ndim(status) == 0:
        return TERMINATION_REASONS[int(status)]
    return _REASONS[np.asarray(status).astype(np.intp)]


def info_from_output(out: np.ndarray, time, state: np.ndarray,
                     rotor: bool = False) -> dict[str, Any]:
    """The ``info`` dict of kernel output rows ``out`` ``(..., N_OUT)`` at ``time`` ``(...)``
    with true state ``state`` ``(..., 12)``: one row gives the single env's info, ``N`` rows
    the vector env's batched arrays.  ``rotor``: rotor mode (adds ``rotor_speeds``; the
    saturation fraction is over the four rotors)."""
    n_act = 4.0 if rotor else 6.0
    info = {
        "time": time,
        "state": state,
        "reference": out[..., O_REF : O_REF + 6],
        "reference_velocity": out[..., O_DREF : O_DREF + 6],
        "reference_acceleration": out[..., O_DDREF : O_DDREF + 6],
        "input": out[..., O_U : O_U + 6],
        "error": out[..., O_ERR : O_ERR + 6],
        "disturbance": out[..., O_DIST : O_DIST + 6],
        "saturation_fraction": (float(out[O_NSAT]) if out.ndim == 1 else out[..., O_NSAT]) / n_act,
        "termination_reason": termination_reason(out[..., O_STATUS]),
    }
    if rotor:
        info["rotor_speeds"] = out[..., O_ROTOR : O_ROTOR + 4]
    return info


def check_obs_noise(std) -> np.ndarray:
    """``obs_noise_std`` as a ``(33,)`` array (a scalar or 33 values, finite, ``>= 0``)."""
    return real_array("obs_noise_std", std, (N_OBS,), scalar=True, low=0.0)


def check_input_delay(input_delay) -> int | None:
    """``input_delay`` as 0 or 1 (control steps), or ``None`` (the scenario's)."""
    if input_delay is None:
        return None
    return integer("input_delay (control steps)", input_delay, low=0, high=1)


def check_action(action, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``action`` as a float64 array of ``shape``: real numbers only (complex, object, bool
    and string arrays are refused, never converted).  Finiteness is checked by the simulator,
    which changes nothing on a NaN or inf."""
    try:
        a = np.asarray(action)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers with shape {shape}, got "
                         f"{action!r}") from None
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be real numbers (a float array) with shape {shape}, got "
                         f"dtype {a.dtype}: {action!r}")
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a.astype(np.float64)


RESET_OPTIONS = ("state", "disturbance", "params", "start_step")
"""Keys of ``reset(options=...)`` of :class:`QuadSMCEnv` (the vector env adds ``reset_mask``)."""


def check_reset_options(options, allowed: tuple[str, ...] = RESET_OPTIONS) -> dict[str, Any]:
    """``options`` as a dict (``{}`` for ``None``); ``ValueError`` unless it is a mapping whose
    keys are all in ``allowed`` (a misspelt option is an error, not ignored)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a dict with keys in {list(allowed)} (or None), "
                         f"got {type(options).__name__} {options!r}")
    unknown = [k for k in options if k not in allowed]
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; allowed keys: {list(allowed)}")
    return dict(options)


def spec_with_horizon(spec, max_episode_steps: int):
    """``spec`` with ``max_episode_steps`` filled in (when unset) by the env's own horizon."""
    if spec is None or spec.max_episode_steps is not None:
        return spec
    return dataclasses.replace(spec, max_episode_steps=int(max_episode_steps))


def add_obs_noise(obs: np.ndarray, std: np.ndarray, high: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """``clip(obs + std * N(0, 1), -high, high)`` as float32, one draw of ``obs.shape`` from
    ``rng`` (the observation noise of ``obs_noise_std``)."""
    noise = std * rng.standard_normal(obs.shape)
    return np.clip(obs + noise, -high, high).astype(np.float32)


def hover_input(sim: Simulator) -> np.ndarray:
    """The physical hover input of ``sim``'s nominal model: ``u = (0, 0, M g, 0, 0, 0)``,
    or in rotor mode ``w_i = sqrt(M g / (4 K_p))``."""
    params = sim.scenario.model
    if sim.action_mode == "rotor":
        from .rotor import hover_rotor_speed

        return np.full(sim.n_actions, hover_rotor_speed(params))
    return np.array([0.0, 0.0, params.hover_thrust, 0.0, 0.0, 0.0])


def render_record(time, state: np.ndarray, out: np.ndarray) -> np.ndarray:
    """History row(s) ``[t, x, y, z, x_d, y_d, z_d, E(6)]`` drawn by :func:`render.render_rgb`."""
    t = np.asarray(time, dtype=float)[..., None]
    return np.concatenate([t, state[..., 0:6:2], out[..., O_REF : O_REF + 3],
                           out[..., O_ERR : O_ERR + 6]], axis=-1)


class QuadSMCEnv(gym.Env):
    r"""Tracking control of the disturbed 6-DoF quadrotor of Alattas et al., Sensors 2022.

    ## Description
    The plant is eq. (1)/(6) of the paper: position ``(x, y, z)`` and attitude
    ``(phi, theta, psi)`` driven by six "virtual" inputs ``(u_x, u_y, u_z, u_phi, u_theta,
    u_psi)`` (Remark 1), with a matched disturbance ``Delta_i(t)`` on each acceleration.  The
    task is to track the scenario's reference (by default the paper's Section 5 reference
    under the abrupt disturbance of Section 5.2).  Integration is fixed-step RK4 at
    ``sim_dt`` with the input held over each ``control_dt`` (zero-order hold).

    ## Action Space
    ``Box(-1, 1, (6,), float32)``, mapped affinely onto the physical bounds of
    :class:`~quadsmc_gym.simulator.ActionBounds`: ``u = (lo + hi)/2 + a (hi - lo)/2``, so
    ``a = 0`` is hover (for the default ``thrust_to_weight = 2``).  Out-of-range actions are
    clipped; NaN/inf raise ``ValueError`` and leave the state unchanged, and so do actions
    that are not real numbers (complex, object, bool or string arrays: never converted).

    | index | input   | default range (``paper`` preset)                              |
    |-------|---------|---------------------------------------------------------------|
    | 0, 1  | u_x,u_y | [-1, 1] (thrust direction components)                         |
    | 2     | u_z     | [0, 2 M g] N                                                  |
    | 3, 4  | u_phi,u_theta | +-50 I/D (angular acceleration authority 50 rad/s^2)    |
    | 5     | u_psi   | +-50 I_zz/C_D                                                 |

    ``action_mode="rotor"``: ``Box(-1, 1, (4,), float32)``, the rotor speeds mapped affinely
    onto the preset's ``rotor_speed_limits``: ``w_i = (w_min + w_max)/2 + a_i (w_max -
    w_min)/2`` (``reference``: [20, 283] rad/s; hover ``w_h = sqrt(M g / (4 K_p))`` = 199.85
    rad/s is ``a = 0.368``).  Eq. (2) with ``K_p = lift_factor`` gives ``u_z, u_phi, u_theta,
    u_psi`` and ``Omega_bar`` (gyroscopic terms active); ``u_x, u_y`` are the thrust direction
    of the attitude, re-evaluated at every RK4 stage (:mod:`quadsmc_gym.rotor`,
    docs/derivation.md "Rotor mode").  It needs ``params.lift_factor`` and
    ``params.rotor_speed_limits`` (``ValueError`` for the ``paper`` preset).

    ## Observation Space
    ``Box(-high, high, (33,), float32)``, each entry clipped to its bound
    (:meth:`Limits.observation_high`); all six-vectors in axis order (x, y, z, phi, theta, psi).

    | slice   | quantity                          | bound                            |
    |---------|-----------------------------------|----------------------------------|
    | 0:6     | tracking error E = q - q_d (eq. 7)| position_error m / 4 pi rad      |
    | 6:12    | error rate E'                     | 2 speed / 2 angular_rate         |
    | 12:18   | integral of E (clipped)           | error_integral                   |
    | 18:24   | reference rate q_d'               | 1e3                              |
    | 24:30   | reference acceleration q_d''      | 1e3                              |
    | 30:33   | attitude (phi, theta, psi)        | tilt, tilt, 4 pi                 |

    The disturbance is not observed (a controller never sees it).

    ## Rewards
    ``r = -sum_i w_i E_i^2 - c |a|^2`` at the end of each control step
    (:class:`~quadsmc_gym.simulator.RewardConfig`; default ``w = 1``, ``c = 0.01``).  In rotor
    mode the action term is ``c |a - a_h|^2``, ``a_h`` the normalised hover speed, so that in
    both modes it penalises the deviation from hover.

    ## Starting State
    The scenario's ``z(0)`` (``paper-abrupt``: ``[0.5, 0.1] x 6``), plus Gaussian noise of the
    scenario's ``initial_noise`` drawn from ``self.np_random`` (0 for the paper scenarios).
    Random disturbance families are drawn at reset from ``self.np_random`` as well.
    ``reset(options=...)`` may set ``state`` (12 values, the paper's order, or a callable
    ``state(scenario)`` returning them for the episode's scenario, e.g. a mixture's drawn
    component), ``disturbance``,
    ``params`` (the plant) and ``start_step`` (an int in ``[0, max_steps)``: the episode starts
    at ``t = start_step * control_dt`` and still ends at the scenario's duration; used by
    :class:`~quadsmc_gym.wrappers.ReferenceStateInit`).  ``options`` must be a dict (or
    ``None``); any other key raises ``ValueError`` listing these four, and so does a value of
    the wrong kind (a ``state`` of another shape or with NaN/inf, a ``disturbance`` without
    ``sample(rng)``, ``params`` that are not a ``QuadParams``, a ``start_step`` out of range).

    ## Episode End
    * ``terminated``: the state is non-finite or leaves :class:`Limits` (position error,
      speed, tilt, angular rate); ``info["termination_reason"]`` says which.
    * ``truncated``: the scenario's duration is reached, after :attr:`max_episode_steps` =
      ``duration / control_dt`` control steps (20 s: 2000 steps at 100 Hz).  The env truncates
      itself, so the limit is right for every ``duration`` and ``control_dt``, and reports it
      as its ``spec.max_episode_steps`` (``gym.make("QuadSMC-v0").spec.max_episode_steps ==
      2000``, ``1000`` with ``control_dt=0.02``), which is what
      :class:`gymnasium.wrappers.TimeAwareObservation` reads.  ``gym.make(...,
      max_episode_steps=N)`` adds Gymnasium's ``TimeLimit``: episodes end after ``min(N,
      duration / control_dt)`` steps; an episode never runs past its scenario's duration, so
      for longer episodes pass ``duration`` (e.g. ``duration=30`` gives 3000 steps).
    * ``step()`` before the first ``reset()``, or after an episode ended (terminated or
      truncated), raises :class:`gymnasium.error.ResetNeeded` (also without ``gym.make``'s
      ``OrderEnforcing``).

    ## Arguments
    ``gym.make("QuadSMC-v0", scenario="paper-abrupt", params=None, sim_dt=1e-3,
    control_dt=1e-2, duration=None, bounds=ActionBounds(), reward=RewardConfig(),
    limits=Limits(), action_mode="virtual", randomize=None, obs_noise_std=0.0,
    input_delay=None, render_mode=None, model_params=None)``.
    ``scenario`` is a registered name (:func:`~quadsmc_gym.scenarios.scenario_names`), a
    :class:`~quadsmc_gym.scenarios.Scenario`, a mapping of its fields
    (:meth:`~quadsmc_gym.scenarios.Scenario.from_dict`) or the path of a YAML / JSON scenario
    file (:func:`~quadsmc_gym.scenarios.load_scenario`); ``params`` a preset name or
    :class:`~quadsmc_gym.params.QuadParams` replacing the vehicle (plant and nominal model).
    ``bounds``, ``reward`` and ``limits`` also accept a dict of their fields (e.g.
    ``limits={"angular_rate": 10.0}``, so they can be set from YAML/JSON ``env_kwargs``); an
    unknown field raises ``ValueError``.  ``duration`` must be a whole number of control steps
    (``duration / control_dt`` within a relative ``1e-9``).  Every argument is checked on
    construction: a value of the wrong type (``duration="20"``, ``True`` for a number, a
    sequence of the wrong length) or out of range raises ``ValueError`` naming the field and
    what it expects.
    ``action_mode``: ``"virtual"`` (six inputs, the paper's) or ``"rotor"`` (see Action Space).

    Beyond the paper (robustness studies; the defaults leave the env exactly as without them):

    * ``randomize``: domain randomisation of the plant, relative uniform half-widths in
      ``[0, 1)``, e.g. ``{"mass": 0.1, "inertia": 0.2, "drag": 0.5}``, drawn at each reset
      from ``self.np_random`` (:mod:`quadsmc_gym.randomization`).  ``reset(options={"params":
      QuadParams(...)})`` sets the plant of one episode instead.  Only the plant changes: the
      action map and bounds stay nominal, and a controller keeps its own nominal model.
      :attr:`plant_params` is the current plant.
    * ``obs_noise_std``: Gaussian noise of this standard deviation (a scalar or 33 values, in
      the observation's units) added to every observation (reset and step), drawn from
      ``self.np_random``, then clipped to the observation bounds.  ``info`` stays true.
    * The scenario's ``sensor_noise`` (:class:`~quadsmc_gym.scenarios.SensorNoise`): Gaussian
      noise on the measured state (position, velocity, attitude, rate), drawn from
      ``self.np_random`` at reset and every step; ``E``, ``E'``, the error integral and the
      attitude of the observation are all computed from that one measurement (the reward and
      termination use the true state).  ``info["measured_state"]`` is the measurement.
      ``obs_noise_std`` then adds its own noise on top.
    * ``model_params``: the nominal model (action map, input bounds, hover input) when it
      differs from the plant; default the scenario's (:attr:`Scenario.model`).
    * ``input_delay``: 0 or 1 control steps (``None``: the scenario's
      :attr:`~quadsmc_gym.scenarios.Scenario.input_delay`, for a mixture the episode's
      component's).  With 1 the action given at step ``k`` is applied over ``[t_{k+1},
      t_{k+2})``; over the first interval the hover action is applied (``u_z = M g``, or
      ``w_h`` in rotor mode).  ``info["input"]`` is the applied input.

    ``info`` (every step): ``time``, ``state`` (true, 12), ``reference``,
    ``reference_velocity``, ``reference_acceleration``, ``input`` (applied physical u),
    ``error``, ``disturbance`` (at ``time``), ``saturation_fraction``,
    ``termination_reason``; in rotor mode also ``rotor_speeds`` (applied ``w_1..w_4``
    [rad/s]), and ``input`` holds eq. (2)'s inputs with the thrust direction at the start of
    the step.

    ## Version History
    * v0: initial version; ``action_mode="rotor"`` added.
    """

    metadata = {"render_modes": list(ENV_RENDER_MODES), "render_fps": 100}
    """``render_fps`` is ``1 / control_dt`` of the instance (one frame per control step plays in
    real time); the class value is that of the default 10 ms."""

    def __init__(self, scenario: str | Scenario = "paper-abrupt", *,
                 params: str | QuadParams | None = None, sim_dt: float | None = None,
                 control_dt: float | None = None, duration: float | None = None,
                 bounds: ActionBounds | Mapping | None = None,
                 reward: RewardConfig | Mapping | None = None,
                 limits: Limits | Mapping | None = None, action_mode: str = "virtual",
                 randomize: dict[str, float] | None = None,
                 obs_noise_std: float | np.ndarray = 0.0, input_delay: int | None = None,
                 render_mode: str | None = None,
                 model_params: str | QuadParams | None = None) -> None:
        check_modes(action_mode, render_mode, ENV_RENDER_MODES)
        self.scenario = build_scenario(scenario, params, sim_dt, control_dt, duration,
                                       model_params)
        self.action_mode = action_mode
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": render_fps(self.scenario.control_dt)}
        self._renderer = None
        self._window = None
        self.sim = Simulator(self.scenario, 1, bounds=bounds, reward=reward, limits=limits,
                             action_mode=action_mode, randomize=randomize)
        self._rotor = action_mode == "rotor"
        self.observation_space, self.action_space = make_spaces(self.sim)
        self.obs_noise_std = check_obs_noise(obs_noise_std)
        self._noisy = bool(np.any(self.obs_noise_std > 0))
        self._sensor = self.scenario.sensor_noise if self.scenario.sensor_noise.active else None
        self._measured: np.ndarray | None = None
        self._integ_m = np.zeros(6)
        self._obs_high = self.observation_space.high
        self._delay_arg = check_input_delay(input_delay)
        self.input_delay = (self.scenario.input_delay if self._delay_arg is None
                            else self._delay_arg)
        """The input delay of the current episode [control steps]."""
        self._hover_action = self.physical_to_action(hover_input(self.sim))
        self._pending = self._hover_action.copy()
        self._max_steps = self.scenario.max_steps
        self._control_dt = float(self.scenario.control_dt)
        self._history: list[np.ndarray] = []
        self._rendered = 0
        self._last = None
        self._needs_reset = True  # before the first reset and after an episode ended
        self._spec = None

    # ---- Gymnasium API ------------------------------------------------------------------------
    @property
    def max_episode_steps(self) -> int:
        """Control steps after which the env truncates itself: ``duration / control_dt`` of
        its scenario (2000 for the default 20 s at 100 Hz)."""
        return self._max_steps

    @property
    def spec(self):
        """The :class:`~gymnasium.envs.registration.EnvSpec` set by ``gym.make``, with
        ``max_episode_steps`` = :attr:`max_episode_steps` when ``gym.make`` set none (so
        ``TimeAwareObservation`` and other readers of the time limit see the env's own)."""
        return spec_with_horizon(self._spec, self._max_steps)

    @spec.setter
    def spec(self, value) -> None:
        self._spec = value

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = check_reset_options(options)
        super().reset(seed=seed)
        self.sim.reset_env(0, self.np_random, state=options.get("state"),
                           disturbance=options.get("disturbance"), params=options.get("params"),
                           start_step=options.get("start_step", 0))
        self._needs_reset = False
        if self._delay_arg is None:
            self.input_delay = self.sim.episode_scenarios[0].input_delay
        if self.scenario.is_mixture:  # the renderer draws the episode's reference
            self._renderer = None
        self._integ_m[:] = 0.0
        out = self.sim.observe()[0]
        self._last = out
        self._pending = self._hover_action.copy()
        if self.render_mode is not None:
            self._history = [self._record(out)]
            self._rendered = 0
            if self._renderer is not None:
                self._renderer.reset()
            if self.render_mode == "human":
                self.render()
        return self._observation(out), self._info(out)

    def step(self, action):
        if self._needs_reset:
            raise error.ResetNeeded(
                "QuadSMCEnv.step() needs reset(): call reset() before the first step and after "
                "an episode ended (terminated or truncated)")
        n_act = self.sim.n_actions
        a = check_action(action, (n_act,))
        if self.input_delay:
            if not np.all(np.isfinite(a)):
                raise ValueError("action contains NaN or inf; the state was not changed")
            a, self._pending = self._pending, a.copy()
        out = self.sim.step(a.reshape(1, n_act))[0]
        self._last = out
        status = int(out[O_STATUS])
        terminated = status != 0
        truncated = (not terminated) and int(self.sim.k[0]) >= self._max_steps
        self._needs_reset = terminated or truncated
        if self.render_mode is not None:
            self._history.append(self._record(out))
            if self.render_mode == "human":
                self.render()
        return (self._observation(out, stepped=True), float(out[O_REWARD]), terminated,
                truncated, self._info(out))

    def _observation(self, out: np.ndarray, stepped: bool = False) -> np.ndarray:
        if self._sensor is not None:
            obs = self._measured_observation(out, stepped)
        else:
            obs = observation(out)
        if self._noisy:
            obs = add_obs_noise(obs, self.obs_noise_std, self._obs_high, self.np_random)
        return obs

    def _measured_observation(self, out: np.ndarray, stepped: bool) -> np.ndarray:
        """The observation of the measured state ``z_m = z + n`` (``Scenario.sensor_noise``):
        ``E``, ``E'``, the integral (the kernel's rectangle rule and clip, on the measured
        ``E``) and the attitude all from ``z_m``."""
        zm = self._sensor.measure(self.sim.z[0], self.np_random)
        self._measured = zm
        obs = out[O_OBS : O_OBS + N_OBS].copy()
        e = zm[0::2] - out[O_REF : O_REF + 6]
        if stepped:
            lim = self.sim.limits.error_integral
            self._integ_m = np.clip(self._integ_m + e * self._control_dt, -lim, lim)
        obs[OBS["error"]] = e
        obs[OBS["error_rate"]] = zm[1::2] - out[O_DREF : O_DREF + 6]
        obs[OBS["error_integral"]] = self._integ_m
        obs[OBS["attitude"]] = zm[6::2]
        obs = np.nan_to_num(obs, nan=0.0)
        return np.clip(obs, -self._obs_high, self._obs_high).astype(np.float32)

    def _info(self, out: np.ndarray) -> dict[str, Any]:
        info = info_from_output(out, self.time, self.sim.z[0].copy(), self._rotor)
        if self._sensor is not None:
            info["measured_state"] = self._measured.copy()
        return info

    # ---- helpers for controllers and wrappers ---------------------------------------------------
    @property
    def time(self) -> float:
        return int(self.sim.k[0]) * self._control_dt

    @property
    def plant_params(self) -> QuadParams:
        """The plant parameters of the current episode (``reset`` option or randomised)."""
        return self.sim.plant_params[0]

    @property
    def state(self) -> np.ndarray:
        """Copy of the true state (12, paper order)."""
        return self.sim.z[0].copy()

    def physical_to_action(self, u: np.ndarray) -> np.ndarray:
        """Inverse of the action map (unclipped): ``a = (u - trim) / half``; ``u`` the six
        inputs, or in rotor mode the four rotor speeds [rad/s]."""
        return (np.asarray(u, dtype=float) - self.sim.action_trim) / self.sim.action_half

    def action_to_physical(self, a: np.ndarray) -> np.ndarray:
        """The action map ``trim + half * clip(a, -1, 1)`` (rotor speeds in rotor mode)."""
        return self.sim.action_trim + self.sim.action_half * np.clip(np.asarray(a, dtype=float), -1, 1)

    # ---- rendering ------------------------------------------------------------------------------
    def _record(self, out: np.ndarray) -> np.ndarray:
        return render_record(self.time, self.sim.z[0], out)

    def render(self):
        """``rgb_array``: the frame of the episode so far, ``(480, 800, 3)`` uint8 (see
        :mod:`quadsmc_gym.render`).  ``human``: refresh the window (called by ``reset`` and
        ``step``; returns None)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._history:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            self._renderer = renderer_for(self.sim.episode_scenarios[0])
        if self.render_mode == "human":
            if self._window is None:
                self._window = HumanWindow(title=f"QuadSMC: {self.scenario.name}")
            if not self._window.due(self.time):
                return None
            if self._window.headless:  # nothing to show: keep the pacing, skip the drawing
                self._window.show(None, self.time)
                return None
        self._renderer.append(np.asarray(self._history[self._rendered:]))
        self._rendered = len(self._history)
        frame = self._renderer.frame()
        if self.render_mode == "human":
            self._window.show(frame, self.time)
            return None
        return frame

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
        self._history = []
