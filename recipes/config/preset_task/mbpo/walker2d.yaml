# @package _global_
# MBPO on Walker2d: jannerm/mbpo examples/config/walker2d/0.py (rollout_schedule [20, 150, 1, 1],
# n_train_repeat 20). mbrl-lib (overrides/mbpo_walker.yaml) agrees on these and differs in SAC
# (1024 hidden units, fixed entropy alpha 0.2, lr 1e-4, target update every 4 steps).
preset:
  horizon: [20, 150, 1, 1]
  utd_ratio: 20
