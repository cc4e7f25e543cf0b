# @package _global_
# MBPO on HalfCheetah: jannerm/mbpo examples/config/halfcheetah/0.py (rollout_schedule
# [20, 150, 1, 1], n_train_repeat 40). mbrl-lib (mbrl/examples/conf/overrides/mbpo_halfcheetah.yaml)
# agrees on these (400 rollouts per step x freq 250 = 100,000 per round, 40 updates per step,
# retain 1) and differs in SAC (critic lr 3e-5, actor/target update every 4 steps) and model
# (weight decay 2e-5, patience 1).
preset:
  horizon: [20, 150, 1, 1]
  utd_ratio: 40
