# @package _global_
# SAC on walker2d at MBPO's updates per step (preset_task/mbpo/walker2d.yaml).
preset:
  utd_ratio: 20
