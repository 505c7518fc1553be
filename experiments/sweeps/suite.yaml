# The distribution-trained generation of learned rows, all on the suite-train mixture: residual
# PPO plain (experiments/hyperparams/ppo-suite.yml; shipped in results/models/ as
# ppo-suite-resid-s0..s4), gated by the expert's sliding variable
# (experiments/hyperparams/ppo-suite-gated.yml; ppo-suite-gated-resid-s0..s4), and gated and
# guarded (experiments/hyperparams/ppo-suite-guarded.yml; ppo-suite-guarded-resid-s0..s4): the
# residual never pushes sigma away from 0; residual SAC gated and guarded
# (experiments/hyperparams/sac-suite-guarded.yml; sac-suite-guarded-resid-s0..s4); pure PPO
# (experiments/hyperparams/ppo-suite-pure.yml; ppo-suite-pure-s0..s4); pure SAC
# (experiments/hyperparams/sac-suite-pure.yml; sac-suite-pure-s0..s4); a pure policy fitted by
# DAgger to the PID, with no RL step (experiments/hyperparams/ppo-suite-dagger.yml;
# dagger-suite-pure-s0..s4).  Each is evaluated as
# experiments.evaluate evaluates the shipped models.
# The generalisation table scores them on the held-out families (python -m experiments.generalise).
#
#   python -m experiments.sweep experiments/sweeps/suite.yaml      # -> runs/sweeps/suite
#
# Cost per seed (one torch thread, two trainings on the 2 cores): residual PPO 3-5 min (2 M
# env steps, 64 native vector envs; the guarded recipe's 5 M about 11 min, 20 min beside two
# other jobs), residual SAC about 8 min (40 k steps and 10 k expert warm-start steps, one env),
# pure PPO about 13-16 min (2.5 M steps, 8 envs), pure SAC about 35 min (500 k steps, 4 envs),
# the DAgger policy about 18 min (8 rounds of 128 episodes).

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
  # python -m experiments.train --algo ppo --no-residual --seed S
  #     --hyperparams experiments/hyperparams/ppo-suite-pure.yml --eval-freq 100000
  #     --checkpoint-freq 500000 --run-name ppo-suite-pure-sS
  - algo: ppo
    residual: false
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/ppo-suite-pure.yml
    timesteps: 0
    checkpoint_freq: 500000
    eval_freq: 100000
  # python -m experiments.train --algo sac --residual --seed S
  #     --hyperparams experiments/hyperparams/sac-suite-guarded.yml --eval-freq 10000
  #     --checkpoint-freq 20000 --run-name sac-suite-guarded-resid-sS
  - algo: sac
    residual: true
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/sac-suite-guarded.yml
    timesteps: 0
    checkpoint_freq: 20000
    eval_freq: 10000
  # python -m experiments.train --algo sac --no-residual --seed S
  #     --hyperparams experiments/hyperparams/sac-suite-pure.yml --eval-freq 20000
  #     --checkpoint-freq 50000 --run-name sac-suite-pure-sS
  - algo: sac
    residual: false
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/sac-suite-pure.yml
    timesteps: 0
    checkpoint_freq: 50000
    eval_freq: 20000
  # python -m experiments.train --algo ppo --no-residual --seed S
  #     --hyperparams experiments/hyperparams/ppo-suite-dagger.yml --run-name dagger-suite-pure-sS
  - algo: ppo
    residual: false
    seed: [0, 1, 2, 3, 4]
    hyperparams: experiments/hyperparams/ppo-suite-dagger.yml
    timesteps: 0
    checkpoint_freq: 50000
    eval_freq: 20000
