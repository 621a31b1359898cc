# The learned gain schedule (formation train --kind gain-schedule; read with
# yaml.safe_load): rhlf-rh distilled into a network of the law's margins
# (behaviour cloning + DAgger), then evolution strategies on J.
hidden: [32, 32]            # tanh MLP: observation (5) -> log-margins (3)
scenario_options:           # random's options, one group each (equal shares of every batch)
  - {}                      # the held-out distribution (twice: half the weight)
  - {}
  - {initial_noise: [1.0, 1.2]}                        # wider starts, like the paper's
  - {initial_noise: [1.0, 1.2], graph: [[1], [1, 2]]}  # and the paper's graph (R3 by SSOC)
bc_episodes: 64             # rhlf-rh episodes whose states are labelled
dagger_rounds: 2            # rounds of student episodes labelled by rhlf-rh's search
dagger_episodes: 64
bc_epochs: 30
bc_batch: 1024
bc_lr: 3.0e-3
es_population: 20           # 10 antithetic pairs
es_episodes: 32             # training episodes per generation (every pair runs them all)
es_sigma: 0.01
es_lr: 0.005
generations: 300
eval_every: 10              # generations between validations
validation_seeds: 32        # per group: random 500000000 ...
late_weight: 0.05           # fitness -mean(log J + 0.05 log J_after_20s); validation and reports use J
late_after: 20.0
