"""The controllers a study evaluates: a registered name or a shipped run each (what
``experiments.evaluate`` and ``experiments.generalise`` share)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.evaluation import LoadedPolicy, load_policy


@dataclass
class Entry:
    """One controller to evaluate: a registered name or a loaded run."""

    name: str
    kind: str  # "classical", "residual" or "pure"
    target: Any  # registered name or LoadedPolicy
    run: str = ""
    model_dir: Path | None = None
    algo: str = ""
    train_seed: int = -1

    def make_env(self, scenario: str):
        """The env the controller acts in on ``scenario`` (a learned run's own env)."""
        import gymnasium as gym

        if isinstance(self.target, LoadedPolicy):
            return self.target.make_env(scenario)
        return gym.make("QuadSMC-v0", scenario=scenario)


def learned_entries(models_dir: Path) -> list[Entry]:
    """One :class:`Entry` per run folder of ``models_dir`` (a folder holding ``model.zip`` or
    ``config.json``), each loaded whole by :func:`baselines.load_policy` (a
    :class:`~baselines.runfiles.RunFileError` names the file of an incomplete run)."""
    out = []
    for d in sorted(p for p in Path(models_dir).glob("*")
                    if (p / "model.zip").exists() or (p / "config.json").exists()):
        pol = load_policy(d)
        out.append(Entry(name=pol.name, kind=pol.kind, target=pol, run=pol.run, model_dir=d,
                         algo=pol.algo, train_seed=pol.train_seed))
    return out
