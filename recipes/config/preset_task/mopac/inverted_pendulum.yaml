# @package _global_
# MoPAC on inverted_pendulum: dnandha/mopac examples/config/inverted_pendulum/0.py is a copy of
# MBPO's (no mopac flag, so the authors' code runs MBPO there); its update ratio (10) is kept,
# the inner loop stays MoPAC's (preset/mopac.yaml).
preset:
  utd_ratio: 10
