# The fast residual PPO recipe (rl-zoo3 format, read by experiments/train.py and
# experiments/time_to_target.py): the shipped residual recipe of ppo.yml re-batched for the
# native residual vector env on a 2-core machine.  Many envs with short rollouts (64 x 64 =
# 4096 transitions per update instead of 8 x 1024 = 8192) so that an update comes every few
# hundred milliseconds; the envs are staggered along the episode (stagger_starts: env i starts
# at step i * 2000 / 64 on the reference), because 64 envs of the deterministic paper-abrupt
# episode would otherwise fly it in lockstep and every rollout would see the same 64 steps;
# large minibatches (few optimizer calls per sample) and fewer epochs.
# Project extension keys: see ppo.yml; vec_env (native | dummy) and stagger_starts
# (experiments.train.make_venv).

QuadSMC-Residual-v0:
  env_wrapper: null
  vec_env: native
  stagger_starts: true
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
  residual_init: true
