"""Preview images (docs/images/synth_*.png)."""

from __future__ import annotations

import numpy as np

from pano3d.data.synth.generate import generate_scene
from pano3d.data.synth.preview import colorize_depth, preview, semantic_palette


def test_preview_layout_and_colours():
    scene = generate_scene(seed=1, frames=2, size=(40, 30))
    image = np.asarray(preview(scene, [0, 1]))
    assert image.shape[1] == 4 * 40 and image.shape[0] > 2 * 30
    assert np.array_equal(image[:30, :40], scene.images[0])  # first panel is the RGB frame
    palette = semantic_palette(scene.class_names)
    assert len({tuple(c) for c in palette}) == len(scene.class_names)  # one distinct colour per class
    depth = colorize_depth(np.array([[0.0, 1.0, 2.0]]))
    assert (depth[0, 0] == 0).all() and not np.array_equal(depth[0, 1], depth[0, 2])
