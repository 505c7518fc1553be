# The ppo.yml blocks before the rl-zoo3 callback format (tests/test_training.py checks that both
# resolve to the same settings).
QuadSMC-Residual-v0:
  env_wrapper: null
  n_envs: 8
  n_timesteps: 700000.0
  policy: MlpPolicy
  normalize: '{''norm_obs'': True, ''norm_reward'': True, ''gamma'': 0.99}'
  n_steps: 1024
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0001
  clip_range: 0.1
  target_kl: 0.02
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: dict(log_std_init=-2.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64,
    64], vf=[64, 64]))
  residual_init: true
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
  eval_env_wrapper:
  - quadsmc_gym.wrappers:TrackingReward:
      error_scale: 1.0
      rate_weight: 0.05
      floor: -1.0
      termination_penalty: 50.0
  n_envs: 8
  n_timesteps: 2500000.0
  policy: MlpPolicy
  normalize: '{''norm_obs'': True, ''norm_reward'': True, ''gamma'': 0.995}'
  n_steps: 1024
  batch_size: 1024
  n_epochs: 5
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: dict(log_std_init=-2.5, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[128,
    128], vf=[128, 128]))
  residual_init: false
