import numpy as np
import pytest
from PIL import Image

from pano3d.app.config import AppConfig, MiB
from pano3d.app.uploads import stage_uploads, user_message
from pano3d.errors import UserError
from support.app_support import blank_png


def _photo(path, size=(64, 48)):
    Image.fromarray(np.full((size[1], size[0], 3), 128, np.uint8)).save(path)
    return (path, path.name)


def _refused(files, tmp_path, config, *words):
    with pytest.raises(UserError) as info:
        stage_uploads(files, tmp_path / "inputs", config)
    assert all(w in str(info.value) for w in words), str(info.value)
    assert "\n" not in str(info.value)


def test_good_uploads_are_copied_in_order_with_their_names(tmp_path):
    files = [_photo(tmp_path / n) for n in ("b.png", "a.png", "b.jpg")]
    (tmp_path / "inputs" / "old").mkdir(parents=True)  # earlier inputs are replaced
    staged = stage_uploads(files, tmp_path / "inputs", AppConfig())
    assert [p.name for p in staged] == ["b.png", "a.png", "b.jpg"]
    assert [p.parent.name for p in staged] == ["0000", "0001", "0002"]
    assert all(p.read_bytes() == f.read_bytes() for p, (f, _) in zip(staged, files))
    assert not (tmp_path / "inputs" / "old").exists()


def test_limits_are_enforced_before_decoding(tmp_path):
    config = AppConfig(max_files=2, max_file_mb=1, max_total_mb=1, max_photo_megapixels=0.001)
    photo = _photo(tmp_path / "p.png", (20, 20))
    _refused([], tmp_path, config, "no file uploaded")
    _refused([photo] * 3, tmp_path, config, "3 files", "limit is 2")
    big = tmp_path / "big.jpg"
    big.write_bytes(b"\0" * (MiB + 1))
    _refused([(big, "big.jpg")], tmp_path, config, "big.jpg", "limit is 1 MB per file")
    half = tmp_path / "half.mp4"
    half.write_bytes(b"\0" * (MiB // 2 + 1))
    _refused([(half, "one.mp4"), (half, "two.mp4")], tmp_path, config, "in all", "limit is 1 MB per run")
    _refused([(photo[0], "notes.txt")], tmp_path, config, "notes.txt", "not a photo or video")
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    _refused([(empty, "empty.mp4")], tmp_path, config, "empty.mp4", "empty")
    _refused([_photo(tmp_path / "q.png", (40, 30))], tmp_path, config, "q.png", "40x30", "0.001 megapixels")
    assert not (tmp_path / "inputs").exists()  # nothing staged on a refusal


def test_a_20000_pixel_photo_is_refused_from_its_header(tmp_path):
    huge = tmp_path / "panorama.png"
    huge.write_bytes(blank_png(20_000, 20_000))  # PIL itself refuses to open it (decompression bomb)
    _refused([(huge, "panorama.png")], tmp_path, AppConfig(), "panorama.png", "400 megapixels", "limit is 50")
    wide = tmp_path / "wide.png"
    wide.write_bytes(blank_png(20_000, 3_000))  # opens, and is over the limit
    _refused([(wide, "wide.png")], tmp_path, AppConfig(), "20000x3000", "60 megapixels")


def test_messages_name_the_users_file_not_the_staged_copy(tmp_path):
    staged = [tmp_path / "s" / "0000" / "holiday.jpg"]
    error = UserError(f"{staged[0]}: not a readable image (cannot identify image file '{staged[0]}')")
    assert user_message(error, staged) == (
        "holiday.jpg: not a readable image (cannot identify image file 'holiday.jpg')"
    )
