# A CPU-sized PE-PSO run: minutes on 2 cores, with the demo's model and data (pepso_lightning.demo.DemoConfig;
# tests/config/test_cli.py checks that the two agree).
#   pepso fit -c conf/soyuz_cpu.yaml
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 16
  deterministic: true
  callbacks:
    - class_path: pepso_lightning.PSOSlackCallback
      init_args:
        omega: 0.3
        omega_damp: 0.5
        fitness_keys: [loss, loss_position, loss_orientation]
model:
  backbone: resnet18_half
  bottleneck_batch_norm: true
  image_size: [128, 96]
  num_bins: 10
  beta: 3.0
  lr: 0.002
  lr_scheduler: cosine
data:
  data_dir: null
  batch_size: 8
  synthetic_max_angle_deg: 30.0
  synthetic_depth_range: [5.0, 15.0]
