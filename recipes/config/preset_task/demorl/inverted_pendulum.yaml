# @package _global_
# M-DeMoRL on inverted_pendulum: MBPO's per-task settings (preset_task/mbpo/inverted_pendulum.yaml) but for the inner
# loop (horizon and start states stay the paper's, preset/demorl.yaml).
preset:
  utd_ratio: 10
  # ours, not the paper's 5 -> 15 / 10,000: InvertedPendulum's 3,000-step budget on CPU
  horizon: [1, 6, 3, 10]
  start_states: 1000
