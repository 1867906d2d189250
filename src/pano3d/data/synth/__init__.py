"""Procedural multi-view panoptic scenes (`pano3d synth`).

    from pano3d.data.synth import generate_scene, write_scene, generate_dataset, SYNTH_CLASSES
    scene = generate_scene(seed=0, frames=24, size=(224, 224))   # arrays in memory
    write_scene(scene, "out/scene_0000")                         # ScanNet-like folder

Modules: classes (versioned class list), textures, objects, room, scene (layout), trajectory
(camera paths), render (ray casting), generate (SceneData), writer (folders, datasets), preview.
"""

from pano3d.data.synth.classes import CLASS_NAMES, CLASS_SET_VERSION, SYNTH_CLASSES, THING_CLASSES
from pano3d.data.synth.generate import GENERATOR_VERSION, SceneData, SceneMesh, generate_scene, scene_seed
from pano3d.data.synth.writer import generate_dataset, write_scene

__all__ = [
    "CLASS_NAMES", "CLASS_SET_VERSION", "GENERATOR_VERSION", "SYNTH_CLASSES", "THING_CLASSES", "SceneData",
    "SceneMesh", "generate_dataset", "generate_scene", "scene_seed", "write_scene",
]  # fmt: skip
