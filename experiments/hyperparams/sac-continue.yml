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
