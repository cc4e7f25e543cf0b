# @package _global_
# MoPAC on halfcheetah: dnandha/mopac examples/config/halfcheetah/0.py (n_train_repeat 40; rollout_schedule,
# ratio_schedule, rollout_batch_size and retention as in preset/mopac.yaml).
preset:
  utd_ratio: 40
