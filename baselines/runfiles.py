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

__all__ = ["RunFileError", "read_json", "require_keys", "read_yaml", "require_file", "read_pickle",
           "read_sb3_model"]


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


def read_pickle(path: str | os.PathLike, what: str = "pickle file") -> Any:
    """Unpickle the file ``path`` (a file the project wrote itself, e.g. ``vecnormalize.pkl``).

    A missing, empty, cut-short or otherwise unreadable file raises :class:`RunFileError`.
    """
    import pickle

    p = require_file(path, what)
    try:
        with open(p, "rb") as fh:
            return pickle.load(fh)
    except EOFError:
        raise RunFileError(p, f"{what} is empty or was cut short") from None
    except (pickle.UnpicklingError, AttributeError, ImportError, IndexError, TypeError,
            ValueError, UnicodeDecodeError) as exc:
        raise RunFileError(p, f"{what} is corrupt ({type(exc).__name__}: {exc})") from None


def read_sb3_model(path: str | os.PathLike, algo_cls: Any, what: str = "model zip",
                   **load_kwargs: Any) -> Any:
    """``algo_cls.load(path, **load_kwargs)`` (a stable-baselines3 algorithm class), with a
    :class:`RunFileError` naming ``path`` if the zip is missing, corrupt or of another
    algorithm."""
    import zipfile

    p = require_file(path, what)
    if not zipfile.is_zipfile(p):
        raise RunFileError(p, f"{what} is not a zip archive; the file is corrupt or was cut short")
    try:
        return algo_cls.load(str(p), **load_kwargs)
    except Exception as exc:  # SB3 raises many types (KeyError, RuntimeError, pickle errors)
        raise RunFileError(p, f"{what} cannot be loaded as a {algo_cls.__name__} model "
                              f"({type(exc).__name__}: {' '.join(str(exc).split())[:300]})") from None
