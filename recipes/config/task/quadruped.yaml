# A1 quadruped walking with an elliptical trajectory generator shaped by the policy (PyBullet).
name: quadruped
env_id: torchrl_demorl/QuadrupedTG-v0
total_steps: 50000
epoch_steps: 1000
init_random_steps: 2000
frames_per_batch: 250
model_train_every: 250
utd_ratio: 20
batch_size: 256
buffer_size: 1000000
eval_episodes: 3
max_episode_steps: 1000
num_start_states: [1, 10, 1000, 5000]
horizon: [1, 10, 5, 15]
retain_epochs: 5
target_entropy: auto
model_max_seconds: 60   # cap on each world-model fit
