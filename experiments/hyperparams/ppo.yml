# PPO hyperparameters in rl-zoo3's format (keyed by env id); read by experiments/train.py.
# Project extension keys (not in rl-zoo3), popped before the model is built:
#   residual_init: zero the last layer of the actor mean (the policy starts at the expert).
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
  # pure RL.  The tracking reward -sum E^2 grows without bound as the vehicle drifts (about
  # -260 per step just before the position limit), so with the survival bonus alone (+1 per
  # step) crashing fast still paid: the first 300k-step runs learned to terminate after ~0.6 s.
  # The error cost is therefore clipped at -1 per step (ClipReward, applied first) before the
  # bonus: every alive step is worth >= 0 and termination costs 100.
  env_wrapper:
    - gymnasium.wrappers:ClipReward:
        min_reward: -1.0
    - quadsmc_gym.wrappers:SurvivalBonus:
        alive_bonus: 1.0
        termination_penalty: 100.0
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.99}"
  n_steps: 1024
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
  residual_init: false
