# M-DeMoRL recipe. Choose with task=..., preset=..., scale=...
# _self_ first: the groups override the values below, in this order: the task, the preset,
# the preset's settings for that task (preset_task/<preset>/<task>.yaml, where it exists),
# the scale. Every key, its type and what is allowed: recipes/schema.py (checked before any work).
defaults:
  - _self_
  - task: pendulum
  - preset: demorl
  - optional preset_task: ${preset}/${task}
  - scale: full

seed: 0
device: cpu
resume: false         # true: continue run_dir's checkpoint; auto: continue if one exists
# Start over in a run_dir that already holds a checkpoint (otherwise that is an error).
overwrite: false
# The planner picks the real actions (the authors' released code, LOOP-style).
act_with_planner: false
# torch.compile the SAC update and the world model's layers. Off: it does not pay on CPU
# (benchmarks/throughput.py --compile, benchmarks/world_model.py --compile).
compile: false
# torch intra-op threads (null: torch's default); sweeps running jobs side by side set 1.
threads: null
# Stop the run after this many wall seconds (null: never): it saves and exits like SIGTERM.
max_run_seconds: null
run_dir: outputs/${task.name}/${preset.name}/seed${seed}
# Log planner/true_gain each round (DMD-MPC presets, tasks whose simulator state can be set
# from an observation: the MuJoCo locomotion tasks, InvertedPendulum, Pendulum): the plans and
# the policy replayed from true_gain_states start states in the real simulator. Measurement
# only: it does not change the run (its random draws are isolated); on in benchmarks/learning.py.
true_gain: false
true_gain_states: 32

logger:
  backend: csv        # csv | wandb | tensorboard | none
  project: torchrl_demorl
  wandb_mode: offline

sac:
  hidden_sizes: [256, 256]
  lr: 3.0e-4
  alpha_lr: 3.0e-4
  gamma: 0.99
  polyak: 0.995

model:
  num_members: 7
  num_elites: 5
  hidden_features: 200
  num_hidden_layers: 4
  propagation: ts1
  lr: 3.0e-3             # MBPO uses 1e-3; 3e-3 reaches the same error in half the epochs on CPU
  batch_size: 256
  holdout_ratio: 0.2
  patience: 5
  min_steps_per_epoch: 50
  max_epochs: null       # fits stop on patience (deterministic) or at max_epochs
  max_seconds: null      # wall-time guard, off: with it on, same-seed runs do not repeat

hydra:
  # Hydra's record of the command (config.yaml, overrides.yaml) waits here until the run is
  # accepted, then becomes .hydra/ (recipes/utils.py:hydra_record_on_acceptance): a refused
  # start leaves the run dir's own record as it was.
  output_subdir: .hydra.pending
  run:
    dir: ${run_dir}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${task.name}/${preset.name}/seed${seed}
  job:
    chdir: false
