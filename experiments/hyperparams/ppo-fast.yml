# Fast residual PPO (rl-zoo3 format; experiments.train and experiments.time_to_target read it):
# the residual recipe of ppo.yml re-batched for the native residual vector env on 2 cores.
# 64 envs x 64 steps per update (an update every few hundred ms), large minibatches, 5 epochs.
# The envs start staggered along the episode (vec_env section below): 64 copies of the
# deterministic paper-abrupt episode would otherwise fly it in lockstep.

QuadSMC-Residual-v0:
  env_wrapper: null
  n_envs: 64
  n_timesteps: !!float 7e5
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
  QuadSMC-Residual-v0: {type: native, stagger_starts: true}
