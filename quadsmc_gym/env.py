"""``QuadSMC-v0``: the disturbed 6-DoF quadrotor of Alattas et al. (2022) as a Gymnasium env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._layout import (
    N_OBS,
    O_DIST,
    O_ERR,
    O_NSAT,
    O_OBS,
    O_REF,
    O_DREF,
    O_DDREF,
    O_REWARD,
    O_STATUS,
    O_U,
    TERMINATION_REASONS,
)
from .params import QuadParams, get_preset
from .scenarios import Scenario, get_scenario
from .simulator import ActionBounds, Limits, RewardConfig, Simulator

__all__ = ["QuadSMCEnv", "ACTION_MODES"]

ACTION_MODES = ("virtual",)
RENDER_MODES = ("rgb_array",)

_REASONS = np.array([TERMINATION_REASONS[s] for s in range(len(TERMINATION_REASONS))], dtype=object)


def build_scenario(scenario: str | Scenario, params: str | QuadParams | None,
                   sim_dt: float | None, control_dt: float | None,
                   duration: float | None) -> Scenario:
    """The scenario with the env's overrides applied (each validated by ``Scenario``)."""
    over: dict[str, Any] = {}
    if params is not None:
        over["params"] = get_preset(params)
    if duration is not None:
        over["duration"] = duration
    over["sim_dt"] = 1e-3 if sim_dt is None else sim_dt
    over["control_dt"] = 1e-2 if control_dt is None else control_dt
    return get_scenario(scenario, **over)


# ---- pieces shared by QuadSMCEnv and QuadSMCVectorEnv (one definition of each) ----------------
def check_modes(action_mode: str, render_mode: str | None) -> None:
    """``ValueError`` unless ``action_mode`` is in :data:`ACTION_MODES` and ``render_mode`` is
    ``None`` or in :data:`RENDER_MODES`."""
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")


def make_spaces(sim: Simulator) -> tuple[spaces.Box, spaces.Box]:
    """The (single-env) observation and action spaces of ``sim``'s limits."""
    high = sim.limits.observation_high().astype(np.float32)
    return (spaces.Box(-high, high, dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32))


def observation(out: np.ndarray) -> np.ndarray:
    """The float32 observation of kernel output rows ``out`` ``(..., N_OUT)`` -> ``(..., 33)``."""
    return out[..., O_OBS : O_OBS + N_OBS].astype(np.float32)


def termination_reason(status):
    """``info["termination_reason"]`` of a status code (``None`` or a str), or an object array
    of them for an array of codes."""
    if np.ndim(status) == 0:
        return TERMINATION_REASONS[int(status)]
    return _REASONS[np.asarray(status).astype(np.intp)]


def info_from_output(out: np.ndarray, time, state: np.ndarray) -> dict[str, Any]:
    """The ``info`` dict of kernel output rows ``out`` ``(..., N_OUT)`` at ``time`` ``(...)``
    with true state ``state`` ``(..., 12)``: one row gives the single env's info, ``N`` rows
    the vector env's batched arrays."""
    return {
        "time": time,
        "state": state,
        "reference": out[..., O_REF : O_REF + 6],
        "reference_velocity": out[..., O_DREF : O_DREF + 6],
        "reference_acceleration": out[..., O_DDREF : O_DDREF + 6],
        "input": out[..., O_U : O_U + 6],
        "error": out[..., O_ERR : O_ERR + 6],
        "disturbance": out[..., O_DIST : O_DIST + 6],
        "saturation_fraction": (float(out[O_NSAT]) if out.ndim == 1 else out[..., O_NSAT]) / 6.0,
        "termination_reason": termination_reason(out[..., O_STATUS]),
    }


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
    clipped; NaN/inf raise ``ValueError`` and leave the state unchanged.

    | index | input   | default range (``paper`` preset)                              |
    |-------|---------|---------------------------------------------------------------|
    | 0, 1  | u_x,u_y | [-1, 1] (thrust direction components)                         |
    | 2     | u_z     | [0, 2 M g] N                                                  |
    | 3, 4  | u_phi,u_theta | +-50 I/D (angular acceleration authority 50 rad/s^2)    |
    | 5     | u_psi   | +-50 I_zz/C_D                                                 |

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
    (:class:`~quadsmc_gym.simulator.RewardConfig`; default ``w = 1``, ``c = 0.01``).

    ## Starting State
    The scenario's ``z(0)`` (``paper-abrupt``: ``[0.5, 0.1] x 6``), plus Gaussian noise of the
    scenario's ``initial_noise`` drawn from ``self.np_random`` (0 for the paper scenarios).
    Random disturbance families are drawn at reset from ``self.np_random`` as well.

    ## Episode End
    * ``terminated``: the state is non-finite or leaves :class:`Limits` (position error,
      speed, tilt, angular rate); ``info["termination_reason"]`` says which.
    * ``truncated``: the scenario's duration is reached (20 s: 2000 steps at 100 Hz).  The env
      truncates itself so that it is right for every ``control_dt``.

    ## Arguments
    ``gym.make("QuadSMC-v0", scenario="paper-abrupt", params=None, sim_dt=1e-3,
    control_dt=1e-2, duration=None, bounds=ActionBounds(), reward=RewardConfig(),
    limits=Limits(), action_mode="virtual", render_mode=None)``.
    ``scenario`` is a registered name (:func:`~quadsmc_gym.scenarios.scenario_names`) or a
    :class:`~quadsmc_gym.scenarios.Scenario`; ``params`` a preset name or
    :class:`~quadsmc_gym.params.QuadParams` replacing the plant.

    ``info`` (every step): ``time``, ``state`` (true, 12), ``reference``,
    ``reference_velocity``, ``reference_acceleration``, ``input`` (applied physical u),
    ``error``, ``disturbance`` (at ``time``), ``saturation_fraction``,
    ``termination_reason``.

    ## Version History
    * v0: initial version.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 25}

    def __init__(self, scenario: str | Scenario = "paper-abrupt", *,
                 params: str | QuadParams | None = None, sim_dt: float | None = None,
                 control_dt: float | None = None, duration: float | None = None,
                 bounds: ActionBounds | None = None, reward: RewardConfig | None = None,
                 limits: Limits | None = None, action_mode: str = "virtual",
                 render_mode: str | None = None) -> None:
        check_modes(action_mode, render_mode)
        self.scenario = build_scenario(scenario, params, sim_dt, control_dt, duration)
        self.action_mode = action_mode
        self.render_mode = render_mode
        self.sim = Simulator(self.scenario, 1, bounds=bounds, reward=reward, limits=limits)
        self.observation_space, self.action_space = make_spaces(self.sim)
        self._max_steps = self.scenario.max_steps
        self._control_dt = float(self.scenario.control_dt)
        self._history: list[np.ndarray] = []
        self._last = None

    # ---- Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        self.sim.reset_env(0, self.np_random, state=options.get("state"),
                           disturbance=options.get("disturbance"))
        out = self.sim.observe()[0]
        self._last = out
        if self.render_mode is not None:
            self._history = [self._record(out)]
        return observation(out), self._info(out)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {a.shape}")
        out = self.sim.step(a.reshape(1, 6))[0]
        self._last = out
        status = int(out[O_STATUS])
        terminated = status != 0
        truncated = (not terminated) and int(self.sim.k[0]) >= self._max_steps
        if self.render_mode is not None:
            self._history.append(self._record(out))
        return observation(out), float(out[O_REWARD]), terminated, truncated, self._info(out)

    def _info(self, out: np.ndarray) -> dict[str, Any]:
        return info_from_output(out, self.time, self.sim.z[0].copy())

    # ---- helpers for controllers and wrappers ---------------------------------------------------
    @property
    def time(self) -> float:
        return int(self.sim.k[0]) * self._control_dt

    @property
    def state(self) -> np.ndarray:
        """Copy of the true state (12, paper order)."""
        return self.sim.z[0].copy()

    def physical_to_action(self, u: np.ndarray) -> np.ndarray:
        """Inverse of the action map (unclipped): ``a = (u - trim) / half``."""
        return (np.asarray(u, dtype=float) - self.sim.u_trim) / self.sim.u_half

    def action_to_physical(self, a: np.ndarray) -> np.ndarray:
        return self.sim.u_trim + self.sim.u_half * np.clip(np.asarray(a, dtype=float), -1, 1)

    # ---- rendering ------------------------------------------------------------------------------
    def _record(self, out: np.ndarray) -> np.ndarray:
        return render_record(self.time, self.sim.z[0], out)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from .render import render_rgb

        return render_rgb(np.asarray(self._history), title=self.scenario.name)

    def close(self) -> None:
        self._history = []
