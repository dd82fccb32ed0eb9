# The demo's keypoint model (pepso demo --model keypoints) on the CPU recipe's data and budget:
# keypoints + PnP on the renderer's 12 Soyuz body points (keypoints_3d.csv beside gt.csv).
#   pepso fit -c soyuz_keypoints_cpu
#   pepso predict -c soyuz_keypoints_cpu --ckpt_path lightning_logs/version_0/checkpoints/last.ckpt
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 16
  deterministic: true
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
    - class_path: pepso_lightning.PSOSlackCallback
      init_args:
        omega: 0.3
        omega_damp: 0.5
        # The keypoint model logs one loss, the heatmap loss: a particle's fitness is that loss.
        fitness_keys: [loss]
model:
  class_path: pepso_lightning.pose.KeypointPoseNet
  init_args:
    num_keypoints: 12
    backbone: resnet18_half
    image_size: [128, 96]
    # The demo's keypoint model (pepso demo builds it from this section, with its --backbone and --size):
    # Simple Baselines' Adam at 1e-3 and stride-4 heatmaps, a head narrowed to 64 channels (from 256)
    # for a 2-core CPU. Sigma 3 cells, not 1.5: on 240 images at 128x96 (7 epochs, validation split)
    # sigma 1.5 stayed on the all-zero plateau of the heatmap loss (keypoint error 35-40 px, 8-17% of
    # the images posed), sigma 3 left it in 2 epochs (8.4 px, all posed). RANSAC's inlier threshold
    # 3 px, not the class default 8: on the validation split of the demo's set, with the model the demo
    # trained (16 epochs), 3 px gave a mean orientation error of 22.9 deg and a position error of
    # 1.28 m, 8 px 29.8 deg and 1.56 m (1.5 px: 25.1 deg, 1.11 m, 12% of the images unposed).
    heatmap_stride: 4
    head_channels: 64
    heatmap_sigma: 3.0
    lr: 0.001
    lr_scheduler: cosine
    min_keypoint_confidence: 0.1
    min_keypoints: 6
    pnp_reprojection_px: 3.0
    # Frames RANSAC leaves unposed at 3 px get a second try at 8 px (the class default, not tuned):
    # over seeds 0-2 it posed 100% of the test images in all six demo runs (97.5-100% without), at most
    # 0.8% of the posed ones more than 90 deg off and each seed's test ESA still below URSONet's
    # (docs/pnp_fallback/, the rule written before the runs in its README). Its price: on the shifted
    # domains it poses many more frames at a worse score (README, the demo's seeds table).
    pnp_fallback_reprojection_px: 8.0
data:
  data_dir: null
  batch_size: 8
  keypoints: true
  synthetic_n: 1200
  synthetic_variant: easy
  synthetic_max_angle_deg: 30.0
  synthetic_depth_range: [5.0, 15.0]
