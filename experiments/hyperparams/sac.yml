# SAC hyperparameters in rl-zoo3's format (keyed by env id); read by experiments/train.py.
# Project extension keys (not in rl-zoo3), popped before the model is built:
#   residual_init: zero the actor's mean layer and set its log-std layer to a constant
#                  (residual_log_std) so the policy starts at the expert with small noise;
#   actor_delay: env steps with the actor frozen (critic burn-in on the expert's data);
#   warmstart_noise: std of the Gaussian residual on every other warm-start step (0: expert only);
#   env_kwargs: gym.make keyword arguments (the command line's --env-kwargs override them);
#   eval_env_wrapper: the env_wrapper list of the EvalCallback env (default: env_wrapper);
#   warmstart_steps: env steps of expert (zero-residual) transitions put in the replay
#                  buffer before learning (counted separately from n_timesteps).
#   actor_average: {start: <env steps>, decay: <float or null>}: average the actor's weights
#                  at every vector step from `start` on (decay null: uniform mean, SWA; else an
#                  EMA) and publish the average as the final policy (the raw last policy stays
#                  in the run folder as final_model_raw.zip); saved with every checkpoint.

QuadSMC-Residual-v0:
  # Tuned briefly on seed 0 (runs/logs/tune-sac-resid-*.log).  Without a termination penalty
  # SAC learns to crash: the tracking reward is negative, so a terminal state (value 0) is
  # worth more than flying on (value ~ -2), and the actor found it within 20k steps.  The
  # survival bonus makes every alive step positive and termination costly.  Even so, with a
  # residual penalty of 1e-3 or 0.02 |a_R|^2 the actor drifted to a saturated residual and
  # crashed the vehicle within 5k actor updates (lr 1e-4 and 3e-5 alike): the critics'
  # action-gradient around the expert is extrapolation, and Adam follows its sign.  A penalty
  # of 0.2 |a_R|^2 (vs 1e-3 for PPO, whose clipped on-policy updates need none) gives the
  # critics a bowl around the expert's action they learn from the immediate reward; with it
  # the residual improved the expert within 15k steps on seed 0.  A noisy warm start and a
  # 5k-step critic burn-in (actor frozen) keep the first actor updates informed.
  # Session 2: with lambda = residual_scale = 0.2 (PPO's) seed 2 of 5 still drifted to a
  # saturated residual and crashed after 25k steps (sac-resid 0.107 +- 0.14 vs the expert's
  # 0.058).  SAC's squashed policy reaches the box edge easily, so its residual gets half
  # PPO's authority: lambda = 0.1 (5 rad/s^2 per attitude axis, 1 m/s^2 per position axis at
  # hover); seed 2 then flew every eval episode and ended at RMSE(all 6) 0.039
  # (/tmp probe, same recipe otherwise).  Trained on paper-abrupt alone, seeds 0-2 beat the
  # expert there (RMSE all 6: 0.042 / 0.040 / 0.039 vs 0.058) but were slightly worse on
  # paper-nominal (0.053 / 0.054 / 0.060 vs 0.0527): its z(0) and disturbance are never seen.
  # ScenarioMix trains on both (half the episodes each; same plant and reference).
  env_wrapper:
    - quadsmc_gym.wrappers:ScenarioMix:
        scenarios: [paper-nominal, paper-abrupt]
    - quadsmc_gym.wrappers:SurvivalBonus:
        alive_bonus: 0.1
        termination_penalty: 10.0
  # the learning curve stays on the training env's own scenario (paper-abrupt)
  eval_env_wrapper:
    - quadsmc_gym.wrappers:SurvivalBonus:
        alive_bonus: 0.1
        termination_penalty: 10.0
  env_kwargs:
    residual_weight: 0.2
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
  # the tracking reward is ~ -0.02 per step: an initial entropy coefficient of 0.01 would
  # make the entropy bonus dominate it and push the residual to maximal noise
  ent_coef: 'auto_0.0001'
  policy_kwargs: "dict(net_arch=[64, 64])"
  residual_init: true
  residual_log_std: -1.5
  actor_delay: 5000
  warmstart_steps: 10000
  warmstart_noise: 0.3

QuadSMC-v0:
  # pure RL: the pure PPO recipe (docs/training.md section 2): reference state initialisation,
  # early termination and the bounded TrackingReward, trained on paper-nominal.  Session 1's
  # plain recipe (survival bonus, 1 env, 20k steps) failed every episode within ~1.3 s.  A
  # session-2 probe of this recipe with 1 env reached eval episodes of 1.4 s after 30k steps
  # (one gradient step per env step, ~36 steps/s on a shared machine).  Pure PPO needed ~1.6M
  # env steps to fly 20 s, so SAC collects with 4 envs and takes one gradient step per 4 env
  # steps (SB3 train_freq counts vector steps).  Session 2 ran this block with a 200k budget:
  # seeds 0/1 flew 5.1 s / 7.0 s eval episodes at 100k steps, rising ~1 s per 20k steps, and
  # were stopped for time.  Session 3 fixed the budget before training at 500k env steps
  # (125k updates), what fits five seeds in the session on two cores; it was not tuned.
  # Result (results/eval/metrics.csv): 2 of 5 seeds fly paper-nominal (s1, s3), 3 fail at
  # 5.6-13 s; the eval episode oscillates (each seed flew 20 s at 3-4 evaluations between 280k
  # and 500k steps, then fell back).  Probe (session 3, seeds 0/1, /work/probe, not kept):
  # gamma 0.995 + normalize "{'norm_obs': True, 'norm_reward': False}" learned slower, eval
  # episodes 1.4-3.9 s up to 120k steps (this block: 2.3-9.0 s), stopped there for time.
  # Session 5 ships this block with TrackingReward error_scale 0.5 (4x the error penalty; the
  # session-4 lead below); everything else is session 3's.  Result (results/eval/metrics.csv):
  # 3 of 5 seeds fly paper-nominal (s0-s2), s3 fails at 19.6 s and s4 at 11.5 s; paper-abrupt
  # 4 of 5 (s4 fails at 15.6 s).  The eval episode flew 20 s at 40 of the 50 evaluations from
  # 320k to 500k (session 3's block: 3-4 of 25 per seed), but s3's last evaluation flew 20 s
  # and its final model, one gradient step later, does not: the final policy is still a draw.
  # A 100k-step annealing stage (sac-anneal.yml, result in its header) did not help.
  # An EMA of the actor's weights from 300k (decay 0.9989, ~900 updates; s3/s4 retrained, bit
  # for bit the same runs, probe not kept) flies paper-abrupt on both, still fails paper-nominal
  # (18.3 s, 11.3 s).  Session 6: the long uniform average (SWA, actor_average at the end of
  # this block) is the shipped policy; with it all five seeds fly.
  env_kwargs:
    scenario: paper-nominal
  env_wrapper:
    - quadsmc_gym.wrappers:ReferenceStateInit:
        default_probability: 0.2
    - quadsmc_gym.wrappers:EarlyTermination:
        position_error: 1.0
        angular_rate: 1.5
    - quadsmc_gym.wrappers:TrackingReward:
        error_scale: 0.5
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
  # the learning curve is measured on the plain env from the scenario's start
  eval_env_wrapper:
    - quadsmc_gym.wrappers:TrackingReward:
        error_scale: 0.5
        rate_weight: 0.05
        floor: -1.0
        termination_penalty: 50.0
  n_envs: 4
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  normalize: false
  # Session 4 probe (seeds 0-2, /work/probe-lin, not kept): rl-zoo3's linear schedule
  # lin_7.3e-4 (its SAC value for several PyBullet tasks) learned slower than constant 3e-4:
  # eval episodes 5.4 / 6.4 / 5.4 s at 300k steps vs 9.4 / 11.6 / 7.9 s; stopped there.
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  # Session 4 probe (seeds 0-2, /work/probe-ent, not kept): SB3's default target entropy
  # -dim(A) = -6 keeps a per-axis exploration std of ~0.09 (pre-tanh), as large as the whole
  # control signal (the expert's actions on paper-nominal: mean |a| 0.02-0.12, std 0.01-0.12
  # per axis); target_entropy -12 (std ~0.033) learned no better: eval episodes 3.8 / 7.9 /
  # 6.3 s at 340k steps (best 12.8 / 10.9 / 11.2 s) vs 9.4-16.4 s here; stopped there.
  # Session 4 probe: continuing the shipped 500k-step runs for 200k steps with lin_3e-4
  # (experiments/hyperparams/sac-continue.yml, result in its header) did not settle them: 0 of
  # 3 seeds fly at 700k, the eval episode still swings by ~10 s between evaluations.
  # Session 4 probe (/work/probe-{rew,gam,both}, not kept) from session 3's block
  # (error_scale 1.0), one change each:
  #   TrackingReward error_scale 0.5 (4x the error penalty): eval episodes
  #     3.6 4.1 3.4 4.8 8.4 5.8 4.4 10.4 11.4 10.3 10.8 20 20 20 6.2 20 9.2 20 s (20k..360k),
  #     then 20 s at every evaluation from 360k to 500k; flown evaluations track at RMSE(6 axes)
  #     0.08-0.17 vs 0.12-0.47 for this block's.  Its final model through experiments.evaluate
  #     (3 episodes each): paper-nominal, paper-abrupt, heldout-random-sinusoid all flown, RMSE
  #     0.102 / 0.116 / 0.12, psi 0.086 on paper-nominal (expert 0.088).  Seed 1: 20 s at 14
  #     of its 17 evaluations from 200k to 500k (one dip to 5.2 s at 380k), final model flies
  #     paper-nominal / paper-abrupt at RMSE 0.118 / 0.079.  Seed 2 first flew 20 s at 200k and
  #     was stopped at 220k (end of session);
  #   gamma 0.995: 2.9-6.8 s up to 300k (worse);
  #   both: 20 s at 280k and 300k (RMSE 0.22 / 0.155), 7.7-14.2 s to 380k, 20 s 400k-440k.
  # The sharper reward was the lead; session 5 trained it on 5 seeds x 500k (this block;
  # its seed 0 matches the probe's eval curve to 320k steps and then differs; the probe runs
  # were not kept to find out why).
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[256, 256])"
  residual_init: false
  warmstart_steps: 0
  # Session 6, decided before training: the published policy is the uniform average (SWA) of
  # the actor's weights over the last 40 % of the budget (300k-500k env steps, ~50k updates),
  # for every seed.  Training itself is unchanged (the average draws no random numbers), so
  # the runs repeat session 5's bit for bit and their raw last policies are session 5's models.
  # Result (results/eval/metrics.csv): every seed flies paper-nominal (RMSE all 6 0.075 +- 0.012,
  # raw last policies: 3 of 5) and paper-abrupt (0.070 +- 0.018), and both held-out scenarios;
  # circle-abrupt 4 of 5 (s0 fails at 17.4 s).  The eval curve is the raw policy's.
  actor_average:
    start: 300000
    decay: null
