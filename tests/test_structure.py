"""Structure rules of the code base, read from the imports (``ast``, nothing is imported):

* **Public and private.** Nothing outside ``quadsmc_gym`` imports a private module of it
  (``quadsmc_gym._kernel``, ``quadsmc_gym._layout``, ...; ``from quadsmc_gym import _x``).
  The names users need are public: :mod:`quadsmc_gym.layout` (axes, state and input names,
  observation and output slices), :mod:`quadsmc_gym.diagnostics` (the compiled model, for
  verification and benchmarks).  ``baselines/`` and ``experiments/`` follow the rule with no
  exception.  In ``tests/`` only the tests *of* a private module may import it (they test the
  kernel's maths or the packed layouts themselves): they are listed in
  :data:`PRIVATE_TESTS` with the reason, and every other test uses the public names.
* **Thin scripts.** A script is a module of ``experiments/`` with an
  ``if __name__ == "__main__":`` block.  No module of ``experiments/`` imports a script
  (shared code lives in the private helper modules ``experiments/_*.py`` and packages
  ``experiments/_*/``), so every script can change without breaking another.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PRIVATE_TESTS = {
    "test_controllers.py": "compares the controllers with the compiled model derivative",
    "test_dynamics.py": "checks the kernel's output row and config offsets",
    "test_lanes.py": "checks the kernel's lockstep lanes against its row-by-row step",
    "test_model_maths.py": "checks the compiled model derivative against the paper's equations",
    "test_params.py": "checks the packed parameter vector of the kernel",
    "test_properties.py": "checks properties of the compiled model derivative",
    "test_robustness_options.py": "checks the parameters packed into the kernel's config row",
    "test_rotor.py": "checks the kernel's rotor mixing and thrust direction",
    "test_terms.py": "checks the kernel's grid of the disturbance block against the direct "
                     "evaluation",
    "test_trig.py": "checks the kernel's branch-free sine and cosine against the C library",
    "test_vector.py": "checks the vector env against the kernel's batch step",
}
"""Test files that test a private module of ``quadsmc_gym`` and may import it: file -> why."""

KNOWN_SCRIPT_IMPORTS: set[tuple[str, str]] = set()
"""Script-to-script imports allowed (none: the test fails on a stale entry as on a new import)."""

KNOWN_PRIVATE_IMPORTS: set[tuple[str, str]] = set()
"""Private imports allowed outside ``quadsmc_gym`` (none; same rule as above)."""


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, absolute (relative imports resolved; ``from a import b``
    gives ``a`` and ``a.b``, since ``b`` may be a module)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    rel = path.relative_to(ROOT).with_suffix("")
    package = list(rel.parts[:-1])
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            out.update(f"{module}.{alias.name}" for alias in node.names)
    return out


def _private(module: str) -> str | None:
    """The private ``quadsmc_gym`` module ``module`` is or is inside, else ``None``."""
    parts = module.split(".")
    if parts[0] != "quadsmc_gym":
        return None
    for k, part in enumerate(parts[1:], start=1):
        if part.startswith("_") and part != "__init__":
            return ".".join(parts[: k + 1])
    return None


def _is_script(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare):
            left = node.test.left
            if isinstance(left, ast.Name) and left.id == "__name__":
                return True
    return False


def _files(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def _name(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_the_rules_see_the_imports():
    """The readers find what they must (a rule that reads nothing could never fail)."""
    assert "quadsmc_gym.layout.AXES" in _imports(ROOT / "baselines" / "metrics.py")
    assert "experiments._provenance" in _imports(ROOT / "experiments" / "claims.py")
    assert "experiments._bench.expert" in _imports(ROOT / "experiments" / "bench.py")
    assert _private("quadsmc_gym._kernel.step_batch") == "quadsmc_gym._kernel"
    assert _private("quadsmc_gym.layout") is None and _private("quadsmc_gym.__init__") is None
    assert _is_script(ROOT / "experiments" / "bench.py")
    assert not _is_script(ROOT / "experiments" / "_report.py")


@pytest.mark.parametrize("folder", ["baselines", "experiments"])
def test_nothing_outside_the_package_imports_a_private_module(folder):
    found = {(_name(p), _private(m)) for p in _files(folder) for m in _imports(p) if _private(m)}
    assert found == {k for k in KNOWN_PRIVATE_IMPORTS if k[0].startswith(folder)}, (
        "import the public module instead (quadsmc_gym.layout, quadsmc_gym.diagnostics, ...)")


def test_only_the_tests_of_a_private_module_import_it():
    users = {p.name for p in _files("tests") if any(_private(m) for m in _imports(p))}
    assert users - set(PRIVATE_TESTS) == set(), "use the public names (quadsmc_gym.layout)"
    assert set(PRIVATE_TESTS) - users == set(), "stale entry of PRIVATE_TESTS"


def test_no_script_imports_another_script():
    files = _files("experiments")
    scripts = {"experiments." + p.stem: p for p in files if p.parent.name == "experiments"
               and _is_script(p)}
    assert {"experiments.bench", "experiments.tabulate", "experiments.claims"} <= set(scripts)
    found = set()
    for p in files:
        own = "experiments." + p.stem if p.parent.name == "experiments" else None
        for m in _imports(p):
            target = next((s for s in scripts if m == s or m.startswith(s + ".")), None)
            if target is not None and target != own:
                found.add((_name(p), target))
    assert found == KNOWN_SCRIPT_IMPORTS, (
        "move the shared code into a private helper module (experiments/_*.py)")
