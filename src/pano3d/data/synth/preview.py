"""Side-by-side previews (RGB | depth | semantic | instance) of generated frames, as in docs/images.

python -m pano3d.data.synth.preview docs/images/synth_0.png --seed 3 --frames 0 12 23
"""

from __future__ import annotations

import argparse
import colorsys
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from pano3d.data.synth.generate import SceneData, generate_scene, parse_size

# viridis-like anchors for depth (near = dark blue, far = yellow)
_DEPTH_ANCHORS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)


# per-class colours, mostly the familiar ScanNet / NYU40 benchmark palette
CLASS_COLORS = {
    "wall": (174, 199, 232), "floor": (152, 223, 138), "ceiling": (120, 120, 120), "window": (197, 176, 213),
    "door": (214, 39, 40), "rug": (219, 219, 141), "chair": (188, 189, 34), "table": (255, 152, 150),
    "sofa": (140, 86, 75), "bed": (255, 187, 120), "cabinet": (31, 119, 180), "shelf": (148, 103, 189),
    "lamp": (255, 127, 14), "box": (227, 119, 194), "monitor": (23, 190, 207), "plant": (0, 110, 0),
    "toilet": (44, 160, 44), "sink": (112, 128, 144),
}  # fmt: skip


def semantic_palette(class_names: Sequence[str]) -> np.ndarray:
    """(C, 3) uint8: the fixed colour of known classes, golden-ratio hues for others."""
    fallback = label_colors(len(class_names), 0.75, 0.9)
    return np.array(
        [CLASS_COLORS.get(name, tuple(fallback[i])) for i, name in enumerate(class_names)], np.uint8
    )


def colorize_depth(depth: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8; invalid (0) is black."""
    top = max_depth or float(np.percentile(depth[depth > 0], 99)) if (depth > 0).any() else 1.0
    t = np.clip(depth / max(top, 1e-6), 0, 1) * (len(_DEPTH_ANCHORS) - 1)
    low = np.floor(t).astype(int).clip(0, len(_DEPTH_ANCHORS) - 2)
    frac = (t - low)[..., None]
    rgb = _DEPTH_ANCHORS[low] * (1 - frac) + _DEPTH_ANCHORS[low + 1] * frac
    rgb[depth <= 0] = 0
    return rgb.astype(np.uint8)


def label_colors(count: int, saturation: float = 0.65, value: float = 0.95) -> np.ndarray:
    """`count` well separated colours (golden-ratio hues), (count, 3) uint8."""
    hues = (np.arange(count) * 0.618033988749895) % 1.0
    return (
        np.array([colorsys.hsv_to_rgb(h, saturation, value) for h in hues])
        .reshape(-1, 3)
        .__mul__(255)
        .astype(np.uint8)
    )


def colorize_labels(labels: np.ndarray, palette: np.ndarray, none_value: int) -> np.ndarray:
    """(H, W) ids -> (H, W, 3) uint8; `none_value` pixels are black."""
    rgb = palette[np.mod(labels, len(palette))]
    rgb[labels == none_value] = 0
    return rgb


def preview(scene: SceneData, frame_ids: Sequence[int]) -> Image.Image:
    """One row per frame: RGB, depth, semantic, instance; a legend of the classes seen at the bottom."""
    class_palette = semantic_palette(scene.class_names)
    instance_palette = label_colors(251, 0.8, 1.0)
    max_depth = float(scene.depth.max())
    rows = []
    for f in frame_ids:
        rows.append(np.concatenate([
            scene.images[f],
            colorize_depth(scene.depth[f], max_depth),
            colorize_labels(scene.semantic[f], class_palette, -1),
            colorize_labels(scene.instance[f] * 37, instance_palette, 0),
        ], axis=1))  # fmt: skip
    grid = np.concatenate(rows, axis=0)
    seen = sorted(set(np.unique(scene.semantic[list(frame_ids)]).tolist()) - {-1})
    legend_height = 16 * ((len(seen) + 3) // 4) + 20
    canvas = Image.new("RGB", (grid.shape[1], grid.shape[0] + legend_height), (255, 255, 255))
    canvas.paste(Image.fromarray(grid), (0, 0))
    draw = ImageDraw.Draw(canvas)
    width = grid.shape[1] // 4
    titles = (
        "RGB",
        f"depth: 0 m (blue) .. {max_depth:.1f} m (yellow)",
        "semantic class",
        "instance (stuff = black)",
    )
    for k, title in enumerate(titles):
        draw.text((k * width + 4, grid.shape[0] + 2), title, fill=(0, 0, 0))
    for n, class_index in enumerate(seen):
        x, y = (n % 4) * width + 4, grid.shape[0] + 18 + 16 * (n // 4)
        draw.rectangle([x, y, x + 12, y + 12], fill=tuple(int(c) for c in class_palette[class_index]))
        kind = "thing" if scene.thing_classes[class_index] else "stuff"
        draw.text((x + 16, y), f"{scene.class_names[class_index]} ({kind})", fill=(0, 0, 0))
    return canvas


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="write a preview PNG of one generated scene")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-frames", type=int, default=24)
    parser.add_argument("--size", default="224x224")
    parser.add_argument("--frames", type=int, nargs="+", default=[0, 12, 23])
    args = parser.parse_args(argv)
    scene = generate_scene(args.seed, args.num_frames, parse_size(args.size))
    preview(scene, args.frames).save(args.out)


if __name__ == "__main__":
    main()
