# A URSONet that learns in minutes on a 2-core CPU (the demo's model, pepso_lightning.demo.DemoConfig;
# the data group's synthetic_depth_range and batch_size for the demo's data are set by `pepso study --preset cpu`).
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
