# Smoke / test recipe: the toy regression task, a few seconds on one CPU core.
#   pano3d train configs/tiny.yaml run_dir=runs/tiny
run_dir: runs/tiny
steps: 40
seed: 0
device: cpu
precision: fp32
deterministic: true
threads: 1
eval_every: 20
task:
  name: toy
  options:
    num_samples: 64
    val_samples: 16
    hidden: 16
    dropout: 0.1
optim:
  lr: 1.0e-2
  weight_decay: 0.0
  grad_clip: 1.0
  groups:
    bridge: {lr: 1.0e-2, weight_decay: 0.0}
    geometry_decoder: {lr: 1.0e-2, weight_decay: 0.0}
    segmentation: {lr: 1.0e-2, weight_decay: 0.05}
schedule:
  warmup_steps: 5
  decay_at: [0.5, 0.8]
  decay_factor: 0.3
data:
  batch_size: 8
checkpoint:
  every: 10
  keep_last: 2
log:
  every: 5
  grad_norms_every: 10
  grad_norms_group: geometry_decoder
  progress: false
