# Walker2d-v5 with MBPO's shared settings (jannerm/mbpo examples/config/walker2d/0.py:
# epoch_length 1000, target_entropy -3; 5,000 initial random steps as MBPO's default).
name: walker2d
env_id: Walker2d-v5
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
total_steps: 100000
epoch_steps: 1000
init_random_steps: 5000
frames_per_batch: 250
batch_size: 256
buffer_size: 1000000
eval_episodes: 5
max_episode_steps: 1000
target_entropy: -3
# Per-preset settings for this task: preset_task/<preset>/walker2d.yaml (where they exist).
