# @package _global_
# MBPO on Leg2R-v1 (no MBPO settings exist for the leg: MBPO's shared ones, preset/mbpo.yaml,
# but for the budget cuts every preset on the leg takes; benchmarks/leg2r_design.py):
# 2 SAC updates per interaction (MBPO: 20; 20,000 interactions at 20 cost ~2 h here), the model
# every 500 interactions (MBPO: 250) and its fits capped at 10 epochs.
preset:
  utd_ratio: 2
  model_train_every: 500
model:
  max_epochs: 10
