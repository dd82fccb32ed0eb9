# data_dir null: a synthetic Soyuz set rendered once into the cache folder and reused (the
# synthetic_* options say which). data.data_dir=/path/to/folder reads an URSO or SPEED folder.
defaults:
  - /schema/data@_here_
  - _self_
image_size: ${model.image_size}
