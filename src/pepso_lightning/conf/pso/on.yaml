# PE-PSO with the callback's defaults (w = 0.3, w_damp = 0.5: the paper's best case).
defaults:
  - /schema/pso@_here_
  - _self_
