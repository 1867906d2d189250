import numpy as np
import pytest
from PIL import Image

from pano3d.errors import UserError
from pano3d.inference.inputs import collect_inputs, load_image, load_video
from pano3d.inference.resize import all_to_all_target_size, online_target_size, prepare_frames


def _save(path, arr, **kw):
    Image.fromarray(arr).save(path, **kw)
    return path


@pytest.fixture
def rgb():
    rng = np.random.default_rng(0)
    return rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)


def test_modes_are_converted(tmp_path, rgb):
    assert load_image(_save(tmp_path / "a.png", rgb)).shape == (40, 60, 3)
    gray = rgb[..., 0]
    assert np.array_equal(load_image(_save(tmp_path / "g.png", gray))[..., 1], gray)
    rgba = np.dstack([rgb, np.zeros_like(gray)])  # fully transparent -> white
    assert (load_image(_save(tmp_path / "t.png", rgba)) == 255).all()
    sixteen = np.arange(40 * 60, dtype=np.uint16).reshape(40, 60) * 27
    Image.fromarray(sixteen).save(tmp_path / "d.png")
    out = load_image(tmp_path / "d.png")
    assert out.dtype == np.uint8 and out.max() > 200
    Image.fromarray(rgb).convert("CMYK").save(tmp_path / "c.jpg")
    assert load_image(tmp_path / "c.jpg").shape == (40, 60, 3)


def test_exif_orientation_applied(tmp_path, rgb):
    img = Image.fromarray(rgb)
    exif = img.getexif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise on display
    img.save(tmp_path / "r.jpg", exif=exif.tobytes())
    assert load_image(tmp_path / "r.jpg").shape == (60, 40, 3)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: p.write_bytes(b"not an image at all"), "not a readable image"),
        (lambda p: p.write_bytes(b""), "not a readable image"),
        (lambda p: _save(p, np.zeros((1, 1, 3), np.uint8)), "at least"),
    ],
)
def test_bad_images(tmp_path, make, message):
    path = tmp_path / "bad.png"
    make(path)
    with pytest.raises(UserError, match=message):
        load_image(path)


def test_truncated_jpeg(tmp_path, rgb):
    _save(tmp_path / "x.jpg", rgb, quality=90)
    data = (tmp_path / "x.jpg").read_bytes()
    (tmp_path / "x.jpg").write_bytes(data[: len(data) // 3])
    with pytest.raises(UserError, match="x.jpg"):
        load_image(tmp_path / "x.jpg")


def test_folder_natural_order_and_errors(tmp_path, rgb):
    for i in (10, 2, 1):
        _save(tmp_path / f"{i}.png", rgb)
    frames = collect_inputs([tmp_path])
    assert frames.names == ["1", "2", "10"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UserError, match="no images"):
        collect_inputs([empty])
    with pytest.raises(UserError, match="no such file"):
        collect_inputs([tmp_path / "missing"])
    with pytest.raises(UserError, match="no input"):
        collect_inputs([])


def test_video_round_trip(tmp_path):
    av = pytest.importorskip("av")
    path = tmp_path / "v.mp4"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(12):
            frame = av.VideoFrame.from_ndarray(np.full((48, 64, 3), i * 20, np.uint8), format="rgb24")
            container.mux(stream.encode(frame))
        container.mux(stream.encode())
    assert len(load_video(path)) == 12
    assert len(load_video(path, every=3)) == 4
    (tmp_path / "broken.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(UserError, match="broken.mp4"):
        load_video(tmp_path / "broken.mp4")


def test_target_sizes():
    assert online_target_size(480, 640, 224, crop=True) == (224, 224)
    assert online_target_size(480, 640, 512) == (384, 512)
    assert online_target_size(640, 480, 512) == (512, 384)
    assert online_target_size(900, 1600, 512) == (288, 512)
    assert online_target_size(1000, 1000, 512) == (512, 512)
    assert online_target_size(1000, 1000, 512, crop=True) == (384, 512)  # official shapes only
    h, w = all_to_all_target_size(968, 1296)
    assert h % 14 == 0 and w % 14 == 0 and h * w <= 255_000
    assert abs(w / h - 1296 / 968) < 0.1


@pytest.mark.parametrize("shape", [(378, 672), (672, 378), (480, 640), (1080, 1920), (4000, 3000), (99, 400)])
@pytest.mark.parametrize("resolution, patch", [(160, 16), (224, 16), (64, 8)])
def test_online_sizes_keep_the_aspect_ratio_on_the_same_token_budget(shape, resolution, patch):
    """Issue 15: the online model ran on a centre square (16:9 photos lost 44 % of their width)."""
    height, width = shape
    h, w = online_target_size(height, width, resolution, patch)
    assert h % patch == 0 and w % patch == 0
    budget = (resolution // patch) ** 2
    assert 0.8 * budget <= (h // patch) * (w // patch) <= budget
    assert abs(np.log((w / h) / (width / height))) <= np.log(1 + 1.5 * patch / min(h, w))
    assert (h > w) == (height > width) or h == w


def test_prepare_frames_keeps_every_pixel_unless_asked_to_crop(rgb):
    height, width = rgb.shape[:2]
    frames, boxes, notes = prepare_frames([rgb], (16, 24))
    assert frames.shape == (1, 16, 24, 3) and boxes == [(0, 0, width, height)]
    assert notes[0].startswith("resized whole (every pixel kept) 1 frame(s) to 24x16")
    wanted = np.asarray(Image.fromarray(rgb).resize((24, 16), Image.Resampling.LANCZOS))
    np.testing.assert_array_equal(frames[0], wanted)
    _, boxes, notes = prepare_frames([rgb], (16, 16), crop=True)
    assert boxes[0] != (0, 0, width, height) and "centre-cropped" in " ".join(notes)


def test_prepare_frames_crops_mixed_sizes(rgb):
    frames, boxes, notes = prepare_frames([rgb, rgb.transpose(1, 0, 2).copy()], (32, 32), crop=True)
    assert frames.shape == (2, 32, 32, 3)
    assert boxes[0] == (10, 0, 50, 40) and boxes[1] == (0, 10, 40, 50)
    assert "centre-cropped" in " ".join(notes)
