# PPO hyperparameters in rl-zoo3's format (keyed by env id); read by experiments/train.py.
# Project extension keys (not in rl-zoo3), popped before the model is built:
#   residual_init: zero the last layer of the actor mean (the policy starts at the expert);
#   env_kwargs: gym.make keyword arguments (the command line's --env-kwargs override them);
#   eval_env_wrapper: the env_wrapper list of the EvalCallback env (default: env_wrapper).
# `normalize` follows rl-zoo3: true/false or a string dict of VecNormalize kwargs.

QuadSMC-Residual-v0:
  env_wrapper: null
  n_envs: 8
  n_timesteps: !!float 7e5
  policy: 'MlpPolicy'
  # obs normalised: the 57 entries range from ~1e-3 (sigma inside the barrier band) to ~1
  # (reference acceleration, expert action); reward normalised: the tracking reward is
  # ~ -0.02 per step, so unnormalised value targets are tiny.  The zero-initialised mean
  # makes the initial policy independent of the normalisation (it outputs 0 for any input).
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.99}"
  # tuned on seed 0 (runs/logs/tune-ppo-resid-*.log): lr 3e-4, n_steps 512, clip 0.2 learned
  # fast but unstably (eval reward -30 at 260k, then -1190 at 420k); this setting improves
  # monotonically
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
  residual_init: true

QuadSMC-v0:
  # pure RL (docs/training.md section 2).  Session 1 (plain resets, -sum E^2 clipped at -10 plus
  # a survival bonus, 2.4M steps, ~6 min/seed): every seed failed every episode, paper-nominal
  # at 0.5-5.8 s.  Session 2 probes on seed 0 (/tmp, eval = plain env from the scenario start):
  #   exp(-(E/0.5)^2) reward, +-0.2 or +-1 action scale, 0.7-0.8M steps: episodes 2-5 s;
  #   exp(-|E|/0.3), gSDE: 0.6M steps, 4.3 s;  same on the `reference` preset: yaw spins freely;
  #   TrackingReward + EarlyTermination (1 m, 1.5 rad/s), gamma 0.995: 1.1M steps, 2.4 s;
  #   + ReferenceStateInit: 20 s (no failure) from 1.64M steps on, RMSE pos 0.069 / att 0.11.
  # Trained on paper-nominal: the same recipe trained on paper-abrupt tracked paper-abrupt at
  # 2.1M steps but failed paper-nominal (its z(0) = 0.1 start is never seen there), while the
  # nominal-trained policy tracked paper-nominal, paper-abrupt and heldout-random-sinusoid.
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
  residual_init: false
