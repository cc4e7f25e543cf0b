name: inverted_pendulum
env_id: InvertedPendulum-v5
total_steps: 3000
epoch_steps: 250          # MBPO's epoch for InvertedPendulum
init_random_steps: 250
frames_per_batch: 50
model_train_every: 250
utd_ratio: 20
batch_size: 256
buffer_size: 1000000
eval_episodes: 5
max_episode_steps: 1000
num_start_states: 1000
horizon: [1, 6, 3, 10]
retain_epochs: 5
target_entropy: auto
model_max_seconds: 30   # cap on each world-model fit
