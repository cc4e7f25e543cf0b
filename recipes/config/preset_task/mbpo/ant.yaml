# @package _global_
# MBPO on Ant: jannerm/mbpo examples/config/ant/0.py (rollout_schedule [20, 100, 1, 25],
# n_train_repeat 20; AntTruncatedObs there, Ant-v5 here). mbrl-lib (overrides/mbpo_ant.yaml)
# agrees on the schedule and differs in the update ratio (1 SAC update every 20 steps, not 20
# per step), model lr 3e-4 and target entropy -3 (jannerm: -4, task/ant.yaml).
preset:
  horizon: [20, 100, 1, 25]
  utd_ratio: 20
