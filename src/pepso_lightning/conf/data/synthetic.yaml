# No data_dir: a synthetic Soyuz set is rendered once into the cache folder and reused.
defaults:
  - /schema/data@_here_
  - _self_
image_size: ${model.image_size}
