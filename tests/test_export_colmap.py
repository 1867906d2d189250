import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from pano3d.export.colmap import quaternion_to_rotation, rotation_to_quaternion, write_colmap
from pano3d.export.pointcloud import point_cloud, subsample
from support.export_support import FRAMES, HEIGHT, WIDTH, make_prediction


def _parse_model(sparse):
    cameras = {}
    for line in (sparse / "cameras.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            cam_id, model, width, height, *params = line.split()
            cameras[int(cam_id)] = (model, int(width), int(height), [float(p) for p in params])
    lines = [ln for ln in (sparse / "images.txt").read_text().split("\n") if not ln.startswith("#")]
    images = {}
    for header, points2d in zip(lines[0::2], lines[1::2]):
        if not header:
            continue
        fields = header.split()
        images[fields[9]] = ([float(v) for v in fields[1:8]], int(fields[8]), points2d)
    points = [
        ln.split() for ln in (sparse / "points3D.txt").read_text().splitlines() if not ln.startswith("#")
    ]
    return cameras, images, points


def test_colmap_cameras_reproject_points_to_their_pixels(tmp_path):
    pred = make_prediction()
    stems = [f"frame_{i:03d}" for i in range(FRAMES)]
    write_colmap(pred, tmp_path, stems, subsample(point_cloud(pred, 1.5), 50))
    cameras, images, points = _parse_model(tmp_path / "colmap" / "sparse" / "0")
    assert len(cameras) == len(images) == FRAMES and len(points) == 50
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    for frame, stem in enumerate(stems):
        (qw, qx, qy, qz, tx, ty, tz), cam_id, points2d = images[f"{stem}.png"]
        assert points2d == ""
        model, width, height, (fx, fy, cx, cy) = cameras[cam_id]
        assert (model, width, height) == ("PINHOLE", WIDTH, HEIGHT)
        rotation = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()  # independent of our code
        cam = pred.points[frame].reshape(-1, 3).astype(np.float64) @ rotation.T + [tx, ty, tz]
        # COLMAP pixel coordinates: the centre of pixel (u, v) is at (u + 0.5, v + 0.5)
        x = fx * cam[:, 0] / cam[:, 2] + cx
        y = fy * cam[:, 1] / cam[:, 2] + cy
        np.testing.assert_allclose(x, u.ravel() + 0.5, atol=2e-3)
        np.testing.assert_allclose(y, v.ravel() + 0.5, atol=2e-3)
        saved = np.asarray(Image.open(tmp_path / "colmap" / "images" / f"{stem}.png"))
        np.testing.assert_array_equal(saved, pred.images[frame])
    xyz = np.array([[float(c) for c in p[1:4]] for p in points])
    rgb = np.array([[int(c) for c in p[4:7]] for p in points])
    assert np.isfinite(xyz).all() and ((rgb >= 0) & (rgb <= 255)).all()


def test_quaternion_round_trip_including_half_turns():
    rng = np.random.default_rng(0)
    rotations = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.diag([-1.0, 1.0, -1.0])]
    for _ in range(20):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        rotations.append(q * np.sign(np.linalg.det(q)))
    for rotation in rotations:
        q = rotation_to_quaternion(rotation)
        assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1)
        np.testing.assert_allclose(quaternion_to_rotation(q), rotation, atol=1e-9)
        reference = Rotation.from_matrix(rotation).as_quat()[[3, 0, 1, 2]]  # scipy is scalar-last
        assert np.isclose(abs(np.dot(reference, q)), 1.0)
