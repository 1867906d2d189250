run_dir: /work/runs/synth_small_stage1
steps: 2000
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
    stage: geometry
    model: small
    model_overrides:
      freeze_encoder: false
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
  lr: 0.0003
  weight_decay: 0.05
  betas:
  - 0.9
  - 0.95
  eps: 1.0e-08
  grad_clip: 1.0
  groups:
    geometry_decoder:
      lr: 0.0003
      weight_decay: 0.05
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
  - 0.5
  - 0.8
  - 0.95
  decay_factor: 0.5
data:
  batch_size: 2
  num_workers: 0
  shuffle: true
checkpoint:
  every: 500
  keep_last: 2
log:
  every: 20
  grad_norms_every: 0
  grad_norms_group: ''
  tensorboard: true
  progress: true
