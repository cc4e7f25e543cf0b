# InvertedPendulum-v5 with MBPO's shared settings (jannerm/mbpo
# examples/config/inverted_pendulum/0.py: epoch_length 250, n_initial_exploration_steps 500,
# target_entropy -0.05; MBPO runs 80 epochs = 20,000 steps, the budget here is 3,000).
name: inverted_pendulum
env_id: InvertedPendulum-v5
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
total_steps: 3000
epoch_steps: 250          # MBPO's epoch for InvertedPendulum
init_random_steps: 500
frames_per_batch: 50
batch_size: 256
buffer_size: 1000000
eval_episodes: 5
max_episode_steps: 1000
target_entropy: -0.05
# Per-preset settings for this task: preset_task/<preset>/inverted_pendulum.yaml (where they exist).
