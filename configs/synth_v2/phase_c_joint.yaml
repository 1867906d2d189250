# Default-model recipe v2, phase C: the paper's joint training (G + S) with the mask decoder.
#   python training/export_phase.py runs/synth_v2_phase_b training/synth_v2/phase_b
#   pano3d train configs/synth_v2/phase_c_joint.yaml               (--resume continues exactly)
# L = lambda_geo * L_geo + L_sem (+ the dense auxiliary losses), two-phase memory training (4 update
# views of 8), the Hungarian set loss on 1024 points per mask, the head at 1e-3 with warm-up, one
# clipping norm per parameter group; the encoder keeps training slowly (the paper freezes a
# pretrained one; ours has seen only phases A and B). The head adds the ImageNet EfficientNet-Lite0
# branch (`head.image_backbone`): a frozen-feature probe of it reached 41 % held-out dense mIoU where
# the phase-A encoder's own dense head stopped at 19.9 % (docs/results.md); the phase-B head tensors
# are kept (init_head: matching) and the branch's projections start at zero.
run_dir: runs/synth_v2_phase_c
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
