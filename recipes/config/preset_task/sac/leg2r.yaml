# @package _global_
# SAC on Leg2R-v1 at the leg's update ratio (preset_task/mbpo/leg2r.yaml).
preset:
  utd_ratio: 2
