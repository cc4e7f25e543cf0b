# @package _global_
# SAC on inverted_pendulum at MBPO's updates per step (preset_task/mbpo/inverted_pendulum.yaml).
preset:
  utd_ratio: 10
