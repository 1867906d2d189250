"""Self-contained `viewer.html`: vendored three.js + the point cloud inlined, no network access.

The page embeds the points as base64 typed arrays in a JSON block and colours them by RGB,
semantic class, instance, confidence or query relevance. Data strings (class names, query
texts, frame names) reach the page only inside that JSON block, with `<`, `>` and `&` written as
\\u escapes, and the page shows them with `textContent`. A Content-Security-Policy allows only the
two inline scripts (by SHA-256 hash) and no network request at all.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import re
from dataclasses import dataclass
from importlib import resources

import numpy as np

from pano3d.export.colors import NONE_COLOR, label_palette, viridis
from pano3d.export.frustums import default_frustum_depth, frustum_segments
from pano3d.export.pointcloud import PointCloud
from pano3d.geometry.outliers import scene_sphere
from pano3d.prediction import Prediction

DEFAULT_MAX_POINTS = 300_000
_PLACEHOLDER = re.compile(r"__(CSP|TITLE|DATA|THREE|APP)__")


@dataclass
class QueryRelevance:
    """A text query and its relevance at the viewer's points: values (P,) float."""

    text: str
    values: np.ndarray


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _palette_with_none(count: int) -> np.ndarray:
    return np.concatenate([label_palette(count), np.array([NONE_COLOR], np.uint8)])


def script_json(document: dict) -> str:
    """JSON that is safe inside <script>: no '<', '>' or '&' characters (written as \\u escapes)."""
    text = json.dumps(document, ensure_ascii=True, allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _csp(scripts: list[str]) -> str:
    hashes = " ".join(
        "'sha256-" + base64.b64encode(hashlib.sha256(s.encode("utf-8")).digest()).decode("ascii") + "'"
        for s in scripts
    )
    return (
        f"default-src 'none'; script-src {hashes}; style-src 'unsafe-inline'; "
        "img-src data: blob:; connect-src data: blob:; base-uri 'none'; form-action 'none'"
    )


def viewer_document(
    prediction: Prediction, cloud: PointCloud, title: str, queries: list[QueryRelevance]
) -> dict:
    """The JSON document the page reads (all arrays base64, little-endian)."""
    confidence = cloud.confidence.astype(np.float32)
    log_conf = np.log(np.maximum(confidence.astype(np.float64), 1e-6))
    lo, hi = np.percentile(log_conf, [2, 98]) if len(cloud) else (0.0, 1.0)
    confidence_index = np.round(np.clip((log_conf - lo) / max(hi - lo, 1e-9), 0, 1) * 255).astype(np.uint8)
    lut = viridis(np.linspace(0.0, 1.0, 256))
    top_segment = max([s.id for s in prediction.segments], default=0)
    frustums = frustum_segments(
        prediction.camera_poses,
        prediction.intrinsics,
        prediction.images.shape[1:3],
        default_frustum_depth(cloud.xyz, prediction.camera_poses),
    )
    query_entries = []
    for query in queries:
        values = np.asarray(query.values, np.float64)
        top = float(values.max(initial=0.0))
        scaled = np.round(np.clip(values / top, 0, 1) * 255) if top > 0 else np.zeros(len(values))
        query_entries.append({"text": str(query.text), "values": _b64(scaled.astype(np.uint8)), "max": top})
    centre, radius = scene_sphere(cloud.xyz)
    present = sorted(int(c) for c in np.unique(cloud.semantic) if c >= 0)
    shown = np.bincount(cloud.instance[cloud.instance > 0], minlength=top_segment + 1)
    return {
        "title": title,
        "count": len(cloud),
        "positions": _b64(cloud.xyz.astype("<f4")),
        "colors": _b64(cloud.rgb.astype(np.uint8)),
        "confidence": _b64(confidence.astype("<f4")),
        "confidence_index": _b64(confidence_index),
        "confidence_range": [float(np.exp(lo)), float(np.exp(hi))],
        "semantic": _b64(cloud.semantic.astype("<i4")),
        "instance": _b64(cloud.instance.astype("<i4")),
        "class_names": list(prediction.class_names),
        "present_classes": present,
        "class_palette": _b64(_palette_with_none(len(prediction.class_names))),
        "instance_palette": _b64(_palette_with_none(top_segment + 1)),
        "viridis": _b64(lut),
        "segments": [
            {"id": s.id, "class_name": s.class_name, "score": s.score, "shown_points": int(shown[s.id])}
            for s in prediction.segments
        ],
        "frame_names": list(prediction.frame_names),
        "first_camera": [float(v) for v in prediction.camera_poses[0].astype(np.float64).ravel()],
        "framing": {"center": [float(v) for v in centre], "radius": radius},
        "frustums": _b64(frustums.astype("<f4")),
        "queries": query_entries,
    }


def _asset(name: str) -> str:
    return resources.files("pano3d.export").joinpath("viewer", name).read_text(encoding="utf-8")


def viewer_html(
    prediction: Prediction,
    cloud: PointCloud,
    title: str = "pano3d",
    queries: list[QueryRelevance] | None = None,
) -> str:
    """The complete HTML page for `cloud` (subsample it first: a few 100k points at most)."""
    three, app = _asset("three.bundle.min.js"), _asset("viewer_app.js")
    for name, script in (("three.bundle.min.js", three), ("viewer_app.js", app)):
        if "</script" in script.lower():
            raise ValueError(f"{name} contains '</script' and cannot be inlined")
    values = {
        "CSP": html.escape(_csp([three, app]), quote=True),
        "TITLE": html.escape(title),
        "DATA": script_json(viewer_document(prediction, cloud, title, queries or [])),
        "THREE": three,
        "APP": app,
    }
    return _PLACEHOLDER.sub(lambda match: values[match.group(1)], _asset("template.html"))
