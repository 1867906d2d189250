"""`pano3d synth --layout scannet | scannetpp` writes what the real-data readers read, consistently with the
generated scenes (depth, poses, K, classes, objects), shared ScanNet intrinsics included."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pano3d.classes import load_class_set
from pano3d.data.real import RealDataConfig, build_real_dataset
from pano3d.data.real.scannet import ScanNetConfig, scannet_scenes
from pano3d.data.real.scannetpp import ScanNetPPConfig, scannetpp_scenes
from pano3d.data.synth import layouts, layouts_scannetpp
from pano3d.data.synth.generate import generate_scene, scene_seed
from pano3d.data.synth.writer import generate_dataset, write_layout_scene

SIZE = (40, 30)


def _zooming_index(frames: int = 6) -> int:
    """The first scene index of dataset seed 0 whose focal length changes over the frames."""
    for index in range(40):
        scene = generate_scene(scene_seed(0, index), frames, SIZE, name="probe")
        if not np.allclose(scene.intrinsics, scene.intrinsics[:1]):
            return index
    raise AssertionError("no zooming scene among the first 40")


def _lift(depth: np.ndarray, k: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(H, W) z-depth -> (M, 3) world points of the valid pixels."""
    v, u = np.nonzero(depth > 0)
    rays = np.linalg.inv(k) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    camera = rays * depth[v, u]
    return (pose[:3, :3] @ camera + pose[:3, 3:4]).T


def test_scannet_layout_reads_back_with_shared_intrinsics(tmp_path):
    index = _zooming_index()
    # generator v1: the frame at the longest focal of this scene sees both wall and floor (checked below)
    scene = generate_scene(scene_seed(0, index), 6, SIZE, name="probe", version="pano3d-synth-1")
    layouts.write_scannet_scene(scene, tmp_path / "scene0000_00")
    layouts.write_dataset_files(tmp_path, "scannet", ["scene0000_00"], 1)
    cfg = ScanNetConfig(label_map_tsv=tmp_path / "scannetv2-labels.combined.tsv", frame_step=1)
    (reader,) = scannet_scenes(tmp_path, cfg, ["scene0000_00"])
    assert reader.frame_ids == list(range(6))
    sample = reader.read(list(range(6)))
    k = sample["intrinsics"][0].double().numpy()
    longest = int(np.argmax(scene.intrinsics[:, 0, 0]))
    np.testing.assert_allclose(k, scene.intrinsics[longest], rtol=1e-6)
    for i in range(6):
        np.testing.assert_allclose(sample["intrinsics"][i].double().numpy(), k, rtol=1e-6)
        pose = sample["camera_poses"][i].double().numpy()
        np.testing.assert_allclose(pose, scene.camera_poses[i], atol=1e-6)
        # every pixel of the re-imaged frame lifts onto the generated frame's own surface points
        depth = sample["depth"][i].double().numpy()
        got = _lift(depth, k, scene.camera_poses[i])
        original = _lift(scene.depth[i].astype(np.float64), scene.intrinsics[i], scene.camera_poses[i])
        distance, _ = cKDTree(original).query(got)
        bound = depth[depth > 0] / scene.intrinsics[i][0, 0] * 1.5 + 2e-3  # half a pixel + mm rounding
        assert (distance <= bound).mean() > 0.99, i
    # classes: the frame at the longest focal is written unchanged, so its labels map exactly
    scannet20 = load_class_set("scannet20")
    expected = np.full(len(scene.class_names) + 1, -1)
    for c, name in enumerate(scene.class_names):
        nyu40 = layouts.SCANNET_CLASSES[name][2]
        expected[c] = scannet20.ids.index(nyu40) if nyu40 in scannet20.ids else -1
    semantic = sample["semantic"][longest].numpy()
    np.testing.assert_array_equal(semantic, expected[scene.semantic[longest]])
    assert set(scannet20.names[c] for c in np.unique(semantic) if c >= 0) >= {"wall", "floor"}
    instance = sample["instance"][longest].numpy()
    things = np.asarray(scannet20.thing_mask + (False,))[semantic]
    assert (instance[~things] == 0).all() and (instance[things] > 0).all()
    for object_id in np.unique(instance[instance > 0]):  # one object, one class
        assert len(np.unique(semantic[instance == object_id])) == 1


def _constant_focal_index(frames: int = 5) -> int:
    for index in range(40):
        scene = generate_scene(scene_seed(0, index), frames, SIZE, name="probe")
        if np.allclose(scene.intrinsics, scene.intrinsics[:1]):
            return index
    raise AssertionError("no scene without zoom among the first 40")


SCANNETPP = {  # --layout -> reader config
    "scannetpp": {"layout": "panst3r"},
    "scannetpp-nerfstudio": {"layout": "nerfstudio"},
    "scannetpp-toolkit": {"layout": "toolkit", "device": "iphone", "semantics_root": "semantic_2d"},
}


@pytest.mark.parametrize("layout", sorted(SCANNETPP))
def test_scannetpp_layouts_read_back_exactly(tmp_path, layout):
    scene = generate_scene(scene_seed(0, _constant_focal_index()), 5, SIZE, name="probe")
    write_layout_scene(layout, scene, tmp_path / "0a0b0c0d0e")
    cfg = ScanNetPPConfig(frame_step=1, **SCANNETPP[layout])
    if cfg.semantics_root is not None:  # the toolkit's 2D semantics, written next to the scenes
        cfg.semantics_root = tmp_path / cfg.semantics_root
    (reader,) = scannetpp_scenes(tmp_path, cfg)
    sample = reader.read(list(range(5)))
    np.testing.assert_allclose(sample["intrinsics"].double().numpy(), scene.intrinsics, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(sample["camera_poses"].double().numpy(), scene.camera_poses, atol=1e-5)
    np.testing.assert_allclose(sample["depth"].numpy(), scene.depth, atol=6e-4)  # millimetres
    names = load_class_set("scannetpp100").names
    semantic = sample["semantic"].numpy()
    for c, name in enumerate(scene.class_names):
        target = layouts_scannetpp.SCANNETPP_CLASSES[name]
        assert (semantic[scene.semantic == c] == (names.index(target) if target else -1)).all(), name
    assert (semantic[scene.semantic < 0] == -1).all()
    things = scene.instance > 0
    instance = sample["instance"].numpy()
    np.testing.assert_array_equal(instance[things], scene.instance[things])  # thing ids survive


def test_scannet_25k_layout_has_frame_local_instances(tmp_path):
    scene = generate_scene(scene_seed(0, _constant_focal_index()), 4, SIZE, name="probe")
    write_layout_scene("scannet-25k", scene, tmp_path / "scene0000_00")
    (reader,) = scannet_scenes(tmp_path, ScanNetConfig(frame_step=1, layout="auto"))
    assert reader.layout.name == "frames_25k" and reader.frame_ids == [0, 100, 200, 300]
    sample = reader.read(reader.frame_ids)
    np.testing.assert_allclose(sample["camera_poses"].double().numpy(), scene.camera_poses, atol=1e-6)
    scannet20 = load_class_set("scannet20")
    for i in range(4):  # the same objects as the scene, under the 25k encoding's frame-local ids
        semantic, instance = sample["semantic"][i].numpy(), sample["instance"][i].numpy()
        things = scene.instance[i] > 0
        kept = things & (semantic >= 0) & np.asarray(scannet20.thing_mask + (False,))[semantic]
        for object_id in np.unique(scene.instance[i][kept]):
            assert len(np.unique(instance[kept & (scene.instance[i] == object_id)])) == 1
        assert len(np.unique(instance[kept])) == len(np.unique(scene.instance[i][kept]))


def test_cli_layout_names_are_the_writer_layouts():
    from pano3d.cli.synth import LAYOUT_NAMES

    assert set(LAYOUT_NAMES) == set(layouts.LAYOUTS)


@pytest.mark.parametrize("layout", ["scannet", "scannetpp"])
def test_generated_dataset_has_split_files_and_trains_through_the_real_reader(tmp_path, layout):
    names = generate_dataset(tmp_path, scenes=3, frames=4, size=SIZE, layout=layout, progress=False)
    if layout == "scannet":
        assert names == ["scene0000_00", "scene0001_00", "scene0002_00"]
        split = tmp_path / "scannetv2_train.txt"
        assert (tmp_path / "scannetv2_val.txt").read_text().split() == ["scene0002_00"]
        tsv = str(tmp_path / "scannetv2-labels.combined.tsv")
        extra = {"scannet": {"label_map_tsv": tsv, "frame_step": 1}}
    else:
        split = tmp_path / "splits" / "nvs_sem_train.txt"
        assert (tmp_path / "splits" / "nvs_sem_val.txt").read_text().split() == [names[-1]]
        extra = {"scannetpp": {"layout": "panst3r", "frame_step": 1}}
    assert split.read_text().split() == names[:2]
    from pano3d.config import from_dict

    cfg = from_dict(RealDataConfig, {"dataset": layout, "root": str(tmp_path), "split_file": str(split),
                                     "num_frames": 3, "max_stride": 1, **extra})  # fmt: skip
    dataset = build_real_dataset(cfg)
    assert len(dataset) == 2
    sample = dataset[0]
    assert sample["images"].shape == (3, 3, SIZE[1], SIZE[0])
    assert (sample["semantic"] >= 0).float().mean() > 0.5
