# MBPO: alpha = 0, i.e. roll the policy itself out on the model.
defaults:
  - demorl
  - _self_
name: mbpo
alpha: 0.0
