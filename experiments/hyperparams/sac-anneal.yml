# NOT SHIPPED (session 5 probe; its result is below): the shipped sac-pure models are the
# 500k-step runs of sac.yml alone (since session 6 their actor averages, sac.yml's
# actor_average; the probe's parents were the raw last policies).  Kept as the input of the
# recorded probe and as a `then:` stage for a sweep (experiments/sweep.py).
#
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
# Result (seeds 2-4, run folders not kept; s0/s1 stopped at 60k): worse, not better.
# The fresh buffer (5k uniform-random steps, then a small buffer) knocks the policies back
# first: eval episodes over the 100k steps
#   s2 5.7 16.5 13.2 20.0 20.0 s   final model: flies paper-nominal (RMSE(6) 0.155, was 0.257)
#   s3 11.8 4.7 8.0 14.4 13.1 s    final model: fails paper-nominal at 13.1 s (was 19.6 s)
#   s4 3.3 10.0 9.0 11.2 11.6 s    final model: fails paper-nominal at 11.6 s (was 11.5 s)
# and s3 now also fails paper-abrupt (13.8 s).  Like session 4's sac-continue.yml: continuing
# from a fresh buffer does not settle these policies.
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
