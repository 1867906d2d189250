import numpy as np
import pytest

import pano3d.export.writer as writer
from export_support import FRAMES, make_prediction
from pano3d.export.writer import ExportOptions, write_outputs
from pano3d.inference.prediction import Prediction

EXPECTED_TOP = {
    "points.ply",
    "predictions.npz",
    "segments.json",
    "panoptic.json",
    "scene_rgb.glb",
    "scene_semantic.glb",
    "scene_instance.glb",
    "viewer.html",
    "semantic",
    "instance",
    "panoptic",
    "overlay",
    "colmap",
}


def test_every_output_is_written(tmp_path):
    out = write_outputs(make_prediction(frame_names=["a/b.jpg", "b.png", "../x y.jpg"]), tmp_path / "out")
    assert {p.name for p in out.iterdir()} == EXPECTED_TOP
    assert sorted(p.name for p in (out / "semantic").iterdir()) == ["b.png", "b_1.png", "x_y.png"]
    assert len(list((out / "overlay").glob("*.jpg"))) == FRAMES
    assert {p.name for p in (out / "colmap" / "sparse" / "0").iterdir()} == {
        "cameras.txt",
        "images.txt",
        "points3D.txt",
    }
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_failure_mid_save_keeps_the_previous_folder(tmp_path, monkeypatch):
    out = tmp_path / "out"
    write_outputs(make_prediction(), out, ExportOptions(glb=False, viewer=False))
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "write_colmap", crash)
    changed = make_prediction()
    changed.instance[:] = 0
    with pytest.raises(KeyboardInterrupt):
        write_outputs(changed, out, ExportOptions(glb=False, viewer=False))
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary folder left behind
    assert (Prediction.load(out).instance > 0).any()


def test_voxel_option_shrinks_the_cloud(tmp_path):
    pred = make_prediction()
    full = writer.exported_point_cloud(pred, ExportOptions())
    coarse = writer.exported_point_cloud(pred, ExportOptions(voxel_size=0.2))
    assert 0 < len(coarse) < len(full) / 4
    assert set(np.unique(coarse.instance)) <= set(np.unique(full.instance))
