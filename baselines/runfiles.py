"""Reading back the files a run leaves behind, with errors that name the file.

Every file the project reads back (``config.json``, ``latest.json``, ``progress.json``,
``trial.json``, ``done.json``, ``vecnormalize.pkl``, model zips, scenario and YAML files) goes
through these helpers, so a missing or corrupt file raises :class:`RunFileError` -- a
``ValueError`` whose message names the file and says what is wrong -- instead of a bare
``JSONDecodeError`` or ``KeyError`` naming nothing.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["RunFileError", "read_json", "require_keys", "read_yaml", "require_file",
           "read_model_data", "model_algo", "check_model_algo", "load_sb3_model",
           "load_vecnormalize", "read_pickle", "load_replay_buffer"]


class RunFileError(ValueError):
    """A file of a run (or a config file) is missing, unreadable or incomplete.

    ``path`` is the offending file; the message always contains it.
    """

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def require_file(path: str | os.PathLike, what: str = "file") -> Path:
    """``path`` as a :class:`~pathlib.Path` if it is an existing file, else :class:`RunFileError`."""
    p = Path(path)
    if not p.is_file():
        raise RunFileError(p, f"{what} is missing" if not p.exists() else f"{what} is not a file")
    return p


def require_keys(path: str | os.PathLike, data: Any, keys: Iterable[str],
                 where: str = "") -> Mapping[str, Any]:
    """Check that ``data`` (read from ``path``) is a mapping holding every key of ``keys``.

    ``where`` names the sub-object (e.g. ``"args"``) for the message.
    """
    label = f"'{where}'" if where else "the top level"
    if not isinstance(data, Mapping):
        raise RunFileError(path, f"{label} must be a JSON object, got {type(data).__name__}")
    missing = [k for k in keys if k not in data]
    if missing:
        raise RunFileError(path, f"{label} lacks the key(s) {', '.join(map(repr, missing))}")
    return data


def read_json(path: str | os.PathLike, required: Iterable[str] = (), what: str = "JSON file") -> Any:
    """Parse the JSON file ``path``; with ``required``, it must be an object holding those keys."""
    p = require_file(path, what)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise RunFileError(p, f"{what} is not UTF-8 text ({exc.reason})") from None
    except json.JSONDecodeError as exc:
        raise RunFileError(p, f"{what} is not valid JSON (line {exc.lineno}, column {exc.colno}: "
                              f"{exc.msg}); the file is corrupt or was cut short") from None
    required = list(required)
    if required:
        require_keys(p, data, required)
    return data


def read_yaml(path: str | os.PathLike, what: str = "YAML file") -> Any:
    """Parse the YAML file ``path`` (safe loader)."""
    import yaml

    p = require_file(path, what)
    try:
        return yaml.safe_load(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise RunFileError(p, f"{what} is not UTF-8 text ({exc.reason})") from None
    except yaml.YAMLError as exc:
        raise RunFileError(p, f"{what} is not valid YAML: {' '.join(str(exc).split())}") from None


# ---- stable-baselines3 files (SB3 is imported only when one is read) ----------------------
#: The ``__module__`` of the policy class an SB3 model zip of each algorithm records.
POLICY_MODULES = {"ppo": ("stable_baselines3.common.policies", "stable_baselines3.ppo.policies"),
                  "sac": ("stable_baselines3.sac.policies",)}

_PICKLE_ERRORS = (EOFError, AttributeError, ImportError, IndexError, KeyError, TypeError,
                  ValueError, MemoryError, OverflowError)


def read_model_data(path: str | os.PathLike, what: str = "model zip") -> dict[str, Any]:
    """The ``data`` JSON of the stable-baselines3 model zip ``path`` (nothing unpickled).

    Raises :class:`RunFileError` if the file is missing, is not a zip archive, lacks the
    ``data``, ``policy.pth`` entries, or its ``data`` is not JSON.
    """
    import zipfile

    p = require_file(path, what)
    try:
        with zipfile.ZipFile(p) as zf:
            names = set(zf.namelist())
            missing = [n for n in ("data", "policy.pth") if n not in names]
            if missing:
                raise RunFileError(p, f"{what} lacks the archive entr(y/ies) {missing}; it is not "
                                      f"a stable-baselines3 model")
            raw = zf.read("data")
    except zipfile.BadZipFile as exc:
        raise RunFileError(p, f"{what} is not a zip archive ({exc}); the file is corrupt or was "
                              f"cut short") from None
    except (OSError, EOFError, zipfile.LargeZipFile) as exc:
        raise RunFileError(p, f"{what} cannot be read ({type(exc).__name__}: {exc})") from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFileError(p, f"{what}: its 'data' entry is not valid JSON ({exc})") from None
    return dict(require_keys(p, data, ["policy_class"], where="data"))


def model_algo(path: str | os.PathLike) -> str | None:
    """``"ppo"`` or ``"sac"``: the algorithm whose policy class the model zip records
    (:data:`POLICY_MODULES`); ``None`` if it is neither."""
    cls = read_model_data(path)["policy_class"]
    module = cls.get("__module__") if isinstance(cls, Mapping) else None
    for algo, modules in POLICY_MODULES.items():
        if module in modules:
            return algo
    return None


def check_model_algo(path: str | os.PathLike, algo: str) -> Path:
    """Refuse (:class:`RunFileError`) a model zip that holds another algorithm's policy than
    ``algo`` (``"ppo"`` or ``"sac"``)."""
    found = model_algo(path)
    if found is not None and found != algo:
        raise RunFileError(path, f"model zip holds a {found.upper()} policy, but the algorithm "
                                 f"asked for is {algo.upper()} (algo={algo!r}); pass algo "
                                 f"{found!r} or another model")
    return Path(path)


def load_sb3_model(path: str | os.PathLike, algo: str, **kwargs: Any):
    """``PPO.load`` / ``SAC.load`` of ``path`` (``algo`` ``"ppo"`` or ``"sac"``), refused with a
    :class:`RunFileError` naming the file if it is missing, corrupt, or another algorithm's.

    ``kwargs`` go to ``load`` (``env``, ``device``, hyperparameters to replace...).  An error
    of SB3 about a mismatch of the passed ``env`` or hyperparameters (``ValueError`` /
    ``KeyError``) is re-raised as a :class:`RunFileError` naming the file too.
    """
    import zipfile

    if algo not in POLICY_MODULES:
        raise ValueError(f"algo must be one of {tuple(POLICY_MODULES)}, got {algo!r}")
    p = check_model_algo(path, algo)
    from stable_baselines3 import PPO, SAC

    cls = PPO if algo == "ppo" else SAC
    try:
        return cls.load(str(p), **kwargs)
    except zipfile.BadZipFile as exc:
        raise RunFileError(p, f"model zip is corrupt ({exc})") from None
    except (RuntimeError, EOFError, OSError) as exc:  # torch: truncated/invalid policy.pth
        raise RunFileError(p, f"model zip cannot be loaded ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:300]})") from None
    except (ValueError, KeyError, AssertionError) as exc:
        raise RunFileError(p, f"model zip does not fit ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:300]})") from None


def read_pickle(path: str | os.PathLike, what: str = "pickle file") -> Any:
    """Unpickle ``path`` (a file the project wrote itself), turning every unpickling error
    into a :class:`RunFileError` naming the file."""
    import pickle

    p = require_file(path, what)
    try:
        with open(p, "rb") as fh:
            return pickle.load(fh)  # noqa: S301 (the project's own run files)
    except pickle.UnpicklingError as exc:
        raise RunFileError(p, f"{what} is not a valid pickle ({exc}); the file is corrupt or "
                              f"was cut short") from None
    except _PICKLE_ERRORS as exc:
        raise RunFileError(p, f"{what} cannot be unpickled ({type(exc).__name__}: {exc}); the "
                              f"file is corrupt, cut short or from incompatible versions") from None


def load_vecnormalize(path: str | os.PathLike, venv: Any = None):
    """The ``VecNormalize`` statistics saved at ``path``, wrapping ``venv`` if given.

    Refused with a :class:`RunFileError` naming the file if it is missing, corrupt, not a
    ``VecNormalize`` object, has no observation statistics, or its observation shape differs
    from ``venv``'s.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    what = "VecNormalize statistics"
    obj = read_pickle(path, what)
    if not isinstance(obj, VecNormalize):
        raise RunFileError(path, f"{what}: expected a pickled VecNormalize, got "
                                 f"{type(obj).__module__}.{type(obj).__name__}")
    state = vars(obj)  # not getattr: an unpickled wrapper without its venv recurses on a miss
    rms = state.get("obs_rms")
    if state.get("norm_obs", True) and rms is None:
        raise RunFileError(path, f"{what} hold no observation statistics (obs_rms)")
    if venv is not None:
        want, got = tuple(venv.observation_space.shape), tuple(obj.observation_space.shape)
        if want != got:
            raise RunFileError(path, f"{what} are for observations of shape {got}, the env's are "
                                     f"{want}")
        obj.set_venv(venv)
    return obj


def load_replay_buffer(model: Any, path: str | os.PathLike) -> None:
    """``model.load_replay_buffer(path)`` (SB3 off-policy), refused with a
    :class:`RunFileError` naming the file if it is missing, corrupt or not a replay buffer."""
    import pickle

    what = "replay buffer"
    p = require_file(path, what)
    try:
        model.load_replay_buffer(str(p))
    except pickle.UnpicklingError as exc:
        raise RunFileError(p, f"{what} is not a valid pickle ({exc}); the file is corrupt or "
                              f"was cut short") from None
    except AssertionError:
        raise RunFileError(p, f"{what}: the file holds no SB3 ReplayBuffer") from None
    except _PICKLE_ERRORS as exc:
        raise RunFileError(p, f"{what} cannot be unpickled ({type(exc).__name__}: {exc})") from None
