# Pure PPO on scenario distributions (rl-zoo3 format; experiments.train reads it): the pure
# recipe of ppo.yml (reference state initialisation, early termination, the bounded tracking
# reward) on `suite-train`, a mixture that draws, per episode, paper-abrupt or one of the
# generalisation suite's training families.  ReferenceStateInit starts on the reference of the
# component the reset draws; EarlyTermination's position limit is 2 m (ppo.yml: 1 m) so that
# the initial-error family's starts (up to 1.5 m off) are trained on instead of ended at once.

QuadSMC-v0:
  env_kwargs:
    scenario: suite-train
  env_wrapper:
    - quadsmc_gym.wrappers.ReferenceStateInit:
        default_probability: 0.2
    - quadsmc_gym.wrappers.EarlyTermination:
        position_error: 2.0
        angular_rate: 1.5
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 1.0
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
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

eval_env_wrapper:
  QuadSMC-v0:
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 1.0
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
