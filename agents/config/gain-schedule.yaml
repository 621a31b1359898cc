# The learned gain schedule (formation train --kind gain-schedule; read with
# yaml.safe_load): distillation of rhlf-rh, then evolution strategies on J.
hidden: [32, 32]
scenario_options:           # random's options, one group each (equal shares)
  - {}
  - {initial_noise: [1.0, 1.2]}   # wider starts, to cover starts like the paper's
bc_episodes: 64
dagger_rounds: 2
dagger_episodes: 64
bc_epochs: 30
bc_batch: 1024
bc_lr: 3.0e-3
es_population: 20
es_episodes: 32
es_sigma: 0.02
es_lr: 0.01
generations: 200
eval_every: 10
validation_seeds: 48
