# @package _global_
# Table 1, case 4: PE-PSO with w = 0.2, w_damp = 0.5.
defaults:
  - override /pso: "on"
pso:
  omega: 0.2
  omega_damp: 0.5
