# A real URSO (or SPEED) folder: pepso sweep data=urso data.data_dir=/path/to/soyuz_easy
defaults:
  - /schema/data@_here_
  - _self_
data_dir: ???
image_size: ${model.image_size}
