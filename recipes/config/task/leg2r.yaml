# The paper's 2R leg tracking an end-foot semi-ellipse: Leg2R-v1 (MuJoCo, 500 Hz torque loop,
# policy at 100 Hz; the frozen task of issue 32, torchrl_demorl/robots/registration.py).
# The first task, Leg2R-v0 (policy at 500 Hz, 3 N·m, cm), which no learner tracked:
# task.env_id=torchrl_demorl/Leg2R-v0.
name: leg2r
env_id: torchrl_demorl/Leg2R-v1
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
total_steps: 20000      # the paper's 20 epochs
epoch_steps: 1000
init_random_steps: 1000
frames_per_batch: 250
batch_size: 256
buffer_size: 1000000
eval_episodes: 10
# the foot error (m) of every evaluation, logged as eval/tracking_error
eval_info: [tracking_error]
max_episode_steps: 1000
target_entropy: auto
# Per-preset settings for this task: preset_task/<preset>/leg2r.yaml (where they exist).
