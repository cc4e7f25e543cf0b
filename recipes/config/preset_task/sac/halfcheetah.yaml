# @package _global_
# SAC on halfcheetah at MBPO's updates per step (preset_task/mbpo/halfcheetah.yaml).
preset:
  utd_ratio: 40
