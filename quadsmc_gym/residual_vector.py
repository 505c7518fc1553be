"""``QuadSMC-Residual-v0`` as a native Gymnasium vector env: ``N`` residual envs on one kernel
and one batched expert.

``gym.make_vec("QuadSMC-Residual-v0", num_envs=N, vectorization_mode="vector_entry_point")``
builds :class:`QuadSMCResidualVectorEnv`: a :class:`~quadsmc_gym.vector.QuadSMCVectorEnv`
(the plant, stepped by the compiled kernel) composed with one expert of ``N`` rows (the
:mod:`baselines` controllers are batch-first), called once per step for every row.  It
behaves exactly like ``gym.make_vec("QuadSMC-Residual-v0", N, vectorization_mode="sync")``:
same seeding, same autoreset, same observations, rewards, flags and batched ``info`` -- bit
for bit (``tests/test_residual_vector.py``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import check_action, spec_with_horizon
from .simulator import RewardConfig
from .vector import INFO_KEYS, QuadSMCVectorEnv, _autoreset_mode, _scatter
from .wrappers import (
    DEFAULT_EXPERT,
    build_expert,
    check_residual_config,
    check_residual_gate,
    check_residual_guard,
    expert_step,
    gate_values,
    residual_observation_space,
    sum_squares,
)

__all__ = ["QuadSMCResidualVectorEnv", "RESIDUAL_INFO_KEYS"]

RESIDUAL_INFO_KEYS = ("expert_action", "residual_action", "applied_action", "expert_s",
                      "expert_sigma", "expert_Qhat", "expert_excursions")
"""The ``info`` keys the residual env adds to the base env's (``expert_excursions`` only for
experts that count excursions)."""


class QuadSMCResidualVectorEnv(VectorEnv):
    r"""``num_envs`` independent copies of :class:`~quadsmc_gym.wrappers.ResidualEnv`, batched.

    Everything per env -- the expert's action and signals, ``a = clip(a_E + lambda a_R)``,
    the 57-entry observation, the reward ``-sum w E^2 - residual_weight |a_R|^2``, ``info``
    -- is the single residual env's (:mod:`quadsmc_gym.wrappers`); this class only batches
    it.  Row ``i`` of every array is sub-env ``i``.

    Seeding, autoreset, reset options and ``max_episode_steps`` are those of
    :class:`~quadsmc_gym.vector.QuadSMCVectorEnv` (the base vector env, :attr:`base_env`):
    ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``; an autoreset (or a ``reset_mask``
    reset) resets the rows of the expert it resets and calls the expert on their first
    observation, as the single env's ``reset`` does.  In ``NEXT_STEP`` mode a row reset in a
    step reports the reset's ``info`` (the base env's keys only, as the single env's
    ``reset``): its residual keys are masked out (``info["_expert_action"][i]`` False).

    Parameters
    ----------
    num_envs : int
        Batch size ``N >= 1``.
    scenario : str or Scenario
    expert, expert_kwargs, residual_scale, residual_weight, include_qhat, signal_bound, residual_gate,
    residual_guard
        As :class:`~quadsmc_gym.wrappers.ResidualEnv`.  The expert is built once and reset
        to ``N`` rows; it must be batch-first (``reset(num)``, ``reset_rows(mask)`` and
        ``compute`` on ``(N, 6)`` arrays, as every :mod:`baselines` controller).  Rows reset
        alone (a same-step autoreset, a ``reset_mask``) are computed on a copy of the expert
        and written back into its per-row state arrays (the arrays ``reset(num)`` allocates).
    reward : RewardConfig or mapping, optional
        The base env's reward; default ``RewardConfig(action_weight=0)`` as
        ``QuadSMC-Residual-v0``.
    autoreset_mode : AutoresetMode or str
        ``"next_step"`` (default), ``"same_step"`` (the final observations, 57 entries, in
        ``info["final_obs"]``) or ``"disabled"``.
    max_episode_steps : int >= 1, optional
        As :class:`~quadsmc_gym.vector.QuadSMCVectorEnv` (``gym.make``'s ``TimeLimit`` per env).
    info_keys : sequence of str, optional
        The ``info`` keys to return: base keys (:data:`~quadsmc_gym.vector.INFO_KEYS`) and
        residual keys (:data:`RESIDUAL_INFO_KEYS`); default all of them.  ``()`` returns an
        empty ``info`` (the leanest step).
    **env_kwargs
        The other arguments of :class:`~quadsmc_gym.env.QuadSMCEnv` (``params``, ``sim_dt``,
        ``control_dt``, ``duration``, ``bounds``, ``limits``, ``randomize``, ``obs_noise_std``,
        ``input_delay``, ``render_mode``); ``action_mode`` must be ``"virtual"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario="paper-abrupt", *,
                 expert: str | Callable[..., Any] | Any = DEFAULT_EXPERT,
                 expert_kwargs: Mapping[str, Any] | None = None, residual_scale: float = 0.2,
                 residual_weight: float = 1e-3, include_qhat: bool = True,
                 signal_bound: float = 100.0, residual_gate: Sequence[float] | None = None,
                 residual_guard: bool = False,
                 reward: RewardConfig | Mapping | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None,
                 info_keys: Sequence[str] | None = None, **env_kwargs: Any) -> None:
        cfg = check_residual_config(residual_scale, residual_weight, include_qhat, signal_bound,
                                    expert_kwargs)
        if env_kwargs.get("action_mode", "virtual") != "virtual":
            raise ValueError("QuadSMCResidualVectorEnv needs the six virtual inputs "
                             f"(action_mode='virtual'), got {env_kwargs['action_mode']!r}")
        mode = _autoreset_mode(autoreset_mode)
        base_keys, self._res_keys = _split_info_keys(info_keys)
        if reward is None:
            reward = RewardConfig(action_weight=0.0)
        elif isinstance(reward, Mapping):  # a dict of fields: action_weight still defaults to 0
            reward = {"action_weight": 0.0, **reward}
        self.base_env = QuadSMCVectorEnv(num_envs, scenario, reward=reward, autoreset_mode=mode,
                                         max_episode_steps=max_episode_steps,
                                         info_keys=base_keys, **env_kwargs)
        """The composed :class:`~quadsmc_gym.vector.QuadSMCVectorEnv` (the plant)."""
        base = self.base_env
        self.num_envs = base.num_envs
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode,
                         "render_fps": base.metadata["render_fps"]}
        self.residual_scale, self.residual_weight, self.include_qhat, self.signal_bound = cfg
        self.expert = build_expert(expert, expert_kwargs, base.scenario)
        """The batched expert (``N`` rows)."""
        self.residual_gate, self._gate_eps = check_residual_gate(residual_gate, self.expert)
        """The gate ``(lo, hi)`` of the residual (``None``: no gate)."""
        self.residual_guard = check_residual_guard(residual_guard, self.expert)
        """Whether the residual is dropped on axes where it would push ``sigma`` away from 0."""
        self.expert.reset(self.num_envs)
        self._state_names = _row_state_names(self.expert)
        self._spare = None  # a copy of the expert for rows reset alone
        self.single_observation_space = residual_observation_space(
            base.single_observation_space, self.include_qhat, self.signal_bound)
        self.single_action_space = base.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.info_keys = None if info_keys is None else (*(base_keys or ()), *self._res_keys)
        """The ``info`` keys returned (``None``: all)."""
        n = self.num_envs
        self._a_expert = np.zeros((n, 6), dtype=np.float32)
        self._signals = {name: np.zeros((n, 6)) for name in ("s", "sigma", "Qhat")}
        self._obs = np.zeros((n, *self.single_observation_space.shape), dtype=np.float32)
        self._spec = None

    # ---- the base env, read-only ----------------------------------------------------------------
    @property
    def scenario(self):
        """The base env's :class:`~quadsmc_gym.scenarios.Scenario`."""
        return self.base_env.scenario

    @property
    def sim(self):
        """The base env's :class:`~quadsmc_gym.simulator.Simulator` (``N`` rows)."""
        return self.base_env.sim

    @property
    def action_mode(self) -> str:
        return self.base_env.action_mode

    @property
    def control_dt(self) -> float:
        return float(self.base_env.scenario.control_dt)

    @property
    def time(self) -> np.ndarray:
        """Time of each env [s], ``(N,)``."""
        return self.base_env.time

    @property
    def state(self) -> np.ndarray:
        """Copy of the true states ``(N, 12)``."""
        return self.base_env.state

    @property
    def render_mode(self) -> str | None:
        return self.base_env.render_mode

    @property
    def max_episode_steps(self) -> int:
        """The base env's :attr:`~quadsmc_gym.vector.QuadSMCVectorEnv.max_episode_steps`."""
        return self.base_env.max_episode_steps

    @property
    def spec(self):
        """The spec set by ``gym.make_vec``, with ``max_episode_steps`` filled in (when unset)
        by :attr:`max_episode_steps`."""
        return spec_with_horizon(self._spec, self.max_episode_steps)

    @spec.setter
    def spec(self, value) -> None:
        self._spec = value

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """The sub-envs' generators (the base env's; the residual env draws nothing)."""
        return self.base_env.np_random

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        return self.base_env.np_random_seed

    def physical_to_action(self, u: np.ndarray) -> np.ndarray:
        """The base env's inverse action map (physical inputs to the *applied* action)."""
        return self.base_env.physical_to_action(u)

    def action_to_physical(self, a: np.ndarray) -> np.ndarray:
        """The base env's action map (the *applied* action to physical inputs)."""
        return self.base_env.action_to_physical(a)

    # ---- Gymnasium vector API ---------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.base_env.reset(seed=seed, options=options)  # validates the options
        mask = options.get("reset_mask") if options else None
        n = self.num_envs
        if mask is None:  # every row: the whole expert afresh
            self.expert.reset(n)
            self._obs = self._expert_all(obs)
        else:
            rows = np.flatnonzero(mask)
            self._obs[rows] = self._expert_rows(rows, obs[rows])
        return self._obs.copy(), info

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     dict[str, Any]]:
        n = self.num_envs
        a_r = check_action(actions, (n, 6), "actions")
        if not np.all(np.isfinite(a_r)):
            raise ValueError("actions contain NaN or inf; the state was not changed")
        a_r = _clip1(a_r)
        a_e = self._a_expert
        sig = self._signals
        gate = gate_values(sig["sigma"], self.residual_gate, self._gate_eps, a_r,
                           self.residual_guard)
        a_env = _clip1(a_e + self.residual_scale * (gate * a_r)).astype(np.float32)
        base = self.base_env
        next_step = self.autoreset_mode is AutoresetMode.NEXT_STEP
        # rows the base env resets in this step (next-step mode): their action is ignored
        reset_rows = (np.flatnonzero(base._ended) if next_step and base._any_ended
                      else np.zeros(0, dtype=np.intp))
        excursions = getattr(self.expert, "excursions", None)
        extra = self._residual_info(a_e, a_r, a_env, sig, excursions)
        obs, reward, terminated, truncated, info = base.step(a_env)
        reward = reward - self.residual_weight * sum_squares(a_r)
        if next_step:
            if reset_rows.size:
                reward[reset_rows] = 0.0
                self.expert.reset_rows(_mask(reset_rows, n))
            self._obs = self._expert_all(obs)
            if reset_rows.size == 0:
                self._add_all(info, extra)
            elif reset_rows.size < n:
                info.update(_scatter_except(extra, reset_rows, n))
        elif self.autoreset_mode is AutoresetMode.SAME_STEP:
            ended = np.flatnonzero(terminated | truncated)
            if ended.size:
                last = obs.copy()
                last[ended] = np.stack([info["final_obs"][i] for i in ended])
                final_aug = self._expert_all(last)  # the ended rows' last observation
                self._obs = final_aug.copy()
                self._obs[ended] = self._expert_rows(ended, obs[ended])  # and their reset
                final_obs = info["final_obs"]
                for i in ended.tolist():
                    final_obs[i] = final_aug[i]
                info["final_info"].update(
                    _scatter({k: v[ended] for k, v in extra.items()}, ended, n))
                if ended.size < n:
                    info.update(_scatter_except(extra, ended, n))
            else:
                self._obs = self._expert_all(obs)
                self._add_all(info, extra)
        else:
            self._obs = self._expert_all(obs)
            self._add_all(info, extra)
        return self._obs.copy(), reward, terminated, truncated, info

    def _add_all(self, info: dict[str, Any], extra: dict[str, Any]) -> None:
        """Add the residual keys ``extra`` of every env to ``info``, each with the base env's
        shared read-only all-True mask (as the base env's own keys)."""
        every = self.base_env._every
        for key, value in extra.items():
            info[key] = value
            info[_MASK_NAMES[key]] = every

    def render(self) -> tuple[np.ndarray | None, ...]:
        """The base env's frames (one per env)."""
        return self.base_env.render()

    def close_extras(self, **kwargs: Any) -> None:
        self.base_env.close()

    # ---- expert -----------------------------------------------------------------------------------
    def _expert_all(self, obs: np.ndarray) -> np.ndarray:
        """Call the expert on every row's base observation; keep its actions and signals."""
        aug, a_e, sig = expert_step(self.expert, obs, self.base_env.physical_to_action,
                                    self.single_observation_space, self.include_qhat,
                                    action_map=self._action_map())
        self._a_expert = a_e
        self._signals = sig
        return aug

    def _expert_rows(self, rows: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Reset the expert's rows ``rows`` and call them (only them) on their first base
        observations ``obs``; the other rows' states are untouched."""
        if self._spare is None:
            self._spare = copy.deepcopy(self.expert)
        spare = self._spare
        spare.reset(rows.size)
        aug, a_e, sig = expert_step(spare, obs, self.base_env.physical_to_action,
                                    self.single_observation_space, self.include_qhat,
                                    action_map=self._action_map())
        ex = self.expert
        for name in self._state_names:
            getattr(ex, name)[rows] = getattr(spare, name)
        self._a_expert[rows] = a_e
        for name, v in sig.items():
            self._signals[name][rows] = v
        return aug

    def _action_map(self) -> tuple[np.ndarray, np.ndarray]:
        """``(trim, half)`` of the base env's :meth:`physical_to_action` (for
        :func:`~quadsmc_gym.wrappers.expert_step`)."""
        sim = self.base_env.sim
        return sim.action_trim, sim.action_half

    def _residual_info(self, a_e, a_r, a_env, sig, excursions) -> dict[str, Any]:
        """The residual keys of this step's ``info`` (values of the call that gave ``a_e``)."""
        info: dict[str, Any] = {}
        for key in self._res_keys:
            if key == "expert_action":
                info[key] = a_e.copy()
            elif key == "residual_action":
                info[key] = a_r.astype(np.float32)
            elif key == "applied_action":
                info[key] = a_env
            elif key == "expert_s":
                info[key] = np.array(sig["s"], dtype=float)
            elif key == "expert_sigma":
                info[key] = np.array(sig["sigma"], dtype=float)
            elif key == "expert_Qhat":
                info[key] = np.array(sig["Qhat"], dtype=float)
            elif key == "expert_excursions" and excursions is not None:
                info[key] = np.array(excursions).reshape(self.num_envs, 6)
        return info


def _split_info_keys(info_keys) -> tuple[tuple[str, ...] | None, tuple[str, ...]]:
    """``info_keys`` as (base keys or ``None`` for all, residual keys); ``ValueError`` for an
    unknown key."""
    if info_keys is None:
        return None, RESIDUAL_INFO_KEYS
    if isinstance(info_keys, str):
        raise ValueError(f"info_keys must be a sequence of keys (or None), got the string "
                         f"{info_keys!r}")
    keys = tuple(dict.fromkeys(info_keys))
    unknown = [k for k in keys if k not in INFO_KEYS and k not in RESIDUAL_INFO_KEYS]
    if unknown:
        raise ValueError(f"unknown info_keys {unknown}; allowed keys: "
                         f"{[*INFO_KEYS, *RESIDUAL_INFO_KEYS]}")
    return (tuple(k for k in keys if k in INFO_KEYS),
            tuple(k for k in keys if k in RESIDUAL_INFO_KEYS))


def _row_state_names(expert) -> tuple[str, ...]:
    """The expert's per-row state arrays: the ``(N, ...)`` arrays that ``reset(N)``
    allocates anew (its integrators, gains, modes and last signals)."""
    n = int(expert.num)
    before = {k: v for k, v in vars(expert).items() if isinstance(v, np.ndarray)}
    expert.reset(n)
    return tuple(k for k, v in vars(expert).items()
                 if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n
                 and before.get(k) is not v)


_MASK_NAMES = {key: f"_{key}" for key in RESIDUAL_INFO_KEYS}


def _clip1(x: np.ndarray) -> np.ndarray:
    """``np.clip(x, -1, 1)`` (the same bits, NaN kept), as two ufunc calls."""
    return np.minimum(np.maximum(x, -1.0), 1.0)


def _mask(rows: np.ndarray, n: int) -> np.ndarray:
    m = np.zeros(n, dtype=np.bool_)
    m[rows] = True
    return m


def _scatter_except(info: dict[str, Any], rows: np.ndarray, n: int) -> dict[str, Any]:
    """``_scatter`` of the rows of the batched numeric ``info`` other than ``rows`` (which
    hold zeros, masks False), built by zeroing ``rows`` in a copy: the same arrays as
    ``_scatter({k: v[keep]}, keep, n)`` without the gather and the scatter."""
    keep = np.ones(n, dtype=np.bool_)
    keep[rows] = False
    out: dict[str, Any] = {}
    for key, value in info.items():
        arr = np.array(value)
        arr[rows] = 0
        out[key] = arr
        out[f"_{key}"] = keep.copy()
    return out
