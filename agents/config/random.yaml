# PPO hyperparameters for the `random` scenario family (read with yaml.safe_load).
# One policy shared by every follower; each VecEnv slot is one (formation, follower).
kind: ppo                 # ppo: the network's output is the action; ppo-residual: RH-LF + output
residual_scale: 0.3       # ppo-residual only: residual size in half-ranges of (22)
num_formations: 32        # formations stepped together (x 2 followers = 64 slots)
scenario_options:
  n_robots: 3
  initial_noise: [1.0, 1.2]   # wider than the scenario's default, to cover starts like the paper's
n_steps: 128              # rollout length per slot
batch_size: 2048
n_epochs: 5
learning_rate: 3.0e-4
gamma: 0.99
gae_lambda: 0.95
clip_range: 0.2
ent_coef: 0.0
vf_coef: 0.5
max_grad_norm: 0.5
net_arch: [64, 64]
log_std_init: -1.0
feedforward: null         # the action is (v_r, omega_r) + the output in half-ranges (null: the kind's default, on for ppo; ppo only)
zero_error_feedback: null # the output is exactly 0 at zero error (null: on for ppo, off for ppo-residual)
history: 0                # ppo only: K past steps the network also sees, its last K observations and the K commands it sent (0: the observation alone; up to 16; docs/training.md)
norm_reward: true
clip_obs: 10.0
checkpoint_every: 100000  # env steps between checkpoints
prefetch: true            # draw the next random episodes in a worker process (the same episodes; off with noise)
