run_dir: /work/runs/synth_small_stage2
steps: 1400
seed: 0
device: auto
precision: fp32
deterministic: false
threads: 1
init_weights: null
eval_every: 500
export_path: null
find_unused_parameters: false
nonfinite: stop
nonfinite_max_skips: 10
task:
  name: pano3d
  options:
    stage: joint
    model: small
    init_from: training/synth_small_stage1
    losses:
      lambda_geo: 10.0
      set_criterion:
        num_points: 4096
        match_num_points: 4096
      two_phase:
        num_update_views: 4
    train_data:
      root: data/synth_small
      scenes: 96
      frames: 24
      size:
      - 160
      - 160
      seed: 0
      workers: 2
    val_data:
      root: data/synth_small_val
      scenes: 4
      frames: 24
      size:
      - 160
      - 160
      seed: 1000003
    sampler:
      num_frames: 8
      subsample: 1
      min_stride: 1
      max_stride: 2
    transform:
      size:
      - 160
      - 160
      crop: random
    sequences_per_scene: 4
optim:
  lr: 0.0005
  weight_decay: 0.0
  betas:
  - 0.9
  - 0.95
  eps: 1.0e-08
  grad_clip: 1.0
  groups:
    bridge:
      lr: 0.0005
      weight_decay: 0.0
    segmentation:
      lr: 0.0005
      weight_decay: 0.05
    geometry_decoder:
      lr: 1.0e-05
      weight_decay: 0.0
  no_decay_names:
  - pos_embed
  - cls_token
  - mask_token
  - register_tokens
  - query_embed
  - query_feat
  - level_embed
  - camera_token
schedule:
  warmup_steps: 100
  decay_at:
  - 0.3
  - 0.6
  - 0.9
  decay_factor: 0.5
data:
  batch_size: 2
  num_workers: 0
  shuffle: true
checkpoint:
  every: 250
  keep_last: 2
log:
  every: 20
  grad_norms_every: 200
  grad_norms_group: geometry_decoder
  tensorboard: true
  progress: true
