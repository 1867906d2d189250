# Default-model recipe v3, phase B2: phase B's geometry with the correspondence bias (issue 27 item 5).
#   pano3d train configs/synth_v3/phase_b2_correspondence.yaml      (--resume continues exactly)
# Phase B (configs/synth_v3/phase_b_geometry.yaml) learned per-view geometry on the hybrid tokens
# (local error 0.116 against recipe v2's 0.153) but no registration: its memory cross-attention
# puts 6-8 % of a cell's attention on the cell's GT match, uniform attention 8 %, while the frozen
# CNN's cosine similarities alone put 63 % there (training/probe_attention.py, docs/results.md).
# Phase B2 adds beta * cos(CNN cells) to every cross-attention's logits (beta per layer and head,
# from 10, learned; backbone_config.correspondence_bias) and goes on from phase B's weights
# (`training/synth_v3/phase_b1`: training/export_phase.py of phase B's run at step 1,000); the rest of
# phase B's recipe is unchanged. Gate as phase B.
run_dir: runs/synth_v3_phase_b2
steps: 3000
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
    init_from: training/synth_v3/phase_b1
    model_overrides:
      backbone_config: {image_tokens: efficientnet_lite0, correspondence_bias: 10.0}
      freeze_encoder: false
      head: {stem_channels: 32, dense_aux: true}
    losses:
      lambda_geo: 1.0
      online: {min_reference_overlap: 0.05}
      dense_aux: {class_weight: 1.0, embed_weight: 1.0, depth_weight: 0.5}
    pool:
      root: data/synth_pool_v3
      generator_version: pano3d-synth-2   # bounded turns between frames (issue 27 item 4)
      seed: 10000019
      frames: 16
      size: [224, 168]
      initial_scenes: 256         # rendered where first drawn (about 4 s each, in the loader worker)
      scenes_per_item: 0.0625
      window: 4096
    val_data: {root: data/synth_val_v3, scenes: 4, frames: 16, size: [192, 144], seed: 1000003}
    sampler: {num_frames: 4, subsample: 1, min_stride: 1, max_stride: 4, stride_ramp_items: 6000}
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
