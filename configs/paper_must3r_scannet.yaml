# Paper-scale recipe (runs here at toy scale: docs/training.md): Pano3D on MUSt3R (online memory), ScanNet 20 classes.
# Paper Sec. 4.1 / Appendix A: 8 accelerators × batch 1, AdamW, clip 1.0, 3000 warm-up steps then
# multiplicative decay between 30 % and 95 % of training, 30k steps (50k for ScanNet200: set
# task.options.real_data.dataset=scannet200, steps=50000), 384×512 images, 15-frame sequences from every
# 20th frame with stride 1–4, colour jitter, frozen encoder, segmentation weight decay 0.05.
#   torchrun --nproc_per_node 8 -m pano3d train configs/paper_must3r_scannet.yaml
# The paper gives lr 1e-4 for every group; the decay factor (0.5) and the exact decay points are
# not stated and are our choice.
run_dir: runs/paper_must3r_scannet
steps: 30000
seed: 0
device: auto
precision: auto                    # bf16 where supported
eval_every: 2500
task:
  name: pano3d
  options:
    stage: joint
    model: paper_must3r
    init_from: weights/must3r_512   # converted official backbone weights (pano3d convert)
    losses: {lambda_geo: 10.0}
    real_data:                     # pano3d.data.real.RealDataConfig; relative files are inside root
      dataset: scannet
      root: data/scannet           # SensReader exports + label-filt/ instance-filt/ (docs/data_format.md §5)
      split_file: scannetv2_train.txt
      num_frames: 15
      min_stride: 1
      max_stride: 4
      scannet:
        classes: scannet20
        label_source: raw
        label_map_tsv: scannetv2-labels.combined.tsv
        frame_step: 20
    real_val_data:                 # validation (eval_every): the val split, same sampling
      dataset: scannet
      root: data/scannet
      split_file: scannetv2_val.txt
      num_frames: 15
      min_stride: 1
      max_stride: 4
      scannet:
        classes: scannet20
        label_source: raw
        label_map_tsv: scannetv2-labels.combined.tsv
        frame_step: 20
    # applies to real_data too: resize + random crop to 512x384 and colour jitter (validation: the same
    # size, centre crop, no jitter); the exported model records 512 as its img_size
    transform: {size: [512, 384], crop: random, jitter: {brightness: 0.3, contrast: 0.3, saturation: 0.3}}
optim:
  lr: 1.0e-4
  weight_decay: 0.0
  betas: [0.9, 0.95]
  grad_clip: 1.0
  groups:
    bridge: {lr: 1.0e-4, weight_decay: 0.0}
    segmentation: {lr: 1.0e-4, weight_decay: 0.05}
    geometry_decoder: {lr: 1.0e-4, weight_decay: 0.0}
schedule:
  warmup_steps: 3000
  decay_at: [0.3, 0.5, 0.7, 0.9, 0.95]
  decay_factor: 0.5
data:
  batch_size: 1                    # per process; 8 processes = the paper's global batch 8
  num_workers: 4
checkpoint:
  every: 1000
  keep_last: 3
log:
  every: 50
  grad_norms_every: 500
  grad_norms_group: geometry_decoder
