# NOT SHIPPED (session 4 probe; its result is below): the shipped sac-pure models are the
# 500k-step runs of sac.yml alone (since session 6 their actor averages, sac.yml's
# actor_average; the probe's parents were the raw last policies).  Kept as the input of the
# recorded probe and of a `then:` stage in a sweep (experiments/sweep.py).
#
# Pure SAC, second stage: continue each 500k-step run of sac.yml's QuadSMC-v0 block
# (the parent, `--trained-agent results/models/sac-pure-s<seed>`) for 200k more env steps with
# rl-zoo3's linear learning-rate schedule, 3e-4 falling to 0.  The parent's weights, optimiser
# states and entropy coefficient are loaded; its replay buffer is not shipped, so the buffer
# starts empty and fills for learning_starts steps (uniform random actions, as in the first
# stage) before the first update.  Everything else is the first stage's block.
#
# Why (session 4): the first stage's eval episode oscillated over its last 200k steps (each
# seed flew the whole 20 s at 3-4 of its last 12 evaluations and fell back after each), and
# a decaying learning rate from the start (lin_7.3e-4) learned slower.  Run with
#   python -m experiments.train --algo sac --no-residual --seed S \
#       --hyperparams experiments/hyperparams/sac-continue.yml \
#       --trained-agent results/models/sac-pure-sS
# (the result is published to results/models/sac-pure-sS, replacing the parent; the
# parent's command, commit, steps and wall time are in config.json "trained_agent").
#
# Result (seeds 0-2 to 700k steps in all, /work/probe-cont, not kept; s3/s4 stopped at 40k and
# 20k): the decaying rate did not settle the policy.  Eval episodes over the 200k steps:
#   s0 5.0 7.7 3.1 11.8 10.5 10.6 19.6 9.1 20.0 12.8 s
#   s1 11.4 13.1 9.5 9.3 19.4 8.3 9.3 19.4 15.8 7.1 s
#   s2 5.0 4.1 8.6 7.6 10.0 17.1 13.1 3.8 4.1 4.9 s
# so at learning rates of 0.6e-4 and below the flown time still swings by 10 s between
# evaluations 20k steps apart: the policies sit on the edge of stability (tracking errors of
# 0.1-0.4 on every axis, slow divergence of one attitude over ~3 s before the tilt limit), not
# on a noisy optimisation.  None of the three final policies flies 20 s (parents: 9.2, 17.2,
# 5.7 s at their last evaluation).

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
        error_scale: 1.0
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
  # the learning curve is measured on the plain env from the scenario's start
  eval_env_wrapper:
    - quadsmc_gym.wrappers:TrackingReward:
        error_scale: 1.0
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
  n_envs: 4
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: lin_3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[256, 256])"
  residual_init: false
  warmstart_steps: 0
