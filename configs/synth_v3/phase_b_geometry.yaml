# Default-model recipe v3, phase B (issue 27 items 3 and 5): multi-view geometry on hybrid tokens.
# What changes against configs/synth_v2/phase_b_geometry.yaml, and the measurement behind each
# (docs/results.md, "Why the cameras collapse"):
# * The v2 phase-B model's global pointmaps are exactly as far from the GT as its local pointmaps
#   put in their place (held-out mean log-norm error 0.646 vs 0.645): it learned global := local,
#   i.e. the identity pose, and its RRA@15 equals that of identity rotations (30.2 vs 30.0 %).
#   Targets, the reference frame, the augmentations and the camera fit are consistent (tests in
#   tests/test_losses_geometry_online_augmented.py); the sampler does show the evaluated rotations.
# * 11 % of v2 phase B's view-vs-reference targets turn > 90 deg, 8 % 60-90 deg; such pairs share
#   a median 0 % / 9 % of their pixels (GT reprojection) and 20 % of its sequences hold one, many
#   across trajectory jumps (83 of 363 pool scenes read turn > 88 deg between two frames):
#   their pose cannot be read from the images. Here they leave the global term
#   (losses.online.min_reference_overlap) and the pool is a new folder for the jump-free
#   trajectory generator (issue 27 item 4; the pool renders with the generator it ships).
# * Small baselines first: pairs within 15 deg share 74-84 % of their pixels; the largest stride
#   grows from 1 to 4 over the first half of the run (sampler.stride_ramp_items).
# * Gate every 500 steps, before phase C, on held-out scenes (training/overfit.py --steps 0
#   --init <export>): RRA@15 clearly above the identity baseline it prints, and the global error
#   below `global_error_if_global_were_local`. v2 would have failed it.
# * Hybrid encoder tokens (backbone_config.image_tokens): the frozen ImageNet EfficientNet-Lite0's
#   features added to the encoder tokens through a zero-initialised projection. The relative-pose
#   probe (training/probe_pose.py, docs/results.md "Which features know correspondences") finds 61 %
#   correct mutual-NN cell matches with them on held-out pairs against 13 % for the encoder's own tokens
#   (probe RRA@15 76 % vs 34 %); XFeat's dense descriptors reach 34 % (59 %) at this resolution.
#   pano3d train configs/synth_v3/phase_b_geometry.yaml      (--resume continues exactly)
run_dir: runs/synth_v3_phase_b
steps: 4000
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
      backbone_config: {image_tokens: efficientnet_lite0}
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
