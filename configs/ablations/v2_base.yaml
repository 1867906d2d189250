# Table-3 ablations at the recipe-v2 budget (issue 14 item 6; docs/results.md, "Ablations, recipe v2").
# Every row starts from phase B's weights (training/synth_v2/phase_b) and trains 200 steps of phase C
# (this file: phase_c_joint.yaml with 200 steps, a 40-step warm-up and no mid-run validation);
# training/ablations/run.sh passes each row's overrides and the seed on top. The replicate seeds below
# (0 here) are what a seed changes besides the init: frames, crops / jitter, scene order, the
# per-step generator of the two-phase views and loss points.
#   CONFIG=configs/ablations/v2_base.yaml SEEDS="0 1" RUNS=runs/ablations_v2 OUT=training/ablations/v2 \
#     HELDOUT=data/synth_final_heldout bash training/ablations/run.sh
run_dir: runs/ablations_v2/joint
steps: 200
seed: 0
device: auto
precision: fp32
threads: 1
eval_every: 0
task:
  name: pano3d
  options:
    stage: joint
    data_seed_offset: 0
    model: small
    init_from: training/synth_v2/phase_b
    init_head: matching
    model_overrides:
      freeze_encoder: false
      head: {stem_channels: 32, dense_aux: true, image_backbone: efficientnet_lite0}
    losses:
      lambda_geo: 10.0
      set_criterion: {num_points: 1024, match_num_points: 1024}
      two_phase: {num_update_views: 4}
      dense_aux: {class_weight: 0.5, embed_weight: 0.5, depth_weight: 0.0}
    pool:
      root: data/synth_pool_v2
      generator_version: pano3d-synth-1   # recipe v2 was trained on generator 1's scenes (kept reproducible)
      seed: 10000019
      frames: 16
      size: [224, 168]
      initial_scenes: 2000
      scenes_per_item: 0.25
      window: 4096
      order_seed: 0
    val_data: {root: data/synth_val_v2, scenes: 4, frames: 16, size: [192, 144], seed: 1000003}
    sampler: {num_frames: 8, subsample: 1, min_stride: 1, max_stride: 2, seed: 0}
    transform:
      seed: 0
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
    encoder: {lr: 5.0e-5, weight_decay: 0.05}
    geometry_decoder: {lr: 1.0e-4, weight_decay: 0.05}
    bridge: {lr: 5.0e-4, weight_decay: 0.05}
    segmentation: {lr: 1.0e-3, weight_decay: 0.05}
    image_features: {lr: 1.0e-4, weight_decay: 0.01}
schedule:
  kind: cosine
  warmup_steps: 40
  min_factor: 0.05
data:
  batch_size: 2
  num_workers: 1
  shuffle: false
checkpoint:
  every: 50
  keep_last: 2
log:
  every: 20
  grad_norms_every: 200
  grad_norms_group: geometry_decoder
