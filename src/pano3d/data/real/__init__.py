"""Readers of real datasets (ScanNet / ScanNet200, ScanNet++, HyperSim) into the common sample dict.

    dataset = build_real_dataset(RealDataConfig(dataset="scannet", root=Path("data/scannet"),
                                                scannet=ScanNetConfig(label_map_tsv=Path("...tsv"))))

Each scene class is a `SceneSource` (`name`, `frame_ids`, `read(frame_ids) -> sample dict`) for
`pano3d.data.dataset.SequenceDataset`; layouts are described in each module.
"""

from pano3d.data.real.dataset import RealDataConfig, build_real_dataset, real_scenes
from pano3d.data.real.hypersim import HypersimConfig, HypersimScene, hypersim_scenes
from pano3d.data.real.scannet import ScanNetConfig, ScanNetScene, scannet_scenes
from pano3d.data.real.scannetpp import ScanNetPPConfig, ScanNetPPScene, scannetpp_scenes

__all__ = [
    "HypersimConfig",
    "HypersimScene",
    "RealDataConfig",
    "ScanNetConfig",
    "ScanNetPPConfig",
    "ScanNetPPScene",
    "ScanNetScene",
    "build_real_dataset",
    "hypersim_scenes",
    "real_scenes",
    "scannet_scenes",
    "scannetpp_scenes",
]
