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
  # -260 per step just before the position limit), so with a survival bonus alone (+1 per
  # step, the first configuration) crashing fast still paid: those 300k-step runs learned to
  # terminate after ~0.6 s.  The error cost is therefore clipped at -10 per step (ClipReward,
  # applied first), then the bonus makes every alive step worth >= 0 and termination costly.
  # The vehicle is very stiff (one action unit is ~50 rad/s^2 on an attitude axis, ~10 m/s^2
  # on a position axis; the expert's mean |a| is ~0.1), so the initial action noise is small.
  # Tuned briefly on seed 0 (runs/logs/tune-ppo-pure-*.log, 500-800k steps each): clip -1 /
  # -10 / -100, log_std_init -1 / -2 / -3 / -4, gamma 0.99 / 0.995, paper-abrupt or
  # paper-nominal training; none tracked a full episode within that budget (eval episodes end
  # after 3-6 s); this setting had the longest eval episodes.  With 2.4M steps (~6 min/seed)
  # the five shipped seeds still FAIL: paper-abrupt diverges at 8-10 s, paper-nominal at
  # 0.5-5.8 s (results/eval/metrics.csv); pure PPO does not meet the acceptance yet.
  env_wrapper:
    - gymnasium.wrappers:ClipReward:
        min_reward: -10.0
    - quadsmc_gym.wrappers:SurvivalBonus:
        alive_bonus: 10.0
        termination_penalty: 1000.0
  n_envs: 8
  n_timesteps: !!float 2.4e6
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
  policy_kwargs: "dict(log_std_init=-2.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
  residual_init: false
