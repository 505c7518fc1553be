"""Smoke test of ``python -m experiments.bench``: every section with tiny sizes, into a
temporary file; the report must hold every section's table with its ratios, and the few
numbers that are not timings (integration errors, their order) must be right."""

from __future__ import annotations

import math
import os
import re

import pytest

from experiments import bench
from experiments._bench import child
from experiments._provenance import parse_dataclass_args

SMOKE = ["--steps", "200", "--repeats", "1", "--warmup", "10", "--vector-sizes", "1", "4",
         "--vector-env-steps", "200", "--sync-env-steps", "40", "--vector-repeats", "1",
         "--vector-min-steps", "5",
         "--expert-episodes", "4", "--no-threading-variants", "--coldstart-repeats", "1",
         "--cold-repeats", "0", "--accuracy-duration", "0.5", "--sb3-timesteps", "64",
         "--sb3-n-steps", "16", "--sb3-envs", "2", "--sb3-repeats", "1",
         "--steady-sizes", "1", "4", "--residual-sizes", "1", "4", "--steady-steps", "5",
         "--steady-warmup", "5", "--load-size", "4", "--load-steps", "3",
         "--load-repeats", "2", "--scenario-size", "4",
         "--scenario-steps", "50", "--scenario-slow-steps", "20", "--scenario-vector-steps", "3",
         "--scenario-vector-warmup", "2", "--scenario-kernel-calls", "3",
         "--scenario-repeats", "1", "--reference-commit", "",
         "--training-budget-s", "2", "--training-eval-s", "1"]
"""(The comparison with ``reference_commit`` is tested in ``tests/test_bench_scenarios.py``; the
cold-cache row of ``coldstart``, a full compile of the kernels, in
:func:`test_coldstart_cold_row_compiles_into_an_empty_cache` with the interpreter stubbed.)"""


def _tables(text: str) -> dict[str, list[dict[str, str]]]:
    """``## section`` -> the rows of its table (``case, value, unit, ratio, against, note``)."""
    out: dict[str, list[dict[str, str]]] = {}
    for block in re.split(r"^## ", text, flags=re.M)[1:]:
        name, _, body = block.partition("\n")
        rows = []
        for line in body.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) == 7 and cells[0] not in ("case", "---"):
                rows.append(dict(zip(("case", "value", "unit", "spread", "ratio", "against",
                                      "note"), cells, strict=True)))
        out[name.strip()] = rows
    return out


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.md"
    results = bench.main([*SMOKE, "--output", str(out)])
    return results, out.read_text()


def test_report_has_every_section_with_ratios(smoke):
    results, text = smoke
    tables = _tables(text)
    assert list(results) == list(bench.BENCHMARKS)
    assert [n for n in tables if n != "Provenance"] == list(bench.BENCHMARKS)
    assert "python -m experiments.bench --steps 200" in text  # the regenerating command
    assert "machine load before the run" in text and "commit:" in text
    for name, rows in results.items():
        lines = tables[name]
        assert len(lines) == len(rows) >= (2 if name == "coldstart" else 3), name
        by_case = {r.case: r for r in rows}
        ref = [r for r in rows if r.reference]
        assert len(ref) == 1, name
        for r, line in zip(rows, lines, strict=True):
            assert line["case"] == r.case
            other = by_case[r.vs] if r.vs else ref[0]
            assert line["against"] == other.case
            assert math.isfinite(r.value) and r.value > 0, (name, r.case, r.value)
            ratio = float(line["ratio"])
            assert ratio == pytest.approx(r.value / other.value, rel=0.01, abs=0.006)
        assert float(lines[rows.index(ref[0])]["ratio"]) == 1.0


def test_native_vector_env_rows_compare_with_sync_at_the_same_n(smoke):
    rows = {r.case: r for r in smoke[0]["vector"]}
    for n in (1, 4):
        assert rows[f"native, N = {n}"].vs == f"sync, N = {n}"
        assert rows[f"native, N = {n}"].unit == "env-steps/s"
    assert any(c.startswith("kernel alone, N = 4, 1 thread") for c in rows)


def test_threaded_steady_rows_run_in_fresh_interpreters(monkeypatch):
    """From FRESH_STEADY_SIZE rows on the steady rows come from fresh interpreters (the
    child's rate and episode count, one child per repeat); smaller N stay in this process."""
    from experiments._bench import steady

    calls = []
    real = steady._child

    def counted(spec, env):
        calls.append(spec)
        return real(spec, env)

    monkeypatch.setattr(steady, "FRESH_STEADY_SIZE", 4)
    monkeypatch.setattr(steady, "_child", counted)
    args = bench.BenchArgs(steps=50, repeats=1, warmup=5, steady_sizes=(1, 4), steady_steps=5,
                           steady_warmup=5, steady_env_steps=20, vector_repeats=2)
    rows = {r.case: r for r in steady.bench_steady(args)}
    assert sorted((c["n"], c["info_keys"] is None) for c in calls) == [(4, False), (4, False),
                                                                        (4, True), (4, True)]
    assert all(c["info_keys"] in (None, []) for c in calls)
    assert all(c["ended"] and c["repeats"] == 1 for c in calls)
    for case in ("vector env, N = 4", "vector env, N = 4, info_keys=()"):
        assert "x 2 fresh interpreters" in rows[case].note and rows[case].value > 0
        assert "episodes end / step" in rows[case].note
    assert "fresh interpreters" not in rows["vector env, N = 1"].note


def test_steady_residual_and_load_rows_compare_what_they_name(smoke):
    steady = {r.case: r for r in smoke[0]["steady"]}
    single = next(r for c, r in steady.items() if c.startswith("single env"))
    assert single.reference
    for n in (1, 4):
        assert steady[f"vector env, N = {n}"].vs == single.case
        assert steady[f"vector env, N = {n}, info_keys=()"].vs == f"vector env, N = {n}"
    assert "target: no slower than the single env" in steady["vector env, N = 1"].note
    residual = {r.case: r for r in smoke[0]["residual"]}
    for n in (1, 4):
        assert residual[f"native, N = {n}"].vs == f"sync, N = {n}"
    assert residual["native, N = 4, info_keys=()"].vs == "native, N = 4"
    load = smoke[0]["load"]
    assert len(load) == 6 and sum("busy processes" in r.case for r in load) == 3
    for r in load:
        if ", threaded" in r.case:
            assert r.vs == r.case.split(", threaded")[0] + ", 1 thread, " + r.case.split(", ")[-1]
        # two pairs of fresh interpreters, the spinning variant in the first only
        assert f"x {1 if 'ACTIVE' in r.case else 2} fresh interpreters" in r.note
        if ", threaded," in r.case and "ACTIVE" not in r.case:
            assert "2 pairs)" in r.note and "paired ratio to 1 thread: median" in r.note
            assert "of the timed steps on one thread" in r.note


def test_step_profile_parts_are_a_split_of_the_step(smoke):
    rows = smoke[0]["profile"]
    wholes = [r for r in rows if r.case.endswith("whole step")]
    assert len(wholes) == 3  # vector env at the smallest and largest N, the residual env
    for whole in wholes:
        parts = [r for r in rows if r.vs == whole.case]
        names = {r.case.split(": ")[1] for r in parts}
        assert {"kernel", "autoreset draws", "finish (reward, flags, observation, autoreset)",
                "info"} <= names
        assert ("expert" in names) == whole.case.startswith("residual")
        named = [r for r in parts if not r.case.endswith("python")]
        assert all(r.value > 0 for r in named)


def test_accuracy_rk4_is_fourth_order_and_tiny_at_1_ms(smoke):
    rows = {r.case: r for r in smoke[0]["accuracy"]}
    one = rows["per interval: RK4 h = 1 ms vs DOP853"]
    assert one.reference and one.value < 1e-9
    assert "replayed bit for bit" in one.note  # the benchmark integrates the runner's inputs
    for h in ("2", "5", "10"):
        order = float(re.search(r"observed order .* = ([-\d.]+)",
                                rows[f"per interval: RK4 h = {h} ms vs DOP853"].note).group(1))
        assert 3.5 < order < 4.6, (h, order)
    closed = next(r for c, r in rows.items() if c.startswith("closed loop"))
    assert closed.value < 1e-7


def test_expert_breakdown_is_a_split_of_the_profiled_run(smoke):
    rows = smoke[0]["expert"]
    prof = next(r for r in rows if r.case.endswith("under cProfile"))
    parts = [r for r in rows if r.case.startswith("of which")]
    assert len(parts) == 4 and all(r.vs == prof.case for r in parts)
    named = [r for r in parts if "runner loop" not in r.case]  # kernel, controller, frame
    assert all(r.value > 0 for r in named)
    assert sum(r.value for r in named) <= prof.value * (1 + 1e-9)  # nothing counted twice


def test_coldstart_warm_rows_split_the_fresh_interpreter(smoke):
    rows = {r.case.split(",")[-1].strip(): r for r in smoke[0]["coldstart"]}
    assert set(rows) == {"Pendulum-v1", "numba cache warm"}  # --cold-repeats 0
    warm = rows["numba cache warm"]
    assert all(part in warm.note for part in ("import", "make", "reset", "step"))
    assert "target <=" in warm.note


def test_coldstart_cold_row_compiles_into_an_empty_cache(monkeypatch):
    """The cold row runs each fresh interpreter with ``NUMBA_CACHE_DIR`` set to a new empty
    folder, removed afterwards; the interpreter is stubbed (a real one compiles every kernel,
    minutes on a shared machine)."""
    from experiments._bench import coldstart

    calls = []

    def fake(env_id, extra_import, env):
        cache = env.get("NUMBA_CACHE_DIR")
        calls.append((env_id, cache, cache is not None and os.listdir(cache) == []))
        split = {"import": 0.1, "make": 0.01, "reset": 0.02, "step": 0.03}
        return (9.0 if cache else 1.0), split

    monkeypatch.setattr(coldstart, "_coldstart", fake)
    args = bench.BenchArgs(sections=("coldstart",), coldstart_repeats=1, cold_repeats=2)
    rows = {r.case: r for r in coldstart.bench_coldstart(args)}
    cold = [c for c in calls if c[1] is not None]
    assert len(cold) == 2 and all(empty for _, _, empty in cold)
    assert len({c[1] for c in cold}) == 2 and not any(os.path.exists(c[1]) for c in cold)
    assert all(c[0] == "QuadSMC-v0" for c in cold)
    row = rows["QuadSMC-v0, numba cache cold (empty NUMBA_CACHE_DIR)"]
    assert row.value == 9.0 and "import 0.100" in row.note
    assert rows["QuadSMC-v0, numba cache warm"].value == 1.0


def test_child_measurement_runs_in_a_fresh_interpreter():
    spec = {"what": "kernel", "n": 2, "scenario": "paper-abrupt", "calls": 5, "repeats": 2,
            "seed": 0, "threaded": False}
    rates = child._child(spec, {"OMP_WAIT_POLICY": "PASSIVE"})
    assert len(rates) == 2 and all(r > 0 for r in rates)
    with pytest.raises(RuntimeError, match="unknown child measurement"):
        child._child({"what": "nope"}, {})
    # the other measurements a fresh interpreter makes, here in-process
    native = child._child_main({"what": "native", "n": 2, "scenario": "paper-abrupt",
                                "steps": 5, "repeats": 1, "seed": 0})
    expert = child._child_main({"what": "expert", "scenario": "paper-abrupt", "episodes": 2,
                                "repeats": 1})
    assert len(native) == len(expert) == 1 and native[0] > 0 and 0 < expert[0] < 60


def test_section_table_takes_each_ratio_against_its_row():
    rows = [bench.Row("s", "a", 10.0, 10.0, 10.0, "s", reference=True),
            bench.Row("s", "b", 4.0, 3.0, 5.0, "s", vs="c"),
            bench.Row("s", "c", 2.0, 2.0, 2.0, "s")]
    lines = bench.section_table(rows)[2:]
    assert [line.split("|")[5].strip() for line in lines] == ["1.00", "2.00", "0.20"]
    assert [line.split("|")[6].strip() for line in lines] == ["a", "c", "a"]


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="sections"):
        bench.BenchArgs(sections=("nope",))
    with pytest.raises(ValueError, match="vector_sizes"):
        bench.BenchArgs(vector_sizes=(0,))
    with pytest.raises(ValueError, match="expert_episodes"):
        bench.BenchArgs(expert_episodes=0)
    with pytest.raises(SystemExit):
        parse_dataclass_args(bench.BenchArgs, ["--sections", "nope"])
    with pytest.raises(SystemExit):
        bench.main(["--sections", "nope"])
