# A URSONet that learns in minutes on a 2-core CPU (the demo's model).
defaults:
  - /schema/model@_here_
  - _self_
backbone: mobilenet_v3_small
image_size: [128, 96]
num_bins: 10
