# The residual over rhlf-rh (formation train --kind ppo-rh-residual; read with
# yaml.safe_load). PPO's keys are those of random.yaml; kind is fixed.
residual_scale: 0.1       # residual size in half-ranges of (22)
num_formations: 32        # formations stepped together (x 2 followers = 64 slots)
scenario_options:
  n_robots: 3
  initial_noise: [1.0, 1.2]   # wider than the scenario's default, to cover starts like the paper's
n_steps: 256              # rollout length per slot
batch_size: 4096
n_epochs: 5
learning_rate: 5.0e-5
gamma: 0.99
gae_lambda: 0.95
clip_range: 0.2
ent_coef: 0.0
vf_coef: 0.5
max_grad_norm: 0.5
net_arch: [64, 64]
log_std_init: -2.0
norm_reward: true
clip_obs: 10.0
prefetch: true            # draw the next random episodes in a worker process
eval_every: 250000        # env steps between validations
validation_seeds: 48      # random seeds 500000000 ... 500000047
critic_warmup: 500000     # env steps of value-function-only learning, the actor frozen at rhlf-rh
