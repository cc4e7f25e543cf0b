# The paper's 2R leg trained over the robot link (hardware in the loop): recipes/hil.py.
# The task is Leg2R-v1's (policy at 100 Hz, 1 N·m, 18 observations, 3 cm reward unit) behind
# the link. With link.spawn_server=true the recipe starts the reference robot server (the
# Leg2R-v1 MuJoCo model's 500 Hz torque loop in real time, a state every 5 ticks); for a real
# robot, set task.link.spawn_server=false and env_kwargs.host / env_kwargs.port to its
# controller's address. The first link task (Leg2R-v0, policy at 500 Hz):
# task.env_id=torchrl_demorl/Leg2RLink-v0 task.link.watchdog=0.02 task.link.control_period=0.002.
name: leg2r_link
env_id: torchrl_demorl/Leg2RLink-v1
termination: ${.env_id}   # model termination: the env's own rule (default), none, or module.function
env_kwargs:
  host: 127.0.0.1
  port: 0              # 0 with spawn_server: the port the spawned server picked
  timeout: 0.1         # s without an answer before the acting side stops with an error
total_steps: 20000
epoch_steps: 1000
init_random_steps: 1000
frames_per_batch: 250  # (recipes/demorl.py only)
batch_size: 256
buffer_size: 1000000
eval_episodes: 1       # (recipes/demorl.py only) hil runs no evaluation episodes: training returns
                       # are logged; benchmarks/leg2r_link.py scores the final actor on Leg2R-v1
max_episode_steps: 1000
target_entropy: auto
link:
  spawn_server: true
  watchdog: 0.03        # s (the server's): 3 policy periods (one missed command is ridden out)
  max_torque: 1.0       # fraction of peak torque (the server's clamp)
  control_period: 0.01  # s, the policy's 100 Hz (the rate the acting side's figures are held to)
  weight_sync_seconds: 0.5  # how often fresh policy weights are published to the acting side
  updates_per_round: 20     # SAC updates between two looks at the transition log
  model_time_share: 0.5     # most of the learner's time model rounds may take (SAC gets the rest)
  log_capacity: 1000000     # transitions kept on disk (circular)
  learner_nice: 10          # the learner's niceness increment (0: none), after spawning
  acting_timeout: 600       # s the learner waits for the acting process to finish at the end
# Per-preset settings: preset_task/<preset>/leg2r_link.yaml; the learner's update ratio
# (preset.utd_ratio) is an upper bound here: it does what it can beside the robot.
