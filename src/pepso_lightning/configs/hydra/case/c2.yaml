# @package _global_
# Table 1, case 2: PE-PSO with w = 0.5, w_damp = 0.5.
defaults:
  - override /pso: "on"
pso:
  omega: 0.5
  omega_damp: 0.5
