"""Experiment scripts: the provenance helpers, the analysis helpers, and smoke runs of
``reproduce_paper``, ``claims`` and ``control_rate`` on a short duration into ``tmp_path``.

Every path is absolute (``tmp_path`` or anchored at the repository) except in the tests of
the working-directory rule, which change the cwd to ``tmp_path``; nothing is written under
``results/``.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from experiments import _provenance as prov_mod
from experiments import _report, claims, control_rate, reproduce_paper
from experiments._provenance import (
    command_line,
    parse_dataclass_args,
    provenance,
    read_csv,
    read_csv_header,
    repo_root,
    resolve_out,
    save_figure,
    write_csv_atomic,
    write_text_atomic,
)

ROOT = Path(__file__).resolve().parents[1]
PROV_KEYS = {"command", "commit", "dirty", "time_utc", "versions", "seeds", "machine"}


def _only(path: Path) -> list[str]:
    """Names in ``path``'s folder (to check no temporary file is left behind)."""
    return sorted(p.name for p in path.parent.iterdir())


# ---- provenance helpers -----------------------------------------------------------------------
def test_relative_paths_are_relative_to_the_working_directory(tmp_path, monkeypatch):
    """A relative CLI path resolves against the cwd (any command-line tool's rule); the code's
    folder (repo_root, used only for the git commit) does not move with the cwd."""
    monkeypatch.chdir(tmp_path)
    assert repo_root() == ROOT
    assert resolve_out("results/x") == tmp_path / "results" / "x"
    assert resolve_out(tmp_path / "y") == tmp_path / "y"
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert resolve_out("~/z") == tmp_path / "home" / "z"
    monkeypatch.chdir(ROOT)
    assert resolve_out("results/x") == ROOT / "results" / "x"  # the README's commands


def test_script_defaults_land_under_the_working_directory(tmp_path, monkeypatch):
    """Every study script's default output folder, run from another folder, is below it (and
    the README's commands, run from the repository root, write to the repository's results/)."""
    from experiments import bench

    monkeypatch.chdir(tmp_path)
    assert resolve_out(claims.ClaimsArgs().out) == tmp_path / "results"
    assert resolve_out(control_rate.ControlRateArgs().out) == tmp_path / "results"
    assert resolve_out(reproduce_paper.ReproduceArgs().out) == tmp_path / "results" / "paper"
    assert resolve_out(bench.BenchArgs().output) == tmp_path / "results" / "bench.md"


def test_a_script_run_from_another_folder_writes_there_and_says_so(tmp_path, monkeypatch, capsys):
    """``--out sub`` from a temporary cwd writes into ``<cwd>/sub`` (nothing into the
    repository), and every written file is printed; ``--quiet`` prints nothing."""
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in (ROOT / "results").iterdir()) if (ROOT / "results").is_dir() else []
    res = control_rate.main(["--out", "sub", "--duration", "0.05", "--rates", "1000",
                             "--scenarios", "paper-abrupt", "--blocks", "unsaturated",
                             "--switchings", "tanh"])
    files = sorted(p.name for p in (tmp_path / "sub").iterdir())
    assert files == ["control_rate.csv", "control_rate.md", "control_rate.png"]
    assert all(Path(f).parent == tmp_path / "sub" for f in res["files"])
    out = capsys.readouterr().out
    for name in files:
        assert f"wrote {Path('sub') / name}" in out.splitlines()
    assert "3 file(s) in" in out
    after = sorted(p.name for p in (ROOT / "results").iterdir()) if (ROOT / "results").is_dir() else []
    assert after == before
    control_rate.main(["--out", "sub2", "--duration", "0.05", "--rates", "1000", "--quiet",
                       "--scenarios", "paper-abrupt", "--blocks", "unsaturated",
                       "--switchings", "tanh"])
    assert capsys.readouterr().out == ""
    assert len(list((tmp_path / "sub2").iterdir())) == 3
    # --quiet prints, it does not compute: the recorded command leaves it out
    assert "--quiet" not in read_csv_header(tmp_path / "sub2" / "control_rate.csv")["command"]


def test_record_written_collects_every_atomic_write(tmp_path, capsys):
    with prov_mod.record_written() as outer:
        write_text_atomic(tmp_path / "a.txt", "a")
        with prov_mod.record_written() as inner:
            write_text_atomic(tmp_path / "b.txt", "b")
            write_text_atomic(tmp_path / "b.txt", "b2")  # listed once
    write_text_atomic(tmp_path / "c.txt", "c")  # outside every block: not recorded
    assert inner == [tmp_path / "b.txt"]
    assert outer == [tmp_path / "a.txt", tmp_path / "b.txt"]
    assert prov_mod.report_written(outer, quiet=True) == outer
    assert capsys.readouterr().out == ""
    prov_mod.report_written(outer)
    assert capsys.readouterr().out.splitlines() == [f"wrote {tmp_path / 'a.txt'}",
                                                    f"wrote {tmp_path / 'b.txt'}"]


def test_provenance_record():
    p = provenance(["python", "-m", "experiments.x", "--out", "a b"], [3, 4])
    assert set(p) == PROV_KEYS
    assert p["command"] == "python -m experiments.x --out 'a b'"
    assert p["seeds"] == [3, 4]
    assert provenance("cmd", None)["seeds"] == [] and provenance("cmd", 7)["seeds"] == [7]
    assert p["commit"] == "unknown" or re.fullmatch(r"[0-9a-f]{40}", p["commit"])
    assert p["dirty"] in (True, False, None)
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", p["time_utc"])
    assert p["versions"]["numpy"] == np.__version__
    for name in ("python", "numba", "gymnasium", "pandas", "matplotlib"):
        assert p["versions"][name]


def test_write_text_atomic_leaves_no_temp_file(tmp_path):
    target = tmp_path / "sub" / "a.md"
    write_text_atomic(target, "one\n")
    write_text_atomic(target, "two\n")  # replaces
    assert target.read_text() == "two\n"
    assert _only(target) == ["a.md"]


class _Exploding:
    """Stands in for a DataFrame whose serialisation fails half-way."""

    def to_csv(self, fh, **kw):
        fh.write("partial,")
        raise RuntimeError("disk full")


def test_failed_write_keeps_old_file_and_no_temp(tmp_path):
    target = tmp_path / "t.csv"
    write_csv_atomic(pd.DataFrame({"a": [1]}), target, {"command": "c"})
    before = target.read_text()
    with pytest.raises(RuntimeError, match="disk full"):
        write_csv_atomic(_Exploding(), target, {"command": "c2"})
    assert target.read_text() == before
    assert _only(target) == ["t.csv"]


def test_csv_header_round_trip(tmp_path):
    p = provenance("python -m experiments.x", [0, 1])
    df = pd.DataFrame({"t": [0.0, 0.5], "value": [1.25, -3.0], "name": ["a", "b#c"]})
    path = write_csv_atomic(df, tmp_path / "d.csv", p, notes={"sample_rate_hz": 100.0,
                                                             "note": "multi\nline"})
    assert _only(path) == ["d.csv"]
    head = read_csv_header(path)
    for key in PROV_KEYS:
        assert head[key] == p[key], key
    assert head["sample_rate_hz"] == 100.0 and head["note"] == "multi line"
    pd.testing.assert_frame_equal(read_csv(path), df)  # the '#' inside a value survives


def test_bad_provenance_key_raises(tmp_path):
    with pytest.raises(ValueError, match="provenance key"):
        write_csv_atomic(pd.DataFrame({"a": [1]}), tmp_path / "x.csv", {"bad:key": 1})


def test_save_figure_embeds_provenance(tmp_path):
    fig = Figure(figsize=(2, 2), layout="constrained")
    fig.subplots().plot([0, 1], [0, 1])
    p = provenance("python -m experiments.x", [5])
    path = save_figure(fig, tmp_path / "f.png", p)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"quadsmc:commit" in data and b"quadsmc:seeds" in data
    assert p["commit"].encode() in data
    assert _only(path) == ["f.png"]


def test_parse_dataclass_args_and_command_line_round_trip():
    Rp = reproduce_paper.ReproduceArgs
    args = parse_dataclass_args(control_rate.ControlRateArgs,
                                ["--rates", "200", "50", "--duration", "3", "--blocks", "saturated"],
                                prog="x")
    assert args.rates == (200, 50) and args.duration == 3.0 and args.blocks == ("saturated",)
    cmd = command_line(control_rate.MODULE, args)
    assert cmd.startswith("python -m experiments.control_rate ")
    assert parse_dataclass_args(control_rate.ControlRateArgs, shlex.split(cmd)[3:]) == args
    rp = parse_dataclass_args(Rp, ["--no-compare-tanh", "--switching", "tanh"])
    assert rp.compare_tanh is False and rp.switching == "tanh"
    assert parse_dataclass_args(Rp, shlex.split(command_line(reproduce_paper.MODULE, rp))[3:]) == rp
    assert command_line(claims.MODULE, claims.ClaimsArgs()) == "python -m experiments.claims"


@pytest.mark.parametrize("argv", [["--switching", "sign"], ["--duration", "-1"],
                                  ["--params", "nope"]])
def test_bad_arguments_exit_with_a_message(argv, capsys):
    with pytest.raises(SystemExit):
        parse_dataclass_args(reproduce_paper.ReproduceArgs, argv)
    err = capsys.readouterr().err
    assert "must be" in err
    assert "python -m experiments.reproduce_paper" in err  # prog from the defining module


def test_bad_rate_is_rejected():
    with pytest.raises(ValueError, match="rates"):
        control_rate.ControlRateArgs(rates=(300,))  # 1/300 s is not a multiple of 1 ms


# ---- analysis helpers ---------------------------------------------------------------------------
def test_decimate_keeps_first_sample_and_envelope():
    ts = pd.DataFrame({"t": np.arange(7) * 0.1, "a": [0.0, 5, -1, 2, 2, 9, 4], "b": np.arange(7.0)})
    d = _report.decimate(ts, ["a", "b"], 3, envelope=["a"])
    np.testing.assert_allclose(d["t"], [0.0, 0.3, 0.6])
    np.testing.assert_allclose(d["b"], [0.0, 3.0, 6.0])  # first sample of each bin
    np.testing.assert_allclose(d["a"], [4 / 3, 13 / 3, 4.0])  # bin mean
    np.testing.assert_allclose(d["a_min"], [-1, 2, 4])
    np.testing.assert_allclose(d["a_max"], [5, 9, 4])
    assert "b_min" not in d
    same = _report.decimate(ts, ["a"], 1, envelope=["a"])
    np.testing.assert_allclose(same["a"], ts["a"])
    assert list(same.columns) == ["t", "a"]


def test_entry_time():
    t = np.arange(5) * 0.5
    f = _report.entry_time
    assert f(t, np.array([1, 1, 1, 1, 1], bool), 0.5) == 0.0
    assert f(t, np.array([0, 1, 0, 1, 1], bool), 0.5) == 1.5
    assert f(t, np.array([1, 1, 1, 1, 0], bool), 0.5) == math.inf
    assert math.isnan(f(t[:0], np.array([], bool), 0.5))


@pytest.mark.parametrize("r", [3 / 5, 5 / 3])
def test_separable_solution_solves_the_sigma_zero_phase(r):
    """``predicted_abs_s`` solves ``s' = -alpha sig(s)^r`` (eq. (23)-(26)); eq. (26) is its
    zero crossing for ``r < 1`` and negative for ``r > 1``."""
    alpha, s0 = 0.1, 0.074
    tau = np.linspace(0.0, 6.0, 60001)
    y = claims.predicted_abs_s(s0, tau, alpha, r)
    assert y[0] == pytest.approx(s0)
    dy = np.gradient(y, tau)
    np.testing.assert_allclose(dy[1:-1], -alpha * y[1:-1] ** r, rtol=1e-3, atol=1e-9)
    ts = claims.eq26(s0, alpha, r)
    if r < 1:
        assert ts == pytest.approx(s0 ** 0.4 / 0.04)
        assert claims.predicted_abs_s(s0, np.array([ts * 0.999, ts * 1.001]), alpha, r)[1] == 0.0
        assert claims.time_to(s0, 0.005, alpha, r) < ts
    else:
        assert ts < 0
        assert np.all(np.diff(y) < 0) and y[-1] > 0  # algebraic decay, never 0
    assert claims.time_to(0.001, 0.005, alpha, r) == 0.0


def test_diverging_run_is_a_failure_row_not_a_crash(monkeypatch):
    args = control_rate.ControlRateArgs(duration=3.0)
    row = control_rate.run_one(args, "paper-nominal", 50, "tanh", False)
    assert row["failed"] and row["termination_reason"]  # 50 Hz tanh diverges (docs/design.md)
    assert math.isfinite(row["failure_time"]) and row["failure_time"] < 3.0

    def boom(*a, **k):
        raise FloatingPointError("overflow in the kernel")

    monkeypatch.setattr(control_rate, "run_closed_loop", boom)
    row = control_rate.run_one(args, "paper-abrupt", 100, "sgn", True)
    assert row["failed"] and row["termination_reason"].startswith("exception: FloatingPointError")


# ---- smoke runs of each script ------------------------------------------------------------------
def _assert_provenance_csv(path: Path, module: str, out: Path) -> dict:
    head = read_csv_header(path)
    assert PROV_KEYS <= set(head), path
    assert head["command"].startswith(f"python -m {module}") and str(out) in head["command"]
    assert head["seeds"] == [0]
    assert len(read_csv(path)) > 0
    return head


def _assert_provenance_md(path: Path, module: str) -> None:
    text = path.read_text()
    assert "## Provenance" in text and f"python -m {module}" in text
    assert re.search(r"commit: `([0-9a-f]{40}|unknown)`", text)


def _no_temp_files(out: Path) -> None:
    leftovers = [p for p in out.iterdir() if p.name.startswith(".")]
    assert not leftovers, leftovers


def _printed_files(capsys) -> set[Path]:
    """The files a script said it wrote (``wrote <path>`` lines on stdout)."""
    return {Path(line[len("wrote "):]) for line in capsys.readouterr().out.splitlines()
            if line.startswith("wrote ")}


def test_reproduce_paper_smoke(tmp_path, capsys):
    out = tmp_path / "paper"
    res = reproduce_paper.main(["--out", str(out), "--duration", "0.3", "--no-compare-tanh"])
    # every file written is printed, and nothing else was written
    assert _printed_files(capsys) == set(res["files"]) == set(out.iterdir())
    for spec in reproduce_paper.FIGURES:
        png, csv = out / f"{spec.stem}.png", out / f"{spec.stem}.csv"
        assert png.is_file() and png.stat().st_size > 1000, png
        head = _assert_provenance_csv(csv, reproduce_paper.MODULE, out)
        assert head["sample_rate_hz"] == 100.0 and head["scenario"] == spec.scenario
        assert b"quadsmc:command" in png.read_bytes()
    _assert_provenance_md(out / "summary.md", reproduce_paper.MODULE)
    summary = _assert_provenance_csv(out / "summary.csv", reproduce_paper.MODULE, out)
    assert summary["commit"]
    table = read_csv(out / "summary.csv")
    assert set(table["scenario"]) == set(reproduce_paper.SCENARIOS)
    np.testing.assert_allclose(table["duration"], 0.3)
    assert all(p.exists() for p in res["files"])
    _no_temp_files(out)


def test_claims_smoke(tmp_path, capsys):
    res = claims.main(["--out", str(tmp_path), "--duration", "0.3"])
    assert _printed_files(capsys) == set(res["files"]) == set(tmp_path.iterdir())
    _assert_provenance_md(tmp_path / "claims.md", claims.MODULE)
    table = read_csv(tmp_path / "claims.csv")
    assert {"a1", "a2", "a3", "a4", "b1", "b2", "c", "c1", "c2", "d", "d1", "d2"} <= set(table["claim"])
    _assert_provenance_csv(tmp_path / "claims.csv", claims.MODULE, tmp_path)
    for stem in ("claims_a_sigma", "claims_b_gain", "claims_c_s_phase", "claims_d_switch"):
        assert (tmp_path / f"{stem}.png").is_file()
        _assert_provenance_csv(tmp_path / f"{stem}.csv", claims.MODULE, tmp_path)
    text = (tmp_path / "claims.md").read_text()
    for cid in ("a1", "a2", "a3", "a4", "b1", "b2", "c1", "c2", "d1", "d2"):
        assert f"| {cid} |" in text
    # 0.3 s is enough for the barrier to switch on (t_bar < 0.3 s on z and psi) and for (d)
    assert res["a"]["a1"] is True and res["a"]["a3"] is True
    assert res["d"]["eps"]["qmax"] > res["d"]["eps/2"]["qmax"]
    _no_temp_files(tmp_path)


def test_control_rate_smoke(tmp_path):
    res = control_rate.main(["--out", str(tmp_path), "--duration", "0.3", "--rates", "1000", "100",
                             "--scenarios", "paper-abrupt"])
    df = res["table"]
    assert len(df) == 2 * 2 * 1 * 2  # blocks x rates x scenarios x switchings
    assert set(df["rate_hz"]) == {1000, 100} and set(df["block"]) == set(control_rate.BLOCKS)
    assert not df["failed"].any()
    _assert_provenance_csv(tmp_path / "control_rate.csv", control_rate.MODULE, tmp_path)
    _assert_provenance_md(tmp_path / "control_rate.md", control_rate.MODULE)
    assert b"quadsmc:commit" in (tmp_path / "control_rate.png").read_bytes()
    back = read_csv(tmp_path / "control_rate.csv")
    np.testing.assert_allclose(back["rmse_pos"], df["rmse_pos"], rtol=1e-6)
    _no_temp_files(tmp_path)


def test_provenance_module_is_shared_by_every_script():
    for mod in (reproduce_paper, claims, control_rate):
        assert mod.run_cli is prov_mod.run_cli and mod.open_study is prov_mod.open_study
        assert mod.write_csv_atomic is prov_mod.write_csv_atomic
    assert json.loads(json.dumps(provenance("c", [1])))  # JSON-serialisable record
    assert os.path.commonpath([repo_root(), Path(reproduce_paper.__file__)]) == str(ROOT)


def test_readme_headline_table_is_the_generated_one():
    """The README's results table is written by ``experiments.tabulate --readme`` and must equal
    the headline block of results/abrupt_table.md (same run), so it cannot drift by hand."""
    from experiments.tabulate import HEADLINE_END, HEADLINE_START, replace_headline

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    table_md = (ROOT / "results" / "abrupt_table.md").read_text(encoding="utf-8")
    assert "## Headline (also in README.md)\n\n" in table_md
    block = table_md.split("## Headline (also in README.md)\n\n", 1)[1]
    block = block.split("\n\n", 1)[0]
    assert readme.count(HEADLINE_START) == 1 and readme.count(HEADLINE_END) == 1
    assert replace_headline(readme, block) == readme
    with pytest.raises(ValueError, match="headline"):
        replace_headline("no markers", block)


def test_shipped_results_come_from_clean_commits():
    """Every shipped table and data file outside ``results/models/`` (the trained runs, whose
    records docs/training.md discusses) names the commit that produced it, and none names a
    working tree with uncommitted changes."""
    files = [p for p in (ROOT / "results").rglob("*") if p.suffix in (".csv", ".md")
             and "models" not in p.relative_to(ROOT / "results").parts]
    assert len(files) > 30
    named, dirty = [], []
    for p in files:
        text = p.read_text(encoding="utf-8")
        head = text[:4000] if p.suffix == ".csv" else text
        if re.search(r"(^# commit: |^- commit: `)[0-9a-f]{40}", head, re.M):
            named.append(p)
        if "# dirty: true" in head or "(with uncommitted changes outside results/)" in head:
            dirty.append(p.relative_to(ROOT).as_posix())
    assert dirty == []
    assert len(named) == len(files)


def test_an_installed_copy_inside_another_repository_records_no_commit(tmp_path, monkeypatch):
    """The commit recorded is the code's own checkout's: a copy of the code below another git
    repository (an install into a venv inside a project) reports ``unknown``, and its outputs
    still go to the working directory."""
    import importlib.util
    import shutil
    import subprocess

    if shutil.which("git") is None:
        pytest.skip("needs git")
    other = tmp_path / "project"
    (other / "venv" / "experiments").mkdir(parents=True)
    subprocess.run(["git", "init", "--quiet", str(other)], check=True)
    copy = other / "venv" / "experiments" / "_provenance.py"
    shutil.copyfile(ROOT / "experiments" / "_provenance.py", copy)
    spec = importlib.util.spec_from_file_location("copied_provenance", copy)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.repo_root() == other / "venv"
    assert mod.git_state() == ("unknown", None)
    monkeypatch.chdir(tmp_path)
    assert mod.resolve_out("results") == tmp_path / "results"
    assert prov_mod.git_state()[0] != "unknown" or not (ROOT / ".git").exists()


def test_tabulate_reports_iqm_intervals_and_probability_of_improvement(tmp_path):
    """The table and the headline carry the IQM with its bootstrap interval and the probability
    of improvement over the tanh expert, computed from the metrics file (checked against a
    direct computation), with the method and its reference stated; the performance profile,
    error and learning-curve figures are written beside their CSVs."""
    import shutil

    import scipy.stats

    from experiments import tabulate

    shutil.copytree(ROOT / "results" / "eval", tmp_path / "eval")
    tabulate.main(tabulate.TabulateArgs(eval_dir=str(tmp_path / "eval"), out_dir=str(tmp_path),
                                        models_dir=str(ROOT / "results" / "models"), quiet=True))
    metrics = tabulate.aggregate(read_csv(tmp_path / "eval" / "metrics.csv"))
    stats = read_csv(tmp_path / "eval" / "intervals.csv").set_index(["controller", "scenario",
                                                                    "metric"])
    abrupt = metrics[metrics["scenario"] == "paper-abrupt"].set_index("controller")
    ppo = abrupt.loc["ppo-resid", "rmse_all"].to_numpy()
    expert = float(abrupt.loc["expert-tanh", "rmse_all"])
    row = stats.loc[("ppo-resid", "paper-abrupt", "rmse_all")]
    assert row["iqm"] == pytest.approx(scipy.stats.trim_mean(ppo, 0.25), rel=1e-6)
    assert row["ci_low"] <= row["iqm"] <= row["ci_high"]
    assert row["poi_vs_expert"] == pytest.approx(float(np.mean(ppo < expert)))
    pid = stats.loc[("pid", "paper-abrupt", "rmse_all")]  # one deterministic run: a point
    assert pid["ci_low"] == pid["iqm"] == pid["ci_high"]
    assert pid["poi_vs_expert"] == float(float(abrupt.loc["pid", "rmse_all"]) < expert)
    assert np.isnan(stats.loc[("expert-tanh", "paper-abrupt", "rmse_all"), "poi_vs_expert"])
    md = (tmp_path / "abrupt_table.md").read_text()
    assert "Agarwal et al." in md and "arXiv:2108.13264" in md
    head = md.split("## Headline (also in README.md)\n\n", 1)[1].split("\n\n", 1)[0]
    assert "IQM [95 % CI]" in head and "P(better than expert-tanh)" in head
    ppo_line = next(line for line in head.splitlines() if line.startswith("| ppo-resid "))
    assert f"{row['iqm']:.3g} [{row['ci_low']:.3g}, {row['ci_high']:.3g}]" in ppo_line
    for name in ("performance_profile", "abrupt_error", "learning_curves"):
        assert (tmp_path / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert read_csv_header(tmp_path / "figures" / f"{name}.csv")["command"].startswith(
            "python -m experiments.tabulate")


def test_run_cli_parses_runs_and_reports(tmp_path, capsys):
    """The shared tail: an argv list is parsed into the dataclass (an instance is used as it
    is), the study runs with its writes recorded, and the files are listed unless quiet."""
    seen = []

    def study(args):
        seen.append(args)
        write_text_atomic(tmp_path / "a.txt", "a")
        return "result"

    args = prov_mod.run_cli(control_rate.ControlRateArgs, study, ["--duration", "3"])
    assert args == "result" and seen[-1].duration == 3.0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"wrote {tmp_path / 'a.txt'}" and out[1].startswith("1 file(s) in ")
    given = control_rate.ControlRateArgs(quiet=True)
    prov_mod.run_cli(control_rate.ControlRateArgs, study, given)
    assert seen[-1] is given and capsys.readouterr().out == ""
    with pytest.raises(ValueError, match="ControlRateArgs.duration must be in"):
        control_rate.ControlRateArgs(duration=-1.0)
    with pytest.raises(ValueError, match="ControlRateArgs.blocks must be a non-empty subset"):
        control_rate.ControlRateArgs(blocks=())


def test_run_cli_turns_a_refusal_into_an_error_exit_on_the_command_line(tmp_path, capsys):
    from baselines.runfiles import RunFileError
    from experiments import evaluate

    with pytest.raises(SystemExit) as exit_info:  # argv: exit status 2 and the message
        evaluate.main(["--controllers", "learned", "--models-dir", str(tmp_path / "none"),
                       "--out-dir", str(tmp_path / "eval")])
    assert exit_info.value.code == 2
    assert "python -m experiments.evaluate: error: " in capsys.readouterr().err
    with pytest.raises(RunFileError, match="holds no trained run"):  # an instance: the error
        evaluate.main(evaluate.EvalArgs(controllers=("learned",), out_dir=str(tmp_path / "e"),
                                        models_dir=str(tmp_path / "none")))
