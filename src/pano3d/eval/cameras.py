"""Camera protocol: relative-pose accuracy over all frame pairs, trajectory error and focal error.

Inputs are c2w poses (N, 4, 4), OpenCV axes, of the same N frames in the same order, in any
similarity frame (the prediction's scale and origin are free). Definitions (docs/evaluation.md):

* Pairs: every unordered pair i < j of frames whose GT pose is finite.
  Relative pose i -> j: R_ij = R_j^T R_i, t_ij = R_j^T (c_i - c_j) (camera i's centre seen from j).
* Rotation error of a pair [degrees]: the angle of R_ij,gt^T R_ij,pred.
* Translation-direction error [degrees]: the angle between t_ij,gt and t_ij,pred, *not* folded to
  min(e, 180 - e): a pointmap model fixes the sign of its translations, and folding would score a
  point-mirrored trajectory as perfect. A pair whose predicted baseline is zero has error 90 degrees
  (no direction); a pair whose GT baseline is zero has no translation error and no AUC entry.
* RRA@t / RTA@t [percent]: pairs with rotation / translation error < t, t in `THRESHOLDS`.
* AUC@30 [percent]: the mean over the integer thresholds t = 1..30 degrees of the percentage of
  pairs with max(rotation error, translation error) < t (the mAA of the VGGT / Pi3 papers).
* ATE [percent of the trajectory extent]: the predicted camera centres are Sim(3)-aligned (Umeyama,
  proper rotations only: a mirrored trajectory cannot be aligned away) to the GT centres; ATE is the
  RMS of the centre residuals divided by the extent, the largest distance between two GT centres.
* Focal error [percent]: per frame, the mean over x and y of |(f_pred / size_pred) /
  (f_gt / size_gt) - 1|, focal lengths relative to the image size so resolutions may differ.

`camera_scene` returns the sufficient statistics of one scene (per-pair and per-frame errors), so a
sharded run merges to the numbers of a single run; `camera_metrics` turns them into metrics.
"""

from __future__ import annotations

import numpy as np

from pano3d.geometry.alignment import umeyama_alignment

THRESHOLDS = (5, 15, 30)  # degrees, RRA / RTA
AUC_MAX = 30  # degrees: AUC@30 over thresholds 1..30
NO_DIRECTION_DEG = 90.0  # translation error of a pair whose predicted baseline is zero
_EPS = 1e-9


def rotation_angle_deg(rotations: np.ndarray) -> np.ndarray:
    """Angle [degrees] of rotation matrices (..., 3, 3) -> (...)."""
    rotations = np.asarray(rotations, np.float64)
    cosine = (np.trace(rotations, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = rotations - np.swapaxes(rotations, -1, -2)
    sine = np.sqrt(skew[..., 2, 1] ** 2 + skew[..., 0, 2] ** 2 + skew[..., 1, 0] ** 2) / 2.0
    return np.degrees(np.arctan2(sine, cosine))  # accurate near 0 and 180 degrees, unlike arccos


def _pairs(count: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(count, k=1)
    return i, j


def relative_poses(c2w: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative rotations (P, 3, 3) and translations (P, 3) of the pairs (i, j): camera i in frame j."""
    rotation, centre = c2w[:, :3, :3], c2w[:, :3, 3]
    r_j_t = np.swapaxes(rotation[j], -1, -2)
    return r_j_t @ rotation[i], np.einsum("pab,pb->pa", r_j_t, centre[i] - centre[j])


def pair_errors(gt_c2w: np.ndarray, pred_c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation-direction errors [degrees] (P,) of all pairs i < j (module doc);
    translation error NaN where the GT baseline is zero."""
    i, j = _pairs(len(gt_c2w))
    r_gt, t_gt = relative_poses(np.asarray(gt_c2w, np.float64), i, j)
    r_pred, t_pred = relative_poses(np.asarray(pred_c2w, np.float64), i, j)
    rot_err = rotation_angle_deg(np.swapaxes(r_gt, -1, -2) @ r_pred)
    n_gt, n_pred = np.linalg.norm(t_gt, axis=1), np.linalg.norm(t_pred, axis=1)
    scale_gt = max(float(n_gt.max(initial=0.0)), _EPS)
    scale_pred = max(float(n_pred.max(initial=0.0)), _EPS)
    cosine = np.einsum("pa,pa->p", t_gt, t_pred)
    sine = np.linalg.norm(np.cross(t_gt, t_pred), axis=1)
    trans_err = np.degrees(np.arctan2(sine, cosine))
    trans_err = np.where(n_pred <= 1e-6 * scale_pred, NO_DIRECTION_DEG, trans_err)
    trans_err = np.where(n_gt <= 1e-6 * scale_gt, np.nan, trans_err)
    return rot_err, trans_err


def trajectory_error(gt_c2w: np.ndarray, pred_c2w: np.ndarray) -> dict:
    """{'ate': RMS centre error after Sim(3) [GT units], 'extent': largest GT centre distance,
    'scale': the alignment's scale}; NaN ATE with fewer than 3 frames or a degenerate alignment."""
    gt_c, pred_c = np.asarray(gt_c2w, np.float64)[:, :3, 3], np.asarray(pred_c2w, np.float64)[:, :3, 3]
    extent = float(np.linalg.norm(gt_c[:, None] - gt_c[None], axis=-1).max(initial=0.0))
    sim3 = umeyama_alignment(pred_c, gt_c)
    if len(gt_c) < 3 or sim3.degenerate:
        return {"ate": float("nan"), "extent": extent, "scale": float("nan")}
    residual = np.linalg.norm(sim3.apply(pred_c) - gt_c, axis=1)
    return {"ate": float(np.sqrt(np.mean(residual**2))), "extent": extent, "scale": float(sim3.scale)}


def focal_errors(
    gt_k: np.ndarray, gt_size: tuple[int, int], pred_k: np.ndarray, pred_size: tuple[int, int]
) -> np.ndarray:
    """Per-frame focal error [percent] (N,); sizes are (height, width) of each side's pixel grid."""
    gt_k, pred_k = np.asarray(gt_k, np.float64), np.asarray(pred_k, np.float64)
    (gh, gw), (ph, pw) = gt_size, pred_size
    ratio_x = (pred_k[:, 0, 0] / pw) / (gt_k[:, 0, 0] / gw)
    ratio_y = (pred_k[:, 1, 1] / ph) / (gt_k[:, 1, 1] / gh)
    return 100.0 * (np.abs(ratio_x - 1.0) + np.abs(ratio_y - 1.0)) / 2.0


def camera_scene(
    gt_c2w: np.ndarray,
    pred_c2w: np.ndarray,
    gt_k: np.ndarray | None = None,
    gt_size: tuple[int, int] | None = None,
    pred_k: np.ndarray | None = None,
    pred_size: tuple[int, int] | None = None,
) -> dict:
    """Camera statistics of one scene (JSON-ready): per-pair errors [degrees], trajectory error,
    per-frame focal errors [percent] (when both intrinsics are given). Frames without a finite GT
    pose are left out; `frames` counts the frames used."""
    gt_c2w, pred_c2w = np.asarray(gt_c2w, np.float64), np.asarray(pred_c2w, np.float64)
    if gt_c2w.shape != pred_c2w.shape:
        raise ValueError(f"{len(pred_c2w)} predicted camera poses for {len(gt_c2w)} GT frames")
    keep = np.isfinite(gt_c2w).all(axis=(1, 2))
    if not np.isfinite(pred_c2w[keep]).all():
        raise ValueError("predicted camera poses hold non-finite values")
    rot_err, trans_err = pair_errors(gt_c2w[keep], pred_c2w[keep])
    out = {
        "frames": int(keep.sum()),
        "rotation_error_deg": rot_err.tolist(),
        "translation_error_deg": [None if not np.isfinite(e) else float(e) for e in trans_err],
        "trajectory": trajectory_error(gt_c2w[keep], pred_c2w[keep]),
    }
    if gt_k is not None and pred_k is not None and gt_size is not None and pred_size is not None:
        out["focal_error_percent"] = focal_errors(
            np.asarray(gt_k)[keep], gt_size, np.asarray(pred_k)[keep], pred_size
        ).tolist()
    return out


def _percent_below(errors: np.ndarray, threshold: float) -> float:
    return float(100.0 * np.mean(errors < threshold)) if len(errors) else float("nan")


def auc_percent(rot_err: np.ndarray, trans_err: np.ndarray, max_threshold: int = AUC_MAX) -> float:
    """AUC@max_threshold [percent]: mean over t = 1..max of the % of pairs with max(errors) < t."""
    worst = np.maximum(rot_err, trans_err)
    if len(worst) == 0:
        return float("nan")
    return float(np.mean([_percent_below(worst, t) for t in range(1, max_threshold + 1)]))


def _scene_metrics(stats: dict) -> dict:
    rot = np.asarray(stats["rotation_error_deg"], np.float64)
    trans = np.asarray([np.nan if e is None else e for e in stats["translation_error_deg"]], np.float64)
    has_t = np.isfinite(trans)
    out: dict = {"pairs": int(len(rot))}
    for t in THRESHOLDS:
        out[f"rra_{t}"] = _percent_below(rot, t)
        out[f"rta_{t}"] = _percent_below(trans[has_t], t)
    out[f"auc_{AUC_MAX}"] = auc_percent(rot[has_t], trans[has_t])
    out["rotation_error_median_deg"] = float(np.median(rot)) if len(rot) else float("nan")
    out["translation_error_median_deg"] = float(np.median(trans[has_t])) if has_t.any() else float("nan")
    trajectory = stats["trajectory"]
    extent = trajectory["extent"]
    ate = trajectory["ate"]
    out["ate_percent_of_extent"] = (
        100.0 * ate / extent if ate is not None and extent and np.isfinite(ate) else float("nan")
    )
    if "focal_error_percent" in stats:
        out["focal_error_percent"] = float(np.mean(stats["focal_error_percent"]))
    return out


UNITS = {
    "rra_*, rta_*": "percent of pairs with an error below * degrees",
    f"auc_{AUC_MAX}": f"percent (mean over thresholds 1..{AUC_MAX} degrees)",
    "*_deg": "degrees",
    "ate_percent_of_extent": "percent of the largest distance between two GT camera centres",
    "focal_error_percent": "percent (mean over frames)",
}


def camera_metrics(stats: list[dict]) -> dict:
    """Metrics of one scene (a one-element list) or the mean over scenes of each scene's metrics."""
    per_scene = [_scene_metrics(s) for s in stats]
    if not per_scene:
        return {}
    out: dict = {}
    keys = list(dict.fromkeys(k for m in per_scene for k in m))  # union, first-seen order
    for key in keys:
        values = np.asarray([m.get(key, np.nan) for m in per_scene], np.float64)
        finite = values[np.isfinite(values)]
        out[key] = float(finite.mean()) if len(finite) else float("nan")
    out["pairs"] = int(sum(m["pairs"] for m in per_scene))
    out["units"] = UNITS
    return out
