# @package _global_
# SAC on ant at MBPO's updates per step (preset_task/mbpo/ant.yaml).
preset:
  utd_ratio: 20
