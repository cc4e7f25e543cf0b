# @package _global_
# MoPAC on hopper: dnandha/mopac examples/config/hopper/0.py (n_train_repeat 20; rollout_schedule,
# ratio_schedule, rollout_batch_size and retention as in preset/mopac.yaml).
preset:
  utd_ratio: 20
