import numpy as np
from PIL import Image

from pano3d.export.label_images import (
    PLAIN_ENCODING,
    SCANNET_ENCODING,
    decode_panoptic_rgb,
    instance_encoding,
    overlay_image,
    panoptic_rgb,
    semantic_png_array,
    write_label_images,
)
from support.export_support import FRAMES, make_prediction


def test_label_pngs_reread_with_pillow(tmp_path):
    pred = make_prediction()
    stems = [f"f{i}" for i in range(FRAMES)]
    assert write_label_images(pred, tmp_path, stems) == SCANNET_ENCODING
    class_of_segment = {s.id: s.class_id for s in pred.segments}
    for frame, stem in enumerate(stems):
        semantic = np.asarray(Image.open(tmp_path / "semantic" / f"{stem}.png"))
        assert semantic.dtype == np.uint8
        np.testing.assert_array_equal(semantic, np.where(pred.semantic[frame] < 0, 255, pred.semantic[frame]))

        instance_img = Image.open(tmp_path / "instance" / f"{stem}.png")
        instance = np.asarray(instance_img).astype(np.int64)
        assert instance_img.mode.startswith("I;16") or instance_img.mode == "I"
        ids = instance % 1000
        things = np.isin(pred.instance[frame], [s.id for s in pred.segments if s.is_thing])
        np.testing.assert_array_equal(ids, np.where(things, pred.instance[frame], 0))  # stuff: no instance
        labelled = pred.instance[frame] > 0
        expected_label = np.vectorize(lambda i: class_of_segment[i] + 1)(pred.instance[frame][labelled])
        np.testing.assert_array_equal(instance[labelled] // 1000, expected_label)

        panoptic = np.asarray(Image.open(tmp_path / "panoptic" / f"{stem}.png").convert("RGB"))
        np.testing.assert_array_equal(decode_panoptic_rgb(panoptic), pred.instance[frame])

        overlay = Image.open(tmp_path / "overlay" / f"{stem}.jpg")
        assert overlay.size == (pred.images.shape[2], pred.images.shape[1]) and overlay.mode == "RGB"
    # the chair (segment 2) has the same id in frames 0 and 1
    first = np.asarray(Image.open(tmp_path / "instance" / "f0.png")).astype(np.int64)
    second = np.asarray(Image.open(tmp_path / "instance" / "f1.png")).astype(np.int64)
    assert first[10, 10] == second[10, 10] == 2 * 1000 + 2


def test_panoptic_round_trip_for_large_ids():
    ids = np.array([[0, 1, 255, 256], [65535, 65536, 70000, 16777215]])
    np.testing.assert_array_equal(decode_panoptic_rgb(panoptic_rgb(ids)), ids)


def test_encodings_fall_back_when_scannet_format_overflows():
    assert instance_encoding(40, 200) == SCANNET_ENCODING
    assert instance_encoding(200, 10) == PLAIN_ENCODING
    assert instance_encoding(20, 1000) == PLAIN_ENCODING
    assert semantic_png_array(np.array([[-1, 300]]), 400).dtype == np.uint16
    assert semantic_png_array(np.array([[-1, 300]]), 400)[0, 0] == 65535


def test_overlay_blends_only_labelled_pixels_and_darkens_boundaries():
    image = np.full((6, 6, 3), 200, np.uint8)
    instance = np.zeros((6, 6), np.int32)
    instance[:, 3:] = 4
    out = overlay_image(image, instance)
    np.testing.assert_array_equal(out[:, 0], image[:, 0])
    assert (out[:, 5] != image[:, 5]).any(axis=-1).all()
    assert (out[:, 2].astype(int).sum(-1) < out[:, 0].astype(int).sum(-1)).all()  # boundary column


def test_scannet_class_sets_write_benchmark_ids_and_no_instance_for_stuff(tmp_path):
    """Issue 15: desk was written as 13 (class index + 1), ScanNet says 14; refrigerator 15 vs 24."""
    import json
    from dataclasses import replace

    from pano3d.classes import load_class_set
    from pano3d.export.writer import ExportOptions, write_outputs

    scannet = load_class_set("scannet20")
    names = list(scannet.names)
    pred = make_prediction()
    desk, fridge = names.index("desk"), names.index("refrigerator")
    segments = [
        replace(pred.segments[0], class_id=0, class_name="wall"),
        replace(pred.segments[1], class_id=desk, class_name="desk"),
        replace(pred.segments[2], class_id=fridge, class_name="refrigerator"),
    ]
    semantic = np.where(pred.semantic == 1, desk, np.where(pred.semantic == 2, fridge, pred.semantic))
    logits = np.zeros((4, len(names) + 1), np.float32)
    thing = np.asarray(scannet.thing_mask)
    pred = replace(
        pred, class_names=names, is_thing=thing, segments=segments, semantic=semantic,
        query_class_logits=logits,
    )
    out = write_outputs(pred, tmp_path / "out", ExportOptions(glb=False, colmap=False, viewer=False))
    png = np.asarray(Image.open(out / "instance" / "frame_001.png")).astype(np.int64)
    assert png[10, 10] == 14 * 1000 + 2 and png[8, 30] == 24 * 1000 + 3
    assert png[25, 5] == 1 * 1000  # wall: stuff, label only
    coco = json.loads((out / "panoptic.json").read_text())
    by_id = {s["id"]: s["category_id"] for s in coco["annotations"][1]["segments_info"]}
    assert by_id == {1: 1, 2: 14, 3: 24}
    assert [c["id"] for c in coco["categories"]] == list(scannet.ids)
    assert {"id", "name", "isthing", "supercategory", "color"} <= set(coco["categories"][0])
    assert [(i["id"], i["width"], i["height"]) for i in coco["images"]] == [
        (a["image_id"], 40, 32) for a in coco["annotations"]
    ]
    segments = json.loads((out / "segments.json").read_text())
    assert segments["category_ids"] == "scannet20"
    assert segments["classes"][desk]["category_id"] == 14
