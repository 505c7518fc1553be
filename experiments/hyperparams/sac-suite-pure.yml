# Pure SAC on scenario distributions (rl-zoo3 format; experiments.train reads it): the pure SAC
# recipe of sac.yml (reference state initialisation, early termination, the bounded tracking
# reward at error scale 0.5, the uniform actor average over the last 40 %) on `suite-train`, a
# mixture that draws, per episode, paper-abrupt or one of the generalisation suite's training
# families.  ReferenceStateInit starts on the reference of the component the reset draws;
# EarlyTermination's position limit is 2 m (sac.yml: 1 m) so that the initial-error family's
# starts (up to 1.5 m off) are trained on instead of ended at once (as ppo-suite-pure.yml).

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
        error_scale: 0.5
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
    - stable_baselines3.common.monitor.Monitor
  # 4 envs, one gradient step per 4 env steps (train_freq counts vector steps)
  n_envs: 4
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[256, 256])"
  callback:
    - experiments._training.callbacks.ActorAverage:
        start: 300000
        decay: null

eval_env_wrapper:
  # the learning curve on the training env's scenario (the suite-train mixture) from its start
  QuadSMC-v0:
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 0.5
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
