# Pure SAC, annealing stage (session 5): continue each 500k-step run of sac.yml's QuadSMC-v0
# block (error_scale 0.5; the parent, `--trained-agent results/models/sac-pure-s<seed>`) for
# 100k more env steps with the learning rate falling linearly from 1e-4 to 0 (rl-zoo3's
# lin_<x>), so that the final policy is not one large gradient step away from the last ones.
# Everything else is the first stage's block (the buffer starts empty and fills for
# learning_starts steps before the first update).  Run with
#   python -m experiments.train --algo sac --no-residual --seed S \
#       --hyperparams experiments/hyperparams/sac-anneal.yml \
#       --trained-agent results/models/sac-pure-sS
# (published to results/models/sac-pure-sS, replacing the parent; the parent's command,
# commit, steps and wall time are in config.json "trained_agent").
#
# Why: after the first stage (session 5) 3 of 5 seeds fly paper-nominal; s3 flew 20 s at its
# last EvalCallback evaluation and its final model (one gradient step later) fails at 19.6 s,
# s4 fails at 11.5 s after flying 20 s at 9 evaluations in a row (320k-480k).
# Result: see docs/training.md.
QuadSMC-v0:
  env_kwargs:
    scenario: paper-nominal
  env_wrapper:
  - quadsmc_gym.wrappers:ReferenceStateInit:
      default_probability: 0.2
  - quadsmc_gym.wrappers:EarlyTermination:
      position_error: 1.0
      angular_rate: 1.5
  - quadsmc_gym.wrappers:TrackingReward:
      error_scale: 0.5
      rate_weight: 0.05
      floor: -1.0
      termination_penalty: 50.0
  eval_env_wrapper:
  - quadsmc_gym.wrappers:TrackingReward:
      error_scale: 0.5
      rate_weight: 0.05
      floor: -1.0
      termination_penalty: 50.0
  n_envs: 4
  n_timesteps: 100000
  policy: MlpPolicy
  normalize: false
  learning_rate: lin_1e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: dict(net_arch=[256, 256])
  residual_init: false
  warmstart_steps: 0
