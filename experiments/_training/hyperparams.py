"""Hyperparameter files of ``experiments.train``: rl-zoo3's format, read the way rl-zoo3 reads it.

A file maps env ids to blocks of rl-zoo3 hyperparameters (``n_envs``, ``n_timesteps``,
``policy``, ``normalize``, ``env_wrapper``, ``env_kwargs``, ``callback`` and the algorithm's own
keyword arguments), so ``python -m rl_zoo3.train --conf-file`` runs it as it stands.  Wrappers
and callbacks are ``module.Class`` names, optionally with a kwargs dict.  The project's
training recipes are callbacks of :mod:`experiments._training.callbacks`
(``ResidualInit``, ``ExpertWarmStart``, ``ExpertImitation``, ``ActorDelay``,
``ActorAverage``); the settings
rl-zoo3 has no key for, the evaluation env's wrappers and the vectorisation of the training envs,
are top-level ``eval_env_wrapper:`` and ``vec_env:`` sections keyed by env id, which rl-zoo3
ignores (it only reads the block of its ``--env``).

:func:`resolve` turns a block into a :class:`Recipe`: what ``experiments.train`` builds the envs,
the model and the callbacks from.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines.runfiles import RunFileError, read_yaml

HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"
EVAL_SECTION = "eval_env_wrapper"
"""Top-level section of a hyperparameter file: env id -> the evaluation env's wrapper list."""
VEC_SECTION = "vec_env"
"""Top-level section of a hyperparameter file: env id -> ``{type: native | dummy,
stagger_starts: bool}``, how ``experiments.train`` vectorises the training envs
(:func:`experiments._training.core.make_venv`; default ``native``, not staggered)."""
SECTIONS = (EVAL_SECTION, VEC_SECTION)
MONITOR = "stable_baselines3.common.monitor.Monitor"
"""A wrapper entry ``experiments.train`` skips: its own ``Monitor`` is already outermost
(rl-zoo3 puts its ``Monitor`` innermost, so the files end a wrapper list that ends episodes
early with this one)."""
SCHEDULED_KEYS = ("learning_rate", "clip_range")


def read_table(path: Path) -> dict[str, Any]:
    """The hyperparameter file ``path`` as a mapping (errors name the file)."""
    table = read_yaml(path, "hyperparameter file")
    if not isinstance(table, dict):
        raise RunFileError(path, f"hyperparameter file must map env ids to blocks, got "
                                 f"{type(table).__name__}")
    return table


def load_block(path: Path, env_id: str) -> dict[str, Any]:
    """The hyperparameter block of ``env_id`` in ``path`` (a copy), with the file's
    ``eval_env_wrapper`` entry for ``env_id`` (if any) added under that key."""
    table = read_table(path)
    envs = sorted(k for k in table if k not in SECTIONS)
    if env_id not in envs:
        raise RunFileError(path, f"hyperparameter file has no entry for env id {env_id!r} "
                                 f"(has {envs})")
    if not isinstance(table[env_id], dict):
        raise RunFileError(path, f"hyperparameter block {env_id!r} must be a mapping, got "
                                 f"{type(table[env_id]).__name__}")
    block = dict(table[env_id])
    for name in SECTIONS:
        section = table.get(name) or {}
        if not isinstance(section, dict):
            raise RunFileError(path, f"'{name}' must map env ids to entries, got "
                                     f"{type(section).__name__}")
        if env_id in section:
            if name in block:
                raise RunFileError(path, f"{env_id!r}: '{name}' is given both in the block "
                                         f"and in the top-level section")
            block[name] = section[env_id]
    return block


def eval_expr(text: str) -> Any:
    """rl-zoo3 stores ``policy_kwargs`` / ``normalize`` as Python expressions."""
    import torch.nn as nn

    return eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn, "True": True, "False": False})  # noqa: S307


class LinearSchedule:
    """rl-zoo3's ``lin_<value>``: ``value * progress_remaining`` (SB3 passes 1 -> 0 over the run;
    a resumed run keeps the original total, so the schedule continues where it stopped)."""

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * float(progress_remaining)

    def __repr__(self) -> str:
        return f"lin_{self.initial:g}"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LinearSchedule) and other.initial == self.initial

    __hash__ = None  # type: ignore[assignment]


def schedule(key: str, value: Any) -> Any:
    """A string ``lin_<float>`` becomes a :class:`LinearSchedule` (rl-zoo3's format)."""
    if not isinstance(value, str):
        return value
    kind, _, number = value.partition("_")
    try:
        initial = float(number)
    except ValueError:
        initial = None
    if kind != "lin" or initial is None or not np.isfinite(initial) or initial <= 0:
        raise ValueError(f"hyperparameter {key} must be a positive number or 'lin_<positive "
                         f"float>' (rl-zoo3's linear schedule), got {value!r}")
    return LinearSchedule(initial)


def import_name(name: str, what: str) -> Any:
    """The object ``module.Class`` (rl-zoo3's naming of wrappers and callbacks)."""
    mod, _, attr = str(name).rpartition(".")
    if not mod or not attr or ":" in str(name):
        raise ValueError(f"{what} must be named 'module.Class' (rl-zoo3's format), got {name!r}")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"{what} {name!r} cannot be imported ({exc})") from None


def entries(spec: Any, what: str) -> list[tuple[str, dict[str, Any]]]:
    """An rl-zoo3 list of ``module.Class`` names or ``{name: kwargs}`` dicts as
    ``[(name, kwargs)]`` (a single entry may stand alone)."""
    if spec is None:
        return []
    out = []
    for item in spec if isinstance(spec, list) else [spec]:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            ((name, kw),) = item.items()
            if kw is not None and not isinstance(kw, dict):
                raise ValueError(f"{what} {name!r}: the kwargs must be a mapping, got {kw!r}")
            out.append((str(name), dict(kw or {})))
        else:
            raise ValueError(f"{what} entries must be 'module.Class' or {{'module.Class': "
                             f"kwargs}}, got {item!r}")
    return out


def wrapper_factory(spec: Any):
    """rl-zoo3 ``env_wrapper``: a function applying the listed wrappers in order (``None`` if
    there are none).  The ``Monitor`` entry (:data:`MONITOR`) is left out."""
    wrappers = [(import_name(name, "env_wrapper"), kw) for name, kw in entries(spec, "env_wrapper")
                if name != MONITOR]
    if not wrappers:
        return None

    def wrap(env):
        for cls, kw in wrappers:
            env = cls(env, **kw)
        return env

    return wrap


def normalize_kwargs(hp: dict[str, Any]) -> dict[str, Any] | None:
    """rl-zoo3's ``normalize``: ``None`` (off) or the ``VecNormalize`` keyword arguments."""
    norm = hp.get("normalize", False)
    if isinstance(norm, str):
        norm = eval_expr(norm)
    if norm is True:
        return {}
    if not norm:
        return None
    return dict(norm)


@dataclass
class Recipe:
    """A resolved hyperparameter block: everything ``experiments.train`` builds a run from."""

    n_envs: int
    timesteps: int
    env_kwargs: dict[str, Any]
    env_wrapper: Any
    eval_env_wrapper: Any
    policy: str
    normalize: dict[str, Any] | None
    algo_kwargs: dict[str, Any]
    """Keyword arguments of the SB3 algorithm (schedules and ``policy_kwargs`` evaluated)."""
    residual_init: bool = False
    residual_log_std: float | None = None
    warmstart_steps: int = 0
    warmstart_noise: float = 0.0
    actor_delay: int = 0
    actor_average: dict[str, Any] | None = None
    """``{"start": <env steps>, "decay": <float or None>}`` of ``ActorAverage``."""
    imitation: Any = None
    """The :class:`~experiments._training.imitation.ImitationSettings` of ``ExpertImitation``
    (``None``: no imitation)."""
    callbacks: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    """Other ``callback`` entries, instantiated as rl-zoo3 does."""
    vec_env: str = "native"
    """``native`` (one native vector env where the env allows it) or ``dummy`` (``DummyVecEnv``)."""
    stagger_starts: bool = False
    """Start the first episode of training env ``i`` at step ``i * max_steps // n_envs``."""


def resolve(block: dict[str, Any], *, timesteps: int = 0, n_envs: int = 0,
            env_kwargs: dict[str, Any] | None = None) -> Recipe:
    """Resolve an rl-zoo3 block (``timesteps``/``n_envs`` > 0 and ``env_kwargs`` override the
    block's, as the command line does)."""
    from experiments._training import callbacks as cbs

    hp = dict(block)
    n = n_envs or int(hp.pop("n_envs", 1))
    hp.pop("n_envs", None)
    if not timesteps and "n_timesteps" not in hp:
        raise ValueError("a hyperparameter block needs n_timesteps (the training budget in env "
                         "steps), or pass --timesteps")
    total = timesteps or int(float(hp.pop("n_timesteps")))
    hp.pop("n_timesteps", None)
    wrapper_spec = hp.pop("env_wrapper", None)
    recipe = Recipe(
        n_envs=n, timesteps=total,
        env_kwargs={**dict(hp.pop("env_kwargs", None) or {}), **dict(env_kwargs or {})},
        env_wrapper=wrapper_spec, eval_env_wrapper=hp.pop(EVAL_SECTION, wrapper_spec),
        policy=hp.pop("policy", "MlpPolicy"), normalize=normalize_kwargs(hp), algo_kwargs={})
    hp.pop("normalize", None)
    vec = hp.pop(VEC_SECTION, None) or {}
    unknown = set(vec) - {"type", "stagger_starts"} if isinstance(vec, dict) else {"?"}
    if unknown or vec.get("type", "native") not in ("native", "dummy"):
        raise ValueError(f"{VEC_SECTION} must be {{type: native | dummy, stagger_starts: bool}}, "
                         f"got {vec!r}")
    recipe.vec_env = str(vec.get("type", "native"))
    recipe.stagger_starts = bool(vec.get("stagger_starts", False))
    wrapper_factory(recipe.env_wrapper)  # every name imports, or a ValueError now
    wrapper_factory(recipe.eval_env_wrapper)
    for name, kw in entries(hp.pop("callback", None), "callback"):
        cls = import_name(name, "callback")
        if cls is cbs.ResidualInit:
            recipe.residual_init = True
            recipe.residual_log_std = cls(**kw).log_std
        elif cls is cbs.ExpertWarmStart:
            cb = cls(**kw)
            recipe.warmstart_steps, recipe.warmstart_noise = cb.steps, cb.noise
        elif cls is cbs.ActorDelay:
            recipe.actor_delay = cls(**kw).steps
        elif cls is cbs.ActorAverage:
            cb = cls(**kw)
            recipe.actor_average = {"start": cb.start, "decay": cb.decay}
        elif cls is cbs.ExpertImitation:
            recipe.imitation = cls(**kw).settings
        else:
            recipe.callbacks.append((name, kw))
    if "policy_kwargs" in hp and isinstance(hp["policy_kwargs"], str):
        hp["policy_kwargs"] = eval_expr(hp["policy_kwargs"])
    for key in SCHEDULED_KEYS:
        if key in hp:
            hp[key] = schedule(key, hp[key])
    recipe.algo_kwargs = hp
    return recipe


def callback_kwargs(block: dict[str, Any], cls_name: str) -> dict[str, Any] | None:
    """The kwargs dict (mutable, in ``block``) of the ``callback`` entry whose class is named
    ``cls_name`` (e.g. ``"ExpertWarmStart"``); ``None`` if the block has none."""
    for item in block.get("callback") or []:
        if isinstance(item, dict):
            ((name, kw),) = item.items()
            if name.rpartition(".")[2] == cls_name:
                if kw is None:
                    item[name] = kw = {}
                return kw
        elif isinstance(item, str) and item.rpartition(".")[2] == cls_name:
            return {}
    return None


def remove_callback(block: dict[str, Any], cls_name: str) -> None:
    """Drop the ``callback`` entries of ``block`` whose class is named ``cls_name``."""
    def name(item: Any) -> str:
        return str(next(iter(item)) if isinstance(item, dict) else item).rpartition(".")[2]

    if block.get("callback"):
        block["callback"] = [c for c in block["callback"] if name(c) != cls_name]
