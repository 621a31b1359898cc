# The distilled NMPC follower (formation train --kind nmpc-distill; read with
# yaml.safe_load): nmpc distilled into a network on the observation, the
# measured twist and the last input (behaviour cloning + DAgger with nmpc in
# the student's shadow), then evolution strategies on J.
hidden: [64, 64]            # tanh MLP: features (10) -> (v, omega) less (v_r, omega_r), 0 at zero error
scenario_options:           # random's options, one group each (equal shares of every batch)
  - {}                      # the held-out distribution (twice: a third of the weight)
  - {}
  - {initial_noise: [1.0, 1.2]}                        # wider starts, like the paper's
  - {initial_noise: [1.0, 1.2], graph: [[1], [1, 2]]}  # and the paper's graph (R3 by SSOC)
  - {n_robots: 8}                                      # formations of 8 (one batch per size)
  - {n_robots: 8, graph: star, initial_noise: [0.3, 0.3]}  # straight's and circle's graph and start
bc_episodes: 60             # nmpc episodes whose states are labelled
dagger_rounds: 2            # rounds of student episodes labelled by nmpc in their shadow
dagger_episodes: 60
bc_epochs: 40
bc_batch: 512
bc_lr: 3.0e-3
es_population: 20           # 10 antithetic pairs
es_episodes: 24             # training episodes per generation (every pair runs them all)
es_sigma: 0.01
es_lr: 0.005
generations: 120
eval_every: 10              # generations between validations
validation_seeds: 12        # per group: random 500000000 ...
