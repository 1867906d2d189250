import numpy as np

from pano3d.export.pointcloud import PointCloud, majority_per_group, point_cloud, subsample, voxel_downsample
from support.export_support import make_prediction


def _cloud(xyz, semantic, instance):
    n = len(xyz)
    return PointCloud(
        xyz=np.asarray(xyz, np.float32),
        rgb=np.tile(np.arange(n, dtype=np.uint8)[:, None] * 10, (1, 3)),
        confidence=np.arange(1, n + 1, dtype=np.float32),
        semantic=np.asarray(semantic, np.int32),
        instance=np.asarray(instance, np.int32),
        source_index=np.arange(n, dtype=np.int64),
    )


def test_voxel_downsample_means_and_majority_labels():
    xyz = [[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [0.3, 0.1, 0.4], [1.5, 0.1, 0.1], [1.6, 0.2, 0.2]]
    cloud = _cloud(xyz, semantic=[1, 2, 2, -1, 0], instance=[4, 4, 5, 0, 0])
    out = voxel_downsample(cloud, voxel_size=1.0)
    assert len(out) == 2
    first = int(np.argmin(out.xyz[:, 0]))
    np.testing.assert_allclose(out.xyz[first], [0.2, 0.4 / 3, 0.7 / 3], rtol=1e-6)
    assert out.semantic[first] == 2 and out.instance[first] == 4
    assert out.confidence[first] == 2.0
    assert out.semantic[1 - first] == -1  # tie between -1 and 0 -> smallest label


def test_majority_ties_pick_smallest_label():
    np.testing.assert_array_equal(
        majority_per_group(np.array([0, 0, 1, 1, 1]), np.array([3, 2, 7, 7, 1]), 2), [2, 7]
    )


def test_subsample_is_seeded_and_ordered():
    cloud = point_cloud(make_prediction(), 1.5)
    a, b = subsample(cloud, 100, seed=3), subsample(cloud, 100, seed=3)
    assert len(a) == 100 and (np.diff(a.source_index) > 0).all()
    np.testing.assert_array_equal(a.source_index, b.source_index)
    assert subsample(cloud, 10**9) is cloud


def test_point_cloud_drops_non_finite_points():
    pred = make_prediction()
    pred.points[0, 10, 10] = np.nan
    cloud = point_cloud(pred, 1.5)
    assert np.isfinite(cloud.xyz).all()
    assert 10 * pred.images.shape[2] + 10 not in set(cloud.source_index.tolist())


def test_viridis_end_points():
    from pano3d.export.colors import confidence_colors, viridis

    np.testing.assert_array_equal(
        viridis(np.array([0.0, 1.0, 2.0])), [[68, 1, 84], [253, 231, 37], [253, 231, 37]]
    )
    colors = confidence_colors(np.array([1.0, 2.0, 4.0, 8.0]))
    assert (colors[0] == [68, 1, 84]).all() and (colors[-1] == [253, 231, 37]).all()


def test_point_labels_are_the_panoptic_labelling_of_segments_json():
    """Issue 15: 32 % of the points said "cabinet" while no segment was a cabinet."""
    pred = make_prediction()
    pred.semantic = np.full_like(pred.semantic, 2)  # the marginal semantic map disagrees everywhere
    cloud = point_cloud(pred, 1.0)
    by_id = {s.id: s.class_id for s in pred.segments}
    expected = np.array([by_id.get(int(i), -1) for i in cloud.instance])
    np.testing.assert_array_equal(cloud.semantic, expected)
    assert (cloud.semantic == -1).sum() == (cloud.instance == 0).sum() > 0
