name: pendulum
env_id: Pendulum-v1
total_steps: 2000
epoch_steps: 200
init_random_steps: 200
frames_per_batch: 50
model_train_every: 200
utd_ratio: 20
batch_size: 256
buffer_size: 1000000
eval_episodes: 5
max_episode_steps: 200
num_start_states: 1000
horizon: [1, 5, 3, 10]
retain_epochs: 5
target_entropy: auto
model_max_seconds: 30   # cap on each world-model fit
