# @package _global_
# MoPAC on humanoid: dnandha/mopac examples/config/humanoid/0.py (n_train_repeat 20,
# model_train_freq 1000, model_retain_epochs 5, hidden_dim 400, and a real ratio that falls from
# 0.95 to 0.05 over epochs 0-80: ratio_schedule [0, 80, 0.95, 0.05]).
preset:
  utd_ratio: 20
  model_train_every: 1000
  retain_epochs: 5
  real_ratio: [0, 80, 0.95, 0.05]
model:
  hidden_features: 400
