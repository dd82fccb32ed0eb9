# @package _global_
# Table 1, case 1: the conventional method.
defaults:
  - override /pso: "off"
