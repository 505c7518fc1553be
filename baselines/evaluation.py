"""The evaluation layer: score any controller or trained policy on the benchmark in one call.

::

    from baselines import evaluate, load_policy
    table = evaluate("expert-tanh", ["paper-abrupt", "heldout-random-step"], seeds=[100, 101])
    policy = load_policy("results/models/ppo-resid-s0")       # or runs/<run> after training
    table = evaluate(policy, "paper-abrupt", seeds=[100])

:func:`evaluate` steps the Gymnasium env with the controller or policy and scores every
episode with :func:`baselines.metrics`: one tidy row per (scenario, episode) with the columns
every table reads.  It is the one rollout path of the scripts; :func:`baselines.run_closed_loop`
stays the batched fast path of the classical controllers (same metrics on the same episodes,
up to the float32 rounding of the observation the env hands to the controller).

:func:`load_policy` loads a run folder written by ``experiments.train`` (``model.zip``,
``config.json`` and, when the run normalises observations, ``vecnormalize.pkl``) and refuses
an incomplete or corrupt one with a :class:`~baselines.runfiles.RunFileError` naming the file.
The returned :class:`LoadedPolicy` acts with SB3's own ``model.predict``; its
:meth:`~LoadedPolicy.make_env` builds the env the policy was trained for (residual or not) with
the run's frozen observation normalisation as the outermost wrapper, so::

    env = policy.make_env("paper-abrupt")
    obs, info = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)

is exactly what training evaluated, and SB3's ``evaluate_policy(policy, env)`` works as well.

``evaluate(..., batched=True)`` runs the episodes of one (controller, scenario) cell together,
as the rows of the native vector env (:meth:`LoadedPolicy.make_vec_env`, one ``predict`` on
the batch of observations per step; :func:`rollout_batch`), with the same columns and meaning
as the one-episode-at-a-time path.
"""

from __future__ import annotations

import ast
import json
import math
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

from quadsmc_gym.layout import AXES, INPUT_NAMES, OBS, TERMINATION_REASONS

from .metrics import DEFAULT_WINDOW, metrics
from .policy import ControllerPolicy
from .registry import (
    ControllerSpec,
    build_controller,
    controller_names,
    get_controller,
    is_controller,
)
from .runfiles import RunFileError, load_sb3_model, read_json, read_pickle, require_keys

__all__ = ["evaluate", "load_policy", "LoadedPolicy", "FrozenObservationNormalization",
           "FrozenVectorObservationNormalization", "rollout", "rollout_batch",
           "vector_supports", "episode_seeds", "run_controller_name", "ID_COLUMNS", "ALGORITHMS", "BENCHMARK_SCENARIOS",
           "EPISODES", "FIRST_SEED"]

BENCHMARK_SCENARIOS = ("paper-abrupt", "paper-nominal", "heldout-random-sinusoid",
                       "heldout-random-step", "circle-abrupt")
"""The scenarios of the benchmark tables (the first, ``paper-abrupt``, is the primary one)."""
EPISODES = 5
"""Episodes per controller on a scenario whose episodes differ with the seed."""
FIRST_SEED = 100
"""First evaluation episode seed (training never uses seeds from 100 on for its resets)."""

ID_COLUMNS = ("scenario", "run", "train_seed", "algo", "kind", "controller")
"""Identifying columns of an :func:`evaluate` table, before ``episode``, the metrics and
``seed``."""
ALGORITHMS = ("ppo", "sac")
"""Algorithms :func:`load_policy` loads (stable-baselines3 ``PPO`` and ``SAC``)."""
RESIDUAL_ENV = "QuadSMC-Residual-v0"
_CODE = {reason: code for code, reason in TERMINATION_REASONS.items()}


# ---- learned policies --------------------------------------------------------------------
def run_controller_name(run: str, algo: str, env_id: str) -> str:
    """The table's controller name of the run folder ``run``: its name without the ``-s<seed>``
    suffix (``ppo-resid-s0`` -> ``ppo-resid``, ``ppo-suite-resid-s3`` -> ``ppo-suite-resid``),
    or ``<algo>-<resid|pure>`` (from ``env_id``) for a folder named otherwise."""
    m = re.fullmatch(r"(.+)-s\d+", run)
    if m:
        return m.group(1)
    return f"{algo}-{'resid' if env_id == RESIDUAL_ENV else 'pure'}"


class FrozenObservationNormalization(gym.ObservationWrapper):
    """Apply a run's saved ``VecNormalize`` observation statistics, frozen, to a single env.

    The observation becomes ``VecNormalize.normalize_obs(obs)`` (float32,
    ``clip((obs - mean) / sqrt(var + eps), -clip_obs, clip_obs)``): what the policy saw in
    training.  ``info`` is untouched (physical errors, inputs, reference).
    """

    def __init__(self, env: gym.Env, vecnormalize: Any) -> None:
        super().__init__(env)
        self.vecnormalize = vecnormalize
        clip = float(getattr(vecnormalize, "clip_obs", np.inf))
        shape = env.observation_space.shape
        self.observation_space = gym.spaces.Box(-clip, clip, shape, dtype=np.float32)

    def observation(self, observation):
        obs = np.asarray(observation, dtype=np.float32)
        return np.asarray(self.vecnormalize.normalize_obs(obs), dtype=np.float32)


class FrozenVectorObservationNormalization(gym.vector.VectorObservationWrapper):
    """:class:`FrozenObservationNormalization` of a vector env: every row's observation
    becomes ``VecNormalize.normalize_obs(obs)`` (float32), element for element the single
    env's.  The wrapped env must autoreset at the next step or not at all (Gymnasium's rule
    for vector observation wrappers)."""

    def __init__(self, env: gym.vector.VectorEnv, vecnormalize: Any) -> None:
        super().__init__(env)
        self.vecnormalize = vecnormalize
        clip = float(getattr(vecnormalize, "clip_obs", np.inf))
        shape = env.single_observation_space.shape
        self.single_observation_space = gym.spaces.Box(-clip, clip, shape, dtype=np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              env.num_envs)

    def observations(self, observations):
        obs = np.asarray(observations, dtype=np.float32)
        return np.asarray(self.vecnormalize.normalize_obs(obs), dtype=np.float32)


def _normalize_setting(value: Any, path: Path) -> dict[str, Any] | None:
    """The run's ``hyperparams.normalize`` (bool, mapping or rl-zoo3's Python-expression
    string) as ``VecNormalize`` keyword arguments, ``None`` if the run does not normalise."""
    if isinstance(value, str):
        text = value.strip()
        try:
            tree = ast.parse(text, mode="eval").body
            if isinstance(tree, ast.Call) and getattr(tree.func, "id", None) == "dict" and not tree.args:
                value = {k.arg: ast.literal_eval(k.value) for k in tree.keywords}
            else:
                value = ast.literal_eval(tree)
        except (SyntaxError, ValueError):
            raise RunFileError(path, f"hyperparams.normalize must be a bool or a dict, got "
                                     f"{value!r}") from None
    if value is None or value is False:
        return None
    if value is True:
        return {}
    if isinstance(value, Mapping):
        return dict(value)
    raise RunFileError(path, f"hyperparams.normalize must be a bool or a dict, got {value!r}")


@dataclass
class LoadedPolicy:
    """A trained run: SB3's ``predict`` plus the env it needs (see :func:`load_policy`)."""

    model: Any
    """The stable-baselines3 model (``PPO`` or ``SAC``) on the CPU."""
    run_dir: Path
    algo: str
    env_id: str
    env_kwargs: dict[str, Any]
    """Env keyword arguments of the training env (the scenario is given to :meth:`make_env`)."""
    train_seed: int
    config: dict[str, Any] = field(repr=False)
    """The run's whole ``config.json``."""
    vecnormalize: Any = field(default=None, repr=False)
    """The run's ``VecNormalize`` statistics (``None`` if it does not normalise)."""

    @property
    def kind(self) -> str:
        """``"residual"`` (on ``QuadSMC-Residual-v0``) or ``"pure"``."""
        return "residual" if self.env_id == RESIDUAL_ENV else "pure"

    @property
    def name(self) -> str:
        """The table's controller name: the run folder's name without its ``-s<seed>``
        suffix (``ppo-resid-s0`` -> ``ppo-resid``, ``ppo-suite-resid-s3`` ->
        ``ppo-suite-resid``), or ``<algo>-<resid|pure>`` for a folder named otherwise."""
        return run_controller_name(self.run_dir.name, self.algo, self.env_id)

    @property
    def run(self) -> str:
        """The run folder's name, e.g. ``ppo-resid-s0``."""
        return self.run_dir.name

    def make_env(self, scenario: str | None = None, **overrides: Any) -> gym.Env:
        """The env this policy acts in: ``gym.make(env_id, **env_kwargs, **overrides)`` on
        ``scenario`` (default the training env's), wrapped in the run's frozen observation
        normalisation when it has one."""
        kw = {**self.env_kwargs, **overrides}
        if scenario is not None:
            kw["scenario"] = scenario
        env = gym.make(self.env_id, **kw)
        if self.vecnormalize is not None and getattr(self.vecnormalize, "norm_obs", True):
            env = FrozenObservationNormalization(env, self.vecnormalize)
        return env

    def make_vec_env(self, scenario: str | None = None, num_envs: int = 1,
                     **overrides: Any) -> gym.vector.VectorEnv:
        """The native vector env of :meth:`make_env`: ``gym.make_vec(env_id, num_envs,
        vectorization_mode="vector_entry_point", **env_kwargs, **overrides)`` on ``scenario``
        (next-step autoreset), wrapped in :class:`FrozenVectorObservationNormalization` when
        the run normalises; row ``i`` reset with seed ``s`` is :meth:`make_env` reset with
        ``s``.  Refuses (``ValueError``) what the vector env does not simulate
        (:func:`vector_supports`)."""
        kw = {**self.env_kwargs, **overrides}
        if scenario is not None:
            kw["scenario"] = scenario
        env = gym.make_vec(self.env_id, num_envs=num_envs,
                           vectorization_mode="vector_entry_point", **kw)
        if self.vecnormalize is not None and getattr(self.vecnormalize, "norm_obs", True):
            env = FrozenVectorObservationNormalization(env, self.vecnormalize)
        return env

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's ``model.predict`` on an observation of :meth:`make_env` (already normalised),
        or on a batch ``(N, obs)`` of :meth:`make_vec_env`'s."""
        return self.model.predict(observation, state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def reset(self) -> None:
        """Stateless (MLP) policy: nothing to reset."""


def load_policy(run_dir: str | os.PathLike, *, device: str = "cpu") -> LoadedPolicy:
    """Load a trained run (``results/models/<run>`` or ``runs/<run>``) whole, or refuse it.

    Reads ``config.json`` (the algorithm, the env id and env keyword arguments, the
    hyperparameters), ``model.zip`` and, when the config says the run normalises its
    observations (``hyperparams.normalize``), ``vecnormalize.pkl``.

    Raises
    ------
    RunFileError
        A file is missing, corrupt or does not match the config (the message names the file
        and the problem): e.g. a normalising run without ``vecnormalize.pkl``, statistics of
        another observation size, a model of another algorithm.
    """

    run = Path(run_dir)
    if not run.is_dir():
        raise RunFileError(run, "run folder is missing" if not run.exists() else
                                "is not a folder (a run folder holds model.zip and config.json)")
    cfg_path = run / "config.json"
    cfg = read_json(cfg_path, required=("args", "env_id"), what="run config")
    args = require_keys(cfg_path, cfg["args"], ("algo", "seed"), where="args")
    algo = args["algo"]
    if algo not in ALGORITHMS:
        raise RunFileError(cfg_path, f"args.algo must be one of {ALGORITHMS}, got {algo!r}")
    env_id = cfg["env_id"]
    if not (isinstance(env_id, str) and env_id in gym.registry):
        raise RunFileError(cfg_path, f"env_id must be a registered env id, got {env_id!r}")
    if "env_kwargs" in cfg:  # the current layout: the merged env kwargs at the top level
        env_kwargs = cfg["env_kwargs"] or {}
    else:  # older runs: only the command line's JSON string
        try:
            env_kwargs = json.loads(args.get("env_kwargs") or "{}")
        except (TypeError, json.JSONDecodeError):
            raise RunFileError(cfg_path, f"args.env_kwargs must be a JSON object string, got "
                                         f"{args.get('env_kwargs')!r}") from None
    if not isinstance(env_kwargs, Mapping):
        raise RunFileError(cfg_path, f"env_kwargs must be a JSON object, got {env_kwargs!r}")
    try:
        train_seed = int(args["seed"])
    except (TypeError, ValueError):
        raise RunFileError(cfg_path, f"args.seed must be an integer, got {args['seed']!r}") from None
    hp = cfg.get("hyperparams")
    vn_path = run / "vecnormalize.pkl"
    if isinstance(hp, Mapping):
        norm = _normalize_setting(hp.get("normalize", False), cfg_path)
    elif hp is None:
        norm = {} if vn_path.exists() else None  # no record: the files say it
    else:
        raise RunFileError(cfg_path, f"hyperparams must be a JSON object, got {hp!r}")

    if norm is not None and norm.get("norm_obs", True) is False:
        norm = None  # reward-only normalisation: the policy acts on raw observations
    vecnorm = None
    if norm is not None:
        if not vn_path.exists():
            raise RunFileError(vn_path, "normalisation statistics are missing: the run's "
                                        f"config.json sets hyperparams.normalize={norm or True!r}")
        vecnorm = read_pickle(vn_path, what="normalisation statistics (VecNormalize)")
        rms = getattr(vecnorm, "obs_rms", None)
        if not (hasattr(vecnorm, "normalize_obs") and hasattr(rms, "mean") and hasattr(rms, "var")):
            raise RunFileError(vn_path, f"is not a VecNormalize with observation statistics "
                                        f"(got {type(vecnorm).__name__})")
        if not (np.all(np.isfinite(rms.mean)) and np.all(np.isfinite(rms.var))
                and np.all(np.asarray(rms.var) >= 0)):
            raise RunFileError(vn_path, "observation statistics hold non-finite or negative "
                                        "values")
    model = load_sb3_model(run / "model.zip", algo, device=device)
    obs_shape = tuple(model.observation_space.shape)
    if vecnorm is not None and tuple(np.shape(vecnorm.obs_rms.mean)) != obs_shape:
        raise RunFileError(vn_path, f"observation statistics have shape "
                                    f"{np.shape(vecnorm.obs_rms.mean)}, the model's observation "
                                    f"is {obs_shape}")
    expected = gym.spec(env_id)
    probe = gym.make(expected.id, **dict(env_kwargs))
    try:
        if tuple(probe.observation_space.shape) != obs_shape:
            raise RunFileError(run / "model.zip", f"the model observes {obs_shape}, but {env_id} "
                               f"with the config's env_kwargs observes "
                               f"{probe.observation_space.shape}")
    finally:
        probe.close()
    return LoadedPolicy(model=model, run_dir=run, algo=algo, env_id=env_id,
                        env_kwargs=dict(env_kwargs), train_seed=train_seed, config=cfg,
                        vecnormalize=vecnorm)


# ---- classical controllers in the env ---------------------------------------------------
class _MeasuredStatePolicy:
    """A controller without the virtual-input ``compute`` law (e.g. the rotor-speed cascade),
    driven by ``__call__(t, state, reference)`` on the measured state rebuilt from the
    observation and the known reference (``q = E + q_d``, ``q' = E' + q_d'``; the attitude is
    observed directly)."""

    needs_info = True

    def __init__(self, controller, env) -> None:
        self.controller = controller
        self.env = env
        self._started = False

    def reset(self) -> None:
        self._started = False

    def act(self, obs, info, start: bool) -> np.ndarray:
        ctrl = self.controller
        if start or not self._started:
            ctrl.reset(1)
            self._started = True
        o = np.asarray(obs, dtype=np.float64)
        z = np.empty(12)
        z[0::2] = o[OBS["error"]] + info["reference"]
        z[1::2] = o[OBS["error_rate"]] + info["reference_velocity"]
        z[6:12:2] = o[OBS["attitude"]]
        ref = (info["reference"], info["reference_velocity"], info["reference_acceleration"])
        u = ctrl(info["time"], z, ref)
        return np.clip(self.env.unwrapped.physical_to_action(u), -1, 1).astype(np.float32)


def _classical_policy(controller, env):
    if callable(getattr(controller, "compute", None)):
        return ControllerPolicy(controller, env)
    return _MeasuredStatePolicy(controller, env)


# ---- the rollout ---------------------------------------------------------------------------
def rollout(env: gym.Env, policy, seed: int, episode: int = 0,
            options: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """One episode of ``policy`` on ``env`` as a :func:`baselines.run_closed_loop`-format frame.

    ``policy`` has an SB3-style ``predict`` (deterministic actions are asked for).  Row ``k``:
    ``t_k``, the error ``E(t_k)`` (from the previous ``info``), the physical input applied on
    ``[t_k, t_{k+1})`` (``info["input"]`` of the step), ``n_saturated`` of that input (in
    rotor mode ``6 x`` the fraction of saturated rotors, so :func:`metrics`' ``saturation``
    is that fraction), the controller's ``excursions_*`` and ``Qhat_*`` when it has them (a
    classical controller's attributes, or the residual env's ``expert_*`` info), and
    ``status`` (the termination code on the last row of a stopped episode).
    """
    obs, info = env.reset(seed=seed, options=None if options is None else dict(options))
    if hasattr(policy, "reset"):
        policy.reset()
    ctrl = getattr(policy, "controller", None)
    with_info = getattr(policy, "needs_info", False)
    n_act = int(getattr(env.unwrapped.sim, "n_actions", 6))
    t, err, u, nsat, exc, qhat = [], [], [], [], [], []
    status = 0
    start = True
    while True:
        t.append(float(info["time"]))
        err.append(np.asarray(info["error"], dtype=float))
        if with_info:
            action = policy.act(obs, info, start)
        else:
            action, _ = policy.predict(obs, episode_start=np.array([start]), deterministic=True)
        start = False
        if ctrl is not None and hasattr(ctrl, "excursions"):
            exc.append(np.asarray(ctrl.excursions, dtype=float).reshape(6))
            qhat.append(np.asarray(ctrl.Qhat, dtype=float).reshape(6))
        obs, _, terminated, truncated, info = env.step(action)
        u.append(np.asarray(info["input"], dtype=float))
        frac = float(info["saturation_fraction"])
        nsat.append(int(round(6 * frac)) if n_act == 6 else 6.0 * frac)
        if ctrl is None and "expert_excursions" in info:
            exc.append(np.asarray(info["expert_excursions"], dtype=float))
            qhat.append(np.asarray(info["expert_Qhat"], dtype=float))
        if terminated:
            status = _CODE.get(info["termination_reason"], -1)
        if terminated or truncated:
            break
    return _frame(episode, seed, np.asarray(t), np.asarray(err), np.asarray(u),
                  np.asarray(nsat), np.asarray(exc) if exc else None,
                  np.asarray(qhat) if exc else None, status, env.unwrapped.scenario,
                  env.unwrapped.sim.disturbances[0])


def _frame(episode: int, seed: int, t: np.ndarray, e: np.ndarray, u: np.ndarray,
           nsat: np.ndarray, exc: np.ndarray | None, qhat: np.ndarray | None, status: int,
           scenario, disturbance) -> pd.DataFrame:
    """The :func:`rollout` frame of one episode's records (``m`` samples each)."""
    m = len(t)
    cols: dict[str, Any] = {"episode": np.full(m, episode), "seed": np.full(m, seed), "t": t}
    for j, a in enumerate(AXES):
        cols[f"e_{a}"] = e[:, j]
    for j, name in enumerate(INPUT_NAMES):
        cols[name] = u[:, j]
    if exc is not None:
        for j, a in enumerate(AXES):
            cols[f"excursions_{a}"] = exc[:, j]
            cols[f"Qhat_{a}"] = qhat[:, j]
    cols["n_saturated"] = nsat
    st = np.zeros(m, dtype=np.int64)
    st[-1] = status
    cols["status"] = st
    df = pd.DataFrame(cols)
    df.attrs.update(control_dt=scenario.control_dt, scenario=scenario.name,
                    hover_thrust=scenario.params.hover_thrust,
                    disturbance_onset=[float(getattr(disturbance, "t_on", math.inf))],
                    disturbance_offset=[float(getattr(disturbance, "t_off", math.inf))])
    return df


def rollout_batch(env: gym.vector.VectorEnv, policy, seeds: Sequence[int],
                  options: Mapping[str, Any] | None = None,
                  episodes: Sequence[int] | None = None) -> list[pd.DataFrame]:
    """The episodes of ``seeds`` run together as the rows of a native vector env: frame ``i``
    is what :func:`rollout` returns for ``seeds[i]`` on the single env.

    ``env`` is a ``QuadSMC-v0`` or ``QuadSMC-Residual-v0`` vector env of
    ``num_envs = len(seeds)`` rows with next-step autoreset (``gym.make_vec(...,
    vectorization_mode="vector_entry_point")``, possibly under
    :class:`FrozenVectorObservationNormalization`), reset once with the list of seeds and the
    ``options``.  ``policy.predict`` gets the ``(N, obs)`` batch once per step (a
    :class:`~baselines.policy.ControllerPolicy` or an SB3-style policy).  The records are
    :func:`rollout`'s, read from the rows of the vector ``info``.  A row that terminates or
    truncates is scored up to that step and no further: from then on the env resets it (next
    step), its actions are zeros and its new episode is not recorded; the controller rows the
    env resets are reset too (``episode_start``).  The loop ends when every row has ended.

    ``episodes`` sets each frame's ``episode`` column (default 0, as :func:`rollout`'s).
    """
    from gymnasium.vector import AutoresetMode

    base = env.unwrapped
    n = int(base.num_envs)
    seeds = [int(s) for s in seeds]
    if len(seeds) != n:
        raise ValueError(f"seeds must hold one seed per row of env (num_envs={n}), got "
                         f"{len(seeds)}")
    episodes = [0] * n if episodes is None else [int(e) for e in episodes]
    if len(episodes) != n:
        raise ValueError(f"episodes must hold one number per row of env (num_envs={n}), got "
                         f"{len(episodes)}")
    if base.autoreset_mode != AutoresetMode.NEXT_STEP:
        raise ValueError(f"env must autoreset at the next step (autoreset_mode=NEXT_STEP), "
                         f"got {base.autoreset_mode}")
    if getattr(policy, "needs_info", False):
        raise ValueError(f"{type(policy).__name__} acts on one env's info and cannot be "
                         "batched; use rollout")
    obs, info = env.reset(seed=seeds, options=None if options is None else dict(options))
    if hasattr(policy, "reset"):
        policy.reset()
    ctrl = getattr(policy, "controller", None)
    ctrl_signals = ctrl is not None and hasattr(ctrl, "excursions")
    sim = base.sim
    n_act = int(getattr(sim, "n_actions", 6))
    t, err, u, nsat, exc, qhat = [], [], [], [], [], []
    length = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=np.int64)
    disturbances: list[Any] = [None] * n
    done = np.zeros(n, dtype=bool)  # the row's episode has ended: no longer recorded
    ended_last = np.zeros(n, dtype=bool)  # ended at the last step: the env resets it now
    start: np.ndarray | None = np.ones(n, dtype=bool)
    k = 0
    while not done.all():
        t.append(np.array(info["time"], dtype=float))
        err.append(np.array(info["error"], dtype=float))
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        action = np.array(action, copy=True)
        if done.any():  # ignored (next-step reset) or not recorded: any finite action
            action[done] = 0.0
        if ctrl_signals:
            exc.append(np.array(ctrl.excursions, dtype=float).reshape(n, 6))
            qhat.append(np.array(ctrl.Qhat, dtype=float).reshape(n, 6))
        obs, _, terminated, truncated, info = env.step(action)
        k += 1
        u.append(np.array(info["input"], dtype=float))
        frac = np.asarray(info["saturation_fraction"], dtype=float)
        nsat.append(np.rint(6 * frac).astype(np.int64) if n_act == 6 else 6.0 * frac)
        if ctrl is None and "expert_excursions" in info:
            exc.append(np.array(info["expert_excursions"], dtype=float))
            qhat.append(np.array(info["expert_Qhat"], dtype=float))
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        ended = (terminated | truncated) & ~done
        for i in np.flatnonzero(ended).tolist():
            length[i] = k
            if terminated[i]:
                status[i] = _CODE.get(info["termination_reason"][i], -1)
            disturbances[i] = sim.disturbances[i]  # the episode's, before the env resets it
        done |= ended
        # the rows reset in this step start a new (unrecorded) episode: reset their controller
        start = ended_last if ended_last.any() else None
        ended_last = terminated | truncated
    tt, ee, uu, ss = np.stack(t), np.stack(err), np.stack(u), np.stack(nsat)
    xx = np.stack(exc) if exc else None
    qq = np.stack(qhat) if exc else None
    frames = []
    for i in range(n):
        m = int(length[i])
        frames.append(_frame(episodes[i], seeds[i], tt[:m, i], ee[:m, i], uu[:m, i], ss[:m, i],
                             None if xx is None else xx[:m, i],
                             None if qq is None else qq[:m, i], int(status[i]),
                             base.scenario, disturbances[i]))
    return frames


def vector_supports(scenario) -> bool:
    """Whether the native vector envs simulate ``scenario`` (a name, a
    :class:`~quadsmc_gym.scenarios.Scenario`, its plain data or a file): every scenario but
    one with sensor noise (``Scenario.sensor_noise``), which only the single env measures."""
    from quadsmc_gym.scenarios import get_scenario

    return not get_scenario(scenario).sensor_noise.active


def episode_seeds(scenario, episodes: int, first_seed: int = 0,
                  env_kwargs: Mapping[str, Any] | None = None) -> list[int]:
    """``first_seed`` alone for a deterministic scenario, ``first_seed .. first_seed +
    episodes - 1`` when episodes differ with the seed: a random disturbance family or noise
    term, a noisy initial state, sensor noise, or -- in ``env_kwargs`` -- plant randomisation
    (``randomize``) or observation noise (``obs_noise_std``)
    (:func:`quadsmc_gym.scenarios.is_random`).  ``scenario``: a name, a
    :class:`~quadsmc_gym.scenarios.Scenario`, its plain data or a scenario file."""
    from quadsmc_gym.scenarios import get_scenario, is_random

    kw = dict(env_kwargs or {})
    random = is_random(get_scenario(scenario), randomize=kw.get("randomize"),
                       obs_noise_std=kw.get("obs_noise_std", 0.0))
    return [int(first_seed) + i for i in range(episodes if random else 1)]


# ---- evaluate ------------------------------------------------------------------------------
@dataclass
class _Subject:
    name: str
    kind: str
    make_env: Callable[..., gym.Env]
    make_policy: Callable[[gym.Env], Any]
    algo: str = ""
    train_seed: int = -1
    run: str = ""
    make_vec_env: Callable[..., gym.vector.VectorEnv] | None = None
    """``make_vec_env(scenario, num_envs, **kw)``: the native vector env of :attr:`make_env`
    (``None``: the subject is evaluated one episode at a time)."""


def _vec_maker(env_id: str, mode: Mapping[str, Any] | None = None):
    """``make_vec_env(scenario, num_envs, **kw)`` of ``env_id``'s native vector env."""

    def make(scenario=None, num_envs: int = 1, **kw):
        return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                            **{**dict(mode or {}), **kw, "scenario": scenario})

    return make


def _subject(obj, name: str | None, env_id: str) -> _Subject:
    if isinstance(obj, os.PathLike):
        obj = load_policy(obj)
    elif isinstance(obj, str):
        if obj not in controller_names() and ("/" in obj or os.sep in obj or Path(obj).is_dir()):
            obj = load_policy(obj)
        else:
            obj = get_controller(obj)
    if isinstance(obj, LoadedPolicy):
        return _Subject(name or obj.name, obj.kind, obj.make_env, lambda env: obj, obj.algo,
                        obj.train_seed, obj.run, obj.make_vec_env)
    if isinstance(obj, ControllerSpec):
        spec = obj
        mode = {} if spec.action_mode == "virtual" else {"action_mode": spec.action_mode}

        def build(env, spec=spec):
            sc = env.unwrapped.scenario
            return _classical_policy(spec.build(sc.model, sc.control_dt), env)

        return _Subject(name or spec.name, "classical",
                        lambda scenario=None, **kw: gym.make(env_id, **{**mode, **kw,
                                                                      "scenario": scenario}),
                        build, make_vec_env=_vec_maker(env_id, mode))
    if is_controller(obj) or callable(obj) and not hasattr(obj, "predict"):

        def build(env, obj=obj):
            sc = env.unwrapped.scenario
            return _classical_policy(build_controller(obj, sc.model, sc.control_dt), env)

        return _Subject(name or getattr(obj, "__name__", type(obj).__name__), "classical",
                        lambda scenario=None, **kw: gym.make(env_id, **{**kw, "scenario": scenario}),
                        build, make_vec_env=_vec_maker(env_id))
    if callable(getattr(obj, "predict", None)):
        make_env = getattr(obj, "make_env", None) or (
            lambda scenario=None, **kw: gym.make(env_id, **{**kw, "scenario": scenario}))
        return _Subject(name or type(obj).__name__, "policy", make_env, lambda env: obj)
    raise ValueError(f"policy_or_name must be a registered controller name, a run folder, a "
                     f"LoadedPolicy, a controller or factory, or an object with predict(); got "
                     f"{obj!r}")


def _seeds_for(seeds, scenario: str) -> list[int]:
    if isinstance(seeds, Mapping):
        if scenario not in seeds:
            raise ValueError(f"seeds has no entry for scenario {scenario!r} (has {sorted(seeds)})")
        seeds = seeds[scenario]
    if isinstance(seeds, (int, np.integer)):
        return [int(seeds)]
    out = [int(s) for s in seeds]
    if not out:
        raise ValueError(f"seeds must hold at least one seed for scenario {scenario!r}")
    return out


def _sequential_frames(subject: _Subject, target, seeds: list[int], env_kwargs,
                       reset_options) -> tuple[list[pd.DataFrame], np.ndarray]:
    """One :func:`rollout` per seed on one ``gym.make`` env; the inputs' half-ranges."""
    env = subject.make_env(target, **dict(env_kwargs or {}))
    try:
        policy = subject.make_policy(env)
        frames = [rollout(env, policy, seed, options=reset_options) for seed in seeds]
        half = np.asarray(env.unwrapped.sim.u_half, dtype=float).reshape(6)
    finally:
        env.close()
    return frames, half


def _batched_frames(subject: _Subject, target, seeds: list[int], env_kwargs,
                    reset_options) -> tuple[list[pd.DataFrame] | None, np.ndarray | None]:
    """:func:`rollout_batch` of every seed on one vector env of ``len(seeds)`` rows, or
    ``(None, None)`` when the policy cannot act on a batch (it needs one env's ``info``)."""
    env = subject.make_vec_env(target, num_envs=len(seeds), **dict(env_kwargs or {}))
    try:
        policy = subject.make_policy(env)
        if getattr(policy, "needs_info", False):
            return None, None
        frames = rollout_batch(env, policy, seeds, options=reset_options)
        half = np.asarray(env.unwrapped.sim.u_half, dtype=float).reshape(6)
    finally:
        env.close()
    return frames, half


def evaluate(policy_or_name: Any, scenarios: str | Iterable[str] = "paper-abrupt",
             seeds: int | Sequence[int] | Mapping[str, Sequence[int]] = 0, *,
             name: str | None = None, env_id: str = "QuadSMC-v0",
             env_kwargs: Mapping[str, Any] | None = None,
             reset_options: Mapping[str, Any] | None = None,
             window: tuple[float, float] = DEFAULT_WINDOW,
             timeseries: bool = False,
             batched: bool = False) -> pd.DataFrame | tuple[pd.DataFrame, pd.DataFrame]:
    """Score a controller or a policy on ``scenarios``: one row per (scenario, episode).

    Parameters
    ----------
    policy_or_name : str, LoadedPolicy, controller, factory or policy
        A registered controller name (:func:`baselines.controller_names`), a run folder (a
        path, loaded with :func:`load_policy`), a :class:`LoadedPolicy`, a controller instance
        or ``factory(params, dt=...)`` (built with the scenario's nominal model,
        :attr:`~quadsmc_gym.scenarios.Scenario.model`), or any object with an SB3-style ``predict`` (stepped on ``env_id``, or on its
        own ``make_env(scenario, **kw)`` if it has one).
    scenarios : scenario or iterable of scenarios
        Registered names, :class:`~quadsmc_gym.scenarios.Scenario` s, their plain data or
        YAML / JSON scenario files (:func:`quadsmc_gym.scenarios.get_scenario`); the
        ``scenario`` column holds each one's name.  Model mismatch is a scenario whose plant
        differs from its nominal model (``paper-abrupt-mass+15``, ...): a classical
        controller is built on the model.
    seeds : int, sequence of int, or mapping scenario name -> seeds
        Episode seeds (``env.reset(seed=...)``); one episode per seed.
        :func:`episode_seeds` gives the benchmark's choice (one seed for a deterministic
        scenario).
    name : str, optional
        The ``controller`` column (default the registered / policy name).
    env_id : str
        Env of a classical controller or a bare policy (``QuadSMC-v0``).
    env_kwargs : mapping, optional
        Extra env keyword arguments (e.g. ``duration``, ``obs_noise_std``, ``input_delay``).
    reset_options : mapping, optional
        ``options`` of every ``env.reset`` (e.g. ``{"params": plant}`` for a model mismatch:
        the controller keeps the scenario's parameters as its nominal model).
    window : (t0, t1)
        Window of the ``*_window_*`` metrics.
    timeseries : bool
        Also return the episodes' time series (``run_closed_loop`` format, concatenated,
        with ``scenario`` and per-scenario ``episode`` numbers).
    batched : bool
        Run a scenario's episodes together as the rows of the native vector env
        (:func:`rollout_batch`: one ``predict`` on the batch of observations per step) instead
        of one after the other on ``gym.make`` (:func:`rollout`).  Same rows, columns and
        meaning.  The classical controllers of the virtual inputs give the same numbers bit
        for bit (the vector env is the single env row for row and the controllers compute
        row by row); a learned policy's torch forward pass on a batch may differ from its
        one-row pass in the last float32 bits of an action (about 1e-7 to 1e-6), so its
        metrics agree to rounding -- except where a residual's barrier expert switches mode
        on such a difference, which can move a metric by a few per cent and an episode's
        failure by a control step.  Falls back to the
        sequential path, for that scenario only, where the vector env does not apply: a
        scenario with sensor noise (:func:`vector_supports`), a controller that acts on the
        measured state rather than through ``compute`` (the rotor-speed cascade), and a bare
        object with ``predict`` (its batch behaviour is unknown).

    Returns
    -------
    DataFrame (or ``(table, timeseries)``)
        Columns :data:`ID_COLUMNS`, ``episode``, every column of :func:`baselines.metrics`,
        ``seed``, and the totals ``effort`` (sum over the six inputs of ``effort_u / half^2``)
        and ``chattering`` (sum of ``chattering_u / half``) in normalised action units
        (``half`` = each input's half-range).
    """
    from quadsmc_gym.scenarios import Scenario, get_scenario

    subject = _subject(policy_or_name, name, env_id)
    if isinstance(scenarios, (str, os.PathLike, Scenario, Mapping)):
        scenarios = [scenarios]
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("scenarios must name at least one scenario, got []")
    tables, series = [], []
    for item in scenarios:
        # a registered name goes to the env as it is; anything else as the Scenario it gives
        if isinstance(item, str) and not item.lower().endswith((".yaml", ".yml", ".json")):
            scenario, target = item, item
        else:
            target = get_scenario(item)
            scenario = target.name
        sc_seeds = _seeds_for(seeds, scenario)
        frames, half = None, None
        if batched and subject.make_vec_env is not None and vector_supports(target):
            frames, half = _batched_frames(subject, target, sc_seeds, env_kwargs, reset_options)
        if frames is None:
            frames, half = _sequential_frames(subject, target, sc_seeds, env_kwargs,
                                              reset_options)
        rows = []
        for ep, (seed, ts) in enumerate(zip(sc_seeds, frames, strict=True)):
            m = metrics(ts, window=window).reset_index()
            m["episode"] = ep
            m["seed"] = seed
            rows.append(m)
            if timeseries:
                ts["episode"] = ep
                ts.insert(0, "scenario", scenario)
                series.append(ts)
        table = pd.concat(rows, ignore_index=True)
        table["effort"] = sum(table[f"effort_{n}"] / half[j] ** 2 for j, n in enumerate(INPUT_NAMES))
        table["chattering"] = sum(table[f"chattering_{n}"] / half[j]
                                  for j, n in enumerate(INPUT_NAMES))
        for col, val in (("controller", subject.name), ("kind", subject.kind),
                         ("algo", subject.algo), ("train_seed", subject.train_seed),
                         ("run", subject.run), ("scenario", scenario)):
            table.insert(0, col, val)
        tables.append(table)
    out = pd.concat(tables, ignore_index=True)
    if timeseries:
        return out, pd.concat(series, ignore_index=True)
    return out
