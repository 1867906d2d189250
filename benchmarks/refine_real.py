"""`--refine` on real photos nobody here made (docs/refine.md, "Real photos"): frames registered,
reprojection error, and the cameras against ground truth or against COLMAP's own reconstruction.

    python benchmarks/refine_real.py motorcycle                  # scikit-image's Middlebury pair
    python benchmarks/refine_real.py FOLDER [--gt condition.npz] [--colmap] [-o OUT] [--json R.json]

`motorcycle`: the Middlebury 2014 "Motorcycle" pair scikit-image ships (rectified, focal 994.978 px
at 741 px wide, the right camera along the left one's +x axis): baseline direction and focal error.
--gt NPZ: ground-truth `poses` (N, 4, 4) camera-to-world and `intrinsics` (N, 3, 3) at the photos'
size, in the photos' sorted order (Pi3's examples/room/condition.npz).
--colmap: COLMAP's own full reconstruction of the same photos (pycolmap: SIFT extraction, exhaustive
matching, incremental mapping, one shared camera; COLMAP's defaults otherwise) as the reference a
photogrammetry user would trust; the cameras are compared on the frames it registers.
Camera numbers: per frame pair the relative rotation error (degrees, `pano3d.eval.cameras`), its
median and maximum, over all frames ("all") and over the frames `--refine` registered ("reg."),
and the median focal error (percent).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from pano3d.eval.cameras import focal_errors, pair_errors
from pano3d.refine import RefineOptions, refine_prediction

FOCAL_PX, WIDTH_PX = 994.978, 741


def motorcycle_images() -> list[Path]:
    spec = importlib.util.find_spec("skimage")
    if spec is None:
        raise SystemExit("pip install scikit-image (its sample images are bundled)")
    data = Path(list(spec.submodule_search_locations)[0]) / "data"
    return [data / "motorcycle_left.png", data / "motorcycle_right.png"]


def stereo_numbers(prediction) -> dict[str, float]:
    """Focal error (%) of each view and the baseline direction error (degrees) of the pair."""
    width = prediction.images.shape[2]
    focal = prediction.intrinsics[:, 0, 0].astype(np.float64) * WIDTH_PX / width
    poses = prediction.camera_poses.astype(np.float64)
    right_in_left = poses[0, :3, :3].T @ (poses[1, :3, 3] - poses[0, :3, 3])
    cos = right_in_left[0] / max(np.linalg.norm(right_in_left), 1e-12)
    return {
        "focal_px_at_741": focal.round(1).tolist(),
        "focal_error_pct": (np.abs(focal / FOCAL_PX - 1) * 100).round(1).tolist(),
        "baseline_direction_error_deg": round(float(np.degrees(np.arccos(np.clip(cos, -1, 1)))), 2),
    }


def colmap_reference(paths: list[Path]) -> dict:
    """COLMAP's own reconstruction of the photos: {stem: (c2w (4, 4), focal px, (H, W))}."""
    import pycolmap

    with tempfile.TemporaryDirectory(prefix="pano3d-colmap-ref-") as tmp:
        images = Path(tmp) / "images"
        images.mkdir()
        for path in paths:
            shutil.copy(path, images / path.name)
        database = Path(tmp) / "database.db"
        pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE)
        pycolmap.match_exhaustive(database)
        (Path(tmp) / "sparse").mkdir()
        models = pycolmap.incremental_mapping(database, images, Path(tmp) / "sparse")
    if not models:
        return {}
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    out = {}
    for image in rec.images.values():
        if image.has_pose:
            w2c = np.eye(4)
            w2c[:3, :4] = image.cam_from_world().matrix()
            camera = rec.cameras[image.camera_id]
            out[Path(image.name).stem] = (np.linalg.inv(w2c), camera.params[0], (camera.height, camera.width))
    return out


def camera_numbers(prediction, truth: dict, registered: np.ndarray) -> dict:
    """Relative rotation errors against `truth` ({frame name: (c2w, focal, (H, W))}) on the frames
    it has, over all of them and over the registered ones; median focal error."""
    names = prediction.frame_names
    have = np.array([name in truth for name in names])
    result = {"compared_frames": int(have.sum())}
    for key, frames in (("all", have), ("reg", have & registered)):
        index = np.flatnonzero(frames)
        if len(index) < 2:
            result[key] = None
            continue
        gt = np.stack([truth[names[i]][0] for i in index])
        rot, _ = pair_errors(gt, prediction.camera_poses[index].astype(np.float64))
        result[key] = {"median_deg": round(float(np.median(rot)), 2), "max_deg": round(float(rot.max()), 2)}
    index = np.flatnonzero(have)
    if len(index):
        gt_k = np.stack([np.diag([truth[names[i]][1], truth[names[i]][1], 1.0]) for i in index])
        errors = focal_errors(
            gt_k, truth[names[index[0]]][2], prediction.intrinsics[index], prediction.images.shape[1:3]
        )
        result["focal_error_pct"] = round(float(np.median(errors)), 1)
    return result


def ground_truth(path: Path, names: list[str]) -> dict:
    with np.load(path, allow_pickle=False) as data:
        poses, intrinsics = data["poses"].astype(np.float64), data["intrinsics"].astype(np.float64)
        size = tuple(data["depths"].shape[1:3]) if "depths" in data.files else None
    if size is None:
        raise SystemExit(f"{path}: needs `depths` (N, H, W) for the intrinsics' image size")
    return {
        name: (poses[k], float(np.sqrt(intrinsics[k, 0, 0] * intrinsics[k, 1, 1])), size)
        for k, name in enumerate(names)
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("inputs", nargs="+")
    parser.add_argument("--model", default="pano3d-synth-small")
    parser.add_argument("--matcher", default="sift", choices=("auto", "xfeat", "sift"))
    parser.add_argument("--max-keypoints", type=int, default=RefineOptions().max_keypoints)
    parser.add_argument("--gt", type=Path, help="ground-truth poses / intrinsics (npz)")
    parser.add_argument("--colmap", action="store_true", help="compare with COLMAP's own reconstruction")
    parser.add_argument("-o", "--output", help="write the refined outputs here")
    parser.add_argument("--json", type=Path, help="write the result here")
    args = parser.parse_args()
    import pano3d
    from pano3d.inference.inputs import collect_inputs, list_image_files
    from pano3d.inference.loading import load_model

    stereo = args.inputs == ["motorcycle"]
    paths = motorcycle_images() if stereo else [Path(p) for p in list_image_files(args.inputs)]
    model = load_model(args.model)
    frames = collect_inputs([str(p) for p in paths])
    start = time.perf_counter()
    prediction = pano3d.predict(model, frames)
    predict_seconds = time.perf_counter() - start
    options = RefineOptions(matcher=args.matcher, max_keypoints=args.max_keypoints)
    refined, report = refine_prediction(prediction, options, frames.images)
    registered = np.array([report.refined and n not in report.unregistered for n in prediction.frame_names])
    result = {"photos": len(paths), "predict_s": round(predict_seconds, 1), "report": report.to_dict()}
    if stereo:
        result["model"], result["refined"] = stereo_numbers(prediction), stereo_numbers(refined)
    references = {}
    if args.gt:
        references["gt"] = ground_truth(args.gt, prediction.frame_names)
    if args.colmap:
        start = time.perf_counter()
        references["colmap"] = colmap_reference(paths)
        result["colmap_s"] = round(time.perf_counter() - start, 1)
        result["colmap_registered"] = len(references["colmap"])
    for key, truth in references.items():
        result[f"model_vs_{key}"] = camera_numbers(prediction, truth, registered)
        result[f"refined_vs_{key}"] = camera_numbers(refined, truth, registered)
    if args.output:
        import pycolmap

        folder = pano3d.save(refined, args.output)
        rec = pycolmap.Reconstruction(str(Path(folder) / "colmap" / "sparse" / "0"))
        result["colmap_export"] = {
            "images": rec.num_reg_images(),
            "points": rec.num_points3D(),
            "observations": rec.compute_num_observations(),
            "mean_reprojection_error": rec.compute_mean_reprojection_error(),
        }
    print(report.summary())
    text = json.dumps(result, indent=1, default=float)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
