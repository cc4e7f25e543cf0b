# @package _global_
# M-DeMoRL on Leg2R-v1: MBPO's settings and the leg's budget cuts (preset_task/mbpo/leg2r.yaml),
# the paper's horizon 5 -> 15 over 10 epochs and up to 5,000 start states (ours: the robot runs
# are 10-20 epochs long), capped at 250 start states per round (cost: ~6-18 s a round here).
preset:
  utd_ratio: 2
  model_train_every: 500
  horizon: [1, 10, 5, 15]
  start_states: [1, 10, 1000, 5000]
  planner:
    max_start_states: 250
model:
  max_epochs: 10
