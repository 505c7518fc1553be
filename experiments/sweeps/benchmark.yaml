# The learned rows of the benchmark table (results/abrupt_table.md): the 20 runs shipped in
# results/models/, with the algorithms, seeds, budgets and checkpoint / eval frequencies of
# their config.json ("args" and "provenance.command"), each evaluated as experiments.evaluate
# evaluates the shipped models (its default scenarios, episodes and seeds).
#
#   python -m experiments.sweep experiments/sweeps/benchmark.yaml      # -> runs/sweeps/benchmark
#   python -m experiments.tabulate --eval-dir runs/sweeps/benchmark \
#       --models-dir runs/sweeps/benchmark/models --out-dir runs/sweeps/benchmark
#
# Cost, from the shipped configs' training wall times (two to five trainings at a time on this
# 2-core machine): ppo-resid 5 x 4.4 min = 21.8 min, ppo-pure 5 x 13.3 = 66.3, sac-resid
# 5 x 8.3 = 41.5, sac-pure 5 x 44.6 = 223; 353 process-minutes of training in total, roughly
# 3 h wall with the default 2 parallel trials, plus the evaluation of each policy
# (13 episodes of 20 s on 5 scenarios, well under a minute per trial).
# The hyperparameters are experiments/hyperparams/{ppo,sac}.yml (their blocks are hashed into
# the trial ids, so editing them makes new trials instead of mixing results).

name: benchmark
out: runs/sweeps/benchmark

evaluate:
  scenarios: [paper-abrupt, paper-nominal, heldout-random-sinusoid, heldout-random-step,
              circle-abrupt]
  episodes: 5
  first_seed: 100

resources:
  num_cpus: 1
  max_retries: 1

grid:
  # python -m experiments.train --seed S --timesteps 700000
  - algo: ppo
    residual: true
    seed: [0, 1, 2, 3, 4]
    timesteps: 700000
    checkpoint_freq: 50000
    eval_freq: 20000
  # python -m experiments.train --algo ppo --no-residual --seed S --eval-freq 40000
  # (timesteps 0: the YAML's 2.5e6)
  - algo: ppo
    residual: false
    seed: [0, 1, 2, 3, 4]
    timesteps: 0
    checkpoint_freq: 50000
    eval_freq: 40000
  # python -m experiments.train --algo sac --seed S --timesteps 40000 --checkpoint-freq 20000 --eval-freq 5000
  - algo: sac
    residual: true
    seed: [0, 1, 2, 3, 4]
    timesteps: 40000
    checkpoint_freq: 20000
    eval_freq: 5000
  # python -m experiments.train --algo sac --no-residual --seed S --eval-freq 20000
  # (timesteps 0: the YAML's 5e5)
  - algo: sac
    residual: false
    seed: [0, 1, 2, 3, 4]
    timesteps: 0
    checkpoint_freq: 50000
    eval_freq: 20000
