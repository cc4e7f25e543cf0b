# @package _global_
# MoPAC on ant: dnandha/mopac examples/config/ant/0.py (n_train_repeat 20; rollout_schedule,
# ratio_schedule, rollout_batch_size and retention as in preset/mopac.yaml).
preset:
  utd_ratio: 20
