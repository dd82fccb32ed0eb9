# A CPU-sized PE-PSO run: minutes on 2 cores (the demo's model and data).
#   pepso fit -c conf/soyuz_cpu.yaml
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 12
  deterministic: true
  callbacks:
    - class_path: pepso_lightning.PSOSlackCallback
      init_args:
        omega: 0.3
        omega_damp: 0.5
        fitness_keys: [loss, loss_position, loss_orientation]
model:
  backbone: mobilenet_v3_small
  image_size: [128, 96]
  num_bins: 10
data:
  data_dir: null
  batch_size: 4
