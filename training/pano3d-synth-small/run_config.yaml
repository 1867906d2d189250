run_dir: runs/synth_v2_phase_c
steps: 2000
seed: 2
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
    init_from: training/synth_v2/phase_b
    init_head: matching
    model_overrides:
      freeze_encoder: false
      head:
        stem_channels: 32
        dense_aux: true
        image_backbone: efficientnet_lite0
    losses:
      lambda_geo: 10.0
      set_criterion:
        num_points: 1024
        match_num_points: 1024
      two_phase:
        num_update_views: 4
      dense_aux:
        class_weight: 0.5
        embed_weight: 0.5
        depth_weight: 0.0
    pool:
      root: data/synth_pool_v2
      seed: 10000019
      frames: 16
      size:
      - 224
      - 168
      initial_scenes: 2000
      scenes_per_item: 0.25
      window: 4096
    val_data:
      root: data/synth_val_v2
      scenes: 4
      frames: 16
      size:
      - 192
      - 144
      seed: 1000003
    sampler:
      num_frames: 8
      subsample: 1
      min_stride: 1
      max_stride: 2
    transform:
      size:
      - 192
      - 144
      crop: random
      zoom:
      - 1.0
      - 1.25
      hflip: 0.5
      jitter:
        brightness: 0.3
        contrast: 0.3
        saturation: 0.3
        per_frame: true
optim:
  lr: 0.001
  weight_decay: 0.05
  betas:
  - 0.9
  - 0.95
  eps: 1.0e-08
  grad_clip: 1.0
  clip_per_group: true
  groups:
    encoder:
      lr: 5.0e-05
      weight_decay: 0.05
    geometry_decoder:
      lr: 0.0001
      weight_decay: 0.05
    bridge:
      lr: 0.0005
      weight_decay: 0.05
    segmentation:
      lr: 0.001
      weight_decay: 0.05
    image_features:
      lr: 0.0001
      weight_decay: 0.01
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
  warmup_steps: 200
  decay_at:
  - 0.3
  - 0.5
  - 0.7
  - 0.9
  - 0.95
  decay_factor: 0.5
  kind: cosine
  min_factor: 0.05
data:
  batch_size: 2
  num_workers: 1
  shuffle: false
checkpoint:
  every: 100
  keep_last: 2
log:
  every: 20
  grad_norms_every: 200
  grad_norms_group: geometry_decoder
  tensorboard: true
  progress: true
