# The paper's budget: 100 epochs of up to 1000 batches.
defaults:
  - /schema/trainer@_here_
  - _self_
accelerator: gpu
devices: 1
max_epochs: 100
limit_train_batches: 1000
precision: 16-mixed
