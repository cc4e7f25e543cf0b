# Pendulum-v1 (not in MBPO's benchmarks): the demo and smoke-test task.
name: pendulum
env_id: Pendulum-v1
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
total_steps: 2000
epoch_steps: 200
init_random_steps: 200
frames_per_batch: 50
batch_size: 256
buffer_size: 1000000
eval_episodes: 5
max_episode_steps: 200
target_entropy: auto
# Per-preset settings for this task: preset_task/<preset>/pendulum.yaml (where they exist).
