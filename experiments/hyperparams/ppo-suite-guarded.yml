# Gated and guarded residual PPO on scenario distributions (rl-zoo3 format; experiments.train
# reads it): the gated recipe (ppo-suite-gated.yml) with the reaching guard (residual_guard,
# quadsmc_gym.wrappers): on an axis where the residual has the sign of the expert's sliding
# variable (it would push sigma away from 0) it is dropped, so the residual can strengthen the
# expert's reaching action but never oppose it: outside the band it can only speed sigma's
# return to where the expert's barrier gain holds it.  The rest is the gated recipe: the fast recipe
# (ppo-fast.yml) on `suite-train`, a mixture that draws, per episode, paper-abrupt or one of the
# generalisation suite's training families; no residual authority while |sigma| <= 3 eps, full
# authority from |sigma| >= 10 eps.

QuadSMC-Residual-v0:
  env_wrapper: null
  env_kwargs:
    scenario: suite-train
    residual_gate: [3.0, 10.0]
    residual_guard: true
  n_envs: 64
  n_timesteps: !!float 5e6
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.99}"
  n_steps: 64
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.1
  target_kl: 0.02
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-2.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
  callback:
    - experiments._training.callbacks.ResidualInit

# experiments.train's vectorisation of the training envs (rl-zoo3 ignores this section)
vec_env:
  QuadSMC-Residual-v0: {type: native, stagger_starts: false}
