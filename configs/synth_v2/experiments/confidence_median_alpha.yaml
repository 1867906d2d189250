# Experiment (issue 14, item 5): does a median-relative alpha make the confidence rank points?
# Starts from phase C at step 800 (`python training/export_phase.py runs/synth_v2_phase_c
# runs/phase_c_800 --checkpoint runs/synth_v2_phase_c/checkpoints/step-00000800`), trains only the
# geometry decoder (every other group at lr 1e-9) for 120 steps with `online.alpha_mode: median`,
# alpha 1; then `pano3d eval --model <run>/model --protocol iggt` scores the confidence AUROC.
# Run 1 (this file as committed first): the confidence stayed at its floor (AUROC 0.494): phase C's
# confidence logits sit at -6 to -16 (median about -11), where C = 1 + e^x has no gradient. Run 2 adds `reset_confidence`
# (the confidence channel restarts at C = 2) and writes to runs/synth_v2_conf_median_reset.
run_dir: runs/synth_v2_conf_median_reset
steps: 120
seed: 2
device: auto
precision: fp32
threads: 1
eval_every: 1000
task:
  name: pano3d
  options:
    stage: joint
    model: small
    init_from: runs/phase_c_800
    init_head: matching
    reset_confidence: true
    model_overrides:
      freeze_encoder: false
      head: {stem_channels: 32, dense_aux: true, image_backbone: efficientnet_lite0}
    losses:
      lambda_geo: 10.0
      set_criterion: {num_points: 1024, match_num_points: 1024}
      two_phase: {num_update_views: 4}
      dense_aux: {class_weight: 0.5, embed_weight: 0.5, depth_weight: 0.0}
      online: {alpha: 1.0, alpha_mode: median}
    pool:
      root: data/synth_pool_conf
      generator_version: pano3d-synth-1   # recipe v2 was trained on generator 1's scenes (kept reproducible)
      seed: 10000019
      frames: 16
      size: [224, 168]
      initial_scenes: 60
      scenes_per_item: 0.25
      window: 4096
    val_data: {root: data/synth_val_v2, scenes: 4, frames: 16, size: [192, 144], seed: 1000003}
    sampler: {num_frames: 8, subsample: 1, min_stride: 1, max_stride: 2}
    transform:
      size: [192, 144]
      crop: random
      zoom: [1.0, 1.25]
      hflip: 0.5
      jitter: {brightness: 0.3, contrast: 0.3, saturation: 0.3, per_frame: true}
optim:
  lr: 1.0e-3
  weight_decay: 0.05
  grad_clip: 1.0
  clip_per_group: true
  groups:
    encoder: {lr: 1.0e-9, weight_decay: 0.0}
    geometry_decoder: {lr: 1.0e-4, weight_decay: 0.05}
    bridge: {lr: 1.0e-9, weight_decay: 0.0}
    segmentation: {lr: 1.0e-9, weight_decay: 0.0}
    image_features: {lr: 1.0e-9, weight_decay: 0.0}
schedule:
  kind: cosine
  warmup_steps: 10
  min_factor: 0.05
data:
  batch_size: 2
  num_workers: 1
  shuffle: false
checkpoint:
  every: 40
  keep_last: 1
log:
  every: 20
  grad_norms_every: 200
  grad_norms_group: geometry_decoder
