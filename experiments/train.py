"""Train a pure or residual PPO / SAC policy: ``python -m experiments.train``.

Examples (relative paths are relative to the working directory)::

    python -m experiments.train --algo ppo --residual --seed 0 --timesteps 400000
    python -m experiments.train --algo sac --no-residual --seed 1
    python -m experiments.train --algo ppo --seed 0 --resume        # continue a killed run
    python -m experiments.train --algo sac --no-residual --seed 0 \\
        --trained-agent results/models/sac-pure-s0 --hyperparams FILE   # train a policy further
    python -m experiments.train --algo ppo --seed 0 --publish        # ship into results/models

A run lives in ``runs/<algo>-<resid|pure>-s<seed>/`` under the working directory (``--out-dir``
and ``--run-name`` change it; ``runs/`` is gitignored), and training writes nothing else:

* ``config.json`` -- the arguments, the hyperparameters actually used, provenance;
* ``checkpoints/`` -- ``CheckpointCallback`` every ``checkpoint_freq`` env steps: model,
  ``VecNormalize`` statistics (PPO) and replay buffer (SAC); ``--resume`` loads the latest and
  continues with the model's own timestep counter (``reset_num_timesteps=False``);
* ``eval/evaluations.npz`` and ``eval/learning_curve.csv`` -- ``EvalCallback`` on the training
  scenario every ``eval_freq`` steps (one deterministic episode: the paper scenarios are
  deterministic), with the eval episode's tracking RMSE recorded from ``info["error"]``;
* ``monitor/`` -- per-env ``Monitor`` CSVs; ``tb/`` -- TensorBoard logs;
* ``final_model.zip`` (+ ``vecnormalize.pkl``) and ``progress.json`` (timesteps, wall time,
  resumes).  With the ``ActorAverage`` callback the final model's policy is the average of
  its weights (SWA or EMA, ``torch.optim.swa_utils.AveragedModel``; saved with every checkpoint as
  ``rl_model_actor_average_<steps>_steps.pt``) and the raw last policy is
  ``final_model_raw.zip``; the learning curve is always the raw policy's.

With ``--publish`` the final artefacts are also copied to ``results/models/<run>/``
(``--models-dir``): ``model.zip``, ``vecnormalize.pkl`` (PPO), ``config.json``,
``learning_curve.csv``.  If that folder already holds a run, training refuses to start unless
``--overwrite`` is given too; likewise a fresh (not ``--resume``) run refuses to replace a run
folder holding a checkpoint or a final model without ``--overwrite``.

``--resume`` and ``--trained-agent`` load a run whole or not at all: the saved ``config.json``
must name the same algorithm, env id and residual setting, and every file the continuation
needs (checkpoint or ``model.zip``, ``VecNormalize`` statistics when normalisation is on, SAC's
replay buffer, ``latest.json``, ``progress.json``) must be present and readable; otherwise a
:class:`~baselines.runfiles.RunFileError` names the file and what is wrong before anything is
trained.

Progress: one line on stderr when training starts, at every evaluation and checkpoint (and at
least every ``progress_interval`` seconds) with the steps done, the elapsed time and an ETA,
and a list of the files written at the end; ``--quiet`` silences all of it.

Hyperparameters come from ``experiments/hyperparams/<algo>.yml``, in rl-zoo3's format (keyed by
env id; ``python -m rl_zoo3.train --conf-file`` runs them too).  The training recipes are
callbacks named in a block's ``callback:`` list (``experiments._training.callbacks``):
``ResidualInit`` makes a residual policy start at the expert (the last layer of the actor mean
is zero, PPO: ``action_net``, SAC: ``mu``; SAC's initial noise a constant ``log_std``),
``ExpertWarmStart`` fills SAC's replay buffer with expert (zero-residual) transitions,
``ActorDelay`` freezes SAC's actor while the critics burn in, ``ActorAverage`` averages the
policy's weights.  The evaluation env's wrappers are the file's top-level ``eval_env_wrapper``
section (default: the training env's).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from baselines.runfiles import RunFileError
from experiments._provenance import parse_dataclass_args
from experiments._training import (
    HYPERPARAMS_DIR,
    PURE_ENV,
    RESIDUAL_ENV,
    TrainArgs,
    load_hyperparams,
    publish,
    train,
)
from experiments._training.core import MODULE

__all__ = ["HYPERPARAMS_DIR", "PURE_ENV", "RESIDUAL_ENV", "TrainArgs", "cli", "load_hyperparams",
           "main", "parse", "publish"]


def parse(argv: Sequence[str] | None) -> TrainArgs:
    return parse_dataclass_args(TrainArgs, argv, prog=f"python -m {MODULE}", description=__doc__)


def main(args: TrainArgs | Sequence[str] | None = None) -> dict[str, Any]:
    """Train one run (:func:`experiments._training.train`); returns ``progress.json``'s content."""
    return train(args if isinstance(args, TrainArgs) else parse(args))


def cli(argv: Sequence[str] | None = None) -> int:
    """The command line: a refusal (:class:`RunFileError`, an existing output without
    ``--overwrite``, a missing checkpoint) prints ``error: <message>`` and exits with 2."""
    args = parse(argv)
    try:
        main(args)
    except (RunFileError, FileExistsError, FileNotFoundError) as exc:
        print(f"python -m {MODULE}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
