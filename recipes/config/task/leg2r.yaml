# The paper's 2R leg tracking an end-foot semi-ellipse (MuJoCo, 500 Hz).
name: leg2r
env_id: torchrl_demorl/Leg2R-v0
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
total_steps: 20000
epoch_steps: 1000
init_random_steps: 1000
frames_per_batch: 250
batch_size: 256
buffer_size: 1000000
eval_episodes: 3
max_episode_steps: 1000
target_entropy: auto
# Per-preset settings for this task: preset_task/<preset>/leg2r.yaml (where they exist).
