# The sac.yml blocks before the rl-zoo3 callback format (tests/test_training.py checks that both
# resolve to the same settings).
QuadSMC-Residual-v0:
  env_wrapper:
  - quadsmc_gym.wrappers:ScenarioMix:
      scenarios:
      - paper-nominal
      - paper-abrupt
  - quadsmc_gym.wrappers:SurvivalBonus:
      alive_bonus: 0.1
      termination_penalty: 10.0
  eval_env_wrapper:
  - quadsmc_gym.wrappers:SurvivalBonus:
      alive_bonus: 0.1
      termination_penalty: 10.0
  env_kwargs:
    residual_weight: 0.2
    residual_scale: 0.1
  n_envs: 1
  n_timesteps: 40000.0
  policy: MlpPolicy
  normalize: false
  learning_rate: 3.0e-05
  buffer_size: 200000
  batch_size: 256
  learning_starts: 0
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto_0.0001
  policy_kwargs: dict(net_arch=[64, 64])
  residual_init: true
  residual_log_std: -1.5
  actor_delay: 5000
  warmstart_steps: 10000
  warmstart_noise: 0.3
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
  n_timesteps: 500000.0
  policy: MlpPolicy
  normalize: false
  learning_rate: 0.0003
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
  actor_average:
    start: 300000
    decay: null
