# Model-free baseline: SAC on real data only.
defaults:
  - demorl
  - _self_
name: sac
real_ratio: 1.0
