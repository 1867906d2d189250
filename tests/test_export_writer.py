import numpy as np
import pytest

import pano3d.export.writer as writer
from pano3d.errors import UserError
from pano3d.export.writer import ExportOptions, write_outputs
from pano3d.prediction import Prediction
from support.export_support import FRAMES, make_prediction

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
        "cameras.bin",
        "images.bin",
        "points3D.bin",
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


def test_min_confidence_of_the_prediction_is_the_export_default(tmp_path):
    pred = make_prediction()
    pred.min_confidence = 3.2  # the synthetic confidences are uniform in [3, 3.5]
    write_outputs(
        pred, tmp_path / "a", ExportOptions(glb=False, colmap=False, viewer=False, label_images=False)
    )
    expected = int((pred.confidence >= 3.2).sum())
    assert f"element vertex {expected}\n".encode() in (tmp_path / "a" / "points.ply").read_bytes()[:400]
    assert Prediction.load(tmp_path / "a").min_confidence == pytest.approx(3.2)
    options = ExportOptions(min_confidence=1.0, glb=False, colmap=False, viewer=False, label_images=False)
    write_outputs(pred, tmp_path / "b", options)
    assert (
        f"element vertex {pred.confidence.size}\n".encode()
        in (tmp_path / "b" / "points.ply").read_bytes()[:400]
    )


def test_empty_point_cloud_and_no_segments_still_write_everything(tmp_path):
    pred = make_prediction()
    pred.instance[:] = 0
    pred.segments = []
    out = write_outputs(pred, tmp_path / "out", ExportOptions(min_confidence=1e9))
    assert {p.name for p in out.iterdir()} == EXPECTED_TOP
    assert b"element vertex 0\n" in (out / "points.ply").read_bytes()[:300]
    assert '"count": 0' in (out / "viewer.html").read_text()


@pytest.mark.parametrize(
    "options",
    [
        ExportOptions(voxel_size=-1.0),
        ExportOptions(viewer_max_points=0),
        ExportOptions(query_texts=["a", "b"], query_text_embeddings=np.ones((1, 8))),
    ],
)
def test_bad_options_are_user_errors_and_write_nothing(tmp_path, options):
    with pytest.raises(UserError):
        write_outputs(make_prediction(), tmp_path / "out", options)
    assert not (tmp_path / "out").exists()
