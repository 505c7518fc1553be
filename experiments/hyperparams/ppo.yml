# PPO hyperparameters in rl-zoo3's format (keyed by env id); read by experiments.train and by
#   python -m rl_zoo3.train --algo ppo --env <id> --gym-packages quadsmc_gym \
#       --conf-file experiments/hyperparams/ppo.yml
# The recipes are callbacks (experiments._training.callbacks); the top-level eval_env_wrapper
# section (ignored by rl-zoo3) sets experiments.train's evaluation env wrappers.
# `normalize` follows rl-zoo3: true/false or a string dict of VecNormalize kwargs.

QuadSMC-Residual-v0:
  env_wrapper: null
  n_envs: 8
  n_timesteps: !!float 7e5
  policy: 'MlpPolicy'
  # observations span ~1e-3 to ~1 and the reward is ~ -0.02 per step: both normalised
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.99}"
  # lr 3e-4 / n_steps 512 / clip 0.2 learned fast but unstably; this setting improves monotonically
  n_steps: 1024
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  clip_range: 0.1
  target_kl: 0.02
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-2.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
  callback:
    # zero action_net: the policy starts at the expert, whatever the normalisation
    - experiments._training.callbacks.ResidualInit

QuadSMC-v0:
  # trained on paper-nominal: a paper-abrupt-trained policy never sees z(0) = 0.1 and fails there
  env_kwargs:
    scenario: paper-nominal
  env_wrapper:
    # random reference-state starts, early termination and a bounded reward: the recipe that flies
    - quadsmc_gym.wrappers.ReferenceStateInit:
        default_probability: 0.2
    - quadsmc_gym.wrappers.EarlyTermination:
        position_error: 1.0
        angular_rate: 1.5
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 1.0
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
    # rl-zoo3's Monitor is innermost; this one records the episodes EarlyTermination ends
    - stable_baselines3.common.monitor.Monitor
  n_envs: 8
  n_timesteps: !!float 2.5e6
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.995}"
  n_steps: 1024
  batch_size: 1024
  n_epochs: 5
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-2.5, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[128, 128], vf=[128, 128]))"

# experiments.train's EvalCallback env, per env id (default: the block's env_wrapper)
eval_env_wrapper:
  # the learning curve is measured on the plain env from the scenario's start
  QuadSMC-v0:
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 1.0
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
