# @package _global_
# M-DeMoRL on Leg2R-v1 over the robot link: the in-process leg's settings
# (preset_task/demorl/leg2r.yaml: MBPO's settings with the leg's budget cuts, the paper's
# horizon 5 -> 15 over 10 epochs and up to 5,000 start states, capped at 250 per round), so
# that the link is the only difference.
preset:
  utd_ratio: 2
  model_train_every: 500
  horizon: [1, 10, 5, 15]
  start_states: [1, 10, 1000, 5000]
  planner:
    max_start_states: 250
model:
  max_epochs: 10
