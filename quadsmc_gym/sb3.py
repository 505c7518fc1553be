"""Stable-Baselines3 ``VecEnv`` over the native vector envs (needs ``stable-baselines3``).

This module imports stable-baselines3 (and so torch); ``import quadsmc_gym`` never imports it.
Use it as::

    from quadsmc_gym.sb3 import QuadSMCSB3VecEnv
    venv = QuadSMCSB3VecEnv(num_envs=64, scenario="paper-abrupt")
    model = PPO("MlpPolicy", venv)
    # residual RL: N QuadSMC-Residual-v0 envs, one kernel call and one expert call a step
    venv = QuadSMCSB3VecEnv(num_envs=64, residual=True, scenario="paper-abrupt")

It steps all envs in one kernel call and follows SB3's ``VecEnv`` semantics exactly as
``DummyVecEnv([lambda: gym.make("QuadSMC-v0", ...)] * N)`` does (``tests/test_vector.py``;
``QuadSMC-Residual-v0``: ``tests/test_residual_vector.py``):
``reset()`` returns only observations (infos in :attr:`reset_infos`), seeds set by
:meth:`seed` and options by :meth:`set_options` are used once at the next ``reset()``, ended
envs are reset inside ``step`` with the last observation in ``infos[i]["terminal_observation"]``
and ``infos[i]["TimeLimit.truncated"] = truncated and not terminated``, rewards are float32.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from .residual_vector import QuadSMCResidualVectorEnv
from .vector import QuadSMCVectorEnv

__all__ = ["QuadSMCSB3VecEnv"]


class QuadSMCSB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``N`` ``QuadSMC-v0`` (or ``QuadSMC-Residual-v0``) envs on one native
    vector env (:class:`QuadSMCVectorEnv`, :class:`QuadSMCResidualVectorEnv`).

    Parameters
    ----------
    env : QuadSMCVectorEnv or QuadSMCResidualVectorEnv, optional
        A native vector env built with ``autoreset_mode="same_step"``; if omitted one is built
        from ``**kwargs`` (``num_envs``, ``scenario`` and the other arguments of
        :class:`~quadsmc_gym.env.QuadSMCEnv`, and of the residual env with ``residual``).
    residual : bool
        Without ``env``: build a :class:`QuadSMCResidualVectorEnv` (``QuadSMC-Residual-v0``)
        instead of a :class:`QuadSMCVectorEnv`.
    info_keys : sequence of str, optional
        The single env's ``info`` keys copied into each ``infos[i]`` (default: all of them,
        as ``DummyVecEnv``).  Building ``N`` dicts per step costs about a microsecond per env
        and key; pass a subset (or ``()``) for large ``N``.  ``terminal_observation`` and
        ``TimeLimit.truncated`` are always set.  When the adapter builds the vector env, the
        vector env computes only these keys too.
    **kwargs
        Arguments of :class:`QuadSMCVectorEnv` when ``env`` is omitted.

    Notes
    -----
    The ``N`` rows share one env object: :meth:`get_attr` returns its attribute for each
    index, :meth:`env_method` calls the method once and returns its result for each index,
    and :meth:`set_attr` only accepts all indices.  No row is wrapped in a gymnasium wrapper
    (:meth:`env_is_wrapped` is ``False``); wrap the whole ``VecEnv`` in ``VecMonitor`` for
    episode statistics.
    """

    def __init__(self, env: QuadSMCVectorEnv | QuadSMCResidualVectorEnv | None = None, *,
                 info_keys: Sequence[str] | None = None, residual: bool = False,
                 **kwargs: Any) -> None:
        if env is None:
            cls = QuadSMCResidualVectorEnv if residual else QuadSMCVectorEnv
            env = cls(autoreset_mode=AutoresetMode.SAME_STEP, info_keys=info_keys, **kwargs)
        elif kwargs or residual:
            raise ValueError(f"pass either env or the keyword arguments that build one, got both "
                             f"(kwargs {sorted(kwargs) + (['residual'] if residual else [])})")
        if not isinstance(env, (QuadSMCVectorEnv, QuadSMCResidualVectorEnv)):
            raise ValueError(f"env must be a QuadSMCVectorEnv or a QuadSMCResidualVectorEnv, got "
                             f"{type(env).__name__}")
        if env.metadata["autoreset_mode"] != AutoresetMode.SAME_STEP:
            raise ValueError("env must use autoreset_mode='same_step' (SB3 resets inside step), "
                             f"got {env.metadata['autoreset_mode']!r}")
        self.env = env
        self.info_keys = None if info_keys is None else tuple(info_keys)
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None

    # ---- VecEnv API -------------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seeds = list(self._seeds)
        if not any(self._options):
            obs, info = self.env.reset(seed=seeds)
            self.reset_infos = self._split(info)
        else:  # per-env options: one masked reset per env
            for i in range(self.num_envs):
                mask = np.zeros(self.num_envs, dtype=np.bool_)
                mask[i] = True
                obs, info = self.env.reset(seed=seeds,
                                           options={**self._options[i], "reset_mask": mask})
                self.reset_infos[i] = self._split(info, [i])[0]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos = self._split(info)
        ended = np.flatnonzero(dones)
        if ended.size:
            final = self._split(info["final_info"], ended)
            for j, i in enumerate(ended):
                self.reset_infos[i] = infos[i]
                final[j]["terminal_observation"] = info["final_obs"][i]
                infos[i] = final[j]
        time_limit = (truncated & ~terminated).tolist()
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = time_limit[i]
        return obs, reward.astype(np.float32), dones, infos

    def _split(self, info: dict[str, Any], rows: Sequence[int] | None = None) -> list[dict]:
        """Per-env info dicts (rows ``rows``, default all) from a batched vector info."""
        idx = np.arange(self.num_envs) if rows is None else np.asarray(rows)
        keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")
                and (self.info_keys is None or k in self.info_keys)]
        cols = []
        for k in keys:
            v = np.asarray(info[k])[idx]
            cols.append(v.tolist() if v.ndim == 1 else list(v))
        if not keys:
            return [{} for _ in idx]
        return [dict(zip(keys, vals, strict=True)) for vals in zip(*cols, strict=True)]

    def close(self) -> None:
        self.env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return list(self.env.render())

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.env, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if sorted(self._indices(indices)) != list(range(self.num_envs)):
            raise ValueError("set_attr: the envs share one QuadSMCVectorEnv, so an attribute can "
                             f"only be set for all {self.num_envs} indices, got {indices!r}")
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None,
                   **method_kwargs) -> list[Any]:
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]
