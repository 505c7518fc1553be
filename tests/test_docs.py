"""The documentation stands on its own and runs as written.

* Every ```python block of ``README.md`` and ``CONTRIBUTING.md`` runs as it stands in a fresh
  interpreter (a subprocess started in the repository root).
* The README is an entry: under 200 lines, with the two set-up commands, and ``.ci/run`` runs
  exactly the README's test command.
* No file of the project cites a document outside the repository (the founding notes the
  project was started from, or an absolute path on the machine it was built on).
* ``docs/design.md`` names every module of ``quadsmc_gym`` and ``baselines``, so adding a
  module without documenting it fails here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RUNNABLE_DOCS = ("README.md", "CONTRIBUTING.md")
MAIN_JOB = ('pip install torch==2.13.0 && pip install -e ".[rl,dev,ray]" && '
            "python -m experiments.evaluate && python -m experiments.tabulate")
TEST_COMMAND = "python -m pytest -q -n auto --dist loadfile"

_FENCE = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)


def fenced_blocks(text: str, lang: str) -> list[str]:
    """The bodies of the fenced code blocks of ``text`` whose info string is ``lang``."""
    return [m.group(2) for m in _FENCE.finditer(text) if m.group(1) == lang]


def _python_blocks() -> list[tuple[str, int, str]]:
    out = []
    for name in RUNNABLE_DOCS:
        path = ROOT / name
        if path.is_file():
            for i, block in enumerate(fenced_blocks(path.read_text(encoding="utf-8"), "python")):
                out.append((name, i, block))
    return out


PYTHON_BLOCKS = _python_blocks()


def test_fence_parser_finds_blocks():
    text = "x\n```python\na = 1\n```\n\n```bash\nls\n```\n```python\nb = 2\n```\n"
    assert fenced_blocks(text, "python") == ["a = 1\n", "b = 2\n"]
    assert fenced_blocks(text, "bash") == ["ls\n"]


def test_readme_has_python_blocks():
    assert sum(name == "README.md" for name, _, _ in PYTHON_BLOCKS) >= 4


@pytest.mark.parametrize("name,index,code", PYTHON_BLOCKS,
                         ids=[f"{n}-block{i}" for n, i, _ in PYTHON_BLOCKS])
def test_python_block_runs_in_a_fresh_interpreter(name, index, code):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("NUMBA_NUM_THREADS", "1")
    env["MPLBACKEND"] = "Agg"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, (
        f"{name} python block {index} failed (exit {proc.returncode}):\n{code}\n"
        f"--- stderr ---\n{proc.stderr[-4000:]}")
    # a printed table must not be cut by pandas' column limit
    assert "..." not in proc.stdout.replace("....", ""), proc.stdout


def test_readme_is_an_entry():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) < 200, f"README.md has {len(lines)} lines; move detail to docs/"
    text = "\n".join(lines)
    for word in ("session", "probe", "this machine", "issue"):  # a product entry, not a log
        assert word not in text.lower(), f"README.md mentions {word!r}"


def test_readme_set_up_commands_and_ci():
    text = README.read_text(encoding="utf-8")
    bash = [b.strip() for b in fenced_blocks(text, "bash")]
    assert MAIN_JOB in bash, "README's main job command changed"
    assert TEST_COMMAND in bash, "README's test command changed"
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    commands = [ln.strip() for ln in ci.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    assert commands[-1] == TEST_COMMAND, ".ci/run must end with exactly the README's test command"
    for step in ("pip install --quiet torch==2.13.0", 'pip install --quiet -e ".[rl,dev,ray]"'):
        assert step in ci, step


def _project_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    return [f for f in out.stdout.decode().split("\0") if f]


_OUTSIDE = re.compile(r"DESIGN\.md|STYLE\.md|\.\./shared|/work/")
# the patterns above, as they appear in this file, are the test's own
_SELF = {"tests/test_docs.py"}


def test_no_file_cites_a_document_outside_the_repository():
    hits = []
    for rel in _project_files():
        if rel in _SELF:
            continue
        path = ROOT / rel
        if not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # binary files (figures, model zips)
        for n, line in enumerate(text.splitlines(), 1):
            if _OUTSIDE.search(line):
                hits.append(f"{rel}:{n}: {line.strip()[:120]}")
    assert not hits, f"{len(hits)} citation(s) of documents outside the repository:\n" + "\n".join(hits)


def _package_modules(pkg: str) -> list[str]:
    return sorted(p.name for p in (ROOT / pkg).glob("*.py"))


@pytest.mark.parametrize("pkg", ["quadsmc_gym", "baselines"])
def test_design_doc_names_every_module(pkg):
    design = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    missing = [m for m in _package_modules(pkg) if f"{pkg}/{m}" not in design]
    assert not missing, f"docs/design.md does not describe {pkg} module(s) {missing}"


def test_docs_link_to_files_that_exist():
    """Relative links and backticked repository paths in the docs point at real files."""
    bad = []
    for doc in ["README.md", "CONTRIBUTING.md", *sorted(str(p.relative_to(ROOT))
                                                      for p in (ROOT / "docs").glob("*.md"))]:
        path = ROOT / doc
        if not path.is_file():
            continue
        text = path.read_text(encoding="utf-8")
        for target in re.findall(r"\]\(([^)#:]+)\)", text):
            if not (path.parent / target).exists():
                bad.append(f"{doc}: link {target}")
        for target in re.findall(r"`((?:quadsmc_gym|baselines|experiments|tests|docs)/[\w./-]+\.\w+)`",
                                 text):
            if not (ROOT / target).exists():
                bad.append(f"{doc}: path {target}")
    assert not bad, "\n".join(bad)
