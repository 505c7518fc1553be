# SAC hyperparameters in rl-zoo3's format (keyed by env id); read by experiments.train and by
#   python -m rl_zoo3.train --algo sac --env <id> --gym-packages quadsmc_gym \
#       --conf-file experiments/hyperparams/sac.yml
# The recipes are callbacks (experiments._training.callbacks); the top-level eval_env_wrapper
# section (ignored by rl-zoo3) sets experiments.train's evaluation env wrappers.

QuadSMC-Residual-v0:
  env_wrapper:
    # half the episodes on each scenario: trained on paper-abrupt alone it lost on paper-nominal
    - quadsmc_gym.wrappers.ScenarioMix:
        scenarios: [paper-nominal, paper-abrupt]
    # the tracking reward is negative: without a bonus and a penalty SAC learns to crash
    - quadsmc_gym.wrappers.SurvivalBonus:
        alive_bonus: 0.1
        termination_penalty: 10.0
  env_kwargs:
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

QuadSMC-v0:
  # the pure PPO recipe, trained on paper-nominal
  env_kwargs:
    scenario: paper-nominal
  env_wrapper:
    - quadsmc_gym.wrappers.ReferenceStateInit:
        default_probability: 0.2
    - quadsmc_gym.wrappers.EarlyTermination:
        position_error: 1.0
        angular_rate: 1.5
    # error_scale 0.5 (4x PPO's error penalty) flew 20 s at most evaluations; 1.0 rarely did
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 0.5
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
    # rl-zoo3's Monitor is innermost; this one records the episodes EarlyTermination ends
    - stable_baselines3.common.monitor.Monitor
  # 4 envs, one gradient step per 4 env steps (train_freq counts vector steps)
  n_envs: 4
  # fixed before training (what fits five seeds on two cores), not tuned
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  normalize: false
  # constant: rl-zoo3's lin_7.3e-4 learned slower
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  # SB3's target entropy -dim(A); -12 learned no better
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[256, 256])"
  callback:
    # publish the uniform average (SWA) of the last 40 %: the raw last policy is a draw, it is not
    - experiments._training.callbacks.ActorAverage:
        start: 300000
        decay: null

# experiments.train's EvalCallback env, per env id (default: the block's env_wrapper)
eval_env_wrapper:
  # the learning curve stays on the training env's own scenario (paper-abrupt)
  QuadSMC-Residual-v0:
    - quadsmc_gym.wrappers.SurvivalBonus:
        alive_bonus: 0.1
        termination_penalty: 10.0
  # the learning curve is measured on the plain env from the scenario's start
  QuadSMC-v0:
    - quadsmc_gym.wrappers.TrackingReward:
        error_scale: 0.5
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
