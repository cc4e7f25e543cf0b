# @package _global_
# Smoke-test size: seconds, not minutes. Learns nothing; exercises every part.
task:
  total_steps: 120
  epoch_steps: 40
  init_random_steps: 40
  frames_per_batch: 20
  model_train_every: 40
  utd_ratio: 1
  eval_episodes: 1
  max_episode_steps: 30
  num_start_states: 16
  horizon: [0, 2, 2, 4]
  batch_size: 32
model:
  num_members: 3
  num_elites: 2
  hidden_features: 32
  max_epochs: 3
sac:
  hidden_sizes: [32, 32]
preset:
  num_candidates: 16
