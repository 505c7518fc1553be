"""Run folders of ``experiments.train``: checkpoints, what ``--resume`` and ``--trained-agent``
need and check, what a fresh run or ``--publish`` refuses to replace, and publishing.

Every check happens before anything is trained, and every error names the file
(:class:`~baselines.runfiles.RunFileError`).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from baselines.runfiles import (
    RunFileError,
    check_model_algo,
    load_vecnormalize,
    read_json,
    require_file,
    require_keys,
)
from experiments._provenance import write_csv_atomic, write_text_atomic
from experiments._training.hyperparams import normalize_kwargs

if TYPE_CHECKING:
    from experiments._training.core import TrainArgs


def checkpoint_needs(algo: str, normalize: bool, average: bool) -> tuple[str, ...]:
    """File name patterns (``{}``: the step count) a checkpoint must have beside its model."""
    needs = []
    if normalize:
        needs.append("rl_model_vecnormalize_{}_steps.pkl")
    if algo == "sac":
        needs.append("rl_model_replay_buffer_{}_steps.pkl")
    if average:
        needs.append("rl_model_actor_average_{}_steps.pt")
    return tuple(needs)


def latest_checkpoint(ckpt_dir: Path, needs: Sequence[str] = ()) -> tuple[int, Path] | None:
    """The newest *complete* checkpoint ``(steps, model zip)``.

    The one named by ``latest.json`` (written atomically after the model, VecNormalize, replay
    buffer and average files): a corrupt ``latest.json`` or a missing file of the checkpoint it
    names is a :class:`RunFileError`.  Without ``latest.json`` (a run killed while writing its
    first checkpoint) the highest step count whose ``needs`` files (patterns of
    :func:`checkpoint_needs`) all exist; ``None`` if there is none.
    """
    marker = ckpt_dir / "latest.json"
    if marker.exists():
        steps = read_json(marker, ["steps"], "checkpoint marker")["steps"]
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise RunFileError(marker, f"checkpoint marker: 'steps' must be an integer >= 0, "
                                       f"got {steps!r}")
        path = require_file(ckpt_dir / f"rl_model_{steps}_steps.zip",
                            f"checkpoint model named by {marker.name}")
        for pattern in needs:
            require_file(ckpt_dir / pattern.format(steps), f"checkpoint file named by {marker.name}")
        return steps, path
    best = None
    for p in ckpt_dir.glob("rl_model_*_steps.zip"):
        try:
            steps = int(p.stem.split("_")[-2])
        except ValueError:
            continue
        if all((ckpt_dir / pat.format(steps)).is_file() for pat in needs) and (
                best is None or steps > best[0]):
            best = (steps, p)
    return best


def run_holds_results(run_dir: Path) -> list[str]:
    """What of a finished or checkpointed run ``run_dir`` holds (empty: nothing to lose)."""
    ckpt = run_dir / "checkpoints"
    found = [n for n in ("final_model.zip", "checkpoints/latest.json") if (run_dir / n).exists()]
    found += sorted(f"checkpoints/{p.name}" for p in ckpt.glob("rl_model_*_steps.zip"))
    return found


def check_outputs(args: TrainArgs) -> None:
    """Refuse, before anything is trained, to replace what a user may not want to lose.

    A fresh run (no ``resume``) whose run folder holds a checkpoint or a final model, and a
    ``publish`` onto a published run folder that is not empty, raise ``FileExistsError``
    naming the folder and ``--overwrite`` unless ``args.overwrite``.
    """
    if args.overwrite:
        return
    if not args.resume:
        held = run_holds_results(args.run_dir)
        if held:
            raise FileExistsError(
                f"run folder {args.run_dir} already holds a run ({', '.join(held[:3])}); pass "
                f"--resume to continue it, --overwrite to start it again (deletes the folder), "
                f"or --run-name/--out-dir for another folder")
    dest = args.publish_dir
    if args.publish and dest.is_dir() and any(dest.iterdir()):
        names = sorted(p.name for p in dest.iterdir())
        raise FileExistsError(
            f"published run folder {dest} already exists ({', '.join(names[:4])}); pass "
            f"--overwrite to replace it, or --run-name/--models-dir to publish elsewhere")


def _check_config(path: Path, args: TrainArgs, what: str) -> dict[str, Any]:
    """Read a run's ``config.json`` and refuse it if its algorithm, env id or residual setting
    differ from ``args``'s."""
    cfg = read_json(path, ["args", "env_id"], what)
    saved = require_keys(path, cfg["args"], ["algo", "residual"], where="args")
    if saved["algo"] != args.algo:
        raise RunFileError(path, f"{what}: the run was trained with algo {saved['algo']!r}, this "
                                 f"command asks for algo {args.algo!r}; pass --algo "
                                 f"{saved['algo']} (a {str(saved['algo']).upper()} model cannot "
                                 f"be loaded as {args.algo.upper()})")
    if cfg["env_id"] != args.env:
        raise RunFileError(path, f"{what}: the run was trained on env id {cfg['env_id']!r}, this "
                                 f"command trains on {args.env!r} (--residual/--no-residual, "
                                 f"--env-id)")
    if bool(saved["residual"]) != bool(args.residual):
        raise RunFileError(path, f"{what}: the run has residual={saved['residual']!r}, this "
                                 f"command residual={args.residual!r}")
    return cfg


def _saved_normalize(path: Path, cfg: dict[str, Any]) -> bool:
    """Whether the run of ``config.json`` (``path``, content ``cfg``) normalised observations."""
    hp = require_keys(path, cfg.get("hyperparams", {}), [], where="hyperparams")
    try:
        return normalize_kwargs(dict(hp)) is not None
    except Exception as exc:  # an unreadable normalize expression
        raise RunFileError(path, f"'hyperparams.normalize' cannot be read: {exc}") from None


def _check_normalize(path: Path, cfg: dict[str, Any], norm_on: bool, what: str) -> bool:
    saved = _saved_normalize(path, cfg)
    if saved != norm_on:
        raise RunFileError(path, f"{what}: the run was trained with normalize "
                                 f"{'on' if saved else 'off'}, this command's hyperparameters "
                                 f"have it {'on' if norm_on else 'off'} (hyperparameter "
                                 f"'normalize'); the policy would see other observations")
    return saved


def check_resume(args: TrainArgs, norm_on: bool, average: bool,
                 env_kwargs: dict[str, Any]) -> tuple[int, Path]:
    """Everything ``--resume`` needs, checked before anything is trained: the run's
    ``config.json`` (same algorithm, env id, residual setting, env kwargs and normalisation),
    a complete checkpoint (model of the right algorithm, VecNormalize statistics, SAC replay
    buffer, actor average), and readable ``latest.json`` / ``progress.json``.  Returns the
    checkpoint ``(steps, model zip)``; raises :class:`RunFileError` or ``FileNotFoundError``."""
    run_dir = args.run_dir
    ckpt_dir = run_dir / "checkpoints"
    cfg_path = run_dir / "config.json"
    if not cfg_path.exists() and not ckpt_dir.is_dir():
        raise FileNotFoundError(f"--resume: there is no run in {run_dir} (start it without "
                                f"--resume)")
    cfg = _check_config(cfg_path, args, "run config")
    _check_normalize(cfg_path, cfg, norm_on, "run config")
    saved_kw = cfg.get("env_kwargs", {})
    if json.dumps(saved_kw, sort_keys=True, default=str) != json.dumps(env_kwargs, sort_keys=True,
                                                                         default=str):
        raise RunFileError(cfg_path, f"run config: the run was trained with env_kwargs "
                                     f"{saved_kw!r}, this command with {env_kwargs!r}")
    latest = latest_checkpoint(ckpt_dir, checkpoint_needs(args.algo, norm_on, average))
    if latest is None:
        raise FileNotFoundError(f"--resume: no complete checkpoint in {ckpt_dir} (start the run "
                                f"again with --overwrite)")
    steps, path = latest
    check_model_algo(path, args.algo)
    if norm_on:
        load_vecnormalize(ckpt_dir / f"rl_model_vecnormalize_{steps}_steps.pkl")
    prog = run_dir / "progress.json"
    if prog.exists() or (ckpt_dir / "latest.json").exists():
        read_progress(prog)
    return latest


def read_progress(path: Path) -> dict[str, Any]:
    data = read_json(path, ["resumes", "wall_time_s", "warmstart_steps"], "progress file")
    if not isinstance(data["resumes"], list):
        raise RunFileError(path, f"progress file: 'resumes' must be a list, got {data['resumes']!r}")
    for key in ("wall_time_s", "warmstart_steps"):
        if isinstance(data[key], bool) or not isinstance(data[key], (int, float)):
            raise RunFileError(path, f"progress file: {key!r} must be a number, got {data[key]!r}")
    return data


def check_trained_agent(args: TrainArgs, folder: Path, norm_on: bool) -> None:
    """Everything ``--trained-agent`` needs of a published run folder, checked before anything
    is trained: ``config.json`` with the same algorithm, env id, residual setting and
    normalisation, ``model.zip`` of that algorithm and, with normalisation on,
    ``vecnormalize.pkl``.  Raises :class:`RunFileError` naming the file."""
    cfg_path = folder / "config.json"
    cfg = _check_config(cfg_path, args, "trained-agent config")
    _check_normalize(cfg_path, cfg, norm_on, "trained-agent config")
    check_model_algo(require_file(folder / "model.zip", "trained-agent model"), args.algo)
    if norm_on:
        load_vecnormalize(folder / "vecnormalize.pkl")


def prune_checkpoints(ckpt_dir: Path) -> None:
    """Keep only the latest checkpoint (a SAC replay buffer is ~100 MB each)."""
    latest = latest_checkpoint(ckpt_dir)
    if latest is None:
        return
    tag = f"_{latest[0]}_steps."
    for p in ckpt_dir.glob("rl_model_*_steps.*"):
        if tag not in p.name:
            p.unlink(missing_ok=True)


def read_evaluations(npz: Path, upto: int) -> dict[str, np.ndarray]:
    """``EvalCallback``'s ``evaluations.npz`` up to step ``upto`` (errors name the file)."""
    import zipfile

    try:
        with np.load(npz) as data:
            keep = data["timesteps"] <= upto
            return {k: data[k][keep] for k in ("timesteps", "results", "ep_lengths")}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise RunFileError(npz, f"evaluation history is corrupt ({type(exc).__name__}: {exc})") from None
    except KeyError as exc:
        raise RunFileError(npz, f"evaluation history lacks the array {exc}") from None


def copy_parent(src: Path, dest: Path) -> None:
    """Copy a published run folder (``--trained-agent``) into the run's ``parent/``."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("model.zip", "config.json", "vecnormalize.pkl", "learning_curve.csv"):
        if (src / name).exists():
            shutil.copyfile(src / name, dest / name)


def parent_record(args: TrainArgs, parent_dir: Path) -> dict[str, Any]:
    """What ``config.json`` says of the ``--trained-agent`` parent (its totals include its own
    parents: chains add up)."""
    cfg = read_json(parent_dir / "config.json", what="trained-agent config")
    tr = cfg.get("training", {})
    return {"path": args.trained_agent, "run": cfg.get("run"),
            "total_timesteps": int(tr.get("total_timesteps", tr.get("num_timesteps", 0))),
            "total_wall_time_s": float(tr.get("total_wall_time_s", tr.get("wall_time_s", 0.0))),
            "total_warmstart_steps": int(tr.get("total_warmstart_steps",
                                                tr.get("warmstart_steps", 0))),
            "config": cfg}  # the parent's whole config.json (args, hyperparams, provenance)


def joined_curve(parent_dir: Path, own: Path, offset: int):
    """The parent's learning curve followed by this run's, shifted by the parent's steps."""
    import pandas as pd

    parts = []
    if (parent_dir / "learning_curve.csv").exists():
        parts.append(pd.read_csv(parent_dir / "learning_curve.csv", comment="#"))
    if own.exists():
        df = pd.read_csv(own, comment="#")
        df["timesteps"] = df["timesteps"] + offset
        parts.append(df)
    return pd.concat(parts, ignore_index=True) if parts else None


def publish(args: TrainArgs, run_dir: Path, config: dict[str, Any], progress: dict[str, Any]) -> Path:
    """Copy the final artefacts of ``run_dir`` to ``args.publish_dir`` (``<models_dir>/<run>/``),
    atomically per file, and return that folder.

    Replaces what the folder holds (an artefact this run does not have, e.g. a
    ``vecnormalize.pkl`` of an earlier PPO run, is removed); ``main`` refuses to get here onto
    an existing published run without ``overwrite`` (:func:`check_outputs`), a direct call is
    the caller's explicit choice.
    """
    dest = args.publish_dir
    dest.mkdir(parents=True, exist_ok=True)
    parent = config.get("trained_agent")
    curve = run_dir / "eval" / "learning_curve.csv"
    for src, name in ((run_dir / "final_model.zip", "model.zip"),
                      (run_dir / "vecnormalize.pkl", "vecnormalize.pkl"),
                      (curve, "learning_curve.csv")):
        if parent and name == "learning_curve.csv":
            continue
        if src.exists():
            tmp = dest / f".{name}.tmp"
            shutil.copyfile(src, tmp)
            os.replace(tmp, dest / name)
        else:
            (dest / name).unlink(missing_ok=True)  # stale, of an earlier run
    progress = dict(progress)
    if parent:
        joined = joined_curve(run_dir / "parent", curve, parent["total_timesteps"])
        if joined is not None:
            write_csv_atomic(joined, dest / "learning_curve.csv", config["provenance"],
                             notes={"run": args.name, "columns": "EvalCallback on the training "
                                    "scenario; the --trained-agent parent's rows first, this "
                                    "run's shifted by the parent's total_timesteps"})
    progress.update(
        total_timesteps=int(progress.get("num_timesteps", 0)) + (parent or {}).get("total_timesteps", 0),
        total_wall_time_s=float(progress.get("wall_time_s", 0.0)) + (parent or {}).get("total_wall_time_s", 0.0),
        total_warmstart_steps=int(progress.get("warmstart_steps", 0))
        + (parent or {}).get("total_warmstart_steps", 0))
    cfg = dict(config, training=progress)
    write_text_atomic(dest / "config.json", json.dumps(cfg, indent=2, default=str) + "\n")
    return dest
