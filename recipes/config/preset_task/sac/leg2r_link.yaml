# @package _global_
# SAC on Leg2R-v1 over the robot link: the in-process leg's update ratio
# (preset_task/sac/leg2r.yaml), so that the link is the only difference. Over the link it is
# an upper bound while the robot runs (the learner does what it can beside it, and makes the
# owed updates once the acting side has finished).
preset:
  utd_ratio: 2
