"""Per-frame label images: semantic / instance / panoptic PNGs and instance overlays (Pillow).

* semantic: class index; 8-bit with 255 = none when there are < 255 classes, else 16-bit with
  65535 = none.
* instance: 16-bit. `label*1000+instance` (ScanNet) with label = the class's category id
  (`pano3d.export.category_ids`: NYU40 ids for ScanNet class sets, else class index + 1) and
  instance = segment id for things, 0 for stuff (a stuff segment has no instance), 0 = none; when
  that does not fit (ids above 64 or segment ids > 999), plain segment ids (`instance` encoding).
  `instance_encoding` says which.
* panoptic: COCO panoptic RGB, id = R + 256 G + 256^2 B = segment id (0 = void).
* overlay: JPEG of the frame blended with instance colours, segment boundaries drawn dark.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from pano3d.export.category_ids import category_ids
from pano3d.export.colors import instance_colors
from pano3d.prediction import Prediction

SCANNET_ENCODING = "label*1000+instance"
PLAIN_ENCODING = "instance"
OVERLAY_ALPHA = 0.5


def semantic_png_array(semantic: np.ndarray, num_classes: int) -> np.ndarray:
    """(H, W) class index (-1 none) -> uint8 (255 none) or, with >= 255 classes, uint16 (65535 none)."""
    dtype, none = (np.uint8, 255) if num_classes < 255 else (np.uint16, 65535)
    return np.where(semantic < 0, none, semantic).astype(dtype)


def instance_encoding(max_category_id: int, max_segment_id: int) -> str:
    fits = max_category_id * 1000 + 999 <= 65535 and max_segment_id <= 999
    return SCANNET_ENCODING if fits else PLAIN_ENCODING


def instance_png_array(
    instance: np.ndarray, segment_category: np.ndarray, segment_is_thing: np.ndarray, encoding: str
) -> np.ndarray:
    """(H, W) segment ids -> uint16; segment_category / segment_is_thing (S + 1,) map a segment id
    to its category id and whether it is a thing."""
    if encoding == PLAIN_ENCODING:
        return instance.astype(np.uint16)
    label = np.where(instance > 0, segment_category[instance], 0)
    return (label * 1000 + np.where(segment_is_thing[instance], instance, 0)).astype(np.uint16)


def panoptic_rgb(ids: np.ndarray) -> np.ndarray:
    """(H, W) non-negative ids -> (H, W, 3) uint8 with id = R + 256 G + 256^2 B."""
    ids = ids.astype(np.int64)
    return np.stack([ids % 256, ids // 256 % 256, ids // 65536 % 256], axis=-1).astype(np.uint8)


def decode_panoptic_rgb(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (H, W) int64 ids (COCO panopticapi `rgb2id`)."""
    rgb = rgb.astype(np.int64)
    return rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]


def segment_boundaries(ids: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels whose right or lower neighbour has another id."""
    edge = np.zeros(ids.shape, bool)
    horizontal = ids[:, 1:] != ids[:, :-1]
    vertical = ids[1:] != ids[:-1]
    edge[:, 1:] |= horizontal
    edge[:, :-1] |= horizontal
    edge[1:] |= vertical
    edge[:-1] |= vertical
    return edge


def overlay_image(image: np.ndarray, instance: np.ndarray, alpha: float = OVERLAY_ALPHA) -> np.ndarray:
    """(H, W, 3) uint8 frame + (H, W) segment ids -> (H, W, 3) uint8 blended overlay."""
    blended = image.astype(np.float32)
    labelled = instance > 0
    colors = instance_colors(instance).astype(np.float32)
    blended[labelled] = (1 - alpha) * blended[labelled] + alpha * colors[labelled]
    blended[segment_boundaries(instance)] *= 0.25
    return np.clip(np.round(blended), 0, 255).astype(np.uint8)


def segment_class_lookup(prediction: Prediction) -> np.ndarray:
    """(max segment id + 1,) int64: class index of each segment id (0 for unused ids)."""
    top = max([s.id for s in prediction.segments], default=0)
    lookup = np.zeros(top + 1, np.int64)
    for segment in prediction.segments:
        lookup[segment.id] = segment.class_id
    return lookup


def write_label_images(prediction: Prediction, out_dir: Path, stems: list[str]) -> str:
    """Write semantic/, instance/, panoptic/ PNGs and overlay/ JPEGs; returns the instance encoding."""
    lookup = segment_class_lookup(prediction)
    ids = category_ids(prediction.class_names).ids
    is_thing = np.zeros(len(lookup), bool)
    for segment in prediction.segments:
        is_thing[segment.id] = segment.is_thing
    encoding = instance_encoding(int(ids.max(initial=0)), len(lookup) - 1)
    for folder in ("semantic", "instance", "panoptic", "overlay"):
        (out_dir / folder).mkdir(parents=True, exist_ok=True)
    for frame, stem in enumerate(stems):
        instance = prediction.instance[frame]
        semantic = semantic_png_array(prediction.semantic[frame], len(prediction.class_names))
        Image.fromarray(semantic).save(out_dir / "semantic" / f"{stem}.png")
        Image.fromarray(instance_png_array(instance, ids[lookup], is_thing, encoding)).save(
            out_dir / "instance" / f"{stem}.png"
        )
        Image.fromarray(panoptic_rgb(instance)).save(out_dir / "panoptic" / f"{stem}.png")
        overlay = overlay_image(prediction.images[frame], instance)
        Image.fromarray(overlay).save(out_dir / "overlay" / f"{stem}.jpg", quality=90)
    return encoding
