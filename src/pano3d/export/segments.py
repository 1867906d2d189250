"""`segments.json` (every segment with its class, score and 3D extent) and COCO `panoptic.json`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pano3d.export.category_ids import category_ids
from pano3d.export.colors import label_palette
from pano3d.export.pointcloud import PointCloud
from pano3d.prediction import Prediction, Segment
from pano3d.prediction.segments import segment_geometry


def segments_for_cloud(prediction: Prediction, cloud: PointCloud) -> list[Segment]:
    """The prediction's segments with point_count / box recomputed on the exported point cloud."""
    return segment_geometry(prediction.segments, cloud.instance, cloud.xyz)


def segments_document(
    prediction: Prediction, segments: list[Segment], min_confidence: float, instance_encoding: str
) -> dict:
    ids = category_ids(prediction.class_names)
    return {
        "classes": [
            {"id": i, "name": name, "is_thing": bool(thing), "category_id": int(ids.ids[i])}
            for i, (name, thing) in enumerate(zip(prediction.class_names, prediction.is_thing))
        ],
        "category_ids": ids.convention,
        "segments": [s.to_dict() for s in segments],
        "point_cloud": {"min_confidence": min_confidence},
        "instance_png_encoding": instance_encoding,
    }


def _bbox_xywh(mask: np.ndarray) -> list[int]:
    rows, cols = np.nonzero(mask)
    return [
        int(cols.min()),
        int(rows.min()),
        int(cols.max() - cols.min() + 1),
        int(rows.max() - rows.min() + 1),
    ]


def coco_panoptic_document(prediction: Prediction, stems: list[str]) -> dict:
    """COCO panoptic document (`images`, `annotations`, `categories`) for panoptic/<stem>.png;
    category ids from `pano3d.export.category_ids` (NYU40 ids for ScanNet class sets)."""
    category = category_ids(prediction.class_names).ids
    by_id = {s.id: s for s in prediction.segments}
    height, width = prediction.instance.shape[1:3]
    annotations = []
    for frame, stem in enumerate(stems):
        ids, areas = np.unique(prediction.instance[frame], return_counts=True)
        info = [
            {
                "id": int(seg_id),
                "category_id": int(category[by_id[int(seg_id)].class_id]),
                "iscrowd": 0,
                "isthing": int(by_id[int(seg_id)].is_thing),
                "area": int(area),
                "bbox": _bbox_xywh(prediction.instance[frame] == seg_id),
                "score": by_id[int(seg_id)].score,
            }
            for seg_id, area in zip(ids, areas)
            if int(seg_id) in by_id
        ]
        annotations.append({"image_id": stem, "file_name": f"{stem}.png", "segments_info": info})
    palette = label_palette(len(prediction.class_names))
    categories = [
        {
            "id": int(category[i]),
            "name": name,
            "supercategory": "thing" if thing else "stuff",
            "isthing": int(thing),
            "color": [int(v) for v in palette[i]],
        }
        for i, (name, thing) in enumerate(zip(prediction.class_names, prediction.is_thing))
    ]
    images = [
        {"id": stem, "file_name": Path(name).name, "width": int(width), "height": int(height)}
        for stem, name in zip(stems, prediction.frame_names)
    ]
    return {"images": images, "annotations": annotations, "categories": categories}


def write_json(path: Path, document: dict) -> None:
    path.write_text(json.dumps(document, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
