import numpy as np

from pano3d.data.synth.generate import generate_scene


def test_threaded_rendering_gives_the_same_frames():
    one = generate_scene(11, frames=5, size=(48, 40), threads=1)
    three = generate_scene(11, frames=5, size=(48, 40), threads=3)
    default = generate_scene(11, frames=5, size=(48, 40))
    for other in (three, default):
        for key in ("images", "depth", "semantic", "instance", "camera_poses"):
            np.testing.assert_array_equal(getattr(one, key), getattr(other, key))
