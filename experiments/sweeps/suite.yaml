# The distribution-trained generation of learned rows: residual PPO on the suite-train mixture,
# plain (experiments/hyperparams/ppo-suite.yml; shipped in results/models/ as
# ppo-suite-resid-s0..s4), gated by the expert's sliding variable
# (experiments/hyperparams/ppo-suite-gated.yml; ppo-suite-gated-resid-s0..s4), and gated and
# guarded (experiments/hyperparams/ppo-suite-guarded.yml; ppo-suite-guarded-resid-s0..s4): the
# residual never pushes sigma away from 0.  Each is evaluated as
# experiments.evaluate evaluates the shipped models.
# The generalisation table scores them on the held-out families (python -m experiments.generalise).
#
#   python -m experiments.sweep experiments/sweeps/suite.yaml      # -> runs/sweeps/suite
#
# Cost: about 3 min of training per seed (2 M env steps, 64 native vector envs, one torch
# thread; 157-305 s a seed with two to three other processes on the 2 cores).

name: suite
out: runs/sweeps/suite

evaluate:
  scenarios: [paper-abrupt, paper-nominal, heldout-random-sinusoid, heldout-random-step,
              circle-abrupt]
  episodes: 5
  first_seed: 100

resources:
  num_cpus: 1
  max_retries: 1

grid:
  # python -m experiments.train --seed S --hyperparams experiments/hyperparams/ppo-suite.yml
  #     --eval-freq 100000 --checkpoint-freq 500000 --run-name ppo-suite-resid-sS
  - algo: ppo
    residual: true
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/ppo-suite.yml
    timesteps: 0
    checkpoint_freq: 500000
    eval_freq: 100000
  # python -m experiments.train --seed S --hyperparams experiments/hyperparams/ppo-suite-gated.yml
  #     --eval-freq 100000 --checkpoint-freq 500000 --run-name ppo-suite-gated-resid-sS
  - algo: ppo
    residual: true
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/ppo-suite-gated.yml
    timesteps: 0
    checkpoint_freq: 500000
    eval_freq: 100000
  # python -m experiments.train --seed S --hyperparams experiments/hyperparams/ppo-suite-guarded.yml
  #     --eval-freq 100000 --checkpoint-freq 500000 --run-name ppo-suite-guarded-resid-sS
  - algo: ppo
    residual: true
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/ppo-suite-guarded.yml
    timesteps: 0
    checkpoint_freq: 500000
    eval_freq: 100000
