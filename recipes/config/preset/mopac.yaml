# MoPAC-style: DMD-MPC with the MPPI (exponential) utility.
defaults:
  - demorl
  - _self_
name: mopac
utility: mppi
temperature: 1.0
real_ratio: 0.8
