# Embedded default recipe, stage 1: geometry only, on procedural scenes (`pano3d synth`).
#   pano3d train configs/synth_small_stage1.yaml    # generates the scenes into data/ when missing
# The segmentation head is frozen and not run here; stage 2 starts from this run's export
# (runs/synth_small_stage1/model/). task.options is validated by the Pano3D task's config.
run_dir: runs/synth_small_stage1
steps: 2000
seed: 0
device: auto
# fp32: how the shipped weights were made. Measured since (docs/performance.md §6): bf16 autocast
# is 3-8 % faster per step at this size; pass precision=bf16 for new runs.
precision: fp32
eval_every: 500
task:
  name: pano3d
  options:                         # pano3d.train.pano3d_task.Pano3DTaskConfig
    stage: geometry                # geometry | joint | semantic
    model: small                   # pano3d.model.config.pano3d_preset
    model_overrides: {freeze_encoder: false}   # from scratch: our stand-in for a pretrained encoder
    train_data: {root: data/synth_small, scenes: 96, frames: 24, size: [160, 160], seed: 0, workers: 2}
    val_data: {root: data/synth_small_val, scenes: 4, frames: 24, size: [160, 160], seed: 1000003}
    sampler: {num_frames: 8, subsample: 1, min_stride: 1, max_stride: 2}
    transform: {size: [160, 160], crop: random}
    sequences_per_scene: 4
optim:
  lr: 3.0e-4                       # encoder (the default group): trained from scratch here
  weight_decay: 0.05
  grad_clip: 1.0
  groups:
    geometry_decoder: {lr: 3.0e-4, weight_decay: 0.05}
schedule:
  warmup_steps: 200
  decay_at: [0.5, 0.8, 0.95]
  decay_factor: 0.5
data:
  batch_size: 2
  num_workers: 1
checkpoint:
  every: 500
  keep_last: 2
log:
  every: 20
  grad_norms_every: 0
