# Small-scale ablations in the spirit of the paper's Table 3 (docs/results.md). Every row starts from
# the committed stage-1 model and gets the same budget; training/ablations/run.sh passes each row's
# overrides on top of this file:
#   bash training/ablations/run.sh            # all rows, then `pano3d eval` on held-out scenes
run_dir: runs/ablations/joint
steps: 200
seed: 0
device: auto
precision: fp32
eval_every: 0
task:
  name: pano3d
  options:
    stage: joint                                # joint = "G + S"; semantic (+ freeze_decoder) = frozen geometry
    model: small
    model_overrides: {}
    init_from: training/synth_small_stage1
    losses:
      lambda_geo: 10.0
      set_criterion: {num_points: 2048, match_num_points: 2048}
      two_phase: {num_update_views: 3}
    train_data: {root: data/synth_small, scenes: 96, frames: 24, size: [160, 160], seed: 0, workers: 2}
    val_data: {root: data/synth_small_val, scenes: 4, frames: 24, size: [160, 160], seed: 1000003}
    sampler: {num_frames: 6, subsample: 1, min_stride: 1, max_stride: 2}
    transform: {size: [160, 160], crop: random}
    sequences_per_scene: 4
optim:
  lr: 1.0e-4
  weight_decay: 0.0
  grad_clip: 1.0
  groups:
    bridge: {lr: 1.0e-4, weight_decay: 0.0}
    segmentation: {lr: 1.0e-4, weight_decay: 0.05}
    geometry_decoder: {lr: 1.0e-5, weight_decay: 0.0}
schedule:
  warmup_steps: 30
  decay_at: [0.6, 0.9]
  decay_factor: 0.5
data:
  batch_size: 2
  num_workers: 0
checkpoint:
  every: 100
  keep_last: 1
log:
  every: 20
  grad_norms_every: 0
