"""Section ``training``: training wall time of the fast residual PPO recipe to the tracking
targets."""

from __future__ import annotations

import math

from .common import BenchArgs, Row

TARGETS = (0.050, 0.041)
"""RMSE targets (all six axes, ``paper-abrupt``): the expert's 0.0578 and the shipped residual
PPO's 0.0407, rounded."""


def bench_training(args: BenchArgs) -> list[Row]:
    """Training wall time of a residual PPO recipe (``training_recipe``, default
    ``experiments/hyperparams/ppo-fast.yml``: the native residual vector env) to RMSE 0.050 and
    0.041 over all six axes on ``paper-abrupt`` (the expert: 0.0578): one seed (``seed``),
    ``training_budget_s`` seconds of training, the deterministic policy evaluated every
    ``training_eval_s`` seconds of training time with the clock stopped
    (:func:`experiments._training.timed.train_run`, what ``python -m experiments.time_to_target``
    runs for five seeds and both recipes; its ``results/time_to_target.md`` has the
    distribution).  A target not reached within the budget is reported as the budget with
    "not reached".  The second row's ratio is against the first; the RMSE rows' against the
    expert's (the policy at 0 s)."""
    from .._training.timed import time_to, train_run

    rows = train_run(args.training_recipe, args.seed, args.training_budget_s,
                     args.training_eval_s, 1)
    last = rows[-1]
    steps = last["steps"]
    out = []
    for k, target in enumerate(TARGETS):
        t = time_to(rows, target)
        reached = math.isfinite(t)
        value = t if reached else args.training_budget_s
        note = (f"seed {args.seed}; evaluated every {args.training_eval_s:g} s; "
                f"{'reached' if reached else 'NOT reached within the budget'}")
        if k == len(TARGETS) - 1:
            failed = last["failed"] or last.get("nominal_failed", False)
            note += (f"; after {args.training_budget_s:g} s: RMSE {last['rmse']:.4f}, {steps} env "
                     f"steps, paper-nominal {last.get('nominal_rmse', math.nan):.4f}, "
                     f"{'a failure' if failed else 'no failure'}; target 0.041 within 60 s: "
                     f"{'met' if reached and t <= 60.0 else 'NOT met'}")
        out.append(Row("training", f"{args.training_recipe}: training wall time to RMSE {target:g}",
                       value, value, value, "s", reference=k == 0,
                       vs="" if k == 0 else
                       f"{args.training_recipe}: training wall time to RMSE {TARGETS[0]:g}",
                       note=note))
    expert_case = "RMSE (all 6, paper-abrupt) at 0 s: the expert (zero residual)"
    out.append(Row("training", expert_case, rows[0]["rmse"], rows[0]["rmse"], rows[0]["rmse"],
                   "RMSE", vs=expert_case, note="the residual starts at zero"))
    out.append(Row("training", f"RMSE (all 6, paper-abrupt) after {args.training_budget_s:g} s",
                   last["rmse"], last["rmse"], last["rmse"], "RMSE", vs=expert_case,
                   note=f"{steps} env steps"))
    return out
