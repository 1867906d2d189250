"""Read evaluation inputs from disk: GT scene folders and per-scene prediction files.

GT scene folder (procedural / ScanNet-like layout), read by `pano3d.data.reader.SceneFiles`, the reader
training uses too (the frames, depth scale and intrinsics rules are its own):
    depth/<f>.png      uint16 depth in 1 / depth_scale m (meta.json `depth_scale`, default 1000; 0 = invalid)
    pose/<f>.txt       4x4 camera-to-world (OpenCV axes); non-finite = no pose
    intrinsic/<f>.txt  3x3 or 4x4 (top-left 3x3 used), else the shared `intrinsic_depth.txt`, else
                       `intrinsic_color.txt`
    label/<f>.png      semantic label per pixel (disk value, see below); resized (nearest) to the depth size
    instance/<f>.png   instance id per pixel, 0 = none
    *_labels.ply       GT mesh with per-vertex `label` and `instance` (or `instance_id` / `objectId`)
    meta.json          {"class_names": [...], "thing_classes": [...names or bools...]} -> disk label v means
                       class id v - 1 (0 = unlabelled -> -1), as written by `pano3d synth`; or
                       {"class_set": "scannet20" | ... } -> disk labels are that set's class ids (id + 1
                       for sets whose ids start at 0: synth, scannetpp100/84, class files). `--classes`
                       replaces the class information of meta.json with the same rule.
Prediction file `<pred>/<scene>/predictions.npz` (the file `pano3d predict` writes; keys used here, all
optional except what a protocol needs): `semantic` (N, h, w) class index into `class_names` (-1 = none),
`instance` (N, h, w) segment id, `class_probs` (N, h, w, C) over `class_names`, `query_mask_logits`
(K, N, h', w') or `query_mask_probs`, `query_scores` (K,), `query_class_logits` (K, C + 1) or
`query_classes` (K,) indices, `points` (N, h, w, 3), `confidence` (N, h, w), `depth` (N, h, w) or
`camera_poses` (N, 4, 4) c2w to derive it from `points`, `frame_names` (N,) or `frame_indices` (N,) into the
GT frames, `refinement_json` (what `predict --refine` did; recorded in the report). Without
`class_names`, class values are GT class ids. Loaded with allow_pickle=False.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from pano3d.classes import load_class_set
from pano3d.classes.class_set import BUILTIN_NAMES
from pano3d.data.reader import SceneFiles, list_scene_folders
from pano3d.errors import UserError
from pano3d.eval.scene import SceneGroundTruth, ScenePrediction
from pano3d.geometry.arrays import nearest_resize

PREDICTION_FILE = "predictions.npz"


def list_scenes(data_dir: Path) -> list[Path]:
    """Scene folders under `data_dir` (folders with a `depth/` subfolder), or `data_dir` itself, by name."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise UserError(f"--data folder {data_dir} does not exist")
    scenes = list_scene_folders(data_dir, include_root=True)
    if not scenes:
        raise UserError(f"no scene folders (with a depth/ subfolder) in {data_dir}")
    return scenes


def _disk_offset(class_ids) -> int:
    """Disk label = class id + 1 for sets whose ids start at 0 (disk 0 = unlabelled), else the id itself."""
    return 1 if min(class_ids) == 0 else 0


def _class_info(files: SceneFiles, classes_override: str | None):
    """(class_ids, class_names, thing_ids, label_offset) of a scene."""
    if classes_override:
        cs = load_class_set(classes_override)
        return cs.ids, cs.names, cs.thing_ids, _disk_offset(cs.ids)
    meta_path, meta = files.meta_path, files.meta
    if meta_path is None:
        raise UserError(f"{files.path}: no meta.json with class_names / class_set; pass --classes NAME|FILE")
    if "class_set" in meta:
        # only built-in names: a file path in a dataset's meta.json could point anywhere on disk
        if str(meta["class_set"]).lower() not in BUILTIN_NAMES:
            raise UserError(
                f"{meta_path}: 'class_set' {str(meta['class_set'])[:80]!r} is not a built-in class set "
                f"({', '.join(BUILTIN_NAMES)}); for a class file pass --classes FILE"
            )
        cs = load_class_set(str(meta["class_set"]))
        return cs.ids, cs.names, cs.thing_ids, _disk_offset(cs.ids)
    names = meta.get("class_names")
    if not isinstance(names, list) or not names:
        raise UserError(f"{meta_path}: needs a non-empty 'class_names' list or a 'class_set' name")
    things = meta.get("thing_classes", [])
    if things and all(isinstance(t, bool) for t in things):
        thing_ids = tuple(i for i, t in enumerate(things) if t)
    else:
        thing_ids = tuple(names.index(t) for t in things if t in names)
    return tuple(range(len(names))), tuple(str(n) for n in names), thing_ids, 1


def _read_mesh(scene_dir: Path, offset: int):
    candidates = sorted(scene_dir.glob("*labels.ply"))  # ScanNet: <scene>_vh_clean_2.labels.ply
    if not candidates:
        return None, None, None
    import trimesh

    path = candidates[0]
    try:
        mesh = trimesh.load(path, process=False)
        vertex = mesh.metadata["_ply_raw"]["vertex"]["data"]
    except Exception as exc:  # trimesh raises many types on bad files
        raise UserError(f"cannot read mesh {path}: {exc}") from None
    fields = vertex.dtype.names or ()
    inst_field = next((f for f in ("instance", "instance_id", "objectId") if f in fields), None)
    if "label" not in fields or inst_field is None:
        raise UserError(f"{path}: vertices need 'label' and 'instance' properties, found {fields}")
    label = vertex["label"].astype(np.int64)
    semantic = np.where(label > 0, label - offset, -1) if offset else label
    return np.asarray(mesh.vertices, np.float64), semantic, vertex[inst_field].astype(np.int64)


GT_FIELDS = ("depth", "intrinsics", "pose", "label", "instance")  # evaluation reads no colour


def read_scene(scene_dir: Path, classes_override: str | None = None) -> SceneGroundTruth:
    """Ground truth of one scene folder (layout in the module docstring); labels are resized
    (nearest) to the depth grid."""
    scene_dir = Path(scene_dir)
    files = SceneFiles(scene_dir)
    stems = files.frames
    class_ids, class_names, thing_ids, offset = _class_info(files, classes_override)
    frames = [files.read(s, GT_FIELDS) for s in stems]
    depth = np.stack([f["depth"] for f in frames])
    size = depth.shape[1:]
    poses = np.stack([f["pose"] for f in frames])
    intrinsics = np.stack([f["intrinsics"] for f in frames])
    raw = np.stack([nearest_resize(f["label"], size) for f in frames])
    semantic = np.where(raw > 0, raw - offset, -1) if offset else raw
    instance = np.stack([nearest_resize(f["instance"], size) for f in frames])
    vertices, vertex_semantic, vertex_instance = _read_mesh(scene_dir, offset)
    return SceneGroundTruth(
        scene_dir.name, depth, intrinsics, poses, semantic, instance, tuple(class_ids), tuple(class_names),
        tuple(thing_ids), vertices, vertex_semantic, vertex_instance, tuple(stems),
    )  # fmt: skip


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, np.float32)))


def _class_mapping(pred_names, gt: SceneGroundTruth) -> np.ndarray:
    """GT class id for each prediction class index (an id outside the GT set where the name is unknown)."""
    lookup = dict(zip(gt.class_names, gt.class_ids))
    missing = np.iinfo(np.int64).min
    return np.array([lookup.get(str(n), missing) for n in pred_names], np.int64)


def read_prediction(path: Path, gt: SceneGroundTruth) -> tuple[ScenePrediction, np.ndarray]:
    """Prediction of one scene and the GT frame indices (N,) it covers (format in the module docstring)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise UserError(
            f"prediction file {path} not found (expected <pred>/<scene>/{PREDICTION_FILE})"
        ) from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:  # truncated / not a zip
        raise UserError(f"cannot read {path}: {exc}; re-run 'pano3d predict' to rewrite it") from None
    return prediction_from_arrays(arrays, gt, str(path))


def prediction_from_arrays(
    arrays: dict[str, np.ndarray], gt: SceneGroundTruth, source: str
) -> tuple[ScenePrediction, np.ndarray]:
    """`ScenePrediction` and GT frame indices (N,) from the arrays of a prediction file; `source` names it."""
    frames = _frame_indices(arrays, gt, source)
    names = arrays.get("class_names")
    to_gt = _class_mapping(names, gt) if names is not None else None

    def map_ids(values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, np.int64)
        if to_gt is None:
            return values
        return np.where(values >= 0, to_gt[np.clip(values, 0, len(to_gt) - 1)], -1)

    pred = ScenePrediction()
    if "semantic" in arrays:
        pred.semantic = map_ids(arrays["semantic"])
    if "instance" in arrays:
        pred.instance = np.asarray(arrays["instance"], np.int64)
    masks = arrays.get("query_mask_probs")
    if masks is None and "query_mask_logits" in arrays:
        masks = _sigmoid(arrays["query_mask_logits"])
    class_logits = arrays.get("query_class_logits")
    if masks is not None:
        pred.mask_probs = np.asarray(masks, np.float32)
        class_probs = None
        if class_logits is not None:
            logits = np.asarray(class_logits, np.float64)
            exp = np.exp(logits - logits.max(axis=1, keepdims=True))
            class_probs = (exp / exp.sum(axis=1, keepdims=True))[:, :-1]  # (K, C), no-object dropped
        if "query_classes" in arrays:
            pred.query_classes = map_ids(arrays["query_classes"])
        elif class_probs is not None:
            pred.query_classes = map_ids(class_probs.argmax(axis=1))
        if "query_scores" in arrays:
            pred.query_scores = np.asarray(arrays["query_scores"], np.float64)
        elif class_probs is not None:
            pred.query_scores = class_probs.max(axis=1)
    pred.class_probs = _class_probabilities(arrays, pred, class_logits, to_gt, gt)
    for key in ("points", "confidence", "depth", "camera_poses", "intrinsics"):
        if key in arrays:
            setattr(pred, key, np.asarray(arrays[key], np.float64))
    if "refinement_json" in arrays:
        pred.refinement = _refinement(arrays["refinement_json"], source)
    if pred.depth is None and pred.points is not None and "camera_poses" in arrays:
        w2c = np.linalg.inv(np.asarray(arrays["camera_poses"], np.float64))
        pred.depth = np.einsum("nj,nhwj->nhw", w2c[:, 2, :3], pred.points) + w2c[:, None, None, 2, 3]
    return pred, frames


def _refinement(value: np.ndarray, source: str) -> dict:
    """The `RefineReport` dict stored as `refinement_json` (`pano3d predict --refine`)."""
    try:
        data = json.loads(str(value))
    except ValueError as exc:
        raise UserError(f"{source}: refinement_json is not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise UserError(f"{source}: refinement_json is not a JSON object")
    return data


def _class_probabilities(arrays, pred: ScenePrediction, class_logits, to_gt, gt) -> np.ndarray | None:
    """(N, h, w, C_gt) probabilities over the GT classes: stored `class_probs`, else the query marginal
    sum_k p_k(c) * mask_k (Mask2Former semantic inference); None when neither is available."""
    if "class_probs" in arrays:
        probs = np.asarray(arrays["class_probs"], np.float32)
    elif pred.mask_probs is not None and class_logits is not None:
        logits = np.asarray(class_logits, np.float64)
        exp = np.exp(logits - logits.max(axis=1, keepdims=True))
        per_query = (exp / exp.sum(axis=1, keepdims=True))[:, :-1].astype(np.float32)
        probs = np.einsum("kc,knhw->nhwc", per_query, pred.mask_probs)
    else:
        return None
    if to_gt is None:
        return probs
    out = np.zeros(probs.shape[:3] + (len(gt.class_ids),), np.float32)
    gt_index = {c: i for i, c in enumerate(gt.class_ids)}
    for src, class_id in enumerate(to_gt):
        if int(class_id) in gt_index:
            out[..., gt_index[int(class_id)]] += probs[..., src]
    return out


def _frame_indices(arrays: dict, gt: SceneGroundTruth, path: str) -> np.ndarray:
    if "frame_indices" in arrays:
        frames = np.asarray(arrays["frame_indices"], np.int64).reshape(-1)
        if frames.size and (frames.min() < 0 or frames.max() >= len(gt.depth)):
            raise UserError(f"{path}: frame_indices outside 0..{len(gt.depth) - 1}")
        return frames
    if "frame_names" in arrays:
        position = {name: i for i, name in enumerate(gt.frame_names)}
        names = [str(n) for n in arrays["frame_names"]]
        unknown = [n for n in names if n not in position and Path(n).stem not in position]
        if unknown:
            raise UserError(f"{path}: frame names {unknown[:3]} are not frames of scene {gt.name}")
        return np.array([position.get(n, position.get(Path(n).stem)) for n in names], np.int64)
    for key in ("semantic", "points", "depth", "instance"):
        if key in arrays:
            if len(arrays[key]) != len(gt.depth):
                raise UserError(
                    f"{path}: {len(arrays[key])} frames but scene {gt.name} has {len(gt.depth)}; "
                    "store frame_names or frame_indices"
                )
            break
    return np.arange(len(gt.depth))
