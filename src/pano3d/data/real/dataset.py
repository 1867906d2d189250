"""One config for the real datasets -> a `SequenceDataset` with the paper's sampling.

Frames are thinned in the reader (`frame_step`: every 20th for ScanNet / ScanNet++, every 2nd for
HyperSim), then each item is a `num_frames`-frame sequence (15) with a random start and a random
stride in [min_stride, max_stride] (1–4), drawn from (seed, epoch, index) so training resumes
exactly (`pano3d.data.sampler`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pano3d.data.dataset import SequenceDataset
from pano3d.data.real.hypersim import HypersimConfig, hypersim_scenes
from pano3d.data.real.scannet import ScanNetConfig, scannet_scenes
from pano3d.data.real.scannetpp import ScanNetPPConfig, scannetpp_scenes
from pano3d.data.sampler import SequenceSamplerConfig
from pano3d.data.transforms import TransformConfig
from pano3d.errors import UserError


@dataclass
class RealDataConfig:
    """A relative `split_file`, `scannet.label_map_tsv` or `scannetpp.semantics_root` is a path inside
    `root` (as the official downloads place them), so a recipe moves to other data with `root` alone."""

    dataset: Literal["scannet", "scannet200", "scannetpp", "hypersim"] = "scannet"
    root: Path = Path("data/scannet")
    split_file: Path | None = None  # one scene name per line (e.g. scannetv2_train.txt); None = all
    num_frames: int = 15
    min_stride: int = 1
    max_stride: int = 4
    sequences_per_scene: int = 1
    seed: int = 0
    scannet: ScanNetConfig = field(default_factory=ScanNetConfig)  # also used by scannet200
    scannetpp: ScanNetPPConfig = field(default_factory=ScanNetPPConfig)
    hypersim: HypersimConfig = field(default_factory=HypersimConfig)
    transform: TransformConfig | None = None


def read_split_file(path: Path) -> list[str]:
    if not Path(path).is_file():
        raise UserError(f"config key 'split_file': {path} not found")
    names = [line.strip() for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]
    if not names:
        raise UserError(f"split file {path} lists no scenes")
    return names


def in_root(root: Path, path: Path | None) -> Path | None:
    """`path` if absolute (or None), else `root / path`."""
    return None if path is None else Path(root) / path


def real_scenes(cfg: RealDataConfig) -> list:
    """The scene sources of `cfg.dataset` under `cfg.root` (optionally only the split's scenes)."""
    names = read_split_file(in_root(cfg.root, cfg.split_file)) if cfg.split_file is not None else None
    if cfg.dataset in ("scannet", "scannet200"):
        classes = "scannet200" if cfg.dataset == "scannet200" else cfg.scannet.classes
        tsv = in_root(cfg.root, cfg.scannet.label_map_tsv)
        scannet = dataclasses.replace(cfg.scannet, classes=classes, label_map_tsv=tsv)
        return scannet_scenes(cfg.root, scannet, names)
    if cfg.dataset == "scannetpp":
        semantics = in_root(cfg.root, cfg.scannetpp.semantics_root)
        return scannetpp_scenes(cfg.root, dataclasses.replace(cfg.scannetpp, semantics_root=semantics), names)
    return hypersim_scenes(cfg.root, cfg.hypersim, names)


def build_real_dataset(cfg: RealDataConfig) -> SequenceDataset:
    """A `SequenceDataset` over the real scenes, sequences as in the paper (Appendix A)."""
    sampler = SequenceSamplerConfig(
        num_frames=cfg.num_frames,
        subsample=1,
        min_stride=cfg.min_stride,
        max_stride=cfg.max_stride,
        seed=cfg.seed,
    )
    return SequenceDataset(real_scenes(cfg), sampler, cfg.transform, cfg.sequences_per_scene)
