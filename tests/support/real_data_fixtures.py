"""Writers of tiny scene folders in the ScanNet / ScanNet++ / HyperSim layouts, for the reader tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

# raw ScanNet ids in our tiny combined TSV: wall, chair, floor, a class outside ScanNet20
RAW_TSV = "id\traw_category\tcategory\tcount\tnyu40id\tnyu40class\n" \
          "1\twall\twall\t100\t1\twall\n2\tchair\tchair\t50\t5\tchair\n" \
          "3\tfloor\tfloor\t80\t2\tfloor\n40\tpipe\tpipe\t3\t40\totherprop\n"


def write_png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)


def write_matrix(path: Path, matrix: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(" ".join(f"{v:.9g}" for v in row) for row in matrix) + "\n")


def pose(frame: int) -> np.ndarray:
    c2w = np.eye(4)
    c2w[:3, 3] = [0.1 * frame, 0.0, 0.0]
    return c2w


def label_image(height: int, width: int) -> np.ndarray:
    """Left half raw id 1 (wall), right half raw id 2 (chair), bottom row raw 40 (not in ScanNet20)."""
    labels = np.ones((height, width), dtype=np.uint16)
    labels[:, width // 2 :] = 2
    labels[-1, :] = 40
    return labels


def write_scannet_scene(root: Path, name: str = "scene0000_00", frames: int = 6, lost: int = 2) -> Path:
    """Colour 16×12 (JPEG), depth 8×6 mm, labels at colour size; frame `lost` has a -inf pose."""
    scene = root / name
    rng = np.random.default_rng(0)
    k_color = np.array([[20.0, 0, 7.5, 0], [0, 20.0, 5.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    k_depth = np.array([[10.0, 0, 3.5, 0], [0, 10.0, 2.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    write_matrix(scene / "intrinsic" / "intrinsic_color.txt", k_color)
    write_matrix(scene / "intrinsic" / "intrinsic_depth.txt", k_depth)
    for i in range(frames):
        scene.joinpath("color").mkdir(parents=True, exist_ok=True)
        Image.fromarray(rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)).save(scene / "color" / f"{i}.jpg")
        write_png(scene / "depth" / f"{i}.png", np.full((6, 8), 1000 + 10 * i, dtype=np.uint16))
        write_png(scene / "label-filt" / f"{i}.png", label_image(12, 16))
        instance = np.zeros((12, 16), dtype=np.uint8)
        instance[:, :8] = 1  # the wall is object 1 (stuff: dropped), the chair object 2
        instance[:, 8:] = 2
        write_png(scene / "instance-filt" / f"{i}.png", instance)
        matrix = pose(i)
        if i == lost:
            matrix = np.full((4, 4), -np.inf)
        write_matrix(scene / "pose" / f"{i}.txt", matrix)
    return scene


def write_scannet_25k_scene(root: Path, name: str = "scene0000_00", frames: int = 3) -> Path:
    """`scannet_frames_25k` layout: every 100th frame, 6-digit names, intrinsics at the scene root, NYU40
    uint8 labels and uint16 label * 1000 + k instances (k counts the objects of a label in the frame, in the
    order of their raw instance ids, as BenchmarkScripts/2d_helpers writes them)."""
    scene = root / name
    rng = np.random.default_rng(1)
    write_matrix(scene / "intrinsics_color.txt", np.array([[20.0, 0, 7.5, 0], [0, 20.0, 5.5, 0], [0, 0, 1, 0],
                                                           [0, 0, 0, 1]]))  # fmt: skip
    write_matrix(scene / "intrinsics_depth.txt", np.array([[10.0, 0, 3.5, 0], [0, 10.0, 2.5, 0], [0, 0, 1, 0],
                                                           [0, 0, 0, 1]]))  # fmt: skip
    for i in range(frames):
        stem = f"{100 * i:06d}"
        scene.joinpath("color").mkdir(parents=True, exist_ok=True)
        colour = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
        Image.fromarray(colour).save(scene / "color" / f"{stem}.jpg")
        write_png(scene / "depth" / f"{stem}.png", np.full((6, 8), 1500, dtype=np.uint16))
        label = np.ones((12, 16), np.uint8)  # NYU40 wall
        label[:, 8:12] = 5  # a chair
        label[:, 12:] = 5  # a second chair
        label[-1] = 0  # unannotated
        write_png(scene / "label" / f"{stem}.png", label)
        instance = np.full((12, 16), 1 * 1000 + 1, np.uint16)  # the wall, k = 1
        instance[:, 8:12] = 5 * 1000 + 1 + (i % 2)  # chair order swaps in odd frames: ids are frame-local
        instance[:, 12:] = 5 * 1000 + 2 - (i % 2)
        instance[-1] = 0 * 1000 + 1  # the unannotated region is "object" 1 of label 0
        write_png(scene / "instance" / f"{stem}.png", instance)
        write_matrix(scene / "pose" / f"{stem}.txt", pose(i))
    return scene


def nerfstudio_transform(c2w_opencv: np.ndarray) -> np.ndarray:
    """The toolkit's `common/utils/nerfstudio.py` conversion, step by step: OpenCV -> OpenGL camera axes,
    then world rows x <-> y swapped and z negated."""
    c2w = np.array(c2w_opencv, np.float64)
    c2w[0:3, 1:3] *= -1
    c2w = c2w[np.array([1, 0, 2, 3]), :]
    c2w[2, :] *= -1
    return c2w


def panoptic_rgb(semantic: np.ndarray, instance: np.ndarray, cls_sep: int = 256) -> np.ndarray:
    """PanSt3R's id2rgb of id = instance * cls_sep + class (id 0 = no annotation)."""
    ids = np.where(semantic >= 0, instance * cls_sep + semantic, 0).astype(np.int64)
    return np.stack([ids % 256, ids // 256 % 256, ids // 65536], axis=-1).astype(np.uint8)


def scannetpp_labels(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Left floor (top-100 index 2, stuff) object 3, right table (index 3) object 5; top row unlabelled."""
    semantic = np.full((height, width), 2, np.int64)
    semantic[:, width // 2 :] = 3
    semantic[0] = -1
    instance = np.where(semantic == 3, 5, np.where(semantic == 2, 3, 0))
    return semantic, instance


def write_scannetpp_scene(
    root: Path, name: str = "0a5c013435", frames: int = 4, device: str = "dslr"
) -> Path:
    """nerfstudio layout: images 12×8 stored at half the 24×16 calibration (COLMAP cx = w / 2); poses written
    by the toolkit's nerfstudio conversion of `pose(i)`; panoptic PNGs in PanSt3R's encoding."""
    scene = root / name / device
    image_dir, depth_dir, transforms = {
        "dslr": ("undistorted_images", "undistorted_depths", "transforms_undistorted.json"),
        "iphone": ("rgb", "depth", "transforms.json"),
    }[device]
    suffix = ".JPG" if device == "dslr" else ".jpg"
    entries = []
    semantic, instance = scannetpp_labels(8, 12)
    for i in range(frames):
        stem = f"DSC{i:05d}" if device == "dslr" else f"frame_{i:06d}"
        (scene / image_dir).mkdir(parents=True, exist_ok=True)
        image = Image.fromarray(np.full((8, 12, 3), 40 * i, dtype=np.uint8))
        image.save(scene / image_dir / f"{stem}{suffix}")
        write_png(scene / depth_dir / f"{stem}.png", np.full((4, 6), 2000, dtype=np.uint16))
        write_png(scene / "panoptic" / f"{stem}.png", panoptic_rgb(semantic, instance))
        matrix = nerfstudio_transform(pose(i)).tolist()
        bad = i == frames - 1
        entries.append({"file_path": f"{stem}{suffix}", "transform_matrix": matrix, "is_bad": bad})
    meta = {"fl_x": 30.0, "fl_y": 30.0, "cx": 12.0, "cy": 8.0, "w": 24, "h": 16, "frames": entries[::-1]}
    (scene / "nerfstudio").mkdir(parents=True, exist_ok=True)
    (scene / "nerfstudio" / transforms).write_text(json.dumps(meta))
    return scene.parent


def write_panst3r_scene(root: Path, name: str = "0a5c013435") -> Path:
    """PanSt3R's preprocess_scannetpp.py output: 2 DSLR + 1 iPhone frames (12×9), COLMAP-convention K."""
    scene = root / name
    names = ["DSC00010", "DSC00020", "frame_000040"]
    k = np.array([[10.0, 0, 6.0], [0, 10.0, 4.5], [0, 0, 1]])  # COLMAP: centre of 12×9 at (6, 4.5)
    semantic, instance = scannetpp_labels(9, 12)
    for i, stem in enumerate(names):
        write_png(scene / "images" / f"{stem}.jpg", np.full((9, 12, 3), 30 * i, np.uint8))
        write_png(scene / "depth" / f"{stem}.png", np.full((9, 12), 1250 + i, np.uint16))
        write_png(scene / "panoptic" / f"{stem}.png", panoptic_rgb(semantic, instance))
    np.savez(scene / "scene_metadata.npz", trajectories=np.stack([pose(i) for i in range(3)]),
             intrinsics=np.stack([k] * 3), images=np.array(names), pairs=np.zeros((0, 3)),
             cls_sep=256)  # fmt: skip
    return scene


def write_scannetpp_toolkit_scene(root: Path, semantics_root: Path, name: str = "0a5c013435",
                                  with_semantics_png: bool = True) -> Path:
    """Official toolkit iPhone outputs: rgb 16×12, COLMAP text model (OPENCV camera, world-to-camera
    quaternions), render_depth uint16 mm, semantics_2d obj_ids (.pth of a numpy array) and semantics PNGs
    (top-100 index, 255 ignore) for every 2nd image; segments_anno.json with the object labels."""
    import torch
    from scipy.spatial.transform import Rotation

    scene = root / name
    device = scene / "iphone"
    (device / "colmap").mkdir(parents=True, exist_ok=True)
    (device / "colmap" / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n1 OPENCV 16 12 20.0 21.0 8.0 6.0 0.01 0 0 0\n"
    )
    lines = ["# Image list with two lines of data per image:"]
    for i in range(4):
        w2c = np.linalg.inv(pose(i) @ _yaw(0.2 * i))
        qx, qy, qz, qw = Rotation.from_matrix(w2c[:3, :3]).as_quat()
        t = w2c[:3, 3]
        lines += [f"{i + 1} {qw} {qx} {qy} {qz} {t[0]} {t[1]} {t[2]} 1 frame_{10 * i:06d}.jpg", ""]
    (device / "colmap" / "images.txt").write_text("\n".join(lines) + "\n")
    semantic, instance = scannetpp_labels(12, 16)
    obj_ids = np.where(semantic == 3, 7, np.where(semantic == 2, 4, 0))  # objectIds of segments_anno.json
    obj_ids[-1, :2] = 9  # an object whose label is not a top-100 class
    for i in range(4):
        stem = f"frame_{10 * i:06d}"
        write_png(device / "rgb" / f"{stem}.jpg", np.full((12, 16, 3), 50, np.uint8))
        write_png(device / "render_depth" / f"{stem}.png", np.full((12, 16), 1800, np.uint16))
        if i % 2:
            continue
        (semantics_root / "obj_ids" / name).mkdir(parents=True, exist_ok=True)
        torch.save(obj_ids.astype(np.int32), semantics_root / "obj_ids" / name / f"{stem}.jpg.pth")
        if with_semantics_png:
            png = np.where(semantic >= 0, semantic, 255).astype(np.uint8)
            png[-1, :2] = 255
            write_png(semantics_root / "semantics" / name / f"{stem}.jpg.png", png)
    groups = [{"objectId": 4, "label": "floor", "segments": []},
              {"objectId": 7, "label": "table", "segments": []},
              {"objectId": 9, "label": "spaceship", "segments": []}]  # fmt: skip
    (scene / "scans").mkdir(parents=True, exist_ok=True)
    (scene / "scans" / "segments_anno.json").write_text(json.dumps({"segGroups": groups}))
    return scene


def _yaw(angle: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    return out


def write_hdf5(path: Path, array: np.ndarray) -> None:
    import h5py

    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as handle:
        handle.create_dataset("dataset", data=array)


def hypersim_distances(name: str, size: tuple[int, int], plane_z: float, meters_per_unit: float,
                       orientation: np.ndarray) -> np.ndarray:
    """Ray length (m) to the world plane z = plane_z (asset units) from a camera at z = 0, cast as the
    toolkit's ray-casting example does: rays M_cam_from_uv · (u, v, 1) on its uv grid, rotated to world."""
    from pano3d.data.real.hypersim_cameras import camera_table

    row = camera_table()[name]
    m_cam_from_uv = np.array([[float(row[f"M_cam_from_uv_{i}{j}"]) for j in range(3)] for i in range(3)])
    height, width = size
    u, v = np.meshgrid(np.linspace(-1 + 1 / width, 1 - 1 / width, width),
                       np.linspace(-1 + 1 / height, 1 - 1 / height, height)[::-1])  # fmt: skip
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ m_cam_from_uv.T @ np.asarray(orientation).T
    t = plane_z / rays[..., 2]
    return t * np.linalg.norm(rays, axis=-1) * meters_per_unit


def write_hypersim_scene(
    root: Path, name: str = "ai_001_001", camera: str = "cam_00", frames: int = 4,
    size: tuple[int, int] = (12, 16), orientation: np.ndarray | None = None,
) -> Path:
    """Frames of `size` (HyperSim's 3:4 aspect) as the HyperSim download holds them: the camera sits 2
    asset units (= 1 m) along x per frame, a flat wall 6 asset units (3 m) ahead (world z = -6; the camera
    looks down -z), depth_meters as float16 ray lengths from the toolkit's own ray casting."""
    orientation = np.eye(3) if orientation is None else np.asarray(orientation, np.float64)
    scene = root / name
    (scene / "_detail").mkdir(parents=True, exist_ok=True)
    (scene / "_detail" / "metadata_scene.csv").write_text(
        "parameter_name,parameter_value\nmeters_per_asset_unit,0.5\n"
    )
    write_hdf5(scene / "_detail" / camera / "camera_keyframe_positions.hdf5",
               np.array([[2.0 * i, 0, 0] for i in range(frames)]))
    write_hdf5(scene / "_detail" / camera / "camera_keyframe_orientations.hdf5",
               np.stack([orientation] * frames))
    height, width = size
    distance = hypersim_distances(name, size, -6.0, 0.5, orientation)
    distance[0, 0] = np.nan
    semantic = np.full((height, width), 1, dtype=np.int16)  # wall
    semantic[:, width // 2 :] = 5  # chair
    semantic[-1] = -1
    instance = np.full((height, width), -1, dtype=np.int16)
    instance[:, width // 2 :] = 0  # HyperSim instance ids start at 0
    for i in range(frames):
        images = scene / "images"
        (images / f"scene_{camera}_final_preview").mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((height, width, 3), 100, dtype=np.uint8)).save(
            images / f"scene_{camera}_final_preview" / f"frame.{i:04d}.tonemap.jpg")
        geometry = images / f"scene_{camera}_geometry_hdf5"
        write_hdf5(geometry / f"frame.{i:04d}.depth_meters.hdf5", distance.astype(np.float16))
        write_hdf5(geometry / f"frame.{i:04d}.semantic.hdf5", semantic)
        write_hdf5(geometry / f"frame.{i:04d}.semantic_instance.hdf5", instance)
    return scene
