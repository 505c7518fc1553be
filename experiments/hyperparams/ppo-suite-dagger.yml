# Pure policy by imitation on scenario distributions (rl-zoo3 format; experiments.train reads it):
# an MLP actor in a PPO policy, fitted by DAgger to the PID baseline flying `suite-train` (the
# mixture of paper-abrupt and the generalisation suite's training families), with no
# reinforcement-learning step (n_timesteps 0).  The teacher is the PID because its only state,
# the error integral, is in the observation: along the learner's own flights its action is a
# function of what the policy sees, so DAgger's labels are consistent.  The barrier-adaptive
# NTSMC's gain and the fixed-gain NTSMC's sliding integral are not observed (docs/training.md).
# First round: the teacher flies all 128 rows; rounds 2-8: the policy fitted so far flies them,
# and after every round the actor is fitted again (3 epochs) on all the data so far.

QuadSMC-v0:
  env_kwargs:
    scenario: suite-train
  n_envs: 1
  n_timesteps: 0
  policy: 'MlpPolicy'
  normalize: false
  policy_kwargs: "dict(log_std_init=-3.0, activation_fn=nn.Tanh, net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  callback:
    - experiments._training.callbacks.ExpertImitation:
        expert: pid
        rounds: 8
        envs: 128
        noise: [0.0]
        learner: 1.0
        epochs: 3
        batch_size: 1024
        learning_rate: 0.001
