# @package _global_
# MoPAC on walker2d: dnandha/mopac examples/config/walker2d/0.py (n_train_repeat 20; rollout_schedule,
# ratio_schedule, rollout_batch_size and retention as in preset/mopac.yaml).
preset:
  utd_ratio: 20
