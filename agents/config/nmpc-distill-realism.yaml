# The distilled NMPC follower trained with realism (formation train --kind
# nmpc-distill --config agents/config/nmpc-distill-realism.yaml; read with
# yaml.safe_load): nmpc on the TRUE error (a privileged teacher) distilled
# into a network on the measured (noisy, delayed) observation, the last
# input and the 5 inputs before it (behaviour cloning + DAgger with the
# teacher in the student's shadow), then evolution strategies on J; every
# episode draws pose noise, delay, actuator noise and per-robot limits
# (random's options, as ppo-realism was trained).
hidden: [64, 64]            # tanh MLP: features (17) -> (v, omega) less (v_r, omega_r), 0 at zero error
past_inputs: 5              # the 5 inputs before the last one (covers a delay of 5 steps)
twist_features: false       # the measured twist is mostly noise at pose noise 0.02
teacher: privileged         # nmpc labels from the true error (env.sim.tracking.error)
validation_baselines: [rhlf-rh, kanayama]   # the worst median J / J_c per group counts
scenario_options:           # random's options, one group each (equal shares of every batch)
  # the held-out distribution under realism (three groups: three quarters of the weight)
  - {noise_range: [0.0, 0.03], delay_range: [0, 5], limit_scale_range: [0.8, 1.2], actuator_noise_range: [0.0, 0.03]}
  - {noise_range: [0.0, 0.03], delay_range: [0, 5], limit_scale_range: [0.8, 1.2], actuator_noise_range: [0.0, 0.03]}
  - {noise_range: [0.0, 0.03], delay_range: [0, 5], limit_scale_range: [0.8, 1.2], actuator_noise_range: [0.0, 0.03]}
  # and wider starts, like the paper's
  - {noise_range: [0.0, 0.03], delay_range: [0, 5], limit_scale_range: [0.8, 1.2], actuator_noise_range: [0.0, 0.03], initial_noise: [1.0, 1.2]}
bc_episodes: 64             # teacher episodes whose states are labelled
dagger_rounds: 5            # rounds of student episodes labelled by the teacher in their shadow
dagger_episodes: 64
bc_epochs: 40
bc_batch: 512
bc_lr: 3.0e-3
es_population: 20           # 10 antithetic pairs
es_episodes: 32             # training episodes per generation (every pair runs them all)
es_sigma: 0.01
es_lr: 0.005
generations: 300
eval_every: 10              # generations between validations
validation_seeds: 16        # per group: random 500000000 ...
