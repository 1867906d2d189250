# Paper-scale recipe (runs here at toy scale: docs/training.md): Pano3D on Pi3 (all-to-all), ScanNet++ top-100 classes.
# Paper Sec. 4.1 / Appendix A: 8 accelerators × batch 1, AdamW, clip 1.0, 3000 warm-up steps,
# multiplicative decays between 30 % and 95 %, 50k steps, 378×518 images, 200 queries,
# 15-frame sequences from every 20th DSLR frame with stride 1–4, frozen encoder.
#   torchrun --nproc_per_node 8 -m pano3d train configs/paper_pi3_scannetpp.yaml
run_dir: runs/paper_pi3_scannetpp
steps: 50000
seed: 0
device: auto
precision: auto
eval_every: 5000
task:
  name: pano3d
  options:
    stage: joint
    model: paper_pi3
    model_overrides: {head: {num_queries: 200}}   # the paper trains 200 queries on ScanNet++
    init_from: weights/pi3   # converted official backbone weights (pano3d convert)
    losses: {lambda_geo: 10.0}
    real_data:                     # pano3d.data.real.RealDataConfig; relative files are inside root
      dataset: scannetpp
      root: data/scannetpp         # PanSt3R's preprocess_scannetpp.py output + splits/ (docs/data_format.md §5)
      split_file: splits/nvs_sem_train.txt
      num_frames: 15
      min_stride: 1
      max_stride: 4
      scannetpp:
        layout: panst3r            # DSLR images, rendered depth and panoptic PNGs of PanSt3R's tool
        device: dslr
        frame_step: 20
    real_val_data:                 # validation (eval_every): the val split, same sampling
      dataset: scannetpp
      root: data/scannetpp
      split_file: splits/nvs_sem_val.txt
      num_frames: 15
      min_stride: 1
      max_stride: 4
      scannetpp:
        layout: panst3r
        device: dslr
        frame_step: 20
    # applies to real_data too: resize + random crop to 518x378 (multiples of Pi3's 14-pixel patch)
    # and colour jitter (validation: the same size, centre crop, no jitter)
    transform: {size: [518, 378], crop: random, jitter: {brightness: 0.3, contrast: 0.3, saturation: 0.3}}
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
  batch_size: 1
  num_workers: 4
checkpoint:
  every: 1000
  keep_last: 3
log:
  every: 50
  grad_norms_every: 500
  grad_norms_group: geometry_decoder
