# @package _global_
# Table 1, case 5: PE-PSO with w = 0.1, w_damp = 0.5.
defaults:
  - override /pso: "on"
pso:
  omega: 0.1
  omega_damp: 0.5
