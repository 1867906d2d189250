"""numpy grid / camera helpers: nearest resize, intrinsics scaling, depth lifting."""

import numpy as np

from pano3d.geometry.arrays import lift_depth, nearest_indices, nearest_resize, scale_intrinsics


def test_nearest_resize_samples_pixel_centres_on_the_chosen_axes():
    image = np.arange(4 * 6).reshape(4, 6)
    np.testing.assert_array_equal(nearest_indices(4, 2), [1, 3])
    np.testing.assert_array_equal(nearest_resize(image, (2, 3)), image[[1, 3]][:, [1, 3, 5]])
    stack = np.stack([image, image + 100])[..., None]  # (N, H, W, 1)
    out = nearest_resize(stack, (2, 3), axis=1)
    assert out.shape == (2, 2, 3, 1)
    np.testing.assert_array_equal(out[1, ..., 0], nearest_resize(image + 100, (2, 3)))
    assert nearest_resize(image, (4, 6)) is image
    np.testing.assert_array_equal(nearest_resize(image, (8, 12))[::2, ::2], image)  # upsampling repeats


def test_scale_intrinsics_keeps_pixel_centres_for_one_or_many_frames():
    k = np.array([[100.0, 0, 31.5], [0, 90.0, 23.5], [0, 0, 1]])
    half = scale_intrinsics(k, (48, 64), (24, 32))
    np.testing.assert_allclose(half, [[50, 0, 15.5], [0, 45, 11.5], [0, 0, 1]])
    many = scale_intrinsics(np.stack([k, k]), (48, 64), (24, 32))
    np.testing.assert_array_equal(many[1], half)
    assert k[0, 0] == 100.0  # the input is not changed


def test_lift_depth_round_trips_through_the_camera():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 3, (2, 3, 4))
    k = np.array([[[5.0, 0, 2], [0, 6.0, 1.5], [0, 0, 1]]] * 2)
    c2w = np.tile(np.eye(4), (2, 1, 1))
    c2w[1, :3, 3] = [1.0, -2.0, 0.5]
    world = lift_depth(depth, k, c2w)
    camera = world[1] - c2w[1, :3, 3]
    np.testing.assert_allclose(camera[..., 2], depth[1])
    u = k[1, 0, 0] * camera[..., 0] / camera[..., 2] + k[1, 0, 2]
    np.testing.assert_allclose(u, np.broadcast_to(np.arange(4.0), (3, 4)), atol=1e-12)
    depth[0, 0, 0] = np.nan
    assert np.isnan(lift_depth(depth, k, c2w)[0, 0, 0]).all()
