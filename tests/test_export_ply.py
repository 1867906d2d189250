import numpy as np
import trimesh

from pano3d.export.ply import write_ply
from pano3d.export.pointcloud import point_cloud
from support.export_support import FRAMES, HEIGHT, LOW_CONF_BLOCK, WIDTH, make_prediction


def test_ply_reread_with_trimesh(tmp_path):
    pred = make_prediction()
    cloud = point_cloud(pred, min_confidence=1.5)
    assert len(cloud) == FRAMES * (HEIGHT * WIDTH - LOW_CONF_BLOCK**2)
    write_ply(tmp_path / "points.ply", cloud)
    assert (tmp_path / "points.ply").read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    mesh = trimesh.load(tmp_path / "points.ply")
    assert isinstance(mesh, trimesh.PointCloud)
    np.testing.assert_allclose(mesh.vertices, cloud.xyz, rtol=1e-6)
    np.testing.assert_array_equal(mesh.colors[:, :3], cloud.rgb)
    raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["semantic"], cloud.semantic)
    np.testing.assert_array_equal(raw["instance"], cloud.instance)
    np.testing.assert_allclose(raw["confidence"], cloud.confidence)
    # labels are those of the pixels the points come from
    assert set(np.unique(raw["instance"])) == {0, 1, 2, 3}
    assert (raw["semantic"][raw["instance"] == 2] == 1).all()


def test_empty_cloud_is_valid_ply(tmp_path):
    cloud = point_cloud(make_prediction(), min_confidence=1e9)
    write_ply(tmp_path / "empty.ply", cloud)
    header = (tmp_path / "empty.ply").read_bytes().decode("ascii")
    assert "element vertex 0\n" in header and header.endswith("end_header\n")
