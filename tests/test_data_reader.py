"""Scene folder reader: round trip, sample-dict contract, and errors that name the bad file."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from pano3d.data.io import read_ply, write_ply
from pano3d.data.reader import SceneFolder, list_scene_folders, read_sequence
from pano3d.data.sample import SAMPLE_KEYS, check_sample, sample_from_scene
from pano3d.data.synth.generate import generate_scene
from pano3d.data.synth.writer import write_scene
from pano3d.errors import UserError


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    scene = generate_scene(seed=21, frames=4, size=(40, 30), name="scene_0000")
    root = tmp_path_factory.mktemp("data")
    write_scene(scene, root / "scene_0000", mesh_max_edge=0.2)
    return scene, root / "scene_0000"


@pytest.fixture
def copy(written, tmp_path):
    _, folder = written
    target = tmp_path / "scene_0000"
    shutil.copytree(folder, target)
    return target


def test_round_trip_matches_memory(written):
    scene, folder = written
    sample = read_sequence(folder, [3, 1])
    assert list(sample) == list(SAMPLE_KEYS)
    check_sample(sample)
    memory = sample_from_scene(scene, [3, 1])
    assert torch.equal(sample["images"], memory["images"])
    assert torch.equal(sample["semantic"], memory["semantic"])
    assert torch.equal(sample["instance"], memory["instance"])
    assert torch.allclose(sample["depth"], memory["depth"], atol=5e-4)  # millimetre PNG
    assert torch.allclose(sample["camera_poses"], memory["camera_poses"], atol=1e-6)
    assert torch.allclose(sample["intrinsics"], memory["intrinsics"], atol=1e-5)
    assert sample["frame_ids"] == [3, 1] and sample["scene"] == "scene_0000"
    assert sample["images"].min() >= 0 and sample["images"].max() <= 1
    assert len(sample["class_names"]) == len(sample["thing_classes"])
    things = torch.tensor(sample["thing_classes"])
    labelled = sample["instance"] > 0
    assert things[sample["semantic"][labelled]].all()  # instance pixels are things
    assert not things[sample["semantic"][~labelled]].any()


def test_folder_listing_and_mesh(written):
    scene, folder = written
    assert list_scene_folders(folder.parent) == [folder]
    reader = SceneFolder(folder)
    assert reader.frame_ids == [0, 1, 2, 3] and len(reader) == 4
    mesh = reader.read_mesh()
    assert mesh.vertices.shape[1] == 3 and mesh.faces.max() < len(mesh.vertices)
    assert set(np.unique(mesh.instance).tolist()) == {0, *scene.instance_classes}


def test_ply_round_trip(tmp_path):
    fields = {"x": np.arange(3, dtype=np.float32), "y": np.zeros(3, np.float32), "z": np.ones(3, np.float32),
              "label": np.array([1, 2, 3], np.uint16)}  # fmt: skip
    write_ply(tmp_path / "m.ply", fields, np.array([[0, 1, 2]]))
    read, faces = read_ply(tmp_path / "m.ply")
    assert faces.tolist() == [[0, 1, 2]] and read["label"].tolist() == [1, 2, 3]


def _expect(folder, match, frames=None):
    with pytest.raises(UserError, match=match):
        SceneFolder(folder).read(frames)


def test_missing_depth_names_the_file(copy):
    (copy / "depth" / "2.png").unlink()
    _expect(copy, r"depth[/\\]2\.png")


def test_corrupt_png_names_the_file(copy):
    (copy / "label" / "1.png").write_bytes(b"\x89PNG not really")
    _expect(copy, r"label[/\\]1\.png")


def test_mismatched_size_names_the_file(copy):
    from PIL import Image

    Image.fromarray(np.zeros((10, 10), np.uint16)).save(copy / "instance" / "0.png")
    _expect(copy, r"instance[/\\]0\.png is 10x10")


def test_bad_pose_names_the_file(copy):
    (copy / "pose" / "3.txt").write_text("1 2 3\n")
    _expect(copy, r"pose[/\\]3\.txt: expected 16 numbers")
    (copy / "pose" / "3.txt").write_text(" ".join(["2"] * 16))
    _expect(copy, r"pose[/\\]3\.txt: not a rigid")
    (copy / "pose" / "3.txt").write_text(" ".join(["-inf"] * 16))
    _expect(copy, r"pose[/\\]3\.txt: contains non-finite")


def test_unknown_instance_and_label_ids(copy):
    from PIL import Image

    Image.fromarray(np.full((30, 40), 999, np.uint16)).save(copy / "instance" / "1.png")
    _expect(copy, r"instance[/\\]1\.png: instance ids \[999\]")
    Image.fromarray(np.full((30, 40), 500, np.uint16)).save(copy / "label" / "2.png")
    _expect(copy, r"label[/\\]2\.png: label 500", frames=[2])


def test_instance_and_label_that_disagree(copy):
    from PIL import Image

    visible = int(np.asarray(Image.open(copy / "instance" / "0.png")).max())
    meta = json.loads((copy / "meta.json").read_text())
    entry = next(e for e in meta["instances"] if e["id"] == visible)
    entry["class_id"] = (entry["class_id"] + 1) % len(meta["class_names"])
    (copy / "meta.json").write_text(json.dumps(meta))
    _expect(copy, r"instance[/\\]0\.png and .*label[/\\]0\.png disagree", frames=[0])


def test_bad_meta_and_missing_frames(copy, tmp_path):
    meta = json.loads((copy / "meta.json").read_text())
    (copy / "color" / "3.png").unlink()
    with pytest.raises(UserError, match="3 colour images but meta.json says 4"):
        SceneFolder(copy)
    (copy / "meta.json").write_text("{not json")
    with pytest.raises(UserError, match="meta.json: invalid JSON"):
        SceneFolder(copy)
    del meta["class_names"]
    (copy / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match=r"missing keys \['class_names'\]"):
        SceneFolder(copy)
    with pytest.raises(UserError, match="does not exist"):
        SceneFolder(tmp_path / "nowhere")
    assert list_scene_folders(tmp_path / "scene_0000" / "color") == []


def test_unknown_frame_id(written):
    _, folder = written
    with pytest.raises(UserError, match="no frame 9"):
        read_sequence(folder, [0, 9])


def test_check_sample_rejects_wrong_dtype(written):
    sample = read_sequence(written[1], [0])
    sample["semantic"] = sample["semantic"].int()
    with pytest.raises(ValueError, match="'semantic'"):
        check_sample(sample)


def test_training_and_evaluation_read_the_same_frames_depths_and_intrinsics(copy):
    """One reader: a depth scale other than 1000 and colour / depth intrinsics that differ (as in every
    real ScanNet scene) reach training (`SceneFolder`) and evaluation (`read_scene`) alike."""
    from pano3d.data.io import read_uint_png, write_matrix_txt, write_png
    from pano3d.eval.dataset_io import read_scene

    meta = json.loads((copy / "meta.json").read_text())
    meta["depth_scale"] = 4000.0
    (copy / "meta.json").write_text(json.dumps(meta))
    for path in (copy / "depth").glob("*.png"):  # the same metres at 4000 units per metre
        metres = read_uint_png(path) / 1000.0
        write_png(path, np.clip(np.round(metres * 4000), 0, 65535).astype(np.uint16))
    k_color = np.diag([50.0, 50.0, 1.0])
    k_color[:2, 2] = [19.5, 14.5]
    k_depth = k_color.copy()
    k_depth[0, 0] = k_depth[1, 1] = 44.0
    for path in (copy / "intrinsic").glob("*.txt"):
        path.unlink()
    for name, k in (("intrinsic_color.txt", k_color), ("intrinsic_depth.txt", k_depth)):
        matrix = np.eye(4)
        matrix[:3, :3] = k
        write_matrix_txt(copy / "intrinsic" / name, matrix)  # 4x4, as ScanNet writes them

    sample = SceneFolder(copy).read()
    gt = read_scene(copy)
    assert [str(i) for i in sample["frame_ids"]] == list(gt.frame_names) == ["0", "1", "2", "3"]
    np.testing.assert_array_equal(sample["depth"].numpy().astype(np.float64), gt.depth.astype(np.float32))
    assert 0.5 < float(np.median(gt.depth[gt.depth > 0])) < 10  # metres, not quarter-millimetres
    np.testing.assert_allclose(sample["intrinsics"].numpy(), gt.intrinsics, atol=1e-6)
    np.testing.assert_allclose(gt.intrinsics, np.repeat(k_depth[None], 4, 0))  # the depth grid's K
    np.testing.assert_allclose(sample["camera_poses"].numpy(), gt.poses, atol=1e-6)
