# Model-free baseline: SAC on real data only, at MBPO's updates per step (per task in
# preset_task/sac/<task>.yaml), so that the model's contribution is the only difference.
defaults:
  - mbpo
  - _self_
name: sac
inner_loop: none
planner: null
real_ratio: 1.0
