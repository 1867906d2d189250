# Default-model recipe v2, phase A: dense pretraining of the encoder of a from-scratch small model.
#   pano3d train configs/synth_v2/phase_a_dense.yaml            (--resume continues exactly)
# Frames from a rolling procedural pool that grows with the step (thousands of scenes, rendered
# on the DataLoader worker's core), random zoom / crop / flip / per-frame colour jitter. Encoder
# only (the geometry decoder is not run; F_i = 0): encoder -> bridge + pixel stem -> stride-4 mask
# features -> per-pixel class CE against the text matrix, discriminative instance embedding and
# scale-invariant log depth. Not in the paper (it starts from a pretrained MUSt3R); see
# docs/results.md for why and for the gates.
run_dir: runs/synth_v2_phase_a
steps: 3000
seed: 0
device: auto
precision: fp32          # measured on each CPU kind before choosing (docs/performance.md)
threads: 1
eval_every: 500
task:
  name: pano3d
  options:
    stage: dense
    dense_encoder_only: true
    model: small
    model_overrides:
      freeze_encoder: false
      head: {stem_channels: 32, dense_aux: true}
    losses:
      dense_aux: {class_weight: 1.0, embed_weight: 1.0, depth_weight: 1.0}
    pool:
      root: data/synth_pool_v2
      generator_version: pano3d-synth-1   # recipe v2 was trained on generator 1's scenes (kept reproducible)
      seed: 10000019
      frames: 16
      size: [224, 168]
      initial_scenes: 64
      scenes_per_item: 0.0625      # one new scene every 16 sequences (every 2 steps)
      window: 4096
    val_data: {root: data/synth_val_v2, scenes: 4, frames: 16, size: [192, 144], seed: 1000003}
    sampler: {num_frames: 2, subsample: 1, min_stride: 1, max_stride: 4}
    transform:
      size: [192, 144]
      crop: random
      zoom: [1.0, 1.35]
      hflip: 0.5
      jitter: {brightness: 0.3, contrast: 0.3, saturation: 0.3, per_frame: true}
optim:
  lr: 1.0e-3
  weight_decay: 0.05
  grad_clip: 1.0
  clip_per_group: true
schedule:
  kind: cosine
  warmup_steps: 300
  min_factor: 0.02
data:
  batch_size: 8
  num_workers: 1
  shuffle: false
checkpoint:
  every: 250
  keep_last: 2
log:
  every: 20
