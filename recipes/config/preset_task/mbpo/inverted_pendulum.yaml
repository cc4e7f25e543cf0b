# @package _global_
# MBPO on InvertedPendulum: jannerm/mbpo examples/config/inverted_pendulum/0.py
# (rollout_schedule [1, 15, 1, 1], n_train_repeat 10; epoch 250, 500 initial steps and target
# entropy -0.05 in task/inverted_pendulum.yaml). mbrl-lib (overrides/mbpo_inv_pendulum.yaml)
# agrees on these and differs in SAC (fixed alpha 0.3) and model patience (5).
preset:
  horizon: [1, 15, 1, 1]
  utd_ratio: 10
