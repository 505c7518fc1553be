"""experiments.sweep under faults: real signals to a real sweep process and its real worker
processes (checked in the process table), the per-trial lock, failures reported with the
trial's parameters, and read-back errors that name the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("stable_baselines3")

from baselines.runfiles import RunFileError  # noqa: E402
from experiments import sweep, train  # noqa: E402
from experiments._provenance import repo_root  # noqa: E402

ROOT = repo_root()
LINUX = sys.platform.startswith("linux") and Path("/proc/self/stat").exists()
needs_proc = pytest.mark.skipif(not LINUX, reason="reads the process table from /proc")
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


# ---- helpers ---------------------------------------------------------------------------------
def _stat(pid: int) -> tuple[str, int, int] | None:
    """``(state, ppid, starttime)`` of ``pid`` from ``/proc``, ``None`` if there is no such
    process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1]), int(fields[19])


def _alive(pid: int, starttime: int) -> bool:
    """The process ``pid`` started at ``starttime`` exists and is not a zombie."""
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X") and st[2] == starttime


def _descendants(root: int) -> dict[int, int]:
    """``{pid: starttime}`` of every live descendant of ``root``."""
    children: dict[int, list[int]] = {}
    starts = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and st[0] not in ("Z", "X"):
                children.setdefault(st[1], []).append(int(entry.name))
                starts[int(entry.name)] = st[2]
    out, todo = {}, [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out[c] = starts[c]
            todo.append(c)
    return out


def _wait(pred, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.time() + timeout
    while not pred():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep exited ({proc.returncode}) before {what}: "
                                 f"{proc.stderr.read().decode()[-3000:]}")
        assert time.time() < deadline, f"timeout ({timeout} s) waiting for {what}"
        time.sleep(0.05)


def _tiny_ppo(tmp_path: Path) -> str:
    table = yaml.safe_load((train.HYPERPARAMS_DIR / "ppo.yml").read_text())
    for block in table.values():
        block.update(n_envs=1, n_steps=64, batch_size=64, n_epochs=1)
    path = tmp_path / "tiny-ppo.yml"
    path.write_text(yaml.safe_dump(table))
    return str(path)


def _config(tmp_path: Path, seeds=(0,), timesteps=100_000, env_kwargs=None) -> str:
    spec = {"name": "faults", "train": {"checkpoint_freq": 128, "eval_freq": 100_000},
            "evaluate": {"scenarios": ["paper-abrupt"], "episodes": 1},
            "resources": {"max_retries": 0},
            "grid": {"algo": "ppo", "residual": True, "seed": list(seeds),
                     "timesteps": timesteps, "hyperparams": _tiny_ppo(tmp_path),
                     "env_kwargs": env_kwargs or {"duration": 1.0}}}
    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump(spec))
    return str(path)


def _start(cfg: str, out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "experiments.sweep", cfg, "--out", str(out), *extra]
    return subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)


def _holder_pid(out: Path, trial: sweep.Trial) -> int | None:
    """The pid recorded in the trial's lock file while a process trains it."""
    holder = sweep.lock_holder(out, trial)
    return holder.get("pid") if holder else None


def _wait_unlocked(out: Path, trial: sweep.Trial, timeout: float = 20.0) -> None:
    """The lock goes with the last open handle of its holder; say who keeps it if it stays."""
    deadline = time.time() + timeout
    while (holder := sweep.lock_holder(out, trial)) is not None:
        if time.time() > deadline:
            pid = holder.get("pid")
            st = _stat(pid) if pid else None
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()[:200] if st else b""
            raise AssertionError(f"lock still held after {timeout} s: {holder}, {st}, {cmd!r}")
        time.sleep(0.05)


def _kill_tree(proc: subprocess.Popen, procs: dict[int, int]) -> None:
    """Test cleanup: whatever the assertions said, leave nothing running."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)
    for pid, start in procs.items():
        if _alive(pid, start):
            os.kill(pid, signal.SIGKILL)


# ---- the death of the sweep --------------------------------------------------------------------
@needs_proc
def test_sigkilled_sweep_leaves_no_worker_and_a_rerun_resumes(tmp_path):
    """SIGKILL the sweep (its process only) while two workers train: the workers die with it,
    their locks are free, and a rerun resumes both trials from their checkpoints."""
    total = 1024
    cfg = _config(tmp_path, seeds=(0, 1), timesteps=total)
    trials = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--max-parallel", "2")
    procs: dict[int, int] = {}
    try:
        markers = [out / t.trial_id / "train" / "checkpoints" / "latest.json" for t in trials]
        _wait(lambda: all(m.exists() for m in markers), 150, "a checkpoint of both trials", proc)
        workers = [_holder_pid(out, t) for t in trials]
        procs = _descendants(proc.pid)
        assert all(w in procs for w in workers), (workers, procs)  # the sweep's own children
        killed_at = [json.loads(m.read_text())["steps"] for m in markers]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        _wait(lambda: not any(_alive(p, s) for p, s in procs.items()), 20,
              "every process of the killed sweep to end")
    finally:
        _kill_tree(proc, procs)
    for t in trials:
        _wait_unlocked(out, t)  # released by the kernel with its holder
        assert sweep.trial_state(out, t) == "resume"
    result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=2))
    assert result["states"] == {t.trial_id: "resume" for t in trials}
    assert result["failed"] == [] and result["running_elsewhere"] == {}
    for t, k in zip(trials, killed_at, strict=True):
        done = json.loads((out / t.trial_id / "done.json").read_text())
        assert done["state_at_start"] == "resume" and done["num_timesteps"] == total
        assert done["resumes"][0] >= k > 0  # continued from the checkpoint, not from 0


@needs_proc
@pytest.mark.parametrize("signame, to_group", [("SIGTERM", False), ("SIGINT", True)])
def test_terminated_sweep_stops_its_workers_and_exits_nonzero(tmp_path, signame, to_group):
    """SIGTERM to the sweep, or Ctrl-C (SIGINT to the whole foreground group): the sweep stops
    its workers, says so, and exits with 128 + signal."""
    signum = getattr(signal, signame)
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--max-parallel", "1")
    procs: dict[int, int] = {}
    try:
        _wait(lambda: _holder_pid(out, trial) is not None, 120, "the worker to take the lock",
              proc)
        worker = _holder_pid(out, trial)
        procs = _descendants(proc.pid)
        assert worker in procs
        if to_group:
            os.killpg(proc.pid, signum)
        else:
            os.kill(proc.pid, signum)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 128 + signum, err.decode()[-2000:]
        assert f"stopped by {signame}" in err.decode() and trial.trial_id in err.decode()
        _wait(lambda: not any(_alive(p, s) for p, s in procs.items()), 10,
              "every process of the stopped sweep to end")
    finally:
        _kill_tree(proc, procs)
    _wait_unlocked(out, trial)
    assert not (out / trial.trial_id / "done.json").exists()


@needs_proc
def test_second_sweep_on_the_same_folder_leaves_a_running_trial_alone(tmp_path):
    """While a sweep trains a trial, a second sweep (and a direct run_trial) on the same folder
    report it as running elsewhere -- not failed -- and touch none of its files."""
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--max-parallel", "1")
    procs: dict[int, int] = {}
    try:
        _wait(lambda: _holder_pid(out, trial) is not None, 120, "the worker to take the lock",
              proc)
        worker = _holder_pid(out, trial)
        procs = _descendants(proc.pid)
        tdir = out / trial.trial_id
        (tdir / "trial.json").exists() or _wait(lambda: (tdir / "trial.json").exists(), 30,
                                                "trial.json", proc)
        record_before = (tdir / "trial.json").read_bytes()
        # the worker side of the lock: race-free, whatever the caller checked before
        res = sweep.run_trial(trial, str(out))
        assert res["running_elsewhere"] and res["holder"]["pid"] == worker
        # a whole second sweep in this process
        result = sweep.main(sweep.SweepArgs(config=cfg, out=str(out), max_parallel=1))
        assert result["states"] == {trial.trial_id: "running"}
        assert result["failed"] == [] and result["failures"] == {}
        assert result["running_elsewhere"][trial.trial_id]["pid"] == worker
        # and a second sweep process: exit 0, says why it did nothing
        second = subprocess.run([sys.executable, "-m", "experiments.sweep", cfg, "--out",
                                 str(out)], cwd=ROOT, env=ENV, capture_output=True, text=True,
                                timeout=120)
        assert second.returncode == 0, second.stderr[-2000:]
        assert f"{trial.trial_id}: running elsewhere (pid {worker}" in second.stdout
        assert _alive(worker, procs[worker])  # the first sweep's worker trains on
        assert (tdir / "trial.json").read_bytes() == record_before
        assert not (tdir / "done.json").exists()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            proc.wait(60)
        _kill_tree(proc, procs)


def test_trial_lock_is_released_when_its_holder_is_killed(tmp_path):
    trial = sweep.expand({"grid": {"algo": "ppo", "seed": 0}}).trials[0]
    code = ("import sys, time; from experiments.sweep import TrialLock; "
            "lock = TrialLock(sys.argv[1]); assert lock.acquire(); lock.write_holder(); "
            "print('locked', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / trial.trial_id)],
                              cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert sweep.lock_holder(tmp_path, trial)["pid"] == holder.pid
        mine = sweep.TrialLock(tmp_path / trial.trial_id)
        assert not mine.acquire()
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        assert sweep.lock_holder(tmp_path, trial) is None
        assert mine.acquire()
        with pytest.raises(RuntimeError, match="already held"):
            mine.acquire()
        mine.release()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(10)


@needs_proc
@pytest.mark.parametrize("how", ["_die_with_parent", "_watch_parent"])
def test_worker_dies_with_its_parent(tmp_path, how):
    """The two mechanisms that tie a worker to the sweep: prctl's death signal (Linux) and the
    getppid watchdog (the fallback elsewhere).  The parent is SIGKILLed; the child must end."""
    child = (f"import os, time; from experiments import sweep; "
             f"r = sweep.{how}(os.getppid()); print(os.getpid(), flush=True); "
             f"assert '{how}' != '_die_with_parent' or r == 'pdeathsig', r; time.sleep(120)")
    parent = ("import subprocess, sys, time; "
              "p = subprocess.Popen([sys.executable, '-c', sys.argv[1]]); time.sleep(120)")
    proc = subprocess.Popen([sys.executable, "-c", parent, child], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, text=True)
    pid = None
    try:
        pid = int(proc.stdout.readline())
        st = _stat(pid)
        assert st is not None and st[1] == proc.pid
        proc.kill()
        proc.wait(10)
        _wait(lambda: not _alive(pid, st[2]), 10, "the orphaned child to end")
    finally:
        if proc.poll() is None:
            proc.kill()
        if pid is not None and _stat(pid) is not None and _stat(pid)[0] != "Z":
            os.kill(pid, signal.SIGKILL)


@needs_proc
@pytest.mark.parametrize("signame", ["SIGKILL", "SIGTERM"])
def test_ray_driver_killed_leaves_no_worker(tmp_path, signame):
    """SIGKILL or SIGTERM of a sweep driving its own local Ray instance: the task's worker (the
    lock holder) and every process Ray started for the driver end; SIGTERM exits 143."""
    pytest.importorskip("ray")
    signum = getattr(signal, signame)
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    proc = _start(cfg, out, "--backend", "ray", "--num-cpus", "1")
    procs: dict[int, int] = {}
    try:
        _wait(lambda: _holder_pid(out, trial) is not None, 150,
              "the Ray worker to take the lock", proc)
        worker = _holder_pid(out, trial)
        procs = _descendants(proc.pid)
        assert worker in procs  # a Ray worker process under the driver's raylet
        os.kill(proc.pid, signum)
        _, err = proc.communicate(timeout=60)
        if signum != signal.SIGKILL:
            assert proc.returncode == 128 + signum, err.decode()[-2000:]
            assert f"stopped by {signame}" in err.decode()
        _wait(lambda: not _alive(worker, procs[worker]), 40, "the Ray worker to end")
        _wait(lambda: not any(_alive(p, s) for p, s in procs.items()), 40,
              "every Ray process of the killed driver to end")
    finally:
        _kill_tree(proc, procs)
    _wait_unlocked(out, trial)


# ---- failures name the trial's parameters ------------------------------------------------------
def test_failed_trial_is_reported_with_its_parameters(tmp_path, capsys):
    cfg = _config(tmp_path, seeds=(3,), timesteps=256,
                  env_kwargs={"duration": 1.0, "scenario": "no-such-scenario"})
    (trial,) = sweep.load(cfg).trials
    with pytest.raises(sweep.SweepFailed) as info:
        sweep.main(sweep.SweepArgs(config=cfg, out=str(tmp_path / "out"), max_parallel=1))
    msg = str(info.value)
    for part in (trial.trial_id, "algo=ppo", "residual=true", "seed=3", "timesteps=256",
                 "scenario=no-such-scenario", "duration=1.0", "no-such-scenario"):
        assert part in msg, (part, msg)
    summary = info.value.summary
    assert summary["failed"] == [trial.trial_id]
    assert summary["failures"][trial.trial_id]["params"] == sweep.trial_params(trial)
    assert summary["failures"][trial.trial_id]["params"]["scenario"] == "no-such-scenario"
    assert "no-such-scenario" in summary["failures"][trial.trial_id]["error"]
    log = capsys.readouterr().out
    assert f"FAILED {trial.trial_id} (algo=ppo residual=true seed=3" in log


# ---- read-back errors name the file ------------------------------------------------------------
def _one_trial(tmp_path: Path) -> tuple[str, sweep.Trial, Path]:
    cfg = _config(tmp_path)
    (trial,) = sweep.load(cfg).trials
    out = tmp_path / "out"
    (out / trial.trial_id / "train").mkdir(parents=True)
    return cfg, trial, out


@pytest.mark.parametrize("content, problem", [
    ("{not json", "not valid JSON"),
    ('["a list"]', "must be a JSON object"),
    ('{"trial_id": "x"}', "lacks the key(s) 'evaluate'"),
])
def test_corrupt_done_json_names_the_file(tmp_path, content, problem):
    cfg, trial, out = _one_trial(tmp_path)
    path = out / trial.trial_id / "done.json"
    path.write_text(content)
    with pytest.raises(RunFileError, match="delete it") as info:
        sweep.trial_state(out, trial)
    assert str(path) in str(info.value) and problem in str(info.value)
    assert info.value.path == path
    with pytest.raises(RunFileError, match=str(path)):  # the sweep refuses up front
        sweep.main(sweep.SweepArgs(config=cfg, out=str(out), dry_run=True))


def test_corrupt_progress_json_names_the_file(tmp_path):
    _, trial, out = _one_trial(tmp_path)
    path = out / trial.trial_id / "train" / "progress.json"
    path.write_text('{"finished": tr')
    with pytest.raises(RunFileError, match="not valid JSON") as info:
        sweep.trial_state(out, trial)
    assert info.value.path == path and str(path) in str(info.value)


@pytest.mark.parametrize("content, problem", [
    ("{cut sh", "not valid JSON"),
    ('{"trial_id": "x"}', "lacks the key(s) 'config'"),
    ('{"config": {"algo": "sac"}}', "describes another config"),
])
def test_corrupt_trial_json_names_the_file(tmp_path, content, problem):
    _, trial, out = _one_trial(tmp_path)
    path = out / trial.trial_id / "trial.json"
    path.write_text(content)
    with pytest.raises(RunFileError) as info:
        sweep.run_trial(trial, str(out))
    assert str(path) in str(info.value) and problem in str(info.value)
    assert sweep.lock_holder(out, trial) is None  # released on the error


@pytest.mark.parametrize("content, problem", [
    ("grid: [unclosed", "not valid YAML"),
    ("- just\n- a list\n", "must be a YAML mapping"),
    ("grid: {algo: a2c}\n", "TrainArgs.algo must be one of"),
    ("grid: {seed: 0}\nevaluate: {scenarios: [nope]}\n", "nope"),
    ("grid: {seed: 0, lr: 1}\n", "unknown keys ['lr']"),
    ("nmae: x\ngrid: {seed: 0}\n", "unknown keys ['nmae']"),
])
def test_bad_sweep_file_names_the_file_and_the_field(tmp_path, content, problem):
    path = tmp_path / "bad.yaml"
    path.write_text(content)
    with pytest.raises(RunFileError) as info:
        sweep.load(path)
    assert info.value.path == path and str(path) in str(info.value)
    assert problem in str(info.value)
    assert isinstance(info.value, ValueError)


def test_missing_sweep_file_names_the_file(tmp_path):
    with pytest.raises(RunFileError, match=r"nothere\.yaml: sweep file is missing"):
        sweep.main(sweep.SweepArgs(config=str(tmp_path / "nothere.yaml")))


# ---- relative paths are taken from the working directory ---------------------------------------
def test_relative_paths_resolve_against_the_working_directory(tmp_path, monkeypatch):
    cfg = Path(_config(tmp_path))
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    (elsewhere / "sw.yaml").write_text(cfg.read_text())
    monkeypatch.chdir(elsewhere)
    assert sweep.load("sw.yaml").source == str(elsewhere / "sw.yaml")
    res = sweep.main(sweep.SweepArgs(config="sw.yaml", out="o", dry_run=True))
    assert res["out"] == elsewhere / "o"
    res = sweep.main(sweep.SweepArgs(config="sw.yaml", dry_run=True))  # the file's default out
    assert res["out"] == elsewhere / "runs" / "sweeps" / "faults"
    # the command line, from a folder that is not the repository
    run = subprocess.run([sys.executable, "-m", "experiments.sweep", "sw.yaml", "--out", "o2",
                          "--dry-run"], cwd=elsewhere, env=ENV, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"in {elsewhere / 'o2'} " in run.stdout
    assert not (ROOT / "sw.yaml").exists() and not (ROOT / "o2").exists()
    # no argument: the shipped benchmark sweep, wherever the command runs
    assert sweep.load().source == str(ROOT / "experiments" / "sweeps" / "benchmark.yaml")
