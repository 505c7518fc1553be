"""The training behind ``python -m experiments.train`` and ``experiments.sweep``.

* :mod:`~experiments._training.core` -- :class:`TrainArgs` and :func:`train` (one run);
* :mod:`~experiments._training.hyperparams` -- the rl-zoo3 hyperparameter files and their
  resolution;
* :mod:`~experiments._training.callbacks` -- the SB3 callbacks of the training recipes
  (also named by the files for rl-zoo3), evaluation and progress;
* :mod:`~experiments._training.runs` -- checkpoints, resume / trained-agent checks, publishing.
"""

from __future__ import annotations

from experiments._training.core import (
    ALGOS,
    PURE_ENV,
    RESIDUAL_ENV,
    TrainArgs,
    load_hyperparams,
    make_venv,
    train,
)
from experiments._training.hyperparams import HYPERPARAMS_DIR
from experiments._training.runs import publish

__all__ = ["ALGOS", "HYPERPARAMS_DIR", "PURE_ENV", "RESIDUAL_ENV", "TrainArgs",
           "load_hyperparams", "make_venv", "publish", "train"]
