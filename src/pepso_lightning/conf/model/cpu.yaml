# A URSONet that learns in minutes on a 2-core CPU: the demo's model (pepso_lightning.demo.DemoConfig;
# tests/config/test_hydra.py checks that `pepso sweep`'s defaults are the demo's recipe).
defaults:
  - /schema/model@_here_
  - _self_
backbone: resnet18_half
bottleneck_batch_norm: true
image_size: [128, 96]
num_bins: 10
beta: 3.0
lr: 0.002
lr_scheduler: cosine
