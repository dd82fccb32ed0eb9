# @package _global_
# Table 1, case 3: PE-PSO with w = 0.3, w_damp = 0.5.
defaults:
  - override /pso: "on"
pso:
  omega: 0.3
  omega_damp: 0.5
