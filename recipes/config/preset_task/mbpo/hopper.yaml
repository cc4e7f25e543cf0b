# @package _global_
# MBPO on Hopper: jannerm/mbpo examples/config/hopper/0.py (rollout_schedule [20, 150, 1, 15],
# n_train_repeat 20). mbrl-lib (overrides/mbpo_hopper.yaml) agrees on these and differs in SAC
# (actor lr 3e-5, target update every 4 steps) and model (weight decay 5e-5, patience 10).
preset:
  horizon: [20, 150, 1, 15]
  utd_ratio: 20
