import json

import numpy as np
import pytest
from PIL import Image

from pano3d.cli.main import main
from pano3d.errors import UserError
from pano3d.eval.dataset_io import read_prediction, read_scene
from pano3d.eval.protocols import IggtOptions, UniteOptions, cameras_scene, iggt_scene, pq_scene, unite_scene
from pano3d.eval.report import PROTOCOLS, build_report
from pano3d.eval.scene import ScenePrediction
from pano3d.geometry.arrays import lift_depth
from test_eval_protocols import make_plane_scene, perfect_prediction


def _write_ply(path, vertices, labels, instances):
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\nproperty ushort label\nproperty int instance\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    rows = np.zeros(
        len(vertices), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "<u2"), ("instance", "<i4")]
    )
    rows["x"], rows["y"], rows["z"] = vertices.T
    rows["label"], rows["instance"] = labels, instances
    path.write_bytes(header.encode() + rows.tobytes())


def write_scene(root, gt):
    """The procedural / ScanNet-like layout read by `pano3d eval --data` (labels stored as id + 1)."""
    folder = root / gt.name
    for sub in ("depth", "pose", "intrinsic", "label", "instance"):
        (folder / sub).mkdir(parents=True)
    for i, frame in enumerate(gt.frame_names):
        Image.fromarray(np.round(gt.depth[i] * 1000).astype(np.uint16)).save(
            folder / "depth" / f"{frame}.png"
        )
        np.savetxt(folder / "pose" / f"{frame}.txt", gt.poses[i])
        np.savetxt(folder / "intrinsic" / f"{frame}.txt", gt.intrinsics[i])
        Image.fromarray((gt.semantic[i] + 1).astype(np.uint8)).save(folder / "label" / f"{frame}.png")
        Image.fromarray(gt.instance[i].astype(np.uint16)).save(folder / "instance" / f"{frame}.png")
    _write_ply(folder / f"{gt.name}_labels.ply", gt.mesh_vertices, gt.vertex_semantic + 1, gt.vertex_instance)
    meta = {"class_names": list(gt.class_names), "thing_classes": [gt.class_names[i] for i in gt.thing_ids]}
    (folder / "meta.json").write_text(json.dumps(meta))
    return folder


def write_prediction(root, gt, pred):
    """`<pred>/<scene>/predictions.npz` in the `pano3d predict` layout (class indices, mask logits)."""
    folder = root / gt.name
    folder.mkdir(parents=True)
    semantic = pred.class_probs.argmax(-1)
    stuff = [c for c in gt.class_ids if c not in gt.thing_ids]  # one query per stuff class, as the model has
    masks = np.concatenate([pred.mask_probs, np.stack([semantic == c for c in stuff]).astype(np.float32)])
    classes = np.r_[pred.query_classes, stuff]
    scores = np.r_[pred.query_scores, [0.4] * len(stuff)]
    class_logits = np.full((len(classes), len(gt.class_ids) + 1), -10.0)
    class_logits[np.arange(len(classes)), classes] = 10.0
    np.savez(
        folder / "predictions.npz",
        semantic=semantic.astype(np.int32)[::-1], instance=pred.instance.astype(np.int32)[::-1],
        class_names=np.array(gt.class_names), frame_names=np.array(gt.frame_names)[::-1],
        query_mask_logits=np.where(masks > 0.5, 10.0, -10.0).astype(np.float16)[:, ::-1],
        query_class_logits=class_logits.astype(np.float32), query_scores=scores.astype(np.float32),
        points=pred.points[::-1].astype(np.float32), confidence=np.ones(gt.depth.shape, np.float32)[::-1],
        camera_poses=gt.poses[::-1].astype(np.float32),
    )  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalcli")
    for k, frames in enumerate((3, 2, 4)):
        gt = make_plane_scene(frames=frames, name=f"scene{k}")
        write_scene(root / "data", gt)
        pred = perfect_prediction(gt)
        if k == 1:
            pred.class_probs = np.roll(pred.class_probs, 1, axis=-1)  # one bad scene
        write_prediction(root / "pred", gt, pred)
    return root


def _eval(args):
    assert main(["eval", "--quiet", *args]) == 0


def test_reader_round_trip(dataset):
    gt = read_scene(dataset / "data" / "scene0")
    reference = make_plane_scene(frames=3, name="scene0")
    np.testing.assert_allclose(gt.depth, reference.depth)
    np.testing.assert_array_equal(gt.semantic, reference.semantic)
    np.testing.assert_array_equal(gt.vertex_instance, reference.vertex_instance)
    assert gt.thing_ids == (2, 3) and gt.class_names == reference.class_names
    pred, frames = read_prediction(dataset / "pred" / "scene0" / "predictions.npz", gt)
    np.testing.assert_array_equal(frames, [2, 1, 0])
    np.testing.assert_allclose(pred.depth, gt.depth[::-1], rtol=1e-5)  # derived from points and poses
    assert pred.mask_probs.shape[0] == len(pred.query_scores) and pred.class_probs.shape[-1] == 4


def test_cli_equals_library_and_shards_merge_exactly(dataset, tmp_path):
    single = tmp_path / "single.json"
    _eval(["--data", str(dataset / "data"), "--pred", str(dataset / "pred"), "-o", str(single)])
    report = json.loads(single.read_text())
    assert report["num_scenes"] == 3
    agg = report["aggregate"]
    assert agg["unite"]["instance_agnostic"]["ap50"] > 0.9 and agg["pq"]["pq"] < 1.0
    aware = agg["unite"]["instance_class_aware"]
    assert set(aware["classes"]) == {"chair", "table"} and aware["ap50"] > 0.9  # stuff queries are not scored
    scene0 = report["scenes"]["scene0"]["metrics"]
    assert scene0["iggt"]["depth_abs_rel"] == pytest.approx(0.0, abs=1e-3) and scene0["pq"]["pq"] == 1.0
    assert scene0["iggt"]["miou2d"] == 1.0 and scene0["unite"]["miou3d"] > 0.8
    assert report["scenes"]["scene1"]["metrics"]["unite"]["miou3d"] < 0.5  # the scene with shifted classes

    # the same numbers from the library functions on the same files
    stats = {}
    for name in ("scene0", "scene1", "scene2"):
        gt = read_scene(dataset / "data" / name)
        pred, frames = read_prediction(dataset / "pred" / name / "predictions.npz", gt)
        gt = gt.subset(frames)
        stats[name] = {"unite": unite_scene(gt, pred, UniteOptions()), "pq": pq_scene(gt, pred),
                       "iggt": iggt_scene(gt, pred, IggtOptions()),
                       "cameras": cameras_scene(gt, pred)}  # fmt: skip
    direct = json.loads(json.dumps(build_report(stats, PROTOCOLS, report["classes"], {})["aggregate"]))
    # the files list their frames in reverse order with the GT poses: the camera protocol is perfect
    assert agg["cameras"]["rra_5"] == 100.0 and agg["cameras"]["auc_30"] == 100.0
    assert json.dumps(direct, sort_keys=True).replace("NaN", "null") == json.dumps(agg, sort_keys=True)

    shards = []
    for index in range(2):
        shard = tmp_path / f"shard{index}.json"
        _eval(
            [
                "--data",
                str(dataset / "data"),
                "--pred",
                str(dataset / "pred"),
                "--shard",
                f"{index}/2",
                "-o",
                str(shard),
            ]
        )
        shards.append(str(shard))
    assert json.loads(open(shards[0]).read())["num_scenes"] == 2
    merged = tmp_path / "merged.json"
    _eval(["--merge", *shards, "-o", str(merged)])
    merged_report = json.loads(merged.read_text())
    assert merged_report["aggregate"] == report["aggregate"]
    assert merged_report["scenes"] == report["scenes"]


def test_single_protocol_frames_option_and_table(dataset, tmp_path, capsys):
    out = tmp_path / "pq.json"
    args = ["--data", str(dataset / "data" / "scene2"), "--pred", str(dataset / "pred"), "--protocol", "pq"]
    assert main(["eval", *args, "--frames", "linspace", "--frame-count", "2", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "[pq]" in printed and "scene2" in printed and "ALL" in printed
    report = json.loads(out.read_text())
    assert list(report["aggregate"]) == ["pq"] and report["aggregate"]["pq"]["pq"] == 1.0


def test_report_names_the_reference_of_each_protocol_and_its_options(dataset, tmp_path, capsys):
    out = tmp_path / "ref.json"
    args = ["--data", str(dataset / "data" / "scene0"), "--pred", str(dataset / "pred"), "-o", str(out)]
    assert main(["eval", *args, "--protocol", "iggt"]) == 0
    printed = capsys.readouterr().out
    assert "reference: lifuguan/IGGT_official @ bec6604eb197" in printed
    report = json.loads(out.read_text())
    assert report["references"]["iggt"]["code"][0]["commit"] == "bec6604eb1972d1e8da8cf8315f773d9a321a25b"
    assert report["options"]["iggt"]["gt_percentile_cut"] == 99.0
    assert report["options"]["iggt"]["nonfinite"] == "iggt"
    assert "delta" in report["references"]["iggt"]["matches"]
    assert 0.0 <= report["aggregate"]["iggt"]["depth_delta_125"] <= 100.0
    assert report["aggregate"]["iggt"]["matched_scene_miou"] == 1.0  # perfect instances in scene0
    flags = ["--gt-percentile-cut", "0", "--depth-nonfinite", "strict", "--pq-float32", "--pq-void-as-class"]
    assert main(["eval", *args, "--quiet", *flags]) == 0
    report = json.loads(out.read_text())
    assert report["options"]["iggt"]["gt_percentile_cut"] is None
    assert report["options"]["pq"] == {"robust": 0.005, "float32_areas": True, "pred_void_as_stuff": True}
    assert "strict" in report["references"]["iggt"]["differs"]
    assert "class 0" in report["references"]["pq"]["differs"]
    assert report["references"]["pq"]["code"][0]["commit"].startswith("b8ad4f59")


def _error(args, capsys):
    assert main(["eval", "--quiet", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    return err[0]


def test_cli_errors(dataset, tmp_path, capsys):
    data, pred = str(dataset / "data"), str(dataset / "pred")
    assert "m.safetensors" in _error(["--data", data, "--model", "m.safetensors"], capsys)
    assert "exactly one of" in _error(["--data", data], capsys)
    assert "I/N" in _error(["--data", data, "--pred", pred, "--shard", "x"], capsys)
    assert "0 <= I < N" in _error(["--data", data, "--pred", pred, "--shard", "2/2"], capsys)
    assert "predictions.npz" in _error(["--data", data, "--pred", str(tmp_path)], capsys)
    assert "-o" in _error(["--merge", str(tmp_path / "a.json")], capsys)
    assert "not found" in _error(
        ["--merge", str(tmp_path / "a.json"), "-o", str(tmp_path / "o.json")], capsys
    )
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert "not a pano3d eval report" in _error(["--merge", str(bad), "-o", str(tmp_path / "o.json")], capsys)
    assert "--gt DIR" in _error(["scannet-instance", "--pred", pred], capsys)


def test_scannet_like_layout_with_class_set_shared_intrinsics_and_missing_pose(tmp_path):
    gt = make_plane_scene(frames=3, name="scene0000_00")
    folder = write_scene(tmp_path, gt)
    for frame in gt.frame_names:
        (folder / "intrinsic" / f"{frame}.txt").unlink()
    k4 = np.eye(4)
    k4[:3, :3] = gt.intrinsics[0]
    np.savetxt(folder / "intrinsic" / "intrinsic_depth.txt", k4)
    np.savetxt(folder / "pose" / "1.txt", np.full((4, 4), -np.inf))  # ScanNet's marker for a lost pose
    (folder / "meta.json").write_text(json.dumps({"class_set": "nyu40"}))
    scene = read_scene(folder)
    assert scene.class_ids[0] == 1 and len(scene.class_ids) == 40
    # nyu40 ids start at 1: disk labels are read as class ids (our disk values id + 1 -> 1..4)
    np.testing.assert_array_equal(scene.semantic, gt.semantic + 1)
    pred = ScenePrediction(semantic=scene.semantic, points=lift_depth(gt.depth, gt.intrinsics, gt.poses))
    stats = iggt_scene(scene, pred)
    assert np.sum(stats["voxel"]["tp"]) > 0 and not stats["alignment"]["degenerate"]
    override = read_scene(folder, "synth")
    assert override.class_names[0] == "wall"
    np.testing.assert_array_equal(override.semantic, gt.semantic)  # synth ids start at 0: disk = id + 1


def test_prediction_frame_errors(tmp_path):
    gt = make_plane_scene(frames=3)
    path = tmp_path / "predictions.npz"
    np.savez(path, semantic=np.zeros((2, 24, 32), np.int32))
    with pytest.raises(UserError, match="2 frames but scene plane has 3"):
        read_prediction(path, gt)
    np.savez(path, semantic=np.zeros((1, 24, 32), np.int32), frame_names=np.array(["7"]))
    with pytest.raises(UserError, match="not frames of scene"):
        read_prediction(path, gt)
    np.savez(path, semantic=np.zeros((1, 24, 32), np.int32), frame_indices=np.array([5]))
    with pytest.raises(UserError, match="outside"):
        read_prediction(path, gt)
    path.write_bytes(b"not a zip")
    with pytest.raises(UserError, match="cannot read"):
        read_prediction(path, gt)
