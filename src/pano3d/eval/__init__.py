"""Evaluation: ScanNet instance AP and semantic IoU, depth, voxel mIoU, panoptic quality, the UNITE / IGGT /
PQ protocols, the official ScanNet file formats and report merging. See docs/evaluation.md."""
