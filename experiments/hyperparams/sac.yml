# SAC hyperparameters in rl-zoo3's format (keyed by env id); read by experiments/train.py.
# Project extension keys (not in rl-zoo3), popped before the model is built:
#   residual_init: zero the actor's mean layer and set its log-std layer to a constant
#                  (residual_log_std) so the policy starts at the expert with small noise;
#   actor_delay: env steps with the actor frozen (critic burn-in on the expert's data);
#   warmstart_steps: env steps of expert (zero-residual) transitions put in the replay
#                  buffer before learning (counted separately from n_timesteps).

QuadSMC-Residual-v0:
  env_wrapper: null
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 200000
  batch_size: 256
  learning_starts: 0
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  # the tracking reward is ~ -0.02 per step: an initial entropy coefficient of 0.01 would
  # make the entropy bonus dominate it and push the residual to maximal noise
  ent_coef: 'auto_0.0001'
  policy_kwargs: "dict(net_arch=[64, 64])"
  residual_init: true
  actor_delay: 5000
  residual_log_std: -2.0
  warmstart_steps: 10000

QuadSMC-v0:
  env_wrapper:
    - quadsmc_gym.wrappers:SurvivalBonus:
        alive_bonus: 1.0
        termination_penalty: 100.0
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 200000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[64, 64])"
  residual_init: false
  warmstart_steps: 0
