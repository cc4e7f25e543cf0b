# @package _global_
# Smoke-test size: seconds, not minutes. Learns nothing; exercises every part.
task:
  total_steps: 120
  epoch_steps: 40
  init_random_steps: 40
  frames_per_batch: 20
  eval_episodes: 1
  max_episode_steps: 30
  batch_size: 32
preset:
  model_train_every: 40
  utd_ratio: 1
  start_states: 16
  horizon: [0, 2, 2, 4]
  planner:
    num_candidates: 16
model:
  num_members: 3
  num_elites: 2
  hidden_features: 32
  max_epochs: 3
sac:
  hidden_sizes: [32, 32]
