# Default-model recipe v3, phase C: the paper's joint training (G + S), on phase B2's geometry.
#   python training/export_phase.py runs/synth_v3_phase_b2 training/synth_v3/phase_b2
#   pano3d train configs/synth_v3/phase_c_joint.yaml               (--resume continues exactly)
# Recipe v2's phase C (configs/synth_v2/phase_c_joint.yaml: two-phase memory training, 4 update views
# of 8, the Hungarian set loss, the head's ImageNet branch) with what v3 changed: the backbone carries
# the hybrid encoder tokens and the correspondence bias (both taken from the phase-B2 folder), the
# pool is rendered by the jump-free generator, and views sharing < 5 % with the reference leave the
# global term. Why B2 (session 13, docs/results.md "Phase B2"): its global head still outputs identity
# rotations, but its per-view depth (local error 0.097 at step 2,000, v2 0.153) makes the cameras from
# matches that the shipped folder uses much better (RRA@15 82.4 %, RTA@15 31.0 % against v2's 71.5 /
# 15.0). Gate: the camera protocol with `--cameras matches` and the per-view AbsRel.
run_dir: runs/synth_v3_phase_c
steps: 2000
seed: 2
device: auto
precision: fp32
threads: 1
eval_every: 500
task:
  name: pano3d
  options:
    stage: joint
    model: small
    init_from: training/synth_v3/phase_b2
    init_head: matching
    model_overrides:
      freeze_encoder: false
      head: {stem_channels: 32, dense_aux: true, image_backbone: efficientnet_lite0}
    losses:
      lambda_geo: 10.0
      set_criterion: {num_points: 1024, match_num_points: 1024}
      two_phase: {num_update_views: 4}
      online: {min_reference_overlap: 0.05}
      dense_aux: {class_weight: 0.5, embed_weight: 0.5, depth_weight: 0.0}
    pool:
      root: data/synth_pool_v3
      generator_version: pano3d-synth-2   # bounded turns between frames (issue 27 item 4)
      seed: 10000019
      frames: 16
      size: [224, 168]
      initial_scenes: 512         # rendered where first drawn (about 4 s each, in the loader worker)
      scenes_per_item: 0.125
      window: 4096
    val_data: {root: data/synth_val_v3, scenes: 4, frames: 16, size: [192, 144], seed: 1000003}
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
    encoder: {lr: 5.0e-5, weight_decay: 0.05}
    geometry_decoder: {lr: 1.0e-4, weight_decay: 0.05}
    bridge: {lr: 5.0e-4, weight_decay: 0.05}
    segmentation: {lr: 1.0e-3, weight_decay: 0.05}
    image_features: {lr: 1.0e-4, weight_decay: 0.01}
schedule:
  kind: cosine
  warmup_steps: 200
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
