# Embedded default recipe, stage 1: geometry only, on procedural scenes (`pano3d synth`).
#   pano3d synth data/synth_small --scenes 64        # scenes first
#   pano3d train configs/synth_small_stage1.yaml
# The segmentation head is not trained here (loss weight 0); stage 2 loads this run's export.
# task.options is validated by the Pano3D task's own config (pano3d.train.pano3d_task);
# its field names follow pano3d.model.Pano3DConfig, pano3d.losses.LossConfig and pano3d.data.
run_dir: runs/synth_small_stage1
steps: 4000
seed: 0
device: auto
precision: auto
eval_every: 1000
task:
  name: pano3d
  options:
    model_preset: small            # pano3d.model.config.pano3d_preset
    stage: geometry                # geometry | joint
    losses:
      lambda_geo: 1.0
    data:
      root: data/synth_small
      num_frames: 8
      min_stride: 1
      max_stride: 2
      image_size: [224, 224]       # (width, height)
optim:
  lr: 1.0e-4
  weight_decay: 0.0
  grad_clip: 1.0
  groups:
    geometry_decoder: {lr: 1.0e-4, weight_decay: 0.0}
schedule:
  warmup_steps: 200
  decay_at: [0.5, 0.8, 0.95]
  decay_factor: 0.5
data:
  batch_size: 2
  num_workers: 2
checkpoint:
  every: 500
  keep_last: 2
log:
  every: 20
  grad_norms_every: 0
