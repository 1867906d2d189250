# Embedded default recipe, stage 2: joint geometry + panoptic training, starting from stage 1.
#   pano3d train configs/synth_small_stage2.yaml
# The Sec. 4.1 loss balance: L = lambda_geo * L_geo + L_sem with lambda_geo = 10.
run_dir: runs/synth_small_stage2
steps: 1400
seed: 0
device: auto
# fp32: how the shipped weights were made. Measured since (docs/performance.md §6): bf16 autocast
# is 3-8 % faster per step at this size; pass precision=bf16 for new runs.
precision: fp32
eval_every: 500
task:
  name: pano3d
  options:
    stage: joint
    model: small
    init_from: training/synth_small_stage1   # the committed stage-1 model folder
    losses:
      lambda_geo: 10.0
      set_criterion: {num_points: 4096, match_num_points: 4096}   # CPU budget (Mask2Former: 12544)
      two_phase: {num_update_views: 4}
    train_data: {root: data/synth_small, scenes: 96, frames: 24, size: [160, 160], seed: 0, workers: 2}
    val_data: {root: data/synth_small_val, scenes: 4, frames: 24, size: [160, 160], seed: 1000003}
    sampler: {num_frames: 8, subsample: 1, min_stride: 1, max_stride: 2}
    transform: {size: [160, 160], crop: random}
    sequences_per_scene: 4
optim:
  # the head is trained from scratch in 1400 steps: 5e-4 (Mask2Former uses 1e-4 over ~50k steps).
  # Measured: at 1e-4, after 500 steps every mask logit was still < 0 on held-out scenes (no
  # segment at all); on one batch, 1e-3 separated mask interiors from exteriors within 80 steps.
  lr: 5.0e-4
  weight_decay: 0.0
  grad_clip: 1.0
  groups:
    bridge: {lr: 5.0e-4, weight_decay: 0.0}
    segmentation: {lr: 5.0e-4, weight_decay: 0.05}
    geometry_decoder: {lr: 1.0e-5, weight_decay: 0.0}
schedule:
  warmup_steps: 100
  decay_at: [0.3, 0.6, 0.9]
  decay_factor: 0.5
data:
  batch_size: 2
  num_workers: 1
checkpoint:
  every: 250
  keep_last: 2
log:
  every: 20
  grad_norms_every: 200            # semantic vs geometric gradient norms on the shared decoder
  grad_norms_group: geometry_decoder
