# The paper's setup: ResNet-50 backbone, half-resolution URSO input, 24 bins per Euler axis.
defaults:
  - /schema/model@_here_
  - _self_
backbone: resnet50
image_size: [640, 480]
