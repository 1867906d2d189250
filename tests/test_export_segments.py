import json

import numpy as np

from pano3d.export.writer import ExportOptions, exported_point_cloud, write_outputs
from support.export_support import make_prediction


def test_segments_json_matches_point_cloud(tmp_path):
    pred = make_prediction()
    write_outputs(pred, tmp_path / "out", ExportOptions(glb=False, colmap=False, viewer=False))
    document = json.loads((tmp_path / "out" / "segments.json").read_text())
    cloud = exported_point_cloud(pred, ExportOptions())
    assert document["instance_png_encoding"] == "label*1000+instance"
    assert [c["name"] for c in document["classes"]] == ["floor", "chair", "table"]
    by_id = {s["id"]: s for s in document["segments"]}
    assert set(by_id) == {1, 2, 3}
    for seg_id, segment in by_id.items():
        pts = cloud.xyz[cloud.instance == seg_id]
        assert segment["point_count"] == len(pts) > 0
        lo, hi = np.percentile(pts.astype(np.float64), [1, 99], axis=0)  # robust to stray points
        np.testing.assert_allclose(segment["box_min"], lo, rtol=1e-6)
        np.testing.assert_allclose(segment["box_max"], hi, rtol=1e-6)
    assert by_id[2]["class_name"] == "chair" and by_id[2]["is_thing"] and not by_id[1]["is_thing"]

    coco = json.loads((tmp_path / "out" / "panoptic.json").read_text())
    frame1 = coco["annotations"][1]["segments_info"]
    assert {s["id"] for s in frame1} == {1, 2, 3}
    chair = next(s for s in frame1 if s["id"] == 2)
    assert chair["category_id"] == 2 and chair["area"] == 12 * 10 and chair["bbox"] == [8, 6, 10, 12]
