# @package _global_
# M-DeMoRL on ant: MBPO's per-task settings (preset_task/mbpo/ant.yaml) but for the inner
# loop (horizon and start states stay the paper's, preset/demorl.yaml).
preset:
  utd_ratio: 20
