# data_dir null: a synthetic Soyuz set rendered once into the cache folder and reused (the
# synthetic_* options say which). data.data_dir=/path/to/folder reads an URSO or SPEED folder.
# The synthetic set and batch size are the demo's (pepso_lightning.demo.DemoConfig): 1200 easy images,
# the spacecraft 5-15 m away, attitudes within 30 deg of the nominal one, batch 8.
defaults:
  - /schema/data@_here_
  - _self_
image_size: ${model.image_size}
batch_size: 8
synthetic_n: 1200
synthetic_max_angle_deg: 30.0
synthetic_depth_range: [5.0, 15.0]
