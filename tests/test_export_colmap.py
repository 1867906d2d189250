import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from pano3d.export.colmap import quaternion_to_rotation, rotation_to_quaternion, write_colmap
from pano3d.export.colmap_binary import read_binary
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
        assert points2d != ""  # every frame observes its own points (issue 15: tracks were empty)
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


def _noisy_model(tmp_path):
    """A prediction whose points are 2 mm off their rays, written as a COLMAP model."""
    pred = make_prediction()
    pred.points = pred.points + np.random.default_rng(1).normal(0, 2e-3, pred.points.shape).astype(np.float32)
    stems = [f"frame_{i:03d}" for i in range(FRAMES)]
    model = write_colmap(pred, tmp_path, stems, subsample(point_cloud(pred, 1.5), 200))
    return pred, model, tmp_path / "colmap" / "sparse" / "0"


def test_tracks_observe_each_point_at_its_pixel_and_in_the_frames_that_see_it(tmp_path):
    pred, model, sparse = _noisy_model(tmp_path)
    binary = read_binary(sparse)
    assert len(binary["points"]) == 200 and len(binary["images"]) == FRAMES
    lengths = [len(p["track"]) for p in binary["points"].values()]
    assert min(lengths) >= 1 and max(lengths) >= 2  # the frames overlap: multi-view tracks
    _, images, points = _parse_model(sparse)
    for point_id, point in binary["points"].items():
        text = points[point_id - 1]
        np.testing.assert_allclose(point["xyz"], [float(v) for v in text[1:4]], rtol=0, atol=5e-9)
        assert float(text[7]) == pytest.approx(point["error"], abs=5e-9)
        track = [int(v) for v in text[8:]]
        assert track == point["track"].view(np.int32).reshape(-1).tolist()
        for image_id, index in point["track"].tolist():
            row = binary["images"][image_id]["points2D"][index]
            assert row["point3D_id"] == point_id
    errors = np.array([p["error"] for p in binary["points"].values()])
    assert 0.01 < errors.mean() < 1.0  # pixels: the noise, seen by the cameras (never 0)


def test_pycolmap_reads_the_model_and_reports_its_reprojection_error(tmp_path):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap is in the dev extra")
    pred, model, sparse = _noisy_model(tmp_path)
    reconstruction = pycolmap.Reconstruction(str(sparse))
    assert reconstruction.num_reg_images() == FRAMES and reconstruction.num_points3D() == 200
    assert reconstruction.compute_num_observations() == len(model.obs_point) > 200
    ours = float(model.error.mean())  # COLMAP: the mean over points of their track's mean error
    assert np.isclose(reconstruction.compute_mean_reprojection_error(), ours, rtol=1e-4)
    reconstruction.update_point_3d_errors()  # recomputed by COLMAP's own projection
    assert np.isclose(reconstruction.compute_mean_reprojection_error(), ours, rtol=1e-4)
    # principal point convention: pycolmap projects pano3d pixel (u, v) to (u + 0.5, v + 0.5)
    image = reconstruction.images[1]
    camera = reconstruction.cameras[image.camera_id]
    exact = make_prediction().points[0, 3, 7].astype(np.float64)  # on the ray of pixel (7, 3)
    pixel = camera.img_from_cam(image.cam_from_world() * exact)
    np.testing.assert_allclose(pixel, [7.5, 3.5], atol=0.01)
    text = pycolmap.Reconstruction()
    text.read_text(str(sparse))
    assert text.compute_num_observations() == reconstruction.compute_num_observations()
