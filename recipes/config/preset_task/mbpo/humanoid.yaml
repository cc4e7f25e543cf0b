# @package _global_
# MBPO on Humanoid: jannerm/mbpo examples/config/humanoid/0.py at 7ffb5e4 (rollout_schedule
# [20, 300, 1, 25]; an earlier commit had [20, 300, 1, 20]), n_train_repeat 20,
# model_train_freq 1000, model_retain_epochs 5, hidden_dim 400 (HumanoidTruncatedObs there).
# mbrl-lib (overrides/mbpo_humanoid.yaml) agrees on the schedule and retention and differs in
# the model period (250), model lr 3e-4 and SAC (1024 hidden units, fixed alpha 0.2, lr 1e-4).
preset:
  horizon: [20, 300, 1, 25]
  utd_ratio: 20
  model_train_every: 1000
  retain_epochs: 5
model:
  hidden_features: 400
