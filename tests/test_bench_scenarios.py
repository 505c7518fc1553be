"""Section ``scenarios`` of ``python -m experiments.bench`` with tiny sizes: the comparison with
the package before composable disturbance terms (extracted from git), the disturbances of 8
terms per axis, the Python-callable slow path, and what happens without the commit."""

from __future__ import annotations

import math
import subprocess

import gymnasium as gym
import numpy as np
import pytest

from experiments._bench import BENCHMARKS, BenchArgs
from experiments._bench import scenarios as sb
from experiments._bench.common import ROOT
from quadsmc_gym import disturbances as dist
from quadsmc_gym import get_scenario
from quadsmc_gym import references as refs

TINY = dict(sections=("scenarios",), warmup=10, scenario_size=4, scenario_steps=60,
            scenario_slow_steps=20, scenario_vector_steps=3, scenario_vector_warmup=2,
            scenario_kernel_calls=3, scenario_repeats=1, steady_steps=3, steady_warmup=2,
            vector_repeats=1)


def _commit_available(commit: str) -> bool:
    try:
        proc = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"],
                              cwd=ROOT, capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return False
    return proc.returncode == 0


def _check_ratios(rows):
    by_case = {r.case: r for r in rows}
    refs_ = [r for r in rows if r.reference]
    assert len(refs_) == 1 and refs_[0].case == "paper-abrupt, single env (`gym.make`), random actions"
    for r in rows:
        other = by_case[r.vs] if r.vs else refs_[0]
        ratio = r.value / other.value
        assert math.isfinite(r.value) and r.value > 0, r.case
        assert math.isfinite(ratio) and ratio > 0, r.case
    return by_case


def test_section_is_registered_and_on_by_default():
    assert BENCHMARKS["scenarios"] is sb.bench_scenarios
    assert "scenarios" in BenchArgs().sections
    assert BenchArgs().reference_commit == "73ed600"


def test_rows_against_the_package_before_composable_terms():
    args = BenchArgs(**TINY)
    if not _commit_available(args.reference_commit):
        pytest.skip(f"commit {args.reference_commit} not in this checkout")
    rows = sb.bench_scenarios(args)
    by_case = _check_ratios(rows)
    before = [r for r in rows if "(the package before composable disturbance terms)" in r.case]
    now = [r for r in rows if r.case.endswith(", this code")]
    assert len(before) == len(now) == 2
    for old, cur in zip(before, now, strict=True):
        assert old.vs == old.case and cur.vs == old.case  # this code against the commit
        assert old.case.startswith(cur.case.removesuffix(", this code"))
        assert "target >= 0.90x" in cur.note
        # the same seeds and actions end the same episodes: the same trajectories as before
        assert "(as before)" in cur.note, cur.note
    assert any("vector env, N = 4, one thread," in r.case for r in now)
    assert "no comparison" not in by_case["paper-abrupt, single env (`gym.make`), random actions"].note


def test_bad_commit_gives_a_note_and_the_other_rows():
    rows = sb.bench_scenarios(BenchArgs(**TINY, reference_commit="no-such-commit-0"))
    by_case = _check_ratios(rows)
    assert not any("this code" in r.case or "before composable" in r.case for r in rows)
    ref = by_case["paper-abrupt, single env (`gym.make`), random actions"]
    assert "no comparison with the package before composable disturbance terms" in ref.note
    assert "'no-such-commit-0' not found" in ref.note
    single = [r for r in rows if "single env" in r.case]
    kernel = [r for r in rows if "kernel alone, N = 4, 1 thread" in r.case]
    vector = [r for r in rows if "vector env, N = 4, steady state" in r.case]
    assert len(single) == 7 and len(kernel) == 4 and len(vector) == 4
    assert vector[0].case.startswith("paper-abrupt, ")
    for r in single[1:]:
        assert r.vs == ref.case
    for r in kernel:
        assert r.vs == kernel[0].case
    for r in vector:
        assert r.vs == vector[0].case and "fresh interpreters" in r.note
    for r in [*single[1:4], *kernel[1:], *vector[1:]]:
        assert "target <= 1.25x" in r.note
    for r in single[:4]:
        assert "kernel rows" in r.note
    slow = {r.case: r for r in single[4:]}
    calls = {c.split("callable ")[1].split(",")[0]: r.note for c, r in slow.items()}
    assert "slow path: 21 calls" in calls["disturbance"]  # 2 n_sub + 1 RK4 times, n_sub = 10
    assert "slow path: 2 calls" in calls["reference"]
    assert "slow path: 23 calls" in calls["disturbance and reference"]


def test_extraction_says_why_it_cannot(monkeypatch, tmp_path):
    assert sb._extract("", tmp_path)[0] is None
    full, why = sb._extract("no-such-commit-0", tmp_path)
    assert full is None and "not found" in why
    monkeypatch.setattr(sb, "ROOT", tmp_path)  # not a git checkout
    full, why = sb._extract("73ed600", tmp_path)
    assert full is None and "not a git checkout" in why


def test_extraction_and_the_import_check(tmp_path):
    if not _commit_available("73ed600"):
        pytest.skip("commit 73ed600 not in this checkout")
    (tmp_path / "pkg").mkdir()
    full, why = sb._extract("73ed600", tmp_path / "pkg")
    assert len(full) == 40 and why == ""
    assert (tmp_path / "pkg" / "quadsmc_gym" / "__init__.py").is_file()
    # the old package has no term table
    assert "class Term" not in (tmp_path / "pkg" / "quadsmc_gym" / "disturbances.py").read_text()
    # a child whose path holds no quadsmc_gym imports another one (or none): refused
    (tmp_path / "empty").mkdir()
    spec = {"scenario": "paper-abrupt", "seed": 0, "steps": 5, "warmup": 0, "n": 2,
            "vector_steps": 1, "vector_warmup": 0}
    with pytest.raises(RuntimeError, match="imported quadsmc_gym from|failed"):
        sb._fresh(spec, tmp_path / "empty", tmp_path / "empty", {})


def test_the_child_runs_the_thread_count_it_is_given(tmp_path):
    spec = {"scenario": "paper-abrupt", "seed": 0, "steps": 5, "warmup": 0, "n": 2,
            "vector_steps": 1, "vector_warmup": 0}
    out = sb._fresh(spec, sb.ROOT, tmp_path, {"NUMBA_NUM_THREADS": "1"})
    assert out["threads"] == 1


def test_the_child_measurement_in_process():
    out = sb._version_child({"scenario": "paper-abrupt", "seed": 0, "steps": 200, "warmup": 5,
                             "n": 3, "vector_steps": 4, "vector_warmup": 1})
    assert out["file"].endswith("__init__.py")
    assert out["single"] > 0 and out["vector"] > 0
    assert out["single_ended"] >= 1  # random actions end episodes within ~20 steps (the resets are timed)


def test_benchmark_disturbances_have_8_terms_per_axis_active_from_t0():
    ds = sb.benchmark_disturbances()
    assert len(ds) == 3
    for label, (d, _) in ds.items():
        per_axis = np.zeros(6, int)
        for term in d.terms:
            amp = np.asarray(getattr(term, "amplitude", getattr(term, "slope", None)))
            per_axis += np.broadcast_to(amp, (6,)) != 0
            # active over the whole timed range [0, 1) s
            assert term.t_on <= 0.0 and term.t_off >= 1.0 and not term.outside_window, label
        assert per_axis.tolist() == [8] * 6, label
    mixed = ds["8 mixed terms on all six axes"][0]
    assert {t.kind for t in mixed.terms} == {"harmonic", "square", "ramp", "constant", "gust",
                                             "table", "noise"}
    harm = ds["8 harmonic terms on all six axes"][0]
    assert len({t.omega for t in harm.terms}) == 8
    assert len(ds["48 single-axis terms (8 per axis)"][0].terms) == 48
    # each is a valid scenario whose episodes run (noise drawn at reset)
    for d, _ in ds.values():
        env = gym.make("QuadSMC-v0", scenario=get_scenario("paper-abrupt").replace(disturbance=d))
        env.reset(seed=0)
        obs, *_ = env.step(np.zeros(6, np.float32))
        env.close()
        assert np.isfinite(obs).all()


def test_callables_are_the_compiled_paper_abrupt_terms():
    t = np.concatenate([np.linspace(0.0, 20.0, 401), [10.0, 15.0, 10.0 - 1e-9, 15.0 - 1e-9]])
    want = dist.paper_abrupt().evaluate(t)
    got = np.array([sb.paper_abrupt_callable(float(x)) for x in t])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    q, dq, ddq = refs.paper().evaluate(t)
    got = np.array([sb.paper_reference_callable(float(x)) for x in t])
    for k, w in enumerate((q, dq, ddq)):
        np.testing.assert_allclose(got[:, k], w, rtol=0, atol=1e-14)
    # and the slow-path env flies the compiled env's trajectory
    base = get_scenario("paper-abrupt")
    slow = base.replace(disturbance=sb.paper_abrupt_callable,
                        reference=sb.paper_reference_callable)
    envs = [gym.make("QuadSMC-v0", scenario=s) for s in (base, slow)]
    for e in envs:
        e.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-0.2, 0.2, (30, 6)).astype(np.float32)
    for a in acts:
        (o0, r0, term0, _, _), (o1, r1, term1, _, _) = (e.step(a) for e in envs)
        np.testing.assert_allclose(o1, o0, rtol=1e-9, atol=1e-9)
        assert r1 == pytest.approx(r0, rel=1e-9) and term1 == term0
        if term0:
            break
    for e in envs:
        e.close()


@pytest.mark.parametrize("field, value", [
    ("scenario_size", 0), ("scenario_steps", 0), ("scenario_slow_steps", 0),
    ("scenario_vector_steps", 0), ("scenario_kernel_calls", 0), ("scenario_repeats", 0),
    ("scenario_vector_warmup", -1), ("scenario_steps", 2.5), ("reference_commit", "-x"),
    ("reference_commit", "a b"), ("reference_commit", 73), ("reference_commit", None),
])
def test_bad_scenario_arguments_are_rejected(field, value):
    with pytest.raises(ValueError, match=f"BenchArgs.{field}"):
        BenchArgs(**{field: value})
