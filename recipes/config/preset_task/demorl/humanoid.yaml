# @package _global_
# M-DeMoRL on humanoid: MBPO's per-task settings (preset_task/mbpo/humanoid.yaml) but for the
# inner loop (horizon and start states stay the paper's, preset/demorl.yaml).
preset:
  utd_ratio: 20
  model_train_every: 1000
  retain_epochs: 5
model:
  hidden_features: 400
