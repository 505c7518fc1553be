"""Shared helpers of the experiment scripts: output paths, provenance, atomic writes, the
report of the files a script wrote, the ``argv -> dataclass`` parser and the shared
``parse -> run -> report`` tail of every script (:func:`run_cli`).

Paths: a relative output or input path given to a script (``--out results``, a sweep file)
is relative to the current working directory (:func:`resolve_out`), as for any command-line
tool; the defaults (``results/...``, ``runs/...``) therefore land in the repository when the
script is run from the repository root, as the README's commands are.  :func:`repo_root` only
locates the code (its git commit), never an output.

Reporting: wrap a script's writes in :func:`record_written` and pass the collected paths to
:func:`report_written`, which prints one ``wrote <path>`` line per file unless the script's
shared ``--quiet`` flag is set (``quiet: bool = False`` in its argument dataclass).

Every file an experiment writes under ``results/`` says which command, commit, package
versions and seeds produced it (see ``docs/``):

* CSV files start with a ``# key: value`` comment header (:func:`write_csv_atomic`); read the
  data back with :func:`read_csv` (or ``pandas.read_csv(path, comment="#")``) and the header
  with :func:`read_csv_header`;
* Markdown files carry a provenance section (:func:`provenance_markdown`);
* PNG files carry the same keys as PNG text chunks and a one-line footer
  (:func:`save_figure`), and are always saved beside the CSV they were drawn from.

All writes go to a temporary file in the destination folder followed by :func:`os.replace`, so
a reader never sees a half-written file and an interrupted run leaves no partial result.

Provenance values that are not strings (seeds, versions) are written as one-line JSON, so the
header round-trips: ``read_csv_header(path)["seeds"] == [0]``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib.metadata
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "repo_root",
    "resolve_out",
    "record_written",
    "report_written",
    "git_state",
    "cpu_model",
    "package_versions",
    "provenance",
    "command_line",
    "write_text_atomic",
    "write_csv_atomic",
    "read_csv_header",
    "read_csv",
    "provenance_markdown",
    "save_figure",
    "parse_dataclass_args",
    "run_cli",
    "open_study",
    "check_positive",
    "check_integers",
    "check_choice",
    "check_subset",
]

#: Distributions whose versions every provenance record lists (``None`` if not installed).
#: Versions come from the installed metadata, so torch is never imported just to be named.
PACKAGES = ("numpy", "numba", "gymnasium", "pandas", "matplotlib", "scipy", "torch",
            "stable-baselines3", "quadsmc-gym")

T = TypeVar("T")


def repo_root() -> Path:
    """The folder holding the code (the parent of the ``experiments`` package).

    Used only to ask git which commit the code is (:func:`git_state`); never to place an
    output (in a non-editable install it is inside site-packages).
    """
    return Path(__file__).resolve().parents[1]


def resolve_out(path: str | os.PathLike) -> Path:
    """``path`` as an absolute path: ``~`` expanded, a relative path taken against the current
    working directory (as every command-line tool does)."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else Path.cwd() / p


# ---- report of the written files ------------------------------------------------------------
_RECORDERS: list[list[Path]] = []


class record_written:  # noqa: N801 (used as a function: ``with record_written() as paths``)
    """Collect the path of every file the atomic writers of this module write inside the block.

    ::

        with record_written() as written:
            write_csv_atomic(df, out / "table.csv", prov)
            save_figure(fig, out / "table.png", prov)
        report_written(written, quiet=args.quiet)

    Blocks nest (an inner block's files are also the outer block's); a file written twice is
    listed once.
    """

    def __enter__(self) -> list[Path]:
        self.paths: list[Path] = []
        _RECORDERS.append(self.paths)
        return self.paths

    def __exit__(self, *exc: object) -> None:
        _RECORDERS.remove(self.paths)


def _note_written(path: Path) -> None:
    for paths in _RECORDERS:
        if path not in paths:
            paths.append(path)


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it is below it, else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def report_written(paths: Iterable[str | os.PathLike], *, quiet: bool = False,
                   wall_s: float | None = None, file: Any = None) -> list[Path]:
    """Print ``wrote <path>`` for every path (relative to the working directory when below it).

    The one way the experiment scripts tell the user what they wrote; ``quiet`` (the scripts'
    shared ``--quiet`` flag) prints nothing.  ``wall_s`` adds a closing line with the count and
    the wall time.  Prints to ``file`` (default ``sys.stdout``), flushed.  Returns the paths.
    """
    out = [Path(p) for p in paths]
    if not quiet:
        stream = sys.stdout if file is None else file
        for p in out:
            print(f"wrote {_shown(p)}", file=stream)
        if wall_s is not None:
            print(f"{len(out)} file(s) in {wall_s:.1f} s", file=stream)
        stream.flush()
    return out


# ---- provenance -----------------------------------------------------------------------------
def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=repo_root(), capture_output=True, text=True,
                             check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def git_state() -> tuple[str, bool | None]:
    """``(commit, dirty)`` of the repository.

    ``commit`` is ``git rev-parse HEAD`` of the checkout holding the code (``"unknown"`` when
    the code is not the top of a git checkout, e.g. an installed copy).  ``dirty`` is
    True when any file outside ``results/`` differs from that commit (modified, staged or
    untracked, per ``git status --porcelain``): the code that ran is then not exactly the
    commit.  Generated results are excluded, since writing them must not make the next run
    "dirty".  ``None`` if git is unavailable.
    """
    top = _git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != repo_root():
        # not a checkout of this code (e.g. an installed copy inside another repository)
        return "unknown", None
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return "unknown", None
    status = _git("status", "--porcelain", "--", ".", ":(exclude)results")
    return commit, (None if status is None else bool(status))


def package_versions() -> dict[str, str | None]:
    """Python and :data:`PACKAGES` versions (installed metadata; ``None`` if absent)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the platform's processor name elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _machine() -> str:
    cpu = cpu_model()
    return f"{platform.system()} {platform.release()} {platform.machine()}; {cpu}; {os.cpu_count()} logical CPUs"


def provenance(command: str | Sequence[str], seeds: Iterable[int] | int | None) -> dict[str, Any]:
    """The provenance record of one experiment run.

    Parameters
    ----------
    command : str or sequence of str
        The command line that regenerates the file (a sequence is shell-quoted and joined).
    seeds : int, iterable of int or None
        Every seed the run used (``None``: the run is deterministic and draws no random numbers;
        recorded as an empty list).

    Returns
    -------
    dict
        ``command, commit, dirty, time_utc, versions (dict), seeds (list), machine``.
    """
    if not isinstance(command, str):
        command = shlex.join(str(c) for c in command)
    if seeds is None:
        seed_list: list[int] = []
    elif isinstance(seeds, int):
        seed_list = [int(seeds)]
    else:
        seed_list = [int(s) for s in seeds]
    commit, dirty = git_state()
    return {
        "command": command,
        "commit": commit,
        "dirty": dirty,
        "time_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "versions": package_versions(),
        "seeds": seed_list,
        "machine": _machine(),
    }


def _value_text(value: Any) -> str:
    if isinstance(value, str):
        text = value
    else:
        text = json.dumps(value, sort_keys=False, default=str)
    return " ".join(text.splitlines())  # one physical line per key


def _header_lines(prov: dict[str, Any]) -> list[str]:
    lines = []
    for key, value in prov.items():
        if not isinstance(key, str) or not key or ":" in key or key != key.strip():
            raise ValueError(f"provenance key must be a non-empty string without ':', got {key!r}")
        lines.append(f"# {key}: {_value_text(value)}")
    return lines


# ---- atomic writes --------------------------------------------------------------------------
def _atomic(path: Path, write: Callable[[str], None]) -> Path:
    """Run ``write(tmp)`` on a temp file beside ``path``, then ``os.replace`` it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _note_written(path)
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; create the folder if needed."""

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)

    return _atomic(Path(path), write)


def write_csv_atomic(df, path: str | os.PathLike, provenance: dict[str, Any],
                     *, notes: dict[str, Any] | None = None, float_format: str = "%.7g",
                     index: bool = False) -> Path:
    """Write ``df`` as CSV with a ``# key: value`` provenance header, atomically.

    Parameters
    ----------
    df : pandas.DataFrame
    path : path
    provenance : dict
        From :func:`provenance` (written first, in order).
    notes : dict, optional
        Further header keys about this file (e.g. ``sample_rate_hz``, ``decimated``, column
        descriptions), written after the provenance.
    float_format : str
        ``printf`` format of floats (7 significant digits keeps the files modest).
    index : bool
        Write the frame's index as a column.
    """
    header = _header_lines({**provenance, **(notes or {})})

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write("\n".join(header) + "\n")
            df.to_csv(fh, index=index, float_format=float_format, lineterminator="\n")

    return _atomic(Path(path), write)


def read_csv_header(path: str | os.PathLike) -> dict[str, Any]:
    """The ``# key: value`` header of a CSV written by :func:`write_csv_atomic`.

    JSON values (lists, dicts, numbers, booleans, null) are decoded; anything else stays a
    string.
    """
    out: dict[str, Any] = {}
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            key, sep, value = line[1:].strip().partition(":")
            if not sep:
                continue
            value = value.strip()
            try:
                out[key.strip()] = json.loads(value)
            except json.JSONDecodeError:
                out[key.strip()] = value
    return out


def read_csv(path: str | os.PathLike, **kwargs):
    """The data of a CSV written by :func:`write_csv_atomic` (the leading ``#`` header lines
    are skipped, so a ``#`` inside a value is safe, unlike ``comment="#"``)."""
    import pandas as pd

    n = 0
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            n += 1
    return pd.read_csv(path, skiprows=n, **kwargs)


def provenance_markdown(prov: dict[str, Any]) -> str:
    """A Markdown "Provenance" section listing every key of ``prov``."""
    versions = prov.get("versions", {})
    lines = ["## Provenance", "",
             f"- command (from the repository root): `{prov.get('command', '?')}`",
             f"- commit: `{prov.get('commit', '?')}`"
             + (" (with uncommitted changes outside results/)" if prov.get("dirty") else ""),
             f"- generated (UTC): {prov.get('time_utc', '?')}",
             f"- seeds: {_value_text(prov.get('seeds', []))}",
             "- versions: " + ", ".join(f"{k} {v}" for k, v in versions.items() if v is not None),
             f"- machine: {prov.get('machine', '?')}"]
    for key, value in prov.items():
        if key not in ("command", "commit", "dirty", "time_utc", "seeds", "versions", "machine"):
            lines.append(f"- {key}: {_value_text(value)}")
    return "\n".join(lines) + "\n"


def save_figure(fig, path: str | os.PathLike, provenance: dict[str, Any] | None = None,
                *, dpi: int = 120, footer: bool = True) -> Path:
    """Save a matplotlib figure as PNG atomically, with the provenance embedded.

    The provenance keys are stored as PNG text chunks (``quadsmc:<key>``; ``Software`` gets the
    command and commit); with ``footer`` a small grey line naming the command, commit and the
    CSV beside the figure is drawn at the bottom.  Works with a bare
    :class:`matplotlib.figure.Figure` (no pyplot state); a pyplot figure is closed afterwards.
    """
    path = Path(path)
    meta: dict[str, str] = {}
    if provenance is not None:
        meta = {f"quadsmc:{k}": _value_text(v) for k, v in provenance.items()}
        meta["Software"] = f"{provenance.get('command', '')} @ {provenance.get('commit', '')}"
        if footer:
            engine = fig.get_layout_engine()
            if engine is not None and hasattr(engine, "set") and "rect" in engine.get():
                engine.set(rect=(0.0, 0.02, 1.0, 0.98))  # room for the footer
            commit = str(provenance.get("commit", "?"))[:10]
            dirty = "+dirty" if provenance.get("dirty") else ""
            fig.text(0.995, 0.003, f"{provenance.get('command', '')}  |  commit {commit}{dirty}  |  "
                     f"data: {path.with_suffix('.csv').name}", ha="right", va="bottom",
                     fontsize=6, color="0.45")

    def write(tmp: str) -> None:
        fig.savefig(tmp, format="png", dpi=dpi, metadata=meta)

    try:
        return _atomic(path, write)
    finally:
        if "matplotlib.pyplot" in sys.modules:  # a pyplot-managed figure: release it
            sys.modules["matplotlib.pyplot"].close(fig)


# ---- command line ---------------------------------------------------------------------------
def _flag_value(value: Any) -> list[str]:
    if isinstance(value, (tuple, list)):
        return [str(v) for v in value]
    return [str(value)]


#: Fields of the scripts' argument dataclasses that change what is printed, not what is
#: computed: :func:`command_line` leaves them out of the recorded command.
OUTPUT_ONLY_FIELDS = ("quiet", "progress_bar", "progress_interval")


def command_line(module: str, args: Any) -> str:
    """``python -m module`` plus a ``--flag value`` for every field of the dataclass ``args``
    that differs from its default (except :data:`OUTPUT_ONLY_FIELDS`): the command that
    regenerates the run."""
    parts = ["python", "-m", module]
    default = type(args)()
    for f in dataclasses.fields(args):
        value = getattr(args, f.name)
        if value == getattr(default, f.name) or f.name in OUTPUT_ONLY_FIELDS:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + f.name.replace("_", "-"))
        else:
            parts += [flag, *_flag_value(value)]
    return shlex.join(parts)


def _script_of(obj: Any) -> tuple[str, str | None]:
    """``(module name, module docstring)`` of the module defining ``obj`` (its import name, also
    when it runs as ``python -m``, where the module is ``__main__``)."""
    mod = sys.modules.get(obj.__module__)
    spec = getattr(mod, "__spec__", None)
    name = spec.name if spec is not None and spec.name else obj.__module__
    return name, getattr(mod, "__doc__", None)


def parse_dataclass_args(cls: type[T], argv: Sequence[str] | None = None, *,
                         prog: str | None = None, description: str | None = None) -> T:
    """Parse ``argv`` into the dataclass ``cls`` with `tyro <https://brentyi.github.io/tyro/>`_.

    One ``--flag`` per field (``_`` -> ``-``), typed by the field's annotation; ``bool`` fields
    get ``--flag/--no-flag``, tuple fields take one or more values; ``--help`` shows each
    field's attribute docstring and default.  ``prog`` and ``description`` default to
    ``python -m <module>`` and the docstring of the module defining ``cls``.  A ``ValueError``
    raised by the dataclass' validation becomes a usage error (exit status 2) naming the problem.
    """
    import tyro

    module, doc = _script_of(cls)
    prog = f"python -m {module}" if prog is None else prog
    description = doc if description is None else description
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        return tyro.cli(cls, args=args, prog=prog, description=description,
                        config=(tyro.conf.OmitArgPrefixes,))
    except ValueError as exc:
        print(f"usage: {prog} [-h] [OPTIONS]\n{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


# ---- argument checks of the scripts' dataclasses -----------------------------------------------
def check_positive(args: Any, *names: str) -> None:
    """Each field ``names`` of the dataclass ``args`` is a finite number > 0, else
    ``ValueError`` naming ``<Class>.<field>``, the range and the value."""
    for name in names:
        v = getattr(args, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise ValueError(f"{type(args).__name__}.{name} must be in (0, inf), got {v!r}")


def check_integers(args: Any, minimum: int, *names: str) -> None:
    """Each field ``names`` of ``args`` is an integer >= ``minimum``, else ``ValueError``."""
    for name in names:
        v = getattr(args, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ValueError(f"{type(args).__name__}.{name} must be an integer >= {minimum}, "
                             f"got {v!r}")


def check_choice(args: Any, name: str, allowed: Iterable[Any]) -> None:
    """The field ``name`` of ``args`` is one of ``allowed``, else ``ValueError``."""
    allowed = tuple(allowed)
    if getattr(args, name) not in allowed:
        raise ValueError(f"{type(args).__name__}.{name} must be one of {allowed}, got "
                         f"{getattr(args, name)!r}")


def check_subset(args: Any, name: str, allowed: Iterable[Any]) -> None:
    """The field ``name`` of ``args`` is a non-empty sequence of values in ``allowed``."""
    allowed = tuple(allowed)
    value = getattr(args, name)
    if not value or any(v not in allowed for v in value):
        raise ValueError(f"{type(args).__name__}.{name} must be a non-empty subset of {allowed}, "
                         f"got {value!r}")


# ---- the scripts' shared start and tail -------------------------------------------------------
def open_study(module: str, args: Any, seeds: Iterable[int] | int | None,
               out: str | os.PathLike | None = None) -> tuple[Path, dict[str, Any]]:
    """``(output folder, provenance)`` of one run of the script ``module``: the folder
    ``out`` (default the dataclass' ``out`` field) resolved against the working directory and
    created, and the record of :func:`provenance` for the command that regenerates the run."""
    folder = resolve_out(args.out if out is None else out)
    folder.mkdir(parents=True, exist_ok=True)
    return folder, provenance(command_line(module, args), seeds)


R = TypeVar("R")


def run_cli(cls: type[T], study: Callable[[T], R], args: T | Sequence[str] | None = None, *,
            refusals: tuple[type[BaseException], ...] = ()) -> R:
    """The tail every experiment script shares: parse, run, report what was written.

    ``args`` is an instance of the argument dataclass ``cls`` (used as it is), an ``argv`` list
    or ``None`` (``sys.argv[1:]``), parsed by :func:`parse_dataclass_args`.  ``study(args)``
    runs inside :func:`record_written`; afterwards :func:`report_written` prints every file it
    wrote and the wall time, unless the dataclass' ``quiet`` field is set.  Returns what
    ``study`` returns.  ``--help`` names the program ``python -m <module of study>`` and shows
    that module's docstring.  When ``args`` comes from the command line (not an instance), an
    exception of ``refusals`` (e.g. :class:`baselines.runfiles.RunFileError`: a run that cannot
    be loaded whole) prints ``python -m <module>: error: <message>`` and exits with status 2
    instead of a traceback.  A script is then::

        def main(args: MyArgs | Sequence[str] | None = None) -> dict:
            return run_cli(MyArgs, _study, args)

        if __name__ == "__main__":
            main()
    """
    module, doc = _script_of(study)
    from_argv = not isinstance(args, cls)
    if from_argv:
        args = parse_dataclass_args(cls, args, prog=f"python -m {module}", description=doc)
    t0 = time.perf_counter()
    with record_written() as written:
        try:
            result = study(args)
        except refusals as exc:
            if not from_argv:
                raise
            print(f"python -m {module}: error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
    report_written(written, quiet=bool(getattr(args, "quiet", False)),
                   wall_s=time.perf_counter() - t0)
    return result
