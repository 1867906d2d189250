"""`Prediction`: everything pano3d predicts for one image sequence, with save / load / relevance.

Arrays are numpy on the CPU. Pixel (u, v) of frame i has the 3D point `points[i, v, u]` and the
labels `semantic[i, v, u]` / `instance[i, v, u]` (pixel-aligned lifting), so per-pixel maps and the
point cloud always agree.

Open-vocabulary relevance of a text t (embedding e_t, T texts at once) at a pixel x:

    cos_k(t)  = <q_k, e_t> / (|q_k| |e_t|)                      q_k: query embedding k
    p_k(t)    = softmax_t'([s * cos_k(t') for t' in texts] + [l_k])[t]
    rel_t(x)  = sum_k p_k(t) * sigmoid(m_k(x))

with s = `logit_scale` (the multiplier itself, already exponentiated), l_k = the query's
no-object logit (`query_class_logits[k, -1]`) and m_k the query's mask logits bilinearly resized
to the frame size. rel_t is in [0, K]; it exceeds 1 only where several queries' masks overlap.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pano3d.errors import UserError
from pano3d.prediction.masks import iter_mask_probability_tiles
from pano3d.prediction.sparse import SparseTracks
from pano3d.text.cache import embed_texts

FORMAT_VERSION = 1
NPZ_NAME = "predictions.npz"
# exported point clouds keep points with confidence >= this (the model's confidence is 1 + exp(x))
DEFAULT_MIN_CONFIDENCE = 1.5


def resolve_min_confidence(requested: float | None, recommended: float | None = None) -> float:
    """The one fallback rule of the point-cloud confidence threshold, wherever it is read.

    `requested`: what this run asked for (`PostprocessConfig.min_confidence` at predict time,
    `ExportOptions.min_confidence` at export time), None = not set. `recommended`: what the source
    recommends (the model's `Pano3DConfig.min_confidence` at predict time, the prediction's own
    `min_confidence` at export time), None = nothing. First set of the two, else
    DEFAULT_MIN_CONFIDENCE. The value used is recorded in `Prediction.min_confidence`.
    """
    if requested is not None:
        return float(requested)
    return DEFAULT_MIN_CONFIDENCE if recommended is None else float(recommended)


def kept_points(points: np.ndarray, confidence: np.ndarray, min_confidence: float) -> np.ndarray:
    """THE kept-point rule of every export, summary and query: (..., 3) points, (...) confidence ->
    (...) bool, True for a finite point with confidence >= min_confidence and > 0 (confidence 0
    marks a point dropped at prediction time: non-finite or far from the scene)."""
    finite = np.isfinite(points).all(axis=-1) & np.isfinite(confidence)
    return finite & (confidence >= min_confidence) & (confidence > 0)


@dataclass
class Segment:
    """One panoptic segment: a thing instance, or all pixels of one stuff class.

    `id` is the value in `Prediction.instance` (>= 1, the same in every frame); `query_indices`
    are the object queries merged into it (one for a thing). `point_count` / `box_min` /
    `box_max` describe its points in the confidence-filtered point cloud (box: axis-aligned, in
    the world frame; None when it has no point there).
    """

    id: int
    class_id: int
    class_name: str
    is_thing: bool
    score: float
    query_indices: list[int]
    pixel_count: int = 0
    point_count: int = 0
    box_min: list[float] | None = None
    box_max: list[float] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Segment:
        return cls(**data)


@dataclass
class Prediction:
    """Outputs for N frames of size H x W, C classes and K object queries.

    images (N, H, W, 3) uint8; points (N, H, W, 3) float32 world coordinates; confidence (N, H, W)
    float32 (>= 1); camera_poses (N, 4, 4) camera-to-world, OpenCV axes; intrinsics (N, 3, 3)
    (integer pixel coordinates, no +0.5 centre offset); semantic (N, H, W) int32 class index
    (-1 = none); instance (N, H, W) int32 segment id (0 = none); is_thing (C,) bool.
    Query data (None when the model gave none): query_embeddings (K, D) float32,
    query_mask_logits (K, N, h, w) float16 at mask resolution, query_scores (K,) float32 (the
    panoptic score of every query, kept or not: the segments name the kept ones),
    query_class_logits (K, C + 1) float32 (last column = no object), logit_scale (the multiplier).
    min_confidence: the confidence threshold of exported point clouds (and of segment extents).
    depth (N, H, W) float32 or None: per-view depth, the z of each frame's own-camera pointmap (the
    network's direct depth estimate, in the units of `points`; 0 = dropped pixel).
    sparse: measured feature tracks on the cameras (`--refine`), or None; refinement: what `--refine`
    did (`pano3d.refine.RefineReport.to_dict()`), or None when it was not asked for.
    """

    images: np.ndarray
    points: np.ndarray
    confidence: np.ndarray
    camera_poses: np.ndarray
    intrinsics: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    segments: list[Segment]
    class_names: list[str]
    is_thing: np.ndarray
    frame_names: list[str]
    query_embeddings: np.ndarray | None = None
    query_mask_logits: np.ndarray | None = None
    query_scores: np.ndarray | None = None
    query_class_logits: np.ndarray | None = None
    logit_scale: float | None = None
    notes: list[str] = field(default_factory=list)
    min_confidence: float = DEFAULT_MIN_CONFIDENCE
    text_encoder: str = ""
    text_template: str = "{}"
    depth: np.ndarray | None = None
    sparse: SparseTracks | None = None
    refinement: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_frames(self) -> int:
        return int(self.images.shape[0])

    def kept(self) -> np.ndarray:
        """(N, H, W) bool: the points of the exported cloud at `min_confidence` (`kept_points`)."""
        return kept_points(self.points, self.confidence, self.min_confidence)

    @property
    def has_queries(self) -> bool:
        return (
            self.query_embeddings is not None
            and self.query_mask_logits is not None
            and self.query_class_logits is not None
            and self.logit_scale is not None
        )

    def validate(self) -> None:
        """Raise ValueError when shapes disagree (an internal error, not a user mistake)."""
        if self.images.ndim != 4 or self.images.shape[-1] != 3 or self.images.dtype != np.uint8:
            raise ValueError(
                f"images must be (N, H, W, 3) uint8, got {self.images.shape} {self.images.dtype}"
            )
        n, h, w, _ = self.images.shape
        expected = {
            "points": (n, h, w, 3),
            "confidence": (n, h, w),
            "camera_poses": (n, 4, 4),
            "intrinsics": (n, 3, 3),
            "semantic": (n, h, w),
            "instance": (n, h, w),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}")
        if len(self.frame_names) != n:
            raise ValueError(f"{len(self.frame_names)} frame names for {n} frames")
        if self.is_thing.shape != (len(self.class_names),):
            raise ValueError(
                f"is_thing must have shape ({len(self.class_names)},), got {self.is_thing.shape}"
            )
        top_id = max([s.id for s in self.segments], default=0)
        if self.instance.size and (int(self.instance.min()) < 0 or int(self.instance.max()) > top_id):
            raise ValueError(f"instance ids must be in [0, {top_id}] (the segment ids)")
        if self.depth is not None and self.depth.shape != (n, h, w):
            raise ValueError(f"depth must have shape {(n, h, w)}, got {self.depth.shape}")
        if self.query_mask_logits is not None and self.query_mask_logits.shape[1] != n:
            raise ValueError(f"query_mask_logits must be (K, {n}, h, w), got {self.query_mask_logits.shape}")

    # ------------------------------------------------------------------ relevance

    def query_text_probabilities(self, text_embeddings: np.ndarray) -> np.ndarray:
        """(T, D) text embeddings -> (K, T) p_k(t), the softmax over [T texts + no object]."""
        if not self.has_queries:
            raise UserError(
                "this prediction has no query data; re-run 'pano3d predict' with a segmentation model"
            )
        texts = np.asarray(text_embeddings, dtype=np.float32)
        queries = np.asarray(self.query_embeddings, dtype=np.float32)
        if texts.ndim != 2 or texts.shape[1] != queries.shape[1]:
            raise UserError(
                f"text embeddings have shape {texts.shape} but the model's queries have dimension "
                f"{queries.shape[1]}; use the text encoder the model was trained with"
            )
        q = queries / np.maximum(np.linalg.norm(queries, axis=1, keepdims=True), 1e-12)
        t = texts / np.maximum(np.linalg.norm(texts, axis=1, keepdims=True), 1e-12)
        logits = np.concatenate(
            [float(self.logit_scale) * (q @ t.T), self.query_class_logits[:, -1:]], axis=1
        )
        logits = logits - logits.max(axis=1, keepdims=True)
        probs = np.exp(logits)
        probs /= probs.sum(axis=1, keepdims=True)
        return probs[:, :-1].astype(np.float32)

    def relevance(self, text_embeddings: np.ndarray) -> np.ndarray:
        """(T, D) text embeddings -> (T, N, H, W) float32 per-pixel relevance (formula: module doc)."""
        weights = torch.from_numpy(self.query_text_probabilities(text_embeddings))  # (K, T)
        n, h, w = self.confidence.shape
        out = np.zeros((weights.shape[1], n, h, w), np.float32)
        mask_logits = torch.from_numpy(np.asarray(self.query_mask_logits))
        for frame, rows, probs in iter_mask_probability_tiles(mask_logits, (h, w)):
            out[:, frame, rows] = torch.einsum("kt,kyx->tyx", weights, probs).numpy()
        return out

    def point_relevance(self, text_embeddings: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Relevance of the points selected by `valid` (N, H, W) bool -> (T, P), P = valid.sum()."""
        return self.relevance(text_embeddings)[:, valid]

    def query(self, texts: list[str], encoder: str | None = None) -> np.ndarray:
        """Open-vocabulary relevance of free texts -> (T, N, H, W), embedded with the text encoder
        the model was trained against (recorded at predict time) unless `encoder` is given."""
        spec = encoder or self.text_encoder
        if not spec:
            raise UserError("this prediction does not record its text encoder; pass one (e.g. minilm)")
        return self.relevance(embed_texts(list(texts), spec, self.text_template))

    # ------------------------------------------------------------------ persistence

    def to_npz_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of `predictions.npz` (strings as unicode arrays: loadable without pickle)."""
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(FORMAT_VERSION, np.int32),
            "images": self.images,
            "points": self.points.astype(np.float32),
            "confidence": self.confidence.astype(np.float32),
            "camera_poses": self.camera_poses.astype(np.float32),
            "intrinsics": self.intrinsics.astype(np.float32),
            "semantic": self.semantic.astype(np.int32),
            "instance": self.instance.astype(np.int32),
            "class_names": np.array(self.class_names, dtype=np.str_),
            "is_thing": self.is_thing.astype(bool),
            "frame_names": np.array(self.frame_names, dtype=np.str_),
            "segments_json": np.array(json.dumps([s.to_dict() for s in self.segments])),
            "notes": np.array(self.notes, dtype=np.str_),
            "min_confidence": np.array(self.min_confidence, np.float64),
            "text_encoder": np.array(self.text_encoder, dtype=np.str_),
            "text_template": np.array(self.text_template, dtype=np.str_),
        }
        optional = {
            "query_embeddings": (self.query_embeddings, np.float32),
            "query_mask_logits": (self.query_mask_logits, np.float16),
            "query_class_logits": (self.query_class_logits, np.float32),
            "query_scores": (self.query_scores, np.float32),
            "logit_scale": (self.logit_scale, np.float32),
            "depth": (self.depth, np.float32),
        }
        for key, (value, dtype) in optional.items():
            if value is not None:
                arrays[key] = np.asarray(value, dtype)
        if self.sparse is not None:
            arrays.update(self.sparse.to_arrays())
        if self.refinement is not None:
            arrays["refinement_json"] = np.array(json.dumps(self.refinement))
        return arrays

    @classmethod
    def load(cls, path: str | Path) -> Prediction:
        """Read an OUT/ folder (or its `predictions.npz` directly) written by `save`."""
        path = Path(path)
        npz_path = path / NPZ_NAME if path.is_dir() else path
        if not npz_path.is_file():
            raise UserError(f"{npz_path} not found; pass the output folder of 'pano3d predict'")
        try:
            with np.load(npz_path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:  # truncated / not a zip
            raise UserError(f"cannot read {npz_path}: {exc}; re-run 'pano3d predict' to rewrite it") from None
        version = int(arrays.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise UserError(f"{npz_path} has format version {version}, this pano3d reads {FORMAT_VERSION}")
        try:
            logit_scale = float(arrays["logit_scale"]) if "logit_scale" in arrays else None
            return cls(
                images=arrays["images"],
                points=arrays["points"],
                confidence=arrays["confidence"],
                camera_poses=arrays["camera_poses"],
                intrinsics=arrays["intrinsics"],
                semantic=arrays["semantic"],
                instance=arrays["instance"],
                segments=[Segment.from_dict(s) for s in json.loads(str(arrays["segments_json"]))],
                class_names=[str(s) for s in arrays["class_names"]],
                is_thing=arrays["is_thing"],
                frame_names=[str(s) for s in arrays["frame_names"]],
                query_embeddings=arrays.get("query_embeddings"),
                query_mask_logits=arrays.get("query_mask_logits"),
                query_scores=arrays.get("query_scores"),
                query_class_logits=arrays.get("query_class_logits"),
                logit_scale=logit_scale,
                notes=[str(s) for s in arrays["notes"]],
                min_confidence=float(arrays.get("min_confidence", DEFAULT_MIN_CONFIDENCE)),
                text_encoder=str(arrays.get("text_encoder", "")),
                text_template=str(arrays.get("text_template", "{}")),
                depth=arrays.get("depth"),
                sparse=SparseTracks.from_arrays(arrays),
                refinement=(
                    json.loads(str(arrays["refinement_json"])) if "refinement_json" in arrays else None
                ),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise UserError(
                f"{npz_path} is incomplete or inconsistent ({exc}); re-run 'pano3d predict'"
            ) from None
