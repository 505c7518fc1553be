"""Package metadata and the install extras, read from ``pyproject.toml``.

* The version is written once, ``quadsmc_gym.__version__``, which setuptools reads
  (``dynamic = ["version"]``); the installed metadata agrees with it.
* ``py.typed`` markers ship with the typed packages; the licence is an SPDX expression.
* Every third-party import of ``quadsmc_gym``, ``baselines`` and ``experiments`` is a declared
  dependency: what runs at import time is a core dependency (so ``pip install .`` imports every
  module and makes both envs), except the modules that exist to use an extra; imports inside
  functions are core or an extra.  ``.ci/run`` checks the same installs in a fresh venv.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
from pathlib import Path

import pytest

import quadsmc_gym

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
PACKAGES = ("quadsmc_gym", "baselines", "experiments")
IMPORT_NAMES = {"pyyaml": "yaml", "stable-baselines3": "stable_baselines3", "pillow": "PIL"}
"""Distribution name -> import name where they differ."""
EXTRA_MODULES = {"quadsmc_gym/sb3.py": "rl"}
"""Modules whose purpose is an extra: their module-level imports may use it."""


def _names(requirements: list[str]) -> set[str]:
    """Import names of requirement strings (``"pyyaml>=6.0"`` -> ``"yaml"``)."""
    out = set()
    for req in requirements:
        dist = re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", req).group(0).lower()
        out.add(IMPORT_NAMES.get(dist, dist.replace("-", "_")))
    return out


def _third_party_imports(path: Path) -> list[tuple[str, int, bool]]:
    """``(top-level module, line, runs at import time)`` of every absolute import that is not
    the standard library or the project's own packages."""
    found: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, eager: bool) -> None:
        for child in ast.iter_child_nodes(node):
            lazy = isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                names = [child.module]
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in PACKAGES:
                    found.append((top, child.lineno, eager))
            visit(child, eager and not lazy)

    visit(ast.parse(path.read_text(), filename=str(path)), True)
    return found


def test_version_is_single_sourced():
    assert "version" not in PROJECT, "pyproject.toml must not write the version (dynamic)"
    assert "version" in PROJECT["dynamic"]
    attr = PYPROJECT["tool"]["setuptools"]["dynamic"]["version"]["attr"]
    module, _, name = attr.rpartition(".")
    assert module == "quadsmc_gym" and getattr(quadsmc_gym, name) == quadsmc_gym.__version__
    assert re.fullmatch(r"\d+\.\d+\.\d+((a|b|rc)\d+)?", quadsmc_gym.__version__)
    # written exactly once in the sources
    hits = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if re.search(r"^__version__\s*=", p.read_text(), re.M)]
    assert hits == [ROOT / "quadsmc_gym" / "__init__.py"]


def test_installed_metadata_matches_the_sources():
    try:
        meta = importlib.metadata.metadata("quadsmc-gym")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("quadsmc-gym is not installed (pip install -e .)")
    assert meta["Version"] == quadsmc_gym.__version__, (
        "installed metadata is stale: reinstall (pip install -e .)")


def test_py_typed_markers_ship_as_package_data():
    data = PYPROJECT["tool"]["setuptools"]["package-data"]
    for pkg in ("quadsmc_gym", "baselines"):
        assert (ROOT / pkg / "py.typed").is_file()
        assert "py.typed" in data[pkg]
    assert "Typing :: Typed" in PROJECT["classifiers"]


def test_licence_is_an_spdx_expression():
    assert PROJECT["license"] == "MIT"
    assert all((ROOT / f).is_file() for f in PROJECT["license-files"])
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    # setuptools refuses licence classifiers next to an SPDX expression (PEP 639) and needs 77+
    assert not [c for c in PROJECT["classifiers"] if c.startswith("License ::")]
    assert any(re.fullmatch(r"setuptools>=(\d+).*", r) and int(re.match(
        r"setuptools>=(\d+)", r).group(1)) >= 77 for r in PYPROJECT["build-system"]["requires"])


def test_python_classifiers_agree_with_requires_python():
    low = tuple(int(v) for v in re.fullmatch(r">=(\d+)\.(\d+)", PROJECT["requires-python"]).groups())
    assert sys.version_info[:2] >= low
    versions = [tuple(int(v) for v in c.rsplit(" ", 1)[1].split("."))
                for c in PROJECT["classifiers"]
                if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c)]
    assert versions and min(versions) == low
    assert PYPROJECT["tool"]["ruff"]["target-version"] == f"py{low[0]}{low[1]}"


def test_changelog_has_an_entry_for_this_version():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert text.startswith("# Changelog")
    assert re.search(rf"^## \[{re.escape(quadsmc_gym.__version__)}\]", text, re.M)


def test_imports_are_declared_dependencies():
    core = _names(PROJECT["dependencies"])
    extras = {k: _names(v) for k, v in PROJECT["optional-dependencies"].items()}
    optional = set().union(*(v for k, v in extras.items() if k != "dev"))
    bad = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            eager_ok = core | extras.get(EXTRA_MODULES.get(rel, ""), set())
            for name, line, eager in _third_party_imports(path):
                if name not in (eager_ok if eager else core | optional):
                    bad.append(f"{rel}:{line}: {name} ({'import time' if eager else 'lazy'})")
    assert not bad, "imports not covered by the declared dependencies:\n" + "\n".join(bad)


def test_the_import_scan_sees_module_and_function_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import numpy as np\nfrom scipy.linalg import expm\nimport os\n"
                   "from . import x\nclass A:\n    import yaml\n"
                   "def f():\n    import torch\n    from stable_baselines3 import PPO\n")
    assert _third_party_imports(src) == [("numpy", 1, True), ("scipy", 2, True),
                                         ("yaml", 6, True), ("torch", 8, False),
                                         ("stable_baselines3", 9, False)]
