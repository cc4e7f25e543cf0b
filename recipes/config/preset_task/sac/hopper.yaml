# @package _global_
# SAC on hopper at MBPO's updates per step (preset_task/mbpo/hopper.yaml).
preset:
  utd_ratio: 20
