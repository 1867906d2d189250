"""Scene content: classes, room shapes, instance counts, stacking, cameras in free space."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from pano3d.data.synth.classes import CLASS_NAMES, CLASS_SET_VERSION, SYNTH_CLASSES, class_id
from pano3d.data.synth.generate import generate_scene, parse_size, scene_seed
from pano3d.data.synth.scene import build_scene
from pano3d.data.synth.trajectory import camera_path, free_space
from pano3d.errors import UserError

SEEDS = range(8)


def test_class_list_is_versioned_and_has_stuff_and_things():
    assert CLASS_SET_VERSION
    assert len(set(CLASS_NAMES)) == len(CLASS_NAMES)
    stuff = {c.name for c in SYNTH_CLASSES if not c.is_thing}
    things = [c.name for c in SYNTH_CLASSES if c.is_thing]
    assert {"wall", "floor", "ceiling"} <= stuff and stuff & {"window", "door", "rug"}
    assert len(things) >= 10
    assert class_id("chair") == CLASS_NAMES.index("chair")
    with pytest.raises(KeyError):
        class_id("unicorn")


@pytest.fixture(scope="module")
def layouts():
    return [build_scene(np.random.default_rng(s)) for s in SEEDS]


def test_instance_counts_and_variety(layouts):
    used_classes = set()
    for scene in layouts:
        assert 8 <= len(scene.objects) <= 30
        ids = [o.instance_id for o in scene.objects]
        assert ids == list(range(1, len(ids) + 1))
        used_classes |= {o.class_name for o in scene.objects}
    assert len(used_classes) >= 10
    # several instances of one class in most rooms
    assert (
        sum(max(Counter(o.class_name for o in s.objects).values()) >= 2 for s in layouts) >= len(layouts) // 2
    )


def test_objects_stand_on_other_objects(layouts):
    stacked = [o for s in layouts for o in s.objects if o.bottom > 0.3]
    assert len(stacked) >= len(layouts)
    assert {o.class_name for o in stacked} & {"box", "monitor", "lamp", "plant"}


def test_room_shapes_vary(layouts):
    corners = {len(s.room.polygon) for s in layouts}
    assert corners == {4, 6}  # rectangles and L-shapes
    stuff = {int(c) for s in layouts for c in np.unique(s.face_semantic)}
    assert {class_id(n) for n in ("wall", "floor", "ceiling", "door")} <= stuff


def test_face_labels_are_consistent(layouts):
    for scene in layouts:
        thing = np.array([SYNTH_CLASSES[c].is_thing for c in scene.face_semantic])
        assert ((scene.face_instance > 0) == thing).all()
        table = scene.instance_classes
        for instance_id, class_index in table.items():
            assert set(scene.face_semantic[scene.face_instance == instance_id].tolist()) == {class_index}


def test_cameras_are_in_free_space_at_human_height(layouts):
    for seed, scene in zip(SEEDS, layouts):
        c2w, k = camera_path(np.random.default_rng(100 + seed), scene, 24, 64, 48)
        centers = c2w[:, :3, 3]
        assert free_space(scene, centers[:, :2], wall_margin=0.15, object_margin=0.0).all()
        assert (centers[:, 2] > 1.2).all() and (centers[:, 2] < 1.9).all()
        rotations = c2w[:, :3, :3]
        assert np.allclose(rotations.transpose(0, 2, 1) @ rotations, np.eye(3), atol=1e-9)
        assert np.allclose(np.linalg.det(rotations), 1.0)
        assert (rotations[:, 2, 1] < -0.5).all()  # camera y (down) points mostly down in the z-up world
        fov = np.degrees(2 * np.arctan(64 / 2 / k[:, 0, 0]))
        assert (fov > 40).all() and (fov < 110).all()


def test_trajectory_is_smooth_and_sees_different_objects():
    scene = generate_scene(seed=3, frames=24, size=(48, 36))
    steps = np.linalg.norm(np.diff(scene.camera_poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 0.5
    assert steps.sum() > 0.5
    seen = [set(np.unique(f).tolist()) - {0} for f in scene.instance]
    assert set.union(*seen) != set.intersection(*seen)  # some views see objects that others miss
    assert scene.depth.min() > 0.05  # every ray hits the closed room, nothing touches the lens


def test_scene_seed_and_size_parsing():
    assert scene_seed(0, 0) != scene_seed(0, 1) != scene_seed(1, 0)
    assert scene_seed(5, 7) == scene_seed(5, 7)
    assert parse_size("64x48") == (64, 48)
    for bad in ("64", "x48", "64x", "-1x4", "64*48", "2x2"):
        with pytest.raises(UserError):
            parse_size(bad)


def test_class_is_not_recoverable_from_colour(layouts):
    """A nearest-centroid classifier from an instance's mean albedo to its class does poorly."""
    colours, labels = [], []
    for scene in layouts:
        for obj in scene.objects:
            faces = scene.face_instance == obj.instance_id
            materials = scene.face_material[faces]
            table = scene.materials
            colours.append(0.5 * (table.color_a[materials] + table.color_b[materials]).mean(axis=0))
            labels.append(class_id(obj.class_name))
    colours, labels = np.array(colours), np.array(labels)
    classes = np.unique(labels)
    centroids = np.array([colours[labels == c].mean(axis=0) for c in classes])
    predicted = classes[np.argmin(np.linalg.norm(colours[:, None] - centroids[None], axis=2), axis=1)]
    majority = np.bincount(labels).max() / len(labels)
    assert len(classes) >= 8
    assert (predicted == labels).mean() < max(0.5, majority + 0.2)


def test_floor_plans_with_a_part_narrower_than_a_metre_still_get_lights():
    # seed of pool scene 358 (scene_seed(10000019, 358)): a light is placed in a floor-plan part
    # narrower than 1 m, where the old 0.5 m wall margin made numpy's uniform() raise
    scene = build_scene(np.random.default_rng(1215215986))
    assert scene.lights
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    for light in scene.lights:
        assert np.all(light.position[:2] > lo[:2]) and np.all(light.position[:2] < hi[:2])
