# A1 quadruped walking with an elliptical trajectory generator shaped by the policy (PyBullet).
name: quadruped
env_id: torchrl_demorl/QuadrupedTG-v0
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
total_steps: 50000
epoch_steps: 1000
init_random_steps: 2000
frames_per_batch: 250
batch_size: 256
buffer_size: 1000000
eval_episodes: 3
max_episode_steps: 1000
target_entropy: auto
# Per-preset settings for this task: preset_task/<preset>/quadruped.yaml (where they exist).
