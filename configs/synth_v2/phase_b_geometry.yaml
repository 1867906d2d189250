# Default-model recipe v2, phase B: multi-view geometry on top of the phase-A encoder.
#   python training/export_phase.py runs/synth_v2_phase_a training/synth_v2/phase_a
#   pano3d train configs/synth_v2/phase_b_geometry.yaml           (--resume continues exactly)
# The geometry decoder and the pointmap head (untrained so far) learn the MUSt3R loss on 4-view
# sequences in one update pass, the encoder goes on at a lower learning rate, and the dense losses
# now read E + F through the bridge, so the semantic features are kept while F joins them.
run_dir: runs/synth_v2_phase_b
steps: 1500
seed: 1
device: auto
precision: fp32
threads: 1
eval_every: 500
task:
  name: pano3d
  options:
    stage: dense
    dense_encoder_only: false
    model: small
    init_from: training/synth_v2/phase_a
    model_overrides:
      freeze_encoder: false
      head: {stem_channels: 32, dense_aux: true}
    losses:
      lambda_geo: 1.0
      dense_aux: {class_weight: 1.0, embed_weight: 1.0, depth_weight: 0.5}
    pool:
      root: data/synth_pool_v2
      generator_version: pano3d-synth-1   # recipe v2 was trained on generator 1's scenes (kept reproducible)
      seed: 10000019
      frames: 16
      size: [224, 168]
      initial_scenes: 1500          # the pool phase A left (it grows on from there)
      scenes_per_item: 0.125
      window: 4096
    val_data: {root: data/synth_val_v2, scenes: 4, frames: 16, size: [192, 144], seed: 1000003}
    sampler: {num_frames: 4, subsample: 1, min_stride: 1, max_stride: 3}
    transform:
      size: [192, 144]
      crop: random
      zoom: [1.0, 1.35]
      hflip: 0.5
      jitter: {brightness: 0.3, contrast: 0.3, saturation: 0.3, per_frame: true}
optim:
  lr: 5.0e-4
  weight_decay: 0.05
  grad_clip: 1.0
  clip_per_group: true
  groups:
    encoder: {lr: 1.0e-4, weight_decay: 0.05}
    geometry_decoder: {lr: 5.0e-4, weight_decay: 0.05}
    bridge: {lr: 3.0e-4, weight_decay: 0.05}
schedule:
  kind: cosine
  warmup_steps: 150
  min_factor: 0.05
data:
  batch_size: 4
  num_workers: 1
  shuffle: false
checkpoint:
  every: 100
  keep_last: 2
log:
  every: 20
