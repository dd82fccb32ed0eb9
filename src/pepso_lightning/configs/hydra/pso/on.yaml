# PE-PSO with the callback's defaults (w = 0.3, w_damp = 0.5: the paper's best case), scored by the
# paper's Eq. 5: the fitness is the mean of the total, position and orientation losses. Every
# Table 1 case (case=c2..c5, experiment=table1) takes this group, so they all score by Eq. 5.
defaults:
  - /schema/pso@_here_
  - _self_
fitness_keys: [loss, loss_position, loss_orientation]
