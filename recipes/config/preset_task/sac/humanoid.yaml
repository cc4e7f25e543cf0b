# @package _global_
# SAC on humanoid at MBPO's updates per step (preset_task/mbpo/humanoid.yaml).
preset:
  utd_ratio: 20
