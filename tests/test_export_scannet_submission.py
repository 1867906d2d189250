import numpy as np

from pano3d.eval.scannet_format import read_id_file, read_instance_predictions
from pano3d.export.pointcloud import point_cloud
from pano3d.export.scannet_submission import (
    vertex_predictions,
    write_instance_submission,
    write_scannet_submission,
    write_semantic_submission,
)
from support.export_support import make_prediction

LABEL_IDS = np.array([2, 5, 7])  # floor, chair, table as NYU40 ids


def test_submission_files_in_official_format(tmp_path):
    pred = make_prediction()
    cloud = point_cloud(pred, 1.5)
    rng = np.random.default_rng(0)
    vertices = cloud.xyz[rng.choice(len(cloud), 300, replace=False)] + 1e-4
    vertex = vertex_predictions(cloud, vertices, neighbours=1)
    assert set(np.unique(vertex.instance)) <= {0, 1, 2, 3}

    sem_path = write_semantic_submission(tmp_path / "semantic", "scene0000_00", vertex.semantic, LABEL_IDS)
    ids = read_id_file(sem_path)
    assert len(ids) == 300
    np.testing.assert_array_equal(
        ids, np.where(vertex.semantic < 0, 0, LABEL_IDS[np.clip(vertex.semantic, 0, 2)])
    )

    inst_path = write_instance_submission(
        tmp_path / "instance", "scene0000_00", vertex.instance, pred.segments, LABEL_IDS
    )
    masks, labels, scores = read_instance_predictions(inst_path, tmp_path / "instance", 300)
    things = [s for s in pred.segments if s.is_thing and (vertex.instance == s.id).any()]
    assert len(masks) == len(things) == 2
    for mask, label, score, segment in zip(masks, labels, scores, things):
        np.testing.assert_array_equal(mask, vertex.instance == segment.id)
        assert label == LABEL_IDS[segment.class_id] and np.isclose(score, segment.score, atol=1e-4)
    first_line = inst_path.read_text().splitlines()[0]
    assert first_line.startswith("pred_mask/scene0000_00_000.txt ")


def test_vertex_majority_of_neighbours():
    pred = make_prediction()
    cloud = point_cloud(pred, 1.5)
    chair_points = cloud.xyz[cloud.instance == 2]
    vertex = vertex_predictions(cloud, chair_points[:5], neighbours=1)
    assert (vertex.instance == 2).all() and (vertex.semantic == 1).all()


def test_write_scannet_submission_writes_both_layouts(tmp_path):
    pred = make_prediction()
    cloud = point_cloud(pred, 1.5)
    semantic_path, instance_path = write_scannet_submission(
        tmp_path, "scene0001_00", cloud, pred.segments, cloud.xyz[::50], LABEL_IDS, neighbours=3
    )
    assert semantic_path == tmp_path / "semantic" / "scene0001_00.txt"
    assert len(read_id_file(semantic_path)) == len(cloud.xyz[::50])
    assert instance_path.is_file() and any((tmp_path / "instance" / "pred_mask").iterdir())
