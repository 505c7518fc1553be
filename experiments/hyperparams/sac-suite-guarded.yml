# Gated and guarded residual SAC on scenario distributions (rl-zoo3 format; experiments.train
# reads it): the residual SAC recipe of sac.yml on `suite-train` (a mixture that draws, per
# episode, paper-abrupt or one of the generalisation suite's training families, in place of
# sac.yml's two-scenario mix) with ppo-suite-guarded.yml's gate and reaching guard: no
# residual authority while the expert's |sigma| <= 3 eps, full authority from 10 eps, and never
# a residual that pushes sigma away from 0.

QuadSMC-Residual-v0:
  env_wrapper:
    # the tracking reward is negative: without a bonus and a penalty SAC learns to crash
    - quadsmc_gym.wrappers.SurvivalBonus:
        alive_bonus: 0.1
        termination_penalty: 10.0
  env_kwargs:
    scenario: suite-train
    residual_gate: [3.0, 10.0]
    residual_guard: true
    # a 0.2 |a_R|^2 penalty gives the critics a bowl around the expert's action
    residual_weight: 0.2
    # half PPO's authority: with 0.2 one seed of five drifted to a saturated residual and crashed
    residual_scale: 0.1
  n_envs: 1
  n_timesteps: !!float 4e4
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-5
  buffer_size: 200000
  batch_size: 256
  learning_starts: 0
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  # the reward is ~ -0.02 per step: an initial entropy coefficient of 0.01 would dominate it
  ent_coef: 'auto_0.0001'
  policy_kwargs: "dict(net_arch=[64, 64])"
  callback:
    # zero mu, constant log-std: the policy starts at the expert with small noise
    - experiments._training.callbacks.ResidualInit:
        log_std: -1.5
    # expert transitions (every other one with a N(0, 0.3^2) residual) before learning
    - experiments._training.callbacks.ExpertWarmStart:
        steps: 10000
        noise: 0.3
    # critic burn-in on the expert's data before the first actor update
    - experiments._training.callbacks.ActorDelay:
        steps: 5000

eval_env_wrapper:
  # the learning curve on the training env's scenario (the suite-train mixture)
  QuadSMC-Residual-v0:
    - quadsmc_gym.wrappers.SurvivalBonus:
        alive_bonus: 0.1
        termination_penalty: 10.0
